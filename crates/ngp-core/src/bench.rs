//! Throughput benchmark of the standard instant-ngp NeRF field on the CPU:
//! training (forward + backward + Adam) and inference samples per second.

use std::time::Instant;

use crate::adam::Adam;
use crate::config::{AdamConfig, HashGridConfig};
use crate::field::{NerfField, NerfScratch};
use crate::field_block::{BLOCK, step_by_level};
use crate::parallel::SyncSlice;
use crate::parallel::Workers;
use crate::rng::Pcg32;
use serde::Serialize;

/// What [`bench_nerf_field`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct FieldBench {
    /// Samples per training step and per inference pass.
    pub batch: usize,
    /// Rayon threads used.
    pub threads: usize,
    /// Training throughput (forward, backward and Adam), samples per second.
    pub train_samples_per_sec: f64,
    /// Inference throughput (forward only), samples per second.
    pub inference_samples_per_sec: f64,
    /// Mean wall time of one training step, milliseconds.
    pub train_step_ms: f64,
    /// Parameters of the field (hash tables and both MLPs).
    pub n_params: usize,
    /// Training steps timed (the warm-up step excluded).
    pub train_steps: usize,
    /// Inference passes timed (the warm-up pass excluded).
    pub inference_passes: usize,
}

/// Random positions in the unit cube and unit directions: the worst case for
/// the hash tables' caches (a ray marcher's samples are more coherent).
pub fn random_samples(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Pcg32::new(seed, 3);
    let pos: Vec<f32> = (0..n * 3).map(|_| rng.next_f32()).collect();
    let mut dirs = Vec::with_capacity(n * 3);
    for _ in 0..n {
        let v = [rng.normal(), rng.normal(), rng.normal()];
        let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
        dirs.extend_from_slice(&[v[0] / r, v[1] / r, v[2] / r]);
    }
    (pos, dirs)
}

/// Trains the standard NeRF field on `grid` (instant-ngp's is
/// `HashGridConfig::nerf(1.0)`) for at least `min_seconds` (and 3 steps) at
/// `batch` samples per step after one warm-up step, then times inference
/// likewise.
pub fn bench_nerf_field(grid: &HashGridConfig, batch: usize, min_seconds: f64) -> FieldBench {
    let field = NerfField::new(grid);
    let mut params = field.init_params(1);
    let groups = field.groups();
    let cfg = AdamConfig::default();
    let mut adam = Adam::new(field.n_params);
    let mut workers: Workers<NerfScratch> = Workers::new(field.n_params);
    let (pos, dirs) = random_samples(batch, 7);
    let mut rng = Pcg32::new(9, 1);
    let target: Vec<f32> = (0..batch * 4).map(|_| rng.next_f32()).collect();
    let inv_n = 1.0 / batch as f32;

    // As the image trainer trains (crate::field_block): level-major blocks,
    // the networks' backward per worker, then the grid's by level inside
    // Adam's step.
    let step = |params: &mut Vec<f32>, adam: &mut Adam, workers: &mut Workers<NerfScratch>| {
        let p: &[f32] = params;
        workers.run(batch, batch, |w, s, n| {
            let mut loss = 0.0f32;
            let (pos, dirs) = (&pos[s * 3..(s + n) * 3], &dirs[s * 3..(s + n) * 3]);
            field.train_mlps(p, pos, dirs, n, &mut w.grad, &mut w.scratch, |a, sc| {
                let m = sc.sigma.len();
                sc.d_rgb.resize(m * 3, 0.0);
                sc.d_sigma.resize(m, 0.0);
                for i in 0..m {
                    let t = &target[(s + a + i) * 4..(s + a + i) * 4 + 4];
                    for c in 0..3 {
                        let d = sc.rgb()[i * 3 + c] - t[c];
                        loss += d * d;
                        sc.d_rgb[i * 3 + c] = 2.0 * d * inv_n;
                    }
                    let d = sc.sigma[i] - t[3];
                    loss += d * d;
                    sc.d_sigma[i] = 2.0 * d * inv_n;
                }
            });
            w.loss += loss as f64;
        });
        workers.take_loss();
        let ranges = workers.ranges(batch);
        let (mut grads, scratch) = workers.grads_and_scratch();
        let parts: Vec<(&[f32], &[f32])> =
            ranges.iter().zip(&scratch).map(|(&(s, n), sc)| (&pos[s * 3..(s + n) * 3], &sc.d_enc[..])).collect();
        step_by_level(adam, &cfg, &groups, params, &mut grads, &field.grid, &parts);
    };

    step(&mut params, &mut adam, &mut workers);
    let t0 = Instant::now();
    let mut steps = 0;
    while steps < 3 || t0.elapsed().as_secs_f64() < min_seconds {
        step(&mut params, &mut adam, &mut workers);
        steps += 1;
    }
    let train_time = t0.elapsed().as_secs_f64();

    let mut rgb = vec![0f32; batch * 4];
    let out = SyncSlice(rgb.as_mut_ptr(), rgb.len());
    for w in &mut workers.workers {
        w.scratch = NerfScratch::no_grad();
    }
    let infer = |workers: &mut Workers<NerfScratch>| {
        workers.run(batch, BLOCK, |w, s, n| {
            // SAFETY: workers write disjoint ranges [s, s + n) of `rgb`.
            let o = unsafe { out.range(s * 4, n * 4) };
            let (pos, dirs) = (&pos[s * 3..(s + n) * 3], &dirs[s * 3..(s + n) * 3]);
            field.infer_block(&params, pos, dirs, n, &mut w.scratch, |a, sc| {
                for i in 0..sc.sigma.len() {
                    o[(a + i) * 4..(a + i) * 4 + 3].copy_from_slice(&sc.rgb()[i * 3..i * 3 + 3]);
                    o[(a + i) * 4 + 3] = sc.sigma[i];
                }
            });
        });
    };
    infer(&mut workers);
    let t1 = Instant::now();
    let mut passes = 0;
    while passes < 3 || t1.elapsed().as_secs_f64() < min_seconds {
        infer(&mut workers);
        passes += 1;
    }
    let infer_time = t1.elapsed().as_secs_f64();
    std::hint::black_box(&rgb);
    FieldBench {
        batch,
        threads: rayon::current_num_threads(),
        train_samples_per_sec: (steps * batch) as f64 / train_time,
        inference_samples_per_sec: (passes * batch) as f64 / infer_time,
        train_step_ms: train_time * 1e3 / steps as f64,
        n_params: field.n_params,
        train_steps: steps,
        inference_passes: passes,
    }
}
