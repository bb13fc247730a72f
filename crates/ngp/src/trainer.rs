//! One trainer handle over the primitives and the backends.

use ngp_core::config::{ImageConfig, SdfConfig};
use ngp_core::image_io::LinearImage;
use ngp_core::image_trainer::ImageTrainer;
use ngp_core::mesh::Mesh;
use ngp_core::nerf::health::BoundCheck;
use ngp_core::nerf::model::{NerfConfig, NerfModel, RenderedView};
use ngp_core::nerf::occupancy::MIN_TRANSMITTANCE;
use ngp_core::nerf::scene::{Frame, Intrinsics, Scene};
use ngp_core::nerf::step::{MarchCounters, field_evals};
use ngp_core::nerf::trainer::NerfTrainer;
use ngp_core::progress::{Budget, Progress};
use ngp_core::sdf::{MeshTruth, SdfModel, SdfTrainer};
use ngp_core::snapshot::Snapshot;
use ngp_wgsl::GpuContext;

use crate::evaluate::{Evaluation, Evaluations, Evaluee, NerfEvalViews, evaluate};
use crate::report::{BatchStats, Event, ReportFn, Snapshots, StopReason};
use ngp_wgsl::image::GpuImageTrainer;
use ngp_wgsl::nerf_train::GpuNerfTrainer;
use ngp_wgsl::sdf::GpuSdfTrainer;
use ngp_wgsl::shaders::Storage;

/// Where a trainer runs.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // made once per trainer and passed by reference
pub enum Backend {
    /// The CPU path (rayon threads).
    Cpu,
    /// The GPU path on this device.
    Gpu(GpuContext),
}

impl From<Option<GpuContext>> for Backend {
    /// The GPU when there is a device, else the CPU.
    fn from(gpu: Option<GpuContext>) -> Self {
        gpu.map_or(Backend::Cpu, Backend::Gpu)
    }
}

