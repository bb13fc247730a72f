//! The viewer's background threads: a loader that becomes the training
//! thread, and a progressive render thread. The UI talks to them through
//! atomics, a "latest model" slot and channels, and never waits on them.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eframe::wgpu;
use ngp::core::config::{ImageConfig, SdfConfig};
use ngp::core::image_io::LinearImage;
use ngp::core::mesh::Mesh;
use ngp::core::nerf::crop::CropBox;
use ngp::core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp::core::nerf::scene::Scene;
use ngp::core::progress::{Budget, Progress};
use ngp::core::progressive::Pass;
use ngp::gpu::GpuContext;
use ngp::gpu::display::{DisplayMode, GpuDisplay, GpuImage};
use ngp::gpu::nerf_train::GpuNerfModel;
use ngp::gpu::shaders::Storage;
use ngp::{Backend, Primitive, Trainer};

use crate::render::{Chain, MAX_TILE, MIN_TILE, Mode, Rendered, TrainingViews, ViewModel, ViewSpec, nerf_camera};
use crate::schedule::{Arbiter, Party};

/// A trainer progress report plus the primitive's extra line.
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub progress: Progress,
    pub extra: String,
}

/// Messages from the background threads to the UI.
pub enum Msg {
    Loaded { description: String, views: Arc<TrainingViews>, trains: bool },
    Progress(TrainReport),
    Info(String),
    Error(String),
}

/// Commands to the training thread.
pub enum Command {
    SaveSnapshot(PathBuf),
}

/// State shared between the UI and the background threads.
#[derive(Default)]
pub struct Shared {
    latest: Mutex<Option<Arc<ViewModel>>>,
    pub model_version: AtomicU64,
    pub paused: AtomicBool,
    pub stop: AtomicBool,
    /// The time split: training and rendering take turns on the machine.
    pub arbiter: Arbiter,
    /// Stop training after this many steps (0: never).
    pub max_steps: AtomicU32,
    pub training: AtomicBool,
    /// The newest trained step (the shown model may be older).
    pub trained_step: AtomicU32,
    /// The GPU path: the device model a NeRF trained on the GPU keeps
    /// current for the renderer (device to device copies).
    gpu_model: Mutex<Option<Arc<Mutex<GpuNerfModel>>>>,
    /// The GPU path's device, when this window has one.
    pub gpu: Mutex<Option<GpuContext>>,
    /// Device memory of the GPU path's trainer and render copy (bytes).
    pub gpu_bytes: AtomicU64,
    /// The renderer has finished the view of the newest model and waits
    /// for another: the trainer publishes at the start or end of its turn.
    pub wants_model: AtomicBool,
    /// What the render thread is asked to render; woken by new requests
    /// and by every published model.
    pub slot: RenderSlot,
    /// "Render PNG" on the GPU path: its display kernels and image, built
    /// at the first click and kept.
    png_gpu: Mutex<Option<(GpuDisplay, GpuImage)>>,
    /// The two models published before the latest: the next CPU NeRF
    /// model is copied into the buffers of one the renderer has let go of.
    /// (Two, because the renderer may still be refining the older one.)
    spares: Mutex<Vec<Arc<ViewModel>>>,
    /// The NeRF crop box the view renders with and snapshots are saved with
    /// (training itself is not cropped).
    crop: Mutex<Option<CropBox>>,
    /// The crop was given before the model was loaded (`--crop`): a
    /// snapshot's own box does not replace it.
    crop_given: AtomicBool,
}

impl Shared {
    pub fn latest(&self) -> Option<Arc<ViewModel>> {
        self.latest.lock().unwrap().clone()
    }

    pub fn publish(&self, m: ViewModel) {
        let old = self.latest.lock().unwrap().replace(Arc::new(m));
        let mut spares = self.spares.lock().unwrap();
        spares.extend(old);
        while spares.len() > 2 {
            spares.remove(0);
        }
        drop(spares);
        self.model_version.fetch_add(1, Ordering::SeqCst);
        self.slot.wake();
    }

    /// A spare model nobody else holds any more.
    fn take_spare(&self) -> Option<ViewModel> {
        let mut spares = self.spares.lock().unwrap();
        let i = spares.iter().position(|m| Arc::strong_count(m) == 1)?;
        Arc::try_unwrap(spares.remove(i)).ok()
    }

    /// The crop box views are rendered and snapshots saved with.
    pub fn crop(&self) -> Option<CropBox> {
        *self.crop.lock().unwrap()
    }

    /// Crops what the view shows to `crop`: the shown NeRF model (copied
    /// when the renderer still holds it) and the device model, and the
    /// models the trainer publishes from now on; renders start over.
    pub fn set_crop(&self, crop: Option<CropBox>) -> Result<()> {
        if let Some(c) = &crop {
            c.validate()?;
        }
        *self.crop.lock().unwrap() = crop;
        if let Some(m) = self.latest.lock().unwrap().as_mut()
            && let ViewModel::Nerf(n) = &**m
            && n.crop() != crop
            && let ViewModel::Nerf(n) = Arc::make_mut(m)
        {
            n.set_crop(crop)?;
        }
        if let Some(g) = self.gpu_model() {
            g.lock().unwrap().model.set_crop(crop)?;
        }
        self.model_version.fetch_add(1, Ordering::SeqCst);
        self.slot.wake();
        Ok(())
    }

