//! The eframe app: side panel, view with camera input and frustums,
//! texture upload of finished renders, headless screenshot and stats.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use eframe::{egui, egui_wgpu, wgpu};
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};
use glam::Vec3;
use ngp::gpu::GpuContext;

use crate::ViewArgs;
use crate::camera::{FRUSTUM_EDGES, OrbitCamera, UpAxis, fov_y_deg, frustum};
use crate::instrument::{Bench, ReportCtx, Screenshot, Shown};
use crate::render::{Mode, TrainingViews, ViewSpec, render, save_png};
use crate::session::{Command, Msg, RenderDone, RenderRequest, Shared, spawn_renderer, spawn_session};

/// Per-session state (replaced by "open").
struct Session {
    shared: Arc<Shared>,
    views: Arc<Mutex<Arc<TrainingViews>>>,
    msgs: Receiver<Msg>,
    renders: Receiver<RenderDone>,
    commands: Sender<Command>,
    /// For background jobs' results.
    tx: Sender<Msg>,
    description: String,
    trains: bool,
    /// (step, loss, psnr) history.
    history: Vec<[f64; 3]>,
    last: Option<crate::session::TrainReport>,
    /// Steps/s over a sliding window: (time, step).
    rate: std::collections::VecDeque<(Instant, u32)>,
    kind: Option<&'static str>,
}

impl Session {
    /// Steps/s over the sliding window.
    fn steps_per_s(&self) -> f64 {
        match (self.rate.front(), self.rate.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => (b.1 - a.1) as f64 / (b.0 - a.0).as_secs_f64(),
            _ => 0.0,
        }
    }

    /// The last training report: step, rates, loss, PSNR and learning rate,
    /// then the primitive's extra line.
    fn stats(&self, ui: &mut egui::Ui) {
        let steps_per_s = self.steps_per_s();
        let Some(r) = &self.last else { return };
        let p = &r.progress;
        egui::Grid::new("stats").num_columns(2).show(ui, |ui| {
            ui.label("step");
            ui.label(p.step.to_string());
            ui.end_row();
            ui.label("steps/s");
            ui.label(format!("{steps_per_s:.2}"));
            ui.end_row();
            ui.label("samples/s");
            ui.label(format!("{:.2} M", p.samples_per_sec / 1e6));
            ui.end_row();
            ui.label("loss");
            ui.label(format!("{:.5}", p.loss));
            ui.end_row();
            if p.psnr.is_finite() {
                ui.label("PSNR (batch)");
                ui.label(format!("{:.2} dB", p.psnr));
                ui.end_row();
            }
            ui.label("learning rate");
            ui.label(format!("{:.2e}", p.learning_rate));
            ui.end_row();
        });
        if !r.extra.is_empty() {
            ui.label(&r.extra);
        }
    }

