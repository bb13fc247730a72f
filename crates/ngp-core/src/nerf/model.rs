//! A NeRF model (field + occupancy grid + scene frame) and its renderer.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::camera::{Ray, ray};
use super::occupancy::{MIN_TRANSMITTANCE, MarchParams, Marcher, OccupancyGrid};
use super::scene::{Frame, Intrinsics};
use crate::config::{Activation, AdamConfig, HashGridConfig, Loss, MlpConfig};
use crate::error::{NgpError, Result};
use crate::field::{NerfField, NerfNetwork, NerfScratch};
use crate::snapshot::{Snapshot, SnapshotHeader};

/// Configuration of the NeRF primitive (instant-ngp's defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NerfConfig {
    /// The 3D hash grid (default: instant-ngp's, [`HashGridConfig::nerf`], with
    /// N_max = 2048 x aabb_scale).
    pub encoding: HashGridConfig,
    /// The density MLP (default 64 wide, 1 hidden layer); a preset's `network`.
    pub density_network: MlpConfig,
    /// The colour MLP (default 64 wide, 2 hidden layers, sigmoid output).
    pub rgb_network: MlpConfig,
    /// Adam's settings (default [`AdamConfig::default`]: learning rate 1e-2).
    pub optimizer: AdamConfig,
    /// Loss on each colour channel of a ray (default Huber, delta 0.1).
    pub loss: Loss,
    /// Compacted samples per training step; the ray batch adapts to it.
    pub target_samples: u32,
    /// instant-ngp's split networks, or the seed's single network.
    #[serde(default)]
    pub network: NetworkKind,
    /// Where rays are sampled: the occupancy grid (instant-ngp), uniform,
    /// or seed 001's proposal network.
    #[serde(default)]
    pub sampler: super::sampler::Sampler,
    /// A fixed number of rays per step instead of a batch adapted to
    /// `target_samples` (seed 001's protocol uses 8192).
    #[serde(default)]
    pub rays_per_step: Option<u32>,
    /// Weight of mip-NeRF 360's distortion loss on the main field's
    /// weights (0: off; mip-NeRF 360 uses 0.01).
    #[serde(default)]
    pub distortion_weight: f32,
    /// Unbounded scenes: mip-NeRF 360's contraction (L-infinity norm) of
    /// the frame around the unit cube, `x -> (2 - 1/|x|) x/|x|` outside
    /// it, so the whole space maps into the field's cube; rays are sampled
    /// from 0.02 to 1000 linearly in disparity. Needs the uniform or
    /// proposal sampler.
    #[serde(default)]
    pub contract: bool,
}

/// Which NeRF network a model uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum NetworkKind {
    /// Density MLP (-> log-density + 15 features) and colour MLP with SH(dir).
    #[default]
    Split,
    /// The seed's single network: 4 x 64 with a skip of f(x) into layer 4,
    /// softplus density and sigmoid colour heads, no view direction.
    Single,
}

impl NerfConfig {
    /// Defaults for a scene with `aabb_scale` (N_max = 2048 * aabb_scale).
    pub fn for_aabb_scale(aabb_scale: f32) -> Self {
        Self {
            encoding: HashGridConfig::nerf(aabb_scale),
            density_network: MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() },
            rgb_network: MlpConfig {
                n_neurons: 64,
                n_hidden_layers: 2,
                output_activation: Activation::Sigmoid,
                ..Default::default()
            },
            optimizer: AdamConfig::default(),
            loss: Loss::Huber { delta: 0.1 },
            // instant-ngp uses 2^18; on a 2-core CPU 2^16 reaches a higher
            // PSNR in the same time (lego, 3 min: 28.02 vs 27.19 dB).
            target_samples: 1 << 16,
            network: NetworkKind::Split,
            sampler: super::sampler::Sampler::Occupancy,
            rays_per_step: None,
            distortion_weight: 0.0,
            contract: false,
        }
    }

    /// Applies a tiny-cuda-nn / instant-ngp style preset: `encoding`,
    /// `network` (density), `rgb_network`, `optimizer`, `loss`, and ours:
    /// `target_samples`.
    pub fn apply_json(&mut self, v: &serde_json::Value) -> std::result::Result<(), String> {
        use crate::config::{apply_encoding_json, apply_loss_json, apply_network_json, apply_optimizer_json};
        let obj = v.as_object().ok_or("the preset must be a JSON object")?;
        for k in obj.keys() {
            if !["encoding", "network", "rgb_network", "optimizer", "loss", "target_samples", "dir_encoding"]
                .contains(&k.as_str())
            {
                return Err(format!(
                    "unknown key `{k}` (expected one of: encoding, network, rgb_network, optimizer, loss, target_samples)"
                ));
            }
        }
        if let Some(e) = v.get("encoding") {
            apply_encoding_json(&mut self.encoding, e)?;
        }
        if let Some(n) = v.get("network") {
            apply_network_json(&mut self.density_network, n, "network")?;
        }
        if let Some(n) = v.get("rgb_network") {
            apply_network_json(&mut self.rgb_network, n, "rgb_network")?;
        }
        if let Some(o) = v.get("optimizer") {
            apply_optimizer_json(&mut self.optimizer, o)?;
        }
        if let Some(l) = v.get("loss") {
            apply_loss_json(&mut self.loss, l)?;
        }
        if let Some(t) = v.get("target_samples") {
            self.target_samples =
                t.as_u64().filter(|&x| x <= u32::MAX as u64).ok_or("`target_samples` must be an integer")? as u32;
        }
        Ok(())
    }

    /// Checks the grid (including its size), both networks, that
    /// `target_samples` is in 1024..=4194304, and that `contract` is not asked
    /// of the occupancy sampler.
    pub fn validate(&self) -> Result<()> {
        self.encoding.validate()?;
        self.encoding.check_size(3)?;
        if self.contract && self.sampler == super::sampler::Sampler::Occupancy {
            return Err(NgpError::InvalidConfig(
                "scene contraction needs the uniform or proposal sampler (the occupancy grid covers the aabb only)"
                    .into(),
            ));
        }
        self.density_network.validate()?;
        self.rgb_network.validate()?;
        if !(1024..=(1 << 22)).contains(&self.target_samples) {
            return Err(NgpError::InvalidConfig(format!(
                "target_samples must be in 1024..=4194304, got {}",
                self.target_samples
            )));
        }
        Ok(())
    }
}

