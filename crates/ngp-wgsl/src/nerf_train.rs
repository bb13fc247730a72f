//! NeRF training and rendering on the GPU. A training step is one
//! submission with no readback:
//! 1. every 16 steps an occupancy-grid update (the CPU trainer's schedule of
//!    cells; density at jittered points of them through the fused field),
//! 2. rays (march.wgsl `gen_rays`: random frame, pixel, sub-pixel offset,
//!    a random background per ray when the images have alpha, start jitter),
//! 3. count / prefix-sum / fill through the occupancy grid into packed
//!    sample buffers (rays that would overflow the sample capacity are
//!    dropped whole),
//! 4. a density-only pass over the marched samples, then compaction to the
//!    samples each ray uses before its transmittance falls below 1e-4
//!    (count / prefix-sum / copy), as the CPU trainer,
//! 5. the fused field forward on the compacted samples, compositing with
//!    the loss and its backward, the fused field backward (indirect
//!    dispatches sized by the device's own sample counts), Adam.
//!
//! The step's counters (samples marched and used) are read back
//! asynchronously to adapt the ray batch to `target_samples` used samples
//! by the CPU trainer's rule, [`COUNT_LAG`] steps late (the CPU's adapt the
//! next step): a run's batches depend on its seed, not the device's pace.
//! Same model, parameter layout, grid and snapshot as
//! `ngp_core::nerf::NerfTrainer`, so snapshots move between the backends.
//! Supported: the occupancy, uniform and proposal samplers (the proposal
//! networks' levels, fine samples, interlevel loss and Adam in
//! `crate::proposal`, recorded in the same submission), scene contraction
//! and the distortion loss, with instant-ngp's split networks (SH degree
//! 4) or the seed's single network (`nerf_net`); the rest is a clear
//! `Unsupported` error (the CLI's `--device auto` then uses the CPU).
//! Renders march the same samplers on the device: the occupancy grid,
//! uniform samples, or the proposal networks' levels (`crate::proposal`),
//! without jitter, in waves of samples per ray ([`RENDER_WAVES`]).

use ngp_core::adam::{Adam, ParamGroup};
use ngp_core::field::NerfNetwork;
use ngp_core::image_io::mse_to_psnr;
use ngp_core::nerf::crop::CropMap;
use ngp_core::nerf::model::{NerfConfig, NerfModel, RenderedView};
use ngp_core::nerf::occupancy::{MAX_SAMPLES_PER_RAY, MIN_STEP, MIN_TRANSMITTANCE, TRAIN_WAVES, UpdateCounts};
use ngp_core::nerf::sampler::Sampler;
use ngp_core::nerf::scene::{Frame, Intrinsics, Scene};
use ngp_core::nerf::schedule;
use ngp_core::nerf::step::{BatchCounts, NerfOps, NerfSchedule};
use ngp_core::nerf::step_sampler::StepRules;
use ngp_core::nerf::trainer::StepStats;
use ngp_core::progress::{Budget, Progress};
use ngp_core::train::{StepReport, TrainBackend};

use crate::adam::{AdamBuffers, GpuAdam, GpuEma};
use crate::composite::{CompositeBuffers, GpuComposite, PARTIAL_FLOATS, RAY_OUT_FLOATS, sum_partials};
use crate::context::{GpuContext, PendingRead};
use crate::display::{DisplayMode, GpuDisplay, GpuImage, PIXEL_FLOATS};
use crate::error::{GpuError, Result};
use crate::march::{
    CURSOR_WORDS, CellParams, FWD_ARGS, GpuMarch, INFO_WORDS, ImageChunks, MarchInfo, MarchParams, MarchUniforms,
    RayBuffers, pack_frames, pack_masks,
};
use crate::nerf::{NerfForward, OUT_FLOATS};
use crate::nerf_net::{GpuDensity, GpuNerfNet};
use crate::nerf_step::{StepBuffers, StepKernels};
use crate::occupancy::GpuOccupancy;
use crate::proposal::{GpuProposalNets, LevelBuffers};
use crate::sample::GpuToF16;
use crate::shaders::{self, Scatter, Storage};

/// Rays per render batch at most.
const RENDER_RAYS: usize = 1 << 16;
/// Samples per ray of a render batch's waves: each ray marches at most
/// this many more, composites them and stops once opaque (as the CPU's
/// interactive render); they sum to the march's cap. Before the last,
/// a batch's wave fits any device's sample capacity (2^16 x 32 samples).
const RENDER_WAVES: [u32; 6] = [4, 4, 8, 16, 32, 960];
const _: () = assert!(
    RENDER_WAVES[0] + RENDER_WAVES[1] + RENDER_WAVES[2] + RENDER_WAVES[3] + RENDER_WAVES[4] + RENDER_WAVES[5]
        == MAX_SAMPLES_PER_RAY as u32
);

/// The batch (`target_samples`) NeRF training uses on `ctx` by default:
/// instant-ngp's 2^18 on a hardware GPU; `None` on a software adapter,
/// which keeps the CPU's default (2^16).
pub fn default_target_samples(ctx: &crate::context::GpuContext) -> Option<u32> {
    (!ctx.info.is_software).then_some(1 << 18)
}

/// Whether the GPU path runs a configuration (an `Unsupported` error saying why not).
pub fn check_supported(config: &NerfConfig) -> Result<()> {
    match config.sampler {
        Sampler::Occupancy => {}
        Sampler::Uniform { n } if n as usize > MAX_SAMPLES_PER_RAY => {
            return Err(GpuError::Unsupported(format!(
                "the uniform sampler on the GPU takes at most {MAX_SAMPLES_PER_RAY} samples per ray, not {n}"
            )));
        }
        Sampler::Uniform { .. } => {}
        Sampler::Proposal(pc) if crate::proposal::GpuProposal::max_n1(&pc) > MAX_SAMPLES_PER_RAY => {
            return Err(GpuError::Unsupported(format!(
                "the proposal sampler on the GPU takes at most {MAX_SAMPLES_PER_RAY} fine samples per ray, not {}",
                crate::proposal::GpuProposal::max_n1(&pc)
            )));
        }
        Sampler::Proposal(_) => {}
    }
    Ok(())
}

/// The network of a model the GPU can run, or why not.
pub(crate) fn gpu_field(model: &NerfModel) -> Result<&NerfNetwork> {
    check_supported(&model.config)?;
    Ok(&model.field)
}

