//! Typed progress messages and training budgets, shared by every trainer
//! and consumed by the CLI's progress bar and the viewer alike.

use std::sync::atomic::{AtomicBool, Ordering};

use serde::Serialize;

/// A report from a trainer.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Progress {
    /// The trainer's step count at the report (steps taken over its whole life,
    /// including those before this `train` call).
    pub step: u32,
    /// Training loss of the last step (mean over the batch).
    pub loss: f64,
    /// PSNR of the last step's batch, from its mean squared error.
    pub psnr: f64,
    /// Training throughput since the last report.
    pub samples_per_sec: f64,
    /// Seconds spent training so far (evaluations excluded).
    pub elapsed_s: f64,
    /// Current learning rate of the hash tables.
    pub learning_rate: f64,
    /// The last report of a `train` call.
    pub finished: bool,
    /// SDF: running estimate of the intersection over union of inside/outside.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iou: Option<f64>,
}

/// When training stops: after `steps` steps or `seconds` of training,
/// whichever comes first (at least one must be set), or at the first step
/// after `stop` is set (an interrupted run: the CLI sets it on Ctrl-C).
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    /// Stop after this many steps of the `train` call (not counting steps taken
    /// before it).
    pub steps: Option<u32>,
    /// Stop after this many seconds of training in the `train` call (time spent in
    /// progress callbacks and evaluations excluded).
    pub seconds: Option<f64>,
    /// Set from another thread or a signal handler to end training early.
    pub stop: Option<&'static AtomicBool>,
}

impl Budget {
    /// `steps` steps.
    pub fn steps(steps: u32) -> Self {
        Self { steps: Some(steps), seconds: None, stop: None }
    }

    /// `seconds` of training.
    pub fn seconds(seconds: f64) -> Self {
        Self { steps: None, seconds: Some(seconds), stop: None }
    }

    /// Whether training is over after `steps` steps and `seconds` of it.
    pub fn done(&self, steps: u32, seconds: f64) -> bool {
        self.steps.is_some_and(|s| steps >= s) || self.seconds.is_some_and(|s| seconds >= s) || self.stopped()
    }

    /// Whether `stop` has been set.
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::Relaxed))
    }
}
