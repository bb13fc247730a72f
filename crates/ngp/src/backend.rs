//! Where a model runs, decided once for every front end: the device choice
//! they offer (`auto`, `gpu`, `cpu`), the GPU path's refusals (one message
//! naming what it lacks), its default batch for NeRF training, and
//! renderers of a loaded image, SDF or NeRF on either backend.

use ngp_core::image_io::LinearImage;
use ngp_core::image_trainer::ImageModel;
use ngp_core::nerf::model::{NerfConfig, NerfModel, RenderedView};
use ngp_core::nerf::scene::{Frame, Intrinsics};
use ngp_core::sdf::SdfModel;
use ngp_core::sdf::render::{Camera, SdfView};
use ngp_wgsl::export::GpuSdfField;
use ngp_wgsl::nerf_train::{GpuNerfModel, check_supported, default_target_samples};
use ngp_wgsl::shaders::Storage;
use ngp_wgsl::{AdapterPolicy, GpuContext};

use crate::trainer::{Backend, Error, Result};

/// Where a command asks to run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Device {
    /// A hardware GPU if there is one (any adapter with NGP_REQUIRE_GPU=1), else the CPU.
    #[default]
    Auto,
    /// The best GPU adapter, software ones (lavapipe) included; an error without one.
    Gpu,
    /// The CPU path.
    Cpu,
}

impl Device {
    /// The GPU this choice runs on (`None`: the CPU). `Auto` without a
    /// usable adapter is the CPU, not an error.
    pub fn pick(self) -> Result<Option<GpuContext>> {
        match self {
            Device::Cpu => Ok(None),
            Device::Gpu => Ok(Some(GpuContext::new(AdapterPolicy::AllowSoftware)?)),
            Device::Auto => match GpuContext::new(AdapterPolicy::from_env()) {
                Ok(c) => Ok(Some(c)),
                Err(e) => {
                    tracing::info!("device auto: using the CPU ({e})");
                    Ok(None)
                }
            },
        }
    }

    /// Where a NeRF of `cfg` runs (training, rendering, evaluation and
    /// export alike): `Gpu` refuses what the GPU path lacks, `Auto` takes
    /// the CPU for it; no adapter is opened when the GPU path cannot run it.
    pub fn for_nerf(self, cfg: &NerfConfig) -> Result<Backend> {
        if self == Device::Cpu {
            return Ok(Backend::Cpu);
        }
        if let Err(e) = check_supported(cfg) {
            if self == Device::Gpu {
                return Err(Error::Unsupported(format!("the GPU path cannot run this NeRF: {e}; use the CPU")));
            }
            tracing::info!("device auto: using the CPU ({e})");
            return Ok(Backend::Cpu);
        }
        Ok(self.pick()?.into())
    }
}

/// Where a NeRF of `cfg` runs given the device a window already holds
/// (the viewer's): on it when the GPU path runs `cfg`, else the CPU.
pub fn nerf_on(gpu: Option<&GpuContext>, cfg: &NerfConfig) -> Backend {
    gpu.filter(|_| check_supported(cfg).is_ok()).cloned().into()
}

/// A fresh NeRF training configuration made ready for `backend`: on the
/// GPU, the adapter's default samples per step unless the user chose the
/// batch (`batch_chosen`: a `--batch` or a preset).
pub fn nerf_training_defaults(backend: &Backend, cfg: &mut NerfConfig, batch_chosen: bool) {
    if let Backend::Gpu(ctx) = backend
        && !batch_chosen
        && let Some(b) = default_target_samples(ctx)
    {
        cfg.target_samples = b;
    }
}

/// A renderer of a loaded NeRF model on either backend.
pub enum NerfRenderer<'a> {
    /// The CPU renderer of the model.
    Cpu(&'a NerfModel),
    /// A copy of the model on the device.
    Gpu(Box<GpuNerfModel>),
}

/// Refuses 16-bit storage on the CPU path (a GPU option).
fn cpu_storage(storage: Storage) -> Result<()> {
    if storage == Storage::F16 {
        return Err(Error::Unsupported("16-bit storage is a GPU option; use the GPU path or f32".into()));
    }
    Ok(())
}

