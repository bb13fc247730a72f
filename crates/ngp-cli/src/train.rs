//! `ngp train` and `ngp render`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use ngp::core::config::{ImageConfig, Loss};
use ngp::core::image_io::{ImageKind, LinearImage};
use ngp::core::image_trainer::ImageModel;
use ngp::core::progress::{Budget, Progress};
use ngp::core::snapshot::Snapshot;

use crate::interrupt::OutDir;
use crate::{default_out, ensure_parent, fmt_bytes};

/// Training options shared by `ngp train` and `ngp bench nerf`.
#[derive(Args, Clone)]
pub struct TrainOptions {
    #[arg(long, default_value_t = 1337)]
    pub seed: u64,
    /// A tiny-cuda-nn style JSON preset (`encoding`, `network`, `optimizer`, `loss`, ...).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Samples per step (images: pixels; NeRF: compacted samples; overrides the config).
    #[arg(long)]
    pub batch: Option<u32>,
    /// Learning rate of hash tables and networks (overrides the config).
    #[arg(long)]
    pub lr: Option<f32>,
    /// NeRF: learning rate of the hash tables alone.
    #[arg(long)]
    pub grid_lr: Option<f32>,
    /// Decay of the EMA of the weights that evaluation, rendering and
    /// snapshots use (tiny-cuda-nn's `Ema`, e.g. 0.95 as instant-ngp's
    /// NeRF preset; 0: off, the raw weights). Overrides the config.
    #[arg(long)]
    pub ema: Option<f32>,
    /// Loss (huber, l2, l1, relativel2, mape; NeRF default huber, SDF default mape).
    #[arg(long)]
    pub loss: Option<String>,
    /// NeRF: drop frames whose image file is missing (else an error).
    #[arg(long)]
    pub skip_missing_images: bool,
    /// NeRF, COLMAP and nerfstudio folders: read the photos from
    /// `images_N/` (1, 2, 4 or 8); the intrinsics follow.
    #[arg(long, default_value_t = 1)]
    pub downscale: u32,
    /// NeRF: the scene's bounding cube, in unit cubes (1..=128, rounded to
    /// a power of two); overrides the layout's (COLMAP: from the points).
    #[arg(long)]
    pub aabb_scale: Option<f32>,
    /// NeRF: `split` (instant-ngp's density + colour networks, default) or
    /// `single` (the seed's single 4 x 64 network).
    #[arg(long)]
    pub network: Option<String>,
    /// SDF: weight lambda of the Eikonal term lambda * (|grad SDF| - 1)^2.
    #[arg(long)]
    pub eikonal: Option<f32>,
    /// `hash` (default), `dense`: every level a dense grid, no hashing
    /// (the seed's baseline; memory grows as the sum of N_l^3 * F), or
    /// `simplex`: the hash grid on the simplex lattice (d + 1 lookups per
    /// level instead of 2^d).
    #[arg(long)]
    pub encoding: Option<String>,
    /// Finest grid resolution N_max (the per-level scale follows from it).
    #[arg(long)]
    pub max_resolution: Option<f32>,
    /// The grid's levels x features per level, e.g. `16x2` (instant-ngp's
    /// classic grid), `8x4` or `6x8` (its later NeRF presets): the table
    /// size and the coarsest and finest resolutions are kept.
    #[arg(long, value_parser = parse_grid_shape)]
    pub grid: Option<(u32, u32)>,
    /// NeRF: `occupancy` (instant-ngp's grid, default), `uniform` or
    /// `proposal` (seed 001's proposal network).
    #[arg(long)]
    pub sampler: Option<String>,
    /// NeRF: samples per ray of `--sampler uniform` (default 64), or
    /// `N0,N1` / `N0,N1MIN,N1MAX` of `--sampler proposal` (default 32,32).
    #[arg(long, value_delimiter = ',')]
    pub samples: Vec<u32>,
    /// NeRF proposal sampler: samples of a second proposal network between
    /// the first and the fine samples (multi-level; e.g. --samples 256,48 --proposal-b 96).
    #[arg(long)]
    pub proposal_b: Option<u32>,
    /// NeRF: unbounded scene; contract space outside the unit cube
    /// (mip-NeRF 360) and sample rays out to 1000 (uniform or proposal sampler).
    #[arg(long)]
    pub contract: bool,
    /// NeRF proposal sampler: steps of the N1 annealing (after N1MIN warm-up steps).
    #[arg(long)]
    pub anneal_steps: Option<u32>,
    /// NeRF: a fixed number of rays per step (default: adapt to --batch samples).
    #[arg(long)]
    pub rays_per_step: Option<u32>,
    /// NeRF: weight of mip-NeRF 360's distortion loss (0: off; 0.01 there).
    #[arg(long)]
    pub distortion: Option<f32>,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
    #[command(flatten)]
    pub crop: crate::crop::CropArgs,
}

