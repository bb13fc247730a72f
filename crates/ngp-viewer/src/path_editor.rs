//! The viewer's camera-path editor: keyframes taken from the current view,
//! reordered and deleted, each with its field of view; a smooth path
//! through them (`ngp::core::nerf::keyframes`: Catmull-Rom, optionally at
//! constant speed) played back in the window; saved and loaded as
//! nerfstudio camera-path JSON, which `ngp render --camera-path FILE
//! --video out.mp4` renders; "Render video" renders it from the window
//! (on a worker thread, the CPU path, through ffmpeg), with a progress bar.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use eframe::egui;
use ngp::core::nerf::keyframes::{self, Keyframe, PathTiming};
use ngp::core::nerf::model::SceneFrame;

/// The editor's state.
pub struct PathEditor {
    /// The keyframes, in path order (unit-cube frame).
    pub keys: Vec<Keyframe>,
    /// Length, frame rate and speed rule.
    pub timing: PathTiming,
    /// The camera-path file to save to and load from.
    pub file: String,
    /// Render size written into the file.
    pub size: (u32, u32),
    /// When playback started and the path's frames, while it runs.
    playing: Option<(Instant, Vec<Keyframe>)>,
    /// The last save or load's outcome.
    pub status: Option<String>,
    /// The video being rendered, if any.
    video: Option<VideoJob>,
}

/// A video rendering on a worker thread.
struct VideoJob {
    done: Arc<AtomicU64>,
    total: u64,
    cancel: Arc<AtomicBool>,
    result: Arc<Mutex<Option<Result<String, String>>>>,
}

/// Renders `keys`' path with `model` (CPU) into `out` through ffmpeg,
/// counting frames in `done`; stops early when `cancel` is set.
fn render_video(
    model: &ngp::core::nerf::model::NerfModel,
    keys: &[Keyframe],
    t: &PathTiming,
    size: (u32, u32),
    out: &Path,
    done: &AtomicU64,
    cancel: &AtomicBool,
) -> Result<String, String> {
    let (w, h) = size;
    ngp::video::check(out, w, h).map_err(|e| e.to_string())?;
    let mut video = ngp::video::VideoWriter::start(out, w, h, t.fps).map_err(|e| e.to_string())?;
    let bg = if model.frame.has_alpha { [1.0; 3] } else { [0.0; 3] };
    for (i, k) in keyframes::interpolate(keys, t.frames(), t.constant_speed).iter().enumerate() {
        if cancel.load(Ordering::SeqCst) {
            return Err("video cancelled; nothing written".into());
        }
        let intr = ngp::core::nerf::scene::Intrinsics::pinhole(w, h, crate::camera::focal(h, k.fov_y_deg));
        let frame = ngp::core::nerf::scene::Frame { name: format!("frame_{i:05}"), c2w: k.c2w, intrinsics: intr };
        let view = model.render_view_with(&frame, &intr, bg, ngp::core::nerf::occupancy::MIN_TRANSMITTANCE);
        video.push(&view.rgb).map_err(|e| e.to_string())?;
        done.store(i as u64 + 1, Ordering::SeqCst);
    }
    let path = video.finish().map_err(|e| e.to_string())?;
    Ok(format!("wrote {} ({} frames of {w}x{h})", path.display(), t.frames()))
}

impl PathEditor {
    /// An empty path saved to `file`.
    pub fn new(file: String) -> Self {
        Self {
            keys: Vec::new(),
            timing: PathTiming { seconds: 6.0, fps: 24.0, constant_speed: true },
            file,
            size: (960, 540),
            playing: None,
            status: None,
            video: None,
        }
    }

    /// Starts rendering the path to a video beside the path file (`.mp4`).
    fn start_video(&mut self, model: Arc<crate::render::ViewModel>, ctx: &egui::Context) {
        let out = PathBuf::from(self.file.trim()).with_extension("mp4");
        let job = VideoJob {
            done: Arc::new(AtomicU64::new(0)),
            total: self.timing.frames() as u64,
            cancel: Arc::new(AtomicBool::new(false)),
            result: Arc::new(Mutex::new(None)),
        };
        let (done, cancel, result) = (job.done.clone(), job.cancel.clone(), job.result.clone());
        let (keys, timing, size, ctx) = (self.keys.clone(), self.timing, self.size, ctx.clone());
        std::thread::spawn(move || {
            let r = match model.as_ref() {
                crate::render::ViewModel::Nerf(m) => render_video(m, &keys, &timing, size, &out, &done, &cancel),
                _ => Err("only NeRF models render camera paths".into()),
            };
            *result.lock().expect("not poisoned") = Some(r);
            ctx.request_repaint();
        });
        self.video = Some(job);
    }

