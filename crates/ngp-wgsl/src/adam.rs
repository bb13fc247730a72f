//! Adam on the GPU (adam.wgsl), with the semantics of `ngp_core::adam::Adam`.

use bytemuck::{Pod, Zeroable};
use ngp_core::adam::ParamGroup;
use ngp_core::config::AdamConfig;

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Bound, Kernel, Launch, Storage};

/// Mirror of WGSL `AdamParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct AdamParams {
    /// Parameters in the flat vector (one thread each).
    pub n: u32,
    /// Entries of the `groups` storage array.
    pub n_groups: u32,
    /// The MLP groups' learning rate for this step, bias-corrected and decayed on the host.
    pub lr_net: f32,
    /// The hash-table groups' learning rate for this step, bias-corrected and decayed on the host.
    pub lr_grid: f32,
    /// Decay rate of the first moment.
    pub beta1: f32,
    /// Decay rate of the second moment.
    pub beta2: f32,
    /// Added to the square root of the second moment before dividing.
    pub epsilon: f32,
    /// L2 regularisation weight, added to the MLP groups' gradient as `l2_reg * param` (not the grid's).
    pub l2_reg: f32,
}

/// Mirror of WGSL `Group`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Group {
    /// First parameter index of the group.
    pub start: u32,
    /// One past the group's last parameter index.
    pub end: u32,
    /// 1 for a hash-table group (grid learning rate, no L2, entries with a zero gradient skipped), 0 for an MLP one.
    pub is_grid: u32,
    /// Padding to 16 bytes; always 0.
    pub _pad: u32,
}

/// The composed WGSL of the Adam kernel (common helpers + adam.wgsl, f32 storage).
pub fn source() -> String {
    shaders::compose(&shaders::header(Storage::F32, &[]), &[shaders::COMMON, shaders::ADAM])
}

/// Buffers of one Adam step.
pub struct AdamBuffers<'a> {
    /// The flat parameters (f32), updated in place.
    pub params: &'a wgpu::Buffer,
    /// Adam's first moment, one f32 per parameter, updated in place.
    pub m: &'a wgpu::Buffer,
    /// Adam's second moment, one f32 per parameter, updated in place.
    pub v: &'a wgpu::Buffer,
    /// Cleared by the step.
    pub grad: &'a wgpu::Buffer,
}

/// The Adam kernel for one parameter layout.
pub struct GpuAdam {
    /// Parameters it updates (each buffer bound must hold at least `n` f32).
    pub n: usize,
    groups: wgpu::Buffer,
    n_groups: u32,
    uniform: wgpu::Buffer,
    kernel: Kernel,
}

impl GpuAdam {
    /// The kernel for `n` parameters split into `groups` (uploaded once); the uniform starts at step 0 of the
    /// default configuration until [`GpuAdam::set_step`]. Fails when a group lies outside the `n` parameters, or
    /// when `n` f32 exceed the adapter's storage binding limit.
    pub fn new(ctx: &GpuContext, n: usize, groups: &[ParamGroup]) -> Result<Self> {
        if groups.iter().any(|g| g.end > n || g.start > g.end) {
            return Err(GpuError::Unsupported(format!("a parameter group lies outside the {n} parameters")));
        }
        let gs: Vec<Group> = groups
            .iter()
            .map(|g| Group { start: g.start as u32, end: g.end as u32, is_grid: g.is_grid as u32, _pad: 0 })
            .collect();
        ctx.check_binding("parameters", n as u64 * 4)?;
        let kernel = Kernel::new(ctx, "adam", &source(), 256)?;
        let uniform = ctx.uniform("adam params", &Self::uniform_of(n, gs.len(), &AdamConfig::default(), (0.0, 0.0)));
        Ok(Self { n, groups: ctx.upload("adam groups", &gs)?, n_groups: gs.len() as u32, uniform, kernel })
    }

    fn uniform_of(n: usize, n_groups: usize, cfg: &AdamConfig, lr: (f32, f32)) -> AdamParams {
        AdamParams {
            n: n as u32,
            n_groups: n_groups as u32,
            lr_net: lr.0,
            lr_grid: lr.1,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            epsilon: cfg.epsilon,
            l2_reg: cfg.l2_reg,
        }
    }

