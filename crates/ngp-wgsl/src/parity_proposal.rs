//! Parity of the GPU's proposal sampler against the CPU's
//! (`ngp_core::nerf::sampler` and `ngp_core::nerf::ops::proposal_level`),
//! op by op on one training batch of the device (its level buffers and
//! fine edges poisoned with NaN first): the levels' edges and positions,
//! the networks' densities and weights, the inverse-CDF edges of the next
//! level and of the fine samples, the fine samples the march places, the
//! interlevel loss and its gradient in the levels' densities, the
//! networks' gradients and the main field's, and Adam on the networks.

use ngp_core::adam::Adam;
use ngp_core::config::AdamConfig;
use ngp_core::config::HashGridConfig;
use ngp_core::field::NerfScratch;
use ngp_core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp_core::nerf::occupancy::MIN_TRANSMITTANCE;
use ngp_core::nerf::ops::{ProposalLevel, SampleBatch, photometric, proposal_level};
use ngp_core::nerf::sampler::{ProposalConfig, ProposalNet, Sampler, inverse_cdf, ray_span, s_to_t, weights};
use ngp_core::nerf::step::NerfOps;
use ngp_core::rng::Pcg32;

use crate::context::{GpuContext, test_context};
use crate::march::RAY_GEO_FLOATS;
use crate::nerf_train::{GpuNerfModel, GpuNerfTrainer};
use crate::parity::assert_close;
use crate::parity_nerf::{Batch, assert_renders_close, cpu_step, model, read_compacted, scene};
use crate::proposal::{LevelBuffers, random};

/// Rays of the tests' batch.
const RAYS: usize = 256;
/// The seed of the tests' trainers, as the kernels see it.
const SEED: u64 = 7;

/// The parity model with the proposal sampler: `levels` proposal levels
/// (16, then 8 samples), `n1` fine samples, the networks' grid features
/// drawn in U(-1, 1) so their densities vary along the rays.
pub(crate) fn proposal_model(levels: usize, n1: u32, contract: bool) -> NerfModel {
    let mut m = model(&scene("train"), 1.0, RAYS as u32);
    let pc =
        ProposalConfig { n0: 16, n0b: if levels > 1 { 8 } else { 0 }, n1_min: n1, n1_max: n1, ..Default::default() };
    m.config.sampler = Sampler::Proposal(pc);
    m.config.contract = contract;
    m.proposals = (0..levels).map(|l| ProposalNet::new(11, l)).collect();
    let mut rng = Pcg32::new(3, 3);
    for p in &mut m.proposals {
        let mo = p.field.mlp_offset;
        for x in &mut p.params[..mo] {
            *x = rng.uniform(-1.0, 1.0);
        }
    }
    m
}

/// A level's buffers read back.
struct Level {
    n: usize,
    s: Vec<f32>,
    t: Vec<f32>,
    pos: Vec<f32>,
    sigma: Vec<f32>,
    w: Vec<f32>,
    d_sigma: Vec<f32>,
    loss: Vec<f32>,
}

fn read_level(ctx: &GpuContext, lv: &LevelBuffers) -> Level {
    let (n, k) = (lv.n, RAYS * lv.n);
    Level {
        n,
        s: ctx.read("s", &lv.s, RAYS * (n + 1)).unwrap(),
        t: ctx.read("t", &lv.t, RAYS * (n + 1)).unwrap(),
        pos: ctx.read("pos", &lv.pos, k * 3).unwrap(),
        sigma: ctx.read("sigma", &lv.sigma, k).unwrap(),
        w: ctx.read("w", &lv.w, k).unwrap(),
        d_sigma: ctx.read("d_sigma", &lv.d_sigma, k).unwrap(),
        loss: ctx.read("loss", &lv.loss, RAYS).unwrap(),
    }
}

/// Fills every level buffer and the fine edges with NaN.
fn poison(t: &GpuNerfTrainer) {
    let ctx = t.ctx();
    let p = t.proposal().unwrap();
    for lv in &p.levels {
        for b in [&lv.s, &lv.t, &lv.pos, &lv.sigma, &lv.w, &lv.d_sigma, &lv.loss] {
            ctx.write(b, &vec![f32::NAN; (b.size() / 4) as usize]);
        }
    }
    ctx.write(&t.bufs.fine, &vec![f32::NAN; (t.bufs.fine.size() / 4) as usize]);
}

