//! Parity of the GPU's uniform sampler (bounded, and contracted for
//! unbounded scenes) against the CPU's (`ngp_core::nerf::sampler`): the
//! samples of a training batch, one training step's gradient and loss, and
//! a render.

use ngp_core::nerf::model::NerfModel;
use ngp_core::nerf::occupancy::intersect_cube;
use ngp_core::nerf::sampler::{Sampler, ray_span, s_to_t};

use crate::context::test_context;
use crate::march::RAY_GEO_FLOATS;
use crate::nerf_train::{GpuNerfModel, GpuNerfTrainer};
use crate::parity_nerf::{
    assert_renders_close, cpu_step, cpu_step_with_distortion, model, rays_only, read_batch, read_compacted, scene,
};
use crate::sample::pcg_hash;

/// Samples per ray of the tests.
const N: u32 = 24;

/// The parity model ([`model`]) with the uniform sampler, contracted or not.
fn uniform_model(contract: bool, rays: u32) -> NerfModel {
    let mut m = model(&scene("train"), 1.0, rays);
    m.config.sampler = Sampler::Uniform { n: N };
    m.config.contract = contract;
    m
}

/// The Rust mirror of the device's per-sample jitter of training ray `r`'s
/// sample `j` (march.wgsl `uniform_ray`).
fn jitter(seed: u32, step: u32, r: u32, j: u32) -> f32 {
    let key = pcg_hash(seed ^ pcg_hash(step.wrapping_add(0x9e37_79b9)));
    let key = pcg_hash(key ^ 0x68bc_21eb);
    (pcg_hash((r * N + j) ^ key) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A training batch: every ray that meets the cube (every ray, contracted)
/// has N samples, sample j at the mirror's jitter within stratum j of its
/// span, t and dt rtol 1e-5 (1e-4 contracted: disparity-linear spacing
/// divides by small numbers), positions atol 1e-5 through the CPU's
/// `to_field` (with the contraction); then the batch's gradient and loss
/// against the CPU's photometric op, every sample used.
#[test]
fn uniform_sampler_batches_and_steps_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    // Bounded, contracted, and bounded with a crop box (spans clipped to it).
    for (contract, crop) in [(false, false), (true, false), (false, true)] {
        let n_rays = 512;
        let mut m = uniform_model(contract, n_rays as u32);
        if crop {
            m.set_crop(Some(crate::parity_crop::part_of_scene(&m))).unwrap();
        }
        let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 7).unwrap();
        rays_only(&mut t, n_rays);
        let b = read_batch(&t, n_rays);
        let rtol = if contract { 1e-4 } else { 1e-5 };
        let mut hit = 0;
        for r in 0..n_rays {
            let g = &b.geo[r * RAY_GEO_FLOATS..(r + 1) * RAY_GEO_FLOATS];
            let (o, d) = ([g[0], g[1], g[2]], [g[3], g[4], g[5]]);
            let span = ray_span(&m.march, contract, o, d);
            let (a, e) = (b.offsets[r] as usize, b.offsets[r + 1] as usize);
            let Some(span) = span else {
                assert_eq!(e, a, "ray {r} misses the cube but has samples");
                continue;
            };
            hit += 1;
            assert_eq!(e - a, N as usize, "ray {r}: {} samples", e - a);
            for j in 0..N {
                let s = a + j as usize;
                let (s0, s1) = (j as f32 / N as f32, (j + 1) as f32 / N as f32);
                let u = jitter(7, 0, r as u32, j);
                let want_t = s_to_t(s0 + u * (s1 - s0), span, contract);
                let want_dt = s_to_t(s1, span, contract) - s_to_t(s0, span, contract);
                let (gdt, gt) = (b.dtt[s * 2], b.dtt[s * 2 + 1]);
                assert!((gt - want_t).abs() <= rtol * want_t.abs(), "ray {r} sample {j}: t {gt} vs {want_t}");
                assert!((gdt - want_dt).abs() <= rtol * want_dt.abs(), "ray {r} sample {j}: dt {gdt} vs {want_dt}");
                let p = m.to_field([o[0] + gt * d[0], o[1] + gt * d[1], o[2] + gt * d[2]]);
                for k in 0..3 {
                    assert!((b.pos[s * 3 + k] - p[k]).abs() < 1e-5, "ray {r} sample {j}: position");
                    assert_eq!(b.dirs[s * 3 + k], d[k], "ray {r} sample {j}: direction");
                }
            }
        }
        // The crop box holds a fifth of the cube's width on x: fewer rays meet it, but some.
        let want = if crop { n_rays / 8 } else { n_rays / 2 };
        assert!(hit > want, "crop {crop}: {hit} of {n_rays} rays meet the cube");
        if crop {
            let whole = (0..n_rays).filter(|r| {
                let g = &b.geo[r * RAY_GEO_FLOATS..];
                intersect_cube([g[0], g[1], g[2]], [g[3], g[4], g[5]], m.march.aabb_lo, m.march.aabb_hi).is_some()
            });
            assert!(whole.count() > hit, "the crop box clips no ray");
        }
        // Every sample is used (no early stop, as the CPU's uniform sampler).
        let oc: Vec<u32> = ctx.read("offsets_c", &t.bufs.offsets_c, n_rays + 1).unwrap();
        assert_eq!(oc, b.offsets, "contract {contract}: the uniform sampler's samples are all used");
        let n_params = m.params.len();
        let g: Vec<f32> = ctx.read("grad", &t.grad, n_params).unwrap();
        let (cpu, cpu_loss) = cpu_step(&m, &b, n_rays);
        let scale = cpu.iter().fold(0f32, |a, b| a.max(b.abs()));
        assert!(scale > 0.0, "no gradient");
        crate::parity::assert_close(
            &format!("uniform step gradient (contract {contract})"),
            &g,
            &cpu,
            1e-3 * scale,
            1e-3,
        );
        let (loss, _) = t.last_stats().unwrap();
        let cpu_loss = cpu_loss / (n_rays * 3) as f64;
        assert!((loss - cpu_loss).abs() <= 1e-4 * cpu_loss, "contract {contract}: loss {loss} vs {cpu_loss}");
    }
}

