//! The fused NeRF field on the GPU (nerf_fwd.wgsl, nerf_bwd.wgsl): hash
//! grid, density MLP, SH encoding of the view direction and colour MLP in
//! one launch, with the semantics and parameter layout of
//! `ngp_core::field::NerfField` (grid, density MLP, colour MLP).

use ngp_core::field::{NERF_GEO_FEATURES, NerfField};

use crate::context::GpuContext;
use crate::encoding::level_table;
use crate::error::{GpuError, Result};
use crate::mlp::{FieldShape, MlpParams};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage};

/// Floats per sample of the forward's output (r, g, b, sigma) and of the
/// backward's dL/d output.
pub const OUT_FLOATS: usize = 4;

/// The compile-time shape of a NeRF field.
#[derive(Clone, Debug)]
pub struct NerfShape {
    /// The host's field: grid, density MLP, colour MLP and their offsets in the flat parameters.
    pub field: NerfField,
    /// The grid and density MLP as a fused field (its output 0 the log-density, 1..15 the geometry features).
    pub density: FieldShape,
}

impl NerfShape {
    /// The shape of `field`. Fails unless the SH degree is 4, the density part is a valid [`FieldShape`], and the
    /// colour MLP maps the 15 geometry features and 16 SH values to 3 through hidden layers of one width, its
    /// weights right after the density MLP's.
    pub fn new(field: &NerfField) -> Result<Self> {
        if field.sh_degree != 4 {
            return Err(GpuError::Unsupported(format!("SH degree {} (the GPU encodes degree 4)", field.sh_degree)));
        }
        let density = FieldShape::new(&field.grid, &field.density, field.density_offset)?;
        let c = &field.colour;
        let cw = if c.layers.len() > 1 { c.layers[0].n_out } else { c.n_out };
        for (i, l) in c.layers.iter().enumerate() {
            let n_in = if i == 0 { c.n_in } else { cw };
            let n_out = if i + 1 == c.layers.len() { c.n_out } else { cw };
            if (l.n_in, l.n_out) != (n_in, n_out) {
                return Err(GpuError::Unsupported(format!("colour MLP layer {i} is {}x{}", l.n_in, l.n_out)));
            }
        }
        if c.n_in != NERF_GEO_FEATURES + 16 || c.n_out != 3 || field.colour_offset != density.n_params() {
            return Err(GpuError::Unsupported("colour MLP not [15 features, SH 16] -> 3 after the density MLP".into()));
        }
        Ok(Self { field: field.clone(), density })
    }

    fn colour_width(&self) -> usize {
        let c = &self.field.colour;
        if c.layers.len() > 1 { c.layers[0].n_out } else { c.n_out }
    }

    /// Widest layer input or output of either network (the colour MLP's 31 inputs included).
    pub fn maxw(&self) -> usize {
        self.density.maxw().max(self.colour_width()).max(self.field.colour.n_in)
    }