/// Why training could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file, configuration or model error of the CPU path.
    #[error(transparent)]
    Core(#[from] ngp_core::NgpError),
    /// A device error, or a feature the GPU path lacks.
    #[error(transparent)]
    Gpu(#[from] ngp_wgsl::GpuError),
    /// The loss stopped being finite.
    #[error(transparent)]
    Diverged(#[from] ngp_core::train::Diverged),
    /// An operation the trainer's primitive does not have.
    #[error("{0}")]
    Unsupported(String),
}

/// What a trainer learns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Primitive {
    /// An image (2D coordinates to RGB).
    Image,
    /// A signed distance field of a mesh.
    Sdf,
    /// A neural radiance field of a scene.
    Nerf,
}

/// `Result` of the trainer handle.
pub type Result<T> = std::result::Result<T, Error>;

enum Inner {
    ImageCpu(Box<ImageTrainer>),
    ImageGpu(Box<GpuImageTrainer>),
    SdfCpu(Box<SdfTrainer>),
    SdfGpu(Box<GpuSdfTrainer>),
    NerfCpu(Box<NerfTrainer>),
    NerfGpu(Box<GpuNerfTrainer>, Box<Scene>),
}

/// Steps between reports on the GPU at least: a report reads the step's
/// loss sums back (a staging buffer and a submission), which one step in
/// ten keeps off the per-step path.
pub const GPU_MIN_REPORT_EVERY: u32 = 10;

/// A trainer of one primitive on one backend.
pub struct Trainer {
    inner: Inner,
    /// A NeRF's bounds check over its training PSNR (its warning an event).
    health: Option<BoundCheck>,
    /// Snapshots written during training, when set.
    snapshots: Option<Snapshots>,
    /// Evaluations during training, when set.
    evaluations: Option<Evaluations>,
}

impl Trainer {
    /// Fits `target` (linear RGB) with `config`; on the GPU the forward
    /// passes of renders use `storage` (16-bit needs SHADER_F16).
    pub fn image(
        config: ImageConfig,
        target: &LinearImage,
        seed: u64,
        backend: &Backend,
        storage: Storage,
    ) -> Result<Self> {
        let inner = match backend {
            Backend::Cpu => Inner::ImageCpu(Box::new(ImageTrainer::new(config, target.clone(), seed)?)),
            Backend::Gpu(ctx) => Inner::ImageGpu(Box::new(GpuImageTrainer::new(ctx, config, target, seed, storage)?)),
        };
        Ok(Self { inner, health: None, snapshots: None, evaluations: None })
    }

    /// Learns the signed distance field of `mesh` (on either backend, the
    /// Eikonal term included).
    pub fn sdf(config: SdfConfig, mesh: &Mesh, seed: u64, backend: &Backend) -> Result<Self> {
        let inner = match backend {
            Backend::Cpu => Inner::SdfCpu(Box::new(SdfTrainer::new(config, mesh, seed)?)),
            Backend::Gpu(ctx) => Inner::SdfGpu(Box::new(GpuSdfTrainer::new(ctx, config, mesh, seed)?)),
        };
        Ok(Self { inner, health: None, snapshots: None, evaluations: None })
    }

    /// Trains `model` (fresh or from a snapshot) on `scene`'s training
    /// views (the GPU refuses what `ngp_wgsl::nerf_train::check_supported` names).
    pub fn nerf(model: NerfModel, scene: Scene, seed: u64, backend: &Backend) -> Result<Self> {
        let health = Some(BoundCheck::new(scene.aabb_scale));
        let inner = match backend {
            Backend::Cpu => Inner::NerfCpu(Box::new(NerfTrainer::new(model, scene, seed)?)),
            Backend::Gpu(ctx) => {
                let t = GpuNerfTrainer::new(ctx, &model, None, &scene, seed)?;
                Inner::NerfGpu(Box::new(t), Box::new(scene))
            }
        };
        Ok(Self { inner, health, snapshots: None, evaluations: None })
    }

    /// Where it runs, for messages ("the CPU with 2 threads", "the GPU NAME").
    pub fn where_(&self) -> String {
        match self.gpu() {
            None => format!("the CPU with {} threads", rayon::current_num_threads()),
            Some(ctx) => format!("the GPU {}", ctx.info.name),
        }
    }

    /// The device of a GPU trainer.
    pub fn gpu(&self) -> Option<&GpuContext> {
        match &self.inner {
            Inner::ImageGpu(t) => Some(&t.ctx),
            Inner::SdfGpu(t) => Some(&t.ctx),
            Inner::NerfGpu(t, _) => Some(t.ctx()),
            _ => None,
        }
    }

    /// Steps taken so far (a snapshot's steps included).
    pub fn steps_taken(&self) -> u32 {
        match &self.inner {
            Inner::ImageCpu(t) => t.model.step,
            Inner::ImageGpu(t) => t.step,
            Inner::SdfCpu(t) => t.model.step,
            Inner::SdfGpu(t) => t.model.step,
            Inner::NerfCpu(t) => t.model.step,
            Inner::NerfGpu(t, _) => t.step,
        }
    }

    /// One training step (on the GPU: recorded and submitted, not waited for).
    pub fn step(&mut self) -> Result<()> {
        match &mut self.inner {
            Inner::ImageCpu(t) => drop(t.step()),
            Inner::ImageGpu(t) => t.step()?,
            Inner::SdfCpu(t) => drop(t.step()),
            Inner::SdfGpu(t) => t.step()?,
            Inner::NerfCpu(t) => drop(t.step()),
            Inner::NerfGpu(t, _) => t.step()?,
        }
        Ok(())
    }

    /// Trains until `budget` runs out through the shared loop
    /// (`ngp_core::train::train`), reporting every `report_every` steps and
    /// at the end; `cb` may snapshot the model at a report (on the GPU this
    /// reads the parameters back; as reports there arrive a few steps after
    /// their step, the snapshot may hold a later step). Time in `cb` is not counted. The
    /// reports come every [`Trainer::report_every`] steps.
    pub fn train(&mut self, budget: Budget, report_every: u32, cb: &mut ReportFn) -> Result<()> {
        let report_every = self.report_every(report_every);
        let stop = budget.stop;
        let Self { inner, health, snapshots, evaluations } = self;
        let mut eval_failed = None;
        // A reported step, the evaluation and snapshot due at it, then the warnings it raises.
        let mut step = |p: &Progress, b: &BatchStats, snap: &mut SnapshotFn, eval: &mut EvalFn| {
            cb(Event::Step(p, b), snap);
            if let Some(ev) = evaluations.as_mut()
                && eval_failed.is_none()
                && ev.due(p.step)
            {
                match eval(ev.nerf.as_ref()) {
                    Ok(e) => cb(Event::Evaluated(&e), snap),
                    Err(e) => eval_failed = Some(e),
                }
            }
            if let Some(s) = snapshots.as_mut()
                && s.save_due(p, snap)
            {
                cb(Event::SnapshotWritten { step: p.step, path: &s.path }, snap);
            }
            if let Some(w) = health.as_mut().and_then(|h| h.observe(p.step, p.psnr)) {
                cb(Event::Warning(&w), snap);
            }
        };
        let none = BatchStats::default();
        match inner {
            Inner::ImageCpu(t) => t.train(budget, report_every, &mut |p, t| {
                let snap = &mut || Ok(t.eval_model().to_snapshot(Some(&t.adam)));
                step(p, &none, snap, &mut |v| evaluate(Evaluee::ImageCpu(t), p.step, v))
            })?,
            Inner::ImageGpu(t) => t.train(budget, report_every, &mut |p, t| {
                let eval = &mut |v: Option<&NerfEvalViews>| evaluate(Evaluee::ImageGpu(t), p.step, v);
                step(p, &none, &mut || gpu_image_snapshot(t), eval)
            })?,
            Inner::SdfCpu(t) => t.train(budget, report_every, &mut |p, t| {
                let snap = &mut || Ok(t.eval_model().to_snapshot(Some(&t.adam)));
                step(p, &none, snap, &mut |v| evaluate(Evaluee::SdfCpu(t), p.step, v))
            })?,
            Inner::SdfGpu(t) => t.train(budget, report_every, &mut |p, t| {
                let eval = &mut |v: Option<&NerfEvalViews>| evaluate(Evaluee::SdfGpu(t), p.step, v);
                step(p, &none, &mut || gpu_sdf_snapshot(t), eval)
            })?,
            Inner::NerfCpu(t) => t.train(budget, report_every, &mut |p, st, t| {
                let stats = BatchStats::of_nerf(st, &t.model.config.sampler);
                let snap = &mut || Ok(t.eval_model().to_snapshot(Some(&t.adam)));
                step(p, &stats, snap, &mut |v| evaluate(Evaluee::NerfCpu(t), p.step, v));
            })?,
            Inner::NerfGpu(t, _) => t.train(budget, report_every, &mut |p, st, t| {
                let stats = BatchStats::of_nerf(st, &t.gpu.model.config.sampler);
                // The snapshot and the evaluation each borrow the trainer in turn.
                let t = std::cell::RefCell::new(t);
                let snap = &mut || gpu_nerf_snapshot(&t.borrow());
                step(p, &stats, snap, &mut |v| evaluate(Evaluee::NerfGpu(&mut t.borrow_mut()), p.step, v))
            })?,
        }
        if let Some(e) = eval_failed {
            return Err(e);
        }
        if let Some(e) = self.snapshots.as_mut().and_then(|s| s.failed.take()) {
            return Err(e);
        }
        let interrupted = stop.is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst));
        let reason = if interrupted { StopReason::Interrupted } else { StopReason::BudgetSpent };
        cb(Event::Stopped(reason), &mut || self.snapshot());
        Ok(())
    }

    /// Evaluations during [`Trainer::train`]: at the first reported step at
    /// or past each multiple of `every` (0: none), each an [`Event::Evaluated`]
    /// after the step's [`Event::Step`] (not counted as training time);
    /// a NeRF needs `nerf`, its held-out views. The first failure stops
    /// them and is `train`'s error once the run ends.
    pub fn set_evaluations(&mut self, every: u32, nerf: Option<NerfEvalViews>) -> Result<()> {
        if every > 0 && self.primitive() == Primitive::Nerf && nerf.as_ref().is_none_or(|v| v.scene.frames.is_empty()) {
            return Err(Error::Unsupported("a NeRF's evaluations need held-out views (a test split)".into()));
        }
        self.evaluations = (every > 0).then(|| Evaluations::new(every, nerf));
        Ok(())
    }

    /// Evaluates the model now, as [`Trainer::set_evaluations`]'s do (a
    /// NeRF with its views given there, else an error).
    pub fn evaluate(&mut self) -> Result<Evaluation> {
        let step = self.steps_taken();
        let views = self.evaluations.as_ref().and_then(|e| e.nerf.as_ref());
        let e = match &mut self.inner {
            Inner::ImageCpu(t) => Evaluee::ImageCpu(t),
            Inner::ImageGpu(t) => Evaluee::ImageGpu(t),
            Inner::SdfCpu(t) => Evaluee::SdfCpu(t),
            Inner::SdfGpu(t) => Evaluee::SdfGpu(t),
            Inner::NerfCpu(t) => Evaluee::NerfCpu(t),
            Inner::NerfGpu(t, _) => Evaluee::NerfGpu(t),
        };
        evaluate(e, step, views)
    }

    /// Snapshots during [`Trainer::train`]: every `every` reported steps
    /// (0: none) to `path`, atomically, with their training seconds, each
    /// an [`Event::SnapshotWritten`]; the first failure stops them and is
    /// `train`'s error once the run ends (the final snapshot is the
    /// caller's, after it).
    pub fn set_snapshots(&mut self, every: u32, path: &std::path::Path) {
        self.snapshots = (every > 0).then(|| Snapshots { every, path: path.to_path_buf(), failed: None });
    }

    /// The steps between the reports of [`Trainer::train`] asked to report
    /// every `asked` steps: at least [`GPU_MIN_REPORT_EVERY`] on the GPU.
    pub fn report_every(&self, asked: u32) -> u32 {
        if self.gpu().is_some() { asked.max(GPU_MIN_REPORT_EVERY) } else { asked }
    }

    /// The model and its optimiser state as a snapshot (either backend's
    /// snapshot loads on the other). With an EMA of the weights
    /// (`AdamConfig::ema_decay` > 0) the snapshot holds the EMA'd weights, as
    /// instant-ngp's (tiny-cuda-nn saves its inference weights): what
    /// render and eval load, and what a resumed run trains on from.
    pub fn snapshot(&self) -> Result<Snapshot> {
        Ok(match &self.inner {
            Inner::ImageCpu(t) => t.eval_model().to_snapshot(Some(&t.adam)),
            Inner::ImageGpu(t) => gpu_image_snapshot(t)?,
            Inner::SdfCpu(t) => t.eval_model().to_snapshot(Some(&t.adam)),
            Inner::SdfGpu(t) => gpu_sdf_snapshot(t)?,
            Inner::NerfCpu(t) => t.eval_model().to_snapshot(Some(&t.adam)),
            Inner::NerfGpu(t, _) => gpu_nerf_snapshot(t)?,
        })
    }

    /// Each kernel's GPU time per step over `steps` more steps, timed by
    /// timestamp queries (`GpuContext::profile_kernels`); `None` on the CPU
    /// or an adapter without them.
    pub fn per_kernel(&mut self, steps: u32) -> Result<Option<ngp_wgsl::profile::KernelTimes>> {
        let Some(ctx) = self.gpu().cloned() else { return Ok(None) };
        ctx.profile_kernels(steps, || self.step())
    }

    /// What `steps` more steps ask of the GPU per step, counted by the
    /// context (`ngp_wgsl::per_step_counts`); `None` on the CPU.
    pub fn per_step(&mut self, steps: u32) -> Result<Option<ngp_wgsl::context::PerStepCounts>> {
        let Some(ctx) = self.gpu().cloned() else { return Ok(None) };
        Ok(Some(ngp_wgsl::per_step_counts(&ctx, steps, || self.step())?))
    }

    /// An image trainer's field rendered at the pixel centres of a
    /// `width x height` grid (linear RGB).
    pub fn image_render(&self, width: u32, height: u32) -> Result<LinearImage> {
        match &self.inner {
            Inner::ImageCpu(t) => Ok(t.eval_model().render(width, height)),
            Inner::ImageGpu(t) => Ok(t.render(width, height)?),
            _ => Err(self.not("an image")),
        }
    }

    /// An image trainer's model (read back from the GPU).
    pub fn image_model(&self) -> Result<ngp_core::image_trainer::ImageModel> {
        match &self.inner {
            Inner::ImageCpu(t) => Ok(t.eval_model().into_owned()),
            Inner::ImageGpu(t) => Ok(t.to_eval_model()?),
            _ => Err(self.not("an image")),
        }
    }

    /// A NeRF trainer's model (read back from the GPU).
    pub fn nerf_model(&self) -> Result<NerfModel> {
        match &self.inner {
            Inner::NerfCpu(t) => Ok(t.eval_model().into_owned()),
            Inner::NerfGpu(t, _) => Ok(t.to_eval_model()?),
            _ => Err(self.not("a NeRF")),
        }
    }

    /// Copies a NeRF trainer's model into `dst`, a model of the same shape,
    /// reusing its buffers (a viewer's spare copy); read back on the GPU.
    pub fn nerf_copy_to(&self, dst: &mut NerfModel) -> Result<()> {
        match &self.inner {
            Inner::NerfCpu(t) => t.eval_copy_to(dst),
            Inner::NerfGpu(t, _) => *dst = t.to_eval_model()?,
            _ => return Err(self.not("a NeRF")),
        }
        Ok(())
    }

    /// The GPU NeRF trainer inside, for device-to-device work (a viewer's
    /// render copy of its parameters and grid).
    pub fn gpu_nerf(&self) -> Option<&GpuNerfTrainer> {
        match &self.inner {
            Inner::NerfGpu(t, _) => Some(t),
            _ => None,
        }
    }

    /// Which primitive it trains.
    pub fn primitive(&self) -> Primitive {
        match &self.inner {
            Inner::ImageCpu(_) | Inner::ImageGpu(_) => Primitive::Image,
            Inner::SdfCpu(_) | Inner::SdfGpu(_) => Primitive::Sdf,
            Inner::NerfCpu(_) | Inner::NerfGpu(..) => Primitive::Nerf,
        }
    }

    /// An SDF trainer's model (read back from the GPU) and the mesh's ground truth.
    pub fn sdf_model(&self) -> Result<(SdfModel, &MeshTruth)> {
        match &self.inner {
            Inner::SdfCpu(t) => Ok((t.eval_model().into_owned(), &t.truth)),
            Inner::SdfGpu(t) => Ok((t.eval_model()?, &t.truth)),
            _ => Err(self.not("an SDF")),
        }
    }

    /// A NeRF trainer's scene (its training views).
    pub fn nerf_scene(&self) -> Result<&Scene> {
        match &self.inner {
            Inner::NerfCpu(t) => Ok(&t.scene),
            Inner::NerfGpu(_, s) => Ok(s),
            _ => Err(self.not("a NeRF")),
        }
    }

    /// A NeRF trainer's configuration.
    pub fn nerf_config(&self) -> Result<&NerfConfig> {
        match &self.inner {
            Inner::NerfCpu(t) => Ok(&t.model.config),
            Inner::NerfGpu(t, _) => Ok(&t.gpu.model.config),
            _ => Err(self.not("a NeRF")),
        }
    }

    /// A NeRF trainer's main-field evaluations per training ray so far
    /// (density-only passes included).
    pub fn nerf_evals_per_ray(&mut self) -> Result<f64> {
        match &mut self.inner {
            Inner::NerfCpu(t) => Ok(t.total_field_evals as f64 / t.total_rays.max(1) as f64),
            Inner::NerfGpu(t, _) => {
                let s = t.read_stats()?;
                let evals = field_evals(&t.gpu.model.config.sampler, s.samples_marched, s.samples_used);
                Ok(evals as f64 / s.rays.max(1) as f64)
            }
            _ => Err(self.not("a NeRF")),
        }
    }

    /// A NeRF trainer's march counters so far (samples marched and kept
    /// per ray, density evaluations per kept sample; waits for the GPU).
    pub fn nerf_march_counters(&mut self) -> Result<MarchCounters> {
        match &mut self.inner {
            Inner::NerfCpu(t) => Ok(t.march_counters()),
            Inner::NerfGpu(t, _) => {
                let s = t.read_stats()?;
                Ok(MarchCounters::of(&t.gpu.model.config.sampler, s.rays, s.samples_marched, s.samples_used))
            }
            _ => Err(self.not("a NeRF")),
        }
    }

    /// A NeRF trainer's samples composited and back-propagated so far (waits for the GPU).
    pub fn nerf_samples_used(&mut self) -> Result<u64> {
        match &mut self.inner {
            Inner::NerfCpu(t) => Ok(t.total_samples_used),
            Inner::NerfGpu(t, _) => Ok(t.read_stats()?.samples_used),
            _ => Err(self.not("a NeRF")),
        }
    }

    /// Renders a view of a NeRF trainer's model at evaluation quality.
    pub fn nerf_render(&mut self, f: &Frame, k: &Intrinsics, bg: [f32; 3]) -> Result<RenderedView> {
        match &mut self.inner {
            Inner::NerfCpu(t) => Ok(t.eval_model().render_view(f, k, bg)),
            Inner::NerfGpu(t, _) => Ok(t.render_view(f, k, bg, MIN_TRANSMITTANCE)?),
            _ => Err(self.not("a NeRF")),
        }
    }

    /// The background a NeRF trainer's test views are evaluated on: white
    /// for images with alpha (NeRF-synthetic), else black.
    pub fn nerf_eval_background(&self) -> Result<[f32; 3]> {
        let has_alpha = match &self.inner {
            Inner::NerfCpu(t) => t.model.frame.has_alpha,
            Inner::NerfGpu(t, _) => t.gpu.model.frame.has_alpha,
            _ => return Err(self.not("a NeRF")),
        };
        Ok(if has_alpha { [1.0; 3] } else { [0.0; 3] })
    }

    fn not(&self, what: &str) -> Error {
        Error::Unsupported(format!("this trainer does not train {what}"))
    }
}