/// Ray r's origin, direction and span (its `hit`).
fn ray_of(m: &NerfModel, geo: &[f32], r: usize) -> ([f32; 3], [f32; 3], (f32, f32), bool) {
    let g = &geo[r * RAY_GEO_FLOATS..(r + 1) * RAY_GEO_FLOATS];
    let (o, d) = ([g[0], g[1], g[2]], [g[3], g[4], g[5]]);
    match ray_span(&m.march, m.config.contract, o, d) {
        Some(span) => (o, d, span, true),
        None => (o, d, (0.0, 1e-3), false),
    }
}

/// Level `li`'s edges against the CPU's rule from the device's previous
/// level (stratified; or `inverse_cdf` of its s-edges and weights at the
/// mirrored offset), atol 2e-5 in s; the distances `s_to_t` rtol 1e-5;
/// the positions `to_field` at the mirrored jitter (the first level) or
/// the middles, atol 2e-5.
fn check_edges(m: &NerfModel, geo: &[f32], levels: &[Level], li: usize, step: u32) {
    let Sampler::Proposal(pc) = m.config.sampler else { unreachable!() };
    let (lv, n) = (&levels[li], levels[li].n);
    let mut want = Vec::new();
    let mut worst = 0f32;
    for r in 0..RAYS {
        let (o, d, span, _) = ray_of(m, geo, r);
        want.clear();
        match li.checked_sub(1).map(|p| &levels[p]) {
            None => want.extend((0..=n).map(|j| j as f32 / n as f32)),
            Some(p) => {
                let (pn, u0) = (p.n, random(SEED as u32, step, li as u32, r as u32));
                let (ps, pw) = (&p.s[r * (pn + 1)..(r + 1) * (pn + 1)], &p.w[r * pn..(r + 1) * pn]);
                inverse_cdf(ps, pw, pc.uniform_mix, n + 1, u0, &mut want);
            }
        }
        let s = &lv.s[r * (n + 1)..(r + 1) * (n + 1)];
        for j in 0..=n {
            worst = worst.max((s[j] - want[j]).abs());
            assert!((s[j] - want[j]).abs() <= 2e-5, "level {li} ray {r} edge {j}: s {} vs {}", s[j], want[j]);
            let t = s_to_t(s[j], span, m.config.contract);
            let tj = lv.t[r * (n + 1) + j];
            assert!((tj - t).abs() <= 1e-5 * t.abs().max(1e-3), "level {li} ray {r} edge {j}: t {tj} vs {t}");
        }
        for j in 0..n {
            let u = if li == 0 { random(SEED as u32, step, 0, (r * n + j) as u32) } else { 0.5 };
            let sx = s[j] + u * (s[j + 1] - s[j]);
            let t = s_to_t(sx, span, m.config.contract);
            let p = m.to_field([o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]]);
            for k in 0..3 {
                let g = lv.pos[(r * n + j) * 3 + k];
                assert!((g - p[k]).abs() <= 2e-5, "level {li} ray {r} sample {j}: position {g} vs {}", p[k]);
            }
        }
    }
    eprintln!("level {li}: edges within {worst:.2e}");
}

/// The network's densities on the device's positions (rtol 1e-4 + atol
/// 1e-5) and the weights of the device's densities and widths (atol 1e-6).
fn check_densities(m: &NerfModel, lv: &Level, li: usize) -> ngp_core::field::ImageScratch {
    let net = &m.proposals[li];
    let mut s = ngp_core::field::ImageScratch::default();
    net.field.forward(&net.params, &lv.pos, RAYS * lv.n, &mut s);
    assert_close(&format!("level {li} densities"), &lv.sigma, s.mlp.output(), 1e-5, 1e-4);
    let (n, mut w, mut all) = (lv.n, Vec::new(), Vec::new());
    for r in 0..RAYS {
        weights(&lv.sigma[r * n..(r + 1) * n], &level_dt(lv, r), &mut w);
        all.extend_from_slice(&w);
    }
    assert_close(&format!("level {li} weights"), &lv.w, &all, 1e-6, 1e-5);
    s
}

