//! The viewer's GPU path: one wgpu device shared by eframe and ngp-wgsl.
//!
//! With `--device auto|gpu` eframe creates its device the way ngp does
//! (ngp's adapter choice, every optional feature ngp's kernels use, the
//! adapter's limits); the app wraps it in a [`GpuContext`]. A NeRF then
//! trains on that device (ngp-wgsl's `GpuNerfTrainer`), the render thread
//! renders into a display image on the device (`GpuNerfModel::render_display`)
//! and the view draws it with an `egui_wgpu` paint callback ([`BlitCallback`]):
//! no pixel comes back to the CPU. Modes the device does not render
//! (occupancy, error) and image / SDF models take the CPU path, which
//! uploads into an egui texture.

use std::sync::Arc;

use eframe::egui_wgpu::{self, CallbackResources, CallbackTrait};
use eframe::wgpu;
use ngp::gpu::display::GpuBlit;
use ngp::gpu::{AdapterPolicy, GpuContext};

/// `--device`: where a NeRF trains and renders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ViewDevice {
    /// The GPU when the window's adapter is a hardware one (any adapter
    /// with NGP_REQUIRE_GPU=1, as the CLI), else the CPU.
    Auto,
    /// The GPU, software adapters (lavapipe) included.
    Gpu,
    /// The CPU path (rayon); the window still draws with wgpu.
    Cpu,
}

/// eframe's wgpu setup for `device`: for `auto` and `gpu`, ngp's adapter
/// choice (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, hardware first; software
/// adapters are allowed, since the window needs one either way) and ngp's
/// device features and limits, so the device can be shared.
pub fn wgpu_options(device: ViewDevice) -> egui_wgpu::WgpuConfiguration {
    let mut options =
        egui_wgpu::WgpuConfiguration::default().with_surface_config(egui_wgpu::SurfaceConfig::LOW_LATENCY);
    if device == ViewDevice::Cpu {
        return options;
    }
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.native_adapter_selector =
        Some(Arc::new(|adapters: &[wgpu::Adapter], surface: Option<&wgpu::Surface<'_>>| {
            let usable: Vec<wgpu::Adapter> =
                adapters.iter().filter(|a| surface.is_none_or(|s| a.is_surface_supported(s))).cloned().collect();
            ngp::gpu::pick_adapter(usable, AdapterPolicy::AllowSoftware).map_err(|e| e.to_string())
        }));
    setup.device_descriptor = Arc::new(|adapter: &wgpu::Adapter| {
        let mut d = ngp::gpu::device_descriptor(adapter);
        d.label = Some("ngp viewer (shared)");
        d
    });
    options.wgpu_setup = egui_wgpu::WgpuSetup::CreateNew(setup);
    options
}

/// The GPU path for this window, or why there is none (shown in the panel).
pub fn gpu_path(device: ViewDevice, state: Option<&egui_wgpu::RenderState>) -> Result<Option<GpuContext>, String> {
    if device == ViewDevice::Cpu {
        return Ok(None);
    }
    let Some(state) = state else {
        return match device {
            ViewDevice::Gpu => Err("--device gpu: the window has no wgpu device".into()),
            _ => Ok(None),
        };
    };
    let ctx = GpuContext::from_device(state.adapter.clone(), state.device.clone(), state.queue.clone());
    if device == ViewDevice::Auto && ctx.info.is_software && !ngp::gpu::require_gpu() {
        return Ok(None);
    }
    let blit = GpuBlit::new(&ctx, state.target_format).map_err(|e| format!("GPU display: {e}"))?;
    state.renderer.write().callback_resources.insert(BlitResources { ctx: ctx.clone(), blit, bound: None });
    Ok(Some(ctx))
}

/// What the blit callback keeps in egui_wgpu's callback resources.
struct BlitResources {
    ctx: GpuContext,
    blit: GpuBlit,
    /// The image buffer bound last and its bind group.
    bound: Option<(wgpu::Buffer, wgpu::BindGroup)>,
}

/// Draws a display image (ngp-wgsl's `GpuImage` buffer) over the callback's
/// rectangle, in egui's own render pass.
pub struct BlitCallback {
    pub image: wgpu::Buffer,
}

impl CallbackTrait for BlitCallback {
    fn prepare(
        &self,
        _device: &wgpu::Device,
        _queue: &wgpu::Queue,
        _screen: &egui_wgpu::ScreenDescriptor,
        _encoder: &mut wgpu::CommandEncoder,
        resources: &mut CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(r) = resources.get_mut::<BlitResources>()
            && r.bound.as_ref().is_none_or(|(b, _)| *b != self.image)
        {
            let group = r.blit.bind(&r.ctx, &self.image);
            r.bound = Some((self.image.clone(), group));
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: eframe::egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &CallbackResources,
    ) {
        if let Some(BlitResources { blit, bound: Some((_, group)), .. }) = resources.get::<BlitResources>() {
            blit.draw(pass, group);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_device_choice_without_a_wgpu_window() {
        // --device gpu needs the window's wgpu device; auto and cpu fall back to the CPU path.
        assert!(gpu_path(ViewDevice::Gpu, None).unwrap_err().contains("--device gpu"));
        assert!(gpu_path(ViewDevice::Auto, None).unwrap().is_none());
        assert!(gpu_path(ViewDevice::Cpu, None).unwrap().is_none());
        // Only the GPU choices replace eframe's own adapter and device setup.
        let custom = |d| matches!(wgpu_options(d).wgpu_setup, egui_wgpu::WgpuSetup::CreateNew(ref c) if c.native_adapter_selector.is_some());
        assert!(custom(ViewDevice::Gpu) && custom(ViewDevice::Auto) && !custom(ViewDevice::Cpu));
    }
}