    /// The header constants: the density field's, with MAXW widened, and the colour MLP's.
    pub fn consts(&self, wg: u32) -> Vec<(&'static str, u32)> {
        let c = &self.field.colour;
        let cw = self.colour_width();
        let d = &self.density;
        let acts = ((d.mlp.layers.len() - 1) * d.width() + d.mlp.n_out).max((c.layers.len() - 1) * cw + 3);
        let mut v: Vec<(&'static str, u32)> =
            d.consts(wg).into_iter().map(|(k, x)| if k == "MAXW" { (k, self.maxw() as u32) } else { (k, x) }).collect();
        v.extend([
            ("C_LAYERS", c.layers.len() as u32),
            ("C_WIDTH", cw as u32),
            ("C_IN", c.n_in as u32),
            ("C_WEIGHTS", c.n_params as u32),
            ("C_HIDDEN_ACT", shaders::act_code(c.hidden_activation)),
            ("C_OUTPUT_ACT", shaders::act_code(c.output_activation)),
            ("ACTS_MAX", acts as u32),
            ("GEO", NERF_GEO_FEATURES as u32),
        ]);
        v
    }

    /// The composed WGSL of the fused forward (nerf_fwd.wgsl) for this shape, parameters stored as `storage`,
    /// workgroups of 64 samples.
    pub fn forward_source(&self, storage: Storage) -> String {
        shaders::compose(
            &shaders::header(storage, &self.consts(64)),
            &[
                &shaders::nerf_constants(),
                shaders::COMMON,
                shaders::GRID,
                shaders::FIELD,
                shaders::NERF,
                shaders::NERF_FWD,
            ],
        )
    }

    /// The composed WGSL of the fused backward (net_bwd.wgsl + nerf_bwd.wgsl) in workgroups of `wg` samples,
    /// scattering into the f32 gradient with `scatter`'s snippet.
    pub fn backward_source(&self, scatter: Scatter, wg: u32) -> String {
        shaders::compose(
            &shaders::header(Storage::F32, &self.consts(wg)),
            &[
                &shaders::nerf_constants(),
                shaders::COMMON,
                shaders::GRID,
                scatter.snippet(),
                shaders::FIELD,
                shaders::FIELD_BWD,
                shaders::NERF,
                shaders::NET_BWD,
                shaders::NERF_BWD,
            ],
        )
    }

    fn backward_wg(&self, ctx: &GpuContext) -> Result<u32> {
        for wg in [64u32, 32] {
            if ctx.check_workgroup_memory("nerf_bwd", 2 * wg as u64 * self.maxw() as u64 * 4).is_ok() {
                return Ok(wg);
            }
        }
        ctx.check_workgroup_memory("nerf_bwd", 2 * 32 * self.maxw() as u64 * 4)?;
        unreachable!()
    }
}

/// Buffers of the forward: `OUT_FLOATS` per sample out.
pub struct NerfForward<'a> {
    /// Flat parameters (f32, or the f16 copy with 16-bit storage).
    pub params: &'a wgpu::Buffer,
    /// `n x 3` positions in `[0, 1]^3`.
    pub positions: &'a wgpu::Buffer,
    /// `n x 3` unit directions.
    pub dirs: &'a wgpu::Buffer,
    /// `n x OUT_FLOATS` outputs (written): r, g, b, and sigma = exp(min(log-density, 15)).
    pub out: &'a wgpu::Buffer,
}

/// Buffers of the backward with dL/d(r, g, b, sigma) given.
pub struct NerfBackward<'a> {
    /// Flat f32 parameters.
    pub params: &'a wgpu::Buffer,
    /// `n x 3` positions in `[0, 1]^3`, as in the forward.
    pub positions: &'a wgpu::Buffer,
    /// `n x 3` unit directions, as in the forward.
    pub dirs: &'a wgpu::Buffer,
    /// `OUT_FLOATS` per sample.
    pub d_out: &'a wgpu::Buffer,
    /// f32 gradient of all parameters; accumulated into.
    pub grad: &'a wgpu::Buffer,
}

/// The fused NeRF field kernels: forward (r, g, b, sigma per sample) and backward (dL/d(r, g, b, sigma) given),
/// one thread per sample.
pub struct GpuNerfField {
    /// The field's compile-time shape.
    pub shape: NerfShape,
    /// Element type of the parameters the forward reads (the backward reads f32).
    pub storage: Storage,
    levels: wgpu::Buffer,
    fwd: Kernel,
    bwd: Kernel,
}

impl GpuNerfField {
    /// Compiles the forward (workgroups of 64) and the backward (64 or 32 samples, the largest whose tiles fit
    /// the workgroup memory) and uploads the level table. Fails when the field's shape is unsupported, the device
    /// lacks `storage`'s or `scatter`'s feature, the parameters exceed the storage binding limit, the backward's
    /// tiles do not fit, or a module does not validate.
    pub fn new(ctx: &GpuContext, field: &NerfField, storage: Storage, scatter: Scatter) -> Result<Self> {
        let shape = NerfShape::new(field)?;
        storage.check(ctx, "nerf_fwd")?;
        let scatter = scatter.resolve(ctx, "nerf_bwd")?;
        ctx.check_binding("the NeRF field's parameters", field.n_params as u64 * 4)?;
        let wg = shape.backward_wg(ctx)?;
        let levels = ctx.upload("grid levels", &level_table(&field.grid)?)?;
        let fwd = Kernel::new(ctx, "nerf_fwd", &shape.forward_source(storage), 64)?;
        let bwd = Kernel::new(ctx, "nerf_bwd", &shape.backward_source(scatter, wg), wg)?;
        Ok(Self { shape, storage, levels, fwd, bwd })
    }

