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
use super::occupancy::{MAX_SAMPLES_PER_RAY, MIN_TRANSMITTANCE, MarchAccel, Marcher, TRAIN_WAVES, cell_point};
use super::ops::{LossScratch, SampleBatch, distortion, photometric, proposal};
use super::sampler::{Sampler, Stage1, sample_rays};
use super::scene::Scene;
use super::schedule::{MAX_RAYS, RAY_MULTIPLE, first_rays, target_on_background, training_ray};
use super::step::{BatchCounts, MarchCounters, NerfOps, NerfSchedule, field_evals};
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

/// Training rays marched through the occupancy grid in waves, as the
/// interactive render marches: each alive ray a few more samples, their
/// density, and each ray stops once its transmittance falls below
/// `MIN_TRANSMITTANCE`. The same jitters (one draw a ray, in order), the
/// same samples and the same kept samples (bit for bit) as marching each
/// ray whole ([`super::occupancy::march_blocks`] with `accel`, else
/// [`super::occupancy::march`], which the GPU's march kernel follows; the
/// same samples up to rounding with a constant step) and running the
/// density over all of it (`used_samples`), but no density for the
/// samples past the stop. Fills `wk.marched` and
/// `wk.pos` (every marched sample, in wave order), `wk.keep` (the kept
/// ones, ray after ray, each in march order) and `wk.kept_off` (each ray's
/// first in `keep`) and, with the split networks, `wk.enc_all` (every
/// marched sample's encoding); returns the samples marched.
fn march_in_waves(model: &NerfModel, accel: Option<&MarchAccel>, jitters: &[f32], wk: &mut NerfWork) -> usize {
    let len = wk.rays.len();
    wk.marched.clear();
    wk.pos.clear();
    wk.owner.clear();
    wk.kept.clear();
    wk.marchers.clear();
    for (r, &jitter) in wk.rays.iter().zip(jitters) {
        wk.marchers.push(Marcher::new(&model.march, r.origin, r.dir, jitter, MAX_SAMPLES_PER_RAY));
    }
    wk.trans.clear();
    wk.trans.resize(len, 1.0);
    // The density pass keeps no corners (the grid's backward recomputes
    // them) and its encodings are kept for the kept samples' forward.
    wk.dens.grid.no_grad = true;
    wk.enc_all.clear();
    wk.alive.clear();
    wk.alive.extend((0..len).filter(|&i| wk.marchers[i].is_some()));
    let mut round = 0;
    while !wk.alive.is_empty() {
        let wave = TRAIN_WAVES[round.min(TRAIN_WAVES.len() - 1)];
        round += 1;
        let start = wk.marched.len();
        for &ri in &wk.alive {
            let s0 = wk.marched.len();
            let m = wk.marchers[ri].as_mut().expect("an alive ray's march goes on");
            if !m.more(&model.grid, accel, &model.march, wave, &mut wk.marched) {
                wk.marchers[ri] = None;
            }
            let r = &wk.rays[ri];
            for &(t, _) in &wk.marched[s0..] {
                wk.pos.extend_from_slice(&model.to_field(r.at(t)));
                wk.owner.push(ri as u32);
            }
        }
        let n = wk.marched.len() - start;
        if n > 0 {
            model.field.forward_density(&model.params, &wk.pos[start * 3..], n, &mut wk.dens);
            if let Some(enc) = model.field.density_encoding(&wk.dens) {
                wk.enc_all.extend_from_slice(&enc[..n * model.field.grid().n_output_dims()]);
            }
        }
        for j in 0..n {
            let ri = wk.owner[start + j] as usize;
            // As used_samples: kept while the ray has not turned opaque.
            let keep = wk.trans[ri] >= MIN_TRANSMITTANCE;
            if keep {
                wk.trans[ri] *= (-wk.dens.sigma[j] * wk.marched[start + j].1).exp();
            }
            wk.kept.push(keep);
        }
        let (trans, marchers) = (&wk.trans, &wk.marchers);
        wk.alive.retain(|&ri| trans[ri] >= MIN_TRANSMITTANCE && marchers[ri].is_some());
    }
    // The kept samples ray after ray (a stable counting sort by ray).
    wk.kept_off.resize(len + 1, 0);
    wk.kept_off.fill(0);
    for (j, &k) in wk.kept.iter().enumerate() {
        if k {
            wk.kept_off[wk.owner[j] as usize + 1] += 1;
        }
    }
    for ri in 0..len {
        wk.kept_off[ri + 1] += wk.kept_off[ri];
    }
    wk.keep.resize(wk.kept_off[len], 0);
    // Each ray's next slot in `keep` (the whole march's offsets are not
    // used with waves).
    wk.offsets.clear();
    wk.offsets.extend_from_slice(&wk.kept_off[..len]);
    for (j, &k) in wk.kept.iter().enumerate() {
        if k {
            let at = &mut wk.offsets[wk.owner[j] as usize];
            wk.keep[*at] = j;
            *at += 1;
        }
    }
    wk.kept_off.pop();
    wk.marched.len()
}

