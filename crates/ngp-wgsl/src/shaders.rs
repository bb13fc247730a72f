//! WGSL sources and their composition.
//!
//! Every kernel is one `.wgsl` file under `src/shaders/`; what kernels share
//! lives in helper files that are *composed* into them, never copied:
//!
//! ```text
//! module = header + common.wgsl [+ grid.wgsl] [+ scatter_*.wgsl] [+ snippet] + kernel.wgsl
//! ```
//!
//! - the *header* is generated: `enable f16;` when 16-bit storage is on,
//!   `alias store = f16|f32;` (the element type of stored features and
//!   weights), and the kernel's compile-time sizes as `const NAME: u32`
//!   (layer widths, level counts, workgroup sizes);
//! - `common.wgsl`: activations, losses, thread indexing;
//! - `grid.wgsl`: the hash-grid level geometry (`Level`, `level_corner` on the cubic or simplex lattice);
//! - `encode.wgsl`: the encoding kernels' uniform, bindings and (point, level);
//! - `scatter_atomic.wgsl` or `scatter_cas.wgsl`: `scatter_add(i, v)` into
//!   the gradient at `@group(1) @binding(0)`, with float atomics or with a
//!   compare-exchange loop;
//! - snippets that give a fused kernel its loss (`dout_buffer.wgsl`,
//!   `loss_image.wgsl`: `output_grad` and `finish_stats`).
//!
//! Concatenation keeps the pieces valid WGSL on their own terms (the
//! helpers declare only functions, structs and constants, except the
//! scatter and loss snippets, which declare the bindings they own). The
//! test at the bottom validates every composition the wrappers build with
//! naga, and checks every uniform struct against its Rust mirror through
//! naga's layout of the module.

use crate::bindings::{BindingInfo, Slot};
use crate::context::GpuContext;
use crate::error::{GpuError, Result};