    /// The crop box to show the model with from the first render on (`--crop`;
    /// `None`: uncropped, whatever a snapshot says). Before the session starts.
    pub fn preset_crop(&self, crop: Option<CropBox>) {
        *self.crop.lock().unwrap() = crop;
        self.crop_given.store(true, Ordering::SeqCst);
    }

    /// `m` with the view's crop box (NeRF models).
    fn cropped(&self, mut m: ViewModel) -> Result<ViewModel> {
        if let ViewModel::Nerf(n) = &mut m {
            n.set_crop(self.crop())?;
        }
        Ok(m)
    }

    fn gpu(&self) -> Option<GpuContext> {
        self.gpu.lock().unwrap().clone()
    }

    /// The GPU path's device model (a NeRF trained or loaded on the GPU).
    pub fn gpu_model(&self) -> Option<Arc<Mutex<GpuNerfModel>>> {
        self.gpu_model.lock().unwrap().clone()
    }
}

/// The models the viewer shows, from a trainer of any primitive on either backend.
fn view_model(t: &Trainer) -> Result<ViewModel> {
    Ok(match t.primitive() {
        Primitive::Image => ViewModel::Image(t.image_model()?),
        Primitive::Sdf => ViewModel::Sdf(t.sdf_model()?.0),
        Primitive::Nerf => ViewModel::Nerf(Box::new(t.nerf_model()?)),
    })
}

/// The panel's line of a NeRF step's batch: its rays, samples per ray and
/// (CPU) the grid's occupancy; empty for images.
fn batch_label(b: &ngp::BatchStats) -> String {
    let mut parts = Vec::new();
    if let (Some(r), Some(s)) = (b.rays, b.samples_per_ray) {
        parts.push(format!("{r} rays/step, {s:.1} samples/ray"));
    }
    if let Some(o) = b.occupancy {
        parts.push(format!("occupancy {:.1}%", o * 100.0));
    }
    parts.join(", ")
}

/// `steps` steps through the trainer's `train` (the progress stream the
/// CLI reads), reported once at the end.
fn train_turn(t: &mut Trainer, steps: u32) -> Result<(TrainReport, Vec<String>)> {
    let (mut out, mut warnings) = (None, Vec::new());
    let sdf = t.primitive() == Primitive::Sdf;
    t.train(Budget::steps(steps), steps, &mut |e, _| match e {
        ngp::Event::Step(p, stats) => {
            let extra = if sdf { format!("IoU {:.3}", p.iou.unwrap_or(f64::NAN)) } else { batch_label(stats) };
            out = Some((p.clone(), extra));
        }
        ngp::Event::Warning(w) => warnings.push(w.to_string()),
        ngp::Event::Stopped(_) | ngp::Event::SnapshotWritten { .. } | ngp::Event::Evaluated(_) => {}
    })?;
    let (progress, extra) = out.expect("train reports at the end of its budget");
    Ok((TrainReport { progress, extra }, warnings))
}

/// What a path is, by its shape. A NeRF scene trains on `gpu` when given
/// and the GPU path runs its configuration.
fn open(
    path: &Path,
    seed: u64,
    gpu: Option<&GpuContext>,
) -> Result<(Option<Trainer>, Option<ViewModel>, String, TrainingViews)> {
    if path.is_dir() {
        let scene = Scene::load(path, "train").with_context(|| format!("{}: not a NeRF scene", path.display()))?;
        let frame = SceneFrame::of(&scene);
        let mut cfg = NerfConfig::for_aabb_scale(scene.aabb_scale);
        // The library's choice and defaults, as `ngp train`'s.
        let backend = ngp::backend::nerf_on(gpu, &cfg);
        ngp::backend::nerf_training_defaults(&backend, &mut cfg, false);
        let model = NerfModel::new(cfg, frame, seed)?;
        let desc = format!(
            "NeRF scene {}: {} training views {}x{}, training from step 0{}",
            path.display(),
            scene.frames.len(),
            scene.images[0].width,
            scene.images[0].height,
            if matches!(backend, Backend::Gpu(_)) { " on the GPU" } else { "" }
        );
        let views = TrainingViews { frames: scene.frames.clone(), images: scene.images.clone() };
        let trainer = Trainer::nerf(model, scene, seed, &backend).context("NeRF trainer")?;
        return Ok((Some(trainer), None, desc, views));
    }
    if !path.exists() {
        bail!("{}: no such file or folder", path.display());
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        // Images and SDFs train on the window's device when it has one (the
        // GPU path), and are shown from copies read back to the CPU.
        "obj" | "gltf" | "glb" => {
            let mesh = Mesh::load(path)?;
            let t = Trainer::sdf(SdfConfig::default(), &mesh, seed, &Backend::from(gpu.cloned()))?;
            let (p, n) = (path.display(), mesh.triangles.len());
            let desc = format!("SDF of {p} ({n} triangles), training from step 0{}", on_gpu_note(&t));
            Ok((Some(t), None, desc, TrainingViews::default()))
        }
        "png" | "jpg" | "jpeg" | "exr" => {
            let img = LinearImage::load(path)?;
            let t = Trainer::image(ImageConfig::default(), &img, seed, &Backend::from(gpu.cloned()), Storage::F32)?;
            let (p, w, h) = (path.display(), img.width, img.height);
            let desc = format!("image {p} ({w}x{h}), training from step 0{}", on_gpu_note(&t));
            Ok((Some(t), None, desc, TrainingViews::default()))
        }
        _ => {
            let m = ViewModel::load(path)?;
            let desc = format!("{} snapshot {} (step {})", m.kind(), path.display(), m.step());
            Ok((None, Some(m), desc, TrainingViews::default()))
        }
    }
}

