//! The fully fused field: hash encoding + bias-free MLP in one launch per
//! tile of points (mlp_fwd.wgsl), and its fused backward (mlp_bwd.wgsl):
//! weight gradients reduced per workgroup, the encoding's gradient
//! scattered into the hash tables. Parameters are the flat vector of
//! docs/FORMATS.md (grid levels, then the layers), identical to the CPU's.

use bytemuck::{Pod, Zeroable};
use ngp_core::grid::GridGeometry;
use ngp_core::mlp::Mlp;

use crate::context::GpuContext;
use crate::encoding::level_table;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage, Uniform};

/// Mirror of WGSL `MlpParams` (field.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct MlpParams {
    /// Points of the pass (one thread each).
    pub n: u32,
    /// 0: points from `positions` (`DIMS` floats each); 1: pixel centres of a `width x height` grid.
    pub pos_mode: u32,
    /// Width in pixels of the rendered grid (`pos_mode` 1) or of the target image (the image loss).
    pub width: u32,
    /// Height in pixels of the rendered grid (`pos_mode` 1) or of the target image (the image loss).
    pub height: u32,
    /// Offset of the first MLP weight in the flat parameters, in elements.
    pub mlp_offset: u32,
    /// Loss code of a loss snippet ([`shaders::loss_code`]); unused with dL/d output given.
    pub loss: u32,
    /// The Huber loss's delta (0 for the other losses).
    pub loss_delta: f32,
    /// 1 / (values in the batch): the loss gradient's scale (`1 / (3 x batch)` for images, `1 / batch` for SDFs).
    pub inv_count: f32,
}

/// Threads (points) per workgroup of the forward kernel.
pub const FWD_WG: u32 = 64;

/// The compile-time shape of a fused field.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldShape {
    /// The hash grid feeding the MLP (at most 8 features per level).
    pub geom: GridGeometry,
    /// The MLP: input the encoding's width, every hidden layer of one width, bias-free.
    pub mlp: Mlp,
    /// Offset of the MLP's weights in the flat parameters.
    pub mlp_offset: usize,
}

impl FieldShape {
    /// The shape of `geom` feeding `mlp`, whose weights start at `mlp_offset`. Fails when a layer is not
    /// `n_in -> width -> ... -> n_out` with one hidden width, the MLP's input is not the encoding's output,
    /// a level has more than 8 features, or the parameters exceed 2^32.
    pub fn new(geom: &GridGeometry, mlp: &Mlp, mlp_offset: usize) -> Result<Self> {
        let nl = mlp.layers.len();
        let width = if nl > 1 { mlp.layers[0].n_out } else { mlp.n_out };
        for (i, l) in mlp.layers.iter().enumerate() {
            let (ei, eo) = (if i == 0 { mlp.n_in } else { width }, if i + 1 == nl { mlp.n_out } else { width });
            if (l.n_in, l.n_out) != (ei, eo) {
                return Err(GpuError::Unsupported(format!("MLP layer {i} is {}x{}, not {ei}x{eo}", l.n_in, l.n_out)));
            }
        }
        if mlp.n_in != geom.n_output_dims() {
            return Err(GpuError::Unsupported("the MLP's input is not the encoding".into()));
        }
        if geom.features > 8 {
            return Err(GpuError::Unsupported(format!("{} features per level (at most 8)", geom.features)));
        }
        if mlp_offset + mlp.n_params > u32::MAX as usize {
            return Err(GpuError::Unsupported("more than 2^32 parameters".into()));
        }
        Ok(Self { geom: geom.clone(), mlp: mlp.clone(), mlp_offset })
    }

    /// The hidden layers' width (the output width for a network without hidden layers).
    pub fn width(&self) -> usize {
        if self.mlp.layers.len() > 1 { self.mlp.layers[0].n_out } else { self.mlp.n_out }
    }

    /// Widest layer input or output.
    pub fn maxw(&self) -> usize {
        self.mlp.n_in.max(self.width()).max(self.mlp.n_out)
    }

    /// Parameters of the whole field: the grid's (before `mlp_offset`), then the MLP's.
    pub fn n_params(&self) -> usize {
        self.mlp_offset + self.mlp.n_params
    }

    /// The header constants of the fused kernels.
    pub fn consts(&self, wg: u32) -> Vec<(&'static str, u32)> {
        let nl = self.mlp.layers.len();
        vec![
            ("DIMS", self.geom.dims as u32),
            ("N_LEVELS", self.geom.levels.len() as u32),
            ("FEATURES", self.geom.features as u32),
            ("N_ENC", self.geom.n_output_dims() as u32),
            ("WIDTH", self.width() as u32),
            ("N_LAYERS", nl as u32),
            ("N_OUT", self.mlp.n_out as u32),
            ("N_WEIGHTS", self.mlp.n_params as u32),
            ("MAXW", self.maxw() as u32),
            ("N_ACTS", ((nl - 1) * self.width() + self.mlp.n_out) as u32),
            ("HIDDEN_ACT", shaders::act_code(self.mlp.hidden_activation)),
            ("OUTPUT_ACT", shaders::act_code(self.mlp.output_activation)),
            ("WG", wg),
        ]
    }

