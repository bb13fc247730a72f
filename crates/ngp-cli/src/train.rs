//! `ngp train` and `ngp render`.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use ngp::core::image_io::ImageKind;
use ngp::core::image_trainer::ImageModel;
use ngp::core::progress::Budget;
use ngp::core::snapshot::Snapshot;

use crate::interrupt::OutDir;
use crate::options::{TrainArgs, grid_kind, image_config, load_target};
use crate::output::{Reporter, ensure_parent, fmt_bytes, progress_message};

pub fn train(a: TrainArgs) -> Result<()> {
    if a.input.is_dir() {
        return crate::nerf::train(a);
    }
    a.opts.crop.refuse("images or meshes")?;
    if crate::sdf::is_mesh(&a.input) {
        return crate::sdf::train(a);
    }
    let target = load_target(&a.input)?;
    let cfg = image_config(&a.opts)?;
    let budget = match (a.steps, a.seconds) {
        (None, None) => Budget::steps(1000),
        (s, t) => Budget { steps: s, seconds: t, stop: None },
    };
    let out = OutDir::create(&a.out)?;
    let budget = crate::interrupt::watch(budget);
    let (backend, storage) = match a.opts.device.pick()? {
        Some(ctx) => {
            let storage = a.opts.device.storage(&ctx)?;
            (ngp::Backend::Gpu(ctx), storage)
        }
        None => (ngp::Backend::Cpu, ngp::gpu::shaders::Storage::F32),
    };
    let (batch, kind) = (cfg.batch_size, grid_kind(&cfg.encoding));
    let mut t = ngp::Trainer::image(cfg, &target, a.opts.seed, &backend, storage)?;
    println!(
        "training image {} ({}x{}) on {}, {batch} samples per step, {kind} grid",
        a.input.display(),
        target.width,
        target.height,
        t.where_(),
    );
    t.set_evaluations(a.eval_every, None)?;
    let reporter = Reporter::new(budget, a.quiet);
    let snap = a.out.join("snapshot.ngp");
    let res = t.train(budget, 10, &mut |e, _| {
        if let Some((p, _)) = reporter.step_of(e) {
            reporter.report(p, progress_message(p))
        }
    });
    reporter.finish();
    res.and_then(|()| Ok(t.snapshot()?.save(&snap)?)).map_err(|e| out.failed(e.into(), &snap, None))?;
    let steps = t.steps_taken();
    crate::interrupt::check(steps, &snap)?;
    let img = t.image_render(target.width, target.height)?;
    let (psnr, psnr_srgb) = crate::device::psnr_both(&img, &target);
    let render = a.out.join("render.png");
    img.save(&render)?;
    println!("trained {steps} steps; PSNR of the full image {psnr:.2} dB linear, {psnr_srgb:.2} dB sRGB");
    println!("wrote {} and {}", snap.display(), render.display());
    if let Some(b) = ngp::core::mem::peak_rss_bytes() {
        println!("peak memory {}", fmt_bytes(b));
    }
    Ok(())
}