/// " on the GPU" for a trainer on a device.
fn on_gpu_note(t: &Trainer) -> &'static str {
    if t.gpu().is_some() { " on the GPU" } else { "" }
}

/// Spawns the loader/training thread for `path`.
pub fn spawn_session(
    path: PathBuf,
    seed: u64,
    shared: Arc<Shared>,
    tx: Sender<Msg>,
    commands: Receiver<Command>,
    wake: impl Fn() + Send + 'static,
) {
    std::thread::Builder::new()
        .name("ngp-train".into())
        .spawn(move || {
            // Progress alone does not wake the UI (its own tick shows it):
            // every frame costs a repaint, done on the CPU under lavapipe.
            let send = |m: Msg| {
                let progress = matches!(m, Msg::Progress(_));
                let _ = tx.send(m);
                if !progress {
                    wake();
                }
            };
            let gpu = shared.gpu();
            let (trainer, model, description, views) = match open(&path, seed, gpu.as_ref()) {
                Ok(x) => x,
                Err(e) => return send(Msg::Error(format!("{e:#}"))),
            };
            let trains = trainer.is_some();
            send(Msg::Loaded { description, views: Arc::new(views), trains });
            let Some(mut trainer) = trainer else {
                let mut model = model.expect("a snapshot when nothing trains");
                if let ViewModel::Nerf(m) = &mut model {
                    if shared.crop_given.load(Ordering::SeqCst) {
                        if let Err(e) = m.set_crop(shared.crop()) {
                            return send(Msg::Error(format!("crop box: {e:#}")));
                        }
                    } else {
                        *shared.crop.lock().unwrap() = m.crop();
                    }
                }
                // A NeRF snapshot the GPU path runs renders on the device.
                if let ViewModel::Nerf(m) = &model
                    && let Backend::Gpu(ctx) = &ngp::backend::nerf_on(gpu.as_ref(), &m.config)
                {
                    match GpuNerfModel::new(ctx, m) {
                        Ok(g) => *shared.gpu_model.lock().unwrap() = Some(Arc::new(Mutex::new(g))),
                        Err(e) => send(Msg::Info(format!("rendering on the CPU: {e}"))),
                    }
                }
                shared.publish(model);
                wake();
                return;
            };
            if let Err(e) = publish(&shared, &trainer, true) {
                return send(Msg::Error(format!("{e:#}")));
            }
            shared.training.store(true, Ordering::SeqCst);
            let mut published = Published { at: Instant::now(), cpu_at: Instant::now(), step: trainer.steps_taken() };
            let mut sec_per_step = f64::INFINITY;
            while !shared.stop.load(Ordering::SeqCst) {
                loop {
                    match commands.try_recv() {
                        Ok(Command::SaveSnapshot(p)) => match trainer.snapshot().and_then(|mut s| {
                            ngp::core::nerf::snapshot::set_snapshot_crop(&mut s, shared.crop());
                            Ok(s.save(&p)?)
                        }) {
                            Ok(()) => {
                                send(Msg::Info(format!("saved {} (step {})", p.display(), trainer.steps_taken())))
                            }
                            Err(e) => send(Msg::Error(format!("save snapshot: {e:#}"))),
                        },
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => return,
                    }
                }
                let max = shared.max_steps.load(Ordering::SeqCst);
                if shared.paused.load(Ordering::SeqCst) || (max > 0 && trainer.steps_taken() >= max) {
                    shared.training.store(false, Ordering::SeqCst);
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                shared.training.store(true, Ordering::SeqCst);
                // A turn on the machine (the time split): one step, or as
                // many as fill TURN_SECONDS when steps are short (a hardware
                // GPU, where waiting for every step's statistics would cost).
                let Some(lease) = shared.arbiter.acquire(Party::Train, Duration::from_millis(50)) else { continue };
                // The renderer has shown the newest model and waits for
                // another: hand it the one trained so far before this turn,
                // so that it waits for the machine (its share of it) during
                // the turn, not for a model after it.
                if published.wanted(&shared, &trainer)
                    && let Err(e) = published.publish(&shared, &trainer, max)
                {
                    send(Msg::Error(format!("{e:#}")));
                    break;
                }
                let t = Instant::now();
                let mut steps = ((TURN_SECONDS / sec_per_step).floor() as u32).clamp(1, MAX_TURN_STEPS);
                if max > 0 {
                    steps = steps.min(max - trainer.steps_taken()).max(1);
                }
                let (report, warnings) = match train_turn(&mut trainer, steps) {
                    Ok(r) => r,
                    Err(e) => {
                        send(Msg::Error(format!("training stopped: {e:#}")));
                        break;
                    }
                };
                let dt = t.elapsed();
                sec_per_step = dt.as_secs_f64() / steps as f64;
                if std::env::var_os("NGP_VIEWER_DEBUG").is_some() {
                    eprintln!(
                        "train step {} in {:.0} ms ({steps} steps)",
                        report.progress.step,
                        dt.as_secs_f64() * 1e3
                    );
                }
                shared.trained_step.store(trainer.steps_taken(), Ordering::SeqCst);
                // Publish the model for the renderer: every step at first, then
                // a few times a second, and whenever the renderer has shown the
                // last one.
                let every = if trainer.steps_taken() < 32 { 0.0 } else { 0.4 };
                let due = published.at.elapsed().as_secs_f64() >= every;
                if (due || published.wanted(&shared, &trainer) || (max > 0 && trainer.steps_taken() >= max))
                    && let Err(e) = published.publish(&shared, &trainer, max)
                {
                    send(Msg::Error(format!("{e:#}")));
                    break;
                }
                drop(lease);
                for w in warnings {
                    send(Msg::Info(format!("warning: {w}")));
                }
                send(Msg::Progress(report));
            }
            shared.training.store(false, Ordering::SeqCst);
        })
        .expect("spawn training thread");
}

/// The training thread's last publication of a model for the renderer.
struct Published {
    at: Instant,
    /// The last CPU copy (the GPU path makes one every few seconds).
    cpu_at: Instant,
    step: u32,
}

impl Published {
    /// The renderer waits for a model newer than the last one published
    /// (and the last is at least MIN_PUBLISH_SECONDS old).
    fn wanted(&self, shared: &Shared, trainer: &Trainer) -> bool {
        shared.wants_model.load(Ordering::SeqCst)
            && trainer.steps_taken() > self.step
            && self.at.elapsed().as_secs_f64() >= MIN_PUBLISH_SECONDS
    }

    /// Publishes the trainer's model now (`max`: the step training stops at, 0: none).
    fn publish(&mut self, shared: &Shared, trainer: &Trainer, max: u32) -> Result<()> {
        shared.wants_model.store(false, Ordering::SeqCst);
        // The GPU path copies on the device; its CPU copy (export, PNG, the
        // CPU-rendered modes) follows every few seconds.
        let end = max > 0 && trainer.steps_taken() >= max;
        let cpu = self.cpu_at.elapsed().as_secs_f64() >= CPU_COPY_SECONDS || end;
        let t = Instant::now();
        publish(shared, trainer, cpu)?;
        if std::env::var_os("NGP_VIEWER_DEBUG").is_some() {
            eprintln!("published step {} in {:.1} ms", trainer.steps_taken(), t.elapsed().as_secs_f64() * 1e3);
        }
        if cpu {
            self.cpu_at = Instant::now();
        }
        (self.at, self.step) = (Instant::now(), trainer.steps_taken());
        Ok(())
    }
}

/// How often a GPU-trained model is copied back for the CPU's uses.
const CPU_COPY_SECONDS: f64 = 5.0;
/// The shortest time between two models published for the renderer.
const MIN_PUBLISH_SECONDS: f64 = 0.1;

/// Publishes the trainer's model for the renderer: a CPU copy (always for
/// CPU trainers; for the GPU trainer when `cpu`), and for the GPU trainer a
/// device-to-device copy into the renderer's device model.
fn publish(shared: &Shared, trainer: &Trainer, cpu: bool) -> Result<()> {
    let Some(t) = trainer.gpu_nerf() else {
        // A CPU NeRF goes into a spare model's buffers when one is free
        // (lego in the viewer: 4.5-6 ms instead of a 32-470 ms clone).
        let m = match shared.take_spare() {
            Some(ViewModel::Nerf(mut b)) if trainer.primitive() == Primitive::Nerf => {
                trainer.nerf_copy_to(&mut b)?;
                ViewModel::Nerf(b)
            }
            _ => view_model(trainer)?,
        };
        shared.publish(shared.cropped(m)?);
        return Ok(());
    };
    if cpu {
        *shared.latest.lock().unwrap() = Some(Arc::new(shared.cropped(view_model(trainer)?)?));
    }
    // The slot's lock is never held while waiting for the model's (which a
    // render holds), so the UI thread never waits behind a render.
    match shared.gpu_model() {
        Some(m) => t.copy_eval_to(&mut m.lock().unwrap())?,
        None => {
            let mut m = GpuNerfModel::new(t.ctx(), &t.gpu.model)?;
            m.model.set_crop(shared.crop())?;
            t.copy_eval_to(&mut m)?;
            let nets = m.proposal.as_ref().map_or(0, |p| p.bytes());
            let copy = m.params.size() + m.occupancy.bits.size() + m.occupancy.density.size() + nets;
            shared.gpu_bytes.store(t.device_bytes() + copy, Ordering::SeqCst);
            *shared.gpu_model.lock().unwrap() = Some(Arc::new(Mutex::new(m)));
        }
    }
    shared.model_version.fetch_add(1, Ordering::SeqCst);
    Ok(())
}

/// What the UI wants rendered.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderRequest {
    pub spec: ViewSpec,
    /// The viewport in pixels (the full-quality size).
    pub viewport: (u32, u32),
    /// Longest side of previews while training.
    pub preview: u32,
    /// Refine to the full viewport while training runs (else only when it pauses).
    pub refine_while_training: bool,
}