/// Where the scene sits in the unit-cube frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneFrame {
    /// The scene's `aabb_scale` (1..=128): the side of its cube, centred on
    /// (0.5, 0.5, 0.5).
    pub aabb_scale: f32,
    /// Scale from the transforms' units into the unit-cube frame.
    pub scale: f32,
    /// Offset added after scaling.
    pub offset: [f32; 3],
    /// Images had alpha: evaluation composites on white (NeRF-synthetic).
    pub has_alpha: bool,
}

impl SceneFrame {
    /// The frame a loaded scene sits in.
    pub fn of(scene: &super::scene::Scene) -> Self {
        Self { aabb_scale: scene.aabb_scale, scale: scene.scale, offset: scene.offset, has_alpha: scene.has_alpha }
    }
}

/// A NeRF model: the network and its parameters, the occupancy grid, the
/// scene frame and, with the proposal sampler, its networks. What a snapshot
/// holds, and what renders a view.
#[derive(Clone, Debug)]
pub struct NerfModel {
    /// The configuration it was built from.
    pub config: NerfConfig,
    /// The network (split or single).
    pub field: NerfNetwork,
    /// The network's parameters (`field.n_params()`).
    pub params: Vec<f32>,
    /// The occupancy grid (density per cell, cascades over the aabb).
    pub grid: OccupancyGrid,
    /// Where the scene sits in the unit-cube frame.
    pub frame: SceneFrame,
    /// The ray marcher's constants (aabb, step sizes, cone angle) for this frame.
    pub march: MarchParams,
    /// The proposal sampler's networks, one per level (with `Sampler::Proposal`).
    pub proposals: Vec<super::sampler::ProposalNet>,
    /// Training steps taken.
    pub step: u32,
}

