//! Parity of the GPU NeRF path against the CPU (ngp-core, the oracle) on
//! the bundled scene (assets/scene, 40 RGBA views): ray generation,
//! marching through a partly empty occupancy grid (one cascade, and three
//! with cone-angle steps), one full training step (gradient, loss and the
//! Adam update), the grid update, rendering, and snapshots moving between
//! the backends.

use ngp_core::adam::Adam;
use ngp_core::config::{HashGridConfig, Lattice, Loss};
use ngp_core::field::{NerfNetwork, NerfScratch};
use ngp_core::nerf::camera::ray;
use ngp_core::nerf::model::{NerfConfig, NerfModel, NetworkKind, RenderedView, SceneFrame};
use ngp_core::nerf::occupancy::{CELLS, MAX_SAMPLES_PER_RAY, MIN_STEP, MIN_TRANSMITTANCE};
use ngp_core::nerf::ops::{SampleBatch, photometric};
use ngp_core::nerf::scene::Scene;
use ngp_core::nerf::schedule::target_on_background;
use ngp_core::nerf::step::NerfOps;
use ngp_core::rng::Pcg32;

use crate::context::test_context;
use crate::march::RAY_GEO_FLOATS;
use crate::nerf_train::{GpuNerfModel, GpuNerfTrainer};
use crate::sample::uniform;

pub(crate) fn scene(split: &str) -> Scene {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
    Scene::load(&dir, split).unwrap()
}

/// A small field (6 levels, T = 2^14) with random grid features, and an
/// occupancy grid whose cells are occupied inside a ball of radius 0.3
/// around the centre and at random elsewhere (1 in 8).
pub(crate) fn model(scene: &Scene, aabb_scale: f32, rays: u32) -> NerfModel {
    model_on(scene, aabb_scale, rays, Lattice::Cubic)
}

/// As [`model`], its grid on `lattice`.
pub(crate) fn model_on(scene: &Scene, aabb_scale: f32, rays: u32, lattice: Lattice) -> NerfModel {
    model_with(scene, aabb_scale, rays, lattice, NetworkKind::Split)
}

/// As [`model_on`] with the `network` kind.
pub(crate) fn model_with(
    scene: &Scene,
    aabb_scale: f32,
    rays: u32,
    lattice: Lattice,
    network: NetworkKind,
) -> NerfModel {
    let frame = SceneFrame {
        aabb_scale,
        scale: scene.scale,
        offset: scene.offset,
        has_alpha: scene.has_alpha,
        ..Default::default()
    };
    let cfg = NerfConfig {
        encoding: HashGridConfig {
            n_levels: 6,
            n_features_per_level: 2,
            log2_hashmap_size: 14,
            base_resolution: 16,
            per_level_scale: 2.0,
            hashed: true,
            lattice,
        },
        loss: Loss::Huber { delta: 0.1 },
        rays_per_step: Some(rays),
        // Room for every sample of the rays (capacity: twice this).
        target_samples: rays * 256,
        network,
        ..NerfConfig::for_aabb_scale(aabb_scale)
    };
    let mut m = NerfModel::new(cfg, frame, 5).unwrap();
    let grid_end = m.field.groups()[0].end;
    let mut rng = Pcg32::new(9, 9);
    for p in &mut m.params[..grid_end] {
        *p = rng.uniform(-1.0, 1.0);
    }
    let g = &mut m.grid;
    for k in 0..g.cascades {
        for i in 0..CELLS {
            let (x, y, z) = (i % 128, (i / 128) % 128, i / (128 * 128));
            let c = |v: usize| (v as f32 + 0.5) / 128.0 - 0.5;
            let r = (c(x) * c(x) + c(y) * c(y) + c(z) * c(z)).sqrt() * (1 << k) as f32;
            g.density[k * CELLS + i] = if r < 0.3 || rng.below(8) == 0 { 1.0 } else { 0.0 };
        }
    }
    g.rebuild_bits();
    g.updates = 20;
    m
}

pub(crate) struct Batch {
    pub(crate) geo: Vec<f32>,
    pub(crate) rays: Vec<f32>,
    pub(crate) offsets: Vec<u32>,
    pub(crate) dtt: Vec<f32>,
    pub(crate) pos: Vec<f32>,
    pub(crate) dirs: Vec<f32>,
}

