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
    pub n: u32,
    pub dims: u32,
    pub n_levels: u32,
    pub features: u32,
    pub ld_out: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// Mirror of WGSL `Level` (grid.wgsl), one per level in a storage buffer.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Level {
    pub scale: f32,
    pub resolution: u32,
    pub entries: u32,
    pub offset: u32,
    pub hashed: u32,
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
        })
        .collect())
}

pub fn forward_source(storage: Storage) -> String {
    shaders::compose(
        &shaders::header(storage, &[]),
        &[shaders::COMMON, shaders::GRID, shaders::ENCODE, shaders::ENCODE_FWD],
    )
}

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
    /// `n x dims` positions in [0,1].
    pub positions: &'a wgpu::Buffer,
    /// `out[i * ld_out + l * F + f]`.
    pub out: &'a wgpu::Buffer,
}

/// Buffers of the backward pass.
pub struct EncodeBackward<'a> {
    pub positions: &'a wgpu::Buffer,
    /// dL/d encoding, laid out as the forward's output.
    pub d_enc: &'a wgpu::Buffer,
    /// f32 gradient of the grid parameters; accumulated into.
    pub grad: &'a wgpu::Buffer,
}

/// The encoding kernels of one grid.
pub struct GpuEncoding {
    pub geom: GridGeometry,
    pub storage: Storage,
    pub scatter: Scatter,
    levels: wgpu::Buffer,
    fwd: Kernel,
    bwd: Kernel,
}

impl GpuEncoding {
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