/// A rendered view: sRGB colour in [0, 1], depth (scene units), opacity.
#[derive(Clone, Debug)]
pub struct RenderedView {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` colour values, row-major, top row first.
    pub rgb: Vec<f32>,
    /// Expected depth per pixel along its ray, in unit-cube-frame units (the
    /// transforms' units times `scale`).
    pub depth: Vec<f32>,
    /// Opacity per pixel, 1 - the ray's final transmittance, in [0, 1].
    pub opacity: Vec<f32>,
    /// Field samples the render evaluated.
    pub samples: u64,
}

/// The snapshot name of proposal level `l`'s parameters.
fn proposal_name(l: usize) -> String {
    if l == 0 { "proposal".into() } else { format!("proposal{l}") }
}

/// Per-worker render state.
#[derive(Default)]
struct RenderWork {
    s: NerfScratch,
    stage1: super::sampler::Stage1,
    marched: Vec<(f32, f32)>,
    offsets: Vec<usize>,
    /// The interactive march of each ray of the task (None: it misses the
    /// box, or has no samples left).
    marchers: Vec<Option<Marcher>>,
    /// The (t, dt) of the wave's samples.
    wave: Vec<(f32, f32)>,
    pos: Vec<f32>,
    dirs: Vec<f32>,
    owner: Vec<usize>,
    /// Per ray of the task: next sample (of `marched`), transmittance,
    /// colour, depth.
    next: Vec<usize>,
    trans: Vec<f32>,
    col: Vec<[f32; 3]>,
    dep: Vec<f32>,
    alive: Vec<usize>,
    /// Samples of a wave given colour, and their weights.
    sel: Vec<usize>,
    sel_w: Vec<f32>,
}

thread_local! {
    /// Each thread's render scratch, kept between render calls: a viewer
    /// renders a preview in many calls, and fresh scratch per call cost
    /// each call its page faults (the kernel zeroing a few MB; ~6% of a
    /// lego preview in tiles).
    static RENDER_WORK: std::cell::RefCell<RenderWork> = std::cell::RefCell::new(RenderWork::new());
}

impl RenderWork {
    fn new() -> Self {
        let mut w = RenderWork { s: NerfScratch::no_grad(), ..Default::default() };
        w.stage1.no_grad = true;
        w
    }
}

/// Runs `f` with this thread's render scratch (a fresh one if it is in
/// use further up this thread's stack).
fn with_render_work<R>(f: impl FnOnce(&mut RenderWork) -> R) -> R {
    RENDER_WORK.with(|w| match w.try_borrow_mut() {
        Ok(mut wk) => f(&mut wk),
        Err(_) => f(&mut RenderWork::new()),
    })
}

/// Samples per ray evaluated per wave while rendering: 4, 4, 8, then 16
/// (at every sample count at most as many evaluated as with waves of 16,
/// fewer when a ray stops within its first 8 samples).
const WAVES: [usize; 4] = [4, 4, 8, 16];
/// Interactive rendering evaluates colour only for samples whose weight
/// (transmittance x alpha) exceeds this; the others add at most this much
/// each. Evaluation renders colour every sample that adds anything.
pub const LOD_MIN_WEIGHT: f32 = 1e-4;
/// Rays per rendering task.
const RENDER_RAYS: usize = 128;

/// How [`NerfModel::render_rays_with`] renders: for evaluation (every
/// sample that adds to a pixel gets its colour), or interactively
/// (`LOD_MIN_WEIGHT`), jumping over empty blocks (and with the MLPs in
/// bfloat16 where the CPU has AMX) or marching cell by cell (f32: the GPU
/// render's oracle).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RenderMode {
    Eval,
    Lod,
    LodCells,
}

impl NerfModel {
    /// A fresh model (parameters from `seed`, every occupancy cell occupied)
    /// for `config` in `frame`. Fails if the configuration is invalid.
    pub fn new(config: NerfConfig, frame: SceneFrame, seed: u64) -> Result<Self> {
        config.validate()?;
        let field = match config.network {
            NetworkKind::Split => NerfNetwork::Split(NerfField::with_networks(
                &config.encoding,
                &config.density_network,
                &config.rgb_network,
                4,
            )),
            NetworkKind::Single => NerfNetwork::Single(crate::field_single::SingleNerfField::new(&config.encoding)),
        };
        let params = field.init_params(seed);
        let grid = OccupancyGrid::new(frame.aabb_scale);
        let march = MarchParams::new(frame.aabb_scale, grid.cascades);
        let proposals = match config.sampler {
            super::sampler::Sampler::Proposal(pc) => {
                let levels = 1 + (pc.n0b > 0) as usize;
                (0..levels).map(|l| super::sampler::ProposalNet::new(seed, l)).collect()
            }
            _ => Vec::new(),
        };
        Ok(Self { config, field, params, grid, frame, march, proposals, step: 0 })
    }

    /// Unit-cube frame position -> field input in [0, 1]^3 over the aabb.
    #[inline]
    pub fn to_field(&self, p: [f32; 3]) -> [f32; 3] {
        if self.config.contract {
            // x in [-1, 1]^3 over the unit cube; outside, contracted into [-2, 2]^3.
            let x = [(p[0] - 0.5) * 2.0, (p[1] - 0.5) * 2.0, (p[2] - 0.5) * 2.0];
            let m = x[0].abs().max(x[1].abs()).max(x[2].abs());
            let f = if m <= 1.0 { 1.0 } else { (2.0 - 1.0 / m) / m };
            return x.map(|v| (v * f + 2.0) * 0.25);
        }
        let (lo, s) = (self.march.aabb_lo, 1.0 / (self.march.aabb_hi - self.march.aabb_lo));
        [(p[0] - lo) * s, (p[1] - lo) * s, (p[2] - lo) * s]
    }

    /// Background colour of evaluation renders.
    pub fn eval_background(&self) -> [f32; 3] {
        if self.frame.has_alpha { [1.0; 3] } else { [0.0; 3] }
    }

    /// Renders rays in waves of samples, each ray stopping once its
    /// transmittance falls below `min_t` (1e-4 for evaluation, as
    /// instant-ngp's scripts; 0.01 is its interactive default). Waves grow
    /// from 4 to 16 samples per ray (rays that meet a surface stop within a
    /// few samples; the later, longer waves keep the batches large); tasks
    /// of 128 rays are balanced dynamically over the pool.
    /// The result does not depend on the waves or the thread count.
    pub fn render_rays(
        &self,
        rays: &[Ray],
        bg: [f32; 3],
        min_t: f32,
        rgb: &mut [f32],
        depth: &mut [f32],
        opacity: &mut [f32],
    ) -> u64 {
        self.render_rays_with(rays, bg, min_t, &self.march, RenderMode::Eval, rgb, depth, opacity)
    }

    /// The interactive variant of [`NerfModel::render_rays`] (which marches
    /// exactly as training and the GPU backend do): the march skips each
    /// empty block of the occupancy grid, up to 32^3 cells, in one jump
    /// (`MarchAccel`; the same samples up to rounding), marches each ray
    /// only as far as it gets before it turns opaque, and steps at least
    /// `cone_angle * t` at distance `t` (instant-ngp's cone marching; `1 / focal` in pixels matches a step
    /// to the pixel's footprint, wider than the trained step for a small
    /// render; 0: the trained steps). On a CPU with AMX-BF16 the MLPs run
    /// in bfloat16 on its tiles (`mlp_amx`; `NGP_NO_AMX=1`: f32).
    #[allow(clippy::too_many_arguments)]
    pub fn render_rays_lod(
        &self,
        rays: &[Ray],
        bg: [f32; 3],
        min_t: f32,
        cone_angle: f32,
        rgb: &mut [f32],
        depth: &mut [f32],
        opacity: &mut [f32],
    ) -> u64 {
        let mp = MarchParams { cone_angle: self.march.cone_angle.max(cone_angle), ..self.march };
        self.render_rays_with(rays, bg, min_t, &mp, RenderMode::Lod, rgb, depth, opacity)
    }

    /// [`NerfModel::render_rays_lod`] marching cell by cell, without the
    /// jumps over empty blocks: the samples of the GPU's interactive render
    /// (its parity oracle). With cone steps the jumps land on other (as
    /// good) samples than the cell march does.
    #[allow(clippy::too_many_arguments)]
    pub fn render_rays_lod_cells(
        &self,
        rays: &[Ray],
        bg: [f32; 3],
        min_t: f32,
        cone_angle: f32,
        rgb: &mut [f32],
        depth: &mut [f32],
        opacity: &mut [f32],
    ) -> u64 {
        let mp = MarchParams { cone_angle: self.march.cone_angle.max(cone_angle), ..self.march };
        self.render_rays_with(rays, bg, min_t, &mp, RenderMode::LodCells, rgb, depth, opacity)
    }

    #[allow(clippy::too_many_arguments)]
    fn render_rays_with(
        &self,
        rays: &[Ray],
        bg: [f32; 3],
        min_t: f32,
        mp: &MarchParams,
        mode: RenderMode,
        rgb: &mut [f32],
        depth: &mut [f32],
        opacity: &mut [f32],
    ) -> u64 {
        use rayon::prelude::*;
        let occupancy = self.config.sampler == super::sampler::Sampler::Occupancy;
        // The jumps' coarser occupancy levels: ~0.06 ms to build for one
        // cascade, so built per call rather than kept with the model.
        let skip = mode == RenderMode::Lod && occupancy;
        let accel = if skip { Some(super::occupancy::MarchAccel::new(&self.grid)) } else { None };
        let min_weight = if mode == RenderMode::Eval { 0.0 } else { LOD_MIN_WEIGHT };
        let n = rays.len();
        assert!(rgb.len() == n * 3 && depth.len() == n && opacity.len() == n);
        let total = std::sync::atomic::AtomicU64::new(0);
        // This call's key (the weights do not change during it).
        static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        rays.par_chunks(RENDER_RAYS)
            .zip(rgb.par_chunks_mut(RENDER_RAYS * 3))
            .zip(depth.par_chunks_mut(RENDER_RAYS).zip(opacity.par_chunks_mut(RENDER_RAYS)))
            .for_each(|((rays, or), (od, oo))| {
                let evaluated = with_render_work(|wk| {
                    // The interactive render's MLPs run in bfloat16 where the
                    // CPU has AMX (mlp_amx), their packed weights kept for
                    // this call's tasks; evaluation and the GPU's oracle in f32.
                    let bf16 = (mode == RenderMode::Lod).then_some(call);
                    wk.s.dens.bf16 = bf16;
                    wk.s.col.bf16 = bf16;
                    self.render_task(wk, mp, accel.as_ref(), min_weight, rays, bg, min_t, or, od, oo)
                });
                total.fetch_add(evaluated, std::sync::atomic::Ordering::Relaxed);
            });
        total.into_inner()
    }

    /// One task of [`NerfModel::render_rays`]; returns the samples evaluated.
    #[allow(clippy::too_many_arguments)]
    fn render_task(
        &self,
        wk: &mut RenderWork,
        mp: &MarchParams,
        accel: Option<&super::occupancy::MarchAccel>,
        min_weight: f32,
        rays: &[Ray],
        bg: [f32; 3],
        min_t: f32,
        or: &mut [f32],
        od: &mut [f32],
        oo: &mut [f32],
    ) -> u64 {
        let len = rays.len();
        // Where each ray's samples come from: with `accel` (interactive),
        // marched wave by wave, only as far as the ray gets before it turns
        // opaque (the same samples as marching it whole: march_blocks);
        // else all sampled up front, as training samples.
        let lazy = accel.is_some();
        wk.marchers.clear();
        if lazy {
            for r in rays {
                let max = super::occupancy::MAX_SAMPLES_PER_RAY;
                wk.marchers.push(Marcher::new(mp, r.origin, r.dir, 0.5, max));
            }
        } else {
            super::sampler::sample_rays_with(self, mp, rays, None, &mut wk.marched, &mut wk.offsets, &mut wk.stage1);
        }
        let (next, trans, col, dep, alive) = (&mut wk.next, &mut wk.trans, &mut wk.col, &mut wk.dep, &mut wk.alive);
        trans.clear();
        trans.resize(len, 1.0);
        col.clear();
        col.resize(len, [0.0; 3]);
        dep.clear();
        dep.resize(len, 0.0);
        // Whether ray i has samples left: its march goes on (interactive),
        // or it has sampled ones not yet composited.
        let has_more = |i: usize, m: &[Option<Marcher>], next: &[usize]| {
            if lazy { m[i].is_some() } else { next[i] < wk.offsets[i + 1] }
        };
        next.clear();
        if !lazy {
            next.extend_from_slice(&wk.offsets[..len]);
        }
        alive.clear();
        alive.extend((0..len).filter(|&i| has_more(i, &wk.marchers, next)));
        let mut evaluated = 0u64;
        let mut round = 0;
        while !alive.is_empty() {
            let wave = WAVES[round.min(WAVES.len() - 1)];
            round += 1;
            wk.pos.clear();
            wk.dirs.clear();
            wk.owner.clear();
            wk.wave.clear();
            for &i in alive.iter() {
                let r = &rays[i];
                let start = wk.wave.len();
                if lazy {
                    let m = wk.marchers[i].as_mut().expect("an alive ray's march goes on");
                    if !m.more(&self.grid, accel, mp, wave, &mut wk.wave) {
                        wk.marchers[i] = None;
                    }
                } else {
                    let end = (next[i] + wave).min(wk.offsets[i + 1]);
                    wk.wave.extend_from_slice(&wk.marched[next[i]..end]);
                    next[i] = end;
                }
                for &(t, _) in &wk.wave[start..] {
                    wk.pos.extend_from_slice(&self.to_field(r.at(t)));
                    wk.dirs.extend_from_slice(&r.dir);
                    wk.owner.push(i);
                }
            }
            let m = wk.owner.len();
            evaluated += m as u64;
            // Density first (the split networks: colour then only for the
            // samples whose weight exceeds `min_weight`, zero: every sample
            // that adds any); the single network gives both at once.
            let split = match &self.field {
                NerfNetwork::Split(f) => {
                    f.forward_density(&self.params, &wk.pos, m, &mut wk.s);
                    Some(f)
                }
                NerfNetwork::Single(_) => {
                    self.field.forward(&self.params, &wk.pos, &wk.dirs, m, &mut wk.s);
                    None
                }
            };
            wk.sel.clear();
            wk.sel_w.clear();
            for j in 0..m {
                let i = wk.owner[j];
                if trans[i] < min_t {
                    continue;
                }
                let (t, dt) = wk.wave[j];
                let a = 1.0 - (-wk.s.sigma[j] * dt).exp();
                let wgt = trans[i] * a;
                if wgt > min_weight {
                    wk.sel.push(j);
                    wk.sel_w.push(wgt);
                }
                dep[i] += wgt * t;
                trans[i] *= 1.0 - a;
            }
            if let Some(f) = split {
                f.forward_colour(&self.params, &wk.dirs, &wk.sel, &mut wk.s);
            }
            let c = wk.s.rgb();
            for (q, (&j, &wgt)) in wk.sel.iter().zip(&wk.sel_w).enumerate() {
                let (i, at) = (wk.owner[j], if split.is_some() { q } else { j });
                for k in 0..3 {
                    col[i][k] += wgt * c[at * 3 + k];
                }
            }
            alive.retain(|&i| trans[i] >= min_t && has_more(i, &wk.marchers, next));
        }
        for i in 0..len {
            for k in 0..3 {
                or[i * 3 + k] = col[i][k] + trans[i] * bg[k];
            }
            od[i] = dep[i] / self.frame.scale;
            oo[i] = 1.0 - trans[i];
        }
        evaluated
    }

    /// For showing the occupancy grid: per ray, the distance (scene units)
    /// to the first occupied cell and the axis of the face it enters
    /// through, or `None`.
    pub fn trace_occupancy(&self, rays: &[Ray]) -> Vec<Option<(f32, u8)>> {
        use rayon::prelude::*;
        rays.par_iter()
            .map(|r| {
                super::occupancy::first_occupied(&self.grid, &self.march, r.origin, r.dir)
                    .map(|(t, a)| (t / self.frame.scale, a))
            })
            .collect()
    }

    /// For showing the proposal sampler: per ray, the opacity and the
    /// expected depth (scene units) of the first proposal network's
    /// density along it. `None` with another sampler.
    pub fn proposal_density(&self, rays: &[Ray]) -> Option<Vec<(f32, f32)>> {
        use rayon::prelude::*;
        if !matches!(self.config.sampler, super::sampler::Sampler::Proposal(_)) {
            return None;
        }
        let out = rays
            .par_chunks(RENDER_RAYS)
            .map_init(
                || {
                    let mut st = super::sampler::Stage1::default();
                    st.no_grad = true;
                    (st, Vec::new(), Vec::new())
                },
                |(st, marched, offsets), rays| {
                    super::sampler::sample_rays(self, rays, None, marched, offsets, st);
                    let lv = &st.levels[0];
                    let n = lv.n;
                    (0..rays.len())
                        .map(|ri| {
                            if !st.hit[ri] {
                                return (0.0, 0.0);
                            }
                            let (w, e) = (&lv.w[ri * n..(ri + 1) * n], &lv.edges[ri * (n + 1)..(ri + 1) * (n + 1)]);
                            let op: f32 = w.iter().sum();
                            let d: f32 = (0..n).map(|j| w[j] * 0.5 * (e[j] + e[j + 1])).sum();
                            (op, d / op.max(1e-6) / self.frame.scale)
                        })
                        .collect::<Vec<_>>()
                },
            )
            .flatten()
            .collect();
        Some(out)
    }

    /// Renders a camera view at the intrinsics' resolution (evaluation
    /// quality: rays stop at transmittance 1e-4).
    pub fn render_view(&self, frame: &Frame, k: &Intrinsics, bg: [f32; 3]) -> RenderedView {
        self.render_view_with(frame, k, bg, MIN_TRANSMITTANCE)
    }

    /// As [`NerfModel::render_view`], rays stopping at transmittance `min_t`.
    pub fn render_view_with(&self, frame: &Frame, k: &Intrinsics, bg: [f32; 3], min_t: f32) -> RenderedView {
        let (w, h) = (k.width, k.height);
        let rays: Vec<Ray> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| ray(frame, k, x as f32 + 0.5, y as f32 + 0.5))
            .collect();
        let n = rays.len();
        let (mut rgb, mut depth, mut opacity) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
        let samples = self.render_rays(&rays, bg, min_t, &mut rgb, &mut depth, &mut opacity);
        RenderedView { width: w, height: h, rgb, depth, opacity, samples }
    }

    /// Makes `dst` a copy of this model, reusing its parameter and
    /// occupancy buffers where their sizes match (copied on the pool's
    /// threads): for a viewer publishing a model every few steps. A lego
    /// model's `clone()` takes 32-35 ms on one core of a 2-core Xeon (a
    /// fresh 46 MB allocation, page-faulted in); a copy into an existing
    /// one of 10 ms on one core.
    pub fn copy_to(&self, dst: &mut NerfModel) {
        use rayon::prelude::*;
        fn copy(dst: &mut Vec<f32>, src: &[f32]) {
            if dst.len() == src.len() {
                dst.par_chunks_mut(1 << 16).zip(src.par_chunks(1 << 16)).for_each(|(d, s)| d.copy_from_slice(s));
            } else {
                *dst = src.to_vec();
            }
        }
        // Every field named, so that a new one cannot be forgotten here.
        let NerfModel { config, field, params, grid, frame, march, proposals, step } = self;
        let OccupancyGrid { cascades, density, bits, updates } = grid;
        copy(&mut dst.params, params);
        copy(&mut dst.grid.density, density);
        dst.grid.bits.clone_from(bits);
        (dst.grid.cascades, dst.grid.updates) = (*cascades, *updates);
        if dst.proposals.len() == proposals.len() {
            for (d, s) in dst.proposals.iter_mut().zip(proposals) {
                let super::sampler::ProposalNet { field, params } = s;
                d.field = field.clone();
                copy(&mut d.params, params);
            }
        } else {
            dst.proposals = proposals.clone();
        }
        (dst.config, dst.field, dst.frame, dst.march, dst.step) =
            (config.clone(), field.clone(), frame.clone(), *march, *step);
    }

    /// A snapshot of kind `"nerf"`: configuration, step, scene frame, network
    /// parameters, occupancy grid and proposal networks, with Adam's moments
    /// when `adam` is given.
    pub fn to_snapshot(&self, adam: Option<&crate::adam::Adam>) -> Snapshot {
        Snapshot {
            header: SnapshotHeader {
                kind: "nerf".into(),
                config: serde_json::to_value(&self.config).expect("config serialises"),
                step: self.step,
                n_params: self.params.len(),
                groups: self.field.groups(),
                has_optimizer: adam.is_some(),
                meta: serde_json::json!({ "scene": self.frame, "cascades": self.grid.cascades, "grid_updates": self.grid.updates }),
                aux: std::iter::once(("occupancy".to_string(), self.grid.density.len()))
                    .chain(self.proposals.iter().enumerate().map(|(i, p)| (proposal_name(i), p.params.len())))
                    .collect(),
            },
            params: self.params.clone(),
            adam: adam.map(|a| (a.m.clone(), a.v.clone())),
            aux: std::iter::once(self.grid.density.clone())
                .chain(self.proposals.iter().map(|p| p.params.clone()))
                .collect(),
        }
    }

    /// The model of a `"nerf"` snapshot (Adam's moments, if any, are not
    /// read); `path` names the snapshot in errors. Fails on another kind, an
    /// invalid configuration or scene frame, or stored arrays whose sizes do
    /// not match the configuration.
    pub fn from_snapshot(s: &Snapshot, path: &Path) -> Result<Self> {
        let bad = |reason: String| NgpError::Snapshot { path: path.into(), reason };
        if s.header.kind != "nerf" {
            return Err(bad(format!("holds a {:?} model, not a NeRF", s.header.kind)));
        }
        let config: NerfConfig =
            serde_json::from_value(s.header.config.clone()).map_err(|e| bad(format!("bad NeRF config: {e}")))?;
        let frame: SceneFrame = serde_json::from_value(s.header.meta.get("scene").cloned().unwrap_or_default())
            .map_err(|e| bad(format!("bad scene frame: {e}")))?;
        let f = &frame;
        if !(f.aabb_scale.is_finite() && (1.0..=128.0).contains(&f.aabb_scale)) {
            return Err(bad(format!("bad scene frame: aabb_scale must be in 1..=128, got {}", f.aabb_scale)));
        }
        if !(f.scale.is_finite() && f.offset.iter().all(|o| o.is_finite())) {
            return Err(bad(format!("bad scene frame: scale {} and offset {:?} must be finite", f.scale, f.offset)));
        }
        // The parameter count before `new` allocates and initialises them:
        // a header's configuration may ask for gigabytes.
        config.validate().map_err(|e| bad(e.to_string()))?;
        let needed = match config.network {
            NetworkKind::Split => {
                NerfField::with_networks(&config.encoding, &config.density_network, &config.rgb_network, 4).n_params
            }
            NetworkKind::Single => crate::field_single::SingleNerfField::new(&config.encoding).n_params,
        };
        if needed != s.params.len() {
            return Err(bad(format!("{} parameters stored, the configuration needs {needed}", s.params.len())));
        }
        let mut m = Self::new(config, frame, 0).map_err(|e| bad(e.to_string()))?;
        debug_assert_eq!(m.params.len(), needed, "the field of `new`");
        m.params.copy_from_slice(&s.params);
        let occ = s.aux.first().ok_or_else(|| bad("no occupancy grid stored".into()))?;
        if occ.len() != m.grid.density.len() {
            return Err(bad(format!("occupancy grid of {} cells, expected {}", occ.len(), m.grid.density.len())));
        }
        m.grid.density.copy_from_slice(occ);
        for (l, prop) in m.proposals.iter_mut().enumerate() {
            let name = proposal_name(l);
            let i = s.header.aux.iter().position(|(n, _)| *n == name);
            let stored = i.and_then(|i| s.aux.get(i)).ok_or_else(|| bad(format!("no {name} network stored")))?;
            if stored.len() != prop.params.len() {
                return Err(bad(format!(
                    "{name} network of {} parameters, expected {}",
                    stored.len(),
                    prop.params.len()
                )));
            }
            prop.params.copy_from_slice(stored);
        }
        m.grid.updates = s.header.meta.get("grid_updates").and_then(|v| v.as_u64()).unwrap_or(16) as u32;
        m.grid.rebuild_bits();
        m.step = s.header.step;
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::camera::ray;

    fn tiny() -> (NerfModel, Frame) {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = crate::nerf::scene::Scene::load(&dir, "test").unwrap();
        let frame = SceneFrame { aabb_scale: 1.0, scale: scene.scale, offset: scene.offset, has_alpha: true };
        let mut m = NerfModel::new(NerfConfig::for_aabb_scale(1.0), frame, 7).unwrap();
        // Some empty space, so rays stop at different samples.
        for (i, d) in m.grid.density.iter_mut().enumerate() {
            *d = if (i / 300) % 3 == 0 { 1.0 } else { 0.0 };
        }
        m.grid.rebuild_bits();
        (m, scene.frames[0].clone())
    }

    #[test]
    fn fuzz_regression_a_snapshot_header_cannot_ask_for_gigabytes() {
        // fuzz/regressions/snapshot/nerf-6gib-grid: a header whose
        // configuration needs 1.6e9 parameters, with none stored; `new`
        // allocated and initialised 6 GiB before the count was compared.
        let mut config = NerfConfig::for_aabb_scale(1.0);
        config.encoding = HashGridConfig {
            n_levels: 3,
            n_features_per_level: 8,
            log2_hashmap_size: 26,
            base_resolution: 1024,
            per_level_scale: 1.0,
            hashed: true,
        };
        let frame = SceneFrame { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: true };
        let snap = |config: &NerfConfig, frame: &SceneFrame| Snapshot {
            header: SnapshotHeader {
                kind: "nerf".into(),
                config: serde_json::to_value(config).unwrap(),
                step: 0,
                n_params: 0,
                groups: Vec::new(),
                has_optimizer: false,
                meta: serde_json::json!({ "scene": frame }),
                aux: Vec::new(),
            },
            params: Vec::new(),
            adam: None,
            aux: Vec::new(),
        };
        let p = Path::new("big.ngp");
        let e = NerfModel::from_snapshot(&snap(&config, &frame), p).unwrap_err().to_string();
        assert!(e.contains("big.ngp") && e.contains("0 parameters stored, the configuration needs 16106"), "{e}");
        // A scene frame out of range is named.
        let far = SceneFrame { aabb_scale: 1e9, ..frame };
        let e = NerfModel::from_snapshot(&snap(&NerfConfig::for_aabb_scale(1.0), &far), p).unwrap_err().to_string();
        assert!(e.contains("aabb_scale must be in 1..=128, got 1000000000"), "{e}");
    }

    #[test]
    fn copy_to_makes_an_equal_model_whatever_it_overwrites() {
        let (mut m, _) = tiny();
        m.step = 17;
        m.grid.updates = 3;
        m.params.iter_mut().enumerate().for_each(|(i, p)| *p = i as f32 * 1e-6);
        let same = |a: &NerfModel, b: &NerfModel| {
            assert_eq!(a.params, b.params);
            assert_eq!(
                (&a.grid.density, &a.grid.bits, a.grid.updates),
                (&b.grid.density, &b.grid.bits, b.grid.updates)
            );
            assert_eq!((&a.config, a.step, a.proposals.len()), (&b.config, b.step, b.proposals.len()));
            for (p, q) in a.proposals.iter().zip(&b.proposals) {
                assert_eq!(p.params, q.params);
            }
        };
        // Over a model of the same shape (buffers reused) ...
        let (mut dst, _) = tiny();
        let ptr = dst.params.as_ptr();
        m.copy_to(&mut dst);
        same(&m, &dst);
        assert_eq!(dst.params.as_ptr(), ptr, "the parameter buffer is reused");
        // ... and over one of another shape (the proposal sampler).
        let sampler = crate::nerf::sampler::Sampler::Proposal(Default::default());
        let cfg = NerfConfig { sampler, ..NerfConfig::for_aabb_scale(1.0) };
        let prop = NerfModel::new(cfg, m.frame.clone(), 1).unwrap();
        assert!(!prop.proposals.is_empty());
        let mut other = prop.clone();
        m.copy_to(&mut other);
        same(&m, &other);
        // A proposal model over this one, and over a proposal model.
        let mut back = m.clone();
        prop.copy_to(&mut back);
        same(&prop, &back);
        let mut again = NerfModel::new(prop.config.clone(), m.frame.clone(), 2).unwrap();
        prop.copy_to(&mut again);
        same(&prop, &again);
    }

    #[test]
    fn rendering_does_not_depend_on_threads_or_batching() {
        let (m, f) = tiny();
        let k = f.intrinsics.resized(20, 13);
        let rays: Vec<Ray> = (0..13)
            .flat_map(|y| (0..20).map(move |x| (x, y)))
            .map(|(x, y)| ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
            .collect();
        let run = |threads: usize, rays: &[Ray]| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let n = rays.len();
            let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
            let s = pool.install(|| m.render_rays(rays, [1.0; 3], 0.01, &mut c, &mut d, &mut o));
            (c, d, o, s)
        };
        let a = run(1, &rays);
        let b = run(3, &rays);
        assert_eq!((&a.0, &a.1, &a.2, a.3), (&b.0, &b.1, &b.2, b.3));
        assert!(a.3 > 0 && a.2.iter().any(|&o| o > 0.01), "nothing rendered");
        // The interactive variant without a cone: the same image up to rounding.
        let n = rays.len();
        let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
        m.render_rays_lod(&rays, [1.0; 3], 0.01, 0.0, &mut c, &mut d, &mut o);
        let diff = c.iter().zip(&a.0).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(diff < 1e-3, "lod render differs by {diff}");
        // Each ray alone gives its pixel of the batch.
        for i in [0, 77, 259] {
            let one = run(1, &rays[i..i + 1]);
            assert_eq!((one.0.as_slice(), one.1[0], one.2[0]), (&a.0[i * 3..i * 3 + 3], a.1[i], a.2[i]), "ray {i}");
        }
    }

    #[test]
    fn occupancy_and_proposal_views() {
        let (m, f) = tiny();
        let k = f.intrinsics.resized(16, 16);
        let rays: Vec<Ray> = (0..16).map(|x| ray(&f, &k, x as f32 + 0.5, 8.5)).collect();
        let occ = m.trace_occupancy(&rays);
        assert!(occ.iter().any(|h| h.is_some()));
        assert!(occ.iter().flatten().all(|&(t, a)| t > 0.0 && a < 3));
        // Not the proposal sampler: no proposal view.
        assert!(m.proposal_density(&rays).is_none());
        let cfg = NerfConfig {
            sampler: super::super::sampler::Sampler::Proposal(Default::default()),
            ..NerfConfig::for_aabb_scale(1.0)
        };
        let p = NerfModel::new(cfg, m.frame.clone(), 1).unwrap();
        let v = p.proposal_density(&rays).unwrap();
        assert_eq!(v.len(), rays.len());
        assert!(v.iter().all(|&(o, d)| (0.0..=1.0).contains(&o) && d >= 0.0));
        assert!(v.iter().any(|&(o, _)| o > 0.0));
    }
}