/// Shared helpers of every kernel: activations and their gradients, losses, thread and workgroup indexing of the
/// wrapped grid, PCG hashing and random values.
pub const COMMON: &str = include_str!("shaders/common.wgsl");
/// The hash-grid level geometry: the `Level` struct and `level_corner` (index and weight of a cube corner or simplex vertex).
pub const GRID: &str = include_str!("shaders/grid.wgsl");
/// `scatter_add` into the gradient at `@group(1) @binding(0)` with float atomics (SHADER_FLOAT32_ATOMIC).
pub const SCATTER_ATOMIC: &str = include_str!("shaders/scatter_atomic.wgsl");
/// `scatter_add` into the gradient at `@group(1) @binding(0)` with a compare-exchange loop on the f32's bits.
pub const SCATTER_CAS: &str = include_str!("shaders/scatter_cas.wgsl");
/// What the encoding kernels share: the `EncodeParams` uniform, the level table, the positions and a thread's
/// (point, level).
pub const ENCODE: &str = include_str!("shaders/encode.wgsl");
/// The hash-grid encoding's forward, one thread per (point, level).
pub const ENCODE_FWD: &str = include_str!("shaders/encode_fwd.wgsl");
/// The hash-grid encoding's backward, one thread per (point, level), scattering into the gradient.
pub const ENCODE_BWD: &str = include_str!("shaders/encode_bwd.wgsl");
/// What the fused field kernels share: the `MlpParams` uniform, the first four bindings, the point loader and
/// the encoding of one point into the first layer's input.
pub const FIELD: &str = include_str!("shaders/field.wgsl");
/// The fused backward kernels' scatter of dL/d encoding into the hash tables (`scatter_encoding`), after
/// field.wgsl and a scatter snippet.
pub const FIELD_BWD: &str = include_str!("shaders/field_bwd.wgsl");
/// The fully fused field's forward (encoding + bias-free MLP, weights in workgroup memory), one thread per point.
pub const MLP_FWD: &str = include_str!("shaders/mlp_fwd.wgsl");
/// The fully fused field's backward, one thread per point: weight gradients reduced per workgroup, the
/// encoding's gradient scattered into the hash tables; needs a loss snippet.
pub const MLP_BWD: &str = include_str!("shaders/mlp_bwd.wgsl");
/// Loss snippet of the fused backward with dL/d output given in a buffer (`n x N_OUT` floats), no statistics.
pub const DOUT_BUFFER: &str = include_str!("shaders/dout_buffer.wgsl");
/// Loss snippet of the fused backward for images: the target looked up bilinearly at each point, per-workgroup
/// loss and squared-error sums written to `partials`.
pub const LOSS_IMAGE: &str = include_str!("shaders/loss_image.wgsl");
/// Loss snippet of the fused backward for signed distance fields: one target distance per sample from
/// `targets`, per-workgroup loss and squared-error sums written to `partials`.
pub const LOSS_SDF: &str = include_str!("shaders/loss_sdf.wgsl");
/// Adam over the flat parameter vector, one thread per parameter (the gradient is cleared).
pub const ADAM: &str = include_str!("shaders/adam.wgsl");
/// The EMA of the weights after an Adam step (see `crate::adam::GpuEma`).
pub const EMA: &str = include_str!("shaders/ema.wgsl");
/// The SDF's Eikonal term: dL/d output of its probes (see `crate::eikonal`).
pub const EIKONAL: &str = include_str!("shaders/eikonal.wgsl");
/// A mesh's BVH on the device (its two bindings) and its queries: closest point, generalised winding number,
/// signed distance within a bound (see `crate::mesh_truth`).
pub const BVH: &str = include_str!("shaders/bvh.wgsl");
/// BVH queries at given points, for the parity tests (see `crate::mesh_truth::GpuMeshQuery`).
pub const BVH_QUERY: &str = include_str!("shaders/bvh_query.wgsl");
/// An SDF training batch drawn on the device: positions, targets and the Eikonal probes (see `crate::sdf_sample`).
pub const SDF_SAMPLE: &str = include_str!("shaders/sdf_sample.wgsl");
/// Uniform random values in [0, 1) for training batches, a hash of (seed, step, index).
pub const SAMPLE: &str = include_str!("shaders/sample.wgsl");
/// The f32 -> f16 copy of the parameters that forward kernels read with 16-bit storage.
pub const TO_F16: &str = include_str!("shaders/to_f16.wgsl");
/// NeRF volume compositing with the loss, forward and backward, one thread per ray (`main`), and one wave of a
/// render batch (`wave`).
pub const COMPOSITE: &str = include_str!("shaders/composite.wgsl");
/// NeRF ray generation and ray marching through the occupancy grid, in entry points dispatched in order
/// (`gen_rays`, `count`, `scan`, `fill`, `grid_cells`, ...).
pub const MARCH: &str = include_str!("shaders/march.wgsl");
/// The proposal sampler's per-ray kernels (composed after march.wgsl).
pub const PROPOSAL: &str = include_str!("shaders/proposal.wgsl");
/// The occupancy grid's update: decay, max-take of measured cells, threshold, bitfield, and the prefix sums of
/// the occupied cells an update may draw.
pub const OCCUPANCY: &str = include_str!("shaders/occupancy.wgsl");
/// Occupancy-grid cells shared by the march and occupancy kernels: which cells of a bitfield word an update
/// may draw.
pub const CELLS: &str = include_str!("shaders/cells.wgsl");
/// The `MarchInfo` counters a march leaves (indirect dispatch arguments, kept and marched samples and rays).
pub const INFO: &str = include_str!("shaders/info.wgsl");
/// A 256-thread workgroup's inclusive prefix sums (`scan_workgroup` over `scan_sh`).
pub const SCAN: &str = include_str!("shaders/scan.wgsl");
/// What the fused NeRF kernels share: the degree-4 SH encoding of the view direction and a bias-free MLP's
/// forward (`net_forward`).
pub const NERF: &str = include_str!("shaders/nerf.wgsl");
/// The backward through a bias-free MLP (`net_backward`), weight gradients reduced per workgroup.
pub const NET_BWD: &str = include_str!("shaders/net_bwd.wgsl");
/// The fused NeRF field's forward, one thread per sample: (r, g, b, sigma) out.
pub const NERF_FWD: &str = include_str!("shaders/nerf_fwd.wgsl");
/// The fused NeRF field's backward, one thread per sample, with dL/d(r, g, b, sigma) given.
pub const NERF_BWD: &str = include_str!("shaders/nerf_bwd.wgsl");
/// The seed's single network on one sample (`single_forward`), its softplus and sigmoid heads.
pub const SINGLE: &str = include_str!("shaders/single.wgsl");
/// The single network's forward (`main`: r, g, b, sigma) and density pass (`density`: ln sigma), per sample.
pub const SINGLE_FWD: &str = include_str!("shaders/single_fwd.wgsl");
/// The single network's backward, one thread per sample, with dL/d(r, g, b, sigma) given.
pub const SINGLE_BWD: &str = include_str!("shaders/single_bwd.wgsl");
/// Display images from a render's per-ray outputs: `scatter`, `advance` and `colorize` (packed RGBA8).
pub const DISPLAY: &str = include_str!("shaders/display.wgsl");
/// The render pipeline's shaders (`vs`, `fs`) drawing a display image over the viewport, bilinearly filtered.
pub const BLIT: &str = include_str!("shaders/blit.wgsl");