/// A snapshot of the model at a reported step.
type SnapshotFn<'a> = dyn FnMut() -> Result<Snapshot> + 'a;

/// An evaluation of the model at a reported step (a NeRF's views given).
type EvalFn<'a> = dyn FnMut(Option<&NerfEvalViews>) -> Result<Evaluation> + 'a;

fn gpu_image_snapshot(t: &GpuImageTrainer) -> Result<Snapshot> {
    Ok(t.to_eval_model()?.to_snapshot(Some(&t.to_adam()?)))
}

fn gpu_nerf_snapshot(t: &GpuNerfTrainer) -> Result<Snapshot> {
    Ok(t.to_eval_model()?.to_snapshot(Some(&t.to_adam()?)))
}

/// The GPU SDF trainer's snapshot: the model to evaluate (the EMA when
/// kept, as the CPU's) with Adam's moments.
fn gpu_sdf_snapshot(t: &GpuSdfTrainer) -> Result<Snapshot> {
    Ok(t.eval_model()?.to_snapshot(Some(&t.to_adam()?)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ngp_core::config::{HashGridConfig, MlpConfig};
    use ngp_core::nerf::model::SceneFrame;

    fn assets() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets")
    }

    /// Small trainers of each primitive on `backend` (`nerf`: with the NeRF).
    /// A raised stop flag ends a `train` call early, and its last event
    /// says so. (The NeRF bounds warning's event: `ngp-cli`'s tests/bounds.rs,
    /// through `ngp train`.)
    #[test]
    fn a_run_ends_with_its_reason() {
        static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);
        let (_, mut t) = trainers(&Backend::Cpu, false).remove(0);
        let mut events = Vec::new();
        let budget = Budget { stop: Some(&STOP), ..Budget::steps(100) };
        t.train(budget, 1, &mut |e, _| events.push(format!("{e:?}"))).unwrap();
        assert!(t.steps_taken() < 100, "{} steps", t.steps_taken());
        assert_eq!(events.last().map(String::as_str), Some("Stopped(Interrupted)"), "{events:?}");
    }

    /// Snapshots during training: written at every due reported step but
    /// the last (the caller's), each an event; a path that cannot be
    /// written is `train`'s error once the run ends.
    #[test]
    fn periodic_snapshots_are_written_and_their_failure_is_the_error() {
        let tmp = tempfile::tempdir().unwrap();
        let (dir, path) = (tmp.path(), tmp.path().join("s.ngp"));
        let (_, mut t) = trainers(&Backend::Cpu, false).remove(0);
        t.set_snapshots(2, &path);
        let mut written = Vec::new();
        t.train(Budget::steps(6), 1, &mut |e, _| {
            if let Event::SnapshotWritten { step, path: p } = e {
                written.push((step, p.to_path_buf()));
            }
        })
        .unwrap();
        assert_eq!(written, vec![(2, path.clone()), (4, path.clone())]);
        assert_eq!(Snapshot::load(&path).unwrap().header.step, 4);
        t.set_snapshots(1, &dir.join("missing/folder/s.ngp"));
        assert!(t.train(Budget::steps(2), 1, &mut |_, _| {}).is_err(), "an unwritable snapshot is the error");
    }

    fn trainers(backend: &Backend, nerf: bool) -> Vec<(&'static str, Trainer)> {
        let w = (48, 32);
        let target =
            LinearImage { width: w.0, height: w.1, data: (0..w.0 * w.1 * 3).map(|i| (i % 7) as f32 / 7.0).collect() };
        let grid = HashGridConfig { n_levels: 6, log2_hashmap_size: 12, ..ImageConfig::default().encoding };
        let net = MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() };
        let image =
            ImageConfig { encoding: grid.clone(), network: net.clone(), batch_size: 1024, ..Default::default() };
        let sdf = SdfConfig { encoding: grid.clone(), network: net, batch_size: 1024, ..Default::default() };
        let mesh = Mesh::load(&assets().join("knot.obj")).unwrap();
        let scene = Scene::load(&assets().join("scene"), "train").unwrap();
        let frame = SceneFrame::of(&scene);
        let cfg = NerfConfig { encoding: grid, target_samples: 1 << 13, ..NerfConfig::for_aabb_scale(1.0) };
        let mut model = NerfModel::new(cfg, frame, 3).unwrap();
        // Past the grid's warm-up: updates of an eighth of the cells.
        model.grid.updates = 16;
        let mut v = vec![
            ("image", Trainer::image(image, &target, 1, backend, Storage::F32).unwrap()),
            ("SDF", Trainer::sdf(sdf, &mesh, 1, backend).unwrap()),
        ];
        if nerf {
            v.push(("NeRF", Trainer::nerf(model, scene, 1, backend).unwrap()));
        }
        v
    }

    /// Each primitive on each backend through the one handle: reports at
    /// the cadence `report_every` gives (every 2 steps on the CPU, 10 on the
    /// GPU), a snapshot taken inside a report (of that step or, on the GPU,
    /// a later one), the final snapshot, and on the GPU the step's counters (no
    /// buffer or bind group created per step, one submission).
    #[test]
    fn every_primitive_trains_on_both_backends_through_one_handle() {
        check_handle(&Backend::Cpu, true);
        if let Some(ctx) = ngp_wgsl::test_context() {
            check_handle(&Backend::Gpu((*ctx).clone()), false);
        }
    }

    /// As above for the NeRF on the GPU (slow on a software adapter).
    #[test]
    #[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
    fn the_nerf_trains_on_the_gpu_through_the_handle() {
        if let Some(ctx) = ngp_wgsl::test_context() {
            let backend = Backend::Gpu((*ctx).clone());
            check(trainers(&backend, true).pop().unwrap(), &backend);
        }
    }

    fn check_handle(backend: &Backend, nerf: bool) {
        for t in trainers(backend, nerf) {
            check(t, backend);
        }
    }

    fn check((what, mut t): (&str, Trainer), backend: &Backend) {
        let every = t.report_every(2);
        // An evaluation at the second report (a NeRF's refused without its views).
        let nerf = t.primitive() == Primitive::Nerf;
        assert_eq!(t.set_evaluations(every, None).is_err(), nerf, "{what}");
        let test = Scene::load(&assets().join("scene"), "test").unwrap();
        t.set_evaluations(2 * every, nerf.then(|| NerfEvalViews::first(&test, 1, 2))).unwrap();
        let mut evaluated: Vec<(u32, Evaluation)> = Vec::new();
        let mut reports = Vec::new();
        let mut at_first = None;
        let mut batch = BatchStats::default();
        let mut iou = None;
        let mut stopped = Vec::new();
        t.train(Budget::steps(2 * every), 2, &mut |e, snapshot| {
            let (p, b) = match e {
                Event::Step(p, b) => (p, b),
                Event::Stopped(r) => return stopped.push(r),
                Event::Evaluated(ev) => return evaluated.push((*reports.last().unwrap(), ev.clone())),
                Event::Warning(w) => panic!("{what}: unexpected warning {w}"),
                Event::SnapshotWritten { .. } => panic!("{what}: no snapshots were asked for"),
            };
            batch = *b;
            iou = p.iou;
            reports.push(p.step);
            if p.step == every {
                at_first = Some(snapshot().unwrap());
            }
        })
        .unwrap();
        let on = t.where_();
        assert_eq!(reports, vec![every, 2 * every], "{what} on {on}");
        assert_eq!(stopped, vec![StopReason::BudgetSpent], "{what} on {on}: one end, its budget spent");
        // Each evaluation follows its step's report, by the primitive's measure.
        let steps: Vec<(u32, u32)> = evaluated.iter().map(|(r, e)| (*r, e.step)).collect();
        assert_eq!(steps, vec![(2 * every, 2 * every)], "{what} on {on}");
        for (_, e) in &evaluated {
            let kind = t.primitive();
            assert_eq!(e.psnr.is_some(), kind != Primitive::Sdf, "{what} on {on}: {e:?}");
            assert_eq!(e.iou.is_some(), kind == Primitive::Sdf, "{what} on {on}: {e:?}");
            assert_eq!((e.ssim.is_some(), e.views, e.downscale), (nerf, nerf as usize, if nerf { 2 } else { 0 }));
            assert!(e.psnr.is_none_or(|p| p.is_finite() && p > 0.0), "{what} on {on}: {e:?}");
        }
        // The batch statistics: a NeRF step's, filled by either backend
        // (the occupancy on the CPU only); none for images and SDFs.
        let nerf = t.primitive() == Primitive::Nerf;
        assert_eq!(batch.rays.is_some(), nerf, "{what} on {on}: {batch:?}");
        if nerf {
            let (used, marched) = (batch.samples_per_ray.unwrap(), batch.marched_per_ray.unwrap());
            assert!(used > 0.0 && marched >= used, "{what} on {on}: {batch:?}");
            let kept = (used * batch.rays.unwrap() as f64).round() as u64;
            assert!(batch.field_evals.unwrap() >= kept, "{what} on {on}: {batch:?}");
            let occ = batch.occupancy.unwrap();
            assert!(occ > 0.0 && occ <= 1.0, "{what} on {on}: {batch:?}");
            assert!(batch.to_string().contains(" rays/step  "), "{what}: {batch}");
        } else {
            assert_eq!(batch, BatchStats::default(), "{what} on {on}");
        }
        // The IoU: the SDF's, on both backends (one definition, `IouProbe::report`).
        let sdf = t.primitive() == Primitive::Sdf;
        assert_eq!(iou.is_some(), sdf, "{what} on {on}: IoU {iou:?}");
        assert!(iou.is_none_or(|v| (0.0..=1.0).contains(&v)), "{what} on {on}: IoU {iou:?}");
        assert_eq!(t.steps_taken(), 2 * every, "{what} on {on}");
        let at_first = at_first.expect("a snapshot at the first report");
        let st = at_first.header.step;
        assert!(st >= every && st < 2 * every, "{what} on {on}: snapshot of step {st}");
        let snap = t.snapshot().unwrap();
        assert_ne!(at_first.params, snap.params, "{what} on {on}: the snapshots should differ");
        match t.per_step(2).unwrap() {
            None => assert!(matches!(backend, Backend::Cpu)),
            Some(per) => {
                let get = |k: &str| per.iter().find(|(n, _)| *n == k).unwrap().1;
                assert_eq!((get("buffers_created"), get("bind_groups_created")), (0.0, 0.0), "{what}");
                assert_eq!((get("blocking_waits"), get("submits")), (0.0, 1.0), "{what}");
                assert_eq!(t.steps_taken(), 2 * every + 2, "{what}");
            }
        }
        assert_eq!(t.nerf_scene().is_ok(), t.primitive() == Primitive::Nerf, "{what}");
    }
}