/// The compacted batch (the samples compositing and the backward use).
pub(crate) fn read_compacted(t: &GpuNerfTrainer, n_rays: usize) -> Batch {
    let b = &t.bufs;
    read_samples(t, n_rays, [&b.offsets_c, &b.dtt_c, &b.positions_c, &b.dirs_c])
}

/// The marched batch.
pub(crate) fn read_batch(t: &GpuNerfTrainer, n_rays: usize) -> Batch {
    let b = &t.bufs;
    read_samples(t, n_rays, [&b.offsets, &b.dtt, &b.positions, &b.dirs])
}

/// The rays and the samples in `[offsets, dtt, positions, dirs]`.
fn read_samples(t: &GpuNerfTrainer, n_rays: usize, [o, dtt, pos, dirs]: [&wgpu::Buffer; 4]) -> Batch {
    let (ctx, b) = (t.ctx(), &t.bufs);
    let offsets: Vec<u32> = ctx.read("offsets", o, n_rays + 1).unwrap();
    let ns = offsets[n_rays] as usize;
    Batch {
        geo: ctx.read("geo", &b.ray_geo, n_rays * RAY_GEO_FLOATS).unwrap(),
        rays: ctx.read("rays", &b.rays, n_rays * 6).unwrap(),
        dtt: ctx.read("dtt", dtt, ns * 2).unwrap(),
        pos: ctx.read("pos", pos, ns * 3).unwrap(),
        dirs: ctx.read("dirs", dirs, ns * 3).unwrap(),
        offsets,
    }
}

/// Training rays against the Rust mirror of the random numbers and
/// ngp_core::nerf::camera::ray (origin, direction atol 1e-5; background and
/// target atol 1e-6; the start jitter exact), one cascade and three (the
/// march from these rays: parity_waves).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn training_rays_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    for aabb in [1.0f32, 4.0] {
        let n_rays = 2048;
        let m = model(&sc, aabb, n_rays as u32);
        let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 11).unwrap();
        rays_only(&mut t, n_rays);
        let b = read_compacted(&t, n_rays);
        let seed = 11u32;
        for r in 0..n_rays {
            let u = |j: u32| uniform(seed, 0, r as u32 * 16 + j);
            let f = ((u(0) * sc.frames.len() as f32) as usize).min(sc.frames.len() - 1);
            let (fr, im) = (&sc.frames[f], &sc.images[f]);
            let x = ((u(1) * im.width as f32) as u32).min(im.width - 1);
            let y = ((u(2) * im.height as f32) as u32).min(im.height - 1);
            let cr = ray(fr, &fr.intrinsics, x as f32 + u(3), y as f32 + u(4));
            let g = &b.geo[r * 8..r * 8 + 8];
            for k in 0..3 {
                assert!((g[k] - cr.origin[k]).abs() < 1e-5, "ray {r} origin {g:?} vs {cr:?}");
                assert!((g[3 + k] - cr.dir[k]).abs() < 1e-5, "ray {r} direction {g:?} vs {cr:?}");
            }
            assert_eq!(g[6], u(8), "ray {r} jitter");
            let px = im.pixel(x, y);
            let bg = [u(5), u(6), u(7)];
            for k in 0..3 {
                let tgt = target_on_background(px, bg)[k];
                assert!((b.rays[r * 6 + k] - bg[k]).abs() < 1e-6, "ray {r} background");
                assert!(
                    (b.rays[r * 6 + 3 + k] - tgt).abs() < 1e-6,
                    "ray {r} target {} vs {tgt}",
                    b.rays[r * 6 + 3 + k]
                );
            }
        }
    }
}

/// The first step's batch of `n_rays` rays through the training ops
/// (no grid update, no Adam: the gradient stays in `grad`).
pub(crate) fn rays_only(t: &mut GpuNerfTrainer, n_rays: usize) {
    t.train_rays(0, n_rays).unwrap();
    t.finish_step().unwrap();
}

/// The CPU oracle's gradient and loss sums for a batch read from the
/// device: the photometric op the CPU trainer runs (and the distortion
/// loss when the model has one), then the field's backward pass.
pub(crate) fn cpu_step(m: &NerfModel, b: &Batch, n_rays: usize) -> (Vec<f32>, f64) {
    let (grad, loss, _) = cpu_step_with_distortion(m, b, n_rays);
    (grad, loss)
}

