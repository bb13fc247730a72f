//! The seed's single network on the GPU (single.wgsl, single_fwd.wgsl,
//! single_bwd.wgsl): hash grid, four hidden layers of 64 with biases, the
//! skip of the encoding into the fourth, softplus density and sigmoid RGB,
//! with the semantics and parameter layout of
//! `ngp_core::field_single::SingleNerfField` (grid, then five layers, each
//! row-major `out x (in + 1)` with the bias last). The forward and backward
//! take the split field's buffers ([`NerfForward`], [`NerfBackward`]: four
//! floats (r, g, b, sigma) per sample; the directions are not read), and
//! the density pass writes the log-density the occupancy sampler's
//! compaction and the grid update read (one float per sample).

use ngp_core::config::Activation;
use ngp_core::field_single::SingleNerfField;

use crate::context::GpuContext;
use crate::encoding::level_table;
use crate::error::{GpuError, Result};
use crate::mlp::{FieldForward, MlpParams};
use crate::nerf::{NerfBackward, NerfForward, OUT_FLOATS};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage, Uniform};

/// Threads (samples) per workgroup of the forward and density kernels (the
/// march's indirect arguments are 64-wide).
const FWD_WG: u32 = 64;

/// The compile-time shape of the single network.
#[derive(Clone, Debug)]
pub struct SingleShape {
    /// The host's field: grid, five layers and their offsets.
    pub field: SingleNerfField,
}

impl SingleShape {
    /// The shape of `field`. Fails unless its layers are `[enc, 1] -> w -> w -> w`,
    /// `[w, enc, 1] -> w`, `[w, 1] -> 4` one after the other (ReLU after the hidden ones, none
    /// after the last), the grid is 3D with at most 8 features per level, and the parameters fit in 2^32.
    pub fn new(field: &SingleNerfField) -> Result<Self> {
        let unsupported = |w: String| Err(GpuError::Unsupported(format!("the single network on the GPU: {w}")));
        let (ne, l) = (field.grid.n_output_dims(), &field.layers);
        if l.len() != 5 || field.grid.dims != 3 {
            return unsupported(format!("{} layers on a {}D grid (5 on a 3D grid)", l.len(), field.grid.dims));
        }
        let w = l[0].n_out;
        let want = [(ne + 1, w), (w + 1, w), (w + 1, w), (w + ne + 1, w), (w + 1, 4)];
        for (i, (m, &(n_in, n_out))) in l.iter().zip(&want).enumerate() {
            let act = if i == 4 { Activation::None } else { Activation::ReLU };
            if (m.n_in, m.n_out, m.layers.len(), m.output_activation) != (n_in, n_out, 1, act) {
                return unsupported(format!(
                    "layer {i} is {}x{} ({} layers), not {n_in}x{n_out}",
                    m.n_in,
                    m.n_out,
                    m.layers.len()
                ));
            }
            let next = field.offsets.get(i + 1).copied().unwrap_or(field.n_params);
            if next != field.offsets[i] + m.n_params {
                return unsupported(format!("layer {i}'s weights are not followed by the next layer's"));
            }
        }
        if field.grid.features > 8 {
            return unsupported(format!("{} features per level (at most 8)", field.grid.features));
        }
        if field.n_params > u32::MAX as usize {
            return unsupported("more than 2^32 parameters".into());
        }
        Ok(Self { field: field.clone() })
    }

    /// The hidden layers' width.
    pub fn width(&self) -> usize {
        self.field.layers[0].n_out
    }

    /// Offset of the first layer's weights in the flat parameters.
    pub fn mlp_offset(&self) -> usize {
        self.field.offsets[0]
    }

    /// The header constants of the kernels in workgroups of `wg`.
    pub fn consts(&self, wg: u32) -> Vec<(&'static str, u32)> {
        let (g, w, ne) = (&self.field.grid, self.width() as u32, self.field.grid.n_output_dims() as u32);
        let off = |i: usize| (self.field.offsets[i] - self.mlp_offset()) as u32;
        vec![
            ("DIMS", 3),
            ("N_LEVELS", g.levels.len() as u32),
            ("FEATURES", g.features as u32),
            ("N_ENC", ne),
            ("WIDTH", w),
            ("MAXW", w + ne),
            ("H_ACTS", 4 * w),
            ("W_OFF1", off(1)),
            ("W_OFF2", off(2)),
            ("W_OFF3", off(3)),
            ("W_OFF4", off(4)),
            // field.wgsl's layer helpers (unused here) need the split shape's constants.
            ("N_LAYERS", 5),
            ("N_OUT", 4),
            ("HIDDEN_ACT", shaders::act_code(Activation::ReLU)),
            ("OUTPUT_ACT", shaders::act_code(Activation::None)),
            ("WG", wg),
        ]
    }

    /// The composed WGSL of the forward and density kernels, parameters stored as `storage`.
    pub fn forward_source(&self, storage: Storage) -> String {
        shaders::compose(
            &shaders::header(storage, &self.consts(FWD_WG)),
            &[shaders::COMMON, shaders::GRID, shaders::FIELD, shaders::SINGLE, shaders::SINGLE_FWD],
        )
    }

