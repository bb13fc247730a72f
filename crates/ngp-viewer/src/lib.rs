//! # ngp-viewer
//!
//! The interactive egui viewer: opens a NeRF scene folder, a mesh or an
//! image (and trains it live, from step 0, on a background thread) or a
//! snapshot of any kind (and renders it); an orbit/pan/zoom/fly camera,
//! training-camera frustums and snapping, render modes, a progressive
//! renderer, loss/PSNR curves, and save/render/export buttons.
//!
//! The viewer holds UI only: training and rendering are the core's and
//! ngp-wgsl's. The trainer reports through its typed
//! [`ngp::core::progress::Progress`] stream (forwarded on a channel) and
//! publishes model copies into a "latest" slot; a render thread renders
//! from that slot. On the CPU path the UI thread uploads finished images
//! into an egui texture; on the GPU path ([`gpu`]: `--device auto` with a
//! hardware GPU, or `--device gpu`) eframe's wgpu device is shared with
//! ngp-wgsl, a NeRF trains and renders on it, and the view draws the
//! device's display image with an `egui_wgpu` paint callback.

pub mod app;
pub mod camera;
pub mod crop_editor;
pub mod gpu;
pub mod instrument;
pub mod path_editor;
pub mod render;
pub mod schedule;
pub mod session;

use std::path::PathBuf;

/// `ngp view` / `ngp-viewer` options.
#[derive(clap::Args, Clone, Debug)]
pub struct ViewArgs {
    /// A NeRF scene folder, a mesh (.obj/.gltf/.glb) or image to train live, or a snapshot (.ngp).
    pub input: Option<PathBuf>,
    /// Window size in points, WxH.
    #[arg(long, default_value = "1280x800")]
    pub size: String,
    /// Initial render mode: colour, depth, normals, opacity, error, occupancy.
    #[arg(long)]
    pub mode: Option<String>,
    /// Longest side of the progressive preview while training.
    #[arg(long, default_value_t = 256)]
    pub preview: u32,
    /// Training's share of the machine in percent while both training and
    /// rendering want it (the panel's time split).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(0..=100))]
    pub train_share: u32,
    /// Stop training after this many steps.
    #[arg(long)]
    pub max_steps: Option<u32>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where a NeRF trains and renders: auto (a hardware GPU, any adapter
    /// with NGP_REQUIRE_GPU=1, else the CPU), gpu (software adapters
    /// included) or cpu. The GPU path shares the window's wgpu device.
    #[arg(long, value_enum, default_value = "auto")]
    pub device: gpu::ViewDevice,
    /// Full-quality renders at this fraction of the view's size (previews
    /// while training follow --preview).
    #[arg(long, default_value_t = 1.0, value_parser = parse_scale)]
    pub render_scale: f32,
    /// Where "save snapshot", "render PNG" and "export mesh" write.
    #[arg(long, default_value = "viewer-out")]
    pub out: PathBuf,
    /// Write a screenshot of the window to this PNG once a frame of a model
    /// trained for --after-steps steps is shown (snapshots: the full-size frame).
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub after_steps: u32,
    /// Close the window after the screenshot.
    #[arg(long)]
    pub exit: bool,
    /// Take the screenshot anyway after this many seconds.
    #[arg(long, default_value_t = 600.0)]
    pub timeout: f64,
    /// Start snapped to this training camera (NeRF scenes).
    #[arg(long)]
    pub training_view: Option<usize>,
    /// Do not draw the training cameras' frustums.
    #[arg(long)]
    pub hide_frustums: bool,
    /// Measure for this many seconds, print UI frame times and preview rate as JSON, exit.
    #[arg(long)]
    pub bench_seconds: Option<f64>,
    /// While benchmarking, repaint the window continuously (every frame
    /// costs lavapipe CPU time that training and rendering then lack).
    #[arg(long)]
    pub bench_busy_ui: bool,
    /// While benchmarking, keep orbiting the camera (a moving-camera workload).
    #[arg(long)]
    pub bench_orbit: bool,
    /// Start the measurement at the first complete preview of a model
    /// trained this many steps (the preview rate later in training).
    #[arg(long, default_value_t = 0)]
    pub bench_after_steps: u32,
    /// NeRF: a camera-path file (nerfstudio's JSON, or one the editor saved)
    /// loaded into the camera-path editor.
    #[arg(long)]
    pub camera_path: Option<PathBuf>,
    /// NeRF: crop the view to `xmin,ymin,zmin,xmax,ymax,zmax` in the
    /// scene's coordinates (over a snapshot's own box; `none` drops it);
    /// edited live in the "Crop box" section, saved with the snapshot.
    #[arg(long, value_name = "BOX|none", allow_hyphen_values = true)]
    pub crop: Option<String>,
}

fn parse_scale(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v <= 1.0 => Ok(v),
        _ => Err(format!("{s:?}: expected a number in (0, 1]")),
    }
}

fn parse_size(s: &str) -> anyhow::Result<[f32; 2]> {
    let (w, h) = s.split_once('x').ok_or_else(|| anyhow::anyhow!("--size {s:?}: expected WxH"))?;
    let p = |v: &str| v.trim().parse::<f32>().map_err(|_| anyhow::anyhow!("--size {s:?}: expected WxH"));
    let (w, h) = (p(w)?, p(h)?);
    anyhow::ensure!(w >= 320.0 && h >= 240.0, "--size {s:?}: at least 320x240");
    Ok([w, h])
}

/// Opens the viewer window (returns when it closes).
pub fn run(args: ViewArgs) -> anyhow::Result<()> {
    let size = parse_size(&args.size)?;
    let title = match &args.input {
        Some(p) => format!("ngp: {}", p.display()),
        None => "ngp".into(),
    };
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_inner_size(size).with_title(&title),
        wgpu_options: gpu::wgpu_options(args.device),
        // The GPU path's paint callback draws into egui's pass as set up
        // here: one sample, no depth buffer.
        multisampling: 0,
        depth_buffer: 0,
        ..Default::default()
    };
    eframe::run_native(
        &title,
        options,
        Box::new(move |cc| Ok(Box::new(app::App::new(args, &cc.egui_ctx, cc.wgpu_render_state.as_ref())))),
    )
    .map_err(|e| anyhow::anyhow!("viewer: {e}"))
}

#[cfg(test)]
mod tests {
    #[test]
    fn size_parses_and_rejects() {
        assert_eq!(super::parse_size("800x600").unwrap(), [800.0, 600.0]);
        assert!(super::parse_size("800").is_err());
        assert!(super::parse_size("10x10").is_err());
    }
}
