//! The NeRF trainer on the CPU. One step:
//! 1. sample rays (random image, pixel, sub-pixel offset; a random
//!    background colour per ray when the images have alpha),
//! 2. sample them ([`super::sampler`]): march through the occupancy grid
//!    (jittered start), or stratified uniform samples, or the proposal
//!    network's two stages,
//! 3. occupancy sampler: find where each ray's transmittance falls below
//!    1e-4 with a density-only pass, and keep only those samples (compaction),
//! 4. field forward + compositing + loss + backward on the kept samples;
//!    with the proposal sampler, the proposal loss and its backward too,
//! 5. Adam (one per network); every 16 steps an occupancy-grid update.
//!
//! The ray batch adapts so a step holds about `target_samples` samples
//! (the first step's from a probe of marched rays).

use super::model::{NerfConfig, NerfModel};
use super::occupancy::cell_point;
use super::ops::{LossScratch, SampleBatch, distortion, photometric, proposal};
use super::sampler::Sampler;
use super::scene::Scene;
use super::schedule::{MAX_RAYS, RAY_MULTIPLE, first_rays, target_on_background, training_ray};
use super::step::{BatchCounts, MarchCounters, NerfOps, NerfSchedule, RayOps, field_evals, train_rays};
pub use super::step_sampler::kept_samples;
use super::step_sampler::{Samples, StepSampler};
use crate::adam::{Adam, ParamGroup};
use crate::field::NerfScratch;
use crate::field_block::step_by_level;
use crate::image_io::mse_to_psnr;
use crate::parallel::{CHUNK, SyncSlice, Workers};
use crate::progress::{Budget, Progress};
use crate::rng::Pcg32;
use crate::train::{ImmediateStats, StepReport};
use std::convert::Infallible;

/// Rays per worker task (the batch is a multiple of it).
const RAYS_PER_TASK: usize = RAY_MULTIPLE;

/// What every task of a step reads: the model, the training views, and
/// the step's sampler.
struct StepInputs<'a> {
    model: &'a NerfModel,
    scene: &'a Scene,
    sampler: StepSampler,
}

/// The kept samples of a task, ray after ray, as the loss ops read them.
#[derive(Default)]
struct Kept {
    pos: Vec<f32>,
    /// Their encodings, when the density pass kept them.
    enc: Vec<f32>,
    dir: Vec<f32>,
    dt: Vec<f32>,
    t: Vec<f32>,
}

/// One worker's scratch for a NeRF step.
#[derive(Default)]
pub(crate) struct NerfWork {
    train: NerfScratch,
    /// The sampler's output and state.
    samples: Samples,
    kept: Kept,
    targets: Vec<[f32; 3]>,
    bgs: Vec<[f32; 3]>,
    rays: Vec<super::camera::Ray>,
    prop_grad: Vec<Vec<f32>>,
    losses: LossScratch,
    prop_loss: f64,
    dist_loss: f64,
    mse: f64,
    marched_total: u64,
    used_total: u64,
    /// The step's trained samples so far, for the grid's backward by level
    /// in Adam's step ([`crate::field_block::fill_level`]): positions and
    /// dL/d encoding, task after task.
    fill_pos: Vec<f32>,
    fill_d_enc: Vec<f32>,
}

impl NerfWork {
    /// Draws `len` training rays: each one's ray, target and background (a
    /// random colour when the images have alpha, else black).
    fn draw_rays(&mut self, scene: &Scene, rng: &mut Pcg32, len: usize) {
        self.rays.clear();
        self.targets.clear();
        self.bgs.clear();
        for _ in 0..len {
            let (im, x, y, r) = training_ray(scene, rng);
            let px = scene.images[im].pixel(x, y);
            let bg = if scene.has_alpha { [rng.next_f32(), rng.next_f32(), rng.next_f32()] } else { [0.0; 3] };
            self.targets.push(target_on_background(px, bg));
            self.bgs.push(bg);
            self.rays.push(r);
        }
    }