/// A NeRF model on the device: kernels, parameters and occupancy grid, and
/// what rendering needs. `model` is the CPU-side description (its
/// parameters and grid are those it was created with; the device's are
/// read back by [`GpuNerfTrainer::to_model`]).
pub struct GpuNerfModel {
    /// The device the model lives on.
    pub ctx: GpuContext,
    /// The CPU-side description: configuration, field layout, march parameters, scene frame (parameters and
    /// grid as of creation).
    pub model: NerfModel,
    /// The fused NeRF field kernels (f32 storage): training and f32 renders.
    pub field: GpuNerfNet,
    /// The density pass (the occupancy sampler's compaction, grid updates).
    pub density: GpuDensity,
    /// The ray generation and marching kernels.
    pub march: GpuMarch,
    /// The compositing kernels.
    pub composite: GpuComposite,
    /// The flat parameters, one f32 each, laid out as the CPU's network (`NerfField`: grid, density MLP,
    /// colour MLP; `SingleNerfField`: grid, five layers).
    pub params: wgpu::Buffer,
    /// The occupancy grid on the device (optical thicknesses, bitfield, occupied-cell prefix sums).
    pub occupancy: GpuOccupancy,
    /// The proposal networks (the proposal sampler's models).
    pub proposal: Option<GpuProposalNets>,
    render: Option<RenderBuffers>,
    f16: Option<F16Render>,
    /// Tests' smaller render sample capacity and read-back band (pixels).
    render_limits: (Option<usize>, Option<usize>),
}

/// Rendering with 16-bit storage: the forward kernels and the f16 copy of
/// the parameters (refreshed at every render).
struct F16Render {
    field: GpuNerfNet,
    params: wgpu::Buffer,
    convert: GpuToF16,
}

struct RenderBuffers {
    bufs: RayBuffers,
    /// The proposal levels' buffers (the proposal sampler's models).
    levels: Vec<LevelBuffers>,
    field_out: wgpu::Buffer,
    ray_out: wgpu::Buffer,
    partials: wgpu::Buffer,
    images: ImageChunks,
    /// The render cursor and the march counters, copied together for the
    /// one read of a render.
    counters: wgpu::Buffer,
    /// The per-pixel buffer of renders read back to the host.
    display: GpuDisplay,
}

/// Words of a step's counters: the march's and the compaction's
/// (`INFO_WORDS` each), then the occupancy grid's occupied fraction (f32 bits).
pub(crate) const STEP_COUNTER_WORDS: usize = 2 * INFO_WORDS + 1;

/// Records copying the march and the compaction counters of `b` and the
/// occupied fraction of `occ` into `dst` ([`STEP_COUNTER_WORDS`]), for one read of all.
fn copy_counters(enc: &mut wgpu::CommandEncoder, b: &RayBuffers, occ: &GpuOccupancy, dst: &wgpu::Buffer) {
    let w = (INFO_WORDS * 4) as u64;
    enc.copy_buffer_to_buffer(&b.info, 0, dst, 0, w);
    enc.copy_buffer_to_buffer(&b.info_c, 0, dst, w, w);
    enc.copy_buffer_to_buffer(occ.fraction_buffer(), GpuOccupancy::FRACTION_AT, dst, 2 * w, 4);
}

/// The occupied fraction in a step's counters.
fn counted_occupancy(c: &[u32]) -> f64 {
    f32::from_bits(c[2 * INFO_WORDS]) as f64
}

/// The largest sample capacity the per-sample buffers (`floats` per
/// sample at most) and an indirect dispatch of `wg`-wide workgroups allow.
fn capacity_limit(ctx: &GpuContext, floats: usize, wg: u32) -> usize {
    let limit = ctx.binding_limit();
    ((limit / (floats.max(OUT_FLOATS) as u64 * 4)) as usize).min(65535 * wg as usize)
}

/// The march parameters of a training step of `n_rays` rays at `step`
/// over `frames` (their number, whether their images have alpha).
fn step_params(
    gpu: &GpuNerfModel,
    bufs: &RayBuffers,
    seed: u32,
    step: u32,
    n_rays: usize,
    frames: (usize, bool),
) -> MarchParams {
    let sampler = gpu.model.config.sampler;
    MarchParams {
        seed,
        step,
        n_frames: frames.0 as u32,
        mode: 0,
        has_alpha: frames.1 as u32,
        bwd_wg: gpu.field.backward_workgroup(),
        // The occupancy sampler's rays march in waves, jumping empty
        // blocks, and stop where they turn opaque; the others keep every sample.
        min_t: sampler.training_min_t(),
        blocks: sampler.marches_grid() as u32,
        n_waves: TRAIN_WAVES.len() as u32,
        ..gpu.march_params(n_rays, bufs.capacity, step)
    }
}

impl GpuNerfModel {
    /// Uploads a model (a snapshot of either backend).
    pub fn new(ctx: &GpuContext, model: &NerfModel) -> Result<Self> {
        let f = gpu_field(model)?;
        let field = GpuNerfNet::new(ctx, f, Storage::F32, Scatter::Auto)?;
        let density = GpuDensity::new(ctx, f)?;
        let proposal = match model.config.sampler {
            Sampler::Proposal(pc) => Some(GpuProposalNets::new(ctx, pc, &model.proposals)?),
            _ => None,
        };
        Ok(Self {
            proposal,
            density,
            ctx: ctx.clone(),
            field,
            march: GpuMarch::new(ctx)?,
            composite: GpuComposite::new(ctx)?,
            params: ctx.upload("NeRF parameters", &model.params)?,
            occupancy: GpuOccupancy::new(ctx, &model.grid)?,
            model: model.clone(),
            render: None,
            f16: None,
            render_limits: (None, None),
        })
    }

    /// The storage of rendering's forward passes: F16 keeps hash features
    /// and weights in 16 bits (needs SHADER_F16); training stays f32.
    pub fn set_render_storage(&mut self, storage: Storage) -> Result<()> {
        self.f16 = match storage {
            Storage::F32 => None,
            Storage::F16 => {
                let ctx = &self.ctx;
                let f = gpu_field(&self.model)?;
                let field = GpuNerfNet::new(ctx, f, Storage::F16, Scatter::Auto)?;
                let params = GpuToF16::alloc(ctx, self.model.params.len())?;
                Some(F16Render { field, params, convert: GpuToF16::new(ctx)? })
            }
        };
        Ok(())
    }