/// Ray r's interval widths of a level (the CPU's `(e[j + 1] - e[j]).max(0)`).
fn level_dt(lv: &Level, r: usize) -> Vec<f32> {
    let e = &lv.t[r * (lv.n + 1)..(r + 1) * (lv.n + 1)];
    e.windows(2).map(|p| (p[1] - p[0]).max(0.0)).collect()
}

/// The fine edges against `inverse_cdf` of the last level (atol 2e-5) and
/// the fine samples the march placed between them (t, dt rtol 1e-5; every
/// ray that meets the cube has N1, the others none).
fn check_fine(m: &NerfModel, t: &GpuNerfTrainer, geo: &[f32], last: &Level, levels: usize, step: u32) -> usize {
    let Sampler::Proposal(pc) = m.config.sampler else { unreachable!() };
    let n1 = pc.n1(step);
    let fine: Vec<f32> = t.ctx().read("fine", &t.bufs.fine, RAYS * (n1 + 1)).unwrap();
    let b = read_compacted(t, RAYS);
    let (n, mut want, mut hits) = (last.n, Vec::new(), 0);
    for r in 0..RAYS {
        let u0 = random(SEED as u32, step, levels as u32, r as u32);
        let (ps, pw) = (&last.s[r * (n + 1)..(r + 1) * (n + 1)], &last.w[r * n..(r + 1) * n]);
        inverse_cdf(ps, pw, pc.uniform_mix, n1 + 1, u0, &mut want);
    }
    assert_close("fine edges", &fine, &want, 2e-5, 0.0);
    for r in 0..RAYS {
        let (_, _, span, hit) = ray_of(m, geo, r);
        let (a, e) = (b.offsets[r] as usize, b.offsets[r + 1] as usize);
        if !hit {
            assert_eq!(a, e, "ray {r} misses the cube but has samples");
            continue;
        }
        hits += 1;
        assert_eq!(e - a, n1, "ray {r}: {} fine samples, N1 = {n1}", e - a);
        for k in 0..n1 {
            let f = &fine[r * (n1 + 1)..];
            let (x, y) = (s_to_t(f[k], span, m.config.contract), s_to_t(f[k + 1], span, m.config.contract));
            let (dt, tm) = (b.dtt[(a + k) * 2], b.dtt[(a + k) * 2 + 1]);
            let (want_t, want_dt) = (0.5 * (x + y), (y - x).max(1e-6));
            assert!((tm - want_t).abs() <= 1e-5 * want_t.abs(), "ray {r} fine {k}: t {tm} vs {want_t}");
            assert!((dt - want_dt).abs() <= 1e-5 * want_dt.abs().max(1e-3), "ray {r} fine {k}: dt {dt} vs {want_dt}");
        }
    }
    hits
}

/// A device batch's per-sample and per-ray columns as the CPU's ops take them.
struct Columns {
    dt: Vec<f32>,
    t: Vec<f32>,
    start: Vec<usize>,
    bg: Vec<[f32; 3]>,
    target: Vec<[f32; 3]>,
}

impl Columns {
    fn of(b: &Batch) -> Self {
        Self {
            dt: b.dtt.chunks(2).map(|c| c[0]).collect(),
            t: b.dtt.chunks(2).map(|c| c[1]).collect(),
            start: b.offsets.iter().map(|&o| o as usize).collect(),
            bg: b.rays.chunks(6).map(|r| [r[0], r[1], r[2]]).collect(),
            target: b.rays.chunks(6).map(|r| [r[3], r[4], r[5]]).collect(),
        }
    }

    fn batch<'a>(&'a self, b: &'a Batch) -> SampleBatch<'a> {
        let (dt, t, ray_start) = (&self.dt, &self.t, &self.start);
        SampleBatch { pos: &b.pos, dirs: &b.dirs, dt, t, ray_start, bg: &self.bg, target: &self.target, enc: None }
    }
}

