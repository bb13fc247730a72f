//! `ngp bench view`: the viewer's interactive NeRF rendering of a snapshot,
//! frames per second at a window size. The camera orbits the viewer's home
//! view by a few degrees a frame (novel views), rays stop at transmittance
//! 0.01 and step at least a pixel's footprint, as the viewer renders.
//! CPU: `NerfModel::render` (interactive quality) into host memory. GPU: the viewer's
//! GPU path, `GpuNerfModel::render_display` into a display image on the
//! device (nothing read back but the render's counters, once a frame), timed to the
//! device's completion. Presenting the window is not included.

use ngp::core::nerf::render::{RenderOut, RenderQuality};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use ngp::core::nerf::camera::ray;
use ngp::core::nerf::model::NerfModel;
use ngp::core::snapshot::Snapshot;
use ngp::gpu::display::{DisplayMode, GpuDisplay, GpuImage};
use ngp::gpu::nerf_train::GpuNerfModel;
use ngp_viewer::camera::{OrbitCamera, UpAxis};
use serde::Serialize;

use crate::output::write_json;

#[derive(Args)]
pub struct ViewArgs {
    /// A NeRF snapshot.
    pub snapshot: PathBuf,
    /// Frame size in pixels, WxH.
    #[arg(long, default_value = "1920x1080")]
    pub size: String,
    /// Timed frames (after one untimed warm-up frame).
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Degrees the camera orbits per frame.
    #[arg(long, default_value_t = 3.0)]
    pub orbit: f32,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Serialize)]
struct ViewReport {
    snapshot: String,
    step: u32,
    device: String,
    width: u32,
    height: u32,
    frames: usize,
    ms_median: f64,
    ms_max: f64,
    fps_median: f64,
    samples_per_ray: f64,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("--size {s:?}: expected WxH, e.g. 1920x1080");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?);
    anyhow::ensure!(w > 0 && h > 0 && w <= 8192 && h <= 8192, "--size {s:?}: 1 to 8192 pixels a side");
    Ok((w, h))
}

pub fn bench(a: ViewArgs) -> Result<()> {
    let (w, h) = parse_size(&a.size)?;
    anyhow::ensure!(a.frames > 0, "--frames: at least 1");
    let snap = Snapshot::load(&a.snapshot)?;
    anyhow::ensure!(
        snap.header.kind == "nerf",
        "{}: a {} snapshot; bench view renders NeRF snapshots",
        a.snapshot.display(),
        snap.header.kind
    );
    let m = NerfModel::from_snapshot(&snap, &a.snapshot)?;
    drop(snap);
    let gpu = crate::nerf_backend::nerf_device(&a.device, &m.config)?;
    let device = match &gpu {
        Some(ctx) => format!("GPU {}", ctx.describe()),
        None => format!("CPU ({} threads)", rayon::current_num_threads()),
    };
    println!("bench view {} (step {}) at {w}x{h} on the {device}", a.snapshot.display(), m.step);
    let bg = m.eval_background();
    let mut camera = OrbitCamera::home(UpAxis::Z);
    let n = (w * h) as usize;
    let mut times = Vec::new();
    let mut samples = 0u64;
    // OrbitCamera::orbit turns 0.008 rad per pixel dragged.
    let drag = a.orbit.to_radians() / 0.008;
    match gpu {
        Some(ctx) => {
            let mut g = GpuNerfModel::new(&ctx, &m).context("upload the model")?;
            g.set_render_storage(a.device.storage(&ctx)?)?;
            let mut display = GpuDisplay::new(&ctx)?;
            let mut image = GpuImage::new(&ctx, n)?;
            for i in 0..=a.frames {
                let (f, k) = camera.nerf_view(w, h);
                let cone = 1.0 / k.fx.max(k.fy).max(1e-3);
                let t0 = Instant::now();
                let s = g.render_display(&mut display, &mut image, &f, &k, bg, 0.01, cone, DisplayMode::Colour)?;
                ctx.wait()?;
                if i > 0 {
                    times.push(t0.elapsed().as_secs_f64());
                    samples += s;
                }
                camera.orbit(drag, 0.0);
            }
        }
        None => {
            let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
            for i in 0..=a.frames {
                let (f, k) = camera.nerf_view(w, h);
                let cone = 1.0 / k.fx.max(k.fy).max(1e-3);
                let t0 = Instant::now();
                let rays: Vec<_> = (0..h)
                    .flat_map(|y| (0..w).map(move |x| (x, y)))
                    .map(|(x, y)| ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
                    .collect();
                let s = m.render(
                    &rays,
                    bg,
                    0.01,
                    RenderQuality::Interactive { cone_angle: cone },
                    RenderOut::of(&mut c, &mut d, &mut o),
                );
                if i > 0 {
                    times.push(t0.elapsed().as_secs_f64());
                    samples += s;
                }
                camera.orbit(drag, 0.0);
            }
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let med = sorted[sorted.len() / 2];
    let r = ViewReport {
        snapshot: a.snapshot.display().to_string(),
        step: m.step,
        device,
        width: w,
        height: h,
        frames: a.frames,
        ms_median: med * 1e3,
        ms_max: sorted[sorted.len() - 1] * 1e3,
        fps_median: 1.0 / med,
        samples_per_ray: samples as f64 / (n * a.frames) as f64,
    };
    println!(
        "{} frames: median {:.1} ms ({:.1} fps), slowest {:.1} ms, {:.1} samples/ray",
        r.frames, r.ms_median, r.fps_median, r.ms_max, r.samples_per_ray
    );
    write_json(a.json, &r)
}