/// Renders an image model's field at the pixel centres of a `width x
/// height` grid (linear RGB) on `backend`: the CPU's field, or the GPU's
/// kernels with `storage` (`Storage::F16` needs the GPU path and SHADER_F16).
pub fn render_image(
    model: &ImageModel,
    width: u32,
    height: u32,
    backend: &Backend,
    storage: Storage,
) -> Result<LinearImage> {
    match backend {
        Backend::Cpu => {
            cpu_storage(storage)?;
            Ok(model.render(width, height))
        }
        Backend::Gpu(ctx) => Ok(ngp_wgsl::image::render_model(ctx, model, width, height, storage)?),
    }
}

/// A renderer of a loaded SDF on either backend: the one sphere tracer
/// (`sdf::render`) over the CPU's field or the device's distances.
pub enum SdfRenderer<'a> {
    /// The CPU's field.
    Cpu(&'a SdfModel),
    /// The model, and a copy of its field on the device.
    Gpu(&'a SdfModel, Box<GpuSdfField>),
}

impl<'a> SdfRenderer<'a> {
    /// Renders `model` on `backend` (its parameters uploaded once).
    pub fn new(model: &'a SdfModel, backend: &Backend) -> Result<Self> {
        Ok(match backend {
            Backend::Cpu => SdfRenderer::Cpu(model),
            Backend::Gpu(ctx) => SdfRenderer::Gpu(model, Box::new(GpuSdfField::new(ctx, model)?)),
        })
    }

    /// The model's distances on its backend (for mesh export and scores:
    /// `SdfModel::extract_mesh_on`, `sdf::eval::IouProbe::measure`).
    pub fn field(&self) -> &dyn ngp_core::sdf::DistanceField {
        match self {
            SdfRenderer::Cpu(m) => *m,
            SdfRenderer::Gpu(_, f) => f.as_ref(),
        }
    }

    /// A shaded view, its normals and depth, from `cam` at `width x height`.
    pub fn render(&self, cam: &Camera, width: u32, height: u32) -> Result<SdfView> {
        Ok(match self {
            SdfRenderer::Cpu(m) => ngp_core::sdf::render::render(m, cam, width, height),
            SdfRenderer::Gpu(m, f) => ngp_core::sdf::render::render_on(f.as_ref(), &m.region, cam, width, height)?,
        })
    }
}

impl<'a> NerfRenderer<'a> {
    /// Renders `model` on `backend`, the forward passes in `storage` on the
    /// GPU (`Storage::F16` needs the GPU path and SHADER_F16).
    pub fn new(model: &'a NerfModel, backend: &Backend, storage: Storage) -> Result<Self> {
        Ok(match backend {
            Backend::Cpu => {
                cpu_storage(storage)?;
                NerfRenderer::Cpu(model)
            }
            Backend::Gpu(ctx) => {
                if storage == Storage::F16 && !ctx.features.f16 {
                    return Err(Error::Unsupported(format!(
                        "16-bit storage: the adapter {} does not offer SHADER_F16",
                        ctx.info.name
                    )));
                }
                let mut g = GpuNerfModel::new(ctx, model)?;
                g.set_render_storage(storage)?;
                NerfRenderer::Gpu(Box::new(g))
            }
        })
    }

    /// Whether it renders on the GPU.
    pub fn on_gpu(&self) -> bool {
        matches!(self, NerfRenderer::Gpu(_))
    }

    /// A view at the intrinsics' resolution, rays stopping at transmittance `min_t`.
    pub fn render(&mut self, f: &Frame, k: &Intrinsics, bg: [f32; 3], min_t: f32) -> Result<RenderedView> {
        Ok(match self {
            NerfRenderer::Cpu(m) => m.render_view_with(f, k, bg, min_t),
            NerfRenderer::Gpu(g) => g.render_view(f, k, bg, min_t)?,
        })
    }
}