    /// Gathers the kept samples' positions, directions, intervals and
    /// distances, ray after ray, and their encodings where the march kept
    /// them (`enc_all`, `ne` floats a sample).
    fn gather_kept(&mut self, ne: usize) {
        let (k, s) = (&mut self.kept, &self.samples);
        k.pos.clear();
        k.dir.clear();
        k.dt.clear();
        k.t.clear();
        k.enc.clear();
        let with_enc = !s.enc_all.is_empty();
        debug_assert!(!with_enc || s.enc_all.len() == s.marched.len() * ne);
        for ri in 0..self.rays.len() {
            for &j in &s.keep[s.kept_off[ri]..s.kept_off[ri + 1]] {
                if with_enc {
                    k.enc.extend_from_slice(&s.enc_all[j * ne..(j + 1) * ne]);
                }
                k.pos.extend_from_slice(&s.pos[j * 3..j * 3 + 3]);
                k.dir.extend_from_slice(&self.rays[ri].dir);
                k.dt.push(s.marched[j].1);
                k.t.push(s.marched[j].0);
            }
        }
    }
}

/// The kept samples of a task as a batch for the loss ops.
fn sample_batch<'a>(
    k: &'a Kept,
    ray_start: &'a [usize],
    bg: &'a [[f32; 3]],
    target: &'a [[f32; 3]],
) -> SampleBatch<'a> {
    SampleBatch {
        pos: &k.pos,
        dirs: &k.dir,
        dt: &k.dt,
        t: &k.t,
        ray_start,
        bg,
        target,
        enc: (!k.enc.is_empty()).then_some(&k.enc[..]),
    }
}

/// One worker task of a step as the shared ray ops ([`RayOps`], run by
/// [`train_rays`]): `len` rays drawn, sampled, and trained on (the
/// photometric loss, the distortion and proposal losses when set); the
/// main field's gradient is added to `grad`.
struct TaskOps<'a> {
    at: &'a StepInputs<'a>,
    wk: &'a mut NerfWork,
    rng: Pcg32,
    len: usize,
    /// The step's rays (each value's gradient is scaled by its count).
    batch: usize,
    grad: &'a mut [f32],
    /// The task's loss sum.
    loss: f64,
}

impl RayOps for TaskOps<'_> {
    type Error = Infallible;

    fn draw_rays(&mut self) -> Result<(), Infallible> {
        self.wk.draw_rays(self.at.scene, &mut self.rng, self.len);
        Ok(())
    }

    fn sample_rays(&mut self) -> Result<(), Infallible> {
        let (model, wk) = (self.at.model, &mut *self.wk);
        let m = self.at.sampler.sample(model, &wk.rays, &mut self.rng, &mut wk.samples);
        wk.gather_kept(model.field.grid().n_output_dims());
        wk.marched_total += m as u64;
        wk.used_total += wk.samples.keep.len() as u64;
        Ok(())
    }

    fn forward_loss(&mut self) -> Result<(), Infallible> {
        let (model, wk, batch) = (self.at.model, &mut *self.wk, self.batch);
        let b = sample_batch(&wk.kept, &wk.samples.kept_off, &wk.bgs, &wk.targets);
        debug_assert_eq!(b.rays(), self.len);
        // No corners kept for a backward: the grid's backward recomputes them.
        wk.train.grid.no_grad = true;
        let sums = photometric(model, &b, 1.0 / (batch * 3) as f32, &mut wk.train);
        let lambda = model.config.distortion_weight;
        if lambda > 0.0 {
            wk.dist_loss += distortion(&b, lambda, batch, &mut wk.train, &mut wk.losses);
        }
        wk.mse += sums.mse;
        self.loss += sums.loss;
        Ok(())
    }

    fn backward(&mut self) -> Result<(), Infallible> {
        let (model, wk) = (self.at.model, &mut *self.wk);
        // The networks' backward here; the grid's runs by level inside
        // Adam's step, over every worker's samples (crate::field_block).
        let d_enc = model.field.backward_networks(&model.params, self.grad, &mut wk.train);
        wk.fill_d_enc.extend_from_slice(d_enc);
        wk.fill_pos.extend_from_slice(&wk.kept.pos);
        if let Sampler::Proposal(pc) = model.config.sampler {
            let scale = pc.loss_weight / self.batch as f32;
            let b = sample_batch(&wk.kept, &wk.samples.kept_off, &wk.bgs, &wk.targets);
            let (s, st, g, x) = (&wk.train, &mut wk.samples.stage1, &mut wk.prop_grad, &mut wk.losses);
            wk.prop_loss += proposal(model, &b, scale, s, st, g, x);
        }
        Ok(())
    }
}

