//! Where a NeRF command runs: the CPU trainer and renderer (ngp-core) or
//! the GPU ones (ngp-wgsl), behind one interface for `train`, `render`,
//! `eval` and `bench nerf`.

use anyhow::Result;
use ngp_core::nerf::model::{NerfConfig, NerfModel, RenderedView};
use ngp_core::nerf::occupancy::MIN_TRANSMITTANCE;
use ngp_core::nerf::scene::{Frame, Intrinsics, Scene};
use ngp_core::nerf::trainer::NerfTrainer;
use ngp_core::progress::{Budget, Progress};
use ngp_core::snapshot::Snapshot;
use ngp_wgsl::GpuContext;
use ngp_wgsl::nerf_train::{GpuNerfModel, GpuNerfTrainer, check_supported};

use crate::device::{Device, DeviceArgs};

/// The GPU a NeRF configuration runs on: `--device gpu` (an error naming
/// what the GPU path lacks), or what `auto` picks when the GPU path
/// supports the configuration.
pub fn nerf_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    if d.device == Device::Cpu {
        return Ok(None);
    }
    if let Err(e) = check_supported(cfg) {
        if d.device == Device::Gpu {
            anyhow::bail!("--device gpu: {e}; use --device cpu");
        }
        tracing::info!("--device auto: using the CPU ({e})");
        return Ok(None);
    }
    d.pick()
}

/// What a training report gets: the progress, a line of the backend's
/// batch statistics, and a way to snapshot the model.
pub type ReportFn<'a> = dyn FnMut(&Progress, &str, &mut dyn FnMut() -> Result<Snapshot>) + 'a;

/// As [`nerf_device`] for training, which runs in f32 (`--f16` is refused:
/// 16-bit storage applies to `render` and `eval` of NeRF snapshots).
pub fn training_device(d: &DeviceArgs, cfg: &NerfConfig) -> Result<Option<GpuContext>> {
    if d.f16 {
        anyhow::bail!("--f16: NeRF training runs in f32; 16-bit storage applies to render and eval of NeRF snapshots");
    }
    nerf_device(d, cfg)
}

pub enum Trainer {
    Cpu(Box<NerfTrainer>),
    Gpu(Box<GpuNerfTrainer>, Box<Scene>),
}

impl Trainer {
    pub fn new(model: NerfModel, scene: Scene, seed: u64, gpu: Option<&GpuContext>) -> Result<Self> {
        Ok(match gpu {
            None => {
                let n = model.params.len() + model.proposals.iter().map(|p| p.params.len()).sum::<usize>();
                ngp_core::mem::check_training(n)?;
                Trainer::Cpu(Box::new(NerfTrainer::new(model, scene, seed)))
            }
            Some(ctx) => {
                let t = GpuNerfTrainer::new(ctx, &model, None, &scene, seed)?;
                Trainer::Gpu(Box::new(t), Box::new(scene))
            }
        })
    }

    pub fn step(&self) -> u32 {
        match self {
            Trainer::Cpu(t) => t.model.step,
            Trainer::Gpu(t, _) => t.step,
        }
    }

    pub fn scene(&self) -> &Scene {
        match self {
            Trainer::Cpu(t) => &t.scene,
            Trainer::Gpu(_, s) => s,
        }
    }

    pub fn where_(&self) -> String {
        match self {
            Trainer::Cpu(_) => format!("the CPU with {} threads", rayon::current_num_threads()),
            Trainer::Gpu(t, _) => format!("the GPU {}", t.ctx().info.name),
        }
    }

