//! NeRF rays and ray marching on the device (march.wgsl): ray generation
//! (training batches or render pixels), count / prefix-sum / fill through
//! the occupancy grid into packed sample buffers, and the points of an
//! occupancy-grid update. Semantics of `ngp_core::nerf::camera::ray` and
//! `ngp_core::nerf::occupancy::march`; the random numbers are the hash of
//! `sample::uniform` rather than the CPU's PCG32 streams.

use bytemuck::{Pod, Zeroable};
use ngp_core::nerf::occupancy::{MAX_SAMPLES_PER_RAY, TRAIN_WAVES};
use ngp_core::nerf::scene::{Frame, LensModel, Rgba8};

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::occupancy::GpuOccupancy;
use crate::shaders::{self, Bound, Kernel, Launch, Storage, Uniform};

/// Mirror of WGSL `MarchParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct MarchParams {
    /// Rays of the batch (one thread each); in render mode at most this many of the cursor's rays exist.
    pub n_rays: u32,
    /// The run's seed (32 bits), hashed with `step` into the key of the training rays' random numbers.
    pub seed: u32,
    /// The training step: the other half of the random numbers' key.
    pub step: u32,
    /// Frames packed in `frames` that training rays pick among (render rays use frame 0).
    pub n_frames: u32,
    /// Samples the packed buffers hold: rays whose samples would overflow it are dropped whole.
    pub capacity: u32,
    /// Cascades of the occupancy grid.
    pub cascades: u32,
    /// Most samples a ray marches (`MAX_SAMPLES_PER_RAY` in training; the wave's size for render rays).
    pub max_samples: u32,
    /// 0: training rays (random frame, pixel, sub-pixel offset, background and jitter); 1: render rays at the
    /// pixel centres of frame 0, from the render cursor's first pixel.
    pub mode: u32,
    /// Lower corner of the scene's bounding cube on every axis, in scene units; samples are written in field
    /// coordinates `(p - aabb_lo) / (aabb_hi - aabb_lo)`.
    pub aabb_lo: f32,
    /// Upper corner of the scene's bounding cube on every axis, in scene units.
    pub aabb_hi: f32,
    /// A step at distance t is `t x cone_angle`, clamped to [`min_step`, `max_step`] (0: constant steps).
    pub cone_angle: f32,
    /// The largest step: one cell of the coarsest cascade.
    pub max_step: f32,
    /// The smallest step (`MIN_STEP`, sqrt(3) / 1024).
    pub min_step: f32,
    /// 1 when the training images have alpha: training rays then draw a random background that the target is
    /// composited over (black otherwise).
    pub has_alpha: u32,
    /// The uniform sampler's samples per ray; 0: march the occupancy grid.
    pub uniform_n: u32,
    /// Workgroup size of the per-sample backward; 0: no backward (the
    /// gradient tail is left alone).
    pub bwd_wg: u32,
    /// Render rays' background, red (training rays draw their own).
    pub bg_r: f32,
    /// Render rays' background, green.
    pub bg_g: f32,
    /// Render rays' background, blue.
    pub bg_b: f32,
    /// Render rays' start offset, as a fraction of the first step (training rays draw theirs in [0, 1)).
    pub jitter: f32,
    /// `used`: rays stop once their transmittance falls below this.
    pub min_t: f32,
    /// Floats per sample of the density pass's output (log-density first).
    pub dens_stride: u32,
    /// 1: a contracted (unbounded) scene, its positions contracted and its rays sampled from `CONTRACT_NEAR`
    /// to `CONTRACT_FAR` linearly in disparity (with the uniform and proposal samplers).
    pub contract: u32,
    /// The proposal sampler's fine samples per ray (the step's N1, from
    /// `ProposalConfig::n1`), between the edges in [`RayBuffers::fine`]; 0: another sampler.
    pub proposal_n: u32,
    /// A wave march: this dispatch's wave (0 first).
    pub wave: u32,
    /// 1: training rays march in waves ([`GpuMarch::bind_waves`]): count and fill go on from each ray's march
    /// state, and a later wave's scan appends to the step's samples.
    pub waves: u32,
    /// The waves of a wave march (`kept_count` and `gather` read them all).
    pub n_waves: u32,
    /// 1: the march jumps empty blocks of the occupancy grid's pyramid (after the bits in `GpuOccupancy::bits`) in one step,
    /// as the CPU trainer's march (`Marcher::more` with a `MarchAccel`); 0: cell by cell.
    pub blocks: u32,
    /// The crop box's map onto its `[0, 1]^3` (rows of `ngp_core::nerf::crop::CropMap`; `CropMap::NONE`: no crop).
    pub crop: [[f32; 4]; 3],
}

