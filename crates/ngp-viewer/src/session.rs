//! The viewer's background threads: a loader that becomes the training
//! thread, and a progressive render thread. The UI talks to them through
//! atomics, a "latest model" slot and channels, and never waits on them.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ngp_core::config::{ImageConfig, SdfConfig};
use ngp_core::image_io::LinearImage;
use ngp_core::image_trainer::ImageTrainer;
use ngp_core::mesh::Mesh;
use ngp_core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp_core::nerf::scene::Scene;
use ngp_core::nerf::trainer::NerfTrainer;
use ngp_core::progress::{Budget, Progress};
use ngp_core::sdf::SdfTrainer;

use crate::render::{Chain, MAX_TILE, MIN_TILE, Rendered, TrainingViews, ViewModel, ViewSpec};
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
}

impl Shared {
    pub fn latest(&self) -> Option<Arc<ViewModel>> {
        self.latest.lock().unwrap().clone()
    }

    pub fn publish(&self, m: ViewModel) {
        *self.latest.lock().unwrap() = Some(Arc::new(m));
        self.model_version.fetch_add(1, Ordering::SeqCst);
    }
}

enum Trainer {
    Image(Box<ImageTrainer>),
    Nerf(Box<NerfTrainer>),
    Sdf(Box<SdfTrainer>),
}

impl Trainer {
    fn model(&self) -> ViewModel {
        match self {
            Trainer::Image(t) => ViewModel::Image(t.model.clone()),
            Trainer::Nerf(t) => ViewModel::Nerf(Box::new(t.model.clone())),
            Trainer::Sdf(t) => ViewModel::Sdf(t.model.clone()),
        }
    }

    fn step(&self) -> u32 {
        match self {
            Trainer::Image(t) => t.model.step,
            Trainer::Nerf(t) => t.model.step,
            Trainer::Sdf(t) => t.model.step,
        }
    }

    /// One step through the trainer's own `train` (the progress stream the CLI reads).
    fn train_one(&mut self) -> TrainReport {
        let budget = Budget { steps: Some(1), seconds: None };
        let mut out = None;
        match self {
            Trainer::Image(t) => t.train(budget, 1, &mut |p, _| out = Some((p.clone(), String::new()))),
            Trainer::Nerf(t) => t.train(budget, 1, &mut |p, st, t| {
                let extra = format!(
                    "{} rays/step, {:.1} samples/ray, occupancy {:.1}%",
                    st.rays,
                    st.samples_used as f64 / st.rays.max(1) as f64,
                    t.model.grid.occupancy() * 100.0
                );
                out = Some((p.clone(), extra));
            }),
            Trainer::Sdf(t) => {
                t.train(budget, 1, &mut |p, _| out = Some((p.clone(), format!("IoU {:.3}", p.iou.unwrap_or(f64::NAN)))))
            }
        }
        let (progress, extra) = out.expect("train reports at the end of its budget");
        TrainReport { progress, extra }
    }

    fn save(&self, path: &Path) -> Result<()> {
        let snap = match self {
            Trainer::Image(t) => t.model.to_snapshot(Some(&t.adam)),
            Trainer::Nerf(t) => t.model.to_snapshot(Some(&t.adam)),
            Trainer::Sdf(t) => t.model.to_snapshot(Some(&t.adam)),
        };
        snap.save(path)?;
        Ok(())
    }
}

