//! The rules of NeRF training that both backends follow, written once:
//! when the occupancy grid is updated, how the first batch is sized, how
//! the batch adapts to the samples rays use and how it is rounded, and how
//! a training pixel's target is composited onto its background. The CPU
//! trainer ([`super::trainer::NerfTrainer`]) and the GPU one
//! (`ngp_wgsl::nerf_train::GpuNerfTrainer`) call these; neither restates
//! them. (Which cells a grid update draws is [`super::occupancy::UpdateCounts`]
//! and `OccupancyGrid::update_cells`, mirrored by the GPU's `grid_cells`
//! kernel and checked by a parity test.)

use super::model::NerfModel;
use super::sampler::{Stage1, sample_rays};
use super::scene::Scene;
use crate::rng::Pcg32;

/// The occupancy grid is updated before every step whose index is a
/// multiple of this (instant-ngp: every 16 steps).
pub const GRID_UPDATE_EVERY: u32 = 16;

/// Rays of a step are rounded up to a multiple of this (the CPU's rays per
/// worker task; the GPU kernels take any count).
pub const RAY_MULTIPLE: usize = 32;

/// Fewest rays a step trains (unless `rays_per_step` says otherwise).
pub const MIN_RAYS: usize = 256;

/// Most rays a step trains.
pub const MAX_RAYS: usize = 1 << 20;

/// Rays of the probe that sizes the first batch.
pub const PROBE_RAYS: usize = 256;

/// Whether the step about to run (index `step`) starts with an
/// occupancy-grid update (occupancy sampler only).
pub fn grid_update_due(step: u32) -> bool {
    step.is_multiple_of(GRID_UPDATE_EVERY)
}

/// A training pixel's target colour: the image's straight-alpha RGBA
/// `px` composited onto the ray's background `bg` (black for images without
/// alpha, whose alpha is 1).
#[inline]
pub fn target_on_background(px: [f32; 4], bg: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|k| px[k] * px[3] + bg[k] * (1.0 - px[3]))
}

/// A training ray: a random image, a random pixel, a random point in it;
/// (image, x, y, ray). The CPU's draw; the GPU's `gen_rays` draws the same
/// way from its own hash (checked by the ray-generation parity test).
pub fn training_ray(scene: &Scene, rng: &mut Pcg32) -> (usize, u32, u32, super::camera::Ray) {
    let im = rng.below(scene.images.len() as u32) as usize;
    let (img, fr) = (&scene.images[im], &scene.frames[im]);
    // A masked frame draws among the pixels its mask keeps.
    let (x, y) = match scene.masks.get(im).and_then(Option::as_ref) {
        None => (rng.below(img.width), rng.below(img.height)),
        Some(keep) => {
            let p = keep[rng.below(keep.len() as u32) as usize];
            (p % img.width, p / img.width)
        }
    };
    (im, x, y, super::camera::ray(fr, &fr.intrinsics, x as f32 + rng.next_f32(), y as f32 + rng.next_f32()))
}

/// The ray batch of each step: adapted so a step holds about
/// `target_samples` used samples (those composited and back-propagated),
/// from running means of the samples each ray used and marched. Both
/// backends feed it their step's counts and take its next batch.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RayBatch {
    /// Running mean of the samples a ray used (0: no step measured yet).
    pub used_per_ray: f64,
    /// Running mean of the samples a ray marched (density pass included).
    pub marched_per_ray: f64,
}

impl RayBatch {
    /// Records a step of `rays` rays that used `used` and marched `marched` samples.
    pub fn observe(&mut self, rays: usize, used: u64, marched: u64) {
        let n = rays.max(1) as f64;
        self.used_per_ray = running_mean(self.used_per_ray, (used as f64 / n).max(1.0));
        self.marched_per_ray = running_mean(self.marched_per_ray, (marched as f64 / n).max(1.0));
    }

    /// The rays of the next step for `target_samples` used samples, at
    /// most `max_rays`, and at most what keeps the marched samples within
    /// `capacity` (the device's sample buffers; `None` on the CPU).
    pub fn next(&self, target_samples: u64, max_rays: usize, capacity: Option<usize>) -> usize {
        let fit = capacity.map_or(f64::INFINITY, |c| 0.9 * c as f64 / self.marched_per_ray.max(1.0));
        nerf_rays(target_samples, self.used_per_ray, fit, max_rays)
    }
}

/// An exponential moving average of a per-step quantity: the first value
/// as it is, then 0.9 of the old plus 0.1 of the new (`old == 0` is "none yet").
pub fn running_mean(old: f64, new: f64) -> f64 {
    if old == 0.0 { new } else { 0.9 * old + 0.1 * new }
}