/// As [`cpu_step`], with the distortion loss (0 without its weight).
pub(crate) fn cpu_step_with_distortion(m: &NerfModel, b: &Batch, n_rays: usize) -> (Vec<f32>, f64, f64) {
    let dt: Vec<f32> = b.dtt.chunks(2).map(|c| c[0]).collect();
    let t: Vec<f32> = b.dtt.chunks(2).map(|c| c[1]).collect();
    let ray_start: Vec<usize> = b.offsets.iter().map(|&o| o as usize).collect();
    let bg: Vec<[f32; 3]> = b.rays.chunks(6).map(|r| [r[0], r[1], r[2]]).collect();
    let target: Vec<[f32; 3]> = b.rays.chunks(6).map(|r| [r[3], r[4], r[5]]).collect();
    let batch = SampleBatch {
        pos: &b.pos,
        dirs: &b.dirs,
        dt: &dt,
        t: &t,
        ray_start: &ray_start,
        bg: &bg,
        target: &target,
        enc: None,
    };
    let mut s = NerfScratch::default();
    let sums = photometric(m, &batch, 1.0 / (n_rays * 3) as f32, &mut s);
    let lambda = m.config.distortion_weight;
    let mut dist = 0.0;
    if lambda > 0.0 {
        dist = ngp_core::nerf::ops::distortion(&batch, lambda, n_rays, &mut s, &mut Default::default());
    }
    let mut grad = vec![0f32; m.params.len()];
    m.field.backward(&m.params, &mut grad, &mut s);
    (grad, sums.loss, dist)
}

/// One full training step: the gradient of the whole step (rays, marching,
/// field, compositing, loss, backward) against the CPU oracle on the
/// device's batch, per part (grid, density MLP, colour MLP) atol 1e-3 x the
/// part's largest |gradient| + rtol 1e-3; the loss rtol 1e-4; and the
/// parameters after Adam against the CPU's Adam on the CPU gradient
/// (atol 1e-6 where |gradient| > 1e-3 x the largest, as Adam's first step
/// moves each parameter by the learning rate times the gradient's sign).
#[test]
fn one_nerf_training_step_matches_cpu() {
    nerf_step_parity(Lattice::Cubic, true, 1.0);
}

/// The gradient and loss of [`one_nerf_training_step_matches_cpu`] with the
/// grid on the simplex lattice and cone-angle steps (aabb_scale 4, three
/// cascades; Adam is the same code for both).
#[test]
fn one_simplex_nerf_training_step_matches_cpu() {
    nerf_step_parity(Lattice::Simplex, false, 4.0);
}

fn nerf_step_parity(lattice: Lattice, with_adam: bool, aabb_scale: f32) {
    let sc = scene("train");
    let n_rays = 1024;
    let mut m = model_on(&sc, aabb_scale, n_rays as u32, lattice);
    let NerfNetwork::Split(f) = &m.field.clone() else { unreachable!() };
    // Dense enough that many rays turn opaque (and compaction drops samples):
    // the log-density row of the density MLP's last layer made positive.
    let last = f.density.layers.last().unwrap();
    let row0 = f.density_offset + last.offset;
    for w in &mut m.params[row0..row0 + last.n_in] {
        *w = w.abs() * 10.0 + 0.05;
    }
    let parts = [
        ("grid".to_string(), 0..f.density_offset),
        ("density MLP".to_string(), f.density_offset..f.colour_offset),
        ("colour MLP".to_string(), f.colour_offset..f.n_params),
    ];
    step_parity(&sc, &m, n_rays, &parts, (3, with_adam));
}

