//! What a training run tells its front end: typed events (a reported
//! step with its batch statistics, an evaluation, a snapshot written, a
//! warning, the run's end and its reason), filled the same way by both backends and every primitive. No
//! statistic reaches a front end as a string to parse.

use std::path::{Path, PathBuf};

use ngp_core::progress::Progress;
use ngp_core::snapshot::Snapshot;

use crate::trainer::Result;

/// What [`crate::Trainer::train`] calls with each event, and a way to
/// snapshot the model as it is when the event is made.
pub type ReportFn<'a> = dyn FnMut(Event, &mut dyn FnMut() -> Result<Snapshot>) + 'a;

/// One event of a training run, in order: the reported steps (with
/// warnings among them), then once [`Event::Stopped`].
#[derive(Clone, Copy, Debug)]
pub enum Event<'a> {
    /// A reported step: its progress (loss, PSNR, samples per second, the
    /// SDF's IoU) and its batch.
    Step(&'a Progress, &'a BatchStats),
    /// A warning about the run with what to do about it (a NeRF whose
    /// training PSNR says its cube misses the scene: `nerf::health`), at
    /// most once per kind in a trainer's life.
    Warning(&'a str),
    /// A periodic evaluation ([`crate::Trainer::set_evaluations`]) of the
    /// model at a reported step, made after that step's [`Event::Step`].
    Evaluated(&'a crate::evaluate::Evaluation),
    /// A periodic snapshot ([`crate::Trainer::set_snapshots`]) was written,
    /// at this step.
    SnapshotWritten {
        /// The step it holds.
        step: u32,
        /// Where it was written.
        path: &'a Path,
    },
    /// The `train` call ended without an error, and why.
    Stopped(StopReason),
}

impl<'a> Event<'a> {
    /// The step's progress and batch, when this is a reported step.
    pub fn step(&self) -> Option<(&'a Progress, &'a BatchStats)> {
        match *self {
            Event::Step(p, b) => Some((p, b)),
            _ => None,
        }
    }
}

/// Snapshots written every `every` reported steps during training
/// (`--snapshot-every`), atomically, each with its training seconds; the
/// first failure stops them and is `train`'s error once the run ends.
#[derive(Debug)]
pub(crate) struct Snapshots {
    pub every: u32,
    pub path: PathBuf,
    pub failed: Option<crate::Error>,
}

impl Snapshots {
    /// Writes the snapshot of the reported step `p` when one is due; true when written.
    pub fn save_due(&mut self, p: &Progress, snapshot: &mut dyn FnMut() -> Result<Snapshot>) -> bool {
        let due = self.every > 0 && p.step.is_multiple_of(self.every) && !p.finished && self.failed.is_none();
        if !due {
            return false;
        }
        match snapshot().and_then(|s| Ok(s.with_train_seconds(p.elapsed_s).save(&self.path)?)) {
            Ok(()) => true,
            Err(e) => {
                self.failed = Some(e);
                false
            }
        }
    }
}

/// Why a `train` call ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// Its budget of steps or seconds was spent.
    BudgetSpent,
    /// The budget's stop flag was raised (Ctrl-C, a front end's stop).
    Interrupted,
}

/// A reported step's batch, as both backends fill it: a NeRF step's rays,
/// samples composited and marched per ray, its distortion and proposal
/// losses, the occupancy grid's occupied fraction and the field
/// evaluations. Every field is `None` for images and SDFs
/// (their reports carry loss, PSNR and IoU in [`Progress`]). Its `Display`
/// is the CLI's batch column (`256 rays/step  12.3 samples/ray  occupancy 4.1%`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BatchStats {
    /// Rays in the step.
    pub rays: Option<usize>,
    /// Samples composited and back-propagated per ray.
    pub samples_per_ray: Option<f64>,
    /// Samples marched per ray (the occupancy sampler's density pass runs over them).
    pub marched_per_ray: Option<f64>,
    /// The step's distortion loss (its weight applied; 0 without one).
    pub distortion_loss: Option<f64>,
    /// The step's proposal loss (the proposal sampler; 0 otherwise).
    pub proposal_loss: Option<f64>,
    /// The occupancy grid's occupied fraction in [0, 1] (the occupancy sampler).
    pub occupancy: Option<f64>,
    /// The step's main-field evaluations: the occupancy sampler's density
    /// pass over every marched sample plus the full field over the kept
    /// ones; the other samplers' kept samples (`nerf::step::field_evals`).
    pub field_evals: Option<u64>,
}

impl BatchStats {
    /// A NeRF step's statistics with `sampler` (the occupancy with the
    /// occupancy sampler).
    pub fn of_nerf(st: &ngp_core::nerf::trainer::StepStats, sampler: &ngp_core::nerf::sampler::Sampler) -> Self {
        let per_ray = |v: u64| v as f64 / st.rays.max(1) as f64;
        Self {
            rays: Some(st.rays),
            samples_per_ray: Some(per_ray(st.samples_used)),
            marched_per_ray: Some(per_ray(st.samples_marched)),
            distortion_loss: Some(st.distortion_loss),
            proposal_loss: Some(st.proposal_loss),
            occupancy: sampler.marches_grid().then_some(st.occupancy),
            field_evals: Some(ngp_core::nerf::step::field_evals(sampler, st.samples_marched, st.samples_used)),
        }
    }
}

impl std::fmt::Display for BatchStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        if let (Some(r), Some(s)) = (self.rays, self.samples_per_ray) {
            parts.push(format!("{r} rays/step  {s:.1} samples/ray"));
        }
        if let Some(o) = self.occupancy {
            parts.push(format!("occupancy {:.1}%", o * 100.0));
        }
        f.write_str(&parts.join("  "))
    }
}