/// What a path is, by its shape.
fn open(path: &Path, seed: u64) -> Result<(Option<Trainer>, Option<ViewModel>, String, TrainingViews)> {
    if path.is_dir() {
        let scene = Scene::load(path, "train").with_context(|| format!("{}: not a NeRF scene", path.display()))?;
        let frame = SceneFrame {
            aabb_scale: scene.aabb_scale,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: scene.has_alpha,
        };
        let model = NerfModel::new(NerfConfig::for_aabb_scale(scene.aabb_scale), frame, seed)?;
        let desc = format!(
            "NeRF scene {}: {} training views {}x{}, training from step 0",
            path.display(),
            scene.frames.len(),
            scene.images[0].width,
            scene.images[0].height
        );
        let views = TrainingViews { frames: scene.frames.clone(), images: scene.images.clone() };
        return Ok((Some(Trainer::Nerf(Box::new(NerfTrainer::new(model, scene, seed)))), None, desc, views));
    }
    if !path.exists() {
        bail!("{}: no such file or folder", path.display());
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "obj" | "gltf" | "glb" => {
            let mesh = Mesh::load(path)?;
            let t = SdfTrainer::new(SdfConfig::default(), &mesh, seed)?;
            let desc = format!("SDF of {} ({} triangles), training from step 0", path.display(), mesh.triangles.len());
            Ok((Some(Trainer::Sdf(Box::new(t))), None, desc, TrainingViews::default()))
        }
        "png" | "jpg" | "jpeg" | "exr" => {
            let img = LinearImage::load(path)?;
            let desc = format!("image {} ({}x{}), training from step 0", path.display(), img.width, img.height);
            let t = ImageTrainer::new(ImageConfig::default(), img, seed)?;
            Ok((Some(Trainer::Image(Box::new(t))), None, desc, TrainingViews::default()))
        }
        _ => {
            let m = ViewModel::load(path)?;
            let desc = format!("{} snapshot {} (step {})", m.kind(), path.display(), m.step());
            Ok((None, Some(m), desc, TrainingViews::default()))
        }
    }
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
            let (trainer, model, description, views) = match open(&path, seed) {
                Ok(x) => x,
                Err(e) => return send(Msg::Error(format!("{e:#}"))),
            };
            let trains = trainer.is_some();
            send(Msg::Loaded { description, views: Arc::new(views), trains });
            let Some(mut trainer) = trainer else {
                shared.publish(model.expect("a snapshot when nothing trains"));
                wake();
                return;
            };
            shared.publish(trainer.model());
            shared.training.store(true, Ordering::SeqCst);
            let mut last_publish = Instant::now();
            while !shared.stop.load(Ordering::SeqCst) {
                loop {
                    match commands.try_recv() {
                        Ok(Command::SaveSnapshot(p)) => match trainer.save(&p) {
                            Ok(()) => send(Msg::Info(format!("saved {} (step {})", p.display(), trainer.step()))),
                            Err(e) => send(Msg::Error(format!("save snapshot: {e:#}"))),
                        },
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => return,
                    }
                }
                let max = shared.max_steps.load(Ordering::SeqCst);
                if shared.paused.load(Ordering::SeqCst) || (max > 0 && trainer.step() >= max) {
                    shared.training.store(false, Ordering::SeqCst);
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                shared.training.store(true, Ordering::SeqCst);
                // One step per turn on the machine (the time split).
                let Some(lease) = shared.arbiter.acquire(Party::Train, Duration::from_millis(50)) else { continue };
                let t = Instant::now();
                let report = trainer.train_one();
                let dt = t.elapsed();
                if std::env::var_os("NGP_VIEWER_DEBUG").is_some() {
                    eprintln!("train step {} in {:.0} ms", report.progress.step, dt.as_secs_f64() * 1e3);
                }
                shared.trained_step.store(trainer.step(), Ordering::SeqCst);
                // Publish the model for the renderer: every step at first, then a few times a second.
                let every = if trainer.step() < 32 { 0.0 } else { 0.4 };
                if last_publish.elapsed().as_secs_f64() >= every || (max > 0 && trainer.step() >= max) {
                    shared.publish(trainer.model());
                    last_publish = Instant::now();
                }
                drop(lease);
                send(Msg::Progress(report));
            }
            shared.training.store(false, Ordering::SeqCst);
        })
        .expect("spawn training thread");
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
/// A chain whose rest would take longer than this restarts on a newer model.
const STALE_SECONDS: f64 = 4.0;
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

