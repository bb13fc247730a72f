//! Host work of a GPU SDF training step, before and after the batch moved
//! onto the device, interleaved step by step in one process:
//!
//! - after: `GpuSdfTrainer::record_step` (the sampler's and Adam's uniform
//!   writes and the recording), timed apart from the submission;
//! - before: what `step()` did on the CPU before recording until commit
//!   0e78a4b's parent: `MeshTruth::sample_batch` for the step, the Eikonal
//!   probes with the term on, and the uploads of positions, targets (and
//!   probes) through `queue.write_buffer` (into buffers of the same sizes
//!   that no kernel reads), plus the same recording;
//! - the submission, timed alone: on lavapipe it runs the step's kernels
//!   in the calling thread, so it is device work, not host work.
//!
//! `cargo run --release -p ngp-wgsl --example sdf_step_cpu -- MESH [STEPS]
//! [BATCH] [EIKONAL]`; a small field (8 levels, T = 2^14, 32 x 1).

use std::time::Instant;

use ngp_core::config::{HashGridConfig, MlpConfig, SdfConfig};
use ngp_core::mesh::Mesh;
use ngp_core::sdf::eikonal_probes;
use ngp_wgsl::sdf::GpuSdfTrainer;
use ngp_wgsl::{AdapterPolicy, GpuContext};

/// Steps before the measured ones (pipelines warm).
const WARM_UP: u32 = 3;
/// The run's seed.
const SEED: u64 = 1;

/// Mean and median of `v`, in ms.
fn stats(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v.iter().sum::<f64>() / v.len() as f64 * 1e3, v[v.len() / 2] * 1e3)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: sdf_step_cpu MESH [STEPS] [BATCH] [EIKONAL]";
    let mesh = Mesh::load(std::path::Path::new(args.get(1).ok_or(usage)?))?;
    let steps: u32 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(200);
    let batch: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(4096);
    let eikonal_weight: f32 = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(0.0);
    let ctx = GpuContext::new(AdapterPolicy::AllowSoftware)?;
    let cfg = SdfConfig {
        encoding: HashGridConfig::with_max_resolution(8, 2, 14, 8, 256.0),
        network: MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() },
        batch_size: batch,
        eikonal_weight,
        ..Default::default()
    };
    let mut t = GpuSdfTrainer::new(&ctx, cfg, &mesh, SEED)?;
    let b = batch as usize;
    let (pos_up, tgt_up, probes_up) =
        (ctx.zeros("old positions", b * 3)?, ctx.zeros("old targets", b)?, ctx.zeros("old probes", b / 8 * 12)?);
    for _ in 0..WARM_UP {
        t.step()?;
    }
    ctx.wait()?;
    let (mut after, mut before, mut submit) = (Vec::new(), Vec::new(), Vec::new());
    let start = Instant::now();
    for _ in 0..steps {
        // Before: the CPU's batch and its uploads, then a recording.
        let s = Instant::now();
        let (pos, target) = t.truth.sample_batch(&t.model.region, b, SEED, t.model.step);
        ctx.write(&pos_up, &pos);
        ctx.write(&tgt_up, &target);
        if eikonal_weight > 0.0 {
            ctx.write(&probes_up, &eikonal_probes(&pos));
        }
        let sampled = s.elapsed().as_secs_f64();
        // After: the recording alone (the batch is drawn on the device).
        let s = Instant::now();
        let commands = t.record_step();
        let recorded = s.elapsed().as_secs_f64();
        after.push(recorded);
        before.push(sampled + recorded);
        let s = Instant::now();
        ctx.submit([commands]);
        submit.push(s.elapsed().as_secs_f64());
    }
    ctx.wait()?;
    let total = start.elapsed().as_secs_f64();
    println!(
        "{}: {} triangles, batch {batch}, eikonal {eikonal_weight}, {steps} steps in {total:.1} s",
        ctx.info.name,
        mesh.triangles.len()
    );
    for (name, v) in [("host, before", &mut before), ("host, after", &mut after), ("submit", &mut submit)] {
        let (mean, median) = stats(v);
        println!("{name:>14}: mean {mean:8.3} ms, median {median:8.3} ms per step");
    }
    Ok(())
}
