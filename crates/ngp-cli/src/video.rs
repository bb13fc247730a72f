//! `ngp render --video out.mp4`: the library's ffmpeg writer
//! ([`ngp::video`]) with a progress bar and an ETA counting the frames.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

/// Refuses, before anything is rendered, a video ffmpeg cannot make.
pub fn check(out: &Path, width: u32, height: u32) -> Result<()> {
    if let Err(e) = ngp::video::check(out, width, height) {
        bail!("--video: {e} (set --width/--height, or render PNG frames with --out)");
    }
    Ok(())
}

/// An ffmpeg process being fed frames, with a progress bar.
pub struct VideoWriter {
    inner: ngp::video::VideoWriter,
    bar: ProgressBar,
}

impl VideoWriter {
    /// Starts ffmpeg for `frames` frames of `width x height` at `fps`.
    pub fn start(out: &Path, width: u32, height: u32, fps: f32, frames: u64) -> Result<Self> {
        let inner = ngp::video::VideoWriter::start(out, width, height, fps)?;
        let bar = ProgressBar::new(frames);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} frames, ETA {eta} {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        Ok(Self { inner, bar })
    }

    /// Sends one frame (sRGB in [0, 1], RGB, row-major).
    pub fn push(&mut self, rgb: &[f32]) -> Result<()> {
        self.inner.push(rgb)?;
        self.bar.inc(1);
        if self.bar.is_hidden() {
            let eta = self.bar.eta().as_secs_f64();
            println!("frame {}/{} (ETA {eta:.0} s)", self.bar.position(), self.bar.length().unwrap_or(0));
        }
        Ok(())
    }

    /// Closes the pipe, waits for ffmpeg and renames the video into place.
    pub fn finish(self) -> Result<PathBuf> {
        self.bar.finish_and_clear();
        Ok(self.inner.finish()?)
    }
}