/// Mirror of WGSL `CellParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct CellParams {
    /// Update points per cascade.
    pub n_per_cascade: u32,
    /// The first `n_uniform` points of each cascade are uniform cells, the rest are drawn uniformly among the
    /// occupied cells an update may draw.
    pub n_uniform: u32,
    /// Cascades of the occupancy grid.
    pub cascades: u32,
    /// 1: point j of each cascade is cell j (the first update visits every cell); 0: cells are drawn.
    pub all_cells: u32,
    /// Seed of the update's random numbers (the run's seed mixed with a constant).
    pub seed: u32,
    /// Updates done so far: the other half of the random numbers' key.
    pub update: u32,
    /// Lower corner of the scene's bounding cube on every axis (points are written in field coordinates).
    pub aabb_lo: f32,
    /// Upper corner of the scene's bounding cube on every axis.
    pub aabb_hi: f32,
    /// First point of this batch (the update runs in batches).
    pub first: u32,
    /// Points in this batch.
    pub count: u32,
    /// Padding to 48 bytes; always 0.
    pub _pad1: u32,
    /// Padding to 48 bytes; always 0.
    pub _pad2: u32,
}

/// Floats per packed frame ([`pack_frames`]): the camera-to-world matrix (3 x 4, row-major), fx, fy, cx, cy,
/// k1, k2, p1, p2, then the bits of four u32: width, height, image chunk and first pixel within it, then four
/// more: the frame's mask runs ([`pack_masks`]: their first word in the packed buffer, their number, the pixels
/// the mask keeps; all 0 for an unmasked frame) and a padding word, then the lens' k3, k4, the bits of its model
/// (0: OpenCV radial-tangential, 1: equidistant fisheye) and a padding word.
pub const FRAME_FLOATS: usize = 32;
/// The first of a packed frame's mask words ([`FRAME_FLOATS`]).
const MASK_WORDS: usize = 24;
/// Floats per ray of `ray_geo`: origin (3), unit direction (3), start jitter, and the march state (render
/// rays: 0 not started, > 0 the t to go on from, < 0 done).
pub const RAY_GEO_FLOATS: usize = 8;
/// The counters a march leaves on the device (the `info` and `info_c`
/// buffers; mirror of WGSL `MarchInfo` in info.wgsl): the indirect
/// arguments of the 64-wide forward and of the backward, the batch's kept
/// samples, marched samples and kept rays, and running totals.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct MarchInfo {
    /// Workgroups (64 samples each) of the forward's indirect dispatch: kept samples / 64 rounded up, at least 1.
    pub fwd_x: u32,
    /// The forward's indirect y count (1).
    pub fwd_y: u32,
    /// The forward's indirect z count (1).
    pub fwd_z: u32,
    /// Unused (0): the forward's arguments take four words.
    pub _pad0: u32,
    /// Workgroups of the backward's indirect dispatch: kept samples / `bwd_wg` rounded up, at least 1.
    pub bwd_x: u32,
    /// The backward's indirect y count (1).
    pub bwd_y: u32,
    /// The backward's indirect z count (1).
    pub bwd_z: u32,
    /// Unused (0): the backward's arguments take four words.
    pub _pad1: u32,
    /// Samples kept (those of rays that fit the capacity).
    pub kept: u32,
    /// Samples marched (dropped rays' included).
    pub marched: u32,
    /// Rays whose samples were kept (a wave march: rays no wave dropped).
    pub kept_rays: u32,
    /// A wave march: the step's first sample of the last wave (0 otherwise).
    pub base: u32,
    /// Running total of kept samples (low, high words).
    pub kept_lo: u32,
    /// High word of the running total of kept samples.
    pub kept_hi: u32,
    /// Running total of marched samples (low, high words).
    pub marched_lo: u32,
    /// High word of the running total of marched samples.
    pub marched_hi: u32,
}

impl MarchInfo {
    /// The counters from `INFO_WORDS` words read back.
    pub fn of(words: &[u32]) -> Self {
        bytemuck::pod_read_unaligned(bytemuck::cast_slice(&words[..INFO_WORDS]))
    }

    /// Kept samples so far.
    pub fn kept_total(&self) -> u64 {
        self.kept_lo as u64 | (self.kept_hi as u64) << 32
    }

    /// Marched samples so far.
    pub fn marched_total(&self) -> u64 {
        self.marched_lo as u64 | (self.marched_hi as u64) << 32
    }
}