    /// Sets the learning rates and the rest of the uniform for the update
    /// after `step` steps (seen by the work submitted from now on).
    pub fn set_step(&self, ctx: &GpuContext, cfg: &AdamConfig, step: u32) {
        let lr = ngp_core::adam::Adam { step, ..Default::default() }.learning_rates(cfg);
        let u = Self::uniform_of(self.n, self.n_groups as usize, cfg, lr);
        ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&u));
    }

    /// The update bound to its buffers, to record at every step after
    /// [`GpuAdam::set_step`].
    pub fn bind(&self, ctx: &GpuContext, b: AdamBuffers) -> Result<Bound> {
        for (w, buf) in [("params", b.params), ("m", b.m), ("v", b.v), ("grad", b.grad)] {
            if buf.size() < self.n as u64 * 4 {
                return Err(GpuError::Unsupported(format!("Adam buffer {w} too small")));
            }
        }
        let e = [(0, &self.uniform), (1, &self.groups), (2, b.params), (3, b.m), (4, b.v), (5, b.grad)];
        self.kernel.bound(ctx, &e, Launch::Threads(self.n as u64))
    }

    /// Records one update after `step` steps (binds the buffers anew: a
    /// trainer binds once with [`GpuAdam::bind`]).
    pub fn step(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        cfg: &AdamConfig,
        step: u32,
        b: AdamBuffers,
    ) -> Result<()> {
        let bound = self.bind(ctx, b)?;
        self.set_step(ctx, cfg, step);
        shaders::record(enc, [&bound]);
        Ok(())
    }
}

/// Mirror of WGSL `EmaParams` (ema.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct EmaParams {
    /// Parameters in the flat vector (one thread each).
    pub n: u32,
    /// Weight of the old EMA (`ngp_core::adam::ema_coefficients`).
    pub a: f32,
    /// Weight of the parameters after the step.
    pub b: f32,
    /// Padding to 16 bytes; always 0.
    pub _pad: u32,
}

/// The composed WGSL of the EMA kernel (common helpers + ema.wgsl).
pub fn ema_source() -> String {
    shaders::compose(&shaders::header(Storage::F32, &[]), &[shaders::COMMON, shaders::EMA])
}

/// The EMA of the weights on the device (tiny-cuda-nn's `Ema`, the rule of
/// `ngp_core::adam::ema_coefficients`): a trainer records it after each
/// Adam step when `AdamConfig::ema_decay` > 0, and evaluates with the
/// `ema` buffer.
pub struct GpuEma {
    /// Parameters it averages.
    pub n: usize,
    /// The EMA, one f32 per parameter (a copy of the parameters when made).
    pub ema: wgpu::Buffer,
    uniform: wgpu::Buffer,
    bound: Bound,
}

impl GpuEma {
    /// The kernel over `params` (`n` f32), its EMA starting as a copy of them.
    pub fn new(ctx: &GpuContext, n: usize, params: &wgpu::Buffer) -> Result<Self> {
        ctx.check_binding("parameters", n as u64 * 4)?;
        if params.size() < n as u64 * 4 {
            return Err(GpuError::Unsupported("EMA: the parameter buffer is too small".into()));
        }
        let kernel = Kernel::new(ctx, "ema", &ema_source(), 256)?;
        let ema = ctx.zeros("ema of the weights", n)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(params, 0, &ema, 0, n as u64 * 4);
        ctx.submit([enc.finish()]);
        let uniform = ctx.uniform("ema params", &EmaParams { n: n as u32, a: 0.0, b: 1.0, _pad: 0 });
        let bound =
            kernel.bound(ctx, &[("prm", &uniform), ("params", params), ("ema", &ema)], Launch::Threads(n as u64))?;
        Ok(Self { n, ema, uniform, bound })
    }

    /// Sets the coefficients of the update after Adam's step number `t`
    /// (1-based; seen by the work submitted from now on).
    pub fn set_step(&self, ctx: &GpuContext, decay: f32, t: u32) {
        let (a, b) = ngp_core::adam::ema_coefficients(decay, t);
        let u = EmaParams { n: self.n as u32, a, b, _pad: 0 };
        ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&u));
    }

    /// The update, bound once, to record after Adam.
    pub fn bound(&self) -> &Bound {
        &self.bound
    }
}
