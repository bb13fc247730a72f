//! The occupancy grid's update on the GPU (occupancy.wgsl), with the
//! semantics of `ngp_core::nerf::occupancy::OccupancyGrid::apply`: decay
//! 0.95, max with the measured optical thickness, threshold min(0.01, mean
//! of cascade 0), bitfield. The bitfield's u32 words are the bytes of the
//! CPU's u64 words (little-endian), so either side's grid loads in the other.

use bytemuck::{Pod, Zeroable};
use ngp_core::nerf::occupancy::{ACCEL_LEVELS, CELLS, GRID, MIN_STEP, OccupancyGrid};

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Bound, Kernel, Launch, Storage, Uniform};

/// Mirror of WGSL `OccParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct OccParams {
    /// Cells of all cascades (`cascades x 128^3`): `decay`'s threads and the bitfield's extent.
    pub n_cells: u32,
    /// Measured samples of a max-take (`apply`), one thread each; 0 for the other entry points.
    pub n_samples: u32,
    /// Cells in one cascade (`128^3`).
    pub cells_per_cascade: u32,
    /// Workgroup sums of cascade 0 that `partial_sums` writes and `threshold_of_mean` adds (`128^3 / 256`).
    pub n_partials: u32,
    /// Factor every cell's optical thickness is multiplied by at each update (0.95).
    pub decay: f32,
    /// The finest march step (`MIN_STEP`, sqrt(3) / 1024): a density becomes the optical thickness
    /// `sigma x min_step x 2^cascade`.
    pub min_step: f32,
    /// Floats between consecutive samples' values in `sigma` (sample s at `s * sigma_stride + sigma_offset`).
    pub sigma_stride: u32,
    /// Float offset of the density within a sample's values in `sigma`.
    pub sigma_offset: u32,
    /// 1 when the values are log-densities (the density MLP's output 0: sigma = exp(min(v, 15))), 0 when they
    /// are densities.
    pub log_density: u32,
    /// Padding to 48 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 48 bytes; always 0.
    pub _pad1: u32,
    /// Padding to 48 bytes; always 0.
    pub _pad2: u32,
}

/// Mirror of WGSL `AccelParams`: one level of the block pyramid.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct AccelParams {
    /// The level built (1..=ACCEL_LEVELS), from the one below it.
    pub level: u32,
    /// Cascades of the grid.
    pub cascades: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad1: u32,
}

/// Words of the block pyramid of a grid of `cascades` (cells.wgsl
/// `accel_base`): per level l in 1..=ACCEL_LEVELS and cascade, rows of
/// `GRID >> l` bits, at least one word a row.
pub fn accel_words(cascades: usize) -> usize {
    (1..=ACCEL_LEVELS)
        .map(|l| {
            let s = GRID >> l;
            cascades * s * s * (s / 32).max(1)
        })
        .sum()
}

/// A grid's bitfield as u32 words followed by room for its pyramid.
fn bits_and_pyramid(grid: &OccupancyGrid) -> Vec<u32> {
    let mut words: Vec<u32> = bytemuck::cast_slice(&grid.bits).to_vec();
    words.resize(words.len() + accel_words(grid.cascades), 0);
    words
}

/// The composed WGSL of the occupancy update (NeRF constants, common, cells, scan and occupancy.wgsl): entry
/// points `decay`, `apply`, `partial_sums`, `threshold_of_mean`, `bitfield` and `occupied_prefix`.
pub fn source() -> String {
    shaders::compose(
        &shaders::header(Storage::F32, &[]),
        &[&shaders::nerf_constants(), shaders::COMMON, shaders::CELLS, shaders::SCAN, shaders::OCCUPANCY],
    )
}

/// The grid on the device.
pub struct GpuOccupancy {
    /// Cascades of the grid (log2(aabb_scale) + 1, at most 8): cascade k is the cube of side 2^k centred on
    /// (0.5, 0.5, 0.5), in `128^3` cells.
    pub cascades: usize,
    /// `cascades x 128^3` optical thicknesses.
    pub density: wgpu::Buffer,
    /// `cascades x 128^3 / 32` words of occupancy bits, then their block
    /// pyramid ([`accel_words`]), rebuilt with them: the training march
    /// jumps empty blocks with it.
    pub bits: wgpu::Buffer,
    partials: wgpu::Buffer,
    threshold: wgpu::Buffer,
    /// Per cascade, the prefix sums of the occupied cells an update may
    /// draw, per bitfield word, then their total (`CELLS / 32 + 1` words).
    pub prefix: wgpu::Buffer,
    decay: Kernel,
    apply: Kernel,
    sums: Kernel,
    thr: Kernel,
    bitfield: Kernel,
    fraction: Kernel,
    occupied_prefix: Kernel,
    accel_level: Kernel,
}