/// Statistics of one step.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepStats {
    /// The total loss minimised (photometric plus the weighted extra terms).
    pub loss: f64,
    /// Mean squared error of the composited colours against their targets.
    pub mse: f64,
    /// Rays in the step.
    pub rays: usize,
    /// Samples marched (every step the marcher took, empty ones excluded).
    pub samples_marched: u64,
    /// Samples composited and back-propagated (before the early stop).
    pub samples_used: u64,
    /// The proposal loss (proposal sampler).
    pub proposal_loss: f64,
    /// The distortion loss (when its weight is set).
    pub distortion_loss: f64,
    /// The occupancy grid's occupied fraction in [0, 1] after the step's
    /// grid update (every cascade's cells; both backends).
    pub occupancy: f64,
}

/// The CPU NeRF trainer: draws rays from the scene's training views,
/// marches them, composites and back-propagates, and steps Adam. It is the
/// CPU's [`NerfOps`]; its steps follow the shared [`NerfSchedule`].
pub struct NerfTrainer {
    /// The model being trained (field, occupancy grid, proposal networks).
    pub model: NerfModel,
    /// The training views.
    pub scene: Scene,
    /// Adam over the main field's parameters.
    pub adam: Adam,
    groups: Vec<ParamGroup>,
    workers: Workers<NerfWork>,
    seed: u64,
    /// The shared rules across steps (the ray batch).
    schedule: NerfSchedule,
    /// The statistics of the last step's batch.
    last: StepStats,
    grid_rng: Pcg32,
    /// Adam of each proposal network (proposal sampler).
    pub prop_adam: Vec<Adam>,
    /// Rays drawn so far.
    pub total_rays: u64,
    /// Main-field evaluations so far, density-only passes included.
    pub total_field_evals: u64,
    /// Samples composited and back-propagated so far.
    pub total_samples_used: u64,
    /// Samples marched so far.
    pub total_samples_marched: u64,
}

impl NerfTrainer {
    /// The march counters of the training so far.
    pub fn march_counters(&self) -> MarchCounters {
        let (rays, marched, kept) = (self.total_rays, self.total_samples_marched, self.total_samples_used);
        MarchCounters::of(&self.model.config.sampler, rays, marched, kept)
    }

    /// A trainer of `model` on `scene`, its ray draws seeded by `seed`.
    /// Fails, before allocating its optimiser state, when training the
    /// model's parameters (the field's and the proposal networks') would not
    /// fit in memory ([`crate::mem::check_training`]).
    pub fn new(model: NerfModel, scene: Scene, seed: u64) -> crate::Result<Self> {
        let n = model.params.len();
        crate::mem::check_training(n + model.proposals.iter().map(|p| p.params.len()).sum::<usize>())?;
        let groups = model.field.groups();
        let prop_adam = model.proposals.iter().map(|p| Adam::new(p.params.len())).collect();
        Ok(Self {
            total_rays: 0,
            total_field_evals: 0,
            total_samples_used: 0,
            total_samples_marched: 0,
            prop_adam,
            adam: Adam::new(n),
            workers: Workers::new(n),
            groups,
            seed,
            schedule: NerfSchedule::default(),
            last: StepStats::default(),
            grid_rng: Pcg32::new(seed, 0x9e1d),
            model,
            scene,
        })
    }

