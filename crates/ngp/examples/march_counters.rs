//! The training march's counters on a trained model: loads a NeRF
//! snapshot and the scene it was trained on, trains STEPS more steps from
//! it on the chosen device, and prints the run's march counters (samples
//! marched and kept per training ray, density evaluations per kept
//! sample) as JSON. Both backends march the same trained model, so their
//! figures compare (docs/BENCHMARKS.md):
//!
//! ```text
//! cargo run --release -p ngp --example march_counters -- SNAPSHOT SCENE_DIR [STEPS] [cpu|gpu]
//! ```

use std::path::PathBuf;

use ngp::core::nerf::model::NerfModel;
use ngp::core::nerf::scene::Scene;
use ngp::core::progress::Budget;
use ngp::core::snapshot::Snapshot;
use ngp::{Device, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [snap, dir, rest @ ..] = args.as_slice() else {
        return Err("usage: march_counters SNAPSHOT SCENE_DIR [STEPS] [cpu|gpu]".into());
    };
    let steps: u32 = rest.first().map_or(Ok(20), |s| s.parse())?;
    let device = match rest.get(1).map(String::as_str) {
        None | Some("cpu") => Device::Cpu,
        Some("gpu") => Device::Gpu,
        Some(d) => return Err(format!("unknown device {d:?} (cpu or gpu)").into()),
    };
    let snap_path = PathBuf::from(snap);
    let model = NerfModel::from_snapshot(&Snapshot::load(&snap_path)?, &snap_path)?;
    let scene = Scene::load(&PathBuf::from(dir), "train")?;
    let backend = device.for_nerf(&model.config)?;
    let mut t = Trainer::nerf(model, scene, 7, &backend)?;
    t.train(Budget::steps(steps), u32::MAX, &mut |_, _| {})?;
    let c = t.nerf_march_counters()?;
    let out = serde_json::json!({ "device": t.where_(), "steps": t.steps_taken(), "march": c });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