/// A finished render pass and how it was made.
pub struct RenderDone {
    pub image: Rendered,
    /// 0: an intermediate pass, 1: the finished chain at the preview size,
    /// 2: the finished chain at the full viewport.
    pub level: u8,
    /// The pass's stride over the chain's full size.
    pub stride: u32,
    /// Render time of the chain so far (turns on the machine only).
    pub seconds: f64,
    /// Samples evaluated by the chain so far.
    pub samples: u64,
    /// The request generation it answers.
    pub generation: u64,
    /// The GPU path: the display image on the device (`image.rgba` is then
    /// empty; the view draws this buffer with a paint callback).
    pub gpu: Option<wgpu::Buffer>,
}

#[derive(Default)]
pub struct RenderSlot {
    state: Mutex<(Option<RenderRequest>, u64, bool)>,
    cv: Condvar,
}

impl RenderSlot {
    /// Sets the request (a new generation when it differs) and whether the camera is moving.
    pub fn request(&self, r: RenderRequest, moving: bool) {
        let mut s = self.state.lock().unwrap();
        if s.0.as_ref() != Some(&r) {
            s.0 = Some(r);
            s.1 += 1;
        }
        s.2 = moving;
        self.cv.notify_one();
    }

    pub fn wake(&self) {
        self.cv.notify_one();
    }
}