/// Element type of stored hash features and MLP weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    /// 32-bit floats (every device).
    F32,
    /// 16-bit storage (needs SHADER_F16); arithmetic stays f32.
    F16,
}

/// How gradients are scattered into global memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scatter {
    /// Float atomics where the adapter has SHADER_FLOAT32_ATOMIC, else compare-exchange.
    Auto,
    /// `atomicAdd` on `atomic<f32>` (an error without SHADER_FLOAT32_ATOMIC).
    FloatAtomic,
    /// A compare-exchange loop on `atomic<u32>` (works everywhere).
    CompareExchange,
}

impl Scatter {
    /// The snippet this mode composes in on `ctx`.
    pub fn resolve(self, ctx: &GpuContext, kernel: &str) -> Result<Scatter> {
        match self {
            Scatter::Auto if ctx.features.float_atomics => Ok(Scatter::FloatAtomic),
            Scatter::Auto => Ok(Scatter::CompareExchange),
            Scatter::FloatAtomic if !ctx.features.float_atomics => Err(GpuError::MissingFeature {
                kernel: kernel.into(),
                feature: "SHADER_FLOAT32_ATOMIC",
                adapter: ctx.info.name.clone(),
            }),
            s => Ok(s),
        }
    }

    /// The WGSL scatter snippet of this mode: [`SCATTER_CAS`] for `CompareExchange`, else [`SCATTER_ATOMIC`]
    /// (resolve `Auto` first with [`Scatter::resolve`]).
    pub fn snippet(self) -> &'static str {
        match self {
            Scatter::CompareExchange => SCATTER_CAS,
            _ => SCATTER_ATOMIC,
        }
    }
}

impl Storage {
    /// Refuses F16 on a device without SHADER_F16.
    pub fn check(self, ctx: &GpuContext, kernel: &str) -> Result<()> {
        if self == Storage::F16 && !ctx.features.f16 {
            return Err(GpuError::MissingFeature {
                kernel: kernel.into(),
                feature: "SHADER_F16",
                adapter: ctx.info.name.clone(),
            });
        }
        Ok(())
    }

    /// Bytes per stored element: 4 for F32, 2 for F16.
    pub fn bytes(self) -> u64 {
        match self {
            Storage::F32 => 4,
            Storage::F16 => 2,
        }
    }
}

/// The generated header: the `enable` line, the `store` alias and the constants.
pub fn header(storage: Storage, consts: &[(&str, u32)]) -> String {
    let mut s = match storage {
        Storage::F32 => "alias store = f32;\n".to_string(),
        Storage::F16 => "enable f16;\nalias store = f16;\n".to_string(),
    };
    for (k, v) in consts {
        s += &format!("const {k}: u32 = {v}u;\n");
    }
    s
}

