use ngp_core::config::*;
use ngp_core::mlp::*;
use std::time::Instant;
fn main() {
    let m1 = Mlp::new(&MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() }, 32, 16);
    let m2 = Mlp::new(&MlpConfig { n_neurons: 64, n_hidden_layers: 2, output_activation: Activation::Sigmoid, ..Default::default() }, 31, 3);
    let p1 = vec![0.01f32; m1.n_params];
    let p2 = vec![0.01f32; m2.n_params];
    let n = 256;
    let x = vec![0.5f32; n * 32];
    let mut s1 = MlpScratch::default();
    let mut s2 = MlpScratch::default();
    let reps = 200;
    let (mut a, mut b) = (f64::MAX, f64::MAX);
    for _ in 0..100 {
    let t = Instant::now();
    for _ in 0..reps { m1.forward(&p1, &x, 32, n, &mut s1); }
    a = a.min(t.elapsed().as_secs_f64());
    let t = Instant::now();
    for _ in 0..reps { m2.forward(&p2, &x, 32, n, &mut s2); }
    b = b.min(t.elapsed().as_secs_f64());
    }
    let macs1 = (32 * 64 + 64 * 16) as f64 * (n * reps) as f64;
    let macs2 = (31 * 64 + 64 * 64 + 64 * 3) as f64 * (n * reps) as f64;
    println!("density {:.1} GMAC/s ({:.3} us/row) colour {:.1} GMAC/s ({:.3} us/row)", macs1 / a / 1e9, a / (n * reps) as f64 * 1e6, macs2 / b / 1e9, b / (n*reps) as f64 * 1e6);
}