    /// Plots of the loss (log10) and, where known, the PSNR over the steps.
    fn plots(&self, ui: &mut egui::Ui) {
        let loss: Vec<[f64; 2]> = self.history.iter().filter(|h| h[1] > 0.0).map(|h| [h[0], h[1].log10()]).collect();
        let psnr: Vec<[f64; 2]> = self.history.iter().filter(|h| h[2].is_finite()).map(|h| [h[0], h[2]]).collect();
        ui.label("log10 loss");
        egui_plot::Plot::new("loss").height(90.0).allow_scroll(false).allow_zoom(false).show(ui, |p| {
            p.line(egui_plot::Line::new("log10 loss", loss));
        });
        if !psnr.is_empty() {
            ui.label("PSNR (dB)");
            egui_plot::Plot::new("psnr").height(90.0).allow_scroll(false).allow_zoom(false).show(ui, |p| {
                p.line(egui_plot::Line::new("PSNR", psnr));
            });
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.slot.wake();
    }
}

pub struct App {
    args: ViewArgs,
    session: Option<Session>,
    errors: Vec<String>,
    infos: Vec<String>,
    camera: OrbitCamera,
    up_axis: Option<UpAxis>,
    training_view: Option<usize>,
    mode: Mode,
    preview: u32,
    refine_while_training: bool,
    train_share: u32,
    show_frustums: bool,
    texture: Option<egui::TextureHandle>,
    /// The GPU path's device (shared with the window), if in use.
    gpu: Option<GpuContext>,
    /// The display image on the device shown instead of `texture` (GPU path).
    gpu_frame: Option<(wgpu::Buffer, u32, u32)>,
    shown: Option<(u32, u8, f64, Option<String>)>,
    last_motion: Option<Instant>,
    open_path: String,
    out_dir: String,
    /// Preview (level >= 1) arrival times, for updates/s.
    preview_times: std::collections::VecDeque<Instant>,
    ui_ms: std::collections::VecDeque<f64>,
    started: Instant,
    /// `--bench-seconds` measurements.
    bench: Bench,
    /// `--screenshot`.
    screenshot: Screenshot,
    viewport_px: (u32, u32),
    /// `--training-view`: applied once the scene is loaded.
    pending_snap: Option<usize>,
    /// Training / rendering fractions of the wall time over the last 3 s.
    split_measured: Option<[f64; 2]>,
    split_hist: std::collections::VecDeque<(Instant, [f64; 2])>,
    /// The camera-path editor (NeRF scenes and snapshots).
    path: crate::path_editor::PathEditor,
    /// `--camera-path`: loaded into the editor once a NeRF model is shown.
    pending_path: Option<PathBuf>,
    /// The crop box editor (NeRF models).
    crop: crate::crop_editor::CropEditor,
    /// `--crop`: applied once a NeRF model is shown (`Some(None)`: `none`).
    pending_crop: Option<Option<ngp::core::nerf::crop::CropBox>>,
}

impl App {
    pub fn new(args: ViewArgs, ctx: &egui::Context, wgpu: Option<&egui_wgpu::RenderState>) -> Self {
        let (gpu, gpu_error) = match crate::gpu::gpu_path(args.device, wgpu) {
            Ok(g) => (g, None),
            Err(e) => (None, Some(e)),
        };
        let mut app = Self {
            gpu,
            gpu_frame: None,
            mode: args.mode.as_deref().and_then(Mode::parse).unwrap_or(Mode::Colour),
            preview: args.preview,
            refine_while_training: false,
            train_share: args.train_share,
            show_frustums: !args.hide_frustums,
            session: None,
            errors: Vec::new(),
            infos: Vec::new(),
            camera: OrbitCamera::home(UpAxis::Z),
            up_axis: None,
            training_view: None,
            texture: None,
            shown: None,
            last_motion: None,
            open_path: String::new(),
            out_dir: args.out.display().to_string(),
            preview_times: Default::default(),
            ui_ms: Default::default(),
            started: Instant::now(),
            bench: Bench::new(args.bench_orbit),
            screenshot: Screenshot::default(),
            viewport_px: (1, 1),
            pending_snap: args.training_view,
            split_measured: None,
            split_hist: Default::default(),
            path: crate::path_editor::PathEditor::new(args.out.join("camera_path.json").display().to_string()),
            pending_path: args.camera_path.clone(),
            crop: Default::default(),
            pending_crop: None,
            args,
        };
        match app.args.crop.as_deref().map(ngp::core::nerf::crop::CropBox::parse_option).transpose() {
            Ok(c) => app.pending_crop = c,
            Err(e) => app.errors.push(e.to_string()),
        }
        if let Some(e) = gpu_error {
            app.errors.push(e);
            return app;
        }
        if let Some(p) = app.args.input.clone() {
            app.open(p, ctx);
        }
        app
    }

    fn open(&mut self, path: PathBuf, ctx: &egui::Context) {
        self.session = None; // stops the old threads
        self.texture = None;
        self.gpu_frame = None;
        self.shown = None;
        self.up_axis = None;
        self.training_view = None;
        self.crop = Default::default();
        self.errors.clear();
        let shared = Arc::new(Shared::default());
        *shared.gpu.lock().unwrap() = self.gpu.clone();
        shared.arbiter.set_share(self.train_share as f64 / 100.0);
        shared.max_steps.store(self.args.max_steps.unwrap_or(0), Ordering::SeqCst);
        if let Some(c) = self.pending_crop {
            shared.preset_crop(c);
        }
        let views: Arc<Mutex<Arc<TrainingViews>>> = Default::default();
        let (tx, msgs) = channel();
        let (ctx_tx, commands) = channel();
        let (rtx, renders) = channel();
        let c1 = ctx.clone();
        let jobs_tx = tx.clone();
        spawn_session(path.clone(), self.args.seed, shared.clone(), tx, commands, move || c1.request_repaint());
        let c2 = ctx.clone();
        // A new render repaints once: egui's request_repaint() paints two
        // frames (each one shaded on the CPU under lavapipe), a delayed
        // request only one.
        let once = std::time::Duration::from_millis(1);
        spawn_renderer(shared.clone(), views.clone(), rtx, move || c2.request_repaint_after(once));
        self.open_path = path.display().to_string();
        self.session = Some(Session {
            shared,
            views,
            msgs,
            renders,
            commands: ctx_tx,
            tx: jobs_tx,
            description: "loading…".into(),
            trains: false,
            history: Vec::new(),
            last: None,
            rate: Default::default(),
            kind: None,
        });
    }