    /// The video job's progress bar, cancel button and outcome.
    fn video_ui(&mut self, ui: &mut egui::Ui) {
        let Some(job) = &self.video else { return };
        let finished = job.result.lock().expect("not poisoned").take();
        if let Some(r) = finished {
            self.status = Some(r.unwrap_or_else(|e| format!("error: {e}")));
            self.video = None;
            return;
        }
        let done = job.done.load(Ordering::SeqCst);
        ui.horizontal(|ui| {
            let bar = egui::ProgressBar::new(done as f32 / job.total.max(1) as f32)
                .text(format!("{done}/{} frames", job.total));
            ui.add_sized([200.0, 18.0], bar);
            if ui.small_button("cancel").clicked() {
                job.cancel.store(true, Ordering::SeqCst);
            }
        });
        ui.ctx().request_repaint_after(std::time::Duration::from_millis(250));
    }

    /// Whether playback runs (the window repaints every frame meanwhile).
    pub fn is_playing(&self) -> bool {
        self.playing.is_some()
    }

    /// The pose of the playback now, if it runs; it stops at the path's end.
    pub fn playback(&mut self) -> Option<Keyframe> {
        let (start, path) = self.playing.as_ref()?;
        let t = start.elapsed().as_secs_f32();
        let i = ((t / self.timing.seconds.max(1e-3)) * (path.len() - 1) as f32).round() as usize;
        let pose = path.get(i.min(path.len() - 1)).copied();
        if t >= self.timing.seconds {
            self.playing = None;
        }
        pose
    }

    /// Starts playback: the path's frames are made once.
    fn play(&mut self) {
        let path = keyframes::interpolate(&self.keys, self.timing.frames(), self.timing.constant_speed);
        self.playing = Some((Instant::now(), path));
    }