/// One step of `m` (either network) on `n_rays` rays against the CPU
/// oracle, as [`one_nerf_training_step_matches_cpu`] says, the gradient
/// compared per part of `parts` (ranges of the parameters).
pub(crate) fn step_parity(
    sc: &Scene,
    m: &NerfModel,
    n_rays: usize,
    parts: &[(String, std::ops::Range<usize>)],
    (seed, with_adam): (u64, bool),
) {
    let Some(ctx) = test_context() else { return };
    let (n, grid_end) = (m.params.len(), m.field.groups()[0].end);
    let mut t = GpuNerfTrainer::new(&ctx, m, None, sc, seed).unwrap();
    // Poison the gradient: the step must start from the zeros Adam leaves.
    ctx.write(&t.grad, &vec![0f32; n]);
    rays_only(&mut t, n_rays);
    let b = read_compacted(&t, n_rays);
    let g: Vec<f32> = ctx.read("grad", &t.grad, n).unwrap();
    let (cpu, cpu_loss) = cpu_step(m, &b, n_rays);
    for (part, r) in parts {
        let scale = cpu[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
        assert!(scale > 0.0, "{part}: no gradient");
        crate::parity::assert_close(
            &format!("NeRF step gradient, {part}"),
            &g[r.clone()],
            &cpu[r.clone()],
            1e-3 * scale,
            1e-3,
        );
    }
    let (loss, _) = t.last_stats().unwrap();
    let cpu_loss = cpu_loss / (n_rays * 3) as f64;
    eprintln!("loss: GPU {loss} CPU {cpu_loss}");
    assert!((loss - cpu_loss).abs() <= 1e-4 * cpu_loss, "loss {loss} vs {cpu_loss}");
    if !with_adam {
        return;
    }
    // The same step with Adam, from the same state.
    let mut t2 = GpuNerfTrainer::new(&ctx, m, None, sc, seed).unwrap();
    t2.train_rays(0, n_rays).unwrap();
    t2.optimize(0).unwrap();
    let after: Vec<f32> = ctx.read("params", &t2.gpu.params, n).unwrap();
    let mut params = m.params.clone();
    let mut cg = cpu.clone();
    Adam::new(n).step(&m.config.optimizer, &m.field.groups(), &mut params, &mut [cg.as_mut_slice()]);
    let big = cpu.iter().fold(0f32, |a, b| a.max(b.abs())) * 1e-3;
    let mut checked = 0;
    for i in 0..n {
        if cpu[i].abs() > big {
            assert!((after[i] - params[i]).abs() <= 1e-6, "parameter {i}: GPU {} vs CPU {}", after[i], params[i]);
            checked += 1;
        } else if cpu[i] == 0.0 && i < grid_end {
            assert_eq!(after[i], m.params[i], "grid parameter {i} without gradient moved");
        }
    }
    assert!(checked > 1000, "{checked} parameters checked");
    // The snapshot read back: the device's parameters, the step counted, the same network.
    let back = t2.to_model().unwrap();
    assert_eq!(
        (back.params.as_slice(), back.step, back.config.network),
        (after.as_slice(), m.step + 1, m.config.network)
    );
}

/// The first grid update (every cell, from a fresh grid): the density of
/// a cell is sigma x MIN_STEP at its jittered point, the point recomputed
/// from the Rust mirror of the random numbers and sigma from the CPU
/// field (rtol 1e-4 + atol 1e-7), on 3000 random cells; the bitfield is
/// the CPU's thresholding of the device's densities.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn grid_update_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let mut m = model(&sc, 1.0, 256);
    m.grid = ngp_core::nerf::occupancy::OccupancyGrid::new(1.0);
    let NerfNetwork::Split(f) = &m.field else { unreachable!() };
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    t.update_grid().unwrap();
    t.finish_step().unwrap();
    let back = t.to_model().unwrap();
    assert_eq!(back.grid.updates, 1);
    let mut rng = Pcg32::new(1, 1);
    let mut s = NerfScratch::default();
    let key_seed = 3u32 ^ 0x5bd1_e995;
    for _ in 0..3000 {
        let i = rng.below(CELLS as u32) as usize;
        let (x, y, z) = (i % 128, (i / 128) % 128, i / (128 * 128));
        let u = |j: u32| uniform(key_seed, 0, i as u32 * 16 + j);
        let c = |v: usize, j: u32| (v as f32 + u(j)) / 128.0;
        let p = m.to_field([c(x, 8), c(y, 9), c(z, 10)]);
        f.forward_density(&m.params, &p, 1, &mut s);
        let want = s.sigma[0] * MIN_STEP;
        let d = back.grid.density[i];
        assert!((d - want).abs() <= 1e-4 * want + 1e-7, "cell {i}: density {d} vs CPU {want}");
    }
    let mut cpu = back.grid.clone();
    cpu.rebuild_bits();
    assert_eq!(cpu.bits, back.grid.bits, "bitfield differs from the CPU's thresholding");
    let occ = back.grid.occupancy();
    assert!(occ > 0.01 && occ < 0.99, "occupancy {occ}");
}