    /// The march parameters of `n_rays` rays at training step `step` (the
    /// step's sampler rules, the CPU's: `StepRules`).
    pub(crate) fn march_params(&self, n_rays: usize, capacity: usize, step: u32) -> MarchParams {
        let mp = &self.model.march;
        let rules = StepRules::of(&self.model.config.sampler, step);
        MarchParams {
            n_rays: n_rays as u32,
            uniform_n: rules.uniform.unwrap_or(0),
            proposal_n: rules.fine.unwrap_or(0) as u32,
            contract: self.model.config.contract as u32,
            capacity: capacity as u32,
            cascades: self.model.grid.cascades as u32,
            max_samples: MAX_SAMPLES_PER_RAY as u32,
            aabb_lo: mp.aabb_lo,
            aabb_hi: mp.aabb_hi,
            cone_angle: mp.cone_angle,
            max_step: mp.max_step,
            min_step: MIN_STEP,
            crop: mp.crop.unwrap_or(CropMap::NONE).rows,
            ..Default::default()
        }
    }

    /// Renders a camera view at the intrinsics' resolution, rays stopping at
    /// transmittance `min_t` (as `NerfModel::render_view_with`), read back
    /// once per band of at most [`GpuDisplay::max_pixels`] pixels.
    pub fn render_view(&mut self, frame: &Frame, k: &Intrinsics, bg: [f32; 3], min_t: f32) -> Result<RenderedView> {
        let ctx = self.ctx.clone();
        let n_pix = k.width as usize * k.height as usize;
        let (mut rgb, mut depth, mut opacity) = (vec![0f32; n_pix * 3], vec![0f32; n_pix], vec![0f32; n_pix]);
        let band = self.render_limits.1.unwrap_or(GpuDisplay::max_pixels(&ctx)).max(1);
        let mut samples = 0;
        for start in (0..n_pix).step_by(band) {
            let range = start..(start + band).min(n_pix);
            self.render_buffers()?.display.begin(&ctx, range.len())?;
            samples += self.render_range(None, frame, k, bg, min_t, self.model.march.cone_angle, range.clone())?;
            let rb = self.render.as_ref().expect("render buffers");
            let px = rb.display.read_pixels(&ctx, range.len())?;
            for (o, i) in px.chunks_exact(PIXEL_FLOATS).zip(range) {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&o[..3]);
                opacity[i] = o[3];
                depth[i] = o[4];
            }
        }
        Ok(RenderedView { width: k.width, height: k.height, rgb, depth, opacity, samples })
    }

    /// Renders a camera view into a display image on the device, nothing
    /// read back but the render's counters: rays stop at transmittance
    /// `min_t` and step at least `cone_angle x t` (as
    /// `NerfModel::render` with `RenderQuality::InteractiveCells`: no jumps over empty blocks).
    /// Returns the samples evaluated. The image's buffer is replaced when
    /// it is too small (see [`GpuImage::reserve`]).
    #[allow(clippy::too_many_arguments)]
    pub fn render_display(
        &mut self,
        display: &mut GpuDisplay,
        image: &mut GpuImage,
        frame: &Frame,
        k: &Intrinsics,
        bg: [f32; 3],
        min_t: f32,
        cone_angle: f32,
        mode: DisplayMode,
    ) -> Result<u64> {
        let ctx = self.ctx.clone();
        let n_pix = k.width as usize * k.height as usize;
        image.reserve(&ctx, n_pix)?;
        display.begin(&ctx, n_pix)?;
        self.render_buffers()?;
        let cone = self.model.march.cone_angle.max(cone_angle);
        let samples = self.render_range(Some(display), frame, k, bg, min_t, cone, 0..n_pix)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        display.colorize(&ctx, &mut enc, image, k.width, k.height, mode)?;
        ctx.submit([enc.finish()]);
        Ok(samples)
    }

    /// Renders with room for only `capacity` samples a batch and reads back
    /// bands of `band` pixels (tests: rays dropped, several bands).
    #[doc(hidden)]
    pub fn set_render_limits(&mut self, capacity: usize, band: usize) {
        self.render_limits = (Some(capacity), Some(band));
        self.render = None;
    }

    /// The render buffers, made at the first render.
    fn render_buffers(&mut self) -> Result<&mut RenderBuffers> {
        if self.render.is_none() {
            let ctx = &self.ctx;
            let stride = self.density.stride();
            // Per sample: positions, directions, dt and t, the field's output
            // (no density pass: the waves shade their samples directly).
            let capacity = self.render_limits.0.unwrap_or(capacity_limit(ctx, OUT_FLOATS, 64).min(1 << 22));
            // A proposal batch's levels fit one binding; its fine edges N1max + 1 per ray.
            let rays = self.proposal.as_ref().map_or(RENDER_RAYS, |p| RENDER_RAYS.min(p.max_rays(ctx)));
            let mut bufs = RayBuffers::new(ctx, rays, capacity, stride, false)?;
            let mut levels = Vec::new();
            if let Some(p) = &self.proposal {
                bufs = bufs.with_fine(ctx, crate::proposal::GpuProposal::max_n1(&p.config) + 1)?;
                levels = p.level_buffers(ctx, rays)?;
            }
            self.render = Some(RenderBuffers {
                bufs,
                levels,
                field_out: ctx.zeros("render field outputs", capacity * OUT_FLOATS)?,
                ray_out: ctx.zeros("render ray outputs", RENDER_RAYS * RAY_OUT_FLOATS)?,
                partials: ctx.zeros("render partials", self.composite.n_partials(RENDER_RAYS) * PARTIAL_FLOATS)?,
                images: ImageChunks::empty(ctx)?,
                counters: ctx.zeros("render counters", CURSOR_WORDS + INFO_WORDS)?,
                display: GpuDisplay::new(ctx)?,
            });
        }
        Ok(self.render.as_mut().expect("render buffers"))
    }

    /// Renders pixels `range` of a view (raster order) into `display`'s
    /// per-pixel buffer, begun for `range.len()` pixels (the render
    /// buffers' own display when `None`). Batches of rays go one after the
    /// other with the same bound dispatches: rays generated, then in waves
    /// ([`RENDER_WAVES`]) marched on, shaded and composited until each is
    /// opaque or out of samples, then scattered. The render cursor on the
    /// device moves from batch to batch, so a render reads back only the
    /// cursor and its sample count at the end (again, with more batches,
    /// when the last wave dropped rays). Returns the samples evaluated.
    #[allow(clippy::too_many_arguments)]
    fn render_range(
        &self,
        display: Option<&GpuDisplay>,
        frame: &Frame,
        k: &Intrinsics,
        bg: [f32; 3],
        min_t: f32,
        cone_angle: f32,
        range: std::ops::Range<usize>,
    ) -> Result<u64> {
        let ctx = &self.ctx;
        check_supported(&self.model.config)?;
        let rb = self.render.as_ref().expect("render buffers");
        let display = display.unwrap_or(&rb.display);
        if range.is_empty() {
            return Ok(0);
        }
        let (field, params) = match &self.f16 {
            Some(h) => {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                h.convert.convert(ctx, &mut enc, &self.params, &h.params, self.model.params.len())?;
                ctx.submit([enc.finish()]);
                (&h.field, &h.params)
            }
            None => (&self.field, &self.params),
        };
        let f = Frame { intrinsics: *k, ..frame.clone() };
        let frames = ctx.upload("render camera", &pack_frames(std::slice::from_ref(&f), &[(0, 0)]))?;
        let batch = rb.bufs.max_rays.min(range.len());
        let (start, end) = (range.start as u32, range.end as u32);
        ctx.write(&rb.bufs.cursor, &[start, batch as u32, end, batch as u32]);
        ctx.write(&rb.bufs.info, &[0u32; INFO_WORDS]);
        let b = &rb.bufs;
        let p = MarchParams {
            mode: 1,
            bg_r: bg[0],
            bg_g: bg[1],
            bg_b: bg[2],
            jitter: 0.5,
            n_frames: 1,
            min_t,
            cone_angle,
            ..self.march_params(batch, b.capacity, self.model.step)
        };
        let u = MarchUniforms::new(ctx, &p, b);
        let gen_rays = self.march.bind_gen(ctx, &u, &frames, &rb.images, b)?;
        // The proposal levels place each batch's fine edges (no jitter in render mode).
        let sampling = match &self.proposal {
            Some(nets) => {
                let mut s = nets.bind_sampling(ctx, &rb.levels, &u, b)?;
                s.set_batch(ctx, batch, p.proposal_n);
                Some(s)
            }
            None => None,
        };
        let mut steps = Vec::new();
        let cb = || CompositeBuffers {
            samples: &rb.field_out,
            dtt: &b.dtt,
            offsets: &b.offsets,
            rays: &b.rays,
            d_samples: &b.d_samples,
            ray_out: &rb.ray_out,
            partials: &rb.partials,
        };
        for (i, &w) in RENDER_WAVES.iter().enumerate() {
            let pw = MarchParams { max_samples: w, ..p };
            let uw = MarchUniforms::new(ctx, &pw, b);
            steps.extend(self.march.bind_count_fill(ctx, &uw, &self.occupancy, b)?);
            let fb = NerfForward { params, positions: &b.positions, dirs: &b.dirs, out: &rb.field_out };
            steps.push(field.bind_forward_indirect(ctx, fb, b.capacity, &b.info, FWD_ARGS)?);
            let last = i + 1 == RENDER_WAVES.len();
            steps.push(self.composite.bind_wave(ctx, cb(), &b.ray_geo, batch, min_t, i == 0, last)?);
        }
        let scale = self.model.frame.scale;
        steps.extend(display.bind_scatter(ctx, &rb.ray_out, &b.info, &b.cursor, range.start, batch, scale)?);
        let (mut at, mut batches) = (range.start, range.len().div_ceil(batch));
        loop {
            for _ in 0..batches {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                let sample = sampling.iter().flat_map(|s| s.steps());
                shaders::record(&mut enc, std::iter::once(&gen_rays).chain(sample).chain(&steps));
                ctx.submit([enc.finish()]);
            }
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&b.cursor, 0, &rb.counters, 0, (CURSOR_WORDS * 4) as u64);
            let w = (INFO_WORDS * 4) as u64;
            enc.copy_buffer_to_buffer(&b.info, 0, &rb.counters, (CURSOR_WORDS * 4) as u64, w);
            ctx.submit([enc.finish()]);
            let c: Vec<u32> = ctx.read("render counters", &rb.counters, CURSOR_WORDS + INFO_WORDS)?;
            let next = c[0] as usize;
            if next >= range.end {
                return Ok(MarchInfo::of(&c[CURSOR_WORDS..]).kept_total());
            }
            if next <= at {
                return Err(GpuError::Unsupported("a ray's samples exceed the render sample capacity".into()));
            }
            // Rays were dropped: as many more batches as this round's pace needs.
            let per = (next - at).div_ceil(batches);
            batches = (range.end - next).div_ceil(per);
            at = next;
        }
    }

    /// Copies another device model's parameters and occupancy bits into
    /// this one, device to device (nothing is read back): how a viewer's
    /// render copy follows a trainer. `step` is the source's training step.
    pub fn copy_from(&mut self, src: &GpuNerfModel, step: u32) -> Result<()> {
        let same_proposal = match (&self.proposal, &src.proposal) {
            (Some(a), Some(b)) => a.same_shape(b),
            (a, b) => a.is_none() && b.is_none(),
        };
        let same = self.params.size() == src.params.size()
            && self.occupancy.bits.size() == src.occupancy.bits.size()
            && self.model.config.encoding == src.model.config.encoding
            && same_proposal;
        if !same {
            return Err(GpuError::Unsupported("copy_from: the models differ in shape".into()));
        }
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(&src.params, 0, &self.params, 0, src.params.size());
        enc.copy_buffer_to_buffer(&src.occupancy.bits, 0, &self.occupancy.bits, 0, src.occupancy.bits.size());
        if let (Some(d), Some(s)) = (&self.proposal, &src.proposal) {
            d.record_copy(&mut enc, s);
        }
        self.ctx.submit([enc.finish()]);
        self.model.step = step;
        Ok(())
    }

    /// Renders at evaluation quality (rays stop at transmittance 1e-4).
    pub fn render_eval(&mut self, frame: &Frame, k: &Intrinsics, bg: [f32; 3]) -> Result<RenderedView> {
        self.render_view(frame, k, bg, MIN_TRANSMITTANCE)
    }
}