    /// The composed WGSL of the backward in workgroups of `wg`, scattering with `scatter`'s snippet.
    pub fn backward_source(&self, scatter: Scatter, wg: u32) -> String {
        shaders::compose(
            &shaders::header(Storage::F32, &self.consts(wg)),
            &[
                shaders::COMMON,
                shaders::GRID,
                scatter.snippet(),
                shaders::FIELD,
                shaders::FIELD_BWD,
                shaders::SINGLE,
                shaders::SINGLE_BWD,
            ],
        )
    }

    /// Workgroup memory of the backward in workgroups of `wg`: the tiles of dz (`wg x width`) and of the
    /// layers' inputs (`wg x (width + encoding)`).
    pub fn backward_workgroup_bytes(&self, wg: u32) -> u64 {
        let (w, ne) = (self.width() as u64, self.field.grid.n_output_dims() as u64);
        wg as u64 * (2 * w + ne) * 4
    }

    /// The largest backward workgroup (64, 32 or 16 samples) whose tiles fit the adapter.
    fn backward_wg(&self, ctx: &GpuContext) -> Result<u32> {
        for wg in [64, 32] {
            if ctx.check_workgroup_memory("single_bwd", self.backward_workgroup_bytes(wg)).is_ok() {
                return Ok(wg);
            }
        }
        ctx.check_workgroup_memory("single_bwd", self.backward_workgroup_bytes(16)).map_err(|e| {
            GpuError::Unsupported(format!("--network single: the backward's tiles do not fit the adapter ({e})"))
        })?;
        Ok(16)
    }

    fn uniform(&self, ctx: &GpuContext, n: usize) -> wgpu::Buffer {
        ctx.uniform("single network params", &self.params(n))
    }

    /// The uniform of a pass over `n` samples.
    pub fn params(&self, n: usize) -> MlpParams {
        MlpParams { n: n as u32, mlp_offset: self.mlp_offset() as u32, ..Default::default() }
    }
}

/// The single network's forward and backward kernels, one thread per sample.
pub struct GpuSingleField {
    /// The network's compile-time shape.
    pub shape: SingleShape,
    /// Element type of the parameters the forward reads (the backward reads f32).
    pub storage: Storage,
    levels: wgpu::Buffer,
    fwd: Kernel,
    bwd: Kernel,
}

impl GpuSingleField {
    /// Compiles the forward (workgroups of 64) and the backward (64, 32 or 16 samples, the largest whose tiles
    /// fit) and uploads the level table. Fails when the shape is unsupported, the device lacks `storage`'s or
    /// `scatter`'s feature, the parameters exceed the storage binding limit, the tiles do not fit, or a module
    /// does not validate.
    pub fn new(ctx: &GpuContext, field: &SingleNerfField, storage: Storage, scatter: Scatter) -> Result<Self> {
        let shape = SingleShape::new(field)?;
        storage.check(ctx, "single_fwd")?;
        let scatter = scatter.resolve(ctx, "single_bwd")?;
        ctx.check_binding("the single network's parameters", field.n_params as u64 * 4)?;
        let wg = shape.backward_wg(ctx)?;
        let levels = ctx.upload("grid levels", &level_table(&field.grid)?)?;
        let fwd = Kernel::new(ctx, "single_fwd", &shape.forward_source(storage), FWD_WG)?;
        let bwd = Kernel::new(ctx, "single_bwd", &shape.backward_source(scatter, wg), wg)?;
        Ok(Self { shape, storage, levels, fwd, bwd })
    }

    fn check_forward(b: &NerfForward, n: usize) -> Result<()> {
        if b.out.size() < (n * OUT_FLOATS * 4) as u64 || b.positions.size() < (n * 12) as u64 {
            return Err(GpuError::Unsupported(format!("single-network forward buffers too small for {n} samples")));
        }
        Ok(())
    }

    fn check_backward(&self, b: &NerfBackward, n: usize) -> Result<()> {
        if b.d_out.size() < (n * OUT_FLOATS * 4) as u64 || b.grad.size() < self.shape.field.n_params as u64 * 4 {
            return Err(GpuError::Unsupported(format!("single-network backward buffers too small for {n} samples")));
        }
        Ok(())
    }