    /// Drains the channels (never blocks).
    fn poll(&mut self, ctx: &egui::Context) {
        let Some(s) = &mut self.session else { return };
        while let Ok(m) = s.msgs.try_recv() {
            match m {
                Msg::Loaded { description, views, trains } => {
                    s.description = description;
                    s.trains = trains;
                    *s.views.lock().unwrap() = views;
                }
                Msg::Progress(r) => {
                    let p = &r.progress;
                    s.history.push([p.step as f64, p.loss, p.psnr]);
                    s.rate.push_back((Instant::now(), p.step));
                    while s.rate.len() > 2 && s.rate.front().unwrap().0.elapsed().as_secs_f64() > 3.0 {
                        s.rate.pop_front();
                    }
                    s.last = Some(r);
                }
                Msg::Info(i) => self.infos.push(i),
                Msg::Error(e) => {
                    if s.shared.latest().is_none() {
                        s.description = "could not open (see the error above)".into();
                    }
                    self.errors.push(e)
                }
            }
        }
        if self.up_axis.is_none()
            && let Some(m) = s.shared.latest()
        {
            s.kind = Some(m.kind());
            self.up_axis = Some(m.up_axis());
            self.camera = OrbitCamera::home(m.up_axis());
            if !m.modes().contains(&self.mode) {
                self.mode = Mode::Colour;
            }
        }
        let mut newest = None;
        while let Ok(r) = s.renders.try_recv() {
            newest = Some(r);
        }
        if let Some(r) = newest {
            if let Some(buffer) = r.gpu.clone() {
                self.gpu_frame = Some((buffer, r.image.width, r.image.height));
            } else {
                self.gpu_frame = None;
                let img = egui::ColorImage::from_rgba_unmultiplied(
                    [r.image.width as usize, r.image.height as usize],
                    &r.image.rgba,
                );
                let opts = egui::TextureOptions::LINEAR;
                match &mut self.texture {
                    Some(t) => t.set(img, opts),
                    None => self.texture = Some(ctx.load_texture("ngp-view", img, opts)),
                }
            }
            let shown = Shown {
                at_s: self.started.elapsed().as_secs_f64(),
                size: (r.image.width, r.image.height),
                step: r.image.step,
                level: r.level,
                trained: s.shared.trained_step.load(Ordering::SeqCst),
                busy: s.shared.arbiter.busy(),
            };
            self.bench.on_image(&shown, self.args.bench_after_steps);
            if r.level >= 1 {
                self.preview_times.push_back(Instant::now());
            }
            self.shown = Some((r.image.step, r.level, r.seconds, r.image.note));
        }
        while self.preview_times.len() > 1 && self.preview_times.front().unwrap().elapsed().as_secs_f64() > 3.0 {
            self.preview_times.pop_front();
        }
        let busy = s.shared.arbiter.busy();
        self.split_hist.push_back((Instant::now(), busy));
        while self.split_hist.len() > 2 && self.split_hist.front().unwrap().0.elapsed().as_secs_f64() > 3.0 {
            self.split_hist.pop_front();
        }
        if let (Some(a), Some(b)) = (self.split_hist.front(), self.split_hist.back()) {
            let dt = (b.0 - a.0).as_secs_f64();
            if dt > 0.5 {
                self.split_measured = Some([(b.1[0] - a.1[0]) / dt, (b.1[1] - a.1[1]) / dt]);
            }
        }
        if self.up_axis.is_some()
            && let Some(i) = self.pending_snap
            && !self.views().frames.is_empty()
        {
            self.pending_snap = None;
            self.snap(i);
        }
    }

    fn views(&self) -> Arc<TrainingViews> {
        self.session.as_ref().map(|s| s.views.lock().unwrap().clone()).unwrap_or_default()
    }

    /// The side panel: open, training, device, render, shown image and output sections.
    fn side_panel(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        self.open_section(ui, ctx);
        let Some(s) = &self.session else {
            ui.label("Open a NeRF scene folder, a mesh, an image or a snapshot (.ngp).");
            return;
        };
        ui.label(&s.description);
        ui.separator();
        if s.trains {
            self.training_section(ui);
        }
        self.device_section(ui);
        ui.separator();
        self.render_section(ui);
        self.shown_section(ui);
        ui.separator();
        self.output_section(ui, ctx);
        ui.separator();
        self.path_section(ui);
        self.crop_section(ui);
        ui.label("drag: orbit · right/middle drag or shift: pan · scroll: zoom · WASD/QE: fly");
    }