fn scaled(viewport: (u32, u32), longest: u32) -> (u32, u32) {
    let (w, h) = viewport;
    let m = w.max(h).max(1);
    if m <= longest {
        return (w.max(1), h.max(1));
    }
    let s = longest as f32 / m as f32;
    (((w as f32 * s).round() as u32).max(1), ((h as f32 * s).round() as u32).max(1))
}

/// Longest side of a chain's coarsest pass (what shows first while the camera moves).
pub const COARSEST: u32 = 64;
/// Target length of one render turn on the machine.
const TILE_SECONDS: f64 = 0.08;
/// A training turn lasts about this long when steps are shorter (the
/// first turn is one step).
const TURN_SECONDS: f64 = 0.05;
const MAX_TURN_STEPS: u32 = 64;
/// A chain whose rest would take longer than this restarts on a newer model.
const STALE_SECONDS: f64 = 4.0;
/// ... or longer than this, when the newer model's occupancy grid has been
/// updated since: early in training a chain on a grid that has not pruned
/// empty space yet costs seconds (lego, steps 1-16: 122 samples a pixel,
/// 3 s), one on the next grid a tenth of that, and the image is current.
const REGRID_SECONDS: f64 = 0.5;
/// A coarser pass than the one on screen shows once that one is this old.
const SHOWN_MAX_AGE: f64 = 1.5;

/// The size a chain refines to: the preview while training (unless asked
/// for more), the full viewport otherwise.
fn target_size(req: &RenderRequest, training: bool) -> (u32, u32) {
    if training && !req.refine_while_training { scaled(req.viewport, req.preview) } else { req.viewport }
}

/// The chain being refined and what it was started for.
struct Live {
    chain: Chain,
    generation: u64,
    /// The model version it renders.
    version: u64,
    /// The size asked for.
    size: (u32, u32),
    /// Render time so far (turns on the machine only).
    seconds: f64,
}

/// The render thread's GPU path: display kernels and the display image.
struct GpuRender {
    ctx: GpuContext,
    display: GpuDisplay,
    image: GpuImage,
    /// (generation, model version, size) of the last image.
    last: Option<(u64, u64, (u32, u32))>,
}

/// The display mode of a render mode the device renders.
pub fn gpu_mode(mode: Mode) -> Option<DisplayMode> {
    match mode {
        Mode::Colour => Some(DisplayMode::Colour),
        Mode::Depth => Some(DisplayMode::Depth),
        Mode::Opacity => Some(DisplayMode::Opacity),
        _ => None,
    }
}

impl GpuRender {
    fn new(ctx: GpuContext) -> ngp::gpu::Result<Self> {
        Ok(Self { display: GpuDisplay::new(&ctx)?, image: GpuImage::new(&ctx, 1)?, ctx, last: None })
    }

    /// Renders `spec` at (at most) `size` into the display image and waits
    /// for the device: (width, height, samples, model step).
    fn render(
        &mut self,
        model: &Mutex<GpuNerfModel>,
        spec: &ViewSpec,
        mode: DisplayMode,
        size: (u32, u32),
        views: &TrainingViews,
    ) -> ngp::gpu::Result<(u32, u32, u64, u32)> {
        let mut m = model.lock().unwrap();
        let (frame, k) = nerf_camera(spec, views, size.0, size.1);
        let bg = m.model.eval_background();
        // As the CPU path: rays stop at transmittance 0.01 and step at least a pixel's footprint.
        let cone = 1.0 / k.fx.max(k.fy).max(1e-3);
        let samples = m.render_display(&mut self.display, &mut self.image, &frame, &k, bg, 0.01, cone, mode)?;
        self.ctx.wait()?;
        Ok((k.width, k.height, samples, m.model.step))
    }
}

/// Renders `spec` at (at most) `width x height` at evaluation quality
/// (rays stop at transmittance 1e-4) on the GPU path's device and reads
/// the image back (for "Render PNG"; the display kernels are built once
/// per session and kept in `shared`).
pub fn gpu_png(
    shared: &Shared,
    model: &Mutex<GpuNerfModel>,
    spec: &ViewSpec,
    mode: DisplayMode,
    width: u32,
    height: u32,
    views: &TrainingViews,
) -> ngp::gpu::Result<Rendered> {
    let mut m = model.lock().unwrap();
    let ctx = m.ctx.clone();
    let (frame, k) = nerf_camera(spec, views, width, height);
    let mut kept = shared.png_gpu.lock().unwrap_or_else(|e| e.into_inner());
    if kept.is_none() {
        *kept = Some((GpuDisplay::new(&ctx)?, GpuImage::new(&ctx, (k.width * k.height) as usize)?));
    }
    let (display, image) = kept.as_mut().expect("built above");
    let bg = m.model.eval_background();
    let min_t = ngp::core::nerf::occupancy::MIN_TRANSMITTANCE;
    m.render_display(display, image, &frame, &k, bg, min_t, 0.0, mode)?;
    let (width, height, rgba) = image.read(&ctx)?;
    Ok(Rendered { width, height, rgba, step: m.model.step, note: None })
}