/// Spawns the progressive render thread. It refines a [`Chain`] pass by
/// pass, one tile per turn on the machine; a camera (or mode, or size)
/// change drops the chain at once and starts a new one at the coarsest
/// pass, every pass shown; a newer model version starts a new chain once
/// the current one is done, whose passes are shown only from the
/// resolution already on screen (a preview never turns coarser).
pub fn spawn_renderer(
    shared: Arc<Shared>,
    slot: Arc<RenderSlot>,
    views: Arc<Mutex<Arc<TrainingViews>>>,
    tx: Sender<RenderDone>,
    wake: impl Fn() + Send + 'static,
) {
    std::thread::Builder::new()
        .name("ngp-render".into())
        .spawn(move || {
            let debug = std::env::var_os("NGP_VIEWER_DEBUG").is_some();
            let mut chain: Option<Live> = None;
            // (generation, width, since) of the image on screen.
            let mut shown: Option<(u64, u32, Instant)> = None;
            let mut sec_per_ray = 2e-5f64;
            loop {
                if shared.stop.load(Ordering::SeqCst) {
                    return;
                }
                let (req, gen_, moving) = {
                    let s = slot.state.lock().unwrap();
                    (s.0.clone(), s.1, s.2)
                };
                let idle = |slot: &RenderSlot| {
                    let s = slot.state.lock().unwrap();
                    drop(slot.cv.wait_timeout(s, Duration::from_millis(50)).unwrap());
                };
                let (Some(req), Some(model)) = (req, shared.latest()) else {
                    idle(&slot);
                    continue;
                };
                let mv = shared.model_version.load(Ordering::SeqCst);
                let target = target_size(&req, shared.training.load(Ordering::SeqCst));
                let restart = match &chain {
                    None => true,
                    // A new view: drop the chain, unless its first pass is
                    // under way (so something shows while the camera moves).
                    Some(l) if l.generation != gen_ => {
                        l.chain.pass > 0 || l.chain.pending() == l.chain.passes_first_len()
                    }
                    Some(l) if l.chain.finished() => !moving && (l.version != mv || l.size != target),
                    // A newer model, and this chain's model would hold the
                    // machine for long: early in training (before the grid
                    // has pruned empty space) a full chain costs tens of seconds.
                    Some(l) => l.version != mv && l.chain.remaining() as f64 * sec_per_ray > STALE_SECONDS,
                };
                let views = views.lock().unwrap().clone();
                if restart {
                    let c = Chain::new(model, req.spec, target.0, target.1, COARSEST, &views);
                    chain = Some(Live { chain: c, generation: gen_, version: mv, size: target, seconds: 0.0 });
                }
                let Some(Live { chain: c, seconds: secs, .. }) = chain.as_mut().filter(|l| !l.chain.finished()) else {
                    idle(&slot);
                    continue;
                };
                let Some(lease) = shared.arbiter.acquire(Party::Render, Duration::from_millis(50)) else { continue };
                let n = ((TILE_SECONDS / sec_per_ray) as usize).clamp(MIN_TILE, MAX_TILE);
                let rays = c.pending().min(n);
                let t = Instant::now();
                let out = c.work(n, &views);
                let dt = t.elapsed().as_secs_f64();
                drop(lease);
                *secs += dt;
                if rays >= MIN_TILE {
                    sec_per_ray = 0.5 * sec_per_ray + 0.5 * dt / rays as f64;
                }
                let Some((image, pass)) = out else { continue };
                if debug {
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
                let show = match shown {
                    Some((g, w, since)) => {
                        g != gen_ || image.width >= w || since.elapsed().as_secs_f64() > SHOWN_MAX_AGE
                    }
                    None => true,
                };
                if !show {
                    continue;
                }
                shown = Some((gen_, image.width, Instant::now()));
                let level = match (c.finished(), target == req.viewport) {
                    (false, _) => 0,
                    (true, false) => 1,
                    (true, true) => 2,
                };
                let done = RenderDone {
                    image,
                    level,
                    stride: pass.stride,
                    seconds: *secs,
                    samples: c.samples,
                    generation: gen_,
                };
                if tx.send(done).is_err() {
                    return;
                }
                wake();
            }
        })
        .expect("spawn render thread");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_caps_the_longest_side() {
        assert_eq!(scaled((1000, 500), 256), (256, 128));
        assert_eq!(scaled((100, 50), 256), (100, 50));
        assert_eq!(scaled((0, 0), 256), (1, 1));
    }

    #[test]
    fn bad_paths_are_errors_not_panics() {
        let d = tempfile::tempdir().unwrap();
        assert!(open(&d.path().join("missing"), 0).is_err());
        assert!(open(d.path(), 0).is_err(), "an empty folder is not a scene");
        let bad = d.path().join("bad.ngp");
        std::fs::write(&bad, b"NGPSNAP\0garbage").unwrap();
        let e = open(&bad, 0).err().unwrap();
        assert!(format!("{e:#}").contains("bad.ngp"), "{e:#}");
    }
}