/// The NeRF constants the kernels share with the Rust code, generated from
/// their Rust values (one source): the occupancy grid's cells per side and
/// per cascade, its bitfield words per cascade, the skipped-cell marker, the
/// floats of a packed frame, the density activation's exp() bound and the
/// fisheye's largest angle from the axis.
pub fn nerf_constants() -> String {
    use ngp_core::nerf::occupancy::{CELLS, GRID};
    format!(
        "const GRID: u32 = {GRID}u;\nconst CELLS: u32 = {CELLS}u;\nconst CASCADE_WORDS: u32 = {}u;\n\
         const SKIP_CELL: u32 = {}u;\nconst FRAME_FLOATS: u32 = {}u;\nconst MAX_LOG_DENSITY: f32 = {:?};\n\
         const FISHEYE_MAX_THETA: f32 = {:?};\nconst ACCEL_LEVELS: u32 = {}u;\n",
        CELLS / 32,
        crate::march::SKIP_CELL,
        crate::march::FRAME_FLOATS,
        ngp_core::field::MAX_LOG_DENSITY,
        ngp_core::nerf::camera::FISHEYE_MAX_THETA,
        ngp_core::nerf::occupancy::ACCEL_LEVELS,
    )
}

/// The SDF constants the kernels share with the Rust code, generated from
/// their Rust values: the winding number's far-cluster ratio, the signed
/// distance's side shortcut and the traversal stack's depth
/// (`ngp_core::mesh::bvh`); the sample kinds' pattern, the near samples'
/// logistic and search bound, the Eikonal tetrahedron and its step
/// (`ngp_core::sdf`).
pub fn sdf_constants() -> String {
    use ngp_core::mesh::bvh::{BETA, SIDE_EDGE_FRACTION, SIDE_MIN_MARGIN, STACK};
    use ngp_core::sdf::{
        EIKONAL_H, KIND_PERIOD, LOGISTIC_CLAMP, NEAR_BOUND_EPS, NEAR_BOUND_SCALE, NEAR_KINDS, SURFACE_KINDS, TETRA,
    };
    let tetra: Vec<String> = TETRA.iter().map(|e| format!("vec3<f32>({:?}, {:?}, {:?})", e.x, e.y, e.z)).collect();
    let f = |name: &str, v: f32| format!("const {name}: f32 = {v:?};\n");
    let u = |name: &str, v: usize| format!("const {name}: u32 = {v}u;\n");
    [
        f("BETA", BETA),
        f("SIDE_EDGE_FRACTION", SIDE_EDGE_FRACTION),
        f("SIDE_MIN_MARGIN", SIDE_MIN_MARGIN),
        u("STACK", STACK),
        u("KIND_PERIOD", KIND_PERIOD),
        u("SURFACE_KINDS", SURFACE_KINDS),
        u("NEAR_KINDS", NEAR_KINDS),
        f("NEAR_SCALE", ngp_core::sdf::near_scale()),
        f("LOGISTIC_CLAMP", LOGISTIC_CLAMP),
        f("NEAR_BOUND_SCALE", NEAR_BOUND_SCALE),
        f("NEAR_BOUND_EPS", NEAR_BOUND_EPS),
        f("EIKONAL_H", EIKONAL_H),
        format!("const TETRA = array<vec3<f32>, 4>({});\n", tetra.join(", ")),
    ]
    .concat()
}

/// Concatenates a header and parts into one module.
pub fn compose(header: &str, parts: &[&str]) -> String {
    let mut s = String::from(header);
    for p in parts {
        s.push('\n');
        s.push_str(p);
    }
    s
}

/// Every capability the kernels may use (for validation in tests).
pub fn all_capabilities() -> naga::valid::Capabilities {
    naga::valid::Capabilities::default()
        | naga::valid::Capabilities::SHADER_FLOAT32_ATOMIC
        | naga::valid::Capabilities::SHADER_FLOAT16
        | naga::valid::Capabilities::SUBGROUP
}

/// Parses and validates a composed module with naga.
pub fn validate(name: &str, src: &str, caps: naga::valid::Capabilities) -> Result<naga::Module> {
    Ok(validate_with_info(name, src, caps)?.0)
}

