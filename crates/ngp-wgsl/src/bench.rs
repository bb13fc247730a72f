//! Throughput of the fused field on the GPU and of the same work on the
//! CPU: the standard instant-ngp NeRF grid (3D, L=16, F=2, T=2^19, N_min 16,
//! N_max 2048) and density MLP (32 -> 64 -> 16), trained (forward +
//! backward with a given dL/d output + Adam) and evaluated. The colour
//! network and SH encoding are not on the GPU yet, so this is the part of
//! `ngp_core::bench::bench_nerf_field` both backends run.

use std::time::Instant;

use ngp_core::adam::Adam;
use ngp_core::config::{AdamConfig, HashGridConfig};
use ngp_core::field::NerfField;
use ngp_core::grid::GridScratch;
use ngp_core::mlp::MlpScratch;
use ngp_core::parallel::{CHUNK, Workers};
use ngp_core::rng::Pcg32;
use serde_json::json;

use crate::adam::{AdamBuffers, GpuAdam};
use crate::context::GpuContext;
use crate::error::Result;
use crate::mlp::{FieldBackward, FieldForward, FieldShape, GpuField, Points};
use crate::shaders::{Scatter, Storage};

/// Samples per second of one measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct DensityBench {
    pub batch: usize,
    pub train_samples_per_sec: f64,
    pub inference_samples_per_sec: f64,
    pub n_params: usize,
}

impl DensityBench {
    pub fn to_json(&self) -> serde_json::Value {
        json!({"batch": self.batch, "train_samples_per_sec": self.train_samples_per_sec,
               "inference_samples_per_sec": self.inference_samples_per_sec, "n_params": self.n_params})
    }
}

struct Setup {
    field: NerfField,
    shape: FieldShape,
    params: Vec<f32>,
    pos: Vec<f32>,
    d_out: Vec<f32>,
}

fn setup(batch: usize) -> Result<Setup> {
    let field = NerfField::new(&HashGridConfig::nerf(1.0));
    let shape = FieldShape::new(&field.grid, &field.density, field.density_offset)?;
    let mut params = field.init_params(1);
    params.truncate(shape.n_params());
    let (pos, _) = ngp_core::bench::random_samples(batch, 7);
    let mut rng = Pcg32::new(9, 1);
    let d_out = (0..batch * 16).map(|_| rng.uniform(-1.0, 1.0) / batch as f32).collect();
    Ok(Setup { field, shape, params, pos, d_out })
}

fn timed(min_seconds: f64, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up
    let t = Instant::now();
    let mut runs = 0;
    while runs < 3 || t.elapsed().as_secs_f64() < min_seconds {
        f()?;
        runs += 1;
    }
    Ok(runs as f64 / t.elapsed().as_secs_f64())
}

