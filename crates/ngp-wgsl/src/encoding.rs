//! Hash-grid encoding forward and backward on the GPU (encode_fwd.wgsl,
//! encode_bwd.wgsl), indexing exactly as `ngp_core::grid::GridGeometry`.

use bytemuck::{Pod, Zeroable};
use ngp_core::grid::GridGeometry;

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Kernel, Scatter, Storage};

/// Mirror of WGSL `EncodeParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct EncodeParams {
    /// Points to encode (the dispatch runs one thread per point and level).
    pub n: u32,
    /// Dimensions of a position (2 or 3): floats per point of `positions`.
    pub dims: u32,
    /// Levels of the grid (entries of the level table).
    pub n_levels: u32,
    /// F: features per table entry and per level of the output (at most 8).
    pub features: u32,
    /// Floats between consecutive points' rows of the encoding output (and of dL/d encoding), at least
    /// `n_levels x features`.
    pub ld_out: u32,
    /// Padding to 32 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 32 bytes; always 0.
    pub _pad1: u32,
    /// Padding to 32 bytes; always 0.
    pub _pad2: u32,
}

/// Mirror of WGSL `Level` (grid.wgsl), one per level in a storage buffer.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Level {
    /// `N_min * b^l - 1`: a position p in `[0, 1]` maps to `p * scale + 0.5` in the level's vertex coordinates.
    pub scale: f32,
    /// Vertices per axis of the (virtual) dense grid; dense levels clamp coordinates to `resolution - 1`.
    pub resolution: u32,
    /// Table entries held by the level (a power of two when hashed: the hash is masked by `entries - 1`).
    pub entries: u32,
    /// Offset of the level's first parameter within the grid parameters, in elements (not entries).
    pub offset: u32,
    /// 1 when the level is hashed, 0 when it is dense.
    pub hashed: u32,
    /// 1 on the simplex lattice (d + 1 vertices per point), 0 on the cubic grid (2^d corners).
    pub simplex: u32,
}

/// The level table of `geom` as the kernels read it.
pub fn level_table(geom: &GridGeometry) -> Result<Vec<Level>> {
    if geom.n_params > u32::MAX as usize {
        return Err(GpuError::Unsupported(format!("a grid of {} parameters (32-bit indices)", geom.n_params)));
    }
    Ok(geom
        .levels
        .iter()
        .map(|l| Level {
            scale: l.scale,
            resolution: l.resolution,
            entries: l.entries,
            offset: l.offset as u32,
            hashed: l.hashed as u32,
            simplex: (geom.lattice == ngp_core::config::Lattice::Simplex) as u32,
        })
        .collect())
}

/// The composed WGSL of the encoding's forward (common, grid, encode and encode_fwd.wgsl), the table stored as
/// `storage`.
pub fn forward_source(storage: Storage) -> String {
    shaders::compose(
        &shaders::header(storage, &[]),
        &[shaders::COMMON, shaders::GRID, shaders::ENCODE, shaders::ENCODE_FWD],
    )
}

/// The composed WGSL of the encoding's backward (encode_bwd.wgsl), scattering into the f32 gradient with
/// `scatter`'s snippet (a resolved mode: `Auto` composes the float-atomic one).
pub fn backward_source(scatter: Scatter) -> String {
    shaders::compose(
        &shaders::header(Storage::F32, &[]),
        &[shaders::COMMON, shaders::GRID, scatter.snippet(), shaders::ENCODE, shaders::ENCODE_BWD],
    )
}

/// Buffers of the forward pass.
pub struct EncodeForward<'a> {
    /// The grid parameters (f32, or f16 with 16-bit storage), level after level.
    pub table: &'a wgpu::Buffer,
    /// `n x dims` positions in `[0, 1]`.
    pub positions: &'a wgpu::Buffer,
    /// `out[i * ld_out + l * F + f]`.
    pub out: &'a wgpu::Buffer,
}

/// Buffers of the backward pass.
pub struct EncodeBackward<'a> {
    /// `n x dims` positions in `[0, 1]`, as in the forward.
    pub positions: &'a wgpu::Buffer,
    /// dL/d encoding, laid out as the forward's output.
    pub d_enc: &'a wgpu::Buffer,
    /// f32 gradient of the grid parameters; accumulated into.
    pub grad: &'a wgpu::Buffer,
}