/// As [`validate`], with naga's analysis of the module (what each entry
/// point uses).
pub fn validate_with_info(
    name: &str,
    src: &str,
    caps: naga::valid::Capabilities,
) -> Result<(naga::Module, naga::valid::ModuleInfo)> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| GpuError::Shader { name: name.into(), message: e.emit_to_string(src) })?;
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
        .validate(&module)
        .map_err(|e| GpuError::Shader { name: name.into(), message: e.emit_to_string(src) })?;
    Ok((module, info))
}

/// Refuses a Rust-side workgroup size that differs from the one the entry
/// point declares (naga's reflection): dispatch sizes and the shaders'
/// thread indexing must agree, so a drift is an error naming the kernel.
fn check_workgroup(name: &str, module: &naga::Module, entry: &str, workgroup: u32) -> Result<()> {
    let declared = module.entry_points.iter().find(|e| e.name == entry).map(|e| e.workgroup_size);
    match declared {
        Some([x, 1, 1]) if x == workgroup => Ok(()),
        other => Err(GpuError::Shader {
            name: name.into(),
            message: format!("entry point {entry}: workgroup size {other:?} in the shader, {workgroup} in its wrapper"),
        }),
    }
}

/// A compiled compute pipeline (entry point `main`, layout derived from the shader).
#[derive(Debug)]
pub struct Kernel {
    /// The kernel's name: the label of its pipeline, bind groups and passes, and the name errors give.
    pub name: String,
    /// The compute pipeline, its layout derived from the shader.
    pub pipeline: wgpu::ComputePipeline,
    /// Threads per workgroup (as the shader declares).
    pub workgroup: u32,
    /// The bindings the entry point uses (naga's reflection).
    pub layout: Vec<BindingInfo>,
    /// The context's counters (dispatches are counted as they are recorded).
    counters: std::sync::Arc<crate::context::Counters>,
}

impl Kernel {
    /// Validates `src` with naga for the device's capabilities (a clear
    /// error, never a panic inside wgpu), then builds the pipeline.
    pub fn new(ctx: &GpuContext, name: &str, src: &str, workgroup: u32) -> Result<Self> {
        Self::with_entry(ctx, name, src, "main", workgroup)
    }