/// Rendering on the device against NerfModel::render_view of the same
/// model (a test view at 100 x 100): colour and opacity mean |diff| < 1e-4,
/// at most 0.2% of pixels off by more than 1e-3 (rays whose marching
/// differs by a step).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_render_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let test = scene("test");
    let m = model(&sc, 1.0, 256);
    let mut g = GpuNerfModel::new(&ctx, &m).unwrap();
    let fr = &test.frames[0];
    let k = fr.intrinsics.resized(100, 100);
    let cpu = m.render_view(fr, &k, [1.0; 3]);
    let gpu = g.render_eval(fr, &k, [1.0; 3]).unwrap();
    assert_renders_close("render", &gpu, &cpu);
    assert!(gpu.samples > 0 && cpu.opacity.iter().any(|&o| o > 0.5), "the view should see the occupied ball");
}

/// A GPU render against the CPU's: colour and opacity mean |diff| < 1e-4,
/// at most 0.2% of the values off by more than 1e-3 (rays whose marching
/// differs by a step).
pub(crate) fn assert_renders_close(what: &str, gpu: &RenderedView, cpu: &RenderedView) {
    let (mut off, mut sum) = (0, 0f64);
    for (a, b) in gpu.rgb.iter().zip(&cpu.rgb).chain(gpu.opacity.iter().zip(&cpu.opacity)) {
        let e = (a - b).abs();
        assert!(e.is_finite(), "{what}: {a} vs {b}");
        sum += e as f64;
        off += (e > 1e-3) as usize;
    }
    let n = gpu.rgb.len() + gpu.opacity.len();
    eprintln!("{what}: mean |diff| {:.2e}, {off} of {n} values off by > 1e-3", sum / n as f64);
    assert!(sum / (n as f64) < 1e-4 && off * 500 <= n, "{what}: mean {} off {off}", sum / n as f64);
}

/// A render whose batches overflow their sample capacity (rays held back
/// a wave or dropped and marched again in the next batch, batches
/// shrinking, more rounds of batches) and which is read back in bands
/// gives the same image as one with room to spare (evaluating more
/// samples: those of dropped rays twice).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_render_with_dropped_rays_and_bands_is_unchanged() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let m = model(&sc, 1.0, 256);
    let fr = &scene("test").frames[0];
    let k = fr.intrinsics.resized(60, 50);
    let mut g = GpuNerfModel::new(&ctx, &m).unwrap();
    let want = g.render_eval(fr, &k, [1.0; 3]).unwrap();
    g.set_render_limits(MAX_SAMPLES_PER_RAY * 3, 1100);
    let got = g.render_eval(fr, &k, [1.0; 3]).unwrap();
    assert!(want.samples > 3 * MAX_SAMPLES_PER_RAY as u64, "too few samples to drop rays: {}", want.samples);
    assert_eq!(got.rgb, want.rgb);
    assert_eq!(got.depth, want.depth);
    assert_eq!(got.opacity, want.opacity);
    assert!(got.samples >= want.samples, "{} samples with drops, {} without", got.samples, want.samples);
}

