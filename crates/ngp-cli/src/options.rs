//! Arguments shared by the commands: the training options of `ngp train`
//! and `ngp bench nerf`, `ngp train`'s arguments, the grid's shape, and
//! the image targets.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use ngp::core::config::{ImageConfig, Loss};
use ngp::core::image_io::{ImageKind, LinearImage};

use crate::output::default_out;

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
    /// Evaluate every N steps (0: never) while training, not counted as
    /// training time: an image's whole-image PSNR, an SDF's IoU on 2^18
    /// points, a NeRF's PSNR and SSIM on its first --eval-views held-out
    /// views (the test split).
    #[arg(long, default_value_t = 0)]
    pub eval_every: u32,
    /// NeRF: held-out views of each --eval-every evaluation.
    #[arg(long, default_value_t = 1)]
    pub eval_views: usize,
    /// NeRF: render each --eval-every view at 1/N of its size (its ground
    /// truth averaged over the same pixel blocks).
    #[arg(long, default_value_t = 1)]
    pub eval_downscale: u32,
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
