//! Random batch positions on the GPU (sample.wgsl) and the f16 copy of the
//! parameters (to_f16.wgsl).

use bytemuck::{Pod, Zeroable};

use crate::context::GpuContext;
use crate::error::Result;
use crate::shaders::{self, Bound, Kernel, Launch, Storage, Uniform};

/// Mirror of WGSL `SampleParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct SampleParams {
    /// Values to write (one thread each): `batch x 2` for an image trainer's positions.
    pub n_values: u32,
    /// The run's seed (the u64 seed folded to 32 bits by the trainer).
    pub seed: u32,
    /// The training step, hashed with `seed` into the step's key ([`uniform`]).
    pub step: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad: u32,
}

/// Mirror of WGSL `ConvertParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ConvertParams {
    /// Values to convert (one thread each).
    pub n: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad1: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad2: u32,
}

/// The composed WGSL of the uniform sampler (common helpers + sample.wgsl).
pub fn sample_source() -> String {
    shaders::compose(&shaders::header(Storage::F32, &[]), &[shaders::COMMON, shaders::SAMPLE])
}

/// The composed WGSL of the f32 -> f16 conversion (to_f16.wgsl, with `enable f16;`).
pub fn to_f16_source() -> String {
    shaders::compose(&shaders::header(Storage::F16, &[]), &[shaders::COMMON, shaders::TO_F16])
}

/// PCG hash (common.wgsl's `pcg_hash`).
pub fn pcg_hash(v: u32) -> u32 {
    let s = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277803737);
    (w >> 22) ^ w
}

/// Value `k` of step `step` as sample.wgsl computes it.
pub fn uniform(seed: u32, step: u32, k: u32) -> f32 {
    let key = pcg_hash(seed ^ pcg_hash(step.wrapping_add(0x9e37_79b9)));
    (pcg_hash(k ^ key) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// The uniform sampler.
pub struct GpuSampler {
    kernel: Kernel,
}

impl GpuSampler {
    /// Compiles sample.wgsl (workgroups of 256); fails when the module does not validate.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Ok(Self { kernel: Kernel::new(ctx, "sample", &sample_source(), 256)? })
    }

    /// Records filling `values[..n]` with the uniforms of (seed, step).
    pub fn fill(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        values: &wgpu::Buffer,
        n: usize,
        seed: u32,
        step: u32,
    ) -> Result<()> {
        let u = Uniform::new(ctx, "sample params", &SampleParams { n_values: n as u32, seed, step, _pad: 0 });
        shaders::record(enc, [&self.bind(ctx, &u, values, n)?]);
        Ok(())
    }

    /// Filling `values[..n]` with the uniforms of the (seed, step) that `u`
    /// holds, bound once (a trainer rewrites `u` per step).
    pub fn bind(&self, ctx: &GpuContext, u: &Uniform<SampleParams>, values: &wgpu::Buffer, n: usize) -> Result<Bound> {
        self.kernel.bound(ctx, &[(0, u.buffer()), (1, values)], Launch::Threads(n as u64))
    }
}

/// f32 -> f16 conversion of the parameters (round to nearest).
pub struct GpuToF16 {
    kernel: Kernel,
}

impl GpuToF16 {
    /// Compiles to_f16.wgsl (workgroups of 256); fails when the device lacks SHADER_F16 or the module does not
    /// validate.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Storage::F16.check(ctx, "to_f16")?;
        Ok(Self { kernel: Kernel::new(ctx, "to_f16", &to_f16_source(), 256)? })
    }

    /// A buffer for the f16 copy of `n` values.
    pub fn alloc(ctx: &GpuContext, n: usize) -> Result<wgpu::Buffer> {
        ctx.zeros("f16 parameters", n.div_ceil(2))
    }

    /// Records converting `src[..n]` into `dst` (from [`GpuToF16::alloc`]).
    pub fn convert(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        src: &wgpu::Buffer,
        dst: &wgpu::Buffer,
        n: usize,
    ) -> Result<()> {
        let u = ctx.uniform("convert params", &ConvertParams { n: n as u32, _pad0: 0, _pad1: 0, _pad2: 0 });
        let g = self.kernel.bind(ctx, 0, &[(0, &u), (1, src), (2, dst)])?;
        self.kernel.dispatch(enc, &[&g], n as u64);
        Ok(())
    }
}
