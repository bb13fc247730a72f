//! Typed progress messages and training budgets, shared by every trainer
//! and consumed by the CLI's progress bar and the viewer alike.

use serde::Serialize;

/// A report from a trainer.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Progress {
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
/// whichever comes first (at least one must be set).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    pub steps: Option<u32>,
    pub seconds: Option<f64>,
}

impl Budget {
    pub fn done(&self, steps: u32, seconds: f64) -> bool {
        self.steps.is_some_and(|s| steps >= s) || self.seconds.is_some_and(|s| seconds >= s)
    }
}
