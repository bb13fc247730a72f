//! Learns the signed distance field of a mesh (.obj, .gltf, .glb) through
//! the library handle, writes `DIR/snapshot.ngp` (which `ngp render`
//! reads) and exports the surface as `DIR/surface.obj`:
//!
//! ```text
//! cargo run --release --example train_sdf -- assets/knot.obj --steps 1000 --out run/knot [--device gpu]
//! cargo run --release -p ngp-cli -- render run/knot/snapshot.ngp --out run/knot_views
//! ```

#[path = "common/args.rs"]
mod args;

use ngp::Trainer;
use ngp::core::config::SdfConfig;
use ngp::core::mesh::Mesh;
use ngp::core::progress::Budget;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = args::Args::parse("assets/knot.obj", 1000)?;
    let mesh = Mesh::load(&a.input)?;
    let config = SdfConfig::default();
    // The GPU path has no Eikonal term.
    let backend = a.backend(config.eikonal_weight == 0.0)?;
    let mut t = Trainer::sdf(config, &mesh, 1337, &backend)?;
    println!("training the SDF of {} for {} steps on {}", a.input.display(), a.steps, t.where_());
    t.train(Budget::steps(a.steps), 100, &mut |e, _| {
        let Some((p, _)) = e.step() else { return };
        println!("step {:>5}  loss {:.6}  IoU {:.4}", p.step, p.loss, p.iou.unwrap_or(f64::NAN))
    })?;
    let snap = a.snapshot_path()?;
    t.snapshot()?.save(&snap)?;
    let surface = a.out.join("surface.obj");
    t.sdf_model()?.0.extract_mesh(256, true)?.save(&surface)?;
    println!("wrote {} and {}", snap.display(), surface.display());
    Ok(())
}
