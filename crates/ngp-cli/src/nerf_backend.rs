//! Where a NeRF command runs: the device choice (`--device`, with `auto`
//! falling back to the CPU for what the GPU path lacks), and the renderer
//! of a loaded model on the CPU (ngp-core) or the GPU (ngp-wgsl) for
//! `render` and `eval`. Training goes through the library's handle,
//! `ngp::Trainer`.

use anyhow::Result;
use ngp_core::nerf::model::{NerfConfig, NerfModel, RenderedView};
use ngp_core::nerf::scene::{Frame, Intrinsics};
use ngp_wgsl::GpuContext;
use ngp_wgsl::nerf_train::{GpuNerfModel, check_supported};

use crate::device::{Device, DeviceArgs};

/// The GPU a NeRF configuration runs on: `--device gpu` (an error naming
/// what the GPU path lacks), or what `auto` picks when the GPU path
/// supports the configuration.
pub fn nerf_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    device_for(d, check_supported(cfg))
}

/// As [`nerf_device`] for rendering a model (`render`, `eval`, the view
/// benchmark): the GPU renders every configuration it trains.
pub fn render_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    device_for(d, check_supported(cfg))
}

/// The GPU `d` picks when the GPU path can do the work (`ok`), else the
/// CPU with `auto` or an error with `gpu`.
fn device_for(d: &DeviceArgs, ok: ngp_wgsl::Result<()>) -> Result<Option<GpuContext>> {
    if d.device == Device::Cpu {
        return Ok(None);
    }
    if let Err(e) = ok {
        if d.device == Device::Gpu {
            anyhow::bail!("--device gpu: {e}; use --device cpu");
        }
        tracing::info!("--device auto: using the CPU ({e})");
        return Ok(None);
    }
    d.pick()
}

/// As [`nerf_device`] for training, which runs in f32 (`--f16` is refused:
/// 16-bit storage applies to `render` and `eval` of NeRF snapshots).
pub fn training_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    if d.f16 {
        anyhow::bail!("--f16: NeRF training runs in f32; 16-bit storage applies to render and eval of NeRF snapshots");
    }
    nerf_device(d, cfg)
}

/// A renderer of a loaded NeRF model.
pub enum Renderer<'a> {
    Cpu(&'a NerfModel),
    Gpu(Box<GpuNerfModel>),
}

impl<'a> Renderer<'a> {
    /// On the GPU when `d` picks one and the GPU path supports the model.
    pub fn new(model: &'a NerfModel, d: &DeviceArgs) -> Result<Self> {
        Ok(match render_device(d, &model.config)? {
            None => {
                if d.f16 {
                    anyhow::bail!("--f16 needs the GPU path (16-bit storage is a GPU option)");
                }
                Renderer::Cpu(model)
            }
            Some(ctx) => {
                let mut g = GpuNerfModel::new(&ctx, model)?;
                g.set_render_storage(d.storage(&ctx)?)?;
                Renderer::Gpu(Box::new(g))
            }
        })
    }

    pub fn render(&mut self, f: &Frame, k: &Intrinsics, bg: [f32; 3], min_t: f32) -> Result<RenderedView> {
        Ok(match self {
            Renderer::Cpu(m) => m.render_view_with(f, k, bg, min_t),
            Renderer::Gpu(g) => g.render_view(f, k, bg, min_t)?,
        })
    }
}