    /// As [`Kernel::new`] for the entry point `entry` of a module with several.
    pub fn with_entry(ctx: &GpuContext, name: &str, src: &str, entry: &str, workgroup: u32) -> Result<Self> {
        let mut caps = naga::valid::Capabilities::default();
        if ctx.features.float_atomics {
            caps |= naga::valid::Capabilities::SHADER_FLOAT32_ATOMIC;
        }
        if ctx.features.f16 {
            caps |= naga::valid::Capabilities::SHADER_FLOAT16;
        }
        if ctx.features.subgroup {
            caps |= naga::valid::Capabilities::SUBGROUP;
        }
        let (reflected, info) = validate_with_info(name, src, caps)?;
        check_workgroup(name, &reflected, entry, workgroup)?;
        let layout = crate::bindings::reflect(&reflected, &info, entry)
            .ok_or_else(|| GpuError::Shader { name: name.into(), message: format!("no layout for entry {entry}") })?;
        let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(src.to_string().into()),
        });
        let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(name),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Ok(Self { name: name.into(), pipeline, workgroup, layout, counters: ctx.counters.clone() })
    }

    /// A bind group of `group` from `(binding, buffer)` pairs, each
    /// binding named by the shader's variable name or its number and
    /// checked against the entry point's reflected bindings
    /// ([`crate::bindings`]).
    pub fn bind<K: Slot>(
        &self,
        ctx: &GpuContext,
        group: u32,
        entries: &[(K, &wgpu::Buffer)],
    ) -> Result<wgpu::BindGroup> {
        let entries = crate::bindings::resolve(&self.name, &self.layout, group, entries)?;
        let entries: Vec<wgpu::BindGroupEntry> = entries
            .iter()
            .map(|(b, buf)| wgpu::BindGroupEntry { binding: *b, resource: buf.as_entire_binding() })
            .collect();
        Ok(ctx.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&self.name),
            layout: &self.pipeline.get_bind_group_layout(group),
            entries: &entries,
        }))
    }

    /// The workgroup grid of `threads` threads: wrapped into y past 65535
    /// workgroups (the shader's `thread_index` undoes it).
    fn grid(&self, threads: u64) -> (u32, u32) {
        grid_of(self.workgroup, threads)
    }

    /// This kernel with a bind group of group 0 from `(binding, buffer)`
    /// pairs and its launch, to record once or many times.
    pub fn bound<K: Slot>(&self, ctx: &GpuContext, entries: &[(K, &wgpu::Buffer)], launch: Launch) -> Result<Bound> {
        self.bound_groups(ctx, &[entries], launch)
    }

    /// As [`Kernel::bound`] with bind groups 0, 1, ... from `groups`.
    pub fn bound_groups<K: Slot>(
        &self,
        ctx: &GpuContext,
        groups: &[&[(K, &wgpu::Buffer)]],
        launch: Launch,
    ) -> Result<Bound> {
        let (launch, per_item) = match launch {
            Launch::Threads(t) => (Grid::Direct(self.grid(t)), false),
            Launch::Items(t) => (Grid::Direct(self.grid(t)), true),
            Launch::Indirect(args, offset) => (Grid::Indirect(args.clone(), offset), false),
        };
        let groups = groups.iter().enumerate().map(|(i, e)| self.bind(ctx, i as u32, e)).collect::<Result<_>>()?;
        let counters = self.counters.clone();
        let (pipeline, workgroup, name) = (self.pipeline.clone(), self.workgroup, self.name.as_str().into());
        Ok(Bound { name, pipeline, groups, launch, per_item, workgroup, counters })
    }

    /// Records a dispatch of `threads` threads (wrapped into y past 65535 workgroups).
    pub fn dispatch(&self, enc: &mut wgpu::CommandEncoder, groups: &[&wgpu::BindGroup], threads: u64) {
        let (x, y) = self.grid(threads);
        self.counters.dispatched(1);
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&self.name), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        for (i, g) in groups.iter().enumerate() {
            pass.set_bind_group(i as u32, *g, &[]);
        }
        pass.dispatch_workgroups(x, y, 1);
    }

    /// Records a dispatch whose workgroup counts (x, y, z: u32) the device
    /// wrote at `offset` of `args` (a buffer with INDIRECT usage).
    pub fn dispatch_indirect(
        &self,
        enc: &mut wgpu::CommandEncoder,
        groups: &[&wgpu::BindGroup],
        args: &wgpu::Buffer,
        offset: u64,
    ) {
        self.counters.dispatched(1);
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&self.name), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        for (i, g) in groups.iter().enumerate() {
            pass.set_bind_group(i as u32, *g, &[]);
        }
        pass.dispatch_workgroups_indirect(args, offset);
    }

    /// The number of workgroups a dispatch of `threads` launches (including
    /// the wrapped grid's idle tail, which kernels skip).
    pub fn workgroups(&self, threads: u64) -> u64 {
        let wgs = threads.div_ceil(self.workgroup as u64).max(1);
        if wgs <= 65535 { wgs } else { wgs.div_ceil(65535) * 65535 }
    }
}

/// How many workgroups a [`Bound`] dispatch launches.
pub enum Launch<'a> {
    /// Enough for this many threads.
    Threads(u64),
    /// One thread per item of a batch whose size changes from one
    /// recording to the next (a training step's rays): this many now,
    /// changed with [`resize_items`] (the kernel reads the count from its
    /// uniform and skips threads past it).
    Items(u64),
    /// The counts (x, y, z: u32) the device wrote at an offset of a buffer
    /// with INDIRECT usage.
    Indirect(&'a wgpu::Buffer, u64),
}

/// The workgroup grid of `threads` threads in workgroups of `workgroup`:
/// wrapped into y past 65535 workgroups (the shader's `thread_index`
/// undoes it).
fn grid_of(workgroup: u32, threads: u64) -> (u32, u32) {
    let wgs = threads.div_ceil(workgroup as u64).max(1);
    if wgs <= 65535 { (wgs as u32, 1) } else { (65535, wgs.div_ceil(65535) as u32) }
}