    /// The model to evaluate, render and snapshot: with the EMA of the
    /// field's weights when the optimiser keeps one
    /// ([`AdamConfig::ema_decay`]; the occupancy grid and the proposal
    /// networks are the trained ones), else the model as trained.
    pub fn eval_model(&self) -> std::borrow::Cow<'_, NerfModel> {
        self.adam.with_ema(&self.model, self.model.params.len(), |m, e| m.params.copy_from_slice(e))
    }

    /// [`NerfTrainer::eval_model`] copied into `dst`, a model of the same
    /// shape, reusing its buffers (a viewer's spare copy).
    pub fn eval_copy_to(&self, dst: &mut NerfModel) {
        self.model.copy_to(dst);
        if let Some(e) = self.adam.ema_weights().filter(|e| e.len() == dst.params.len()) {
            dst.params.copy_from_slice(e);
        }
    }

    /// One occupancy-grid update (density at jittered points of the chosen cells).
    pub fn update_grid(&mut self) {
        let cells = self.model.grid.update_cells(&mut self.grid_rng);
        let pos: Vec<f32> =
            cells.iter().flat_map(|&(k, i)| self.model.to_field(cell_point(i, k, &mut self.grid_rng))).collect();
        let mut sigma = vec![0f32; cells.len()];
        let out = SyncSlice::new(&mut sigma);
        let model = &self.model;
        let mut workers: Workers<NerfScratch> = Workers::new(0);
        for w in &mut workers.workers {
            w.scratch = NerfScratch::no_grad();
        }
        workers.run(cells.len(), CHUNK, |w, s, n| {
            model.field.forward_density(&model.params, &pos[s * 3..(s + n) * 3], n, &mut w.scratch);
            // SAFETY: disjoint ranges per worker.
            unsafe { out.range(s, n) }.copy_from_slice(&w.scratch.sigma);
        });
        self.model.grid.apply(&cells, &sigma);
    }

    /// One training step ([`NerfSchedule::step`]): a grid update when due,
    /// one batch of rays, Adam.
    pub fn step(&mut self) -> StepStats {
        let Ok(_) = self.scheduled_step();
        self.last
    }

    /// The step's batch: each worker task draws, samples and trains on its
    /// rays; the statistics summed over the tasks.
    fn run_batch(&mut self, step: u32, n_rays: usize) -> StepStats {
        let step_seed = self.seed ^ ((step as u64 + 1) << 24);
        let (model, scene) = (&self.model, &self.scene);
        let at = StepInputs { model, scene, sampler: StepSampler::new(model, step) };
        for w in &mut self.workers.workers {
            w.scratch.fill_pos.clear();
            w.scratch.fill_d_enc.clear();
        }
        self.workers.run(n_rays, RAYS_PER_TASK, |w, start, len| {
            let rng = Pcg32::new(step_seed, start as u64);
            let mut task =
                TaskOps { at: &at, wk: &mut w.scratch, rng, len, batch: n_rays, grad: &mut w.grad, loss: 0.0 };
            let Ok(()) = train_rays(&mut task);
            w.loss += task.loss;
        });
        let loss = self.workers.take_loss() / (n_rays * 3) as f64;
        let mut st = StepStats { loss, rays: n_rays, ..Default::default() };
        for w in &mut self.workers.workers {
            st.mse += std::mem::take(&mut w.scratch.mse);
            st.samples_marched += std::mem::take(&mut w.scratch.marched_total);
            st.samples_used += std::mem::take(&mut w.scratch.used_total);
            st.proposal_loss += std::mem::take(&mut w.scratch.prop_loss);
            st.distortion_loss += std::mem::take(&mut w.scratch.dist_loss);
        }
        st.mse /= (n_rays * 3) as f64;
        st
    }

    /// Adam of each proposal network on the workers' gradients.
    fn step_proposals(&mut self) {
        let cfg = super::sampler::proposal_optimizer(&self.model.config.optimizer);
        for (li, (adam, prop)) in self.prop_adam.iter_mut().zip(self.model.proposals.iter_mut()).enumerate() {
            let mut grads: Vec<&mut [f32]> = self
                .workers
                .workers
                .iter_mut()
                .filter_map(|w| w.scratch.prop_grad.get_mut(li))
                .filter(|g| g.len() == prop.params.len())
                .map(|g| g.as_mut_slice())
                .collect();
            if !grads.is_empty() {
                adam.step(&cfg, &prop.groups(), &mut prop.params, &mut grads);
            }
        }
    }
    /// Trains until the budget runs out (progress every `report_every`
    /// steps and at the end, with the reported step's statistics; time in
    /// the callback is not counted), through the shared loop
    /// ([`crate::train::train`]). Samples per second count the samples
    /// composited and back-propagated. A step whose loss is not finite
    /// ends training with [`crate::train::Diverged`].
    pub fn train(
        &mut self,
        budget: Budget,
        report_every: u32,
        on_progress: &mut dyn FnMut(&Progress, &StepStats, &mut Self),
    ) -> Result<(), crate::train::Diverged> {
        crate::train::train(self, budget, report_every, on_progress)
    }
}

impl NerfOps for NerfTrainer {
    type Error = Infallible;

    fn schedule(&mut self) -> &mut NerfSchedule {
        &mut self.schedule
    }

    fn config(&self) -> &NerfConfig {
        &self.model.config
    }

    fn steps(&self) -> u32 {
        self.model.step
    }

    fn batch_limits(&self) -> (usize, Option<usize>) {
        (MAX_RAYS, None)
    }

    fn probe_rays(&self, max_rays: usize, capacity: Option<usize>) -> usize {
        first_rays(&self.model, &self.scene, self.seed, max_rays, capacity)
    }

    fn arrived_counts(&mut self) -> Result<Option<BatchCounts>, Infallible> {
        Ok(None)
    }