#[derive(Args)]
pub struct RenderArgs {
    pub snapshot: PathBuf,
    /// Image snapshots: the output image, .png (sRGB, 8-bit) or .exr (linear
    /// float). NeRF and SDF snapshots: the output folder (NeRF: optional
    /// with --video).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// NeRF: render the cameras of this transforms file.
    #[arg(long)]
    pub transforms: Option<PathBuf>,
    /// NeRF: render N views on an orbit around the scene centre (z up).
    /// SDF: N sphere-traced views around the unit cube (y up; default 8).
    #[arg(long)]
    pub orbit: Option<u32>,
    /// NeRF: a camera path file: nerfstudio's camera-path JSON
    /// (`camera_path`, `render_width`/`render_height`, `fps`), or a
    /// transforms file of cameras.
    #[arg(long)]
    pub camera_path: Option<PathBuf>,
    /// NeRF: also encode the views as an H.264 video (.mp4) through ffmpeg.
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// NeRF video: frames per second (default: the camera path's, else 24).
    #[arg(long)]
    pub fps: Option<f32>,
    /// NeRF: also write expected depth (scene units) as NAME_depth.exr.
    #[arg(long)]
    pub depth: bool,
    /// NeRF: a ray stops once its transmittance falls below this
    /// (instant-ngp's interactive default 0.01; `ngp eval` uses 1e-4).
    #[arg(long, default_value_t = 0.01)]
    pub min_transmittance: f32,
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    #[command(flatten)]
    pub crop: crate::crop::CropArgs,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let snap = Snapshot::load(&a.snapshot)?;
    if snap.header.kind != "nerf" {
        a.crop.refuse(&format!("{:?} snapshots", snap.header.kind))?;
    }
    if snap.header.kind == "sdf" {
        if a.device.f16 {
            anyhow::bail!("--f16: SDF views are rendered in f32 on both backends; leave --f16 out");
        }
        let backend: ngp::Backend = a.device.pick()?.into();
        let model = ngp::core::sdf::SdfModel::from_snapshot(&snap, &a.snapshot)?;
        let (w, h) = (a.width.unwrap_or(512), a.height.unwrap_or(a.width.unwrap_or(512)));
        // Shaded and normal images in f32, and their PNGs.
        crate::output::check_render_size(w, h, 32)?;
        return crate::sdf::render(&model, a.orbit.unwrap_or(8), &required_out(&a)?, (w, h), &backend);
    }
    if snap.header.kind == "nerf" {
        let mut model = ngp::core::nerf::model::NerfModel::from_snapshot(&snap, &a.snapshot)?;
        a.crop.apply(&mut model)?;
        return crate::nerf::render(crate::nerf::NerfRenderArgs {
            model: &model,
            device: &a.device,
            transforms: a.transforms.as_deref().or(a.camera_path.as_deref()),
            orbit: a.orbit,
            out: a.out.as_deref(),
            video: a.video.as_deref(),
            fps: a.fps,
            width: a.width,
            height: a.height,
            depth: a.depth,
            min_transmittance: a.min_transmittance,
        });
    }
    // Image snapshots render to a file; NeRF snapshots (above) to a folder.
    let out = required_out(&a)?;
    if !matches!(ImageKind::of(&out), Some(ImageKind::Png | ImageKind::Exr)) {
        bail!("{}: unsupported output type (expected .png or .exr)", out.display());
    }
    let model = ImageModel::from_snapshot(&snap, &a.snapshot)?;
    // One given dimension keeps the aspect ratio.
    let (w, h) = match (a.width, a.height) {
        (Some(w), Some(h)) => (w, h),
        (Some(w), None) => (w, ((w as u64 * model.height as u64) / model.width as u64).max(1) as u32),
        (None, Some(h)) => (((h as u64 * model.width as u64) / model.height as u64).max(1) as u32, h),
        (None, None) => (model.width, model.height),
    };
    // Linear RGB f32 and its 8-bit or EXR encoding.
    crate::output::check_render_size(w, h, 16)?;
    ensure_parent(&out)?;
    let t = std::time::Instant::now();
    let (backend, storage) = match a.device.pick()? {
        Some(ctx) => {
            let storage = a.device.storage(&ctx)?;
            (ngp::Backend::Gpu(ctx), storage)
        }
        None => (ngp::Backend::Cpu, ngp::gpu::shaders::Storage::F32),
    };
    let img = ngp::backend::render_image(&model, w, h, &backend, storage)?;
    img.save(&out)?;
    println!("rendered {w}x{h} in {:.2} s to {}", t.elapsed().as_secs_f64(), out.display());
    Ok(())
}

/// `--out`, which image and SDF renders need (and --video is NeRF's only).
fn required_out(a: &RenderArgs) -> Result<PathBuf> {
    if a.video.is_some() {
        bail!("--video is for NeRF snapshots");
    }
    a.out.clone().ok_or_else(|| anyhow::anyhow!("give --out (the output image, or folder for SDF views)"))
}