    fn uniform(&self, ctx: &GpuContext, n: usize) -> wgpu::Buffer {
        let p = MlpParams { n: n as u32, mlp_offset: self.shape.field.density_offset as u32, ..Default::default() };
        ctx.uniform("nerf params", &p)
    }

    /// Records the forward of `n` samples (nothing for 0); fails when `out` or `dirs` is too small for them.
    pub fn forward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfForward, n: usize) -> Result<()> {
        if b.out.size() < (n * OUT_FLOATS * 4) as u64 || b.dirs.size() < (n * 12) as u64 {
            return Err(GpuError::Unsupported(format!("NeRF forward buffers too small for {n} samples")));
        }
        if n == 0 {
            return Ok(());
        }
        let u = self.uniform(ctx, n);
        let g = self.fwd.bind(
            ctx,
            0,
            &[(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.dirs), (5, b.out)],
        )?;
        self.fwd.dispatch(enc, &[&g], n as u64);
        Ok(())
    }

    /// As [`GpuNerfField::forward`] over the first samples of buffers that
    /// hold `capacity`, with the workgroup count the device wrote at
    /// `offset` of `args` (march.wgsl's `info`: 64-wide workgroups).
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        if b.out.size() < (capacity * OUT_FLOATS * 4) as u64 || b.dirs.size() < (capacity * 12) as u64 {
            return Err(GpuError::Unsupported(format!("NeRF forward buffers too small for {capacity} samples")));
        }
        let u = self.uniform(ctx, capacity);
        self.fwd.bound(
            ctx,
            &[(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.dirs), (5, b.out)],
            Launch::Indirect(args, offset),
        )
    }

    /// The backward's workgroup size (for its indirect arguments).
    pub fn backward_workgroup(&self) -> u32 {
        self.bwd.workgroup
    }

    /// As [`GpuNerfField::backward`] with an indirect dispatch, bound (see
    /// [`GpuNerfField::bind_forward_indirect`]; workgroups of
    /// [`GpuNerfField::backward_workgroup`]). The gradients of samples past
    /// the device's count must be zero up to the end of its last workgroup.
    pub fn bind_backward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfBackward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        if b.d_out.size() < (capacity * OUT_FLOATS * 4) as u64 || b.grad.size() < self.shape.field.n_params as u64 * 4 {
            return Err(GpuError::Unsupported(format!("NeRF backward buffers too small for {capacity} samples")));
        }
        let u = self.uniform(ctx, capacity);
        let g0 = [(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.dirs), (5, b.d_out)];
        self.bwd.bound_groups(ctx, &[&g0, &[(0, b.grad)]], Launch::Indirect(args, offset))
    }

    /// Records the backward of `n` samples (nothing for 0), accumulating into `b.grad`; fails when `d_out` is too
    /// small for them or `grad` for the field's parameters.
    pub fn backward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfBackward, n: usize) -> Result<()> {
        if b.d_out.size() < (n * OUT_FLOATS * 4) as u64 || b.grad.size() < self.shape.field.n_params as u64 * 4 {
            return Err(GpuError::Unsupported(format!("NeRF backward buffers too small for {n} samples")));
        }
        if n == 0 {
            return Ok(());
        }
        let u = self.uniform(ctx, n);
        let g0 = self.bwd.bind(
            ctx,
            0,
            &[(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.dirs), (5, b.d_out)],
        )?;
        let g1 = self.bwd.bind(ctx, 1, &[(0, b.grad)])?;
        self.bwd.dispatch(enc, &[&g0, &g1], n as u64);
        Ok(())
    }
}
