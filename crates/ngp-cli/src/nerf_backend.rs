//! Where a NeRF command runs: `--device` turned into the library's
//! [`ngp::Device`], whose `for_nerf` makes the choice (the GPU path's
//! refusals and `auto`'s fallback) and whose training defaults and
//! renderer are the library's ([`ngp::backend`]); this file only adds the
//! flags' names to the messages and prints the adapter in use.

use anyhow::{Result, bail};
use ngp::backend::nerf_training_defaults;
use ngp::core::nerf::model::{NerfConfig, NerfModel};
use ngp::gpu::GpuContext;
use ngp::gpu::shaders::Storage;
use ngp::{Backend, NerfRenderer};

use crate::device::DeviceArgs;

/// Where a NeRF of `cfg` runs for `d` (the adapter printed); `--device gpu`
/// is an error naming what the GPU path lacks.
pub fn nerf_backend(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Backend> {
    let b = d.choice().for_nerf(cfg).map_err(|e| anyhow::anyhow!("--device {}: {e}", d.name()))?;
    if let Backend::Gpu(ctx) = &b {
        println!("GPU: {}", ctx.describe());
    }
    Ok(b)
}

/// As [`nerf_backend`], the GPU's device or none (the CPU).
pub fn nerf_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    Ok(match nerf_backend(d, cfg)? {
        Backend::Gpu(ctx) => Some(ctx),
        Backend::Cpu => None,
    })
}

/// Where a fresh NeRF trains, with the backend's defaults applied to `cfg`
/// (the GPU's samples per step unless `batch_chosen`); training runs in
/// f32 (`--f16` is refused: 16-bit storage applies to `render` and `eval`).
pub fn training_backend(d: &DeviceArgs, cfg: &mut NerfConfig, batch_chosen: bool) -> Result<Backend> {
    if d.f16 {
        bail!("--f16: NeRF training runs in f32; 16-bit storage applies to render and eval of NeRF snapshots");
    }
    let b = nerf_backend(d, cfg)?;
    nerf_training_defaults(&b, cfg, batch_chosen);
    Ok(b)
}

/// A renderer of `model` where `d` says (`--f16`: 16-bit forward passes on the GPU).
pub fn renderer<'a>(model: &'a NerfModel, d: &DeviceArgs) -> Result<NerfRenderer<'a>> {
    let backend = nerf_backend(d, &model.config)?;
    if !d.f16 {
        return Ok(NerfRenderer::new(model, &backend, Storage::F32)?);
    }
    NerfRenderer::new(model, &backend, Storage::F16).map_err(|e| anyhow::anyhow!("--f16: {e}"))
}