    /// The composed WGSL of the fused forward (mlp_fwd.wgsl) for this shape, parameters stored as `storage`,
    /// workgroups of [`FWD_WG`] points.
    pub fn forward_source(&self, storage: Storage) -> String {
        shaders::compose(
            &shaders::header(storage, &self.consts(FWD_WG)),
            &[shaders::COMMON, shaders::GRID, shaders::FIELD, shaders::MLP_FWD],
        )
    }

    /// The fused backward with a loss snippet (`shaders::DOUT_BUFFER`, `shaders::LOSS_IMAGE`).
    pub fn backward_source(&self, scatter: Scatter, loss: &str, wg: u32) -> String {
        shaders::compose(
            &shaders::header(Storage::F32, &self.consts(wg)),
            &[
                shaders::COMMON,
                shaders::GRID,
                scatter.snippet(),
                shaders::FIELD,
                shaders::FIELD_BWD,
                loss,
                shaders::MLP_BWD,
            ],
        )
    }

    /// Workgroup memory of the forward kernel (the weights).
    pub fn forward_workgroup_bytes(&self, storage: Storage) -> u64 {
        (self.mlp.n_params as u64 * storage.bytes()).next_multiple_of(4)
    }

    /// Workgroup memory of the backward kernel (two tiles, plus statistics).
    pub fn backward_workgroup_bytes(&self, wg: u32) -> u64 {
        2 * wg as u64 * self.maxw() as u64 * 4 + wg as u64 * 8
    }

    /// The largest backward workgroup (64 or 32 points) that fits the adapter.
    pub fn backward_wg(&self, ctx: &GpuContext) -> Result<u32> {
        for wg in [64, 32] {
            if ctx.check_workgroup_memory("mlp_bwd", self.backward_workgroup_bytes(wg)).is_ok() {
                return Ok(wg);
            }
        }
        ctx.check_workgroup_memory("mlp_bwd", self.backward_workgroup_bytes(32))?;
        unreachable!()
    }
}

/// Buffers of the fused forward.
pub struct FieldForward<'a> {
    /// Flat parameters (f32, or the f16 copy with 16-bit storage).
    pub params: &'a wgpu::Buffer,
    /// `n x dims` points (ignored when rendering a pixel grid).
    pub positions: &'a wgpu::Buffer,
    /// `n x n_out` outputs.
    pub out: &'a wgpu::Buffer,
}

/// Buffers of the fused backward with dL/d output given.
pub struct FieldBackward<'a> {
    /// Flat f32 parameters.
    pub params: &'a wgpu::Buffer,
    /// `n x dims` points, as in the forward.
    pub positions: &'a wgpu::Buffer,
    /// `n x n_out` dL/d output.
    pub d_out: &'a wgpu::Buffer,
    /// f32 gradient of all parameters (grid, then MLP); accumulated into.
    pub grad: &'a wgpu::Buffer,
}

/// Where the forward's points come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Points {
    /// `n` points from the positions buffer.
    Buffer(usize),
    /// The pixel centres of a `width x height` grid (rendering an image).
    Pixels {
        /// Pixels per row.
        width: u32,
        /// Rows.
        height: u32,
    },
}

impl Points {
    /// The number of points: `n`, or `width x height`.
    pub fn count(self) -> usize {
        match self {
            Points::Buffer(n) => n,
            Points::Pixels { width, height } => width as usize * height as usize,
        }
    }
}

/// The fused field kernels.
pub struct GpuField {
    /// The field's compile-time shape.
    pub shape: FieldShape,
    /// Element type of the parameters the forward reads (the backward reads f32).
    pub storage: Storage,
    /// How the backward scatters the encoding's gradient (resolved: never `Auto`).
    pub scatter: Scatter,
    pub(crate) levels: wgpu::Buffer,
    fwd: Kernel,
    bwd: Kernel,
}

impl GpuField {
    /// Compiles the fused forward and the backward (with dL/d output given, the largest workgroup that fits)
    /// and uploads the level table. Fails when the device lacks `storage`'s or `scatter`'s feature, the
    /// forward's weights or the backward's tiles exceed the workgroup memory, the parameters exceed the
    /// storage binding limit, or a module does not validate.
    pub fn new(ctx: &GpuContext, shape: FieldShape, storage: Storage, scatter: Scatter) -> Result<Self> {
        storage.check(ctx, "mlp_fwd")?;
        let scatter = scatter.resolve(ctx, "mlp_bwd")?;
        ctx.check_workgroup_memory("mlp_fwd", shape.forward_workgroup_bytes(storage))?;
        ctx.check_binding("the field's parameters", shape.n_params() as u64 * 4)?;
        let wg = shape.backward_wg(ctx)?;
        let levels = ctx.upload("grid levels", &level_table(&shape.geom)?)?;
        let fwd = Kernel::new(ctx, "mlp_fwd", &shape.forward_source(storage), FWD_WG)?;
        let bwd = Kernel::new(ctx, "mlp_bwd", &shape.backward_source(scatter, shaders::DOUT_BUFFER, wg), wg)?;
        Ok(Self { shape, storage, scatter, levels, fwd, bwd })
    }

