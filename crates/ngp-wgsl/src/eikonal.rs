//! The SDF's Eikonal term on the device (eikonal.wgsl), as the CPU
//! trainer's (`ngp_core::sdf::eikonal_penalty` on `eikonal_probes`): the field's forward at the four
//! tetrahedron probes of each uniform sample, the penalty's dL/d output,
//! and the field's backward from it into the gradient, bound once.

use bytemuck::{Pod, Zeroable};
use ngp_core::sdf::EIKONAL_H;

use crate::context::GpuContext;
use crate::error::Result;
use crate::mlp::{FieldBackward, FieldForward, FieldShape, GpuField};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage, Uniform};

/// Mirror of WGSL `EikonalParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct EikonalParams {
    /// Points of the term (four probes each).
    pub n: u32,
    /// The penalty's weight per point: lambda / points.
    pub scale: f32,
    /// 1 / (4h), h = [`EIKONAL_H`].
    pub inv_4h: f32,
    /// The data term's sample count: partial sums are scaled by it, so that
    /// they add to the data term's before the one division by it.
    pub to_loss: f32,
}

/// The composed WGSL of the penalty kernel (common helpers + eikonal.wgsl).
pub fn source() -> String {
    let header = shaders::header(Storage::F32, &[]) + &shaders::sdf_constants();
    shaders::compose(&header, &[shaders::COMMON, shaders::EIKONAL])
}

/// The Eikonal term's kernels and buffers for `n` points per step.
pub struct GpuEikonal {
    /// Probe positions (`4n x 3`), written by the host each step.
    pub probes: wgpu::Buffer,
    /// Partial penalty sums, as the data term's (pairs per workgroup).
    pub partials: wgpu::Buffer,
    /// Workgroups of the penalty pass.
    pub n_partials: usize,
}

impl GpuEikonal {
    /// Binds the term for `n` points of weight `lambda` on the field of
    /// `shape` with `params` and `grad` (`batch`: the data term's samples):
    /// the term and its steps to record, in order (the field's forward at
    /// the probes, the penalty, the field's backward).
    pub fn new(
        ctx: &GpuContext,
        shape: &FieldShape,
        (params, grad): (&wgpu::Buffer, &wgpu::Buffer),
        (n, lambda, batch): (usize, f32, usize),
    ) -> Result<(Self, Vec<Bound>)> {
        let field = GpuField::new(ctx, shape.clone(), Storage::F32, Scatter::Auto)?;
        let probes = ctx.zeros("eikonal probes", n * 4 * 3)?;
        let out = ctx.zeros("eikonal probe outputs", n * 4)?;
        let d_probe = ctx.zeros("eikonal dL/d output", n * 4)?;
        let kernel = Kernel::new(ctx, "eikonal", &source(), 64)?;
        let n_partials = kernel.workgroups(n as u64) as usize;
        let partials = ctx.zeros("eikonal partials", n_partials * 2)?;
        let u = ctx.uniform(
            "eikonal params",
            &EikonalParams {
                n: n as u32,
                scale: lambda / n.max(1) as f32,
                inv_4h: 1.0 / (4.0 * EIKONAL_H),
                to_loss: batch as f32,
            },
        );
        let fwd_u = Uniform::new(ctx, "eikonal forward params", &field.params(4 * n));
        let entries = [("prm", &u), ("probe_out", &out), ("d_probe", &d_probe), ("partials", &partials)];
        let steps = vec![
            field.bind_forward(ctx, FieldForward { params, positions: &probes, out: &out }, &fwd_u, 4 * n)?,
            kernel.bound(ctx, &entries, Launch::Threads(n as u64))?,
            field.bind_backward(ctx, FieldBackward { params, positions: &probes, d_out: &d_probe, grad }, 4 * n)?,
        ];
        Ok((Self { probes, partials, n_partials }, steps))
    }
}
