//! One NeRF training step, written once for both backends: the order of a
//! step's ops and the rules around them (the grid-update cadence, the
//! first batch's probe, the batch's adaptation to the samples rays use).
//! A backend implements the ops ([`NerfOps`]): the CPU trainer
//! ([`super::trainer::NerfTrainer`]) and the GPU one
//! (`ngp_wgsl::nerf_train::GpuNerfTrainer`); [`NerfSchedule::step`] runs
//! them. Parity tests call the same ops one by one.

use super::model::NerfConfig;
use super::sampler::Sampler;
use super::schedule::{RayBatch, grid_update_due};

/// The counts of one step's batch, as a backend reports them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BatchCounts {
    /// Rays in the step.
    pub rays: usize,
    /// Samples composited and back-propagated.
    pub used: u64,
    /// Samples marched.
    pub marched: u64,
}

/// The main-field evaluations of samples marched and kept (used): the
/// occupancy sampler's density pass over every marched sample, then the
/// full field over the kept ones; the other samplers the full field only.
pub fn field_evals(sampler: &Sampler, marched: u64, kept: u64) -> u64 {
    if sampler.marches_grid() { marched + kept } else { kept }
}

/// A run's march counters, from its totals, filled the same way by both
/// backends (`ngp train --json`, `ngp bench nerf --json`): samples marched
/// per training ray, density evaluations per kept sample (the occupancy
/// sampler's density pass runs over every marched sample; the other
/// samplers have none) and samples kept per ray.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct MarchCounters {
    /// Samples marched per training ray.
    pub marched_samples_per_ray: f64,
    /// Density-pass evaluations per sample kept (0 without a density pass).
    pub density_evals_per_kept_sample: f64,
    /// Samples composited and back-propagated per training ray.
    pub kept_samples_per_ray: f64,
}

impl MarchCounters {
    /// The counters of `rays` training rays that marched `marched` samples and kept `kept` with `sampler`.
    pub fn of(sampler: &Sampler, rays: u64, marched: u64, kept: u64) -> Self {
        let density = if sampler.marches_grid() { marched } else { 0 };
        Self {
            marched_samples_per_ray: marched as f64 / rays.max(1) as f64,
            density_evals_per_kept_sample: density as f64 / kept.max(1) as f64,
            kept_samples_per_ray: kept as f64 / rays.max(1) as f64,
        }
    }
}

/// The ops of a batch of training rays, in the order [`train_rays`] runs
/// them: draw the rays, sample them (the step's sampler,
/// [`super::step_sampler`]: placing, the density pass and the early stop,
/// the kept samples gathered ray after ray), the field forward with
/// compositing and the losses, the backward pass into the gradient. The
/// CPU runs them per worker task of 32 rays (the ops fused on a task's
/// data, which stays in the cache; `trainer::TaskOps`), the GPU over the
/// whole batch (each op its kernels, recorded into the step's one
/// submission; `ngp_wgsl::nerf_step`).
pub trait RayOps {
    /// What an op can fail with.
    type Error;
    /// Draws the rays: a random image, pixel and point in it each, its
    /// target colour on its background.
    fn draw_rays(&mut self) -> Result<(), Self::Error>;
    /// Samples the rays with the step's sampler and gathers the kept samples.
    fn sample_rays(&mut self) -> Result<(), Self::Error>;
    /// The field forward on the kept samples, compositing each ray onto its
    /// background, the photometric loss against its target and the
    /// distortion loss, back through compositing.
    fn forward_loss(&mut self) -> Result<(), Self::Error>;
    /// The field's backward pass into the gradient; the proposal sampler's
    /// loss and its networks' backward.
    fn backward(&mut self) -> Result<(), Self::Error>;
}

/// A batch of rays through its ops, in order: written once for both
/// backends ([`RayOps`]).
pub fn train_rays<O: RayOps>(ops: &mut O) -> Result<(), O::Error> {
    ops.draw_rays()?;
    ops.sample_rays()?;
    ops.forward_loss()?;
    ops.backward()
}

/// The ops of a NeRF training step on one backend.
pub trait NerfOps {
    /// What an op can fail with.
    type Error;

    /// The backend's run of the rules ([`NerfSchedule`]), kept with it.
    fn schedule(&mut self) -> &mut NerfSchedule;

    /// One training step: [`NerfSchedule::step`] with this backend's
    /// schedule. Returns the step's rays.
    fn scheduled_step(&mut self) -> Result<usize, Self::Error>
    where
        Self: Sized,
    {
        let mut schedule = std::mem::take(self.schedule());
        let r = schedule.step(self);
        *self.schedule() = schedule;
        r
    }

    /// The model's configuration (sampler, batch, optimiser).
    fn config(&self) -> &NerfConfig;

    /// Steps taken so far: the index of the next step.
    fn steps(&self) -> u32;

    /// The most rays one step holds, and the samples one step can march
    /// when that is bounded (a device's buffers).
    fn batch_limits(&self) -> (usize, Option<usize>);

    /// Rays of the first step: the shared probe
    /// ([`super::schedule::first_rays`]) of this backend's model.
    fn probe_rays(&self, max_rays: usize, capacity: Option<usize>) -> usize;

    /// The counts of an earlier step that arrived since the last call
    /// (a backend whose counts come back asynchronously; others `None`).
    fn arrived_counts(&mut self) -> Result<Option<BatchCounts>, Self::Error>;

    /// One occupancy-grid update.
    fn update_grid(&mut self) -> Result<(), Self::Error>;