    fn update_grid(&mut self) -> Result<(), Infallible> {
        NerfTrainer::update_grid(self);
        Ok(())
    }

    fn train_rays(&mut self, step: u32, n_rays: usize) -> Result<Option<BatchCounts>, Infallible> {
        let mut st = self.run_batch(step, n_rays);
        st.occupancy = self.model.grid.occupancy();
        self.total_rays += n_rays as u64;
        self.total_samples_used += st.samples_used;
        self.total_samples_marched += st.samples_marched;
        self.total_field_evals += field_evals(&self.model.config.sampler, st.samples_marched, st.samples_used);
        self.last = st;
        Ok(Some(BatchCounts { rays: n_rays, used: st.samples_used, marched: st.samples_marched }))
    }

    fn optimize(&mut self, _step: u32) -> Result<(), Infallible> {
        self.step_proposals();
        let NerfModel { field, params, config, .. } = &mut self.model;
        let (mut grads, scratch) = self.workers.grads_and_scratch();
        let parts: Vec<(&[f32], &[f32])> = scratch.iter().map(|w| (&w.fill_pos[..], &w.fill_d_enc[..])).collect();
        step_by_level(&mut self.adam, &config.optimizer, &self.groups, params, &mut grads, field.grid(), &parts);
        self.model.step += 1;
        Ok(())
    }
}

impl ImmediateStats for NerfTrainer {
    type Extra = StepStats;

    fn samples_so_far(&self) -> u64 {
        self.total_samples_used
    }

    fn run_step(&mut self) -> StepReport<StepStats> {
        let st = self.step();
        let samples = self.total_samples_used;
        StepReport { loss: st.loss, psnr: mse_to_psnr(st.mse), samples, iou: None, extra: st }
    }

    fn steps_so_far(&self) -> u32 {
        self.model.step
    }

    fn current_learning_rate(&self) -> f64 {
        self.adam.learning_rates(&self.model.config.optimizer).1 as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::model::{NerfConfig, SceneFrame};

    #[test]
    fn tiny_scene_loss_falls_and_test_psnr_rises() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let test = Scene::load(&dir, "test").unwrap();
        assert!(scene.has_alpha && scene.frames.len() == 40);
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        let cfg = NerfConfig { target_samples: 1 << 14, ..NerfConfig::for_aabb_scale(1.0) };
        let model = NerfModel::new(cfg, frame, 3).unwrap();
        let test_psnr = |m: &NerfModel| {
            let f = &test.frames[1];
            let v = m.render_view(f, &f.intrinsics, [1.0; 3]);
            let gt: Vec<f32> = test.images[1]
                .data
                .chunks_exact(4)
                .flat_map(|p| {
                    let a = p[3] as f32 / 255.0;
                    [0, 1, 2].map(|k| p[k] as f32 / 255.0 * a + (1.0 - a))
                })
                .collect();
            crate::metrics::psnr(&v.rgb, &gt)
        };
        let before = test_psnr(&model);
        let mut t = NerfTrainer::new(model, scene, 3).unwrap();
        let first: Vec<f64> = (0..5).map(|_| t.step().loss).collect();
        for _ in 0..150 {
            t.step();
        }
        let last: Vec<f64> = (0..5).map(|_| t.step().loss).collect();
        let st = t.step();
        assert!(st.mse > 0.0 && st.mse < 0.1, "per-value mse {}", st.mse);
        let after = test_psnr(&t.model);
        let (a, b) = (first.iter().sum::<f64>() / 5.0, last.iter().sum::<f64>() / 5.0);
        assert!(b < a * 0.5, "loss {a} -> {b}");
        assert!(after > before + 5.0 && after > 18.0, "test PSNR {before} -> {after}");
        // The occupancy grid has pruned empty space.
        assert!(t.model.grid.occupancy() < 0.5, "{}", t.model.grid.occupancy());
        // A snapshot round trip renders the same image.
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("n.ngp");
        t.model.to_snapshot(Some(&t.adam)).save(&p).unwrap();
        let back = NerfModel::from_snapshot(&crate::snapshot::Snapshot::load(&p).unwrap(), &p).unwrap();
        assert_eq!(test_psnr(&back), after);
    }

