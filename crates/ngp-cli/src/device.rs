//! `--device auto|gpu|cpu`: where a command runs, and the GPU versions of
//! the image commands (render of image snapshots, bench field). The NeRF commands choose their backend in nerf_backend.rs;
//! commands without a GPU path make `--device gpu` an error and run `auto`
//! on the CPU.

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use ngp::core::image_io::{LinearImage, linear_to_srgb, psnr};
use ngp::core::image_trainer::ImageModel;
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

/// `ngp render` of an image snapshot on the GPU.
pub fn render_image(ctx: &GpuContext, d: &DeviceArgs, model: &ImageModel, w: u32, h: u32) -> Result<LinearImage> {
    Ok(ngp::gpu::image::render_model(ctx, model, w, h, d.storage(ctx)?)?)
}

/// `ngp bench field --device gpu`: the standard NeRF field on the GPU, and
/// the CPU's measurement of the same field in the same run for the ratio.
pub fn bench_field(
    ctx: &GpuContext,
    a: &crate::bench::FieldArgs,
    grids: &[(String, ngp::core::config::HashGridConfig)],
) -> Result<()> {
    let storage = a.device.storage(ctx)?;
    println!("standard NeRF field: grid L=16 F=2 T=2^19 N_min=16 N_max=2048, density 32->64->16, colour 31->64->64->3");
    println!(
        "GPU {} (forward storage {storage:?}) vs CPU ({} threads), {} s per measurement, median of {} trials",
        ctx.info.name,
        rayon::current_num_threads(),
        a.seconds,
        a.trials
    );
    println!(
        "{:>8} | {:>8} | {:>16} | {:>16} | {:>16} | {:>16} | {:>11}",
        "encoding", "batch", "GPU train/s", "GPU infer/s", "CPU train/s", "CPU infer/s", "GPU/CPU t,i"
    );
    let med = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let mut rows = Vec::new();
    for &b in &a.batch {
        for (name, grid) in grids {
            let (mut gt, mut gi, mut ct, mut ci) = (vec![], vec![], vec![], vec![]);
            for _ in 0..a.trials.max(1) {
                let g = ngp::gpu::bench::bench_nerf_field_gpu(ctx, grid, b, a.seconds, storage)?;
                let c = ngp::core::bench::bench_nerf_field(grid, b, a.seconds);
                gt.push(g.train_samples_per_sec);
                gi.push(g.inference_samples_per_sec);
                ct.push(c.train_samples_per_sec);
                ci.push(c.inference_samples_per_sec);
            }
            let (gt, gi, ct, ci) = (med(gt), med(gi), med(ct), med(ci));
            println!(
                "{name:>8} | {b:>8} | {gt:>16.0} | {gi:>16.0} | {ct:>16.0} | {ci:>16.0} | {:>5.2},{:>5.2}",
                gt / ct,
                gi / ci
            );
            rows.push(serde_json::json!({"encoding": name, "batch": b, "adapter": ctx.info.name,
                "storage": format!("{storage:?}"),
                "gpu_train_samples_per_sec": gt, "gpu_inference_samples_per_sec": gi,
                "cpu_train_samples_per_sec": ct, "cpu_inference_samples_per_sec": ci,
                "train_samples_per_sec": gt, "inference_samples_per_sec": gi,
                "cpu_threads": rayon::current_num_threads()}));
        }
    }
    crate::bench::write_json(a.json.clone(), &rows)
}
