//! Throughput of the standard instant-ngp NeRF field on the GPU, the same
//! measurement as `ngp_core::bench::bench_nerf_field` on the CPU: hash grid
//! L=16, F=2, T=2^19, N_min 16, N_max 2048; density MLP 32 -> 64 -> 16; SH
//! degree 4 + 15 features -> 64 -> 64 -> 3. Training = the fused forward +
//! backward (dL/d(rgb, sigma) given) + Adam over all parameters; inference =
//! the fused forward. Uniform random positions and directions.

use std::time::Instant;

use ngp_core::config::{AdamConfig, HashGridConfig};
use ngp_core::field::NerfField;
use ngp_core::rng::Pcg32;

use crate::adam::{AdamBuffers, GpuAdam};
use crate::context::GpuContext;
use crate::error::Result;
use crate::nerf::{GpuNerfField, NerfBackward, NerfForward, OUT_FLOATS};
use crate::sample::GpuToF16;
use crate::shaders::{Scatter, Storage};

/// Samples per second of one measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldBenchGpu {
    /// Samples per training step and per inference pass.
    pub batch: usize,
    /// Training throughput (fused forward + backward, then Adam over all parameters, always in f32), samples per
    /// second.
    pub train_samples_per_sec: f64,
    /// Inference throughput (the fused forward, in the measured storage type), samples per second.
    pub inference_samples_per_sec: f64,
    /// Parameters of the field (hash tables and both MLPs).
    pub n_params: usize,
}

/// Submits `f` (one step each) until `min_seconds` have passed and at least
/// 3 batches of 4 steps ran, after a warm-up batch; returns steps per second.
fn timed(ctx: &GpuContext, min_seconds: f64, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let batch = |f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
        for _ in 0..4 {
            f()?;
        }
        ctx.wait()
    };
    batch(&mut f)?;
    let t = Instant::now();
    let mut runs = 0;
    while runs < 3 || t.elapsed().as_secs_f64() < min_seconds {
        batch(&mut f)?;
        runs += 1;
    }
    Ok(4.0 * runs as f64 / t.elapsed().as_secs_f64())
}

/// The standard field on the GPU (`storage` for the forward's 16-bit variant).
pub fn bench_nerf_field_gpu(
    ctx: &GpuContext,
    grid: &HashGridConfig,
    batch: usize,
    min_seconds: f64,
    storage: Storage,
) -> Result<FieldBenchGpu> {
    let field = NerfField::new(grid);
    let n = field.n_params;
    let fwd = GpuNerfField::new(ctx, &field, storage, Scatter::Auto)?;
    let train =
        if storage == Storage::F32 { None } else { Some(GpuNerfField::new(ctx, &field, Storage::F32, Scatter::Auto)?) };
    let train = train.as_ref().unwrap_or(&fwd);
    let adam = GpuAdam::new(ctx, n, &field.groups())?;
    let params = ctx.upload("params", &field.init_params(1))?;
    let (m, v, grad) = (ctx.zeros("m", n)?, ctx.zeros("v", n)?, ctx.zeros("grad", n)?);
    let (pos, dirs) = ngp_core::bench::random_samples(batch, 7);
    let (pos, dirs) = (ctx.upload("positions", &pos)?, ctx.upload("directions", &dirs)?);
    let mut rng = Pcg32::new(9, 1);
    let d: Vec<f32> = (0..batch * OUT_FLOATS).map(|_| rng.uniform(-1.0, 1.0) / batch as f32).collect();
    let d_out = ctx.upload("d_out", &d)?;
    let out = ctx.zeros("out", batch * OUT_FLOATS)?;
    let cfg = AdamConfig::default();
    let mut step = 0u32;
    let train_rate = timed(ctx, min_seconds, || {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let b = NerfBackward { params: &params, positions: &pos, dirs: &dirs, d_out: &d_out, grad: &grad };
        train.backward(ctx, &mut enc, b, batch)?;
        adam.step(ctx, &mut enc, &cfg, step, AdamBuffers { params: &params, m: &m, v: &v, grad: &grad })?;
        ctx.submit([enc.finish()]);
        step += 1;
        Ok(())
    })?;
    let p16 = if storage == Storage::F16 {
        let c = GpuToF16::new(ctx)?;
        let p = GpuToF16::alloc(ctx, n)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        c.convert(ctx, &mut enc, &params, &p, n)?;
        ctx.submit([enc.finish()]);
        Some(p)
    } else {
        None
    };
    let fparams = p16.as_ref().unwrap_or(&params);
    let infer_rate = timed(ctx, min_seconds, || {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        fwd.forward(ctx, &mut enc, NerfForward { params: fparams, positions: &pos, dirs: &dirs, out: &out }, batch)?;
        ctx.submit([enc.finish()]);
        Ok(())
    })?;
    Ok(FieldBenchGpu {
        batch,
        train_samples_per_sec: train_rate * batch as f64,
        inference_samples_per_sec: infer_rate * batch as f64,
        n_params: n,
    })
}