    #[test]
    fn the_first_batch_is_sized_to_the_target_samples() {
        // A fresh grid marches many samples a ray: the first step's batch
        // comes from a probe, not a fixed ray count (4096 rays were 17x
        // the target on lego).
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        let target = 1u64 << 16;
        let cfg = NerfConfig { target_samples: target as u32, ..NerfConfig::for_aabb_scale(1.0) };
        let mut t = NerfTrainer::new(NerfModel::new(cfg, frame, 3).unwrap(), scene, 3).unwrap();
        let first = t.step();
        let (rays, marched) = (first.rays as u64, first.samples_marched);
        assert!(marched as f64 / rays as f64 > 64.0, "a fresh grid: {marched} samples for {rays} rays");
        assert!(marched < 2 * target && marched > target / 2, "first step marched {marched}, target {target}");
    }

    #[test]
    fn uniform_and_proposal_samplers_learn_the_tiny_scene() {
        use crate::nerf::sampler::{ProposalConfig, Sampler};
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        for sampler in [
            Sampler::Uniform { n: 48 },
            Sampler::Proposal(ProposalConfig {
                n0: 24,
                n1_min: 16,
                n1_max: 32,
                warmup_steps: 20,
                anneal_steps: 60,
                ..Default::default()
            }),
        ] {
            let distortion_weight = if matches!(sampler, Sampler::Proposal(_)) { 0.01 } else { 0.0 };
            let cfg =
                NerfConfig { sampler, rays_per_step: Some(512), distortion_weight, ..NerfConfig::for_aabb_scale(1.0) };
            let model = NerfModel::new(cfg, frame.clone(), 3).unwrap();
            let levels = match sampler {
                Sampler::Proposal(pc) => 1 + (pc.n0b > 0) as usize,
                _ => 0,
            };
            assert_eq!(model.proposals.len(), levels);
            let mut t = NerfTrainer::new(model, scene.clone(), 3).unwrap();
            let first: Vec<StepStats> = (0..5).map(|_| t.step()).collect();
            for _ in 0..120 {
                t.step();
            }
            let last: Vec<StepStats> = (0..5).map(|_| t.step()).collect();
            let mean = |v: &[StepStats], f: fn(&StepStats) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
            assert!(mean(&last, |s| s.loss) < mean(&first, |s| s.loss) * 0.5, "{sampler:?}: loss did not halve");
            assert_eq!(last[0].rays, 512);
            // Per-value mean squared error of colours in [0, 1].
            assert!(last[0].mse > 0.0 && last[0].mse < 0.1, "mse {}", last[0].mse);
            assert_eq!(t.total_rays, 130 * 512);
            let evals = t.total_field_evals as f64 / t.total_rays as f64;
            assert!(evals > 8.0 && evals <= 48.0, "{evals} evaluations per ray");
            assert_eq!(last[0].distortion_loss > 0.0, distortion_weight > 0.0);
            let per_ray = last[0].samples_used as f64 / 512.0;
            match sampler {
                Sampler::Uniform { n } => assert!(per_ray <= n as f64 && per_ray > n as f64 * 0.5, "{per_ray}"),
                Sampler::Proposal(pc) => {
                    assert!(per_ray <= pc.n1_max as f64 && per_ray > 16.0, "{per_ray} fine samples per ray");
                    // The proposal network has learnt to bound the fine weights:
                    // a fresh one, on the same main field, does much worse.
                    let trained = mean(&last, |s| s.proposal_loss);
                    let mut fresh = NerfTrainer::new(t.model.clone(), scene.clone(), 5).unwrap();
                    fresh.model.proposals =
                        (0..levels).map(|l| crate::nerf::sampler::ProposalNet::new(99, l)).collect();
                    let untrained: Vec<StepStats> = (0..5).map(|_| fresh.step()).collect();
                    let untrained = mean(&untrained, |s| s.proposal_loss);
                    assert!(trained < untrained * 0.5, "proposal loss {trained} trained vs {untrained} fresh");
                }
                Sampler::Occupancy => unreachable!(),
            }
            // Snapshots keep the sampler and the proposal network; renders match.
            let d = tempfile::tempdir().unwrap();
            let p = d.path().join("n.ngp");
            t.model.to_snapshot(None).save(&p).unwrap();
            let back = NerfModel::from_snapshot(&crate::snapshot::Snapshot::load(&p).unwrap(), &p).unwrap();
            let f = &scene.frames[0];
            let k = f.intrinsics.resized(24, 24);
            let (a, b) = (t.model.render_view(f, &k, [1.0; 3]), back.render_view(f, &k, [1.0; 3]));
            assert_eq!(a.rgb, b.rgb);
        }
    }
}