/// What every task of a step reads: the model, the training views, and
/// the occupancy grid's coarser levels for skipping empty space (the
/// occupancy sampler's, built once a step).
struct StepInputs<'a> {
    model: &'a NerfModel,
    scene: &'a Scene,
    accel: Option<MarchAccel>,
}

/// One worker's scratch for a NeRF step.
#[derive(Default)]
pub(crate) struct NerfWork {
    train: NerfScratch,
    dens: NerfScratch,
    marched: Vec<(f32, f32)>,
    offsets: Vec<usize>,
    pos: Vec<f32>,
    kpos: Vec<f32>,
    /// The encodings of every marched sample (the density pass's) and of
    /// the kept ones, when the network can reuse them.
    enc_all: Vec<f32>,
    kenc: Vec<f32>,
    kdir: Vec<f32>,
    kdt: Vec<f32>,
    kts: Vec<f32>,
    keep: Vec<usize>,
    kept_off: Vec<usize>,
    targets: Vec<[f32; 3]>,
    bgs: Vec<[f32; 3]>,
    rays: Vec<super::camera::Ray>,
    stage1: Stage1,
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
    /// Marching in waves (occupancy sampler): each ray's march, its
    /// transmittance, the alive rays, each sample's ray, whether it is kept.
    marchers: Vec<Option<Marcher>>,
    trans: Vec<f32>,
    alive: Vec<usize>,
    owner: Vec<u32>,
    kept: Vec<bool>,
    /// Each ray's start jitter.
    jitters: Vec<f32>,
}