/// Statistics of the training so far, from the device's counters.
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuNerfStats {
    /// Samples composited and back-propagated (those each ray uses before
    /// it turns opaque).
    pub samples_used: u64,
    /// Samples marched (density pass), those of dropped rays included.
    pub samples_marched: u64,
    /// Training rays generated so far (every batch's rays, those dropped for overflowing the capacity included).
    pub rays: u64,
}

/// Steps between a step and the one whose batch its counts adapt: the
/// host records step `s` with the counts of step `s - COUNT_LAG`, waiting
/// for them if need be, so it runs at most this many steps ahead of the
/// device and the device always has the step after them queued. (The
/// CPU's counts adapt the very next step.)
pub const COUNT_LAG: u32 = 2;

/// A step's counters on their way back to the host.
struct LaggedCounts {
    read: PendingRead,
    /// The step's submission, to wait for it alone.
    submission: wgpu::SubmissionIndex,
    /// The counters once taken (their staging slot free again).
    got: Option<Vec<u32>>,
    step: u32,
    rays: usize,
}

impl LaggedCounts {
    /// The counters, waited for if they have not arrived.
    fn take(&mut self, ctx: &GpuContext) -> Result<&[u32]> {
        if self.got.is_none() {
            self.got = Some(self.read.wait_for::<u32>(ctx, self.submission.clone())?);
        }
        Ok(self.got.as_deref().unwrap_or_default())
    }
}