/// The rays of a step: about `target_samples` samples at `samples_per_ray`,
/// at most `fit`, clamped to [[`MIN_RAYS`], `max_rays`] and rounded up to a
/// multiple of [`RAY_MULTIPLE`], never above `max_rays` (which wins when
/// it is below `MIN_RAYS`).
pub fn nerf_rays(target_samples: u64, samples_per_ray: f64, fit: f64, max_rays: usize) -> usize {
    let r = (target_samples as f64 / samples_per_ray).min(fit) as usize;
    (r.clamp(MIN_RAYS.min(max_rays), max_rays).div_ceil(RAY_MULTIPLE) * RAY_MULTIPLE).min(max_rays)
}

/// The rays of a first step, before any step has measured samples per ray:
/// marching is cheap, so [`PROBE_RAYS`] rays drawn as training draws them
/// (with `seed`) are sampled through the model's grid (not evaluated) and
/// the batch sized to about `target_samples` from their marched samples;
/// `capacity` as in [`RayBatch::next`]. (A fresh occupancy grid marches
/// ~270 samples a ray on lego: a fixed 4096 rays were 1.1M samples, a 3 s
/// first step on a 2-core CPU, 17x the target.)
pub fn first_rays(model: &NerfModel, scene: &Scene, seed: u64, max_rays: usize, capacity: Option<usize>) -> usize {
    let mut rng = Pcg32::new(seed, 0x9b0b);
    let rays: Vec<_> = (0..PROBE_RAYS).map(|_| training_ray(scene, &mut rng).3).collect();
    let (mut marched, mut offsets) = (Vec::new(), Vec::new());
    let mut st = Stage1::default();
    st.no_grad = true;
    sample_rays(model, &rays, Some(&mut rng), &mut marched, &mut offsets, &mut st);
    let spr = (marched.len() as f64 / PROBE_RAYS as f64).max(1.0);
    let fit = capacity.map_or(f64::INFINITY, |c| 0.9 * c as f64 / spr);
    nerf_rays(model.config.target_samples as u64, spr, fit, max_rays)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_are_clamped_and_rounded() {
        assert_eq!(nerf_rays(1 << 16, 64.0, f64::INFINITY, MAX_RAYS), 1024);
        assert_eq!(nerf_rays(1 << 16, 1000.0, f64::INFINITY, MAX_RAYS), MIN_RAYS);
        assert_eq!(nerf_rays(1 << 16, 60.0, f64::INFINITY, MAX_RAYS), 1120); // 1092 rounded up
        assert_eq!(nerf_rays(1 << 16, 60.0, 500.0, MAX_RAYS), 512);
        assert_eq!(nerf_rays(1 << 30, 1.0, f64::INFINITY, 1000), 1000);
        // A device whose buffers hold fewer than MIN_RAYS rays.
        assert_eq!(nerf_rays(1 << 16, 10.0, f64::INFINITY, 64), 64);
        assert_eq!(running_mean(0.0, 5.0), 5.0);
        assert_eq!(running_mean(10.0, 20.0), 11.0);
    }

    #[test]
    fn the_batch_follows_the_running_mean() {
        let mut b = RayBatch::default();
        assert_eq!(b, RayBatch::default());
        b.observe(1000, 64_000, 128_000);
        assert_eq!((b.used_per_ray, b.marched_per_ray), (64.0, 128.0));
        assert_eq!(b.next(1 << 16, MAX_RAYS, None), 1024);
        // The capacity binds: 90% of 2^16 marched samples at 128 a ray.
        assert_eq!(b.next(1 << 16, MAX_RAYS, Some(1 << 16)), 480);
        b.observe(1000, 32_000, 32_000);
        assert!((b.used_per_ray - 60.8).abs() < 1e-9);
    }

    #[test]
    fn grid_updates_every_16_steps_from_the_first() {
        let due: Vec<u32> = (0..40).filter(|&s| grid_update_due(s)).collect();
        assert_eq!(due, [0, 16, 32]);
    }

    #[test]
    fn targets_composite_straight_alpha() {
        assert_eq!(target_on_background([1.0, 0.5, 0.0, 1.0], [0.2; 3]), [1.0, 0.5, 0.0]);
        assert_eq!(target_on_background([1.0, 0.5, 0.0, 0.0], [0.2, 0.3, 0.4]), [0.2, 0.3, 0.4]);
        let t = target_on_background([1.0, 0.0, 0.0, 0.5], [0.0, 0.0, 1.0]);
        assert_eq!(t, [0.5, 0.0, 0.5]);
    }
}