/// The encoding kernels of one grid.
pub struct GpuEncoding {
    /// The grid's geometry (levels, features, parameter count), as the CPU indexes it.
    pub geom: GridGeometry,
    /// Element type of the table the forward reads.
    pub storage: Storage,
    /// How the backward scatters into the gradient (resolved: never `Auto`).
    pub scatter: Scatter,
    levels: wgpu::Buffer,
    fwd: Kernel,
    bwd: Kernel,
}

impl GpuEncoding {
    /// Uploads the level table of `geom` and compiles both kernels (workgroups of 64). Fails with more than 8
    /// features per level or 2^32 parameters, a table above the storage binding limit, a `storage` or `scatter`
    /// whose feature the device lacks, or a module that does not validate.
    pub fn new(ctx: &GpuContext, geom: &GridGeometry, storage: Storage, scatter: Scatter) -> Result<Self> {
        if geom.features > 8 {
            return Err(GpuError::Unsupported(format!("{} features per level (at most 8)", geom.features)));
        }
        storage.check(ctx, "encode_fwd")?;
        let scatter = scatter.resolve(ctx, "encode_bwd")?;
        let levels = ctx.upload("grid levels", &level_table(geom)?)?;
        ctx.check_binding("the hash grid's parameters", geom.n_params as u64 * storage.bytes())?;
        let fwd = Kernel::new(ctx, "encode_fwd", &forward_source(storage), 64)?;
        let bwd = Kernel::new(ctx, "encode_bwd", &backward_source(scatter), 64)?;
        Ok(Self { geom: geom.clone(), storage, scatter, levels, fwd, bwd })
    }

    fn params(&self, n: usize, ld_out: usize) -> EncodeParams {
        EncodeParams {
            n: n as u32,
            dims: self.geom.dims as u32,
            n_levels: self.geom.levels.len() as u32,
            features: self.geom.features as u32,
            ld_out: ld_out as u32,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        }
    }

    fn check_size(what: &str, buf: &wgpu::Buffer, need: u64) -> Result<()> {
        if buf.size() < need {
            return Err(GpuError::Unsupported(format!("{what} holds {} bytes, the pass needs {need}", buf.size())));
        }
        Ok(())
    }

    /// Records the forward pass of `n` points.
    pub fn forward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        b: EncodeForward,
        n: usize,
        ld_out: usize,
    ) -> Result<()> {
        let no = self.geom.n_output_dims();
        assert!(ld_out >= no, "ld_out below the encoding's width");
        Self::check_size("positions", b.positions, (n * self.geom.dims * 4) as u64)?;
        Self::check_size("encoding output", b.out, (n.saturating_sub(1) * ld_out + no) as u64 * 4)?;
        Self::check_size("grid table", b.table, self.geom.n_params as u64 * self.storage.bytes())?;
        if n == 0 {
            return Ok(());
        }
        let u = ctx.uniform("encode params", &self.params(n, ld_out));
        let g = self.fwd.bind(ctx, 0, &[(0, &u), (1, &self.levels), (2, b.table), (3, b.positions), (4, b.out)])?;
        self.fwd.dispatch(enc, &[&g], (n * self.geom.levels.len()) as u64);
        Ok(())
    }

    /// Records the backward pass of `n` points (accumulates into `b.grad`).
    pub fn backward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        b: EncodeBackward,
        n: usize,
        ld: usize,
    ) -> Result<()> {
        let no = self.geom.n_output_dims();
        Self::check_size("positions", b.positions, (n * self.geom.dims * 4) as u64)?;
        Self::check_size("d_enc", b.d_enc, (n.saturating_sub(1) * ld + no) as u64 * 4)?;
        Self::check_size("grid gradient", b.grad, self.geom.n_params as u64 * 4)?;
        if n == 0 {
            return Ok(());
        }
        let u = ctx.uniform("encode params", &self.params(n, ld));
        let g0 = self.bwd.bind(ctx, 0, &[(0, &u), (1, &self.levels), (2, b.d_enc), (3, b.positions)])?;
        let g1 = self.bwd.bind(ctx, 1, &[(0, b.grad)])?;
        self.bwd.dispatch(enc, &[&g0, &g1], (n * self.geom.levels.len()) as u64);
        Ok(())
    }
}