/// The interlevel loss and its gradient in the level's densities
/// (`proposal_level` on the device's compacted batch, the main field's
/// densities from the CPU's forward): per ray atol 1e-3 x the largest
/// |gradient| + rtol 1e-3, the loss rtol 1e-4; then the network's gradient
/// (its backward from the CPU's dL/d density) per part atol 1e-3 x the
/// part's largest + rtol 1e-3. Returns the CPU's network gradient.
fn check_loss(
    m: &NerfModel,
    t: &GpuNerfTrainer,
    lv: &Level,
    li: usize,
    mut s: ngp_core::field::ImageScratch,
) -> Vec<f32> {
    let Sampler::Proposal(pc) = m.config.sampler else { unreachable!() };
    let b = read_compacted(t, RAYS);
    let cols = Columns::of(&b);
    let batch = cols.batch(&b);
    let mut ns = NerfScratch::default();
    photometric(m, &batch, 1.0 / (RAYS * 3) as f32, &mut ns);
    let dts: Vec<f32> = (0..RAYS).flat_map(|r| level_dt(lv, r)).collect();
    let level = ProposalLevel { n: lv.n, edges: &lv.t, w: &lv.w, sigma: &lv.sigma, dt: &dts };
    let mut d_sigma = Vec::new();
    let scale = pc.loss_weight / RAYS as f32;
    let loss = proposal_level(&batch, &ns.sigma, &level, scale, &mut Default::default(), &mut d_sigma);
    let gl: f64 = lv.loss.iter().map(|&x| x as f64).sum();
    assert!(loss > 0.0, "level {li}: no interlevel loss");
    assert!((gl - loss).abs() <= 1e-4 * loss, "level {li}: interlevel loss {gl} vs {loss}");
    let big = d_sigma.iter().fold(0f32, |a, b| a.max(b.abs()));
    assert_close(&format!("level {li} dL/dsigma"), &lv.d_sigma, &d_sigma, 1e-3 * big, 1e-3);
    let net = &m.proposals[li];
    s.d_out = d_sigma;
    let mut g = vec![0f32; net.params.len()];
    net.field.backward(&net.params, &mut g, &mut s);
    let gpu: Vec<f32> = t.ctx().read("proposal grad", &t.proposal().unwrap().states[li].grad, g.len()).unwrap();
    for (part, r) in [("grid", 0..net.field.mlp_offset), ("MLP", net.field.mlp_offset..g.len())] {
        let big = g[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
        assert!(big > 0.0, "level {li} {part}: no gradient");
        assert_close(&format!("level {li} network gradient, {part}"), &gpu[r.clone()], &g[r], 1e-3 * big, 1e-3);
    }
    g
}

/// One training batch (two proposal levels, N1 annealed from 8 to 24 over
/// 400 steps, at step 100: `ProposalConfig::n1(100)` fine samples): every
/// op against the CPU's on the device's own inputs (see the module docs),
/// the main field's gradient and loss against the CPU's photometric op;
/// then Adam of the networks on the device's gradient against the CPU's
/// Adam on the CPU's gradient (atol 1e-6 where |gradient| > 1e-3 x the
/// largest).
#[test]
fn proposal_batches_and_steps_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let (levels, step) = (2, 100);
    let mut m = proposal_model(levels, 8, false);
    let Sampler::Proposal(pc) = &mut m.config.sampler else { unreachable!() };
    (pc.n1_max, pc.anneal_steps) = (24, 400);
    assert!(pc.n1(step) > 8 && pc.n1(step) < 24, "{}", pc.n1(step));
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, SEED).unwrap();
    poison(&t);
    t.train_rays(step, RAYS).unwrap();
    t.finish_step().unwrap();
    let geo: Vec<f32> = ctx.read("geo", &t.bufs.ray_geo, RAYS * RAY_GEO_FLOATS).unwrap();
    let lvs: Vec<Level> = t.proposal().unwrap().levels.iter().map(|l| read_level(&ctx, l)).collect();
    let mut cpu_grads = Vec::new();
    for li in 0..levels {
        check_edges(&m, &geo, &lvs, li, step);
        let s = check_densities(&m, &lvs[li], li);
        if li + 1 == levels {
            let hits = check_fine(&m, &t, &geo, &lvs[li], levels, step);
            assert!(hits * 2 > RAYS, "{hits} of {RAYS} rays meet the cube");
        }
        cpu_grads.push(check_loss(&m, &t, &lvs[li], li, s));
    }
    let b = read_compacted(&t, RAYS);
    let g: Vec<f32> = ctx.read("grad", &t.grad, m.params.len()).unwrap();
    let (cpu, cpu_loss) = cpu_step(&m, &b, RAYS);
    let scale = cpu.iter().fold(0f32, |a, b| a.max(b.abs()));
    assert_close("main field gradient", &g, &cpu, 1e-3 * scale, 1e-3);
    let (loss, _) = t.last_stats().unwrap();
    let cpu_loss = cpu_loss / (RAYS * 3) as f64;
    assert!((loss - cpu_loss).abs() <= 1e-4 * cpu_loss, "loss {loss} vs {cpu_loss}");
    // Adam of the networks (their first update), recorded alone on the
    // gradient left in place.
    t.optimize(0).unwrap();
    let cfg = AdamConfig { ema_decay: 0.0, ..m.config.optimizer.clone() };
    for (li, cg) in cpu_grads.iter_mut().enumerate() {
        let net = &m.proposals[li];
        let after: Vec<f32> = ctx.read("params", &t.gpu.proposal.as_ref().unwrap().nets[li].params, cg.len()).unwrap();
        let mut params = net.params.clone();
        let big = cg.iter().fold(0f32, |a, b| a.max(b.abs())) * 1e-3;
        let want = cg.clone();
        Adam::new(params.len()).step(&cfg, &net.groups(), &mut params, &mut [cg.as_mut_slice()]);
        let mut checked = 0;
        for i in (0..params.len()).filter(|&i| want[i].abs() > big) {
            assert!((after[i] - params[i]).abs() <= 1e-6, "level {li} parameter {i}: {} vs {}", after[i], params[i]);
            checked += 1;
        }
        assert!(checked > 100, "level {li}: {checked} parameters checked");
    }
}