/// Words of [`MarchInfo`].
pub const INFO_WORDS: usize = std::mem::size_of::<MarchInfo>() / 4;
/// Byte offset of the forward's indirect arguments in [`MarchInfo`].
pub const FWD_ARGS: u64 = std::mem::offset_of!(MarchInfo, fwd_x) as u64;
/// Byte offset of the backward's indirect arguments in [`MarchInfo`].
pub const BWD_ARGS: u64 = std::mem::offset_of!(MarchInfo, bwd_x) as u64;
/// The render cursor's words (`RayBuffers::cursor`): the batch's first
/// pixel, its rays, the end of the pixel range, rays per batch. A render
/// sets it once; display.wgsl's `advance` moves it after each batch, so
/// that batches follow each other on the device with nothing read back.
pub const CURSOR_WORDS: usize = 4;
/// Marker of a skipped cell in an update's cell list.
pub const SKIP_CELL: u32 = u32::MAX;
/// Training images per binding chunk at most: four chunks.
const MAX_CHUNKS: usize = 4;

/// The composed WGSL of the marching kernels (NeRF constants, common, cells, info, scan and march.wgsl): entry
/// points `gen_rays`, `count`, `scan`, `fill`, `grid_cells`, `used` and `compact`.
pub fn source() -> String {
    shaders::compose(
        &shaders::header(Storage::F32, &[]),
        &[&shaders::nerf_constants(), shaders::COMMON, shaders::CELLS, shaders::INFO, shaders::SCAN, shaders::MARCH],
    )
}

/// Frames packed for the kernels (`FRAME_FLOATS` each); `placement[i]` is
/// (image chunk, first pixel) of frame i's image. Every lens of
/// `ngp_core::nerf::camera` goes to the kernels (OpenCV radial-tangential
/// with k1..k4, p1, p2, or the equidistant fisheye), undistorted there as
/// `camera::undistort`.
pub fn pack_frames(frames: &[Frame], placement: &[(u32, u32)]) -> Vec<f32> {
    let mut v = Vec::with_capacity(frames.len() * FRAME_FLOATS);
    for (f, &(chunk, first)) in frames.iter().zip(placement) {
        for row in &f.c2w {
            v.extend_from_slice(row);
        }
        let k = &f.intrinsics;
        v.extend_from_slice(&[k.fx, k.fy, k.cx, k.cy, k.k1, k.k2, k.p1, k.p2]);
        for w in [k.width, k.height, chunk, first, 0, 0, 0, 0] {
            v.push(f32::from_bits(w));
        }
        let lens = match k.lens {
            LensModel::RadialTangential => 0,
            LensModel::Fisheye => 1,
        };
        v.extend_from_slice(&[k.k3, k.k4, f32::from_bits(lens), 0.0]);
    }
    v
}

/// Appends the frames' masks (`Scene::masks`: per frame the kept pixels in
/// raster order, `None` unmasked) to frames packed by [`pack_frames`], as
/// runs of consecutive kept pixels, two words each (the run's first pixel,
/// the kept pixels before it), and points each masked frame's mask words
/// at its runs: `gen_rays` draws a masked frame's pixel uniformly among
/// those its mask keeps, as `schedule::training_ray` does.
pub fn pack_masks(packed: &mut Vec<f32>, masks: &[Option<Vec<u32>>]) {
    let n_frames = packed.len() / FRAME_FLOATS;
    for (f, keep) in masks.iter().enumerate().take(n_frames) {
        let Some(keep) = keep.as_ref().filter(|k| !k.is_empty()) else { continue };
        let first = packed.len() as u32;
        let mut runs = 0u32;
        for (i, &p) in keep.iter().enumerate() {
            if i == 0 || p != keep[i - 1].wrapping_add(1) {
                packed.extend([f32::from_bits(p), f32::from_bits(i as u32)]);
                runs += 1;
            }
        }
        let w = &mut packed[f * FRAME_FLOATS + MASK_WORDS..f * FRAME_FLOATS + MASK_WORDS + 3];
        w.copy_from_slice(&[first, runs, keep.len() as u32].map(f32::from_bits));
    }
}

/// Training images on the device: RGBA8 words in up to four buffers, each
/// within the adapter's storage-binding limit.
pub struct ImageChunks {
    /// Always four buffers of packed RGBA8 pixels (red in the low byte), images one after another; unused
    /// chunks are one zero word.
    pub buffers: Vec<wgpu::Buffer>,
    /// (chunk, first pixel) of each image.
    pub placement: Vec<(u32, u32)>,
    /// Bytes of image data uploaded (the images' total, placeholders not counted).
    pub bytes: u64,
}

