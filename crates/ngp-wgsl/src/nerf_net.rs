//! The NeRF network on the device behind one interface, whichever kind the
//! model has (`ngp_core::field::NerfNetwork`): instant-ngp's split
//! networks ([`GpuNerfField`], with the density MLP alone as a
//! [`GpuField`] for the density passes) or the seed's single network
//! ([`GpuSingleField`], [`GpuSingleDensity`]). The trainer, the renderer
//! and the mesh export bind these and never ask which kind it is.

use ngp_core::field::NerfNetwork;

use crate::context::GpuContext;
use crate::error::Result;
use crate::mlp::{FieldForward, FieldShape, GpuField, MlpParams};
use crate::nerf::{GpuNerfField, NerfBackward, NerfForward};
use crate::shaders::{Bound, Scatter, Storage, Uniform};
use crate::single::{GpuSingleDensity, GpuSingleField};

/// The field's forward (r, g, b, sigma per sample) and backward
/// (dL/d(r, g, b, sigma) given) kernels.
pub enum GpuNerfNet {
    /// instant-ngp's density and colour networks.
    Split(Box<GpuNerfField>),
    /// The seed's single network (the directions are not read).
    Single(Box<GpuSingleField>),
}

impl GpuNerfNet {
    /// Compiles `net`'s kernels, the forward reading parameters stored as `storage`.
    pub fn new(ctx: &GpuContext, net: &NerfNetwork, storage: Storage, scatter: Scatter) -> Result<Self> {
        Ok(match net {
            NerfNetwork::Split(f) => Self::Split(Box::new(GpuNerfField::new(ctx, f, storage, scatter)?)),
            NerfNetwork::Single(f) => Self::Single(Box::new(GpuSingleField::new(ctx, f, storage, scatter)?)),
        })
    }

    /// Records the forward of `n` samples (nothing for 0).
    pub fn forward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfForward, n: usize) -> Result<()> {
        match self {
            Self::Split(f) => f.forward(ctx, enc, b, n),
            Self::Single(f) => f.forward(ctx, enc, b, n),
        }
    }

    /// The forward over the first samples of buffers that hold `capacity`, with the workgroup count (64-wide)
    /// the device wrote at `offset` of `args`, bound.
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        match self {
            Self::Split(f) => f.bind_forward_indirect(ctx, b, capacity, args, offset),
            Self::Single(f) => f.bind_forward_indirect(ctx, b, capacity, args, offset),
        }
    }

    /// The backward's workgroup size (for its indirect arguments).
    pub fn backward_workgroup(&self) -> u32 {
        match self {
            Self::Split(f) => f.backward_workgroup(),
            Self::Single(f) => f.backward_workgroup(),
        }
    }

    /// The backward with an indirect dispatch (workgroups of [`GpuNerfNet::backward_workgroup`]), bound.
    pub fn bind_backward_indirect(
        &self,
        ctx: &GpuContext,
        b: NerfBackward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        match self {
            Self::Split(f) => f.bind_backward_indirect(ctx, b, capacity, args, offset),
            Self::Single(f) => f.bind_backward_indirect(ctx, b, capacity, args, offset),
        }
    }

    /// Records the backward of `n` samples (nothing for 0), accumulating into `b.grad`.
    pub fn backward(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, b: NerfBackward, n: usize) -> Result<()> {
        match self {
            Self::Split(f) => f.backward(ctx, enc, b, n),
            Self::Single(f) => f.backward(ctx, enc, b, n),
        }
    }
}

/// The density pass (the occupancy sampler's compaction, the grid update):
/// the log-density first of [`GpuDensity::stride`] floats per point.
pub enum GpuDensity {
    /// The split networks' density MLP (its 16 outputs: log-density, 15 features).
    Split(GpuField),
    /// The single network, whole (ln sigma only).
    Single(GpuSingleDensity),
}

impl GpuDensity {
    /// Compiles `net`'s density pass (f32).
    pub fn new(ctx: &GpuContext, net: &NerfNetwork) -> Result<Self> {
        Ok(match net {
            NerfNetwork::Split(f) => {
                let shape = FieldShape::new(&f.grid, &f.density, f.density_offset)?;
                Self::Split(GpuField::new(ctx, shape, Storage::F32, Scatter::Auto)?)
            }
            NerfNetwork::Single(f) => Self::Single(GpuSingleDensity::new(ctx, f)?),
        })
    }

    /// Floats per point of the output (the log-density first).
    pub fn stride(&self) -> usize {
        match self {
            Self::Split(f) => f.shape.mlp.n_out,
            Self::Single(_) => 1,
        }
    }

    /// The uniform of a pass over `n` points.
    pub fn params(&self, n: usize) -> MlpParams {
        match self {
            Self::Split(f) => f.params(n),
            Self::Single(f) => f.params(n),
        }
    }

    /// The pass with the workgroup count (64-wide) the device wrote at `offset` of `args`, bound; the
    /// buffers hold `capacity` points.
    pub fn bind_forward_indirect(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        capacity: usize,
        args: &wgpu::Buffer,
        offset: u64,
    ) -> Result<Bound> {
        match self {
            Self::Split(f) => f.bind_forward_indirect(ctx, b, capacity, args, offset),
            Self::Single(f) => f.bind_forward_indirect(ctx, b, capacity, args, offset),
        }
    }

    /// The pass bound once, `u` holding [`GpuDensity::params`] of the points to do, launched per point; the
    /// buffers hold `capacity` points.
    pub fn bind_forward(
        &self,
        ctx: &GpuContext,
        b: FieldForward,
        u: &Uniform<MlpParams>,
        capacity: usize,
    ) -> Result<Bound> {
        match self {
            Self::Split(f) => f.bind_forward(ctx, b, u, capacity),
            Self::Single(f) => f.bind_forward(ctx, b, u, capacity),
        }
    }
}