    /// The side panel's top: the heading, the path to open and the errors.
    fn open_section(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        ui.heading("ngp viewer");
        ui.horizontal(|ui| {
            ui.add(
                egui::TextEdit::singleline(&mut self.open_path)
                    .desired_width(200.0)
                    .hint_text("scene folder or snapshot"),
            );
            if ui.button("Open").clicked() && !self.open_path.trim().is_empty() {
                let p = PathBuf::from(self.open_path.trim());
                self.open(p, ctx);
            }
        });
        for e in &self.errors {
            ui.colored_label(Color32::from_rgb(255, 90, 90), format!("error: {e}"));
        }
    }

    /// Training controls (pause, time split), the last report and the
    /// loss and PSNR plots.
    fn training_section(&mut self, ui: &mut egui::Ui) {
        let Some(s) = &self.session else { return };
        let paused = s.shared.paused.load(Ordering::SeqCst);
        ui.horizontal(|ui| {
            if ui.button(if paused { "Resume" } else { "Pause" }).clicked() {
                s.shared.paused.store(!paused, Ordering::SeqCst);
            }
            ui.label(if paused { "paused" } else { "training" });
        });
        if ui.add(egui::Slider::new(&mut self.train_share, 0..=100).text("% training (time split)")).changed() {
            s.shared.arbiter.set_share(self.train_share as f64 / 100.0);
        }
        if let Some(f) = self.split_measured {
            ui.label(format!("last 3 s: training {:.0}%, rendering {:.0}% of the time", f[0] * 100.0, f[1] * 100.0));
        }
        s.stats(ui);
        s.plots(ui);
    }

    /// The model's sampler, the machine it runs on and memory use.
    fn device_section(&self, ui: &mut egui::Ui) {
        let Some(s) = &self.session else { return };
        let sampler = match s.shared.latest().as_deref() {
            Some(crate::render::ViewModel::Nerf(m)) => match m.config.sampler {
                ngp::core::nerf::sampler::Sampler::Occupancy => "occupancy grid",
                ngp::core::nerf::sampler::Sampler::Uniform { .. } => "uniform",
                ngp::core::nerf::sampler::Sampler::Proposal(_) => "proposal network",
            },
            _ => "—",
        };
        ui.label(format!("sampler: {sampler}"));
        // A NeRF trained or loaded on the GPU path has a device model.
        let on_gpu = s.shared.gpu_model().is_some();
        match (&self.gpu, on_gpu) {
            (Some(g), true) => {
                ui.label(format!("device: GPU {} ({}), shared with the window", g.info.name, g.info.backend))
            }
            (Some(_), false) => ui.label(format!(
                "device: CPU (rayon, {} threads; the GPU path runs NeRF with the occupancy sampler)",
                ngp_core_threads()
            )),
            (None, _) => ui.label(format!("device: CPU (rayon, {} threads)", ngp_core_threads())),
        };
        ui.label(format!(
            "memory: {} resident, {} peak",
            fmt_bytes(current_rss_bytes()),
            fmt_bytes(ngp::core::mem::peak_rss_bytes())
        ));
        let gpu_bytes = s.shared.gpu_bytes.load(Ordering::SeqCst);
        if gpu_bytes > 0 {
            ui.label(format!("GPU memory: {} (trainer and render copy)", fmt_bytes(Some(gpu_bytes))));
        }
    }

    /// Render settings: the mode, field of view, preview size, camera reset
    /// and the training cameras.
    fn render_section(&mut self, ui: &mut egui::Ui) {
        let kind = self.session.as_ref().and_then(|s| s.kind);
        ui.label("render");
        let modes: &[Mode] = match kind {
            Some("nerf") => &[Mode::Colour, Mode::Depth, Mode::Opacity, Mode::Occupancy, Mode::Error],
            Some("sdf") => &[Mode::Colour, Mode::Depth, Mode::Normals],
            _ => &[Mode::Colour],
        };
        ui.horizontal_wrapped(|ui| {
            for &m in modes {
                ui.radio_value(&mut self.mode, m, m.label());
            }
        });
        ui.add(egui::Slider::new(&mut self.camera.fov_y_deg, 15.0..=100.0).text("field of view"));
        ui.add(egui::Slider::new(&mut self.preview, 64..=1024).text("preview size"));
        ui.checkbox(&mut self.refine_while_training, "refine to full size while training");
        let n_views = self.views().frames.len();
        ui.horizontal(|ui| {
            if ui.button("Reset camera").clicked() {
                self.camera = OrbitCamera::home(self.up_axis.unwrap_or(UpAxis::Z));
                self.training_view = None;
            }
            if n_views > 0 {
                ui.checkbox(&mut self.show_frustums, "frustums");
            }
        });
        if n_views > 0 {
            let mut i = self.training_view.unwrap_or(0);
            ui.horizontal(|ui| {
                ui.add(egui::DragValue::new(&mut i).range(0..=n_views - 1));
                if ui.button("Snap to training camera").clicked() {
                    self.snap(i);
                }
            });
        }
    }