impl ImageChunks {
    /// Packs `images` in order into chunks within the storage binding limit and uploads them. Fails when an
    /// image is not `width x height x 4` bytes, one image exceeds the binding limit, or they need more than four
    /// chunks.
    pub fn new(ctx: &GpuContext, images: &[Rgba8]) -> Result<Self> {
        let limit = ctx.binding_limit();
        let mut chunks: Vec<Vec<u8>> = vec![Vec::new()];
        let mut placement = Vec::with_capacity(images.len());
        for (i, im) in images.iter().enumerate() {
            let bytes = im.data.len() as u64;
            if bytes != im.width as u64 * im.height as u64 * 4 {
                return Err(GpuError::Unsupported(format!(
                    "training image {i} is not {}x{} RGBA",
                    im.width, im.height
                )));
            }
            if bytes > limit {
                return Err(GpuError::BufferTooLarge { what: format!("training image {i}"), bytes, limit });
            }
            if chunks.last().is_some_and(|c| c.len() as u64 + bytes > limit) {
                chunks.push(Vec::new());
            }
            if chunks.len() > MAX_CHUNKS {
                let total: u64 = images.iter().map(|im| im.data.len() as u64).sum();
                return Err(GpuError::BufferTooLarge {
                    what: format!("the {} training images (in at most {MAX_CHUNKS} bindings)", images.len()),
                    bytes: total,
                    limit: limit * MAX_CHUNKS as u64,
                });
            }
            let chunk = (chunks.len() - 1) as u32;
            let c = chunks.last_mut().expect("a chunk");
            placement.push((chunk, (c.len() / 4) as u32));
            c.extend_from_slice(&im.data);
        }
        let mut buffers = Vec::with_capacity(MAX_CHUNKS);
        let mut total = 0;
        for (i, c) in chunks.iter().enumerate() {
            total += c.len() as u64;
            buffers.push(ctx.upload(&format!("training images {i}"), c)?);
        }
        while buffers.len() < MAX_CHUNKS {
            buffers.push(ctx.zeros("training images (unused chunk)", 1)?);
        }
        Ok(Self { buffers, placement, bytes: total })
    }

    /// Four 4-byte buffers (for rendering, which reads no image).
    pub fn empty(ctx: &GpuContext) -> Result<Self> {
        let buffers = (0..MAX_CHUNKS).map(|_| ctx.zeros("no images", 1)).collect::<Result<Vec<_>>>()?;
        Ok(Self { buffers, placement: Vec::new(), bytes: 0 })
    }
}

/// The per-ray and per-sample buffers of one marching pipeline.
pub struct RayBuffers {
    /// Rays the per-ray buffers hold.
    pub max_rays: usize,
    /// Samples the packed buffers hold.
    pub capacity: usize,
    /// [`RAY_GEO_FLOATS`] per ray: origin, direction, jitter and march state.
    pub ray_geo: wgpu::Buffer,
    /// Background and target per ray (compositing's input).
    pub rays: wgpu::Buffer,
    /// Per ray, one u32: the samples it marched (`count`), then those it uses (`used`).
    pub counts: wgpu::Buffer,
    /// `max_rays + 1` u32: ray r's samples are `offsets[r] .. offsets[r + 1]` of the packed buffers.
    pub offsets: wgpu::Buffer,
    /// 3 floats per sample: positions in field coordinates (`[0, 1]^3` inside the scene's cube).
    pub positions: wgpu::Buffer,
    /// 3 floats per sample: the ray's unit direction.
    pub dirs: wgpu::Buffer,
    /// 2 floats per sample: the step dt and the distance t along the ray.
    pub dtt: wgpu::Buffer,
    /// Indirect dispatch arguments and counts (INDIRECT usage).
    pub info: wgpu::Buffer,
    /// `4 x capacity` gradients of the field's outputs (training only; one
    /// word otherwise).
    pub d_samples: wgpu::Buffer,
    /// The density pass's output (`dens_stride` floats per marched sample).
    pub dens: wgpu::Buffer,
    /// Floats per sample of `dens` (the density pass's outputs; log-density first).
    pub dens_stride: usize,
    /// The compacted samples (those each ray uses before it turns opaque)
    /// and their offsets and counters (`info` layout; INDIRECT usage).
    pub positions_c: wgpu::Buffer,
    /// 3 floats per compacted sample: directions (training only; one word otherwise).
    pub dirs_c: wgpu::Buffer,
    /// 2 floats per compacted sample: dt and t (training only; one word otherwise).
    pub dtt_c: wgpu::Buffer,
    /// `max_rays + 1` u32 offsets of each ray's compacted samples (training only; one word otherwise).
    pub offsets_c: wgpu::Buffer,
    /// The compaction's counters ([`MarchInfo`], INDIRECT usage): arguments of the full forward and backward.
    pub info_c: wgpu::Buffer,
    /// Render batches: where the next one starts ([`CURSOR_WORDS`]; the
    /// kernels read it in render mode only).
    pub cursor: wgpu::Buffer,
    /// The proposal sampler's fine interval edges, `proposal_n + 1` per ray
    /// (`crate::proposal` writes them; one word for the other samplers,
    /// replaced by [`RayBuffers::with_fine`]).
    pub fine: wgpu::Buffer,
    /// Wave marches (training): 3 floats per sample of one wave, its
    /// positions for the density pass (one word otherwise).
    pub positions_w: wgpu::Buffer,
    /// Wave marches: per ray, the transmittance after the waves so far.
    pub trans: wgpu::Buffer,
    /// Wave marches: per wave ([`TRAIN_WAVES`]) and ray, two u32: the ray's first sample of the wave and the
    /// samples it kept.
    pub segs: wgpu::Buffer,
    /// The scan's blocks of 256 rays: their counts' sums, then their first offsets.
    pub scan_parts: wgpu::Buffer,
}

