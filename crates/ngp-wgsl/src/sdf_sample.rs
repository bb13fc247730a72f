//! An SDF training batch drawn on the device (sdf_sample.wgsl), bound once:
//! for step `step`, instant-ngp's surface, near and uniform samples at the
//! indices `ngp_core::sdf::kind` gives them, their target distances from the
//! mesh's BVH on the device ([`crate::mesh_truth`]), and the Eikonal term's
//! probes of the uniform samples, written straight into the buffers the
//! fused step reads. A step writes only the (seed, step) uniform.
//!
//! The random values are a hash of (seed, step, sample, draw) (common.wgsl's
//! `step_key` and `random_value`): the CPU's distribution
//! (`MeshTruth::sample_batch`), not its Pcg32 stream.

use bytemuck::{Pod, Zeroable};
use ngp_core::mesh::Aabb;

use crate::context::GpuContext;
use crate::error::Result;
use crate::mesh_truth::{GpuMeshTruth, compose_with_bvh};
use crate::shaders::{self, Bound, Kernel, Launch, Uniform};

/// Mirror of WGSL `SdfSampleParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct SdfSampleParams {
    /// Samples to draw (one thread each).
    pub n: u32,
    /// The run's seed folded to 32 bits.
    pub seed: u32,
    /// The training step, hashed with `seed` into the step's key.
    pub step: u32,
    /// 1: write the Eikonal term's probes of the uniform samples.
    pub probes: u32,
    /// The sample region's smallest corner.
    pub region_lo: [f32; 3],
    /// Triangles of the mesh (the CDF's length).
    pub n_tris: u32,
    /// The sample region's size.
    pub region_size: [f32; 3],
    /// Padding to 48 bytes; always 0.
    pub _pad: u32,
}

/// Threads per workgroup of the sampler.
const SAMPLE_WG: u32 = 64;

/// The composed WGSL of the sampler (sdf_sample.wgsl).
pub fn source() -> String {
    compose_with_bvh(&[shaders::SDF_SAMPLE])
}

/// Where a batch goes: `batch x 3` positions, `batch` targets, and the
/// Eikonal probes (`batch / 8 x 4 x 3`) when the term is on.
pub struct BatchBuffers<'a> {
    /// Sample positions in the unit cube.
    pub positions: &'a wgpu::Buffer,
    /// Target signed distances.
    pub targets: &'a wgpu::Buffer,
    /// The Eikonal term's probes, or None without the term.
    pub probes: Option<&'a wgpu::Buffer>,
}

/// The sampler's uniform; the bound dispatch is the caller's to record.
pub struct GpuSdfSampler {
    params: SdfSampleParams,
    uniform: Uniform<SdfSampleParams>,
    /// Stands in for the probes without the Eikonal term (never written).
    _no_probes: wgpu::Buffer,
}

impl GpuSdfSampler {
    /// Binds a batch of `batch` samples of `mesh` in `region` for `seed`
    /// into `out`: the sampler and its dispatch, to record once per step
    /// after [`GpuSdfSampler::set_step`].
    pub fn new(
        ctx: &GpuContext,
        mesh: &GpuMeshTruth,
        (region, batch, seed): (&Aabb, usize, u64),
        out: BatchBuffers,
    ) -> Result<(Self, Bound)> {
        let kernel = Kernel::new(ctx, "sdf sample", &source(), SAMPLE_WG)?;
        let params = SdfSampleParams {
            n: batch as u32,
            seed: (seed ^ (seed >> 32)) as u32,
            step: 0,
            probes: out.probes.is_some() as u32,
            region_lo: region.min.to_array(),
            n_tris: mesh.n_tris,
            region_size: region.diag().to_array(),
            _pad: 0,
        };
        let uniform = Uniform::new(ctx, "sdf sample params", &params);
        let no_probes = ctx.zeros("no eikonal probes", 1)?;
        let probes = out.probes.unwrap_or(&no_probes);
        let entries = [
            ("prm", uniform.buffer()),
            ("cdf", &mesh.cdf),
            ("bvh_index", &mesh.bvh_index),
            ("positions", out.positions),
            ("targets", out.targets),
            ("probes", probes),
            ("nodes", &mesh.nodes),
            ("tris", &mesh.tris),
        ];
        let bound = kernel.bound(ctx, &entries, Launch::Threads(batch as u64))?;
        Ok((Self { params, uniform, _no_probes: no_probes }, bound))
    }

    /// Sets the step whose batch the next recorded dispatch draws (a queue write).
    pub fn set_step(&mut self, ctx: &GpuContext, step: u32) {
        self.params.step = step;
        self.uniform.set(ctx, &self.params);
    }
}