/// Training on the device learns the bundled scene (loss falls, the test
/// view's PSNR rises), and its snapshot loads on the CPU and renders the
/// same image there as on the device.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_nerf_training_learns_and_snapshots_move_between_backends() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let test = scene("test");
    let frame =
        SceneFrame { aabb_scale: 1.0, scale: sc.scale, offset: sc.offset, has_alpha: true, ..Default::default() };
    let cfg = NerfConfig {
        encoding: HashGridConfig {
            n_levels: 8,
            log2_hashmap_size: 15,
            per_level_scale: 1.5,
            ..HashGridConfig::nerf(1.0)
        },
        target_samples: 1 << 12,
        ..NerfConfig::for_aabb_scale(1.0)
    };
    let mut m = NerfModel::new(cfg, frame, 3).unwrap();
    // Past the grid's warm-up (which evaluates a quarter of the cells every
    // 16 steps, slow on a software adapter): updates of an eighth.
    m.grid.updates = 16;
    let fr = &test.frames[1];
    let k = fr.intrinsics.resized(64, 64);
    let gt = {
        let im = &test.images[1];
        let mut v = Vec::new();
        for y in 0..64 {
            for x in 0..64 {
                let p = im.pixel(x * im.width / 64, y * im.height / 64);
                v.extend((0..3).map(|c| p[c] * p[3] + 1.0 - p[3]));
            }
        }
        v
    };
    let before = ngp_core::metrics::psnr(&m.render_view(fr, &k, [1.0; 3]).rgb, &gt);
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    let mut losses = Vec::new();
    let steps = 48;
    t.train(ngp_core::progress::Budget::steps(steps), 4, &mut |p, _, _| {
        eprintln!("step {} loss {:.4} {:.0} samples/s {:.1} s", p.step, p.loss, p.samples_per_sec, p.elapsed_s);
        losses.push(p.loss)
    })
    .unwrap();
    assert_eq!(t.step, steps);
    let st = t.read_stats().unwrap();
    assert!(st.samples_used > steps as u64 * 1000, "{st:?}");
    assert!(st.samples_used <= st.samples_marched && st.rays >= steps as u64 * 64, "{st:?}");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (a, b) = (mean(&losses[..3]), mean(&losses[losses.len() - 3..]));
    assert!(b < 0.6 * a, "loss {a} -> {b}: {losses:?}");
    let trained = t.to_model().unwrap();
    assert!(trained.grid.occupancy() < 0.7, "occupancy {}", trained.grid.occupancy());
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("gpu.ngp");
    trained.to_snapshot(Some(&t.to_adam().unwrap())).save(&p).unwrap();
    let back = NerfModel::from_snapshot(&ngp_core::snapshot::Snapshot::load(&p).unwrap(), &p).unwrap();
    let cpu_view = back.render_view(fr, &k, [1.0; 3]);
    let gpu_view = t.render_view(fr, &k, [1.0; 3], MIN_TRANSMITTANCE).unwrap();
    let after = ngp_core::metrics::psnr(&cpu_view.rgb, &gt);
    let agree = ngp_core::metrics::psnr(&cpu_view.rgb, &gpu_view.rgb);
    eprintln!("test view PSNR {before:.2} -> {after:.2} dB; CPU vs GPU render {agree:.1} dB");
    assert!(after > before + 2.0, "test PSNR {before} -> {after}");
    assert!(agree > 40.0, "CPU and GPU renders of the snapshot differ: {agree} dB");
}

/// A training step past the first (a grid update among those counted) is
/// recorded from kernels bound once: per step no buffer or bind group is
/// created and the host never blocks; one submission, the counters' one
/// small read in flight at a time, taken by a later step (to adapt the
/// batch) once the device is done.
/// The single network's steps: [`gpu_single_network_steps_with_a_grid_update_create_nothing`].
#[test]
fn gpu_nerf_steps_create_nothing_and_never_wait() {
    steps_create_nothing_and_never_wait(NetworkKind::Split, true);
}

/// As [`gpu_nerf_steps_create_nothing_and_never_wait`] for the single
/// network: steps without and with a grid update among the counted ones
/// (second tier: the single network's steps are slow on a software adapter).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_single_network_steps_with_a_grid_update_create_nothing() {
    steps_create_nothing_and_never_wait(NetworkKind::Single, false);
    steps_create_nothing_and_never_wait(NetworkKind::Single, true);
}

fn steps_create_nothing_and_never_wait(network: NetworkKind, with_update: bool) {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let mut m = model_with(&sc, 1.0, 64, Lattice::Cubic, network);
    m.config.target_samples = 1 << 13;
    // Step 14 to warm up; the counted 15..18 hold the update at 16 (from
    // 17: 18..21, none).
    m.step = if with_update { 14 } else { 17 };
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    t.step().unwrap();
    ctx.wait().unwrap();
    if with_update {
        // Poisoned: the update's `occupied_fraction` must write it.
        let at = crate::occupancy::GpuOccupancy::FRACTION_AT;
        ctx.queue.write_buffer(t.gpu.occupancy.fraction_buffer(), at, bytemuck::bytes_of(&2.0f32));
    }
    let steps = 3;
    let c = crate::context::assert_steps_create_nothing(&ctx, steps, || t.step());
    assert!(c.dispatches >= if with_update { 12 } else { 8 } * steps, "{c:?}");
    let words = crate::nerf_train::STEP_COUNTER_WORDS as u64;
    assert!(c.bytes_read_back <= steps * words * 4, "{c:?}");
    let back = t.to_model().unwrap();
    assert_eq!(back.grid.updates, m.grid.updates + with_update as u32, "one update, at step 16");
    // The occupied fraction the step's counters carry: the CPU's measure of the device's bits.
    let f = t.gpu.occupancy.fraction(&ctx).unwrap();
    assert!((f - back.grid.occupancy()).abs() < 1e-6, "device {f}, CPU {}", back.grid.occupancy());
    // Once the device is done, the next step takes the counters (to adapt its batch).
    ctx.wait().unwrap();
    let before = ctx.counts();
    t.step().unwrap();
    let c = ctx.counts().since(&before);
    assert_eq!(c.bytes_read_back, words * 4, "{c:?}");
}

