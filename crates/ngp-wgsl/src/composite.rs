//! NeRF volume compositing with the loss, forward and backward on the GPU
//! (composite.wgsl), with the semantics of `ngp_core::nerf::composite` and
//! of the NeRF trainer's per-ray loss. Samples arrive packed ray after ray.

use bytemuck::{Pod, Zeroable};
use ngp_core::config::Loss;

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Bound, Kernel, Launch, Storage, Uniform};

/// Mirror of WGSL `CompositeParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct CompositeParams {
    /// Rays in the batch (one thread each); threads past it add nothing to the partial sums.
    pub n_rays: u32,
    /// Loss code ([`shaders::loss_code`]): 0 L2, 1 L1, 2 Huber, 3 relative L2, 4 MAPE.
    pub loss: u32,
    /// The Huber loss's delta (0 for the other losses).
    pub loss_delta: f32,
    /// `1 / (3 x n_rays)`: the scale of dL/dC, the loss being the mean over the batch's colour channels.
    pub inv_count: f32,
    /// A ray stops compositing once its transmittance falls below this.
    pub min_transmittance: f32,
    /// 0: forward only (`d_samples` is not written).
    pub backward: u32,
    /// The `wave` entry point: bit 0 a render batch's first wave, bit 1 its last.
    pub wave: u32,
    /// The distortion loss's weight per ray (lambda / rays of the step; 0: none): mip-NeRF 360's distortion
    /// loss of each ray's samples, its gradient added to dL/dsigma (as `ngp_core::nerf::ops::distortion`).
    pub distortion: f32,
}

/// Floats per packed sample: the field's (r, g, b, sigma) and (dt, t); per
/// ray input (background rgb, target rgb), per sample gradient (d rgb,
/// d sigma) and per ray output (rgb, opacity, depth, samples used).
pub const SAMPLE_FLOATS: usize = 4;
/// Floats per sample of the `dtt` buffer: the step length dt and the distance t along the ray.
pub const DTT_FLOATS: usize = 2;
/// Floats per ray of the `rays` input: background r, g, b, then target r, g, b.
pub const RAY_FLOATS: usize = 6;
/// Floats per sample of the gradient `d_samples`: dL/dr, dL/dg, dL/db, dL/dsigma.
pub const D_SAMPLE_FLOATS: usize = 4;
/// Floats per ray of `ray_out`: r, g, b, opacity, depth (the weighted mean of t), samples used (as f32).
pub const RAY_OUT_FLOATS: usize = 6;

/// The composed WGSL of the compositing kernels (common helpers + composite.wgsl: entry points `main` and `wave`).
pub fn source() -> String {
    shaders::compose(&shaders::header(Storage::F32, &[]), &[shaders::COMMON, shaders::COMPOSITE])
}

/// Buffers of one compositing pass.
pub struct CompositeBuffers<'a> {
    /// `SAMPLE_FLOATS` per sample: the field's output.
    pub samples: &'a wgpu::Buffer,
    /// `DTT_FLOATS` per sample.
    pub dtt: &'a wgpu::Buffer,
    /// `n_rays + 1` u32 offsets into the samples.
    pub offsets: &'a wgpu::Buffer,
    /// `RAY_FLOATS` per ray.
    pub rays: &'a wgpu::Buffer,
    /// `D_SAMPLE_FLOATS` per sample (written when `backward`).
    pub d_samples: &'a wgpu::Buffer,
    /// `RAY_OUT_FLOATS` per ray (written).
    pub ray_out: &'a wgpu::Buffer,
    /// [`PARTIAL_FLOATS`] per workgroup ([`GpuComposite::n_partials`]): the sums of the loss, the squared
    /// error and the distortion loss (its weight applied).
    pub partials: &'a wgpu::Buffer,
}

/// Floats per compositing workgroup in `partials`: loss, squared error, distortion loss.
pub const PARTIAL_FLOATS: usize = 3;

/// The sums of partials read back: (loss, squared error, distortion loss).
pub fn sum_partials(partials: &[f32]) -> [f64; 3] {
    partials.chunks(PARTIAL_FLOATS).fold([0f64; 3], |a, c| [a[0] + c[0] as f64, a[1] + c[1] as f64, a[2] + c[2] as f64])
}

/// The compositing kernels: `main` (a batch of rays at once, with the loss and, when asked, its gradients) and
/// `wave` (one wave of a render batch, carrying each ray's state between waves).
pub struct GpuComposite {
    kernel: Kernel,
    wave: Kernel,
}

