//! `ngp process INPUT --out SCENE`: photos or a video to a scene folder
//! (COLMAP run by the library's [`ngp::capture::process`]), with a progress
//! bar per stage and the capture check at the end.

use std::path::PathBuf;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use ngp::capture::{self, CaptureError, Event, Matcher, ProcessOptions, Stage};

#[derive(clap::Args)]
pub struct ProcessArgs {
    /// A folder of photos (.jpg, .jpeg, .png) or a video file (any format ffmpeg reads).
    pub input: PathBuf,
    /// The scene folder to write (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// A video: how many frames to keep (the sharpest of each equal window).
    #[arg(long, default_value_t = capture::DEFAULT_FRAMES)]
    pub frames: usize,
    /// Downscale photos and frames whose longer side is larger than this.
    #[arg(long)]
    pub max_size: Option<u32>,
    /// The COLMAP binary (default: `colmap` on PATH).
    #[arg(long)]
    pub colmap: Option<PathBuf>,
    /// exhaustive or sequential (default: exhaustive for up to 250 photos,
    /// sequential for more and for video frames).
    #[arg(long)]
    pub matcher: Option<String>,
    /// Also write images_2/ (and images_4/, images_8/ up to this) for `ngp train --downscale`.
    #[arg(long, default_value_t = 1)]
    pub downscale: u32,
    /// COLMAP's camera model: OPENCV (two focal lengths, k1, k2, p1, p2; the
    /// default for photos), RADIAL (one focal length, k1, k2; the default for
    /// video frames), SIMPLE_RADIAL, OPENCV_FISHEYE, PINHOLE, SIMPLE_PINHOLE.
    #[arg(long)]
    pub camera_model: Option<String>,
    /// Write the stage times and the capture check as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// One progress bar per stage.
struct Bars {
    bar: Option<(Stage, ProgressBar)>,
    quiet: bool,
}

impl Bars {
    fn on(&mut self, e: Event) {
        match e {
            Event::Progress { stage, done, total } => {
                if self.quiet {
                    return;
                }
                if self.bar.as_ref().is_none_or(|(s, _)| *s != stage) {
                    let b = ProgressBar::new(total);
                    let style = ProgressStyle::with_template("{prefix:>9} [{bar:30}] {pos}/{len}, ETA {eta} {msg}")
                        .expect("template")
                        .progress_chars("=> ");
                    b.set_style(style);
                    b.set_prefix(stage.label());
                    self.bar = Some((stage, b));
                }
                let b = &self.bar.as_ref().expect("set").1;
                b.set_length(total);
                b.set_position(done);
            }
            Event::Finished { stage, seconds } => match self.bar.take() {
                Some((s, b)) if s == stage => b.finish_with_message(format!("{seconds:.1} s")),
                _ => println!("{:>9} {seconds:.1} s", stage.label()),
            },
            Event::Note(n) => match &self.bar {
                Some((_, b)) => b.println(n),
                None => println!("{n}"),
            },
        }
    }
}

pub fn run(a: ProcessArgs) -> Result<()> {
    let mut o = ProcessOptions::new(a.input.clone(), a.out.clone());
    o.frames = a.frames;
    o.max_size = a.max_size;
    o.colmap = a.colmap;
    o.matcher = a.matcher.as_deref().map(Matcher::parse).transpose().map_err(anyhow::Error::msg)?;
    o.downscale = a.downscale;
    o.camera_model = a.camera_model;
    let stop = crate::interrupt::watch_process();
    let mut bars = Bars { bar: None, quiet: a.quiet };
    let res = capture::process(&o, Some(stop), &mut |e| bars.on(e));
    if let Some((_, b)) = bars.bar.take() {
        b.abandon();
    }
    let p = match res {
        Ok(p) => p,
        Err(CaptureError::TooFewRegistered { report }) => {
            crate::check::print_report(&report);
            anyhow::bail!(
                "COLMAP registered {} of {} photos (fewer than half); nothing was written (see the warnings above)",
                report.registered,
                report.total
            );
        }
        Err(CaptureError::Interrupted) => {
            eprintln!("interrupted; nothing was written");
            std::process::exit(130);
        }
        Err(e) => return Err(e.into()),
    };
    crate::check::print_report(&p.report);
    let times = p.stage_seconds.iter().map(|(s, t)| format!("{} {t:.1} s", s.label())).collect::<Vec<_>>().join(", ");
    println!("wrote {} ({times}); train it with `ngp train {}`", p.scene.display(), p.scene.display());
    crate::output::write_json(a.json, &p)
}