/// The occupancy sampler's training march of `rays` from start offsets
/// `jitters`, as the trainer runs it (waves, empty blocks jumped, each ray
/// stopped once opaque): each ray's kept samples (t, dt) in march order,
/// and the samples marched (the density pass's evaluations). The GPU's
/// wave march is tested against it.
pub fn kept_samples(model: &NerfModel, rays: &[super::camera::Ray], jitters: &[f32]) -> (Vec<Vec<(f32, f32)>>, usize) {
    let accel = MarchAccel::new(&model.grid);
    let mut wk = NerfWork { rays: rays.to_vec(), ..Default::default() };
    let marched = march_in_waves(model, Some(&accel), jitters, &mut wk);
    let kept = (0..rays.len())
        .map(|ri| {
            let end = wk.kept_off.get(ri + 1).copied().unwrap_or(wk.keep.len());
            wk.keep[wk.kept_off[ri]..end].iter().map(|&j| wk.marched[j]).collect()
        })
        .collect();
    (kept, marched)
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

    /// Samples the rays with the model's sampler: fills `marched`, `pos`,
    /// and the kept samples `keep` with each ray's first in `kept_off`
    /// (`rays + 1` entries). Returns the samples marched.
    fn sample(&mut self, at: &StepInputs, rng: &mut Pcg32) -> usize {
        let model = at.model;
        self.marched.clear();
        self.enc_all.clear();
        self.offsets.clear();
        self.keep.clear();
        self.kept_off.clear();
        let m = if model.config.sampler.marches_grid() {
            // The samples each ray uses before it turns opaque, found wave
            // by wave.
            let mut jitters = std::mem::take(&mut self.jitters);
            jitters.clear();
            jitters.extend(self.rays.iter().map(|_| rng.next_f32()));
            let m = march_in_waves(model, at.accel.as_ref(), &jitters, self);
            self.jitters = jitters;
            m
        } else {
            sample_rays(model, &self.rays, Some(rng), &mut self.marched, &mut self.offsets, &mut self.stage1);
            self.pos.clear();
            for (ri, r) in self.rays.iter().enumerate() {
                for &(t, _) in &self.marched[self.offsets[ri]..self.offsets[ri + 1]] {
                    self.pos.extend_from_slice(&model.to_field(r.at(t)));
                }
            }
            let m = self.marched.len();
            self.keep.extend(0..m);
            self.kept_off.extend_from_slice(&self.offsets);
            self.kept_off.pop();
            m
        };
        self.kept_off.push(self.keep.len());
        m
    }

    /// Gathers the kept samples' positions, directions, intervals and
    /// distances, ray after ray, and their encodings where the march kept
    /// them (`enc_all`, `ne` floats a sample).
    fn gather_kept(&mut self, ne: usize) {
        let (kpos, kdir, kdt, kts) = (&mut self.kpos, &mut self.kdir, &mut self.kdt, &mut self.kts);
        kpos.clear();
        kdir.clear();
        kdt.clear();
        kts.clear();
        self.kenc.clear();
        let with_enc = !self.enc_all.is_empty();
        debug_assert!(!with_enc || self.enc_all.len() == self.marched.len() * ne);
        for ri in 0..self.rays.len() {
            for &j in &self.keep[self.kept_off[ri]..self.kept_off[ri + 1]] {
                if with_enc {
                    self.kenc.extend_from_slice(&self.enc_all[j * ne..(j + 1) * ne]);
                }
                kpos.extend_from_slice(&self.pos[j * 3..j * 3 + 3]);
                kdir.extend_from_slice(&self.rays[ri].dir);
                kdt.push(self.marched[j].1);
                kts.push(self.marched[j].0);
            }
        }
    }

    /// One task of a step: `len` rays drawn, sampled, and trained on (the
    /// photometric loss, the distortion and proposal losses when set); the
    /// main field's gradient is added to `grad`. Returns the loss sum.
    fn train_task(&mut self, at: &StepInputs, rng: &mut Pcg32, len: usize, batch: usize, grad: &mut [f32]) -> f64 {
        let model = at.model;
        self.draw_rays(at.scene, rng, len);
        let m = self.sample(at, rng);
        self.gather_kept(model.field.grid().n_output_dims());
        let k = self.keep.len();
        let b = SampleBatch {
            pos: &self.kpos,
            dirs: &self.kdir,
            dt: &self.kdt,
            t: &self.kts,
            ray_start: &self.kept_off,
            bg: &self.bgs,
            target: &self.targets,
            enc: (!self.kenc.is_empty()).then_some(&self.kenc[..]),
        };
        debug_assert_eq!(b.rays(), len);
        // No corners kept for a backward: the grid's backward recomputes them.
        self.train.grid.no_grad = true;
        let sums = photometric(model, &b, 1.0 / (batch * 3) as f32, &mut self.train);
        let lambda = model.config.distortion_weight;
        if lambda > 0.0 {
            self.dist_loss += distortion(&b, lambda, batch, &mut self.train, &mut self.losses);
        }
        // The networks' backward here; the grid's runs by level inside
        // Adam's step, over every worker's samples (crate::field_block).
        let d_enc = model.field.backward_networks(&model.params, grad, &mut self.train);
        self.fill_d_enc.extend_from_slice(d_enc);
        self.fill_pos.extend_from_slice(&self.kpos);
        if let Sampler::Proposal(pc) = model.config.sampler {
            let scale = pc.loss_weight / batch as f32;
            let (s, st, g, x) = (&self.train, &mut self.stage1, &mut self.prop_grad, &mut self.losses);
            self.prop_loss += proposal(model, &b, scale, s, st, g, x);
        }
        self.mse += sums.mse;
        self.marched_total += m as u64;
        self.used_total += k as u64;
        sums.loss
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
        // ~0.06 ms a cascade to build, against a step's ~100 ms: rebuilt
        // every step rather than kept in step with the grid's updates.
        let accel = model.config.sampler.marches_grid().then(|| MarchAccel::new(&model.grid));
        let at = StepInputs { model, scene, accel };
        for w in &mut self.workers.workers {
            w.scratch.fill_pos.clear();
            w.scratch.fill_d_enc.clear();
        }
        self.workers.run(n_rays, RAYS_PER_TASK, |w, start, len| {
            let mut rng = Pcg32::new(step_seed, start as u64);
            w.loss += w.scratch.train_task(&at, &mut rng, len, n_rays, &mut w.grad);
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

    /// Marching training rays in waves keeps exactly the samples (bit for
    /// bit) that marching each ray whole (cell by cell, and skipping empty
    /// blocks as training does), a density pass over all of it and
    /// `used_samples` keep, from the same random numbers, and marches fewer
    /// once the model has learnt where the surfaces are.
    #[test]
    fn waves_keep_the_samples_of_the_whole_march() {
        use crate::nerf::composite::used_samples;
        use crate::nerf::occupancy::march_blocks;
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        let cfg = NerfConfig { target_samples: 1 << 13, ..NerfConfig::for_aabb_scale(1.0) };
        let mut t = NerfTrainer::new(NerfModel::new(cfg, frame, 5).unwrap(), scene, 5).unwrap();
        for _ in 0..200 {
            t.step();
        }
        let model = &t.model;
        let accel = MarchAccel::new(&model.grid);
        let mut rng = Pcg32::new(9, 9);
        let rays: Vec<_> = (0..300).map(|_| training_ray(&t.scene, &mut rng).3).collect();
        for blocks in [None, Some(&accel)] {
            // The whole march, the density of every sample, the used prefix.
            let (mut marched, mut offsets, mut st) = (Vec::new(), Vec::new(), Stage1::default());
            let mut ra = Pcg32::new(1, 2);
            if let Some(acc) = blocks {
                for r in &rays {
                    offsets.push(marched.len());
                    let (mp, j) = (&model.march, ra.next_f32());
                    march_blocks(&model.grid, acc, mp, r.origin, r.dir, j, MAX_SAMPLES_PER_RAY, &mut marched);
                }
            } else {
                sample_rays(model, &rays, Some(&mut ra), &mut marched, &mut offsets, &mut st);
            }
            offsets.push(marched.len());
            let mut want: Vec<Vec<(f32, f32)>> = Vec::new();
            let mut s = NerfScratch::default();
            for ri in 0..rays.len() {
                let (a, b) = (offsets[ri], offsets[ri + 1]);
                let pos: Vec<f32> = marched[a..b].iter().flat_map(|&(tt, _)| model.to_field(rays[ri].at(tt))).collect();
                model.field.forward_density(&model.params, &pos, b - a, &mut s);
                let dts: Vec<f32> = marched[a..b].iter().map(|m| m.1).collect();
                let u = used_samples(&s.sigma, &dts, MIN_TRANSMITTANCE);
                want.push(marched[a..a + u].to_vec());
            }
            let mut wk = NerfWork { rays: rays.clone(), ..Default::default() };
            let mut rb = Pcg32::new(1, 2);
            let jitters: Vec<f32> = rays.iter().map(|_| rb.next_f32()).collect();
            let n = march_in_waves(model, blocks, &jitters, &mut wk);
            wk.kept_off.push(wk.keep.len());
            let bits = |v: &[(f32, f32)]| v.iter().map(|(a, b)| (a.to_bits(), b.to_bits())).collect::<Vec<_>>();
            for (ri, w) in want.iter().enumerate() {
                let got: Vec<(f32, f32)> =
                    wk.keep[wk.kept_off[ri]..wk.kept_off[ri + 1]].iter().map(|&j| wk.marched[j]).collect();
                assert_eq!(bits(&got), bits(w), "ray {ri}, blocks {}", blocks.is_some());
                for &j in &wk.keep[wk.kept_off[ri]..wk.kept_off[ri + 1]] {
                    let p = model.to_field(rays[ri].at(wk.marched[j].0));
                    assert_eq!(&wk.pos[j * 3..j * 3 + 3], &p[..], "ray {ri}: position of sample {j}");
                }
            }
            assert_eq!(ra.next_u32(), rb.next_u32(), "the same random numbers drawn");
            let used: usize = want.iter().map(|w| w.len()).sum();
            assert!(used > 0 && n < marched.len(), "waves marched {n} of {} ({used} used)", marched.len());
        }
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