/// The proposal sampler's steps (two levels, contraction, the distortion
/// loss, the EMA) are bound once: no buffer or bind group per step, no
/// blocking wait, one submission each.
#[test]
fn proposal_sampler_steps_create_nothing_and_never_wait() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let mut m = proposal_model(2, 8, true);
    m.config.distortion_weight = 0.01;
    m.config.optimizer.ema_decay = 0.95;
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    t.step().unwrap();
    ctx.wait().unwrap();
    let c = crate::context::assert_steps_create_nothing(&ctx, 3, || t.step());
    assert!(c.dispatches >= 20 * 3, "{c:?}");
}

/// The interlevel loss of one batch of `rays` rays at `step` of `m` (level 0).
fn batch_level_loss(ctx: &GpuContext, m: &NerfModel, step: u32, rays: usize) -> f64 {
    let mut t = GpuNerfTrainer::new(ctx, m, None, &scene("train"), SEED).unwrap();
    t.train_rays(step, rays).unwrap();
    t.finish_step().unwrap();
    let v: Vec<f32> = ctx.read("loss", &t.proposal().unwrap().levels[0].loss, rays).unwrap();
    v.iter().map(|&x| x as f64).sum()
}

/// Training with the proposal sampler on the device (16 proposal samples,
/// N1 annealed from 8 to 16; 256 rays, a small field, 50 steps: lavapipe
/// takes about a second a step): the photometric loss falls by a third,
/// and the trained network bounds the fine weights better than a fresh one
/// (its interlevel loss on a batch under a tenth of the fresh network's); the
/// model read back carries the trained network, its snapshot keeps it, and
/// the trainer's render is the CPU's render of it.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_proposal_training_learns_and_reads_back() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let pc =
        ProposalConfig { n0: 24, n1_min: 16, n1_max: 32, warmup_steps: 20, anneal_steps: 60, ..Default::default() };
    let cfg = NerfConfig {
        encoding: HashGridConfig {
            n_levels: 8,
            log2_hashmap_size: 15,
            per_level_scale: 1.5,
            ..HashGridConfig::nerf(1.0)
        },
        sampler: Sampler::Proposal(pc),
        rays_per_step: Some(256),
        distortion_weight: 0.01,
        ..NerfConfig::for_aabb_scale(1.0)
    };
    let m = NerfModel::new(cfg, SceneFrame::of(&sc), 3).unwrap();
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, SEED).unwrap();
    let (mut losses, mut interlevel) = (Vec::new(), Vec::new());
    t.train(ngp_core::progress::Budget::steps(50), 10, &mut |p, st, _| {
        losses.push(p.loss);
        interlevel.push(st.proposal_loss);
    })
    .unwrap();
    assert!(losses[losses.len() - 1] < 0.67 * losses[0], "{losses:?}");
    assert!(interlevel.iter().all(|&l| l > 0.0 && l.is_finite()), "the step reports' proposal loss: {interlevel:?}");
    // The loss starts near 0 (a fresh field's fine weights are small),
    // peaks as the field learns, then falls as the network follows it.
    let peak = interlevel.iter().fold(0f64, |a, &b| a.max(b));
    assert!(interlevel[interlevel.len() - 1] < 0.25 * peak, "the reported proposal loss falls: {interlevel:?}");
    let trained = t.to_model().unwrap();
    assert_ne!(trained.proposals[0].params, m.proposals[0].params, "the network did not move");
    let mut fresh = trained.clone();
    fresh.proposals = vec![ProposalNet::new(99, 0)];
    let (lt, lf) = (batch_level_loss(&ctx, &trained, 50, 256), batch_level_loss(&ctx, &fresh, 50, 256));
    eprintln!("interlevel loss: trained {lt:.4e}, fresh {lf:.4e}; photometric {losses:?}");
    assert!(lt < 0.1 * lf, "interlevel loss: trained {lt} vs fresh {lf}");
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("p.ngp");
    let eval = t.to_eval_model().unwrap();
    eval.to_snapshot(None).save(&p).unwrap();
    let back = NerfModel::from_snapshot(&ngp_core::snapshot::Snapshot::load(&p).unwrap(), &p).unwrap();
    assert_eq!(back.proposals[0].params, trained.proposals[0].params);
    let fr = &scene("test").frames[0];
    let k = fr.intrinsics.resized(32, 24);
    let (cpu, gpu) = (back.render_view(fr, &k, [1.0; 3]), t.render_view(fr, &k, [1.0; 3], MIN_TRANSMITTANCE).unwrap());
    crate::parity_nerf::assert_renders_close("the trainer's render of its model", &gpu, &cpu);
}

