//! H.264 video through ffmpeg: frames piped as raw RGB to ffmpeg, which
//! encodes H.264 (yuv420p, libx264) into a temporary file beside the
//! target, renamed into place once ffmpeg succeeds; on any failure (or a
//! writer dropped unfinished) the temporary file is removed. `ngp render
//! --video` and the viewer's "Render video" use it.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

/// The encoder program, looked up on PATH.
pub const FFMPEG: &str = "ffmpeg";

/// Why a video could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct VideoError(pub String);

/// Refuses, before anything is rendered, a video ffmpeg cannot make: not
/// a .mp4 file, a size yuv420p cannot hold (odd sides), or no ffmpeg.
pub fn check(out: &Path, width: u32, height: u32) -> Result<(), VideoError> {
    let fail = |m: String| Err(VideoError(m));
    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")) {
        return fail(format!("{}: the video is H.264 in MP4: give a .mp4 file", out.display()));
    }
    if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
        return fail(format!("a video needs an even width and height (H.264 yuv420p), got {width}x{height}"));
    }
    match Command::new(FFMPEG).arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => Ok(()),
        Ok(s) => fail(format!("`{FFMPEG} -version` failed ({s}); a video needs a working ffmpeg")),
        Err(_) => fail(
            "a video needs ffmpeg, which is not installed (not on PATH): install it (e.g. `apt-get install ffmpeg`)"
                .into(),
        ),
    }
}

/// An ffmpeg process being fed frames.
pub struct VideoWriter {
    child: Option<Child>,
    stdin: Option<ChildStdin>,
    tmp: PathBuf,
    out: PathBuf,
    width: u32,
    height: u32,
    bytes: Vec<u8>,
    pushed: u64,
}

impl VideoWriter {
    /// Starts ffmpeg for frames of `width x height` at `fps`.
    pub fn start(out: &Path, width: u32, height: u32, fps: f32) -> Result<Self, VideoError> {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| VideoError(format!("{}: cannot create: {e}", dir.display())))?;
        }
        let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = out.with_file_name(format!(".{name}.tmp"));
        let mut child = Command::new(FFMPEG)
            .args(["-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s"])
            .arg(format!("{width}x{height}"))
            .args(["-r", &format!("{fps}"), "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-f", "mp4"])
            .arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| VideoError(format!("cannot start ffmpeg: {e}")))?;
        let stdin = child.stdin.take();
        Ok(Self { child: Some(child), stdin, tmp, out: out.into(), width, height, bytes: Vec::new(), pushed: 0 })
    }

    /// Frames sent so far.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Sends one frame (sRGB in [0, 1], RGB, row-major).
    pub fn push(&mut self, rgb: &[f32]) -> Result<(), VideoError> {
        if rgb.len() != self.width as usize * self.height as usize * 3 {
            return Err(VideoError(format!(
                "a video frame of {} values is not {}x{} RGB",
                rgb.len(),
                self.width,
                self.height
            )));
        }
        self.bytes.clear();
        self.bytes.extend(rgb.iter().map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8));
        let stdin = self.stdin.as_mut().expect("open until finish");
        if stdin.write_all(&self.bytes).is_err() {
            return Err(self.failure("ffmpeg stopped reading frames"));
        }
        self.pushed += 1;
        Ok(())
    }

    /// Closes the pipe, waits for ffmpeg and renames the video into place.
    pub fn finish(mut self) -> Result<PathBuf, VideoError> {
        drop(self.stdin.take());
        let child = self.child.take().expect("running");
        let res = child.wait_with_output().map_err(|e| VideoError(format!("waiting for ffmpeg: {e}")))?;
        if !res.status.success() {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(VideoError(format!(
                "ffmpeg failed ({}): {}",
                res.status,
                String::from_utf8_lossy(&res.stderr).trim()
            )));
        }
        std::fs::rename(&self.tmp, &self.out)
            .map_err(|e| VideoError(format!("{}: cannot write: {e}", self.out.display())))?;
        Ok(self.out.clone())
    }

    /// The error of a broken pipe: ffmpeg's own message where it left one.
    fn failure(&mut self, what: &str) -> VideoError {
        drop(self.stdin.take());
        let msg = self
            .child
            .take()
            .and_then(|c| c.wait_with_output().ok())
            .map(|o| String::from_utf8_lossy(&o.stderr).trim().to_string())
            .unwrap_or_default();
        VideoError(format!("{what}: {msg}"))
    }
}

impl Drop for VideoWriter {
    /// An unfinished video (an error, an interrupt) leaves nothing behind.
    fn drop(&mut self) {
        drop(self.stdin.take());
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if self.tmp.exists() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