    /// Trains until the budget runs out; `cb` gets each report, a line of
    /// the backend's batch statistics, and a way to snapshot the model.
    pub fn train(&mut self, budget: Budget, report_every: u32, cb: &mut ReportFn) -> Result<()> {
        match self {
            Trainer::Cpu(t) => {
                t.train(budget, report_every, &mut |p, st, t| {
                    let stats = format!(
                        "{} rays/step  {:.1} samples/ray  occupancy {:.1}%",
                        st.rays,
                        st.samples_used as f64 / st.rays.max(1) as f64,
                        t.model.grid.occupancy() * 100.0
                    );
                    cb(p, &stats, &mut || Ok(t.model.to_snapshot(Some(&t.adam))));
                })?;
                Ok(())
            }
            Trainer::Gpu(t, _) => {
                let mut err = None;
                // The shared loop directly, for the reported step's ray and
                // sample counts (the occupancy would need a readback).
                ngp_core::train::train(&mut **t, budget, report_every.max(10), &mut |p, st, t| {
                    let stats = format!(
                        "{} rays/step  {:.1} samples/ray",
                        st.rays,
                        st.samples_used as f64 / st.rays.max(1) as f64
                    );
                    cb(p, &stats, &mut || Ok(t.to_model()?.to_snapshot(Some(&t.to_adam()?))));
                })
                .unwrap_or_else(|e| err = Some(e));
                err.map_or(Ok(()), |e| Err(e.into()))
            }
        }
    }

    pub fn snapshot(&self) -> Result<Snapshot> {
        Ok(match self {
            Trainer::Cpu(t) => t.model.to_snapshot(Some(&t.adam)),
            Trainer::Gpu(t, _) => t.to_model()?.to_snapshot(Some(&t.to_adam()?)),
        })
    }

    pub fn config(&self) -> &NerfConfig {
        match self {
            Trainer::Cpu(t) => &t.model.config,
            Trainer::Gpu(t, _) => &t.gpu.model.config,
        }
    }

    /// Field evaluations per training ray so far (density-only passes included).
    pub fn evals_per_ray(&mut self) -> Result<f64> {
        Ok(match self {
            Trainer::Cpu(t) => t.total_field_evals as f64 / t.total_rays.max(1) as f64,
            Trainer::Gpu(t, _) => {
                let s = t.read_stats()?;
                s.samples_marched as f64 / s.rays.max(1) as f64
            }
        })
    }

    /// Samples composited and back-propagated so far (waits for the GPU).
    pub fn samples_used(&mut self) -> Result<u64> {
        Ok(match self {
            Trainer::Cpu(t) => t.total_samples_used,
            Trainer::Gpu(t, _) => t.read_stats()?.samples_used,
        })
    }

    /// The GPU's work per training step, over `steps` more steps (`None`
    /// on the CPU): see [`crate::bench::PerStep`].
    pub fn per_step(&mut self, steps: u32) -> Result<Option<crate::bench::PerStep>> {
        Ok(match self {
            Trainer::Cpu(_) => None,
            Trainer::Gpu(t, _) => {
                let ctx = t.ctx().clone();
                Some(crate::bench::PerStep::measure(&ctx, steps, || t.step())?)
            }
        })
    }

    /// Renders a view at evaluation quality.
    pub fn render(&mut self, f: &Frame, k: &Intrinsics, bg: [f32; 3]) -> Result<RenderedView> {
        Ok(match self {
            Trainer::Cpu(t) => t.model.render_view(f, k, bg),
            Trainer::Gpu(t, _) => t.render_view(f, k, bg, MIN_TRANSMITTANCE)?,
        })
    }

    pub fn eval_background(&self) -> [f32; 3] {
        let has_alpha = match self {
            Trainer::Cpu(t) => t.model.frame.has_alpha,
            Trainer::Gpu(t, _) => t.gpu.model.frame.has_alpha,
        };
        if has_alpha { [1.0; 3] } else { [0.0; 3] }
    }
}

/// A renderer of a loaded NeRF model.
pub enum Renderer<'a> {
    Cpu(&'a NerfModel),
    Gpu(Box<GpuNerfModel>),
}

impl<'a> Renderer<'a> {
    /// On the GPU when `d` picks one and the GPU path supports the model.
    pub fn new(model: &'a NerfModel, d: &DeviceArgs) -> Result<Self> {
        Ok(match nerf_device(d, &model.config)? {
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