/// Spawns the progressive render thread. It refines a [`Chain`] pass by
/// pass, one tile per turn on the machine; a camera (or mode, or size)
/// change drops the chain at once and starts a new one at the coarsest
/// pass, every pass shown; a newer model version starts a new chain once
/// the current one is done, whose passes are shown only from the
/// resolution already on screen (a preview never turns coarser).
pub fn spawn_renderer(
    shared: Arc<Shared>,
    views: Arc<Mutex<Arc<TrainingViews>>>,
    tx: Sender<RenderDone>,
    wake: impl Fn() + Send + 'static,
) {
    std::thread::Builder::new()
        .name("ngp-render".into())
        .spawn(move || Renderer::new(shared, views, tx, wake).run())
        .expect("spawn render thread");
}

/// Waits (at most 50 ms) for the slot to be woken.
fn idle(slot: &RenderSlot) {
    let s = slot.state.lock().unwrap();
    drop(slot.cv.wait_timeout(s, Duration::from_millis(50)).unwrap());
}

/// What one render turn works for: the request and the state it was read with.
struct Turn {
    req: RenderRequest,
    /// The request's generation.
    generation: u64,
    /// Whether the camera is moving.
    moving: bool,
    /// The newest model version.
    version: u64,
    /// The size a chain refines to ([`target_size`]).
    target: (u32, u32),
}

/// The render thread's state across turns.
struct Renderer<W> {
    shared: Arc<Shared>,
    views: Arc<Mutex<Arc<TrainingViews>>>,
    tx: Sender<RenderDone>,
    /// Repaints the UI.
    wake: W,
    /// `NGP_VIEWER_DEBUG`: a line on stderr per render.
    debug: bool,
    chain: Option<Live>,
    /// (generation, width, since) of the image on screen.
    shown: Option<(u64, u32, Instant)>,
    /// Render time per ray on the CPU path (a running estimate).
    sec_per_ray: f64,
    /// The GPU path, until it fails.
    gpu: Option<GpuRender>,
}

impl<W: Fn()> Renderer<W> {
    /// The thread's state at its start (the GPU path's display kernels built
    /// when the window has a device).
    fn new(shared: Arc<Shared>, views: Arc<Mutex<Arc<TrainingViews>>>, tx: Sender<RenderDone>, wake: W) -> Self {
        let debug = std::env::var_os("NGP_VIEWER_DEBUG").is_some();
        let gpu = shared.gpu().and_then(|ctx| match GpuRender::new(ctx) {
            Ok(g) => Some(g),
            Err(e) => {
                eprintln!("ngp-viewer: GPU display unavailable, rendering on the CPU: {e}");
                None
            }
        });
        Self { shared, views, tx, wake, debug, chain: None, shown: None, sec_per_ray: 2e-5f64, gpu }
    }

    /// Turns until the session stops or the UI has gone.
    fn run(mut self) {
        while self.turn().is_continue() {}
    }

    /// One turn: reads the request, then renders on the GPU path or refines
    /// the CPU chain (or idles when there is nothing to do).
    fn turn(&mut self) -> ControlFlow<()> {
        if self.shared.stop.load(Ordering::SeqCst) {
            return ControlFlow::Break(());
        }
        let (req, generation, moving) = {
            let s = self.shared.slot.state.lock().unwrap();
            (s.0.clone(), s.1, s.2)
        };
        let (Some(req), Some(model)) = (req, self.shared.latest()) else {
            idle(&self.shared.slot);
            return ControlFlow::Continue(());
        };
        let version = self.shared.model_version.load(Ordering::SeqCst);
        let target = target_size(&req, self.shared.training.load(Ordering::SeqCst));
        let turn = Turn { req, generation, moving, version, target };
        let restart = self.restart(&turn, &model);
        let views = self.views.lock().unwrap().clone();
        // The GPU path: one whole image per turn, at half the size
        // while the camera moves; nothing comes back but counters.
        if let (true, Some(gm), Some(dm)) = (self.gpu.is_some(), self.shared.gpu_model(), gpu_mode(turn.req.spec.mode))
        {
            return self.gpu_turn(&turn, &gm, dm, &views);
        }
        self.cpu_turn(turn, model, restart, &views)
    }

    /// Whether the CPU chain starts over on `model` for `turn`.
    fn restart(&self, turn: &Turn, model: &ViewModel) -> bool {
        match &self.chain {
            None => true,
            // A new view: drop the chain, unless its first pass is
            // under way (so something shows while the camera moves).
            Some(l) if l.generation != turn.generation => {
                l.chain.pass > 0 || l.chain.pending() == l.chain.passes_first_len()
            }
            Some(l) if l.chain.finished() => !turn.moving && (l.version != turn.version || l.size != turn.target),
            // A newer model, and this chain's model would hold the
            // machine for long: early in training (before the grid
            // has pruned empty space) a full chain costs tens of
            // seconds, or seconds where the newer model's grid is newer.
            Some(l) => {
                let rest = l.chain.remaining() as f64 * self.sec_per_ray;
                let regrid = model.grid_updates() != l.chain.model.grid_updates();
                l.version != turn.version && (rest > STALE_SECONDS || (regrid && rest > REGRID_SECONDS))
            }
        }
    }

