//! `--device auto|gpu|cpu`: where a command runs (image renders:
//! `ngp::backend::render_image`; `ngp bench field --device gpu` is in bench.rs). The NeRF commands choose their backend in nerf_backend.rs;
//! commands without a GPU path make `--device gpu` an error and run `auto`
//! on the CPU.

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use ngp::core::image_io::{LinearImage, linear_to_srgb, psnr};
use ngp::gpu::GpuContext;
use ngp::gpu::shaders::Storage;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Device {
    /// A hardware GPU if there is one (any adapter with NGP_REQUIRE_GPU=1), else the CPU.
    #[default]
    Auto,
    /// The best GPU adapter, software ones (lavapipe) included; an error without one.
    Gpu,
    /// The CPU path.
    Cpu,
}

#[derive(Args, Clone, Debug, Default)]
pub struct DeviceArgs {
    /// Where to run: auto (a hardware GPU, else the CPU), gpu (any adapter,
    /// software included) or cpu. WGPU_BACKEND and WGPU_ADAPTER_NAME choose
    /// among the adapters.
    #[arg(long, value_enum, default_value_t)]
    pub device: Device,
    /// GPU: 16-bit storage of hash features and weights in forward passes
    /// (rendering, inference) where the adapter has SHADER_F16.
    #[arg(long)]
    pub f16: bool,
}

impl DeviceArgs {
    /// The library's device choice.
    pub fn choice(&self) -> ngp::Device {
        match self.device {
            Device::Auto => ngp::Device::Auto,
            Device::Gpu => ngp::Device::Gpu,
            Device::Cpu => ngp::Device::Cpu,
        }
    }

    /// The flag's value as typed.
    pub fn name(&self) -> &'static str {
        match self.device {
            Device::Auto => "auto",
            Device::Gpu => "gpu",
            Device::Cpu => "cpu",
        }
    }

    /// The GPU to run on, or `None` for the CPU path; names the adapter in use.
    pub fn pick(&self) -> Result<Option<GpuContext>> {
        let ctx = self.choice().pick()?;
        if let Some(c) = &ctx {
            println!("GPU: {}", c.describe());
        }
        Ok(ctx)
    }

    /// For commands without a GPU path yet: `--device gpu` is an error.
    pub fn cpu_only(&self, what: &str) -> Result<()> {
        if self.device == Device::Gpu {
            bail!("{what} does not run on the GPU yet; use --device cpu (or auto)");
        }
        Ok(())
    }

    /// The forward passes' storage on `ctx`.
    pub fn storage(&self, ctx: &GpuContext) -> Result<Storage> {
        if !self.f16 {
            return Ok(Storage::F32);
        }
        if !ctx.features.f16 {
            bail!("--f16: the adapter {} does not offer SHADER_F16", ctx.info.name);
        }
        Ok(Storage::F16)
    }
}

/// PSNR of a render against the target: (linear, sRGB).
pub fn psnr_both(img: &LinearImage, target: &LinearImage) -> (f64, f64) {
    let srgb = |v: &[f32]| v.iter().map(|&c| linear_to_srgb(c)).collect::<Vec<f32>>();
    (psnr(&img.data, &target.data), psnr(&srgb(&img.data), &srgb(&target.data)))
}