impl GpuOccupancy {
    /// Uploads a CPU grid (and builds its block pyramid).
    pub fn new(ctx: &GpuContext, grid: &OccupancyGrid) -> Result<Self> {
        let src = source();
        let k = |entry: &str| Kernel::with_entry(ctx, &format!("occupancy {entry}"), &src, entry, 256);
        let n_partials = CELLS.div_ceil(256);
        let occ = Self {
            cascades: grid.cascades,
            density: ctx.upload("occupancy density", &grid.density)?,
            bits: ctx.upload("occupancy bits and pyramid", &bits_and_pyramid(grid))?,
            partials: ctx.zeros("occupancy partial sums", n_partials)?,
            threshold: ctx.upload("occupancy threshold and fraction", &[0.0, grid.occupancy() as f32])?,
            prefix: ctx.zeros("occupied cell prefix sums", grid.cascades * (CELLS / 32 + 1))?,
            decay: k("decay")?,
            apply: k("apply")?,
            sums: k("partial_sums")?,
            thr: k("threshold_of_mean")?,
            bitfield: k("bitfield")?,
            fraction: k("occupied_fraction")?,
            occupied_prefix: k("occupied_prefix")?,
            accel_level: Kernel::with_entry(ctx, "occupancy accel_level", &src, "accel_level", 64)?,
        };
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        shaders::record(&mut enc, &occ.bind_accel(ctx)?);
        ctx.submit([enc.finish()]);
        Ok(occ)
    }

    /// The block pyramid from the bitfield as it stands, level by level.
    pub fn bind_accel(&self, ctx: &GpuContext) -> Result<Vec<Bound>> {
        (1..=ACCEL_LEVELS)
            .map(|l| {
                let p = AccelParams { level: l as u32, cascades: self.cascades as u32, _pad0: 0, _pad1: 0 };
                let u = ctx.uniform("block pyramid level", &p);
                let s = GRID >> l;
                let words = self.cascades * s * s * (s / 32).max(1);
                let e = [("aprm", &u), ("bits", &self.bits)];
                self.accel_level.bound(ctx, &e, Launch::Threads(words as u64))
            })
            .collect()
    }

    fn params(&self, n_samples: usize, sigma_stride: usize, sigma_offset: usize, log: bool) -> OccParams {
        OccParams {
            n_cells: (self.cascades * CELLS) as u32,
            n_samples: n_samples as u32,
            cells_per_cascade: CELLS as u32,
            n_partials: CELLS.div_ceil(256) as u32,
            decay: 0.95,
            min_step: MIN_STEP,
            sigma_stride: sigma_stride as u32,
            sigma_offset: sigma_offset as u32,
            log_density: log as u32,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        }
    }

    /// Records one update with `n_samples` measured densities: `cells[s]` is
    /// `cascade * 128^3 + cell` (u32), `sigma[s]` the density there.
    pub fn apply(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        cells: &wgpu::Buffer,
        sigma: &wgpu::Buffer,
        n_samples: usize,
    ) -> Result<()> {
        let u = Uniform::new(ctx, "occupancy params", &self.take_max_params(n_samples, (1, 0), false));
        let mut steps = vec![self.bind_decay(ctx)?];
        if n_samples > 0 {
            steps.push(self.bind_take_max(ctx, &u, cells, sigma, n_samples, 1)?);
        }
        steps.extend(self.bind_finish(ctx)?);
        shaders::record(enc, &steps);
        Ok(())
    }

    /// An update in parts, bound once and recorded at every update: the
    /// decay, then a max-take for each batch of measured cells
    /// ([`GpuOccupancy::bind_take_max`]), then the threshold and the
    /// bitfield ([`GpuOccupancy::bind_finish`]).
    pub fn bind_decay(&self, ctx: &GpuContext) -> Result<Bound> {
        let u = ctx.uniform("occupancy params", &self.params(0, 1, 0, false));
        self.decay.bound(
            ctx,
            &[("prm", &u), ("density", &self.density)],
            Launch::Threads((self.cascades * CELLS) as u64),
        )
    }