/// A render (60 x 50, no jitter, rays stopping once opaque) of a proposal
/// model (two levels, N1 annealed to `ProposalConfig::n1` of the model's
/// step; the networks' features random so their densities vary), bounded
/// and contracted, on the device: colour and opacity against the CPU's
/// render (`assert_renders_close`); then the same render from a copy
/// made by `copy_from` (the networks' parameters copied on the device).
#[test]
fn proposal_sampler_renders_match_cpu() {
    let Some(ctx) = test_context() else { return };
    let test = scene("test");
    for contract in [false, true] {
        let mut m = proposal_model(2, 8, contract);
        let Sampler::Proposal(pc) = &mut m.config.sampler else { unreachable!() };
        (pc.n1_max, pc.anneal_steps) = (24, 400);
        m.step = 100;
        let mut g = GpuNerfModel::new(&ctx, &m).unwrap();
        let fr = &test.frames[0];
        let k = fr.intrinsics.resized(60, 50);
        let cpu = m.render_view(fr, &k, [1.0; 3]);
        let gpu = g.render_eval(fr, &k, [1.0; 3]).unwrap();
        assert_renders_close(&format!("proposal render, contract {contract}"), &gpu, &cpu);
        assert!(cpu.opacity.iter().any(|&o| o > 0.1), "the view should see the field");
        let mut fresh = m.clone();
        fresh.proposals = (0..2).map(|l| ProposalNet::new(5, l)).collect();
        let mut copy = GpuNerfModel::new(&ctx, &fresh).unwrap();
        copy.copy_from(&g, m.step).unwrap();
        assert_eq!(copy.render_eval(fr, &k, [1.0; 3]).unwrap().rgb, gpu.rgb, "copy_from carries the networks");
    }
}