enum Grid {
    Direct((u32, u32)),
    Indirect(wgpu::Buffer, u64),
}

/// A kernel bound to its buffers with its launch: recorded as often as
/// wanted (a render's batches and a trainer's steps replay the same
/// dispatches, only uniforms written through the queue and counters on
/// the device changing between them), with no uniform or bind group
/// created per recording.
pub struct Bound {
    /// The kernel's name (per-kernel timings).
    name: std::sync::Arc<str>,
    pipeline: wgpu::ComputePipeline,
    groups: Vec<wgpu::BindGroup>,
    launch: Grid,
    /// Launched per item ([`Launch::Items`]): resized by [`resize_items`].
    per_item: bool,
    workgroup: u32,
    counters: std::sync::Arc<crate::context::Counters>,
}

/// Sets the launch of every per-item step of `steps` ([`Launch::Items`])
/// to `items` threads; the others are left as they are.
pub fn resize_items(steps: &mut [Bound], items: u64) {
    for s in steps.iter_mut().filter(|s| s.per_item) {
        s.launch = Grid::Direct(grid_of(s.workgroup, items));
    }
}

/// Records `steps` in order in one compute pass (each dispatch is its own
/// usage scope: wgpu orders a dispatch's reads after the writes before it).
pub fn record<'a>(enc: &mut wgpu::CommandEncoder, steps: impl IntoIterator<Item = &'a Bound>) {
    let mut steps = steps.into_iter().peekable();
    let Some(first) = steps.peek() else { return };
    let counters = first.counters.clone();
    let mut profile = counters.profile.lock().expect("profile slot");
    if let Some(log) = profile.as_mut() {
        // Profiling: a pass a dispatch, timed at its start and end.
        for s in steps {
            let timestamp_writes = log.next(&s.name);
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(&s.name), timestamp_writes });
            dispatch(&mut pass, s);
        }
        return;
    }
    drop(profile);
    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("ngp"), timestamp_writes: None });
    for s in steps {
        dispatch(&mut pass, s);
    }
}

/// Records one bound step into `pass` (counted).
fn dispatch(pass: &mut wgpu::ComputePass<'_>, s: &Bound) {
    s.counters.dispatched(1);
    pass.set_pipeline(&s.pipeline);
    for (i, g) in s.groups.iter().enumerate() {
        pass.set_bind_group(i as u32, g, &[]);
    }
    match &s.launch {
        Grid::Direct((x, y)) => pass.dispatch_workgroups(*x, *y, 1),
        Grid::Indirect(args, offset) => pass.dispatch_workgroups_indirect(args, *offset),
    }
}

/// A uniform buffer created once and rewritten through the queue when its
/// value changes (`queue.write_buffer`: the new value is seen by work
/// submitted after the write, never by work submitted before it).
pub struct Uniform<T> {
    buffer: wgpu::Buffer,
    _value: std::marker::PhantomData<T>,
}

impl<T: bytemuck::Pod> Uniform<T> {
    /// A uniform buffer holding `value`.
    pub fn new(ctx: &GpuContext, what: &str, value: &T) -> Self {
        Self { buffer: ctx.uniform(what, value), _value: std::marker::PhantomData }
    }

    /// Writes `value` for the work submitted from now on.
    pub fn set(&self, ctx: &GpuContext, value: &T) {
        ctx.queue.write_buffer(&self.buffer, 0, bytemuck::bytes_of(value));
    }

    /// The buffer, to bind.
    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }
}

/// Activation code of the WGSL helpers (common.wgsl).
pub fn act_code(a: ngp_core::config::Activation) -> u32 {
    use ngp_core::config::Activation::*;
    match a {
        None => 0,
        ReLU => 1,
        Sigmoid => 2,
        Exponential => 3,
        Softplus => 4,
    }
}