    /// A GPU path turn: the whole image of the device model `gm` in display
    /// mode `dm`, unless the one on screen is of the same request, model
    /// version and size. A failed render hands over to the CPU for good.
    fn gpu_turn(
        &mut self,
        turn: &Turn,
        gm: &Mutex<GpuNerfModel>,
        dm: DisplayMode,
        views: &TrainingViews,
    ) -> ControlFlow<()> {
        let Some(g) = self.gpu.as_mut() else { return ControlFlow::Continue(()) };
        let target = turn.target;
        let longest = target.0.max(target.1);
        let size = if turn.moving { scaled(target, (longest / 2).max(COARSEST)) } else { target };
        let key = (turn.generation, turn.version, size);
        if g.last == Some(key) {
            self.shared.wants_model.store(!turn.moving, Ordering::SeqCst);
            idle(&self.shared.slot);
            return ControlFlow::Continue(());
        }
        let Some(lease) = self.shared.arbiter.acquire(Party::Render, Duration::from_millis(50)) else {
            return ControlFlow::Continue(());
        };
        let t = Instant::now();
        let out = g.render(gm, &turn.req.spec, dm, size, views);
        drop(lease);
        let seconds = t.elapsed().as_secs_f64();
        let (w, h, samples, step) = match out {
            Ok(r) => r,
            Err(e) => {
                eprintln!("ngp-viewer: GPU render failed, rendering on the CPU from now on: {e}");
                self.gpu = None;
                return ControlFlow::Continue(());
            }
        };
        g.last = Some(key);
        self.chain = None;
        self.shown = Some((turn.generation, w, Instant::now()));
        if self.debug {
            eprintln!("GPU render {w}x{h} of step {step} in {:.0} ms, {samples} samples", seconds * 1e3);
        }
        let level = match (turn.moving || size != target, target == turn.req.viewport) {
            (true, _) => 0,
            (false, false) => 1,
            (false, true) => 2,
        };
        let image = Rendered { width: w, height: h, rgba: Vec::new(), step, note: None };
        let gpu_image = Some(g.image.buffer.clone());
        let done =
            RenderDone { image, level, stride: 1, seconds, samples, generation: turn.generation, gpu: gpu_image };
        self.send(done)
    }

    /// A CPU path turn: a new chain on `model` when `restart`, then one tile
    /// of the chain, and its pass shown when that completes it.
    fn cpu_turn(&mut self, turn: Turn, model: Arc<ViewModel>, restart: bool, views: &TrainingViews) -> ControlFlow<()> {
        if let Some(g) = self.gpu.as_mut() {
            g.last = None;
        }
        let target = turn.target;
        if restart {
            let c = Chain::new(model, turn.req.spec, target.0, target.1, COARSEST, views);
            self.chain =
                Some(Live { chain: c, generation: turn.generation, version: turn.version, size: target, seconds: 0.0 });
        }
        if self.chain.as_ref().is_none_or(|l| l.chain.finished()) {
            // The view of the newest model is done: ask for another
            // (the trainer hands it over at its next turn's start, and
            // publishing wakes this thread: it then waits for the
            // machine during that turn, not for the model after it).
            self.shared.wants_model.store(!turn.moving, Ordering::SeqCst);
            idle(&self.shared.slot);
            return ControlFlow::Continue(());
        }
        let Some((image, pass)) = self.refine(views) else { return ControlFlow::Continue(()) };
        self.show_pass(&turn, image, pass)
    }

    /// Renders one tile of the live, unfinished chain during a turn on the
    /// machine (none when no turn comes within 50 ms), updating the time per
    /// ray: the pass's image when the tile completes it.
    fn refine(&mut self, views: &TrainingViews) -> Option<(Rendered, Pass)> {
        let Live { chain: c, seconds: secs, .. } = self.chain.as_mut().expect("a live chain");
        let lease = self.shared.arbiter.acquire(Party::Render, Duration::from_millis(50))?;
        let n = ((TILE_SECONDS / self.sec_per_ray) as usize).clamp(MIN_TILE, MAX_TILE);
        let rays = c.pending().min(n);
        let t = Instant::now();
        let out = c.work(n, views);
        let dt = t.elapsed().as_secs_f64();
        drop(lease);
        *secs += dt;
        if rays >= MIN_TILE {
            self.sec_per_ray = 0.5 * self.sec_per_ray + 0.5 * dt / rays as f64;
        }
        let (image, pass) = out?;
        if self.debug {
            eprintln!(
                "render pass {}x{} (stride {}) of step {} done, chain {:.0} ms, {:.1} samples/px",
                image.width,
                image.height,
                pass.stride,
                image.step,
                *secs * 1e3,
                c.samples as f64 / (c.width * c.height) as f64 * (pass.stride * pass.stride) as f64
            );
        }
        Some((image, pass))
    }

    /// Sends a completed pass of the live chain to the UI, unless it is
    /// coarser than the image on screen of the same request (and that one
    /// is recent).
    fn show_pass(&mut self, turn: &Turn, image: Rendered, pass: Pass) -> ControlFlow<()> {
        let show = match self.shown {
            Some((g, w, since)) => {
                g != turn.generation || image.width >= w || since.elapsed().as_secs_f64() > SHOWN_MAX_AGE
            }
            None => true,
        };
        if !show {
            return ControlFlow::Continue(());
        }
        self.shown = Some((turn.generation, image.width, Instant::now()));
        let live = self.chain.as_ref().expect("a live chain");
        let level = match (live.chain.finished(), turn.target == turn.req.viewport) {
            (false, _) => 0,
            (true, false) => 1,
            (true, true) => 2,
        };
        let done = RenderDone {
            image,
            level,
            stride: pass.stride,
            seconds: live.seconds,
            samples: live.chain.samples,
            generation: turn.generation,
            gpu: None,
        };
        self.send(done)
    }

