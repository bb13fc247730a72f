//! Wall time of each kernel of an image-training step (sampler, fused
//! forward + loss + backward, Adam) and of the fused forward, at a given
//! batch on the best adapter: `cargo run --release -p ngp-wgsl --example
//! kernel_times -- [BATCH]`. The backward takes a realistic dL/d output
//! (random, the scale of an L2 loss's gradient over the batch), so its
//! scatter into the hash tables does the atomics a training step does (an
//! all-zero one skipped them). `ngp bench image --device gpu` gives the
//! same kernels' GPU times from timestamp queries (`per_kernel`).

use std::time::Instant;

use ngp_core::config::ImageConfig;
use ngp_wgsl::mlp::{FieldBackward, FieldForward, FieldShape, GpuField, Points};
use ngp_wgsl::shaders::{Scatter, Storage};
use ngp_wgsl::{AdapterPolicy, GpuContext};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let batch: usize = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(65536);
    let ctx = GpuContext::new(AdapterPolicy::AllowSoftware)?;
    println!("{}", ctx.describe());
    let cfg = ImageConfig::default();
    let field = ngp_core::field::ImageField::new(&cfg.encoding, &cfg.network, 3);
    let shape = FieldShape::new(&field.grid, &field.mlp, field.mlp_offset)?;
    let gpu = GpuField::new(&ctx, shape, Storage::F32, Scatter::Auto)?;
    let params = ctx.upload("params", &field.init_params(1))?;
    let pos = ctx.zeros("pos", batch * 2)?;
    let sampler = ngp_wgsl::sample::GpuSampler::new(&ctx)?;
    let mut rng = ngp_core::rng::Pcg32::new(7, 7);
    let d: Vec<f32> = (0..batch * 3).map(|_| rng.uniform(-1.0, 1.0) * 2.0 / (batch * 3) as f32).collect();
    let d_out = ctx.upload("d_out", &d)?;
    let grad = ctx.zeros("grad", field.n_params)?;
    let out = ctx.zeros("out", batch * 3)?;
    let (m, v) = (ctx.zeros("m", field.n_params)?, ctx.zeros("v", field.n_params)?);
    let adam = ngp_wgsl::adam::GpuAdam::new(&ctx, field.n_params, &field.groups())?;
    let time = |name: &str, f: &dyn Fn(&mut wgpu::CommandEncoder)| -> Result<(), Box<dyn std::error::Error>> {
        for rep in 0..3 {
            let t = Instant::now();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            f(&mut enc);
            ctx.submit([enc.finish()]);
            ctx.wait()?;
            if rep == 2 {
                println!("{name:>24}: {:8.2} ms", t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(())
    };
    time("sample", &|e| sampler.fill(&ctx, e, &pos, batch * 2, 1, 0).unwrap())?;
    time("fused forward", &|e| {
        gpu.forward(&ctx, e, FieldForward { params: &params, positions: &pos, out: &out }, Points::Buffer(batch))
            .unwrap()
    })?;
    time("fused backward", &|e| {
        gpu.backward(&ctx, e, FieldBackward { params: &params, positions: &pos, d_out: &d_out, grad: &grad }, batch)
            .unwrap()
    })?;
    let cfgo = cfg.optimizer.clone();
    time("adam", &|e| {
        adam.step(&ctx, e, &cfgo, 0, ngp_wgsl::adam::AdamBuffers { params: &params, m: &m, v: &v, grad: &grad })
            .unwrap()
    })?;
    println!("parameters: {}", field.n_params);
    Ok(())
}