    /// The image on screen, preview updates/s and UI frame times.
    fn shown_section(&self, ui: &mut egui::Ui) {
        if let Some((step, level, secs, note)) = &self.shown {
            let lv = ["refining", "preview", "full"][*level as usize];
            let (w, h) = self.shown_size().unwrap_or((0, 0));
            ui.label(format!("shown: step {step}, {w}x{h} ({lv}), rendered in {:.0} ms", secs * 1e3));
            if let Some(n) = note {
                ui.label(n);
            }
        }
        let ups = self.preview_times.len().saturating_sub(1) as f64
            / match (self.preview_times.front(), self.preview_times.back()) {
                (Some(a), Some(b)) if b > a => (*b - *a).as_secs_f64(),
                _ => f64::INFINITY,
            };
        let ui_ms = self.ui_ms.iter().copied().fold(0.0, f64::max);
        ui.label(format!("preview updates/s: {ups:.1}; UI frame: max {ui_ms:.1} ms (last 60)"));
    }

    /// The output folder, the save / render / export buttons and the latest infos.
    fn output_section(&mut self, ui: &mut egui::Ui, ctx: &egui::Context) {
        let kind = self.session.as_ref().and_then(|s| s.kind);
        ui.horizontal(|ui| {
            ui.label("output folder");
            ui.text_edit_singleline(&mut self.out_dir);
        });
        ui.horizontal_wrapped(|ui| {
            if ui.button("Save snapshot").clicked() {
                self.save_snapshot();
            }
            if ui.button("Render PNG").clicked() {
                self.render_png(ctx);
            }
            if matches!(kind, Some("sdf") | Some("nerf")) && ui.button("Export mesh").clicked() {
                self.export_mesh(ctx);
            }
        });
        for i in self.infos.iter().rev().take(4) {
            ui.label(i);
        }
    }

    /// The camera-path editor, for NeRF models.
    fn path_section(&mut self, ui: &mut egui::Ui) {
        let model = self.session.as_ref().and_then(|s| s.shared.latest());
        let Some(crate::render::ViewModel::Nerf(m)) = model.as_deref() else { return };
        let frame = m.frame.clone();
        if let Some(file) = self.pending_path.take() {
            self.path.file = file.display().to_string();
            match self.path.load(&frame) {
                Ok(m) => self.infos.push(m),
                Err(e) => self.errors.push(format!("--camera-path: {e}")),
            }
        }
        let current = ngp::core::nerf::keyframes::Keyframe { c2w: self.camera.c2w(), fov_y_deg: self.camera.fov_y_deg };
        let shown = egui::CollapsingHeader::new("Camera path")
            .default_open(self.args.camera_path.is_some())
            .show(ui, |ui| self.path.ui(ui, current, Some(&frame), model.clone()))
            .body_returned
            .flatten();
        if let Some(k) = shown {
            self.show_pose(&k);
        }
        ui.separator();
    }

    /// The crop box editor, for NeRF models: started from the snapshot's
    /// box (or `--crop`) once the model shows; edits crop the view live.
    fn crop_section(&mut self, ui: &mut egui::Ui) {
        let Some(s) = &self.session else { return };
        let model = s.shared.latest();
        let Some(crate::render::ViewModel::Nerf(m)) = model.as_deref() else { return };
        let mut changed = None;
        if !self.crop.started() {
            // `--crop` reached the session before its first model (Shared::preset_crop).
            let start = self.pending_crop.take().unwrap_or(m.crop());
            self.crop.start(start, &m.frame);
            changed = (start != s.shared.crop()).then_some(start);
        }
        let edited = egui::CollapsingHeader::new("Crop box")
            .default_open(self.crop.enabled)
            .show(ui, |ui| self.crop.ui(ui))
            .body_returned
            .flatten();
        if let Some(c) = edited.or(changed)
            && let Err(e) = s.shared.set_crop(c)
        {
            self.errors.push(format!("crop box: {e:#}"));
        }
        ui.separator();
    }

    /// Moves the camera to a path pose.
    fn show_pose(&mut self, k: &ngp::core::nerf::keyframes::Keyframe) {
        self.camera = OrbitCamera::from_c2w(&k.c2w, self.camera.up_axis, self.camera.target, k.fov_y_deg);
        self.last_motion = Some(Instant::now());
    }

    fn snap(&mut self, i: usize) {
        let views = self.views();
        if let Some(f) = views.frames.get(i) {
            let fov = fov_y_deg(&f.intrinsics);
            self.camera = OrbitCamera::from_c2w(&f.c2w, UpAxis::Z, Vec3::splat(0.5), fov);
            self.training_view = Some(i);
        }
    }

