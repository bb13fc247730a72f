//! Frames from a video: ffmpeg decodes it (scaled to `--max-size`) into a
//! stream of PPM frames; the video is cut into as many equal windows as
//! frames are wanted and the sharpest frame of each window (variance of
//! the Laplacian) is kept.

use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};

use super::photos::{Photo, save};
use super::quality::{self, Quality};
use super::{CaptureError, Event, Stage};

/// The install hint shown when ffmpeg is missing.
pub const FFMPEG_HINT: &str = "install ffmpeg (Debian/Ubuntu: `apt-get install ffmpeg`; macOS: `brew install ffmpeg`)";

/// The video's frame count (its packets, read without decoding).
pub fn frame_count(video: &Path) -> Result<u64, CaptureError> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_packets", "-show_entries", "stream=nb_read_packets"])
        .args(["-of", "csv=p=0"])
        .arg(video)
        .output()
        .map_err(|e| CaptureError::FfmpegMissing { why: format!("ffprobe: {e}") })?;
    let text = String::from_utf8_lossy(&out.stdout);
    let n = text.trim().trim_end_matches(',').parse::<u64>().unwrap_or(0);
    if !out.status.success() || n == 0 {
        let why = String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or("").trim().to_string();
        return Err(CaptureError::NoFrames { path: video.to_path_buf(), why });
    }
    Ok(n)
}

/// The window (0..`keep`) of frame `i` of `n`.
pub fn window(i: u64, n: u64, keep: u64) -> u64 {
    (i * keep / n.max(1)).min(keep.saturating_sub(1))
}

/// Reads one PPM (P6, 8-bit) frame; none at the end of the stream.
fn read_ppm(r: &mut impl Read) -> std::io::Result<Option<image::RgbImage>> {
    let mut header = Vec::new();
    let mut fields = 0;
    let mut byte = [0u8; 1];
    let mut in_field = false;
    // Four whitespace-separated fields: P6 WIDTH HEIGHT MAXVAL, then one whitespace byte.
    while fields < 4 {
        if r.read(&mut byte)? == 0 {
            return if header.is_empty() { Ok(None) } else { Err(std::io::ErrorKind::UnexpectedEof.into()) };
        }
        let ws = byte[0].is_ascii_whitespace();
        if ws && in_field {
            fields += 1;
        }
        in_field = !ws;
        header.push(byte[0]);
    }
    let text = String::from_utf8_lossy(&header);
    let f: Vec<&str> = text.split_ascii_whitespace().collect();
    let bad = || std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not a PPM frame header: {text:?}"));
    if f.len() != 4 || f[0] != "P6" || f[3] != "255" {
        return Err(bad());
    }
    let (w, h): (u32, u32) = (f[1].parse().map_err(|_| bad())?, f[2].parse().map_err(|_| bad())?);
    let mut data = vec![0u8; w as usize * h as usize * 3];
    r.read_exact(&mut data)?;
    Ok(image::RgbImage::from_raw(w, h, data))
}

/// ffmpeg's scale filter fitting the longer side to `max` (no upscaling).
fn scale_filter(max: u32) -> String {
    format!("scale=w='min(iw,{max})':h='min(ih,{max})':force_original_aspect_ratio=decrease")
}

/// Decodes `video` and keeps the sharpest frame of each of `keep` windows,
/// written to `images` as `frame_00001.jpg`, ... (measured only, when
/// `images` is none).
pub fn extract(
    video: &Path,
    images: Option<&Path>,
    keep: usize,
    max_size: Option<u32>,
    stop: Option<&AtomicBool>,
    on: &mut dyn FnMut(Event),
) -> Result<Vec<Photo>, CaptureError> {
    let n = frame_count(video)?;
    let keep = (keep as u64).clamp(1, n);
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-v", "error", "-nostdin", "-i"]).arg(video).args(["-map", "0:v:0"]);
    if let Some(m) = max_size {
        cmd.args(["-vf", &scale_filter(m)]);
    }
    cmd.args(["-f", "image2pipe", "-vcodec", "ppm", "-"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().map_err(|e| CaptureError::FfmpegMissing { why: format!("ffmpeg: {e}") })?;
    let mut r = BufReader::with_capacity(1 << 20, child.stdout.take().expect("piped"));
    let mut out = Vec::new();
    let mut best: Option<(u64, u64, Quality, image::RgbImage)> = None; // (window, frame, quality, image)
    let flush = |b: (u64, u64, Quality, image::RgbImage), out: &mut Vec<Photo>| -> Result<(), CaptureError> {
        let name = format!("frame_{:05}.jpg", out.len() + 1);
        if let Some(dir) = images {
            save(&b.3, &dir.join(&name))?;
        }
        out.push(Photo { name, quality: b.2, source_frame: Some(b.1), size: b.3.dimensions() });
        Ok(())
    };
    let mut i = 0u64;
    let res = loop {
        if stop.is_some_and(|s| s.load(Ordering::SeqCst)) {
            break Err(CaptureError::Interrupted);
        }
        let frame = match read_ppm(&mut r) {
            Ok(Some(f)) => f,
            Ok(None) => break Ok(()),
            Err(e) => break Err(CaptureError::Unreadable { path: video.to_path_buf(), reason: e.to_string() }),
        };
        on(Event::Progress { stage: Stage::Frames, done: i.min(n), total: n });
        // One luma plane a frame gives its sharpness and, if kept, its exposure.
        let q = quality::of_image(&frame);
        let w = window(i, n, keep);
        match best.take() {
            Some(b) if b.0 != w => {
                flush(b, &mut out)?;
                best = Some((w, i, q, frame));
            }
            Some(b) if b.2.blur_score >= q.blur_score => best = Some(b),
            _ => best = Some((w, i, q, frame)),
        }
        i += 1;
    };
    if res.is_err() {
        let _ = child.kill();
    }
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    let status = child.wait().map_err(|e| CaptureError::Io { path: PathBuf::from("ffmpeg"), reason: e.to_string() })?;
    res?;
    if let Some(b) = best {
        flush(b, &mut out)?;
    }
    if out.is_empty() || !status.success() && out.len() < keep as usize {
        let why = err.lines().last().unwrap_or("ffmpeg decoded no frame").trim().to_string();
        return Err(CaptureError::NoFrames { path: video.to_path_buf(), why });
    }
    on(Event::Progress { stage: Stage::Frames, done: n, total: n });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_split_the_frames_evenly() {
        let w: Vec<u64> = (0..10).map(|i| window(i, 10, 4)).collect();
        assert_eq!(w, vec![0, 0, 0, 1, 1, 2, 2, 2, 3, 3]);
        // More frames decoded than counted stay in the last window.
        assert_eq!(window(12, 10, 4), 3);
        assert_eq!(window(3, 10, 10), 3);
    }

    #[test]
    fn ppm_frames_are_read_from_a_stream() {
        let mut s = b"P6\n2 1\n255\n".to_vec();
        s.extend([1, 2, 3, 4, 5, 6]);
        s.extend(b"P6 1 1 255\n");
        s.extend([9, 9, 9]);
        let mut r = &s[..];
        let a = read_ppm(&mut r).unwrap().unwrap();
        assert_eq!((a.width(), a.height(), a.get_pixel(1, 0).0), (2, 1, [4, 5, 6]));
        assert_eq!(read_ppm(&mut r).unwrap().unwrap().get_pixel(0, 0).0, [9, 9, 9]);
        assert!(read_ppm(&mut r).unwrap().is_none());
        assert!(read_ppm(&mut &b"P5 1 1 255\n\0"[..]).is_err());
    }
}