/// A render (60 x 50, centred samples, rays stopping once opaque) of the
/// uniform-sampler model, bounded and contracted: colour, depth and opacity
/// against the CPU's render, mean |diff| < 1e-4 and at most 0.2% of the
/// values off by more than 1e-3.
#[test]
fn uniform_sampler_renders_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let test = scene("test");
    for contract in [false, true] {
        let m = uniform_model(contract, 256);
        let mut g = GpuNerfModel::new(&ctx, &m).unwrap();
        let fr = &test.frames[0];
        let k = fr.intrinsics.resized(60, 50);
        let cpu = m.render_view(fr, &k, [1.0; 3]);
        let gpu = g.render_eval(fr, &k, [1.0; 3]).unwrap();
        assert_renders_close(&format!("contract {contract}"), &gpu, &cpu);
        assert!(cpu.opacity.iter().any(|&o| o > 0.1), "the view should see the field");
    }
}

/// The distortion loss (weight 1, strong enough to dominate the
/// gradient's check) with the occupancy and the uniform samplers: the
/// step's gradient against the CPU's photometric and distortion ops on the
/// compacted batch the device composited (as the CPU trainer's kept
/// samples); the photometric loss unchanged.
#[test]
fn distortion_loss_gradients_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let n_rays = 256;
    for uniform in [false, true] {
        let mut m = if uniform { uniform_model(false, n_rays as u32) } else { model(&sc, 1.0, n_rays as u32) };
        let (g0, l0) = {
            let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 5).unwrap();
            rays_only(&mut t, n_rays);
            (ctx.read::<f32>("grad", &t.grad, m.params.len()).unwrap(), t.last_stats().unwrap().0)
        };
        m.config.distortion_weight = 1.0;
        let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 5).unwrap();
        rays_only(&mut t, n_rays);
        let b = read_compacted(&t, n_rays);
        let g: Vec<f32> = ctx.read("grad", &t.grad, m.params.len()).unwrap();
        let (cpu, _, cpu_dist) = cpu_step_with_distortion(&m, &b, n_rays);
        let scale = cpu.iter().fold(0f32, |a, b| a.max(b.abs()));
        let moved = g.iter().zip(&g0).filter(|(a, b)| (*a - *b).abs() > 1e-2 * scale).count();
        assert!(moved > 100, "uniform {uniform}: the distortion loss moved only {moved} gradients");
        crate::parity::assert_close(&format!("distortion gradient (uniform {uniform})"), &g, &cpu, 1e-3 * scale, 1e-3);
        let (loss, _) = t.last_stats().unwrap();
        assert_eq!(loss, l0, "uniform {uniform}: the reported loss is the photometric one");
        let dist = t.last_distortion_loss().unwrap();
        assert!(cpu_dist > 0.0, "uniform {uniform}: no distortion loss");
        assert!(
            (dist - cpu_dist).abs() <= 1e-4 * cpu_dist,
            "uniform {uniform}: distortion loss {dist} vs CPU {cpu_dist}"
        );
    }
}

/// The uniform sampler's steps, with contraction, the distortion loss and
/// the EMA of the weights, are bound once as the occupancy sampler's: no
/// buffer or bind group per step, no blocking wait, one submission each.
#[test]
fn uniform_sampler_steps_create_nothing_and_never_wait() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let mut m = uniform_model(true, 64);
    m.config.distortion_weight = 0.01;
    m.config.optimizer.ema_decay = 0.95;
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    t.step().unwrap();
    ctx.wait().unwrap();
    let c = crate::context::assert_steps_create_nothing(&ctx, 3, || t.step());
    assert!(c.dispatches >= 9 * 3, "{c:?}");
}

/// What the GPU refuses, by name: more uniform samples or proposal fine
/// samples per ray than a ray may march.
#[test]
fn the_gpu_refuses_too_many_samples() {
    let mut m = uniform_model(false, 64);
    m.config.sampler = Sampler::Uniform { n: 4096 };
    let e = crate::nerf_train::check_supported(&m.config).unwrap_err().to_string();
    assert!(e.contains("at most") && e.contains("4096"), "{e}");
    let pc = ngp_core::nerf::sampler::ProposalConfig { n1_max: 2048, ..Default::default() };
    m.config.sampler = Sampler::Proposal(pc);
    let e = crate::nerf_train::check_supported(&m.config).unwrap_err().to_string();
    assert!(e.contains("fine samples") && e.contains("2048"), "{e}");
    m.config.sampler = Sampler::Proposal(Default::default());
    assert!(crate::nerf_train::check_supported(&m.config).is_ok());
}