impl TrainOptions {
    /// Whether the user chose the batch (`--batch` or a preset), which the
    /// backend's default samples per step then leave alone.
    pub fn batch_chosen(&self) -> bool {
        self.batch.is_some() || self.config.is_some()
    }

    /// How the scene folder is read.
    pub fn load_options(&self) -> ngp::core::nerf::scene::LoadOptions {
        ngp::core::nerf::scene::LoadOptions {
            skip_missing_images: self.skip_missing_images,
            downscale: self.downscale,
            aabb_scale: self.aabb_scale,
        }
    }

    /// Applies `--lr`, `--grid-lr` and `--loss`.
    pub fn apply_optimizer(&self, adam: &mut ngp::core::config::AdamConfig, loss: &mut Loss) -> Result<()> {
        if let Some(lr) = self.lr {
            adam.learning_rate = lr;
            adam.grid_learning_rate = lr;
        }
        if let Some(lr) = self.grid_lr {
            adam.grid_learning_rate = lr;
        }
        self.apply_ema(adam)?;
        if let Some(l) = &self.loss {
            *loss = Loss::parse(l, None)
                .with_context(|| format!("unknown loss {l:?} (l2, l1, huber, relativel2, mape)"))?;
        }
        Ok(())
    }

    /// Applies `--ema` (in [0, 1)).
    pub fn apply_ema(&self, adam: &mut ngp::core::config::AdamConfig) -> Result<()> {
        if let Some(e) = self.ema {
            if !(0.0..1.0).contains(&e) {
                bail!("--ema must be in [0, 1) (0: off), got {e}");
            }
            adam.ema_decay = e;
        }
        Ok(())
    }

    /// Applies `--encoding` and `--max-resolution` to a grid configuration.
    pub fn apply_grid(&self, g: &mut ngp::core::config::HashGridConfig) -> Result<()> {
        match self.encoding.as_deref() {
            None | Some("hash") => {}
            Some("dense") => g.hashed = false,
            Some("simplex") => g.lattice = ngp::core::config::Lattice::Simplex,
            Some(o) => bail!("unknown encoding {o:?} (hash, dense, simplex)"),
        }
        if let Some((levels, features)) = self.grid {
            *g = g.with_levels(levels, features);
        }
        if let Some(n) = self.max_resolution {
            if !(n.is_finite() && n >= g.base_resolution as f32) {
                bail!("--max-resolution must be at least the base resolution {}", g.base_resolution);
            }
            let (hashed, lattice) = (g.hashed, g.lattice);
            *g = ngp::core::config::HashGridConfig::with_max_resolution(
                g.n_levels,
                g.n_features_per_level,
                g.log2_hashmap_size,
                g.base_resolution,
                n,
            );
            (g.hashed, g.lattice) = (hashed, lattice);
        }
        Ok(())
    }
}

/// `LxF` (levels x features per level) of `--grid`.
pub fn parse_grid_shape(s: &str) -> std::result::Result<(u32, u32), String> {
    let bad = || format!("expected LEVELSxFEATURES such as 16x2, 8x4 or 6x8, got {s:?}");
    let (l, f) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (l, f) = (l.trim().parse::<u32>().map_err(|_| bad())?, f.trim().parse::<u32>().map_err(|_| bad())?);
    // The grid's own rule on levels and features.
    ngp::core::config::HashGridConfig::nerf(1.0).with_levels(l, f).validate().map_err(|e| format!("{s:?}: {e}"))?;
    Ok((l, f))
}

#[derive(Args)]
pub struct TrainArgs {
    /// What to fit: an image (.png, .jpg, .jpeg, .exr), a mesh for an SDF
    /// (.obj, .gltf, .glb) or a NeRF scene folder (transforms.json,
    /// transforms_{train,test}.json, nerfstudio's transforms.json or a
    /// COLMAP model in sparse/0/).
    pub input: PathBuf,
    /// NeRF: the split to train on: `train` (default), `all`, `test`. For
    /// COLMAP and nerfstudio folders `train` leaves out every 8th image
    /// (the test split); instant-ngp's transforms.json has no splits.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Output folder: snapshot.ngp and render.png.
    #[arg(long, default_value_os_t = default_out())]
    pub out: PathBuf,
    /// Training steps (default 1000 when --seconds is not given either).
    #[arg(long)]
    pub steps: Option<u32>,
    /// Seconds of training.
    #[arg(long)]
    pub seconds: Option<f64>,
    #[command(flatten)]
    pub opts: TrainOptions,
    /// NeRF and SDF: write the snapshot every N steps (0: only at the end).
    #[arg(long, default_value_t = 1000)]
    pub snapshot_every: u32,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// NeRF: also write a summary (steps, training seconds, peak memory,
    /// field evaluations per ray, test-view PSNR) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// What a grid is called in the CLI's reports: `hash`, `dense` or `simplex`.
pub fn grid_kind(g: &ngp::core::config::HashGridConfig) -> &'static str {
    match (g.lattice, g.hashed) {
        (ngp::core::config::Lattice::Simplex, _) => "simplex",
        (_, true) => "hash",
        (_, false) => "dense",
    }
}