/// Loss code and parameter of the WGSL helpers (common.wgsl).
pub fn loss_code(l: ngp_core::config::Loss) -> (u32, f32) {
    use ngp_core::config::Loss::*;
    match l {
        L2 => (0, 0.0),
        L1 => (1, 0.0),
        Huber { delta } => (2, delta),
        RelativeL2 => (3, 0.0),
        Mape => (4, 0.0),
    }
}

/// `(name, offset)` of each field of a Rust uniform struct, for the layout test.
#[macro_export]
#[doc(hidden)]
macro_rules! rust_layout {
    ($t:ty { $($f:ident),* $(,)? }) => {
        (std::mem::size_of::<$t>(), vec![$((stringify!($f), std::mem::offset_of!($t, $f))),*])
    };
}

/// Member names, offsets and the span of the WGSL struct `name` in `module`.
pub fn wgsl_layout(module: &naga::Module, name: &str) -> Option<(u32, Vec<(String, u32)>)> {
    module.types.iter().find_map(|(_, ty)| match &ty.inner {
        naga::TypeInner::Struct { members, span } if ty.name.as_deref() == Some(name) => {
            Some((*span, members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset)).collect()))
        }
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_composed_shader_validates() {
        let all = crate::all_sources();
        assert!(all.len() >= 10, "{} modules", all.len());
        for (name, src) in &all {
            if let Err(e) = validate(name, src, all_capabilities()) {
                panic!("{e}");
            }
        }
        // Each .wgsl file appears in some composition.
        for file in [
            COMMON,
            GRID,
            SCATTER_ATOMIC,
            SCATTER_CAS,
            ENCODE,
            ENCODE_FWD,
            ENCODE_BWD,
            FIELD,
            FIELD_BWD,
            MLP_FWD,
            MLP_BWD,
            DOUT_BUFFER,
            LOSS_IMAGE,
            LOSS_SDF,
            ADAM,
            EMA,
            SAMPLE,
            TO_F16,
            COMPOSITE,
            MARCH,
            OCCUPANCY,
            NERF,
            NET_BWD,
            NERF_FWD,
            NERF_BWD,
            DISPLAY,
            BLIT,
        ] {
            assert!(all.iter().any(|(_, s)| s.contains(file)), "a .wgsl file is never composed");
        }
    }

    #[test]
    fn a_broken_shader_is_an_error_naming_it() {
        let e = validate("broken", "fn main( {", all_capabilities()).unwrap_err();
        assert!(e.to_string().contains("broken"), "{e}");
    }

    #[test]
    fn a_wrapper_workgroup_size_that_differs_from_the_shader_is_an_error() {
        let src = "@compute @workgroup_size(64) fn main() {}";
        let m = validate("wg", src, all_capabilities()).unwrap();
        assert!(check_workgroup("wg", &m, "main", 64).is_ok());
        let e = check_workgroup("wg", &m, "main", 256).unwrap_err().to_string();
        assert!(e.contains("wg") && e.contains("256"), "{e}");
        assert!(check_workgroup("wg", &m, "other", 64).is_err());
    }

    #[test]
    fn uniform_structs_match_their_rust_mirrors() {
        let all = crate::all_sources();
        let mut checked = 0;
        for (wgsl_name, (size, fields)) in crate::uniform_mirrors() {
            let mut found = false;
            for (mod_name, src) in &all {
                let module = validate(mod_name, src, all_capabilities()).unwrap();
                let Some((span, members)) = wgsl_layout(&module, wgsl_name) else { continue };
                found = true;
                assert_eq!(span as usize, size, "{wgsl_name} in {mod_name}: WGSL size {span}, Rust size {size}");
                assert_eq!(members.len(), fields.len(), "{wgsl_name} in {mod_name}: member count");
                for ((wn, wo), (rn, ro)) in members.iter().zip(&fields) {
                    assert_eq!(wn, rn, "{wgsl_name} in {mod_name}: member names differ");
                    assert_eq!(*wo as usize, *ro, "{wgsl_name}.{wn} in {mod_name}: WGSL offset {wo}, Rust {ro}");
                }
            }
            assert!(found, "{wgsl_name} appears in no shader");
            checked += 1;
        }
        assert!(checked >= 5);
    }
}
