//! Rendering a NeRF model on the CPU: one entry, [`NerfModel::render`],
//! for evaluation and interactive quality ([`RenderQuality`]), camera
//! views ([`NerfModel::render_view`]), and the occupancy and proposal
//! overlays of the viewer.

use super::camera::{Ray, ray};
use super::model::NerfModel;
use super::occupancy::{MIN_TRANSMITTANCE, MarchParams, Marcher};
use super::scene::{Frame, Intrinsics};
use crate::field::{NerfNetwork, NerfScratch};

/// How a render marches and shades its rays.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RenderQuality {
    /// Evaluation: the occupancy grid marched cell by cell
    /// (`occupancy::march`, as the GPU marches; the CPU trainer's block
    /// march gives the same samples up to rounding with a constant step),
    /// every sample that adds to a pixel shaded, the MLPs in f32.
    Eval,
    /// Interactive: the march skips each empty block of the occupancy grid,
    /// up to 32^3 cells, in one jump (`MarchAccel`; the same samples up to
    /// rounding), steps at least `cone_angle * t` at distance `t`
    /// (instant-ngp's cone marching; `1 / focal` in pixels matches a step
    /// to the pixel's footprint; 0: the trained steps), shades only samples
    /// whose weight exceeds [`LOD_MIN_WEIGHT`]; on a CPU with AMX-BF16 the
    /// MLPs run in bfloat16 on its tiles (`mlp_amx`; `NGP_NO_AMX=1`: f32).
    Interactive {
        /// The least step as a fraction of the distance along the ray.
        cone_angle: f32,
    },
    /// As `Interactive`, marching cell by cell without the jumps, in f32:
    /// the samples of the GPU's interactive render (its parity oracle).
    /// With cone steps the jumps land on other (as good) samples than the
    /// cell march does.
    InteractiveCells {
        /// The least step as a fraction of the distance along the ray.
        cone_angle: f32,
    },
}

/// Where a render writes, per ray: colour (3 values), depth and opacity.
pub struct RenderOut<'a> {
    /// `rays * 3` colour values.
    pub rgb: &'a mut [f32],
    /// Expected depth per ray, in the scene's units (unit-cube distance over `scale`).
    pub depth: &'a mut [f32],
    /// 1 - the ray's final transmittance.
    pub opacity: &'a mut [f32],
}

impl<'a> RenderOut<'a> {
    /// The three outputs.
    pub fn of(rgb: &'a mut [f32], depth: &'a mut [f32], opacity: &'a mut [f32]) -> Self {
        Self { rgb, depth, opacity }
    }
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
    /// Expected depth per pixel along its ray, in the scene's units (the
    /// transforms' units: unit-cube distance over `scale`).
    pub depth: Vec<f32>,
    /// Opacity per pixel, 1 - the ray's final transmittance, in [0, 1].
    pub opacity: Vec<f32>,
    /// Field samples the render evaluated.
    pub samples: u64,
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

/// How [`NerfModel::render_rays_with`] renders (from [`RenderQuality`]): for evaluation (every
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
    /// Renders rays in waves of samples, each ray stopping once its
    /// transmittance falls below `min_t` (1e-4 for evaluation, as
    /// instant-ngp's scripts; 0.01 is its interactive default), marched and
    /// shaded as `quality` says, into `out`. Waves grow from 4 to 16
    /// samples per ray (rays that meet a surface stop within a few samples;
    /// the later, longer waves keep the batches large); tasks of 128 rays
    /// are balanced dynamically over the pool. The result does not depend
    /// on the waves or the thread count. Returns the field samples
    /// evaluated.
    pub fn render(&self, rays: &[Ray], bg: [f32; 3], min_t: f32, quality: RenderQuality, out: RenderOut) -> u64 {
        let (mode, cone_angle) = match quality {
            RenderQuality::Eval => (RenderMode::Eval, 0.0),
            RenderQuality::Interactive { cone_angle } => (RenderMode::Lod, cone_angle),
            RenderQuality::InteractiveCells { cone_angle } => (RenderMode::LodCells, cone_angle),
        };
        let mp = MarchParams { cone_angle: self.march.cone_angle.max(cone_angle), ..self.march };
        self.render_rays_with(rays, bg, min_t, &mp, mode, out.rgb, out.depth, out.opacity)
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
        let occupancy = self.config.sampler.marches_grid();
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

    /// One task of [`NerfModel::render`]; returns the samples evaluated.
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
        // Where each ray's samples come from: the occupancy sampler's
        // marched wave by wave, only as far as the ray gets before it turns
        // opaque (the same samples as marching it whole: march_blocks with
        // `accel`, interactive; else march, cell by cell); the other
        // samplers' all sampled up front.
        let lazy = self.config.sampler.marches_grid();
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
        let out = RenderOut { rgb: &mut rgb, depth: &mut depth, opacity: &mut opacity };
        let samples = self.render(&rays, bg, min_t, RenderQuality::Eval, out);
        RenderedView { width: w, height: h, rgb, depth, opacity, samples }
    }
}
