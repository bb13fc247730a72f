//! `ngp render --video out.mp4`: frames piped as raw RGB to ffmpeg, which
//! encodes H.264 (yuv420p, libx264) into a temporary file beside the
//! target, renamed into place once ffmpeg succeeds; on any failure the
//! temporary file is removed. A progress bar with an ETA counts the frames.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

/// The encoder program, looked up on PATH.
pub const FFMPEG: &str = "ffmpeg";

/// Refuses, before anything is rendered, a video ffmpeg cannot make: no
/// ffmpeg on PATH, or a size yuv420p cannot hold (odd sides).
pub fn check(out: &Path, width: u32, height: u32) -> Result<()> {
    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")) {
        bail!("{}: --video writes H.264 in MP4: give a .mp4 file", out.display());
    }
    if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
        bail!("--video needs an even width and height (H.264 yuv420p), got {width}x{height}: set --width/--height");
    }
    match Command::new(FFMPEG).arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status() {
        Ok(s) if s.success() => Ok(()),
        Ok(s) => bail!("`{FFMPEG} -version` failed ({s}); --video needs a working ffmpeg"),
        Err(_) => bail!(
            "--video needs ffmpeg, which is not installed (not on PATH): install it (e.g. `apt-get install ffmpeg`) or render PNG frames with --out"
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
    bar: ProgressBar,
    bytes: Vec<u8>,
}

impl VideoWriter {
    /// Starts ffmpeg for `frames` frames of `width x height` at `fps`.
    pub fn start(out: &Path, width: u32, height: u32, fps: f32, frames: u64) -> Result<Self> {
        crate::ensure_parent(out)?;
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
            .context("cannot start ffmpeg")?;
        let stdin = child.stdin.take();
        let bar = ProgressBar::new(frames);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} frames, ETA {eta} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        Ok(Self { child: Some(child), stdin, tmp, out: out.into(), width, height, bar, bytes: Vec::new() })
    }

    /// Sends one frame (sRGB in [0, 1], RGB, row-major).
    pub fn push(&mut self, rgb: &[f32]) -> Result<()> {
        if rgb.len() != self.width as usize * self.height as usize * 3 {
            bail!("a video frame of {} values is not {}x{} RGB", rgb.len(), self.width, self.height);
        }
        self.bytes.clear();
        self.bytes.extend(rgb.iter().map(|c| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8));
        let stdin = self.stdin.as_mut().expect("open until finish");
        if stdin.write_all(&self.bytes).is_err() {
            return Err(self.failure("ffmpeg stopped reading frames"));
        }
        self.bar.inc(1);
        if self.bar.is_hidden() {
            println!("frame {}/{} ({})", self.bar.position(), self.bar.length().unwrap_or(0), fmt_eta(&self.bar));
        }
        Ok(())
    }

    /// Closes the pipe, waits for ffmpeg and renames the video into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        drop(self.stdin.take());
        let child = self.child.take().expect("running");
        let res = child.wait_with_output().context("waiting for ffmpeg")?;
        self.bar.finish_and_clear();
        if !res.status.success() {
            let _ = std::fs::remove_file(&self.tmp);
            bail!("ffmpeg failed ({}): {}", res.status, String::from_utf8_lossy(&res.stderr).trim());
        }
        std::fs::rename(&self.tmp, &self.out).with_context(|| format!("{}: cannot write", self.out.display()))?;
        Ok(self.out.clone())
    }

    /// The error of a broken pipe: ffmpeg's own message where it left one.
    fn failure(&mut self, what: &str) -> anyhow::Error {
        drop(self.stdin.take());
        let msg = self
            .child
            .take()
            .and_then(|c| c.wait_with_output().ok())
            .map(|o| String::from_utf8_lossy(&o.stderr).trim().to_string())
            .unwrap_or_default();
        anyhow::anyhow!("{what}: {msg}")
    }
}

fn fmt_eta(bar: &ProgressBar) -> String {
    format!("ETA {:.0} s", bar.eta().as_secs_f64())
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
        self.bar.finish_and_clear();
    }
}