/// The NeRF trainer on the device.
pub struct GpuNerfTrainer {
    /// The model on the device: kernels, parameters and occupancy grid.
    pub gpu: GpuNerfModel,
    /// Steps taken (submitted, not necessarily finished on the device).
    pub step: u32,
    /// The step the trainer started at (the proposal networks' Adam counts
    /// its steps from here, as the CPU trainer's fresh Adam of each).
    first_step: u32,
    /// The shared rules across steps (the ray batch).
    schedule: NerfSchedule,
    /// The first batch's rays: the shared probe of the model's grid as
    /// uploaded (the device's first grid update is not read back for it).
    probe: usize,
    /// The step being recorded (its grid update and batch), submitted by
    /// [`GpuNerfTrainer::finish_step`].
    enc: Option<wgpu::CommandEncoder>,
    /// Counts of the training so far: `rays` kept on the host at each step, the sample counts refreshed by
    /// [`GpuNerfTrainer::read_stats`].
    pub stats: GpuNerfStats,
    seed: u32,
    groups: Vec<ParamGroup>,
    adam: GpuAdam,
    /// The EMA of the weights, recorded after Adam, when the optimiser keeps one.
    ema: Option<GpuEma>,
    /// Adam's first moment, one f32 per parameter.
    pub m: wgpu::Buffer,
    /// Adam's second moment, one f32 per parameter.
    pub v: wgpu::Buffer,
    /// The gradient the backward accumulates, one f32 per parameter (Adam clears it).
    pub grad: wgpu::Buffer,
    n_frames: usize,
    images: ImageChunks,
    has_alpha: bool,
    /// The training batch's per-ray and per-sample buffers: the largest ray batch, and room for about
    /// 8 x `target_samples` marched samples within the device's limits.
    pub bufs: RayBuffers,
    field_out: wgpu::Buffer,
    ray_out: wgpu::Buffer,
    partials: wgpu::Buffer,
    /// The grid update's cells (its last batch's).
    pub(crate) cells: wgpu::Buffer,
    last_rays: usize,
    /// Both counter blocks of the last step (marching, then compaction),
    /// copied together for one asynchronous read.
    counters: wgpu::Buffer,
    /// The counters of the last [`COUNT_LAG`] steps on their way back.
    pending: std::collections::VecDeque<LaggedCounts>,
    /// Where each step copies its counters: step `s` into `staging[s % COUNT_LAG]`.
    staging: [wgpu::Buffer; COUNT_LAG as usize],
    /// The step's kernels, bound once.
    kernels: StepKernels,
}

impl GpuNerfTrainer {
    /// Trains `model` (fresh, or from a snapshot of either backend, with its
    /// Adam state when given) on `scene`'s images.
    pub fn new(ctx: &GpuContext, model: &NerfModel, adam: Option<&Adam>, scene: &Scene, seed: u64) -> Result<Self> {
        if scene.frames.is_empty() || scene.frames.len() != scene.images.len() {
            return Err(GpuError::Unsupported("the scene has no training images".into()));
        }
        let gpu = GpuNerfModel::new(ctx, model)?;
        let n = model.params.len();
        let groups = gpu_field(model)?.groups();
        let (m, v) = match adam {
            Some(a) if a.m.len() == n && a.v.len() == n => (ctx.upload("adam m", &a.m)?, ctx.upload("adam v", &a.v)?),
            _ => (ctx.zeros("adam m", n)?, ctx.zeros("adam v", n)?),
        };
        let bwd_wg = gpu.field.backward_workgroup();
        let target = model.config.target_samples.max(1) as usize;
        let stride = gpu.density.stride();
        // Marched samples: room for several times the target of used ones.
        let capacity = (8 * target).max(1 << 16).min(capacity_limit(ctx, stride, bwd_wg));
        let max_rays = match model.config.rays_per_step {
            Some(r) => r.max(1) as usize,
            None => capacity.min(schedule::MAX_RAYS),
        };
        // The shared probe of the model's grid as uploaded (the schedule's
        // first batch unless `rays_per_step` sets it; 256 rays on the CPU).
        let probe = schedule::first_rays(model, scene, seed, max_rays, Some(capacity));
        let images = ImageChunks::new(ctx, &scene.images)?;
        let mut packed = pack_frames(&scene.frames, &images.placement);
        pack_masks(&mut packed, &scene.masks);
        let frames = ctx.upload("training cameras and masks", &packed)?;
        let mut bufs = RayBuffers::new(ctx, max_rays, capacity, stride, true)?;
        if let Sampler::Proposal(pc) = model.config.sampler {
            bufs = bufs.with_fine(ctx, crate::proposal::GpuProposal::max_n1(&pc) + 1)?;
        }
        // The kernels are bound for the largest batch; each step sets its own.
        let n_rays = max_rays;
        let seed = (seed ^ (seed >> 32)) as u32;
        let adam = GpuAdam::new(ctx, n, &groups)?;
        let ema = (model.config.optimizer.ema_decay > 0.0).then(|| GpuEma::new(ctx, n, &gpu.params)).transpose()?;
        let grad = ctx.zeros("gradient", n)?;
        let field_out = ctx.zeros("field outputs", capacity * OUT_FLOATS)?;
        let ray_out = ctx.zeros("ray outputs", max_rays * RAY_OUT_FLOATS)?;
        let partials = ctx.zeros("loss partials", gpu.composite.n_partials(max_rays) * PARTIAL_FLOATS)?;
        let cells = ctx.zeros("grid update cells", capacity)?;
        let sb = StepBuffers {
            frames: &frames,
            images: &images,
            rays: &bufs,
            field_out: &field_out,
            ray_out: &ray_out,
            partials: &partials,
            cells: &cells,
            adam: AdamBuffers { params: &gpu.params, m: &m, v: &v, grad: &grad },
            proposal_adam: &[],
        };
        let p = step_params(&gpu, &bufs, seed, model.step, n_rays, (scene.frames.len(), scene.has_alpha));
        let kernels = StepKernels::new(&gpu, &adam, &p, &sb)?;
        Ok(Self {
            step: model.step,
            first_step: model.step,
            schedule: NerfSchedule::default(),
            probe,
            enc: None,
            stats: GpuNerfStats::default(),
            seed,
            adam,
            ema,
            groups,
            m,
            v,
            grad,
            n_frames: scene.frames.len(),
            images,
            has_alpha: scene.has_alpha,
            field_out,
            ray_out,
            partials,
            cells,
            bufs,
            last_rays: 0,
            counters: ctx.zeros("step counters", STEP_COUNTER_WORDS)?,
            pending: Default::default(),
            staging: std::array::from_fn(|_| ctx.staging("step counters", STEP_COUNTER_WORDS * 4)),
            kernels,
            gpu,
        })
    }