fn info_buffer(ctx: &GpuContext, what: &str) -> wgpu::Buffer {
    let buf = ctx.create_buffer(&wgpu::BufferDescriptor {
        label: Some(what),
        size: (INFO_WORDS * 4) as u64,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::INDIRECT
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.write(&buf, &[0u32; INFO_WORDS]);
    buf
}

impl RayBuffers {
    /// Buffers for `max_rays` rays and `capacity` samples; `dens_stride`:
    /// floats per sample of the density pass. Only training has gradients,
    /// a density pass and compaction; render rays march in waves and
    /// composite their samples where they are (one-word placeholders).
    pub fn new(ctx: &GpuContext, max_rays: usize, capacity: usize, dens_stride: usize, training: bool) -> Result<Self> {
        let d = if training { capacity * 4 } else { 1 };
        let (c, r) = if training { (capacity, max_rays + 1) } else { (0, 0) };
        Ok(Self {
            max_rays,
            capacity,
            ray_geo: ctx.zeros("ray geometry", max_rays * RAY_GEO_FLOATS)?,
            rays: ctx.zeros("ray targets", max_rays * 6)?,
            counts: ctx.zeros("ray sample counts", max_rays)?,
            offsets: ctx.zeros("ray offsets", max_rays + 1)?,
            positions: ctx.zeros("sample positions", capacity * 3)?,
            dirs: ctx.zeros("sample directions", capacity * 3)?,
            dtt: ctx.zeros("sample dt and t", capacity * 2)?,
            info: info_buffer(ctx, "march info"),
            d_samples: ctx.zeros("sample gradients", d)?,
            dens: ctx.zeros("density pass", c * dens_stride)?,
            dens_stride,
            positions_c: ctx.zeros("compacted positions", c * 3)?,
            dirs_c: ctx.zeros("compacted directions", c * 3)?,
            dtt_c: ctx.zeros("compacted dt and t", c * 2)?,
            offsets_c: ctx.zeros("compacted offsets", r)?,
            info_c: info_buffer(ctx, "compaction info"),
            cursor: ctx.zeros("render cursor", CURSOR_WORDS)?,
            fine: ctx.zeros("fine edges (unused)", 1)?,
            positions_w: ctx.zeros("wave positions", c * 3 + 1)?,
            trans: ctx.zeros("ray transmittance", r + 1)?,
            segs: ctx.zeros("wave segments", r * 2 * TRAIN_WAVES.len() + 1)?,
            scan_parts: ctx.zeros("scan blocks", max_rays.div_ceil(256) + 1)?,
        })
    }

    /// These buffers with room for `edges` fine edges per ray (the proposal sampler's).
    pub fn with_fine(mut self, ctx: &GpuContext, edges: usize) -> Result<Self> {
        self.fine = ctx.zeros("fine edges", self.max_rays * edges.max(1))?;
        Ok(self)
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        [
            &self.ray_geo,
            &self.rays,
            &self.counts,
            &self.offsets,
            &self.positions,
            &self.dirs,
            &self.dtt,
            &self.d_samples,
            &self.positions_w,
            &self.trans,
            &self.segs,
        ]
        .iter()
        .map(|b| b.size())
        .sum()
    }
}

/// The marching kernels.
pub struct GpuMarch {
    gen_rays: Kernel,
    count: Kernel,
    scan_parts: Kernel,
    scan: Kernel,
    scan_offsets: Kernel,
    fill: Kernel,
    cells: Kernel,
    used: Kernel,
    compact: Kernel,
    wave_keep: Kernel,
    kept_count: Kernel,
    gather: Kernel,
}

impl GpuMarch {
    /// Compiles march.wgsl's ten entry points (`scan` in workgroups of 256, the others of 64); fails when the
    /// module does not validate.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let src = source();
        let k = |entry: &str, wg| Kernel::with_entry(ctx, &format!("march {entry}"), &src, entry, wg);
        Ok(Self {
            gen_rays: k("gen_rays", 64)?,
            count: k("count", 64)?,
            scan_parts: k("scan_parts", 256)?,
            scan: k("scan", 256)?,
            scan_offsets: k("scan_offsets", 256)?,
            fill: k("fill", 64)?,
            cells: k("grid_cells", 64)?,
            used: k("used", 64)?,
            compact: k("compact", 64)?,
            wave_keep: k("wave_keep", 64)?,
            kept_count: k("kept_count", 64)?,
            gather: k("gather", 64)?,
        })
    }

    /// Ray generation, count, scan and fill of `p.n_rays` rays (the scan's
    /// `info` sizes a 64-wide density pass over the marched samples;
    /// `p.bwd_wg` is for [`GpuMarch::bind_compact`]). Render rays (mode 1)
    /// are those of `b.cursor`, at most `p.n_rays`. `u` holds `p`.
    pub fn bind_march(
        &self,
        ctx: &GpuContext,
        u: &MarchUniforms,
        frames: &wgpu::Buffer,
        images: &ImageChunks,
        occupancy: &GpuOccupancy,
        b: &RayBuffers,
    ) -> Result<Vec<Bound>> {
        let mut steps = vec![self.bind_gen(ctx, u, frames, images, b)?];
        steps.extend(self.bind_count_fill(ctx, u, occupancy, b)?);
        Ok(steps)
    }

    /// Refuses parameters the buffers or the kernels cannot take.
    pub fn check(p: &MarchParams, b: &RayBuffers) -> Result<()> {
        let n = p.n_rays as usize;
        if n == 0 || n > b.max_rays || p.capacity as usize > b.capacity {
            return Err(GpuError::Unsupported(format!(
                "marching {n} rays into {} samples: the buffers hold {} rays and {} samples",
                p.capacity, b.max_rays, b.capacity
            )));
        }
        if p.capacity < MAX_SAMPLES_PER_RAY as u32 || p.max_samples as usize > MAX_SAMPLES_PER_RAY {
            return Err(GpuError::Unsupported("sample capacity below one ray's maximum".into()));
        }
        Ok(())
    }

    /// Ray generation of `p.n_rays` rays (render rays: those of `b.cursor`,
    /// their march state reset), launched per ray.
    pub fn bind_gen(
        &self,
        ctx: &GpuContext,
        u: &MarchUniforms,
        frames: &wgpu::Buffer,
        images: &ImageChunks,
        b: &RayBuffers,
    ) -> Result<Bound> {
        let p = &u.value;
        Self::check(p, b)?;
        let im = &images.buffers;
        self.gen_rays.bound(
            ctx,
            &[
                ("prm", u.march.buffer()),
                ("frames", frames),
                ("ray_geo", &b.ray_geo),
                ("rays", &b.rays),
                ("img0", &im[0]),
                ("img1", &im[1]),
                ("img2", &im[2]),
                ("img3", &im[3]),
                ("cursor", &b.cursor),
            ],
            Launch::Items(p.n_rays as u64),
        )
    }

    /// Count, scan and fill of the rays generated: each ray's samples, at
    /// most `p.max_samples` (render rays: one wave, going on from the last).
    pub fn bind_count_fill(
        &self,
        ctx: &GpuContext,
        u: &MarchUniforms,
        occupancy: &GpuOccupancy,
        b: &RayBuffers,
    ) -> Result<Vec<Bound>> {
        Self::check(&u.value, b)?;
        self.bind_wave(ctx, u.no_grad.buffer(), occupancy, b, u.value.n_rays as u64)
    }

    /// Count, scan and fill of `n` rays with the uniform `u` (its `bwd_wg` 0: the scan zeroes no gradient).
    fn bind_wave(
        &self,
        ctx: &GpuContext,
        u: &wgpu::Buffer,
        occupancy: &GpuOccupancy,
        b: &RayBuffers,
        n: u64,
    ) -> Result<Vec<Bound>> {
        let march = [
            ("prm", u),
            ("bits", &occupancy.bits),
            ("ray_geo", &b.ray_geo),
            ("positions", &b.positions),
            ("positions_w", &b.positions_w),
            ("dirs", &b.dirs),
            ("dtt", &b.dtt),
            ("fine", &b.fine),
            ("info", &b.info),
        ];
        let mut e = march.to_vec();
        e.extend([("counts", &b.counts), ("cursor", &b.cursor)]);
        let mut steps = vec![self.count.bound(ctx, &e, Launch::Items(n))?];
        steps.extend(self.bind_scan(ctx, u, (&b.offsets, &b.info), b, n)?);
        let mut e = march.to_vec();
        e.push(("offsets", &b.offsets));
        steps.push(self.fill.bound(ctx, &e, Launch::Items(n))?);
        Ok(steps)
    }

    /// The scan of `n` rays' `b.counts` into `offsets` and the counters
    /// `info` (`u`: its uniform): block sums, the blocks' offsets and the
    /// counters, each ray's offset.
    pub(crate) fn bind_scan(
        &self,
        ctx: &GpuContext,
        u: &wgpu::Buffer,
        (offsets, info): (&wgpu::Buffer, &wgpu::Buffer),
        b: &RayBuffers,
        n: u64,
    ) -> Result<[Bound; 3]> {
        let e = [("prm", u), ("counts", &b.counts), ("parts", &b.scan_parts)];
        let parts = self.scan_parts.bound(ctx, &e, Launch::Items(n))?;
        let e = [
            ("prm", u),
            ("counts", &b.counts),
            ("parts", &b.scan_parts),
            ("offsets", offsets),
            ("info", info),
            ("d_samples", &b.d_samples),
            ("cursor", &b.cursor),
        ];
        let scan = self.scan.bound(ctx, &e, Launch::Threads(256))?;
        let e = [("prm", u), ("counts", &b.counts), ("parts", &b.scan_parts), ("offsets", offsets), ("info", info)];
        let each = self.scan_offsets.bound(ctx, &e, Launch::Items(n))?;
        Ok([parts, scan, each])
    }

    /// The occupancy sampler's wave march of training rays (after
    /// `gen_rays`), as the CPU trainer's: per wave of [`TRAIN_WAVES`] (its
    /// uniform in `w`) count, scan, fill, the density pass over the wave's
    /// positions (`density()`: bound to `b.positions_w` and `b.dens`,
    /// indirect from `b.info`) and `wave_keep`; then `kept_count`, the
    /// compaction's scan into `b.offsets_c` / `b.info_c` and `gather`.
    pub fn bind_waves(
        &self,
        ctx: &GpuContext,
        (u, w): (&MarchUniforms, &WaveUniforms),
        occupancy: &GpuOccupancy,
        b: &RayBuffers,
        density: &dyn Fn() -> Result<Bound>,
    ) -> Result<Vec<Bound>> {
        let n = u.value.n_rays as u64;
        let mut steps = Vec::new();
        for uw in &w.waves {
            steps.extend(self.bind_wave(ctx, uw.buffer(), occupancy, b, n)?);
            steps.push(density()?);
            let e = [
                ("prm", uw.buffer()),
                ("offsets", &b.offsets),
                ("dtt", &b.dtt),
                ("dens", &b.dens),
                ("trans", &b.trans),
                ("ray_geo", &b.ray_geo),
                ("segs", &b.segs),
                ("info", &b.info),
            ];
            steps.push(self.wave_keep.bound(ctx, &e, Launch::Items(n))?);
        }
        let uc = u.compact.buffer();
        let e = [("prm", uc), ("segs", &b.segs), ("counts", &b.counts)];
        steps.push(self.kept_count.bound(ctx, &e, Launch::Items(n))?);
        steps.extend(self.compaction_scan(ctx, uc, b, n)?);
        let e = [
            ("prm", uc),
            ("segs", &b.segs),
            ("ray_geo", &b.ray_geo),
            ("positions", &b.positions),
            ("dtt", &b.dtt),
            ("positions_c", &b.positions_c),
            ("dirs_c", &b.dirs_c),
            ("dtt_c", &b.dtt_c),
            ("offsets_c", &b.offsets_c),
        ];
        steps.push(self.gather.bound(ctx, &e, Launch::Items(n))?);
        Ok(steps)
    }

    /// The scan of the compacted samples' counts into `b.offsets_c` / `b.info_c` (`u`: the compaction's uniform).
    fn compaction_scan(&self, ctx: &GpuContext, u: &wgpu::Buffer, b: &RayBuffers, n: u64) -> Result<[Bound; 3]> {
        self.bind_scan(ctx, u, (&b.offsets_c, &b.info_c), b, n)
    }

    /// After the density pass into `b.dens`: each ray's used samples
    /// (until its transmittance falls below `p.min_t`), their scan into
    /// `b.offsets_c` / `b.info_c` (indirect arguments of the full forward
    /// and of the backward; the gradient tail zeroed when `p.bwd_wg > 0`)
    /// and their copy into the compacted buffers.
    pub fn bind_compact(&self, ctx: &GpuContext, u: &MarchUniforms, b: &RayBuffers) -> Result<Vec<Bound>> {
        let n = u.value.n_rays as u64;
        let u = u.compact.buffer();
        let e = [("prm", u), ("counts", &b.counts), ("offsets", &b.offsets), ("dtt", &b.dtt), ("dens", &b.dens)];
        let used = self.used.bound(ctx, &e, Launch::Items(n))?;
        let scan = self.compaction_scan(ctx, u, b, n)?;
        let compact = self.compact.bound(
            ctx,
            &[
                ("prm", u),
                ("offsets", &b.offsets),
                ("positions", &b.positions),
                ("dirs", &b.dirs),
                ("dtt", &b.dtt),
                ("positions_c", &b.positions_c),
                ("dirs_c", &b.dirs_c),
                ("dtt_c", &b.dtt_c),
                ("offsets_c", &b.offsets_c),
            ],
            Launch::Items(n),
        )?;
        let mut steps = vec![used];
        steps.extend(scan);
        steps.push(compact);
        Ok(steps)
    }

    /// The points of an occupancy-grid update batch (`u` holds its
    /// [`CellParams`]; launched per point, at most `b.capacity`): positions
    /// and directions into `b`, cells into `cells`. `prefix`: the occupied
    /// cells' prefix sums (`GpuOccupancy::bind_prefix`).
    pub fn bind_cells(
        &self,
        ctx: &GpuContext,
        u: &Uniform<CellParams>,
        occupancy: &crate::occupancy::GpuOccupancy,
        b: &RayBuffers,
        cells: &wgpu::Buffer,
    ) -> Result<Bound> {
        let (bits, prefix) = (&occupancy.bits, &occupancy.prefix);
        let e = [
            ("cprm", u.buffer()),
            ("bits", bits),
            ("cells", cells),
            ("positions", &b.positions),
            ("dirs", &b.dirs),
            ("prefix", prefix),
        ];
        self.cells.bound(ctx, &e, Launch::Items(b.capacity as u64))
    }
}

/// The march uniforms of one batch, bound once and rewritten per step:
/// `MarchParams` as given (ray generation, count, fill), without the
/// backward's tail zeroing (the first scan, over marched samples) and
/// with the density pass's stride (compaction).
pub struct MarchUniforms {
    /// The parameters last set.
    pub value: MarchParams,
    march: Uniform<MarchParams>,
    no_grad: Uniform<MarchParams>,
    compact: Uniform<MarchParams>,
    dens_stride: u32,
}

impl MarchUniforms {
    /// The uniforms of `p` for the buffers `b`.
    pub fn new(ctx: &GpuContext, p: &MarchParams, b: &RayBuffers) -> Self {
        let dens_stride = b.dens_stride as u32;
        Self {
            value: *p,
            march: Uniform::new(ctx, "march params", p),
            no_grad: Uniform::new(ctx, "march params (no backward)", &MarchParams { bwd_wg: 0, ..*p }),
            compact: Uniform::new(ctx, "march params (compaction)", &MarchParams { dens_stride, ..*p }),
            dens_stride,
        }
    }

    /// The uniform of ray generation, count and fill (the kernels composed
    /// with march.wgsl bind it too).
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.march.buffer()
    }

    /// Rewrites the three for `p` (seen by work submitted from now on).
    pub fn set(&mut self, ctx: &GpuContext, p: &MarchParams) {
        self.value = *p;
        self.march.set(ctx, p);
        self.no_grad.set(ctx, &MarchParams { bwd_wg: 0, ..*p });
        self.compact.set(ctx, &MarchParams { dens_stride: self.dens_stride, ..*p });
    }
}

