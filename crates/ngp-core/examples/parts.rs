//! Single-thread timing of the NeRF field's parts (development aid).
use ngp_core::config::HashGridConfig;
use ngp_core::field::{NerfField, NerfScratch};
use ngp_core::grid::GridScratch;
use ngp_core::mlp::MlpScratch;
use std::time::Instant;

fn main() {
    let chunk: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let log2t: u32 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(19);
    let f = NerfField::new(&HashGridConfig { log2_hashmap_size: log2t, ..HashGridConfig::nerf(1.0) });
    let p = f.init_params(1);
    let n = 1 << 16;
    let (pos, dirs) = ngp_core::bench::random_samples(n, 1);
    let mut enc = vec![0f32; chunk * 32];
    let mut gs = GridScratch::no_grad();
    let reps = 5;
    let t = Instant::now();
    for _ in 0..reps {
        for c in (0..n).step_by(chunk) {
            f.grid.forward(&p, &pos[c * 3..], chunk, &mut enc, 32, &mut gs);
        }
    }
    let grid_ns = t.elapsed().as_nanos() as f64 / (reps * n) as f64;
    let mut ms = MlpScratch::default();
    let t = Instant::now();
    for _ in 0..reps {
        for _c in (0..n).step_by(chunk) {
            f.density.forward(&p[f.density_offset..], &enc, 32, chunk, &mut ms);
        }
    }
    let dens_ns = t.elapsed().as_nanos() as f64 / (reps * n) as f64;
    let cin = vec![0.1f32; chunk * 31];
    let t = Instant::now();
    for _ in 0..reps {
        for _c in (0..n).step_by(chunk) {
            f.colour.forward(&p[f.colour_offset..], &cin, 31, chunk, &mut ms);
        }
    }
    let col_ns = t.elapsed().as_nanos() as f64 / (reps * n) as f64;
    let mut s = NerfScratch::default();
    let t = Instant::now();
    for _ in 0..reps {
        for c in (0..n).step_by(chunk) {
            f.forward(&p, &pos[c * 3..], &dirs[c * 3..], chunk, &mut s);
        }
    }
    let all_ns = t.elapsed().as_nanos() as f64 / (reps * n) as f64;
    println!(
        "per sample, one thread: grid {grid_ns:.0} ns, density mlp {dens_ns:.0} ns, colour mlp {col_ns:.0} ns, whole forward {all_ns:.0} ns"
    );
}