    /// The parameters of a max-take of `n_samples` cells (see [`GpuOccupancy::bind_take_max`]).
    pub fn take_max_params(&self, n_samples: usize, at: (usize, usize), log: bool) -> OccParams {
        self.params(n_samples, at.0, at.1, log)
    }

    /// Cells `cells[s]` (`cascade * 128^3 + cell`, or `u32::MAX` to skip)
    /// take the max with the optical thickness of the density
    /// `sigma[s * stride + offset]` (`u` holds [`GpuOccupancy::take_max_params`]
    /// with `at` = (stride, offset); `log`: the values are log-densities,
    /// sigma = exp(min(v, 15))). Launched per cell ([`Launch::Items`]);
    /// the buffers hold `capacity` cells.
    pub fn bind_take_max(
        &self,
        ctx: &GpuContext,
        u: &Uniform<OccParams>,
        cells: &wgpu::Buffer,
        sigma: &wgpu::Buffer,
        capacity: usize,
        stride: usize,
    ) -> Result<Bound> {
        if cells.size() < capacity as u64 * 4 || sigma.size() < ((capacity * stride) as u64) * 4 {
            return Err(GpuError::Unsupported(format!("occupancy update: buffers shorter than {capacity} samples")));
        }
        let e = [("prm", u.buffer()), ("density", &self.density), ("cells", cells), ("sigma", sigma)];
        self.apply.bound(ctx, &e, Launch::Items(capacity as u64))
    }

    /// Per cascade, the prefix sums of the occupied cells an update may
    /// draw (into `prefix`), from the bitfield as it stands: recorded at the
    /// start of an update that draws among occupied cells.
    pub fn bind_prefix(&self, ctx: &GpuContext) -> Result<Bound> {
        let e = [("bits", &self.bits), ("prefix", &self.prefix)];
        self.occupied_prefix.bound(ctx, &e, Launch::Threads(self.cascades as u64 * 256))
    }

    /// The threshold (min(0.01, mean of cascade 0)), the bitfield, its
    /// occupied fraction ([`GpuOccupancy::FRACTION_AT`]) and its block pyramid.
    pub fn bind_finish(&self, ctx: &GpuContext) -> Result<Vec<Bound>> {
        let u = ctx.uniform("occupancy params", &self.params(0, 1, 0, false));
        let sums = self.sums.bound(
            ctx,
            &[("prm", &u), ("density", &self.density), ("partials", &self.partials)],
            Launch::Threads(CELLS as u64),
        )?;
        let thr = self.thr.bound(
            ctx,
            &[("prm", &u), ("partials", &self.partials), ("threshold", &self.threshold)],
            Launch::Threads(256),
        )?;
        let e = [("prm", &u), ("density", &self.density), ("threshold", &self.threshold), ("bits", &self.bits)];
        let bitfield = self.bitfield.bound(ctx, &e, Launch::Threads((self.cascades * CELLS / 32) as u64))?;
        let e = [("prm", &u), ("threshold", &self.threshold), ("bits", &self.bits)];
        let fraction = self.fraction.bound(ctx, &e, Launch::Threads(256))?;
        let mut steps = vec![sums, thr, bitfield, fraction];
        steps.extend(self.bind_accel(ctx)?);
        Ok(steps)
    }

    /// Copies the device's grid into `grid` (density and bits).
    pub fn read_into(&self, ctx: &GpuContext, grid: &mut OccupancyGrid) -> Result<()> {
        grid.density = ctx.read("occupancy density", &self.density, self.cascades * CELLS)?;
        grid.bits = ctx.read("occupancy bits", &self.bits, self.cascades * CELLS / 64)?;
        Ok(())
    }

    /// The threshold of the last update.
    pub fn threshold(&self, ctx: &GpuContext) -> Result<f32> {
        Ok(ctx.read::<f32>("occupancy threshold", &self.threshold, 1)?[0])
    }

    /// Byte offset of the occupied fraction (f32, every cascade's cells,
    /// as `OccupancyGrid::occupancy`) in [`GpuOccupancy::fraction_buffer`].
    pub const FRACTION_AT: u64 = 4;

    /// The buffer holding the occupied fraction of the last update (or of the grid uploaded).
    pub fn fraction_buffer(&self) -> &wgpu::Buffer {
        &self.threshold
    }

    /// The occupied fraction of the last update (waits for it).
    pub fn fraction(&self, ctx: &GpuContext) -> Result<f64> {
        Ok(ctx.read::<f32>("occupied fraction", &self.threshold, 2)?[1] as f64)
    }
}
