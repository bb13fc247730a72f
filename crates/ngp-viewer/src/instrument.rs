//! The viewer's headless instrumentation, kept out of the app's state:
//! `--bench-seconds` (frame and UI times, previews and images shown, the
//! shown model's lag, the training/rendering split, printed as one JSON
//! line) and `--screenshot` (taken once the requested steps are trained
//! and shown, or on an error or the timeout).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, channel};
use std::time::Instant;

use eframe::egui;

use crate::render::save_png;

/// An image the app has just shown, as the benchmark sees it.
pub struct Shown {
    /// Seconds since the app started.
    pub at_s: f64,
    /// The image's size.
    pub size: (u32, u32),
    /// The training step the image's model had.
    pub step: u32,
    /// Its preview level (0: coarse, 1+: previews and refinements).
    pub level: u8,
    /// The trainer's step now.
    pub trained: u32,
    /// The arbiter's busy seconds now (training, rendering).
    pub busy: [f64; 2],
}

/// The app's state a benchmark report includes.
pub struct ReportCtx {
    /// The trainer's last step.
    pub step: u32,
    /// The arbiter's busy seconds now (training, rendering).
    pub busy: [f64; 2],
    /// The training share setting, percent.
    pub train_share: u32,
    /// The preview setting.
    pub preview: u32,
    /// The viewport in pixels.
    pub viewport: (u32, u32),
}

/// `--bench-seconds` measurements.
#[derive(Default)]
pub struct Bench {
    /// `--bench-orbit`: the camera orbits, and measuring starts at the first image.
    pub orbit: bool,
    /// When measuring started (the first preview after the requested steps).
    t0: Option<Instant>,
    previews: usize,
    frame_times: Vec<f64>,
    ui_times: Vec<f64>,
    last_frame: Option<Instant>,
    /// Images shown while measuring, by size.
    updates: BTreeMap<(u32, u32), usize>,
    /// Training steps each shown model lagged behind.
    lag: Vec<f64>,
    busy0: [f64; 2],
    step0: u32,
    first_image_s: Option<f64>,
    first_preview_s: Option<f64>,
}

impl Bench {
    /// Measurements not yet started; `orbit` as `--bench-orbit`.
    pub fn new(orbit: bool) -> Self {
        Self { orbit, ..Self::default() }
    }

    /// Whether measuring has started.
    pub fn running(&self) -> bool {
        self.t0.is_some()
    }

    fn start(&mut self, busy: [f64; 2], step: u32) {
        self.t0 = Some(Instant::now());
        self.busy0 = busy;
        self.step0 = step;
    }

    /// Records an image shown; measuring starts at the first preview of a
    /// model trained `after_steps` (or at the first image when orbiting,
    /// where refinement chains never finish).
    pub fn on_image(&mut self, s: &Shown, after_steps: u32) {
        self.first_image_s.get_or_insert(s.at_s);
        if self.running() {
            *self.updates.entry(s.size).or_default() += 1;
            self.lag.push(s.trained.saturating_sub(s.step) as f64);
        }
        if self.orbit && !self.running() {
            self.start(s.busy, s.trained);
        }
        if s.level >= 1 {
            if self.running() {
                self.previews += 1;
            } else if s.step >= after_steps {
                self.start(s.busy, s.trained);
                self.first_preview_s = Some(s.at_s);
            }
        }
    }

    /// A frame starts at `t0` (the interval since the last one is measured).
    pub fn frame_start(&mut self, t0: Instant) {
        if let Some(l) = self.last_frame
            && self.running()
        {
            self.frame_times.push(l.elapsed().as_secs_f64() * 1e3);
        }
        self.last_frame = Some(t0);
    }

    /// A frame's UI took `ms`.
    pub fn frame_end(&mut self, ms: f64) {
        if self.running() {
            self.ui_times.push(ms);
        }
    }