    /// Refuses an output buffer too small for `capacity` points.
    fn check_out(&self, out: &wgpu::Buffer, capacity: usize) -> Result<()> {
        if out.size() < (capacity * self.shape.mlp.n_out * 4) as u64 {
            return Err(GpuError::Unsupported(format!("output buffer of {} bytes for {capacity} points", out.size())));
        }
        Ok(())
    }

    /// The uniform of a pass over `n` points of the positions buffer.
    pub fn params(&self, n: usize) -> MlpParams {
        MlpParams { n: n as u32, mlp_offset: self.shape.mlp_offset as u32, ..Default::default() }
    }

    /// Records the fused forward.
    pub fn forward(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        b: FieldForward,
        pts: Points,
    ) -> Result<()> {
        let n = pts.count();
        let no = self.shape.mlp.n_out;
        ctx.check_binding("field output", (n * no * 4) as u64)?;
        if b.out.size() < (n * no * 4) as u64 {
            return Err(GpuError::Unsupported(format!("output buffer of {} bytes for {n} points", b.out.size())));
        }
        if n == 0 {
            return Ok(());
        }
        let mut p = self.params(n);
        if let Points::Pixels { width, height } = pts {
            (p.pos_mode, p.width, p.height) = (1, width, height);
        }
        let u = ctx.uniform("mlp params", &p);
        let g = self.fwd.bind(ctx, 0, &[(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.out)])?;
        self.fwd.dispatch(enc, &[&g], n as u64);
        Ok(())
    }

    /// As [`GpuField::forward`] over points from the positions buffer, with
    /// the workgroup count (64-wide) the device wrote at `offset` of `args`;
    /// the buffers hold `capacity` points.
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        self.check_out(b.out, capacity)?;
        let u = ctx.uniform("mlp params", &self.params(capacity));
        let e = [(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.out)];
        self.fwd.bound(ctx, &e, Launch::Indirect(args, offset))
    }

    /// As [`GpuField::forward`] over points from the positions buffer, bound
    /// once: `u` holds [`GpuField::params`] of the points to do, launched
    /// per point ([`Launch::Items`]); the buffers hold `capacity` points.
    pub fn bind_forward(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        u: &Uniform<MlpParams>,
        capacity: usize,
    ) -> Result<Bound> {
        self.check_out(b.out, capacity)?;
        let e = [(0, u.buffer()), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.out)];
        self.fwd.bound(ctx, &e, Launch::Items(capacity as u64))
    }

    /// As [`GpuField::backward`] over `n` points, bound once (a training
    /// step's pass over a batch of fixed size).
    pub fn bind_backward(&self, ctx: &GpuContext, b: FieldBackward, n: usize) -> Result<Bound> {
        if b.grad.size() < self.shape.n_params() as u64 * 4 || b.d_out.size() < (n * self.shape.mlp.n_out * 4) as u64 {
            return Err(GpuError::Unsupported("gradient or d_out buffer too small".into()));
        }
        let u = ctx.uniform("mlp params", &self.params(n));
        let g0 = [(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.d_out)];
        self.bwd.bound_groups(ctx, &[&g0, &[(0, b.grad)]], Launch::Threads(n as u64))
    }

    /// As [`GpuField::backward`], bound once: `u` holds [`GpuField::params`]
    /// of the points to do, launched per point ([`Launch::Items`]); the
    /// buffers hold `capacity` points.
    pub fn bind_backward_items(
        &self,
        ctx: &GpuContext,
        b: FieldBackward,
        u: &Uniform<MlpParams>,
        capacity: usize,
    ) -> Result<Bound> {
        let n_out = self.shape.mlp.n_out;
        if b.grad.size() < self.shape.n_params() as u64 * 4 || b.d_out.size() < (capacity * n_out * 4) as u64 {
            return Err(GpuError::Unsupported("gradient or d_out buffer too small".into()));
        }
        let g0 = [(0, u.buffer()), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.d_out)];
        self.bwd.bound_groups(ctx, &[&g0, &[(0, b.grad)]], Launch::Items(capacity as u64))
    }

    /// Records the fused backward of `n` points with dL/d output given.
    pub fn backward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: FieldBackward, n: usize) -> Result<()> {
        if b.grad.size() < self.shape.n_params() as u64 * 4 || b.d_out.size() < (n * self.shape.mlp.n_out * 4) as u64 {
            return Err(GpuError::Unsupported("gradient or d_out buffer too small".into()));
        }
        if n == 0 {
            return Ok(());
        }
        let u = ctx.uniform("mlp params", &self.params(n));
        let g0 = self.bwd.bind(ctx, 0, &[(0, &u), (1, &self.levels), (2, b.params), (3, b.positions), (4, b.d_out)])?;
        let g1 = self.bwd.bind(ctx, 1, &[(0, b.grad)])?;
        self.bwd.dispatch(enc, &[&g0, &g1], n as u64);
        Ok(())
    }
}
