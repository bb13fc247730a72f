//! Learns the signed distance field of a mesh (.obj, .gltf, .glb) through
//! the library handle, writes a snapshot and exports the surface:
//!
//! ```text
//! cargo run --release -p ngp --example train_sdf -- assets/knot.obj 1000 run/knot.ngp
//! cargo run --release -p ngp-cli -- render run/knot.ngp --out run/knot_views
//! ```

use std::path::PathBuf;

use ngp::core::config::SdfConfig;
use ngp::core::mesh::Mesh;
use ngp::core::progress::Budget;
use ngp::{Backend, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mesh_path = PathBuf::from(args.next().unwrap_or_else(|| "assets/knot.obj".into()));
    let steps: u32 = args.next().map_or(Ok(1000), |s| s.parse())?;
    let out = PathBuf::from(args.next().unwrap_or_else(|| "sdf.ngp".into()));

    let mesh = Mesh::load(&mesh_path)?;
    let mut t = Trainer::sdf(SdfConfig::default(), &mesh, 1337, &Backend::Cpu)?;
    t.train(Budget::steps(steps), 100, &mut |p, _, _| {
        println!("step {:>5}  loss {:.6}  IoU {:.4}", p.step, p.loss, p.iou.unwrap_or(f64::NAN))
    })?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    t.snapshot()?.save(&out)?;
    let (model, _) = t.sdf_model()?;
    let surface = out.with_extension("obj");
    model.extract_mesh(256, true)?.save(&surface)?;
    println!("wrote {} and {}", out.display(), surface.display());
    Ok(())
}
