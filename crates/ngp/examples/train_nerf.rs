//! Trains a NeRF of a scene folder (instant-ngp / NeRF-synthetic
//! `transforms*.json`) through the library handle and writes
//! `DIR/snapshot.ngp`, which `ngp render`, `ngp eval` and `ngp view` read:
//!
//! ```text
//! cargo run --release --example train_nerf -- assets/scene --steps 300 --out run/nerf [--device gpu]
//! cargo run --release -p ngp-cli -- render run/nerf/snapshot.ngp --out run/views --orbit 4
//! ```

#[path = "common/args.rs"]
mod args;

use ngp::Trainer;
use ngp::core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp::core::nerf::scene::Scene;
use ngp::core::progress::Budget;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = args::Args::parse("assets/scene", 300)?;
    let scene = Scene::load(&a.input, "train")?;
    let config = NerfConfig::for_aabb_scale(scene.aabb_scale);
    let model = NerfModel::new(config, SceneFrame::of(&scene), 1337)?;
    let backend = a.backend(ngp::gpu::nerf_train::check_supported(&model.config).is_ok())?;
    let mut t = Trainer::nerf(model, scene, 1337, &backend)?;
    println!("training {} for {} steps on {}", a.input.display(), a.steps, t.where_());
    t.train(Budget::steps(a.steps), 50, &mut |e, _| {
        if let ngp::Event::Warning(w) = e {
            eprintln!("warning: {w}");
        }
        let Some((p, stats)) = e.step() else { return };
        println!("step {:>5}  loss {:.5}  PSNR {:5.2}  {stats}", p.step, p.loss, p.psnr)
    })?;
    let snap = a.snapshot_path()?;
    t.snapshot()?.save(&snap)?;
    println!("wrote {}", snap.display());
    Ok(())
}
