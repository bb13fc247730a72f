//! A mesh's ground truth on the device, uploaded once: the BVH of
//! `ngp_core::mesh::bvh::Bvh` (its nodes with the winding number's cluster
//! data, and its triangles in BVH order) and the surface sampler's area CDF
//! with each of the mesh's triangles' BVH index. bvh.wgsl runs the CPU's
//! queries on it (closest point, winding number, signed distance within a
//! bound); [`GpuMeshQuery`] asks them at given points, and
//! [`crate::sdf_sample`] draws training batches from it.

use bytemuck::{Pod, Zeroable};
use ngp_core::mesh::bvh::FlatNode;
use ngp_core::sdf::MeshTruth;

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Kernel, Launch, Storage};

/// Mirror of WGSL `BvhNode` (bvh.wgsl): ngp_core's [`FlatNode`] padded to 64 bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct BvhNode {
    /// The node's bounds.
    pub lo: [f32; 3],
    /// Leaf: first triangle. Inner: left child (right at `start + 1`).
    pub start: u32,
    /// The node's bounds.
    pub hi: [f32; 3],
    /// Triangles of a leaf; 0 for an inner node.
    pub count: u32,
    /// The cluster's area-weighted normal sum.
    pub dipole: [f32; 3],
    /// The cluster's radius around `centre`.
    pub radius: f32,
    /// The cluster's area-weighted centre.
    pub centre: [f32; 3],
    /// Padding to 64 bytes; always 0.
    pub _pad: u32,
}

impl From<FlatNode> for BvhNode {
    fn from(n: FlatNode) -> Self {
        let FlatNode { min, start, max, count, dipole, radius, centre } = n;
        Self { lo: min, start, hi: max, count, dipole, radius, centre, _pad: 0 }
    }
}

/// The generated SDF constants, common.wgsl and bvh.wgsl, then `parts`:
/// how every kernel that queries the BVH is composed.
pub fn compose_with_bvh(parts: &[&str]) -> String {
    let header = shaders::header(Storage::F32, &[]) + &shaders::sdf_constants();
    let all: Vec<&str> = [shaders::COMMON, shaders::BVH].into_iter().chain(parts.iter().copied()).collect();
    shaders::compose(&header, &all)
}

/// The composed WGSL of the query kernel (bvh_query.wgsl).
pub fn query_source() -> String {
    compose_with_bvh(&[shaders::BVH_QUERY])
}

/// A mesh's BVH and surface sampler in device buffers, uploaded once.
pub struct GpuMeshTruth {
    /// The BVH's nodes, root first (bvh.wgsl's `nodes`).
    pub nodes: wgpu::Buffer,
    /// The BVH's triangles, nine floats each, in BVH order (bvh.wgsl's `tris`).
    pub tris: wgpu::Buffer,
    /// The surface sampler's area CDF in the mesh's triangle order.
    pub cdf: wgpu::Buffer,
    /// The BVH index of each of the mesh's triangles.
    pub bvh_index: wgpu::Buffer,
    /// Triangles of the mesh.
    pub n_tris: u32,
}

impl GpuMeshTruth {
    /// Uploads `truth`'s BVH and sampler; fails on a mesh without
    /// triangles or one larger than the device's bindings.
    pub fn new(ctx: &GpuContext, truth: &MeshTruth) -> Result<Self> {
        let bvh = &truth.bvh;
        let n = bvh.n_triangles();
        if n == 0 || truth.sampler.cdf().len() != n {
            return Err(GpuError::Unsupported("an SDF of a mesh without triangles".into()));
        }
        let nodes: Vec<BvhNode> = bvh.flat_nodes().into_iter().map(BvhNode::from).collect();
        let tris: Vec<f32> = bvh.triangles().iter().flat_map(|t| t.iter().flat_map(|v| v.to_array())).collect();
        let mut bvh_index = vec![0u32; n];
        for (j, &i) in bvh.mesh_indices().iter().enumerate() {
            bvh_index[i as usize] = j as u32;
        }
        Ok(Self {
            nodes: ctx.upload("bvh nodes", &nodes)?,
            tris: ctx.upload("bvh triangles", &tris)?,
            cdf: ctx.upload("surface cdf", truth.sampler.cdf())?,
            bvh_index: ctx.upload("bvh index of triangles", &bvh_index)?,
            n_tris: n as u32,
        })
    }
}

/// Mirror of WGSL `QueryParams` (bvh_query.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct QueryParams {
    /// Points to query.
    pub n: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad1: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad2: u32,
}

/// What the device answers for one query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Answer {
    /// The closest surface point's distance, None when nothing is within the bound.
    pub closest: Option<f32>,
    /// The generalised winding number.
    pub winding: f32,
    /// The signed distance within the bound.
    pub signed: f32,
}

/// The BVH's queries at given points (bvh_query.wgsl), one dispatch per
/// call: for tests and checks, not for a training step.
pub struct GpuMeshQuery {
    kernel: Kernel,
}

/// The closest distance bvh_query.wgsl writes when nothing is within the bound.
const NOT_FOUND: f32 = -1.0;
/// Threads per workgroup of the query kernel.
const QUERY_WG: u32 = 64;

impl GpuMeshQuery {
    /// Compiles the query kernel.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        Ok(Self { kernel: Kernel::new(ctx, "bvh query", &query_source(), QUERY_WG)? })
    }

    /// Closest distance, winding number and signed distance of each
    /// `(point, bound)` (a bound of `f32::MAX` is none), into an output
    /// poisoned with NaN first (blocking).
    pub fn run(&self, ctx: &GpuContext, mesh: &GpuMeshTruth, queries: &[[f32; 4]]) -> Result<Vec<Answer>> {
        let n = queries.len();
        let q = ctx.upload("bvh queries", queries)?;
        let out = ctx.poisoned("bvh answers", n * 4)?;
        let u = ctx.uniform("bvh query params", &QueryParams { n: n as u32, ..Default::default() });
        let entries = [("qprm", &u), ("queries", &q), ("answers", &out), ("nodes", &mesh.nodes), ("tris", &mesh.tris)];
        let bound = self.kernel.bound(ctx, &entries, Launch::Threads(n as u64))?;
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("bvh query") });
        shaders::record(&mut enc, [&bound]);
        ctx.submit([enc.finish()]);
        let raw: Vec<[f32; 4]> = ctx.read("bvh answers", &out, n)?;
        Ok(raw
            .iter()
            .map(|a| Answer { closest: (a[0] != NOT_FOUND).then_some(a[0]), winding: a[1], signed: a[2] })
            .collect())
    }
}
