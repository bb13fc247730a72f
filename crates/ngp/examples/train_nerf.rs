//! Trains a NeRF of a scene folder (instant-ngp / NeRF-synthetic
//! `transforms*.json`) through the library handle and writes a snapshot
//! that `ngp render`, `ngp eval` and `ngp view` read:
//!
//! ```text
//! cargo run --release -p ngp --example train_nerf -- assets/scene 300 run/nerf.ngp
//! cargo run --release -p ngp-cli -- render run/nerf.ngp --out run/views --orbit 4
//! ```
//!
//! It runs on a hardware GPU when there is one (and the configuration's
//! features run there), else on the CPU.

use std::path::PathBuf;

use ngp::core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp::core::nerf::scene::Scene;
use ngp::core::progress::Budget;
use ngp::gpu::{AdapterPolicy, GpuContext};
use ngp::{Backend, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().unwrap_or_else(|| "assets/scene".into()));
    let steps: u32 = args.next().map_or(Ok(300), |s| s.parse())?;
    let out = PathBuf::from(args.next().unwrap_or_else(|| "nerf.ngp".into()));

    let scene = Scene::load(&dir, "train")?;
    let config = NerfConfig::for_aabb_scale(scene.aabb_scale);
    let model = NerfModel::new(config, SceneFrame::of(&scene), 1337)?;
    let backend = match GpuContext::new(AdapterPolicy::HardwareOnly) {
        Ok(ctx) if ngp::gpu::nerf_train::check_supported(&model.config).is_ok() => Backend::Gpu(ctx),
        _ => Backend::Cpu,
    };
    let mut t = Trainer::nerf(model, scene, 1337, &backend)?;
    println!("training {} for {steps} steps on {}", dir.display(), t.where_());
    t.train(Budget::steps(steps), 50, &mut |p, stats, _| {
        println!("step {:>5}  loss {:.5}  PSNR {:5.2}  {stats}", p.step, p.loss, p.psnr)
    })?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    t.snapshot()?.save(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}