    /// The JSON line of the measurements once `secs` have passed since
    /// they started, else `None`.
    pub fn report(&mut self, secs: f64, c: &ReportCtx) -> Option<String> {
        if self.t0.is_none_or(|t| t.elapsed().as_secs_f64() < secs) {
            return None;
        }
        let (ui_mean, ui_p95, ui_max) = stats(&mut self.ui_times);
        let (fr_mean, fr_p95, fr_max) = stats(&mut self.frame_times);
        let frac = [0, 1].map(|i| (c.busy[i] - self.busy0[i]) / secs);
        let by_size: Vec<String> = self.updates.iter().map(|((w, h), n)| format!("\"{w}x{h}\": {n}")).collect();
        let all: usize = self.updates.values().sum();
        let lag = self.lag.iter().sum::<f64>() / self.lag.len().max(1) as f64;
        let opt = |v: Option<f64>| v.map_or("null".to_string(), |v| format!("{v:.1}"));
        Some(format!(
            "{{\"seconds\": {secs}, \"frames\": {}, \"ui_ms_mean\": {ui_mean:.2}, \"ui_ms_p95\": {ui_p95:.2}, \"ui_ms_max\": {ui_max:.2}, \
             \"frame_interval_ms_mean\": {fr_mean:.2}, \"frame_interval_ms_p95\": {fr_p95:.2}, \"frame_interval_ms_max\": {fr_max:.2}, \
             \"preview_updates\": {}, \"preview_updates_per_s\": {:.2}, \"images_shown\": {all}, \"images_shown_per_s\": {:.2}, \
             \"images_by_size\": {{{}}}, \"shown_step_lag_mean\": {lag:.1}, \"train_fraction\": {:.2}, \"render_fraction\": {:.2}, \
             \"train_share_setting\": {:.2}, \"first_image_s\": {}, \"first_preview_s\": {}, \
             \"train_steps_at_start\": {}, \"train_steps_at_end\": {}, \"preview\": {}, \"viewport\": [{}, {}]}}",
            self.frame_times.len(),
            self.previews,
            self.previews as f64 / secs,
            all as f64 / secs,
            by_size.join(", "),
            frac[0],
            frac[1],
            c.train_share as f64 / 100.0,
            opt(self.first_image_s),
            opt(self.first_preview_s),
            self.step0,
            c.step,
            c.preview,
            c.viewport.0,
            c.viewport.1,
        ))
    }
}

/// Mean, 95th percentile and maximum of `v` (sorted in place).
fn stats(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len().max(1);
    (v.iter().sum::<f64>() / n as f64, v[(n * 95 / 100).min(v.len().saturating_sub(1))], *v.last().unwrap_or(&0.0))
}

/// `--screenshot`: requested once, written when its pixels arrive.
#[derive(Default)]
pub struct Screenshot {
    rx: Option<Receiver<Arc<egui::ColorImage>>>,
    done: bool,
}

impl Screenshot {
    /// Writes the screenshot to `path` when it has arrived (then closes
    /// the window when `exit`); else requests it when `ready`, `failed` or
    /// timed out (`timed_out`: the timeout's seconds, once past; said on
    /// stderr when it is taken before it is ready).
    pub fn update(
        &mut self,
        ctx: &egui::Context,
        path: &Path,
        exit: bool,
        (ready, failed): (bool, bool),
        timed_out: Option<f64>,
    ) {
        if let Some(rx) = &self.rx {
            if let Ok(img) = rx.try_recv() {
                let rgba: Vec<u8> = img.pixels.iter().flat_map(|c| c.to_array()).collect();
                match save_png(path, img.size[0] as u32, img.size[1] as u32, &rgba) {
                    Ok(()) => eprintln!("ngp-viewer: wrote {} ({}x{})", path.display(), img.size[0], img.size[1]),
                    Err(e) => eprintln!("ngp-viewer: {e:#}"),
                }
                self.rx = None;
                self.done = true;
                if exit {
                    ctx.send_viewport_cmd(egui::ViewportCommand::Close);
                }
            } else {
                ctx.request_repaint();
            }
            return;
        }
        if self.done {
            return;
        }
        if let Some(t) = timed_out
            && !ready
            && !failed
        {
            eprintln!("ngp-viewer: screenshot timeout after {t} s, taking it anyway");
        }
        if ready || failed || timed_out.is_some() {
            let (tx, rx) = channel();
            let c = ctx.clone();
            ctx.request_screenshot(move |img| {
                let _ = tx.send(img);
                c.request_repaint();
            });
            self.rx = Some(rx);
        }
        ctx.request_repaint_after(std::time::Duration::from_millis(100));
    }
}