    fn out_path(&self, name: &str) -> Result<PathBuf, String> {
        let dir = PathBuf::from(self.out_dir.trim());
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: cannot create folder: {e}", dir.display()))?;
        Ok(dir.join(name))
    }

    fn save_snapshot(&mut self) {
        let Some(s) = &self.session else { return };
        let path = match self.out_path("viewer_snapshot.ngp") {
            Ok(p) => p,
            Err(e) => return self.errors.push(e),
        };
        if s.trains {
            let _ = s.commands.send(Command::SaveSnapshot(path));
        } else if let Some(m) = s.shared.latest() {
            match m.to_snapshot().save(&path) {
                Ok(()) => self.infos.push(format!("saved {}", path.display())),
                Err(e) => self.errors.push(format!("save snapshot: {e}")),
            }
        }
    }

    /// Runs `job` on a worker thread; its result is reported in the panel.
    fn background(&mut self, ctx: &egui::Context, job: impl FnOnce() -> anyhow::Result<String> + Send + 'static) {
        let Some(s) = &self.session else { return };
        let (tx, ctx) = (s.tx.clone(), ctx.clone());
        std::thread::spawn(move || {
            let _ = tx.send(match job() {
                Ok(i) => Msg::Info(i),
                Err(e) => Msg::Error(format!("{e:#}")),
            });
            ctx.request_repaint();
        });
    }

    fn render_png(&mut self, ctx: &egui::Context) {
        let Some(model) = self.session.as_ref().and_then(|s| s.shared.latest()) else { return };
        let spec = self.spec();
        let (w, h) = self.viewport_px;
        let views = self.views();
        // The GPU path renders the live device model and reads the image back.
        let gpu = self.session.as_ref().and_then(|s| s.shared.gpu_model().map(|gm| (s.shared.clone(), gm)));
        if let (Some((shared, gm)), Some(mode)) = (gpu, crate::session::gpu_mode(spec.mode)) {
            // The step is known once the render holds the model (never wait for it here).
            let dir = match self.out_path("view.png") {
                Ok(p) => p,
                Err(e) => return self.errors.push(e),
            };
            return self.background(ctx, move || {
                let r = crate::session::gpu_png(&shared, &gm, &spec, mode, w, h, &views)?;
                let path = dir.with_file_name(format!("view_step{:05}.png", r.step));
                save_png(&path, r.width, r.height, &r.rgba)?;
                Ok(format!("wrote {} ({}x{}, rendered on the GPU)", path.display(), r.width, r.height))
            });
        }
        let path = match self.out_path(&format!("view_step{:05}.png", model.step())) {
            Ok(p) => p,
            Err(e) => return self.errors.push(e),
        };
        self.background(ctx, move || {
            let r = render(model, &spec, w, h, &views);
            save_png(&path, r.width, r.height, &r.rgba)?;
            Ok(format!("wrote {} ({}x{})", path.display(), r.width, r.height))
        });
    }

    fn export_mesh(&mut self, ctx: &egui::Context) {
        let Some(model) = self.session.as_ref().and_then(|s| s.shared.latest()) else { return };
        let path = match self.out_path(&format!("mesh_step{:05}.glb", model.step())) {
            Ok(p) => p,
            Err(e) => return self.errors.push(e),
        };
        self.background(ctx, move || {
            let n = model.export_mesh(&path, 256)?;
            Ok(format!("wrote {} ({n} triangles)", path.display()))
        });
    }

    /// Size of the image on screen (the GPU display image or the texture).
    fn shown_size(&self) -> Option<(usize, usize)> {
        match (&self.gpu_frame, &self.texture) {
            (Some((_, w, h)), _) => Some((*w as usize, *h as usize)),
            (None, Some(t)) => Some((t.size()[0], t.size()[1])),
            (None, None) => None,
        }
    }

    fn spec(&self) -> ViewSpec {
        ViewSpec { camera: self.camera, training_view: self.training_view, mode: self.mode }
    }