    /// Step `step`'s batch of `n_rays` training rays through its ops
    /// ([`train_rays`] over the backend's [`RayOps`]): drawn, sampled, the
    /// field forward, compositing with the loss and the backward pass into
    /// the gradient. Returns the batch's counts when they are known now.
    fn train_rays(&mut self, step: u32, n_rays: usize) -> Result<Option<BatchCounts>, Self::Error>;

    /// The optimiser's step on the gradient of [`NerfOps::train_rays`];
    /// ends the step (the step count advances).
    fn optimize(&mut self, step: u32) -> Result<(), Self::Error>;
}

/// The rules of a NeRF training run across steps: the ray batch's
/// running means and the next step's rays.
#[derive(Clone, Debug, Default)]
pub struct NerfSchedule {
    batch: RayBatch,
    /// Rays of the next step once known (the probe's, then adapted).
    next_rays: Option<usize>,
}

impl NerfSchedule {
    /// Runs one training step on `ops`: counts that have arrived adapt the
    /// batch; an occupancy-grid update when due (occupancy sampler); the
    /// batch of rays (the configured `rays_per_step`, else the first
    /// step's probe, then the adapted batch); the optimiser. Returns the
    /// step's rays.
    pub fn step<B: NerfOps>(&mut self, ops: &mut B) -> Result<usize, B::Error> {
        if let Some(c) = ops.arrived_counts()? {
            self.observe(ops, c);
        }
        let step = ops.steps();
        if ops.config().sampler.marches_grid() && grid_update_due(step) {
            ops.update_grid()?;
        }
        let n_rays = self.rays(ops);
        if let Some(c) = ops.train_rays(step, n_rays)? {
            self.observe(ops, c);
        }
        ops.optimize(step)?;
        Ok(n_rays)
    }

    /// Rays of the next step on `ops`.
    pub fn rays<B: NerfOps>(&mut self, ops: &B) -> usize {
        let (max_rays, capacity) = ops.batch_limits();
        let n = match ops.config().rays_per_step {
            Some(r) => (r as usize).max(1),
            None => *self.next_rays.get_or_insert_with(|| ops.probe_rays(max_rays, capacity)),
        };
        n.min(max_rays)
    }

    /// Feeds a step's counts to the batch rule.
    fn observe<B: NerfOps>(&mut self, ops: &B, c: BatchCounts) {
        self.batch.observe(c.rays, c.used, c.marched);
        let (max_rays, capacity) = ops.batch_limits();
        self.next_rays = Some(self.batch.next(ops.config().target_samples as u64, max_rays, capacity));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::convert::Infallible;

    /// A backend that records the ops called and reports fixed counts,
    /// now or (`late`) at the start of the step after next, as a device's
    /// asynchronous read may.
    struct Log {
        config: NerfConfig,
        step: u32,
        late: bool,
        pending: Vec<BatchCounts>,
        calls: Vec<String>,
        schedule: NerfSchedule,
    }

    impl NerfOps for Log {
        type Error = Infallible;
        fn schedule(&mut self) -> &mut NerfSchedule {
            &mut self.schedule
        }
        fn config(&self) -> &NerfConfig {
            &self.config
        }
        fn steps(&self) -> u32 {
            self.step
        }
        fn batch_limits(&self) -> (usize, Option<usize>) {
            (1 << 16, Some(1 << 20))
        }
        fn probe_rays(&self, _: usize, _: Option<usize>) -> usize {
            1000
        }
        fn arrived_counts(&mut self) -> Result<Option<BatchCounts>, Infallible> {
            Ok(if self.pending.len() >= 2 { Some(self.pending.remove(0)) } else { None })
        }
        fn update_grid(&mut self) -> Result<(), Infallible> {
            self.calls.push(format!("grid {}", self.step));
            Ok(())
        }
        fn train_rays(&mut self, step: u32, n: usize) -> Result<Option<BatchCounts>, Infallible> {
            self.calls.push(format!("rays {step} {n}"));
            // 10 samples used a ray, 40 marched.
            let c = BatchCounts { rays: n, used: 10 * n as u64, marched: 40 * n as u64 };
            if self.late {
                self.pending.push(c);
                return Ok(None);
            }
            Ok(Some(c))
        }
        fn optimize(&mut self, step: u32) -> Result<(), Infallible> {
            self.calls.push(format!("adam {step}"));
            self.step += 1;
            Ok(())
        }
    }

    fn run(late: bool, steps: u32) -> Vec<String> {
        let config = NerfConfig { target_samples: 1 << 16, ..NerfConfig::for_aabb_scale(1.0) };
        let mut ops =
            Log { config, step: 0, late, pending: Vec::new(), calls: Vec::new(), schedule: Default::default() };
        for _ in 0..steps {
            let Ok(_) = ops.scheduled_step();
        }
        ops.calls
    }

    #[test]
    fn a_step_updates_the_grid_when_due_then_trains_then_optimises() {
        let calls = run(false, 17);
        assert_eq!(calls[..4], ["grid 0", "rays 0 1000", "adam 0", "rays 1 6560"]);
        assert_eq!(calls.iter().filter(|c| c.starts_with("grid")).count(), 2);
        assert_eq!(calls[calls.len() - 3..], ["grid 16", "rays 16 6560", "adam 16"]);
    }

    #[test]
    fn late_counts_keep_the_probe_until_they_arrive() {
        // 2^16 / 10 samples a ray, rounded up to 32.
        let calls = run(true, 3);
        let rays: Vec<&String> = calls.iter().filter(|c| c.starts_with("rays")).collect();
        assert_eq!(rays, ["rays 0 1000", "rays 1 1000", "rays 2 6560"]);
    }
}