/// The uniforms of a wave march's waves ([`GpuMarch::bind_waves`]), bound
/// once and rewritten per step: wave w of [`TRAIN_WAVES`] marches at most
/// its size more samples a ray, the waves summing to `MAX_SAMPLES_PER_RAY`.
pub struct WaveUniforms {
    waves: Vec<Uniform<MarchParams>>,
}

impl WaveUniforms {
    /// The waves' uniforms of the step parameters `p` (`dens_stride`: of the density pass).
    pub fn new(ctx: &GpuContext, p: &MarchParams, dens_stride: usize) -> Self {
        let waves = Self::params(p, dens_stride).map(|w| Uniform::new(ctx, "wave march params", &w)).collect();
        Self { waves }
    }

    /// Wave w's parameters: its size (capped so that the waves sum to
    /// the march's cap), no backward, the density pass's stride.
    fn params(p: &MarchParams, dens_stride: usize) -> impl Iterator<Item = MarchParams> + '_ {
        let mut before = 0u32;
        TRAIN_WAVES.iter().enumerate().map(move |(w, &size)| {
            let max_samples = (size as u32).min(MAX_SAMPLES_PER_RAY as u32 - before);
            before += max_samples;
            MarchParams { wave: w as u32, waves: 1, max_samples, bwd_wg: 0, dens_stride: dens_stride as u32, ..*p }
        })
    }

    /// Rewrites them for the step parameters `p`.
    pub fn set(&self, ctx: &GpuContext, p: &MarchParams, dens_stride: usize) {
        for (u, w) in self.waves.iter().zip(Self::params(p, dens_stride)) {
            u.set(ctx, &w);
        }
    }
}