    /// The view: input, render requests, the texture, frustums.
    fn view(&mut self, ui: &mut egui::Ui) {
        let rect = ui.available_rect_before_wrap();
        let resp = ui.interact(rect, ui.scope_id().with("view"), Sense::click_and_drag());
        let before = self.camera;
        let (shift, dt) = ui.input(|i| (i.modifiers.shift, i.stable_dt.min(0.1)));
        if resp.dragged_by(egui::PointerButton::Primary) && !shift {
            let d = resp.drag_delta();
            self.camera.orbit(d.x, d.y);
        } else if resp.dragged() {
            let d = resp.drag_delta();
            self.camera.pan(d.x, d.y, rect.height());
        }
        if resp.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.camera.zoom(scroll);
            }
        }
        if !ui.ctx().egui_wants_keyboard_input() {
            let key = |k: egui::Key| ui.input(|i| i.key_down(k)) as i32 as f32;
            use egui::Key::*;
            let (f, r, u) = (key(W) - key(S), key(D) - key(A), key(E) - key(Q));
            if f != 0.0 || r != 0.0 || u != 0.0 {
                let speed = self.camera.distance.max(0.2) * 0.8;
                self.camera.fly(f, r, u, dt, speed);
            }
        }
        if self.bench.orbit {
            self.camera.orbit(2.0, 0.0);
        }
        if self.camera != before {
            if self.camera.fov_y_deg == before.fov_y_deg {
                self.training_view = None;
            }
            self.last_motion = Some(Instant::now());
        }
        let moving = self.last_motion.is_some_and(|t| t.elapsed().as_secs_f64() < 0.15);
        let stopped = !moving && self.last_motion.take().is_some();
        if moving || stopped {
            ui.ctx().request_repaint();
        }
        let ppp = ui.ctx().pixels_per_point() * self.args.render_scale;
        self.viewport_px = (((rect.width() * ppp) as u32).max(1), ((rect.height() * ppp) as u32).max(1));
        if let Some(s) = &self.session {
            let req = RenderRequest {
                spec: self.spec(),
                viewport: self.viewport_px,
                preview: self.preview,
                refine_while_training: self.refine_while_training,
            };
            s.shared.slot.request(req, moving);
        }
        let painter = ui.painter_at(rect);
        let background = Color32::from_gray(20);
        let mut img_rect = rect;
        if let Some((w, h)) = self.shown_size() {
            let aspect = w as f32 / h.max(1) as f32;
            let size = if rect.width() / rect.height() > aspect {
                Vec2::new(rect.height() * aspect, rect.height())
            } else {
                Vec2::new(rect.width(), rect.width() / aspect)
            };
            img_rect = Rect::from_center_size(rect.center(), size);
            // The background only beside the image (the two bars).
            let (l, r) = (img_rect.min, img_rect.max);
            for bar in [
                Rect::from_min_max(rect.min, Pos2::new(l.x, rect.max.y)),
                Rect::from_min_max(Pos2::new(r.x, rect.min.y), rect.max),
                Rect::from_min_max(Pos2::new(l.x, rect.min.y), Pos2::new(r.x, l.y)),
                Rect::from_min_max(Pos2::new(l.x, r.y), Pos2::new(r.x, rect.max.y)),
            ] {
                if bar.width() > 0.0 && bar.height() > 0.0 {
                    painter.rect_filled(bar, 0.0, background);
                }
            }
            match (&self.gpu_frame, &self.texture) {
                (Some((buffer, _, _)), _) => {
                    let cb = crate::gpu::BlitCallback { image: buffer.clone() };
                    painter.add(egui_wgpu::Callback::new_paint_callback(img_rect, cb));
                }
                (None, Some(t)) => {
                    let uv = Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0));
                    painter.image(t.id(), img_rect, uv, Color32::WHITE);
                }
                (None, None) => {}
            }
        } else {
            painter.rect_filled(rect, 0.0, background);
            let msg = if self.errors.is_empty() { "loading…" } else { "nothing to show (see the error)" };
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                msg,
                egui::FontId::proportional(18.0),
                Color32::GRAY,
            );
        }
        if self.show_frustums && self.up_axis == Some(UpAxis::Z) {
            let views = self.views();
            let (w, h) = (img_rect.width(), img_rect.height());
            for (i, f) in views.frames.iter().enumerate() {
                let pts = frustum(&f.c2w, &f.intrinsics, 0.08);
                let colour =
                    if Some(i) == self.training_view { Color32::YELLOW } else { Color32::from_rgb(255, 140, 0) };
                for (a, b) in FRUSTUM_EDGES {
                    if let Some([p, q]) = self.camera.project_segment(pts[a], pts[b], w, h) {
                        let o = img_rect.min.to_vec2();
                        painter.line_segment(
                            [Pos2::new(p[0], p[1]) + o, Pos2::new(q[0], q[1]) + o],
                            Stroke::new(1.0, colour),
                        );
                    }
                }
            }
        }
        self.draw_path(&painter, img_rect);
        if let Some(crate::render::ViewModel::Nerf(m)) =
            self.session.as_ref().and_then(|s| s.shared.latest()).as_deref()
        {
            self.crop.draw(&painter, &self.camera, &m.frame, img_rect);
        }
    }

    /// The camera path over the view: the interpolated path as a line and
    /// each keyframe as a small frustum (while not playing it back).
    fn draw_path(&self, painter: &egui::Painter, img_rect: Rect) {
        let keys = &self.path.keys;
        if keys.is_empty() || self.path.is_playing() {
            return;
        }
        let (w, h) = (img_rect.width(), img_rect.height());
        let o = img_rect.min.to_vec2();
        let seg = |a: Vec3, b: Vec3, c: Color32, width: f32| {
            if let Some([p, q]) = self.camera.project_segment(a, b, w, h) {
                painter.line_segment([Pos2::new(p[0], p[1]) + o, Pos2::new(q[0], q[1]) + o], Stroke::new(width, c));
            }
        };
        let path = ngp::core::nerf::keyframes::interpolate(keys, 32 * keys.len(), self.path.timing.constant_speed);
        let pos = |k: &ngp::core::nerf::keyframes::Keyframe| Vec3::new(k.c2w[0][3], k.c2w[1][3], k.c2w[2][3]);
        for w2 in path.windows(2) {
            seg(pos(&w2[0]), pos(&w2[1]), Color32::from_rgb(80, 200, 255), 2.0);
        }
        for k in keys {
            let kk = crate::camera::OrbitCamera::from_c2w(&k.c2w, self.camera.up_axis, self.camera.target, k.fov_y_deg)
                .intrinsics(160, 90);
            let pts = frustum(&k.c2w, &kk, 0.06);
            for (a, b) in FRUSTUM_EDGES {
                seg(pts[a], pts[b], Color32::from_rgb(80, 200, 255), 1.5);
            }
        }
    }

    /// Headless: take the screenshot once the requested steps are trained and shown.
    fn screenshot_logic(&mut self, ctx: &egui::Context) {
        let Some(path) = self.args.screenshot.clone() else { return };
        let want = self.args.after_steps;
        let trains = self.session.as_ref().is_some_and(|s| s.trains);
        let ready = match &self.shown {
            Some((step, level, _, _)) if trains => *step >= want && *level >= 1,
            Some((_, level, _, _)) => *level >= 2,
            None => false,
        };
        let timed_out = (self.started.elapsed().as_secs_f64() > self.args.timeout).then_some(self.args.timeout);
        let failed = !self.errors.is_empty();
        self.screenshot.update(ctx, &path, self.args.exit, (ready, failed), timed_out);
    }

    fn bench_logic(&mut self, ctx: &egui::Context) {
        let Some(secs) = self.args.bench_seconds else { return };
        // Frames come as in normal use (new renders, input, the panel's
        // tick), unless asked to repaint continuously.
        if self.args.bench_busy_ui {
            ctx.request_repaint();
        } else {
            ctx.request_repaint_after(std::time::Duration::from_millis(500));
        }
        let c = ReportCtx {
            step: self.session.as_ref().and_then(|s| s.last.as_ref()).map(|r| r.progress.step).unwrap_or(0),
            busy: self.session.as_ref().map(|s| s.shared.arbiter.busy()).unwrap_or_default(),
            train_share: self.train_share,
            preview: self.preview,
            viewport: self.viewport_px,
        };
        let Some(line) = self.bench.report(secs, &c) else { return };
        println!("{line}");
        self.args.bench_seconds = None;
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
    }
}