    /// Saves the path to [`PathEditor::file`] (a temporary file, then renamed).
    pub fn save(&mut self, frame: &SceneFrame) -> Result<String, String> {
        if self.keys.is_empty() {
            return Err("the path has no keyframes".into());
        }
        let path = Path::new(self.file.trim());
        let v = keyframes::to_json(&self.keys, &self.timing, self.size.0, self.size.1, frame);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_string_pretty(&v).expect("serialisable");
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, path))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(format!("saved {} keyframes, {} frames to {}", self.keys.len(), self.timing.frames(), path.display()))
    }

    /// Loads [`PathEditor::file`].
    pub fn load(&mut self, frame: &SceneFrame) -> Result<String, String> {
        let path = Path::new(self.file.trim());
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let (keys, timing) = keyframes::from_json(&text, path, frame).map_err(|e| e.to_string())?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        let side = |k: &str| v.get(k).and_then(|x| x.as_u64()).map(|x| x as u32);
        if let (Some(w), Some(h)) = (side("render_width"), side("render_height")) {
            self.size = (w, h);
        }
        let n = keys.len();
        (self.keys, self.timing) = (keys, timing);
        Ok(format!("loaded {n} keyframes from {}", path.display()))
    }

    /// The editor's panel; `current` is the view shown now. Returns a pose
    /// to show (a keyframe picked, or the playback's first pose).
    pub fn ui(
        &mut self,
        ui: &mut egui::Ui,
        current: Keyframe,
        frame: Option<&SceneFrame>,
        model: Option<Arc<crate::render::ViewModel>>,
    ) -> Option<Keyframe> {
        let mut show = None;
        ui.horizontal_wrapped(|ui| {
            if ui.button("Add keyframe").on_hover_text("the current view").clicked() {
                self.keys.push(current);
            }
            let label = if self.is_playing() { "Stop" } else { "Play" };
            if ui.add_enabled(!self.keys.is_empty(), egui::Button::new(label)).clicked() {
                if self.is_playing() {
                    self.playing = None;
                } else {
                    self.play();
                }
            }
            if ui.add_enabled(!self.keys.is_empty(), egui::Button::new("Clear")).clicked() {
                self.keys.clear();
                self.playing = None;
            }
        });
        let (mut up, mut down, mut delete) = (None, None, None);
        for (i, k) in self.keys.iter_mut().enumerate() {
            ui.horizontal(|ui| {
                if ui.small_button(format!("{}", i + 1)).on_hover_text("show this keyframe").clicked() {
                    show = Some(*k);
                }
                ui.add(egui::DragValue::new(&mut k.fov_y_deg).range(5.0..=150.0).speed(0.5).suffix(" deg fov"));
                if ui.small_button("up").clicked() {
                    up = Some(i);
                }
                if ui.small_button("down").clicked() {
                    down = Some(i);
                }
                if ui.small_button("delete").clicked() {
                    delete = Some(i);
                }
            });
        }
        if let Some(i) = up.filter(|&i| i > 0) {
            self.keys.swap(i, i - 1);
        }
        if let Some(i) = down.filter(|&i| i + 1 < self.keys.len()) {
            self.keys.swap(i, i + 1);
        }
        if let Some(i) = delete {
            self.keys.remove(i);
        }
        ui.horizontal(|ui| {
            ui.add(egui::DragValue::new(&mut self.timing.seconds).range(0.5..=600.0).speed(0.1).suffix(" s"));
            ui.add(egui::DragValue::new(&mut self.timing.fps).range(1.0..=120.0).speed(0.5).suffix(" fps"));
            ui.checkbox(&mut self.timing.constant_speed, "constant speed");
        });
        ui.horizontal(|ui| {
            ui.label("size");
            ui.add(egui::DragValue::new(&mut self.size.0).range(16..=8192));
            ui.add(egui::DragValue::new(&mut self.size.1).range(16..=8192));
        });
        ui.horizontal(|ui| {
            ui.text_edit_singleline(&mut self.file);
        });
        ui.horizontal(|ui| {
            if let Some(f) = frame {
                if ui.button("Save path").clicked() {
                    self.status = Some(self.save(f).unwrap_or_else(|e| format!("error: {e}")));
                }
                if ui.button("Load path").clicked() {
                    self.status = Some(self.load(f).unwrap_or_else(|e| format!("error: {e}")));
                }
            }
        });
        let can_render = !self.keys.is_empty() && self.video.is_none();
        let hint = "the path file's name with .mp4 (H.264 through ffmpeg)";
        if let Some(m) = model.filter(|_| can_render)
            && ui.button("Render video").on_hover_text(hint).clicked()
        {
            self.start_video(m, ui.ctx());
        }
        self.video_ui(ui);
        if let Some(s) = &self.status {
            ui.label(s);
        }
        show
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(x: f32) -> Keyframe {
        Keyframe { c2w: [[1.0, 0.0, 0.0, x], [0.0, 1.0, 0.0, 0.5], [0.0, 0.0, 1.0, 1.5]], fov_y_deg: 40.0 }
    }

    #[test]
    fn a_saved_path_loads_back_and_plays() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("paths/orbit.json");
        let mut e = PathEditor::new(file.display().to_string());
        let frame = SceneFrame::default();
        assert!(e.save(&frame).is_err(), "an empty path is not saved");
        e.keys = vec![key(0.2), key(0.5), key(0.8)];
        e.timing = PathTiming { seconds: 1.0, fps: 10.0, constant_speed: false };
        e.size = (320, 180);
        e.save(&frame).unwrap();
        let mut f = PathEditor::new(file.display().to_string());
        f.load(&frame).unwrap();
        assert_eq!((f.keys.len(), f.timing, f.size), (3, e.timing, (320, 180)));
        f.play();
        let first = f.playback().unwrap();
        assert!((first.c2w[0][3] - 0.2).abs() < 1e-4, "{first:?}");
        // The file is a camera path `ngp render --camera-path` reads.
        let p = ngp::core::nerf::camera_path::load(&file, &frame).unwrap();
        assert_eq!(p.views.len(), 10);
    }

    #[test]
    fn the_path_renders_to_a_video() {
        if std::process::Command::new(ngp::video::FFMPEG).arg("-version").output().is_err() {
            assert!(std::env::var("NGP_REQUIRE_COLMAP").is_err(), "CI installs ffmpeg");
            return eprintln!("skipped: no ffmpeg");
        }
        use ngp::core::nerf::model::{NerfConfig, NerfModel};
        let model = NerfModel::new(NerfConfig::for_aabb_scale(1.0), SceneFrame::default(), 0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("v/path.mp4");
        let t = PathTiming { seconds: 1.0, fps: 4.0, constant_speed: true };
        let (done, cancel) = (AtomicU64::new(0), AtomicBool::new(false));
        let msg = render_video(&model, &[key(0.2), key(0.8)], &t, (32, 16), &out, &done, &cancel).unwrap();
        assert!(out.is_file() && msg.contains("4 frames"), "{msg}");
        assert_eq!(done.load(Ordering::SeqCst), 4);
        // Odd sizes are refused before anything is rendered; a cancelled job writes nothing.
        assert!(render_video(&model, &[key(0.2)], &t, (31, 16), &out, &done, &cancel).is_err());
        cancel.store(true, Ordering::SeqCst);
        let other = dir.path().join("c.mp4");
        assert!(render_video(&model, &[key(0.2)], &t, (32, 16), &other, &done, &cancel).is_err());
        assert!(!other.exists() && !dir.path().join(".c.mp4.tmp").exists());
    }
}
