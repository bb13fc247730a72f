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

use crate::render::{Rendered, TrainingViews, ViewModel, ViewSpec, render};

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
    /// Training's share of the machine in percent (100: never yields).
    pub train_share: AtomicU32,
    /// Stop training after this many steps (0: never).
    pub max_steps: AtomicU32,
    pub training: AtomicBool,
    pub rendering: AtomicBool,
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
            let send = |m: Msg| {
                let _ = tx.send(m);
                wake();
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
                let t = Instant::now();
                let report = trainer.train_one();
                let dt = t.elapsed();
                if std::env::var_os("NGP_VIEWER_DEBUG").is_some() {
                    eprintln!("train step {} in {:.0} ms", report.progress.step, dt.as_secs_f64() * 1e3);
                }
                // Publish the model for the renderer: every step at first, then a few times a second.
                let every = if trainer.step() < 32 { 0.0 } else { 0.4 };
                if last_publish.elapsed().as_secs_f64() >= every || (max > 0 && trainer.step() >= max) {
                    shared.publish(trainer.model());
                    last_publish = Instant::now();
                }
                send(Msg::Progress(report));
                // Time split: yield the machine to the renderer when it has work.
                let share = shared.train_share.load(Ordering::SeqCst).clamp(5, 100) as f64 / 100.0;
                if share < 1.0 && shared.rendering.load(Ordering::SeqCst) {
                    std::thread::sleep(dt.mul_f64((1.0 - share) / share));
                }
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

/// A finished render and how it was made.
pub struct RenderDone {
    pub image: Rendered,
    /// 0: coarse (moving), 1: preview, 2: full viewport.
    pub level: u8,
    pub seconds: f64,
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

/// Longest side of renders while the camera moves.
pub const COARSE: u32 = 96;

/// Spawns the progressive render thread: coarse while the camera moves,
/// the preview size when it stops or the model changes, the full viewport
/// when training pauses (or always, if asked).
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
            // Its own rayon pool: in the shared global pool, the trainer's
            // jobs would queue behind a whole frame's tasks (rayon prefers
            // local work); two pools let the OS time-share the cores.
            let n = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2);
            // (If it cannot be built, render in the global pool.)
            let pool =
                rayon::ThreadPoolBuilder::new().num_threads(n).thread_name(|i| format!("ngp-render-{i}")).build().ok();
            // (generation, model version, level) of the last render.
            let mut done: Option<(u64, u64, u8)> = None;
            loop {
                if shared.stop.load(Ordering::SeqCst) {
                    return;
                }
                let (req, gen_, moving) = {
                    let s = slot.state.lock().unwrap();
                    let s = slot.cv.wait_timeout(s, Duration::from_millis(50)).unwrap().0;
                    (s.0.clone(), s.1, s.2)
                };
                let (Some(req), Some(model)) = (req, shared.latest()) else { continue };
                let mv = shared.model_version.load(Ordering::SeqCst);
                let training = shared.training.load(Ordering::SeqCst);
                let max_level = if training && !req.refine_while_training { 1 } else { 2 };
                let level = match done {
                    Some((g, _, _)) if g != gen_ => 0,
                    None => 0,
                    Some(_) if moving => continue,
                    Some((_, m, l)) if m != mv => l.clamp(1, max_level),
                    Some((_, _, l)) if l < max_level => l + 1,
                    Some(_) => continue,
                };
                let size = match level {
                    0 => scaled(req.viewport, COARSE.min(req.preview)),
                    1 => scaled(req.viewport, req.preview),
                    _ => req.viewport,
                };
                shared.rendering.store(true, Ordering::SeqCst);
                let t = Instant::now();
                let views = views.lock().unwrap().clone();
                let job = || render(&model, &req.spec, size.0, size.1, &views);
                let image = match &pool {
                    Some(p) => p.install(job),
                    None => job(),
                };
                let seconds = t.elapsed().as_secs_f64();
                if std::env::var_os("NGP_VIEWER_DEBUG").is_some() {
                    eprintln!("render level {level} {}x{} in {:.0} ms", size.0, size.1, seconds * 1e3);
                }
                shared.rendering.store(false, Ordering::SeqCst);
                done = Some((gen_, mv, level));
                if tx.send(RenderDone { image, level, seconds, generation: gen_ }).is_err() {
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
