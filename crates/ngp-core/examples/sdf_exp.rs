//! Dev experiment: SDF training settings on a mesh.
//! cargo run --release -p ngp-core --example sdf_exp -- MESH SECONDS LR LAMBDA LOSS BATCH
use ngp_core::config::{Loss, SdfConfig};
use ngp_core::mesh::Mesh;
use ngp_core::progress::Budget;
use ngp_core::sdf::SdfTrainer;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let mesh = Mesh::load(a[1].as_ref()).unwrap();
    let secs: f64 = a[2].parse().unwrap();
    let lr: f32 = a[3].parse().unwrap();
    let mut cfg = SdfConfig::default();
    cfg.optimizer.learning_rate = lr;
    cfg.optimizer.grid_learning_rate = lr;
    cfg.eikonal_weight = a[4].parse().unwrap();
    cfg.loss = Loss::parse(&a[5], None).unwrap();
    cfg.batch_size = a[6].parse().unwrap();
    let t0 = std::time::Instant::now();
    let mut t = SdfTrainer::new(cfg, &mesh, 1337).unwrap();
    println!("setup {:.3} s", t0.elapsed().as_secs_f64());
    timing(&t);
    if secs == 0.0 {
        return;
    }
    t.train(Budget { steps: None, seconds: Some(secs) }, 20, &mut |p, tr| {
        let iou = ngp_core::sdf::eval::iou(&tr.model, &tr.truth, 1 << 16, 7);
        println!(
            "step {} t {:.1} loss {:.5} running iou {:.4} iou {:.4} {:.0}k samples/s",
            p.step,
            p.elapsed_s,
            p.loss,
            p.iou.unwrap(),
            iou,
            p.samples_per_sec / 1e3
        );
    });
    for _ in 0..2 {
        let t1 = std::time::Instant::now();
        let m = t.model.extract_mesh(512, true).unwrap();
        println!(
            "mc512 {:.2} s, {} tris, {:?} open",
            t1.elapsed().as_secs_f64(),
            m.triangles.len(),
            ngp_core::mesh::mcubes::edge_use_counts(&m).0
        );
    }
    let t1 = std::time::Instant::now();
    let m = t.model.extract_mesh(256, false).unwrap();
    println!("mc256 {:.2} s, {} tris", t1.elapsed().as_secs_f64(), m.triangles.len());
    let c = ngp_core::sdf::eval::chamfer(&m, &t.truth, 1 << 17, 3);
    println!("chamfer {:?}", c);
    let (mut far_in, mut far_out, mut near) = (0, 0, 0);
    let mut examples = Vec::new();
    for p in &m.positions {
        let d = t.truth.bvh.signed_distance(*p);
        if d.abs() < 0.01 {
            near += 1
        } else if d < 0.0 {
            far_in += 1
        } else {
            far_out += 1;
            if examples.len() < 8 {
                examples.push((*p, d));
            }
        }
    }
    println!("vertices near {near} far inside {far_in} far outside {far_out}; region {:?}", t.model.region);
    for e in examples {
        println!("  {:?}", e);
    }
}

#[allow(dead_code)]
pub fn timing(t: &SdfTrainer) {
    use glam::Vec3;
    let mut rng = ngp_core::rng::Pcg32::new(1, 1);
    let n = 1 << 15;
    let pts: Vec<Vec3> = (0..n).map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32())).collect();
    let t0 = std::time::Instant::now();
    let s: f32 = pts.iter().map(|&p| t.truth.bvh.closest(p, f32::INFINITY).unwrap().dist).sum();
    println!("closest uniform {:.2} us", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t0 = std::time::Instant::now();
    let w: f32 = pts.iter().map(|&p| t.truth.bvh.winding_number(p)).sum();
    println!("winding uniform {:.2} us {s} {w}", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let near: Vec<Vec3> = (0..n).map(|_| t.truth.sampler.sample(&mut rng).0 + Vec3::splat(5e-4)).collect();
    let t0 = std::time::Instant::now();
    let s: f32 = near.iter().map(|&p| t.truth.bvh.closest(p, 1e-3).unwrap().dist).sum();
    println!("closest near {:.2} us", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
    let t0 = std::time::Instant::now();
    let w: f32 = near.iter().map(|&p| t.truth.bvh.winding_number(p)).sum();
    let t1 = std::time::Instant::now();
    let agree = near
        .iter()
        .filter(|&&p| (t.truth.bvh.signed_distance_within(p, 1e-3) < 0.0) == (t.truth.bvh.winding_number(p) > 0.5))
        .count();
    println!("near sign agreement {agree} of {n}; {:.2} us", t1.elapsed().as_secs_f64() * 1e6 / n as f64);
    println!("winding near {:.2} us {s} {w}", t0.elapsed().as_secs_f64() * 1e6 / n as f64);
}