/// The GPU trainer's batches follow its counts [`crate::nerf_train::COUNT_LAG`]
/// steps late whatever the device's pace: a run that waits for the
/// device after every step and one that never does train the same
/// batches, the probe's for the first two steps, then adapted (second
/// tier: six steps of ~300 rays, ~20 s on a software adapter).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_batches_follow_the_counts_at_a_fixed_lag() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let mut m = model(&sc, 1.0, 64);
    m.config.rays_per_step = None;
    m.config.target_samples = 1 << 15;
    // Past step 0's grid update (the fixture's grid is updated already).
    m.step = 1;
    let run = |paced: bool| {
        let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
        let mut rays = Vec::new();
        for _ in 0..3 {
            rays.push(t.scheduled_step().unwrap());
            if paced {
                ctx.wait().unwrap();
            }
        }
        rays
    };
    let (paced, eager) = (run(true), run(false));
    eprintln!("batches {paced:?}");
    assert_eq!(paced, eager, "the batches depend on the device's pace");
    assert_eq!(paced[0], paced[1], "{paced:?}: step 1 has no counts yet");
    assert_ne!(paced[1], paced[2], "{paced:?}: step 2 adapts to step 0's counts");
}

/// The grid update's draws among occupied cells (two cascades, past the
/// warm-up): uniform among the cells the CPU's `update_cells` draws from
/// (occupied, not covered by the finer cascade, in index order), exactly:
/// each drawn cell is that list's entry at `floor(u x len)` for the
/// draw's random number `u` from the Rust mirror; and the share of cells
/// hit is that of uniform draws (within 2% of `1 - (1 - 1/len)^draws`).
#[test]
fn grid_update_draws_uniformly_among_occupied_cells() {
    use ngp_core::nerf::occupancy::OccupancyGrid;
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    // 64 rays: a sample capacity of 2^17 points, so the update's last batch
    // holds the second half of cascade 1's points (its occupied draws).
    let m = model(&sc, 2.0, 64);
    let g = &m.grid;
    assert_eq!((g.cascades, g.updates), (2, 20));
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    t.update_grid().unwrap();
    t.finish_step().unwrap();
    let cap = t.bufs.capacity;
    let n_per = CELLS / 8;
    let first = 2 * n_per - cap;
    assert!(first >= n_per + CELLS / 16, "the last batch should hold only occupied draws");
    let cells: Vec<u32> = ctx.read("cells", &t.cells, cap).unwrap();
    let occ: Vec<usize> = (0..CELLS).filter(|&i| g.occupied(1, i) && !OccupancyGrid::covered_by_finer(i, 1)).collect();
    let key_seed = 3u32 ^ 0x5bd1_e995;
    for (local, &c) in cells.iter().enumerate() {
        let s = first + local;
        let u = uniform(key_seed, g.updates, s as u32 * 16 + 1);
        let r = ((u * occ.len() as f32) as usize).min(occ.len() - 1);
        assert_eq!(c as usize, CELLS + occ[r], "point {s}: drew {c}, want cascade 1 cell {}", occ[r]);
    }
    let mut hits = vec![0u32; occ.len()];
    for &c in &cells {
        hits[occ.binary_search(&(c as usize - CELLS)).unwrap()] += 1;
    }
    let covered = hits.iter().filter(|&&h| h > 0).count() as f64;
    let len = occ.len() as f64;
    let want = len * (1.0 - (1.0 - 1.0 / len).powi(cells.len() as i32));
    eprintln!("{} draws over {len} occupied cells: {covered} hit, {want:.0} expected", cells.len());
    assert!(len > 10_000.0 && (covered - want).abs() < 0.02 * want, "{covered} hit, {want:.0} expected");
}