    /// Records the forward of `n` samples (nothing for 0): (r, g, b, sigma) each.
    pub fn forward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfForward, n: usize) -> Result<()> {
        Self::check_forward(&b, n)?;
        if n == 0 {
            return Ok(());
        }
        let u = self.shape.uniform(ctx, n);
        let e =
            [("prm", &u), ("levels", &self.levels), ("params", b.params), ("positions", b.positions), ("out", b.out)];
        let g = self.fwd.bind(ctx, 0, &e)?;
        self.fwd.dispatch(enc, &[&g], n as u64);
        Ok(())
    }

    /// As [`GpuSingleField::forward`] over the first samples of buffers that hold `capacity`, with the
    /// workgroup count (64-wide) the device wrote at `offset` of `args`.
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        Self::check_forward(&b, capacity)?;
        let u = self.shape.uniform(ctx, capacity);
        let e =
            [("prm", &u), ("levels", &self.levels), ("params", b.params), ("positions", b.positions), ("out", b.out)];
        self.fwd.bound(ctx, &e, Launch::Indirect(args, offset))
    }

    /// The backward's workgroup size (for its indirect arguments).
    pub fn backward_workgroup(&self) -> u32 {
        self.bwd.workgroup
    }

    fn backward_entries<'a>(
        &'a self,
        u: &'a wgpu::Buffer,
        b: &NerfBackward<'a>,
    ) -> [(&'static str, &'a wgpu::Buffer); 5] {
        [("prm", u), ("levels", &self.levels), ("params", b.params), ("positions", b.positions), ("d_out", b.d_out)]
    }

    /// As [`GpuSingleField::backward`] with an indirect dispatch (workgroups of
    /// [`GpuSingleField::backward_workgroup`]), bound. The gradients of samples past the device's count must
    /// be zero up to the end of its last workgroup.
    pub fn bind_backward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfBackward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        self.check_backward(&b, capacity)?;
        let u = self.shape.uniform(ctx, capacity);
        let g0 = self.backward_entries(&u, &b);
        self.bwd.bound_groups(ctx, &[&g0, &[("grad", b.grad)]], Launch::Indirect(args, offset))
    }

    /// Records the backward of `n` samples (nothing for 0), accumulating into `b.grad`.
    pub fn backward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfBackward, n: usize) -> Result<()> {
        self.check_backward(&b, n)?;
        if n == 0 {
            return Ok(());
        }
        let u = self.shape.uniform(ctx, n);
        let g0 = self.bwd.bind(ctx, 0, &self.backward_entries(&u, &b))?;
        let g1 = self.bwd.bind(ctx, 1, &[("grad", b.grad)])?;
        self.bwd.dispatch(enc, &[&g0, &g1], n as u64);
        Ok(())
    }
}

/// The single network's density pass: ln(sigma) per point (one float), the
/// whole network evaluated (it has no density-only part).
pub struct GpuSingleDensity {
    /// The network's compile-time shape.
    pub shape: SingleShape,
    levels: wgpu::Buffer,
    kernel: Kernel,
}

impl GpuSingleDensity {
    /// Compiles the density entry point (f32 parameters, workgroups of 64).
    pub fn new(ctx: &GpuContext, field: &SingleNerfField) -> Result<Self> {
        let shape = SingleShape::new(field)?;
        ctx.check_binding("the single network's parameters", field.n_params as u64 * 4)?;
        let levels = ctx.upload("grid levels", &level_table(&field.grid)?)?;
        let kernel = Kernel::with_entry(ctx, "single_density", &shape.forward_source(Storage::F32), "density", FWD_WG)?;
        Ok(Self { shape, levels, kernel })
    }

    fn entries<'a>(&'a self, u: &'a wgpu::Buffer, b: &FieldForward<'a>) -> [(&'static str, &'a wgpu::Buffer); 5] {
        [("prm", u), ("levels", &self.levels), ("params", b.params), ("positions", b.positions), ("out", b.out)]
    }

    fn check_out(b: &FieldForward, capacity: usize) -> Result<()> {
        if b.out.size() < (capacity * 4) as u64 || b.positions.size() < (capacity * 12) as u64 {
            return Err(GpuError::Unsupported(format!("density pass buffers too small for {capacity} points")));
        }
        Ok(())
    }

    /// The uniform of a pass over `n` points.
    pub fn params(&self, n: usize) -> MlpParams {
        self.shape.params(n)
    }

    /// Records the density pass over `n` points (nothing for 0).
    pub fn forward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: FieldForward, n: usize) -> Result<()> {
        Self::check_out(&b, n)?;
        if n == 0 {
            return Ok(());
        }
        let u = self.shape.uniform(ctx, n);
        let g = self.kernel.bind(ctx, 0, &self.entries(&u, &b))?;
        self.kernel.dispatch(enc, &[&g], n as u64);
        Ok(())
    }

    /// The density pass with the workgroup count (64-wide) the device wrote at `offset` of `args`, bound;
    /// the buffers hold `capacity` points.
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        Self::check_out(&b, capacity)?;
        let u = self.shape.uniform(ctx, capacity);
        self.kernel.bound(ctx, &self.entries(&u, &b), Launch::Indirect(args, offset))
    }

    /// The density pass bound once, `u` holding [`GpuSingleDensity::params`] of the points to do, launched per
    /// point ([`Launch::Items`]); the buffers hold `capacity` points.
    pub fn bind_forward(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        u: &Uniform<MlpParams>,
        capacity: usize,
    ) -> Result<Bound> {
        Self::check_out(&b, capacity)?;
        self.kernel.bound(ctx, &self.entries(u.buffer(), &b), Launch::Items(capacity as u64))
    }
}
