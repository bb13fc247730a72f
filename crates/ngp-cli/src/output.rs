//! What the commands print and write, shared by them: JSON reports, the
//! training progress bar and its lines, a GPU bench's per-step counts,
//! output folders and sizes.

use std::path::PathBuf;

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use ngp::core::progress::{Budget, Progress};
use ngp::{BatchStats, Event};
use serde::Serialize;

/// The progress bar of a training run; without a terminal (the bar hidden),
/// a plain line every `log_every` steps and at the end instead.
pub struct Reporter {
    pb: ProgressBar,
    budget: Budget,
    quiet: bool,
    log_every: u32,
    /// The run's evaluations so far (`--eval-every`), in order.
    evaluations: std::cell::RefCell<Vec<ngp::Evaluation>>,
}

impl Reporter {
    pub fn new(budget: Budget, quiet: bool) -> Self {
        let len = match (budget.steps, budget.seconds) {
            (Some(s), _) => s as u64,
            (None, Some(s)) => (s * 10.0) as u64,
            _ => 0,
        };
        let pb = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len) };
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        let log_every = budget.steps.map(|s| (s / 20).max(1)).unwrap_or(50);
        Self { pb, budget, quiet, log_every, evaluations: Default::default() }
    }

    pub fn report(&self, p: &Progress, msg: String) {
        match self.budget.steps {
            Some(_) => self.pb.set_position(p.step as u64),
            None => self.pb.set_position((p.elapsed_s * 10.0) as u64),
        }
        if self.pb.is_hidden() && !self.quiet && (p.step.is_multiple_of(self.log_every) || p.finished) {
            println!("{msg}");
        }
        self.pb.set_message(msg);
    }

    pub fn finish(&self) {
        self.pb.finish();
    }

    /// A warning on stderr, above the bar (also with --quiet).
    pub fn warn(&self, w: &str) {
        self.pb.suspend(|| eprintln!("warning: {w}"));
    }

    /// A training event's reported step; a warning is shown, an
    /// evaluation printed (above the bar, also with --quiet) and kept
    /// (the run's end carries nothing to show).
    pub fn step_of<'a>(&self, e: Event<'a>) -> Option<(&'a Progress, &'a BatchStats)> {
        match e {
            Event::Warning(w) => self.warn(w),
            Event::Evaluated(ev) => {
                self.pb.suspend(|| println!("{ev}"));
                self.evaluations.borrow_mut().push(ev.clone());
            }
            _ => {}
        }
        e.step()
    }

    /// The run's evaluations, in order.
    pub fn evaluations(&self) -> Vec<ngp::Evaluation> {
        self.evaluations.borrow().clone()
    }
}

pub fn progress_message(p: &Progress) -> String {
    format!(
        "step {:>6}  loss {:.5}  PSNR {:5.2} dB  {:.2} M samples/s  lr {:.1e}",
        p.step,
        p.loss,
        p.psnr,
        p.samples_per_sec / 1e6,
        p.learning_rate
    )
}

/// Steps measured for a bench's `per_step` counters (after its timed
/// points, so past the first three steps).
pub const COUNTED_STEPS: u32 = 16;

/// What a GPU trainer asks of the device per training step, counted by
/// the context (not estimated) over [`COUNTED_STEPS`] steps: submits,
/// dispatches, buffers and bind groups created, bytes read back and
/// blocking and lagged waits, each a mean per step.
#[derive(Serialize, Debug, Clone)]
pub struct PerStep(serde_json::Map<String, serde_json::Value>);

impl PerStep {
    /// The counts per step (from `ngp::gpu::per_step_counts` or `ngp::Trainer::per_step`).
    pub fn of(per: ngp::gpu::context::PerStepCounts) -> Self {
        Self(per.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect())
    }

    /// One line for the table's footer.
    pub fn line(&self) -> String {
        let parts: Vec<String> = self.0.iter().map(|(k, v)| format!("{k} {}", v)).collect();
        format!("per step on the GPU: {}", parts.join(", "))
    }
}

/// Steps timed kernel by kernel for a bench's `per_kernel` (after its
/// `per_step` counts).
pub const PROFILED_STEPS: u32 = 4;

/// A GPU bench's work per step: the counted `per_step` and the timed
/// `per_kernel` (each `None` on the CPU; `per_kernel` also without
/// timestamp queries), both printed.
pub fn gpu_work(t: &mut ngp::Trainer) -> Result<(Option<PerStep>, Option<ngp::gpu::profile::KernelTimes>)> {
    let per_step = t.per_step(COUNTED_STEPS)?.map(PerStep::of);
    if let Some(p) = &per_step {
        println!("{}", p.line());
    }
    let per_kernel = t.per_kernel(PROFILED_STEPS)?;
    match &per_kernel {
        Some(k) => println!("{}", k.table()),
        None if per_step.is_some() => println!("per kernel: the adapter has no timestamp queries"),
        None => {}
    }
    Ok((per_step, per_kernel))
}

pub fn write_json<T: Serialize>(path: Option<PathBuf>, v: &T) -> Result<()> {
    if let Some(p) = path {
        ensure_parent(&p)?;
        std::fs::write(&p, serde_json::to_string_pretty(v)?)
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// Creates the parent folder of an output file.
pub fn ensure_parent(path: &std::path::Path) -> anyhow::Result<()> {
    if let Some(p) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(p).map_err(|e| anyhow::anyhow!("{}: cannot create folder: {e}", p.display()))?;
    }
    Ok(())
}

/// The largest render side, in pixels.
pub const MAX_RENDER_SIDE: u32 = 16384;

/// Refuses, before rendering, a `w x h` view out of 1..=16384 pixels a side
/// or whose buffers (`bytes_per_pixel` each) would not fit in memory.
pub fn check_render_size(w: u32, h: u32, bytes_per_pixel: u64) -> anyhow::Result<()> {
    if w == 0 || h == 0 || w > MAX_RENDER_SIDE || h > MAX_RENDER_SIDE {
        anyhow::bail!("render size {w}x{h} is out of range (1..={MAX_RENDER_SIDE} a side)");
    }
    ngp::core::mem::check_fits(&format!("a {w}x{h} render"), w as u64 * h as u64 * bytes_per_pixel)
        .map_err(anyhow::Error::msg)
}

pub fn fmt_bytes(b: u64) -> String {
    format!("{:.1} MiB", b as f64 / (1 << 20) as f64)
}

pub fn default_out() -> PathBuf {
    PathBuf::from("run")
}