fn ngp_core_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// Resident set size now (Linux /proc/self/statm).
fn current_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = s.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

fn fmt_bytes(b: Option<u64>) -> String {
    match b {
        Some(b) if b >= 1 << 30 => format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64),
        Some(b) => format!("{:.0} MiB", b as f64 / (1u64 << 20) as f64),
        None => "n/a".into(),
    }
}

impl eframe::App for App {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        let t0 = Instant::now();
        let ctx = ui.ctx().clone();
        self.bench.frame_start(t0);
        self.poll(&ctx);
        if let Some(k) = self.path.playback() {
            self.show_pose(&k);
            ctx.request_repaint();
        }
        egui::Panel::left("side").exact_size(320.0).show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| self.side_panel(ui, &ctx));
        });
        // No panel fill: the view paints its own background around the
        // image (every covered pixel is shaded again on the CPU under lavapipe).
        egui::CentralPanel::default().frame(egui::Frame::NONE).show(ui, |ui| self.view(ui));
        self.screenshot_logic(&ctx);
        self.bench_logic(&ctx);
        // The panel's tick while training: twice a second (input and new
        // renders repaint at once). Under lavapipe every frame of the window
        // is shaded on the CPU, time taken from training and rendering.
        if self.session.as_ref().is_some_and(|s| s.trains) {
            ctx.request_repaint_after(std::time::Duration::from_millis(500));
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.ui_ms.push_back(ms);
        if self.ui_ms.len() > 60 {
            self.ui_ms.pop_front();
        }
        self.bench.frame_end(ms);
    }
}