impl GpuComposite {
    /// Compiles both entry points (workgroups of 64 rays); fails when the module does not validate.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let src = source();
        Ok(Self {
            kernel: Kernel::new(ctx, "composite", &src, 64)?,
            wave: Kernel::with_entry(ctx, "composite wave", &src, "wave", 64)?,
        })
    }

    /// Workgroups of a pass over `n_rays` (two partial sums each).
    pub fn n_partials(&self, n_rays: usize) -> usize {
        self.kernel.workgroups(n_rays as u64) as usize
    }

    /// The uniform of compositing `n_rays` rays (see [`GpuComposite::bind`]).
    pub fn params(n_rays: usize, loss: Loss, min_transmittance: f32, backward: bool) -> CompositeParams {
        let (code, delta) = shaders::loss_code(loss);
        CompositeParams {
            n_rays: n_rays as u32,
            loss: code,
            loss_delta: delta,
            inv_count: 1.0 / (3 * n_rays.max(1)) as f32,
            min_transmittance,
            backward: backward as u32,
            ..Default::default()
        }
    }

    /// Compositing `n_rays` rays over `n_samples` packed samples
    /// (`n_samples`: the buffers' size to check); with `backward`, the
    /// gradients too.
    #[allow(clippy::too_many_arguments)]
    pub fn bind(
        &self,
        ctx: &GpuContext,
        b: CompositeBuffers,
        n_rays: usize,
        n_samples: usize,
        loss: Loss,
        min_transmittance: f32,
        backward: bool,
    ) -> Result<Bound> {
        let u = Uniform::new(ctx, "composite params", &Self::params(n_rays, loss, min_transmittance, backward));
        self.bind_with(ctx, b, &u, n_rays, n_samples, backward)
    }

    /// As [`GpuComposite::bind`] with the caller's uniform (holding
    /// [`GpuComposite::params`], rewritten as the batch changes), launched
    /// per ray ([`Launch::Items`]); the buffers hold `n_rays` rays and
    /// `n_samples` samples.
    pub fn bind_with(
        &self,
        ctx: &GpuContext,
        b: CompositeBuffers,
        u: &Uniform<CompositeParams>,
        n_rays: usize,
        n_samples: usize,
        backward: bool,
    ) -> Result<Bound> {
        let need = [
            ("samples", b.samples, n_samples * SAMPLE_FLOATS),
            ("dtt", b.dtt, n_samples * DTT_FLOATS),
            ("offsets", b.offsets, n_rays + 1),
            ("rays", b.rays, n_rays * RAY_FLOATS),
            ("d_samples", b.d_samples, if backward { n_samples * D_SAMPLE_FLOATS } else { 1 }),
            ("ray_out", b.ray_out, n_rays * RAY_OUT_FLOATS),
            ("partials", b.partials, self.n_partials(n_rays) * PARTIAL_FLOATS),
        ];
        for (what, buf, n) in need {
            ctx.check_binding(what, n as u64 * 4)?;
            if buf.size() < n as u64 * 4 {
                return Err(GpuError::Unsupported(format!(
                    "compositing buffer {what} holds {} bytes, needs {}",
                    buf.size(),
                    n * 4
                )));
            }
        }
        self.kernel.bound(
            ctx,
            &[
                ("prm", u.buffer()),
                ("field_out", b.samples),
                ("offsets", b.offsets),
                ("rays", b.rays),
                ("d_samples", b.d_samples),
                ("ray_out", b.ray_out),
                ("partials", b.partials),
                ("dtt", b.dtt),
            ],
            Launch::Items(n_rays as u64),
        )
    }

    /// One wave of a render batch of `n_rays` rays (composite.wgsl `wave`):
    /// each ray composites its wave's samples on from its last wave's
    /// state in `b.ray_out`, marking `ray_geo`'s march state done once it
    /// turns opaque; the `first` wave starts from nothing, the `last` adds
    /// the background and leaves the final colour, opacity and depth.
    pub fn bind_wave(
        &self,
        ctx: &GpuContext,
        b: CompositeBuffers,
        ray_geo: &wgpu::Buffer,
        n_rays: usize,
        min_transmittance: f32,
        first: bool,
        last: bool,
    ) -> Result<Bound> {
        let p = CompositeParams {
            n_rays: n_rays as u32,
            min_transmittance,
            wave: first as u32 | (last as u32) << 1,
            ..Default::default()
        };
        let u = ctx.uniform("composite params", &p);
        self.wave.bound(
            ctx,
            &[
                ("prm", &u),
                ("field_out", b.samples),
                ("offsets", b.offsets),
                ("rays", b.rays),
                ("ray_out", b.ray_out),
                ("dtt", b.dtt),
                ("ray_geo", ray_geo),
            ],
            Launch::Threads(n_rays as u64),
        )
    }
}