    /// The proposal sampler's networks and buffers (with `Sampler::Proposal`).
    pub fn proposal(&self) -> Option<&crate::proposal::GpuProposal> {
        self.kernels.proposal.as_ref()
    }

    /// The device the trainer runs on.
    pub fn ctx(&self) -> &GpuContext {
        &self.gpu.ctx
    }

    /// The parameter groups (as the CPU trainer's).
    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Device memory held by the training state (parameters, Adam, buffers, images), in bytes.
    pub fn device_bytes(&self) -> u64 {
        let n = self.gpu.model.params.len() as u64 * 4;
        4 * n
            + self.bufs.bytes()
            + self.images.bytes
            + self.field_out.size()
            + self.ray_out.size()
            + self.cells.size()
            + self.gpu.occupancy.density.size()
            + self.gpu.occupancy.bits.size()
            + self.kernels.proposal.as_ref().map_or(0, |p| p.bytes())
            + self.gpu.proposal.as_ref().map_or(0, |p| p.bytes())
    }

    /// Records one occupancy-grid update: the CPU trainer's schedule (every
    /// cell at the first update, `CELLS / 4` uniform cells per cascade in
    /// the warm-up of 16 updates, then `CELLS / 16` uniform plus `CELLS /
    /// 16` drawn among occupied cells), in batches of the sample capacity.
    fn record_grid_update(&mut self, enc: &mut wgpu::CommandEncoder) {
        let g = &mut self.gpu;
        let updates = g.model.grid.updates;
        let u = UpdateCounts::of(updates);
        let (n_per, n_uniform, all) = (u.per_cascade(), u.uniform_per_cascade(), u.all as u32);
        let cascades = g.model.grid.cascades;
        let mp = g.model.march;
        let c = CellParams {
            n_per_cascade: n_per as u32,
            n_uniform: n_uniform as u32,
            cascades: cascades as u32,
            all_cells: all,
            seed: self.seed ^ 0x5bd1_e995,
            update: updates,
            aabb_lo: mp.aabb_lo,
            aabb_hi: mp.aabb_hi,
            ..Default::default()
        };
        self.kernels.record_grid_update(g, enc, &c, n_per * cascades);
        g.model.grid.updates += 1;
    }

    /// Records and submits one training step ([`NerfSchedule::step`]);
    /// nothing is waited for.
    pub fn step(&mut self) -> Result<()> {
        self.scheduled_step().map(|_| ())
    }

    /// Records into the step's encoder (made at the step's first op).
    fn recording(&mut self, f: impl FnOnce(&mut Self, &mut wgpu::CommandEncoder)) {
        let mut enc = self.encoder_taken();
        f(self, &mut enc);
        self.enc = Some(enc);
    }