    /// Hands a render to the UI and wakes it; stops the thread once the UI has gone.
    fn send(&self, done: RenderDone) -> ControlFlow<()> {
        if self.tx.send(done).is_err() {
            return ControlFlow::Break(());
        }
        (self.wake)();
        ControlFlow::Continue(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The view's crop box reaches the shown NeRF model (copied, as the
    /// renderer may hold it), the snapshot saved from it, and the models
    /// published after it; a bad box is refused.
    #[test]
    fn the_crop_box_crops_the_shown_model_and_its_snapshot() {
        let m = NerfModel::new(NerfConfig::for_aabb_scale(1.0), SceneFrame::default(), 0).unwrap();
        let shared = Shared::default();
        shared.publish(ViewModel::Nerf(Box::new(m.clone())));
        let held = shared.latest().unwrap();
        let b = CropBox::new([-0.5, -1.0, -1.0], [0.5, 1.0, 1.0]).unwrap();
        shared.set_crop(Some(b)).unwrap();
        let Some(ViewModel::Nerf(shown)) = shared.latest().as_deref().cloned() else { panic!("a NeRF") };
        assert_eq!(shown.crop(), Some(b));
        let ViewModel::Nerf(old) = &*held else { panic!("a NeRF") };
        assert_eq!(old.crop(), None, "the renderer's copy is left alone");
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("s.ngp");
        shared.latest().unwrap().to_snapshot().save(&path).unwrap();
        let Ok(ViewModel::Nerf(back)) = ViewModel::load(&path) else { panic!("loads") };
        assert_eq!(back.crop(), Some(b));
        let Ok(ViewModel::Nerf(next)) = shared.cropped(ViewModel::Nerf(Box::new(m))) else { panic!("a NeRF") };
        assert_eq!(next.crop(), Some(b), "published models carry the box");
        assert!(shared.set_crop(Some(CropBox { min: [1.0; 3], max: [0.0; 3] })).is_err());
    }

    #[test]
    fn scaled_caps_the_longest_side() {
        assert_eq!(scaled((1000, 500), 256), (256, 128));
        assert_eq!(scaled((100, 50), 256), (100, 50));
        assert_eq!(scaled((0, 0), 256), (1, 1));
    }

    /// With the window's device (the GPU path), images and SDFs train on it
    /// as NeRFs do, and the models shown are read back from it; without
    /// one, on the CPU.
    #[test]
    fn images_and_sdfs_train_on_the_window_device() {
        let Some(ctx) = ngp::gpu::test_context() else { return };
        let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
        for file in ["knot.obj", "pattern.png"] {
            let (t, _, desc, _) = open(&assets.join(file), 0, Some(&*ctx)).unwrap();
            let mut t = t.expect("a trainer");
            assert!(t.gpu().is_some() && desc.ends_with("on the GPU"), "{file}: {desc}");
            t.step().unwrap();
            let m = view_model(&t).unwrap();
            assert_eq!(m.step(), 1, "{file}: the shown model is the device's");
            let (cpu, _, desc, _) = open(&assets.join(file), 0, None).unwrap();
            assert!(cpu.unwrap().gpu().is_none() && !desc.contains("GPU"), "{file}: {desc}");
        }
    }

    #[test]
    #[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
    fn gpu_png_keeps_its_kernels_and_renders_each_size() {
        let Some(ctx) = ngp::gpu::test_context() else { return };
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let m = NerfModel::new(NerfConfig::for_aabb_scale(scene.aabb_scale), SceneFrame::of(&scene), 0).unwrap();
        let gm = Mutex::new(GpuNerfModel::new(&ctx, &m).unwrap());
        let shared = Shared::default();
        let spec = ViewSpec {
            camera: crate::camera::OrbitCamera::home(crate::camera::UpAxis::Z),
            training_view: None,
            mode: Mode::Colour,
        };
        let views = TrainingViews::default();
        let png = |w, h| gpu_png(&shared, &gm, &spec, DisplayMode::Colour, w, h, &views).unwrap();
        let a = png(24, 16);
        assert!(shared.png_gpu.lock().unwrap().is_some(), "the display kernels are kept");
        let b = png(12, 8);
        let c = png(24, 16);
        assert_eq!((a.width, a.height, b.width, b.height), (24, 16, 12, 8));
        assert_eq!(a.rgba.len(), 24 * 16 * 4);
        assert_eq!(b.rgba.len(), 12 * 8 * 4);
        // The kept image holds nothing of the smaller render in between.
        assert_eq!(a.rgba, c.rgba);
    }

    #[test]
    fn bad_paths_are_errors_not_panics() {
        let d = tempfile::tempdir().unwrap();
        assert!(open(&d.path().join("missing"), 0, None).is_err());
        assert!(open(d.path(), 0, None).is_err(), "an empty folder is not a scene");
        let bad = d.path().join("bad.ngp");
        std::fs::write(&bad, b"NGPSNAP\0garbage").unwrap();
        let e = open(&bad, 0, None).err().unwrap();
        assert!(format!("{e:#}").contains("bad.ngp"), "{e:#}");
    }
}