/// The GPU figures (`storage` for the forward's 16-bit variant).
pub fn bench_density_gpu(ctx: &GpuContext, batch: usize, min_seconds: f64, storage: Storage) -> Result<DensityBench> {
    let s = setup(batch)?;
    let n = s.shape.n_params();
    let fwd = GpuField::new(ctx, s.shape.clone(), storage, Scatter::Auto)?;
    let bwd = if storage == Storage::F32 {
        None
    } else {
        Some(GpuField::new(ctx, s.shape.clone(), Storage::F32, Scatter::Auto)?)
    };
    let train_field = bwd.as_ref().unwrap_or(&fwd);
    let groups: Vec<_> = s.field.groups().into_iter().filter(|g| g.end <= n).collect();
    let adam = GpuAdam::new(ctx, n, &groups)?;
    let params = ctx.upload("params", &s.params)?;
    let (m, v, grad) = (ctx.zeros("m", n)?, ctx.zeros("v", n)?, ctx.zeros("grad", n)?);
    let pos = ctx.upload("positions", &s.pos)?;
    let d_out = ctx.upload("d_out", &s.d_out)?;
    let out = ctx.zeros("out", batch * 16)?;
    let params16 = if storage == Storage::F16 {
        let c = crate::sample::GpuToF16::new(ctx)?;
        let p16 = crate::sample::GpuToF16::alloc(ctx, n)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        c.convert(ctx, &mut enc, &params, &p16, n);
        ctx.queue.submit([enc.finish()]);
        Some(p16)
    } else {
        None
    };
    let cfg = AdamConfig::default();
    let mut step = 0u32;
    let train_rate = timed(min_seconds, || {
        // Several steps per wait, as a training loop submits them.
        for _ in 0..4 {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            let b = FieldBackward { params: &params, positions: &pos, d_out: &d_out, grad: &grad };
            train_field.backward(ctx, &mut enc, b, batch)?;
            adam.step(ctx, &mut enc, &cfg, step, AdamBuffers { params: &params, m: &m, v: &v, grad: &grad })?;
            ctx.queue.submit([enc.finish()]);
            step += 1;
        }
        ctx.wait()
    })? * 4.0;
    let fparams = params16.as_ref().unwrap_or(&params);
    let infer_rate = timed(min_seconds, || {
        for _ in 0..4 {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            fwd.forward(
                ctx,
                &mut enc,
                FieldForward { params: fparams, positions: &pos, out: &out },
                Points::Buffer(batch),
            )?;
            ctx.queue.submit([enc.finish()]);
        }
        ctx.wait()
    })? * 4.0;
    Ok(DensityBench {
        batch,
        train_samples_per_sec: train_rate * batch as f64,
        inference_samples_per_sec: infer_rate * batch as f64,
        n_params: n,
    })
}

#[derive(Default)]
struct Scratch {
    gs: GridScratch,
    enc: Vec<f32>,
    ms: MlpScratch,
    d_enc: Vec<f32>,
}

/// The same work on the CPU (ngp-core's grid and MLP, rayon workers).
pub fn bench_density_cpu(batch: usize, min_seconds: f64) -> Result<DensityBench> {
    let s = setup(batch)?;
    let (geom, mlp, off) = (&s.shape.geom, &s.shape.mlp, s.shape.mlp_offset);
    let n = s.shape.n_params();
    let ne = geom.n_output_dims();
    let groups: Vec<_> = s.field.groups().into_iter().filter(|g| g.end <= n).collect();
    let cfg = AdamConfig::default();
    let mut params = s.params.clone();
    let mut adam = Adam::new(n);
    let mut workers: Workers<Scratch> = Workers::new(n);
    let train_rate = timed(min_seconds, || {
        let p: &[f32] = &params;
        workers.run(batch, CHUNK, |w, st, len| {
            let sc = &mut w.scratch;
            sc.enc.resize(len * ne, 0.0);
            geom.forward(&p[..off], &s.pos[st * 3..(st + len) * 3], len, &mut sc.enc, ne, &mut sc.gs);
            mlp.forward(&p[off..], &sc.enc, ne, len, &mut sc.ms);
            sc.d_enc.resize(len * ne, 0.0);
            let (gg, gm) = w.grad.split_at_mut(off);
            mlp.backward(
                &p[off..],
                &sc.enc,
                ne,
                &s.d_out[st * 16..(st + len) * 16],
                gm,
                Some(&mut sc.d_enc),
                &mut sc.ms,
            );
            geom.backward(&sc.d_enc, ne, gg, &sc.gs);
        });
        adam.step(&cfg, &groups, &mut params, &mut workers.grads());
        Ok(())
    })?;
    for w in &mut workers.workers {
        w.scratch.gs = GridScratch::no_grad();
    }
    let p: &[f32] = &params;
    let infer_rate = timed(min_seconds, || {
        workers.run(batch, CHUNK, |w, st, len| {
            let sc = &mut w.scratch;
            sc.enc.resize(len * ne, 0.0);
            geom.forward(&p[..off], &s.pos[st * 3..(st + len) * 3], len, &mut sc.enc, ne, &mut sc.gs);
            mlp.forward(&p[off..], &sc.enc, ne, len, &mut sc.ms);
            std::hint::black_box(sc.ms.output());
        });
        Ok(())
    })?;
    Ok(DensityBench {
        batch,
        train_samples_per_sec: train_rate * batch as f64,
        inference_samples_per_sec: infer_rate * batch as f64,
        n_params: n,
    })
}