    /// The encoder of the step being recorded, taken out (a new one when
    /// none is).
    fn encoder_taken(&mut self) -> wgpu::CommandEncoder {
        let ctx = &self.gpu.ctx;
        self.enc.take().unwrap_or_else(|| {
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("nerf step") })
        })
    }

    /// Submits the step recorded so far (by the ops of [`NerfOps`]; the
    /// optimiser's [`NerfOps::optimize`] calls it) with a copy of its
    /// counters, whose asynchronous read the step [`COUNT_LAG`] later takes,
    /// and advances the step count.
    pub fn finish_step(&mut self) -> Result<()> {
        let ctx = self.gpu.ctx.clone();
        let mut enc = self.encoder_taken();
        copy_counters(&mut enc, &self.bufs, &self.gpu.occupancy, &self.counters);
        // The slot's last user, the step COUNT_LAG back, is taken by
        // `arrived_counts` at this step's start; taken here when the step
        // was made without the schedule (the parity tests' ops).
        for p in self.pending.iter_mut().filter(|p| p.step + COUNT_LAG <= self.step) {
            p.take(&ctx)?;
        }
        while self.pending.len() > COUNT_LAG as usize {
            self.pending.pop_front();
        }
        let staging = &self.staging[(self.step % COUNT_LAG) as usize];
        enc.copy_buffer_to_buffer(&self.counters, 0, staging, 0, self.counters.size());
        let submission = ctx.submit([enc.finish()]);
        let read = ctx.map_read::<u32>("step counters", staging, STEP_COUNTER_WORDS);
        let step = self.step;
        self.pending.push_back(LaggedCounts { read, submission, got: None, step, rays: self.last_rays });
        self.step += 1;
        Ok(())
    }

    /// (loss, mse) of the last step, per value over its rays (waits for it).
    pub fn last_stats(&self) -> Result<(f64, f64)> {
        let count = (self.last_rays * 3).max(1) as f64;
        let [l, m, _] = self.last_partials()?;
        Ok((l / count, m / count))
    }

    /// The last step's compositing sums: loss, squared error, distortion loss (waits for it).
    fn last_partials(&self) -> Result<[f64; 3]> {
        let n = self.gpu.composite.n_partials(self.last_rays);
        Ok(sum_partials(&self.ctx().read::<f32>("loss partials", &self.partials, n * PARTIAL_FLOATS)?))
    }

    /// The last step's distortion loss (its weight applied, as the CPU's
    /// `StepStats::distortion_loss`; 0 without one). Waits for the step.
    pub fn last_distortion_loss(&self) -> Result<f64> {
        Ok(self.last_partials()?[2])
    }

    /// The device's counters (waits for the last step).
    pub fn read_stats(&mut self) -> Result<GpuNerfStats> {
        // Every step copies both counter blocks into `counters`.
        let c: Vec<u32> = self.ctx().read("step counters", &self.counters, STEP_COUNTER_WORDS)?;
        let (marched, used) = (MarchInfo::of(&c), MarchInfo::of(&c[INFO_WORDS..]));
        self.stats.samples_used = used.kept_total();
        self.stats.samples_marched = marched.marched_total();
        Ok(self.stats)
    }

    /// Trains until the budget runs out, reporting every `report_every`
    /// steps and at the end, through the shared loop
    /// ([`ngp_core::train::train`]). The device is never waited for per
    /// step: a report step starts asynchronous reads of its loss sums and
    /// counters, and its progress is emitted once they arrive; with a time
    /// budget the device is synchronised every 4 steps to measure training
    /// time. Samples per second count the samples composited and
    /// back-propagated. Time spent in `on_progress` is not counted.
    /// `on_progress` gets the reported step's statistics, as the CPU
    /// trainer's (`NerfTrainer::train`).
    pub fn train(
        &mut self,
        budget: Budget,
        report_every: u32,
        on_progress: &mut dyn FnMut(&Progress, &StepStats, &mut Self),
    ) -> Result<()> {
        ngp_core::train::train(self, budget, report_every, on_progress)
    }

    /// The model as the CPU holds it (reads the parameters and the grid back).
    pub fn to_model(&self) -> Result<NerfModel> {
        let ctx = self.ctx();
        let mut m = self.gpu.model.clone();
        m.params = ctx.read("NeRF parameters", &self.gpu.params, m.params.len())?;
        self.gpu.occupancy.read_into(ctx, &mut m.grid)?;
        if let Some(p) = &self.gpu.proposal {
            p.read_into(ctx, &mut m.proposals)?;
        }
        m.step = self.step;
        Ok(m)
    }

    /// The model to evaluate, render and snapshot, as the CPU holds it:
    /// with the EMA of the field's weights when the optimiser keeps one
    /// (the occupancy grid is the trained one).
    pub fn to_eval_model(&self) -> Result<NerfModel> {
        let mut m = self.to_model()?;
        if let Some(e) = &self.ema {
            m.params = self.ctx().read("NeRF parameters (EMA)", &e.ema, m.params.len())?;
        }
        Ok(m)
    }

    /// Runs `f` on the device model with the weights to evaluate (the EMA
    /// when kept) in place of the trained ones (the buffers swapped, not copied).
    fn with_eval_params<R>(&mut self, f: impl FnOnce(&mut GpuNerfModel) -> R) -> R {
        let Some(e) = self.ema.as_mut() else { return f(&mut self.gpu) };
        std::mem::swap(&mut self.gpu.params, &mut e.ema);
        let r = f(&mut self.gpu);
        std::mem::swap(&mut self.gpu.params, &mut e.ema);
        r
    }

    /// Copies the model to evaluate (parameters, the EMA when kept, and
    /// occupancy bits) into `dst`, device to device (a viewer's render copy).
    pub fn copy_eval_to(&self, dst: &mut GpuNerfModel) -> Result<()> {
        dst.copy_from(&self.gpu, self.step)?;
        if let Some(e) = &self.ema {
            let mut enc = self.ctx().device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&e.ema, 0, &dst.params, 0, dst.params.size().min(e.ema.size()));
            self.ctx().submit([enc.finish()]);
        }
        Ok(())
    }

    /// The optimiser state as the CPU holds it.
    pub fn to_adam(&self) -> Result<Adam> {
        let n = self.gpu.model.params.len();
        let ctx = self.ctx();
        Ok(Adam {
            m: ctx.read("adam m", &self.m, n)?,
            v: ctx.read("adam v", &self.v, n)?,
            step: self.step,
            ema: Vec::new(),
        })
    }

    /// Renders a view with the weights to evaluate (the EMA when kept), the
    /// current grid and proposal networks (N1 of the current step).
    pub fn render_view(&mut self, frame: &Frame, k: &Intrinsics, bg: [f32; 3], min_t: f32) -> Result<RenderedView> {
        self.gpu.model.step = self.step;
        self.with_eval_params(|g| g.render_view(frame, k, bg, min_t))
    }
}

/// The GPU's ops: each records into the step's encoder;
/// [`NerfOps::optimize`] submits the step.
impl NerfOps for GpuNerfTrainer {
    type Error = GpuError;

    fn schedule(&mut self) -> &mut NerfSchedule {
        &mut self.schedule
    }

    fn config(&self) -> &NerfConfig {
        &self.gpu.model.config
    }

    fn steps(&self) -> u32 {
        self.step
    }

    fn batch_limits(&self) -> (usize, Option<usize>) {
        (self.bufs.max_rays, Some(self.bufs.capacity))
    }

    /// The probe made when the trainer was (its grid as uploaded; the
    /// device's first grid update is not read back for it), for the
    /// device's own limits, which the schedule passes.
    fn probe_rays(&self, max_rays: usize, capacity: Option<usize>) -> usize {
        debug_assert_eq!((max_rays, capacity), self.batch_limits(), "the probe was made for the device's limits");
        self.probe.min(max_rays)
    }