/// The image configuration of `--config`, `--batch`, `--lr`, `--encoding` and `--max-resolution`.
pub fn image_config(o: &TrainOptions) -> Result<ImageConfig> {
    let mut cfg = match o.config.as_deref() {
        Some(p) => ImageConfig::from_file(p)?,
        None => ImageConfig::default(),
    };
    if let Some(b) = o.batch {
        cfg.batch_size = b;
    }
    o.apply_grid(&mut cfg.encoding)?;
    if let Some(lr) = o.lr {
        cfg.optimizer.learning_rate = lr;
        cfg.optimizer.grid_learning_rate = lr;
    }
    o.apply_ema(&mut cfg.optimizer)?;
    cfg.validate()?;
    Ok(cfg)
}

pub fn load_target(input: &Path) -> Result<LinearImage> {
    if input.is_dir() {
        bail!("{}: is a folder; NeRF scenes are not supported by this version of ngp (images only)", input.display());
    }
    if ImageKind::of(input).is_none() {
        bail!("{}: unsupported file type (expected .png, .jpg, .jpeg, .exr, .obj, .gltf or .glb)", input.display());
    }
    Ok(LinearImage::load(input)?)
}

/// The progress bar of a training run; without a terminal (the bar hidden),
/// a plain line every `log_every` steps and at the end instead.
pub struct Reporter {
    pb: ProgressBar,
    budget: Budget,
    quiet: bool,
    log_every: u32,
}

impl Reporter {
    pub fn new(budget: Budget, quiet: bool) -> Self {
        let len = match (budget.steps, budget.seconds) {
            (Some(s), _) => s as u64,
            (None, Some(s)) => (s * 10.0) as u64,
            _ => 0,
        };
        let pb = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len) };
        pb.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        let log_every = budget.steps.map(|s| (s / 20).max(1)).unwrap_or(50);
        Self { pb, budget, quiet, log_every }
    }

    pub fn report(&self, p: &Progress, msg: String) {
        match self.budget.steps {
            Some(_) => self.pb.set_position(p.step as u64),
            None => self.pb.set_position((p.elapsed_s * 10.0) as u64),
        }
        if self.pb.is_hidden() && !self.quiet && (p.step.is_multiple_of(self.log_every) || p.finished) {
            println!("{msg}");
        }
        self.pb.set_message(msg);
    }

    pub fn finish(&self) {
        self.pb.finish();
    }

    /// A warning on stderr, above the bar (also with --quiet).
    pub fn warn(&self, w: &str) {
        self.pb.suspend(|| eprintln!("warning: {w}"));
    }
}

pub fn progress_message(p: &Progress) -> String {
    format!(
        "step {:>6}  loss {:.5}  PSNR {:5.2} dB  {:.2} M samples/s  lr {:.1e}",
        p.step,
        p.loss,
        p.psnr,
        p.samples_per_sec / 1e6,
        p.learning_rate
    )
}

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
    let reporter = Reporter::new(budget, a.quiet);
    let snap = a.out.join("snapshot.ngp");
    let res = t.train(budget, 10, &mut |p, _, _| reporter.report(p, progress_message(p)));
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
        a.device.cpu_only("SDF rendering")?;
        let model = ngp::core::sdf::SdfModel::from_snapshot(&snap, &a.snapshot)?;
        let (w, h) = (a.width.unwrap_or(512), a.height.unwrap_or(a.width.unwrap_or(512)));
        // Shaded and normal images in f32, and their PNGs.
        crate::check_render_size(w, h, 32)?;
        return crate::sdf::render(&model, a.orbit.unwrap_or(8), &required_out(&a)?, w, h);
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
    crate::check_render_size(w, h, 16)?;
    ensure_parent(&out)?;
    let t = std::time::Instant::now();
    let img = match a.device.pick()? {
        Some(ctx) => crate::device::render_image(&ctx, &a.device, &model, w, h)?,
        None => model.render(w, h),
    };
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