    /// The counts of the step [`COUNT_LAG`] back, waited for when the
    /// device has not finished it yet (the step after it stays queued):
    /// the batch follows the counts with a fixed lag, whatever the
    /// device's speed, so a run's batches depend on its seed only.
    fn arrived_counts(&mut self) -> Result<Option<BatchCounts>> {
        if self.pending.front().is_none_or(|p| p.step + COUNT_LAG > self.step) {
            return Ok(None);
        }
        let Some(mut p) = self.pending.pop_front() else { return Ok(None) };
        let c = p.take(&self.gpu.ctx)?;
        let (marched, used) = (MarchInfo::of(c), MarchInfo::of(&c[INFO_WORDS..]));
        Ok(Some(BatchCounts { rays: p.rays, used: used.kept as u64, marched: marched.marched as u64 }))
    }

    fn update_grid(&mut self) -> Result<()> {
        self.recording(Self::record_grid_update);
        Ok(())
    }

    fn train_rays(&mut self, step: u32, n_rays: usize) -> Result<Option<BatchCounts>> {
        let p = step_params(&self.gpu, &self.bufs, self.seed, step, n_rays, (self.n_frames, self.has_alpha));
        GpuMarch::check(&p, &self.bufs)?;
        let c = &self.gpu.model.config;
        let loss = (c.loss, c.distortion_weight);
        self.recording(|t, enc| t.kernels.record_rays(&t.gpu.ctx, enc, &p, loss));
        self.last_rays = n_rays;
        self.stats.rays += n_rays as u64;
        Ok(None)
    }

    fn optimize(&mut self, step: u32) -> Result<()> {
        self.adam.set_step(&self.gpu.ctx, &self.gpu.model.config.optimizer, step);
        if let Some(p) = &self.kernels.proposal {
            p.set_adam(&self.gpu.ctx, &self.gpu.model.config.optimizer, step.saturating_sub(self.first_step));
        }
        if let Some(e) = &self.ema {
            e.set_step(&self.gpu.ctx, self.gpu.model.config.optimizer.ema_decay, step + 1);
        }
        self.recording(|t, enc| {
            t.kernels.record_adam(enc);
            if let Some(e) = &t.ema {
                shaders::record(enc, [e.bound()]);
            }
        });
        self.finish_step()
    }
}

/// A NeRF step's loss sums, counters and proposal losses in flight.
pub struct NerfStatsRead {
    loss: PendingRead,
    counters: PendingRead,
    /// Each proposal level's per-ray losses, one level after the other (the proposal sampler).
    proposal: Option<PendingRead>,
    rays: usize,
    /// The loss sums, when they arrived before the rest.
    got_loss: Option<Vec<f32>>,
    /// The counters, when they arrived before the proposal losses.
    got_counters: Option<Vec<u32>>,
}

impl GpuNerfTrainer {
    /// Starts reading the last batch's proposal losses (every level's
    /// per-ray losses into one staging buffer), with the proposal sampler.
    fn read_proposal_losses(&self) -> Option<PendingRead> {
        let (p, n) = (self.kernels.proposal.as_ref()?, self.last_rays);
        if n == 0 {
            return None;
        }
        let parts: Vec<_> = p.levels.iter().map(|lv| (&lv.loss, n)).collect();
        Some(self.ctx().read_async_parts::<f32>("proposal losses", &parts))
    }
}

impl TrainBackend for GpuNerfTrainer {
    type Error = GpuError;
    /// The reported step's loss, rays, and samples marched and used.
    type Extra = StepStats;
    type Step = ();
    type Pending = NerfStatsRead;

    fn begin(&mut self) -> Result<u64> {
        Ok(self.read_stats()?.samples_used)
    }

    fn submit_step(&mut self) -> Result<()> {
        self.step()
    }

    fn steps_taken(&self) -> u32 {
        self.step
    }

    fn learning_rate(&self) -> f64 {
        crate::image::learning_rate(&self.gpu.model.config.optimizer, self.step)
    }

    fn sync(&mut self) -> Result<()> {
        self.ctx().wait()
    }

    fn request_stats(&mut self, _: ()) -> Result<NerfStatsRead> {
        let ctx = self.ctx();
        let n = self.gpu.composite.n_partials(self.last_rays);
        Ok(NerfStatsRead {
            loss: ctx.read_async::<f32>("loss partials", &self.partials, n * PARTIAL_FLOATS),
            counters: ctx.read_async::<u32>("step counters", &self.counters, STEP_COUNTER_WORDS),
            proposal: self.read_proposal_losses(),
            rays: self.last_rays,
            got_loss: None,
            got_counters: None,
        })
    }

    fn poll_stats(&mut self, p: &mut NerfStatsRead, wait: bool) -> Result<Option<StepReport<StepStats>>> {
        let ctx = self.ctx();
        if p.got_loss.is_none() {
            p.got_loss = if wait { Some(p.loss.wait::<f32>(ctx)?) } else { p.loss.try_read::<f32>(ctx)? };
        }
        let Some(partials) = &p.got_loss else { return Ok(None) };
        if p.got_counters.is_none() {
            p.got_counters = if wait { Some(p.counters.wait::<u32>(ctx)?) } else { p.counters.try_read::<u32>(ctx)? };
        }
        let Some(c) = &p.got_counters else { return Ok(None) };
        // The levels' losses are already scaled by the loss weight per ray (as the CPU's).
        let proposal_loss = match &p.proposal {
            None => 0.0,
            Some(r) => {
                let v = if wait { Some(r.wait::<f32>(ctx)?) } else { r.try_read::<f32>(ctx)? };
                let Some(v) = v else { return Ok(None) };
                v.iter().map(|&x| x as f64).sum()
            }
        };
        let (marched, used) = (MarchInfo::of(c), MarchInfo::of(&c[INFO_WORDS..]));
        let count = (p.rays * 3).max(1) as f64;
        let [l, m, distortion_loss] = sum_partials(partials);
        let st = StepStats {
            loss: l / count,
            mse: m / count,
            rays: p.rays,
            samples_marched: marched.marched as u64,
            samples_used: used.kept as u64,
            proposal_loss,
            distortion_loss,
            occupancy: counted_occupancy(c),
        };
        Ok(Some(StepReport {
            loss: st.loss,
            psnr: mse_to_psnr(st.mse),
            samples: used.kept_total(),
            iou: None,
            extra: st,
        }))
    }
}
