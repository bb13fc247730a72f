//! Adam (beta1 0.9, beta2 0.99, eps 1e-15) over the flat parameter vector,
//! with parameter groups: hash tables (own learning rate, sparse: entries
//! without gradient are left alone, as tiny-cuda-nn) and MLP weights (L2
//! regularised). Gradients arrive as one buffer per worker thread and are
//! summed (and cleared) in the same pass.
//!
//! With [`AdamConfig::ema_decay`] > 0 the step also keeps tiny-cuda-nn's
//! `Ema` of the weights ([`Adam::ema`], updated by [`ema_coefficients`] in
//! the same pass over each block): what evaluation, rendering and
//! snapshots use, while training goes on with the raw weights.

use std::borrow::Cow;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::AdamConfig;

/// A contiguous range of parameters that share a learning rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamGroup {
    /// A label for messages and snapshots (`"grid"`, `"mlp"`, ...).
    pub name: String,
    /// First parameter index of the group.
    pub start: usize,
    /// One past the group's last parameter index.
    pub end: usize,
    /// Hash-table group: grid learning rate, no L2, sparse updates.
    pub is_grid: bool,
}

/// Optimiser state: first and second moments, and the step count.
#[derive(Clone, Debug, Default)]
pub struct Adam {
    /// First moments, one per parameter.
    pub m: Vec<f32>,
    /// Second moments, one per parameter.
    pub v: Vec<f32>,
    /// Steps taken so far (the bias correction's `t` of the next step is `step + 1`).
    pub step: u32,
    /// The exponential moving average of the parameters (bias-corrected),
    /// one per parameter while [`AdamConfig::ema_decay`] > 0, else empty.
    /// It starts as a copy of the parameters at the first step with EMA on.
    pub ema: Vec<f32>,
}

/// The one EMA rule, used by both backends: after Adam's step number `t`
/// (1-based) the EMA becomes `a * ema + b * params`, returned as `(a, b)`.
///
/// tiny-cuda-nn's `EmaOptimizer`, debiased as it does: the raw average
/// `r_t = d r_{t-1} + (1 - d) w_t` (from `r_0 = 0`) is kept divided by
/// `1 - d^t`, so `a = d (1 - d^(t-1)) / (1 - d^t)` and
/// `b = (1 - d) / (1 - d^t)` (`a + b = 1`; at `t = 1` the EMA is the weights).
pub fn ema_coefficients(decay: f32, t: u32) -> (f32, f32) {
    let d = decay as f64;
    let t = t.max(1) as i32;
    let new = 1.0 - d.powi(t);
    ((d * (1.0 - d.powi(t - 1)) / new) as f32, ((1.0 - d) / new) as f32)
}

const BLOCK: usize = 1 << 14;

impl Adam {
    /// Zeroed state for `n` parameters.
    pub fn new(n: usize) -> Self {
        Self { m: crate::mem::zeroed_f32(n), v: crate::mem::zeroed_f32(n), step: 0, ema: Vec::new() }
    }

    /// The EMA of the weights when it is kept ([`AdamConfig::ema_decay`] >
    /// 0 and at least one step taken with it): the weights to evaluate.
    pub fn ema_weights(&self) -> Option<&[f32]> {
        (!self.ema.is_empty()).then_some(self.ema.as_slice())
    }

    /// The weights to evaluate: the EMA when kept, else `params`.
    pub fn eval_params<'a>(&'a self, params: &'a [f32]) -> &'a [f32] {
        self.ema_weights().filter(|e| e.len() == params.len()).unwrap_or(params)
    }

    /// `model` with the EMA of the weights in place of its `n` parameters
    /// (written by `set`) when one of that size is kept, else `model`
    /// itself: a trainer's model to evaluate, render and snapshot.
    pub fn with_ema<'a, M: Clone>(&self, model: &'a M, n: usize, set: impl FnOnce(&mut M, &[f32])) -> Cow<'a, M> {
        match self.ema_weights() {
            Some(e) if e.len() == n => {
                let mut m = model.clone();
                set(&mut m, e);
                Cow::Owned(m)
            }
            _ => Cow::Borrowed(model),
        }
    }

    /// Starts (a copy of `params`) or drops the EMA as `cfg` asks; the
    /// coefficients of this step's update when kept.
    fn prepare_ema(&mut self, cfg: &AdamConfig, params: &[f32]) -> Option<(f32, f32)> {
        if cfg.ema_decay <= 0.0 {
            self.ema = Vec::new();
            return None;
        }
        if self.ema.len() != params.len() {
            self.ema = params.to_vec();
        }
        Some(ema_coefficients(cfg.ema_decay, self.step))
    }

    /// The effective (bias-corrected, decayed) learning rates of the next step:
    /// (MLP, grid).
    pub fn learning_rates(&self, cfg: &AdamConfig) -> (f32, f32) {
        let t = (self.step + 1) as i32;
        let corr = (1.0 - cfg.beta2.powi(t)).sqrt() / (1.0 - cfg.beta1.powi(t));
        let decay = cfg.decay(self.step);
        (cfg.learning_rate * decay * corr, cfg.grid_learning_rate * decay * corr)
    }

    /// One step: `grads[w]` are the workers' gradient buffers (each as long as
    /// `params`); their sum is the gradient. They are zeroed on return.
    pub fn step(&mut self, cfg: &AdamConfig, groups: &[ParamGroup], params: &mut [f32], grads: &mut [&mut [f32]]) {
        self.step_filling(cfg, groups, params, grads, &[], |_, _| {});
    }

    /// One step whose hash-table gradient is written level by level while
    /// the step runs: for each range `levels[l]` (a hash-table level's
    /// parameters, inside a grid group), `fill(l, g)` accumulates the
    /// level's whole gradient into `g`, the first buffer's slice of that
    /// range (zero on entry; the other buffers are zero there), and the
    /// level is updated at once, its gradient still in the cache. Every
    /// other parameter is updated as [`step`](Self::step) updates it.
    /// Levels and blocks run in parallel; `fill` must be deterministic for
    /// the step to be.
    pub fn step_filling(
        &mut self,
        cfg: &AdamConfig,
        groups: &[ParamGroup],
        params: &mut [f32],
        grads: &mut [&mut [f32]],
        levels: &[std::ops::Range<usize>],
        fill: impl Fn(usize, &mut [f32]) + Sync,
    ) {
        let (lr_net, lr_grid) = self.learning_rates(cfg);
        self.step += 1;
        let ema = self.prepare_ema(cfg, params);
        let n = params.len();
        assert!(self.m.len() == n && self.v.len() == n);
        assert!(grads.iter().all(|g| g.len() == n));
        let in_grid =
            |r: &std::ops::Range<usize>| groups.iter().any(|g| g.is_grid && g.start <= r.start && r.end <= g.end);
        assert!(levels.iter().all(in_grid), "a filled level outside the grid groups");
        // Tasks: the filled levels first (the long ones), then blocks of
        // the rest that never straddle groups.
        let mut tasks: Vec<Task> = levels.iter().enumerate().map(|(l, r)| Task::Level(l, r.start, r.end)).collect();
        for g in groups {
            let mut s = g.start;
            while s < g.end {
                if let Some(r) = levels.iter().find(|r| r.start == s) {
                    s = r.end;
                    continue;
                }
                let next_level = levels.iter().map(|r| r.start).filter(|&a| a > s).min().unwrap_or(usize::MAX);
                let e = (s + BLOCK).min(g.end).min(next_level);
                tasks.push(Task::Block(s, e, g.is_grid));
                s = e;
            }
        }
        let (b1, b2, eps, l2) = (cfg.beta1, cfg.beta2, cfg.epsilon, cfg.l2_reg);
        let hyper = |is_grid: bool| BlockHyper { b1, b2, eps, l2, lr: if is_grid { lr_grid } else { lr_net } };
        let pp = SyncPtr(params.as_mut_ptr());
        let mp = SyncPtr(self.m.as_mut_ptr());
        let vp = SyncPtr(self.v.as_mut_ptr());
        let ep = SyncPtr(self.ema.as_mut_ptr());
        let gp: Vec<SyncPtr> = grads.iter_mut().map(|g| SyncPtr(g.as_mut_ptr())).collect();
        tasks.par_iter().for_each(|&task| {
            let (s, e, is_grid, filled) = match task {
                Task::Level(_, s, e) => (s, e, true, true),
                Task::Block(s, e, is_grid) => (s, e, is_grid, false),
            };
            let len = e - s;
            // SAFETY: the tasks are disjoint ranges within [0, n) (levels
            // are disjoint and blocks skip them), so each thread has
            // exclusive access to its slices of every buffer.
            let (p, m, v) = unsafe {
                (
                    std::slice::from_raw_parts_mut(pp.get().add(s), len),
                    std::slice::from_raw_parts_mut(mp.get().add(s), len),
                    std::slice::from_raw_parts_mut(vp.get().add(s), len),
                )
            };
            let all = gp.iter().map(|g| unsafe { std::slice::from_raw_parts_mut(g.get().add(s), len) });
            // A filled level's gradient is in the first buffer only.
            let mut gs: Vec<&mut [f32]> = if filled { all.take(1).collect() } else { all.collect() };
            if let Task::Level(l, ..) = task {
                fill(l, &mut *gs[0]);
            }
            update_block(hyper(is_grid), is_grid, p, m, v, gs);
            if let Some((a, b)) = ema {
                // SAFETY: as above (`ema` is `n` long when kept).
                let e = unsafe { std::slice::from_raw_parts_mut(ep.get().add(s), len) };
                for (e, &p) in e.iter_mut().zip(p.iter()) {
                    *e = a * *e + b * p;
                }
            }
        });
    }
}

/// A part of one Adam step: a filled level `(l, start, end)` or a block
/// `(start, end, is_grid)`.
#[derive(Clone, Copy)]
enum Task {
    Level(usize, usize, usize),
    Block(usize, usize, bool),
}

/// Adam's constants for a block.
#[derive(Clone, Copy)]
struct BlockHyper {
    b1: f32,
    b2: f32,
    eps: f32,
    l2: f32,
    lr: f32,
}

/// One block's Adam step: the workers' gradients `gs` summed and cleared,
/// hash-table blocks sparse (SIMD where the CPU has it), MLP blocks with L2.
fn update_block(h: BlockHyper, is_grid: bool, p: &mut [f32], m: &mut [f32], v: &mut [f32], mut gs: Vec<&mut [f32]>) {
    let BlockHyper { b1, b2, eps, l2, lr } = h;
    let len = p.len();
    #[cfg(target_arch = "x86_64")]
    if is_grid && !crate::simd_disabled() {
        let h = GridHyper { b1, b2, eps, lr };
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512F is present (checked above); the
            // slices are this block's, all `len` long.
            unsafe { x86::grid_block(h, p, m, v, &mut gs) };
            return;
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present (checked above); the slices
            // are this block's, all `len` long.
            unsafe { x86_avx2::grid_block(h, p, m, v, &mut gs) };
            return;
        }
    }
    let (first, rest) = gs.split_first_mut().expect("at least one gradient buffer");
    for r in rest.iter_mut() {
        for (a, b) in first.iter_mut().zip(r.iter_mut()) {
            *a += *b;
            *b = 0.0;
        }
    }
    let g = &mut **first;
    if is_grid {
        grid_block_scalar(GridHyper { b1, b2, eps, lr }, p, m, v, g);
    } else {
        for i in 0..len {
            let gi = g[i] + l2 * p[i];
            g[i] = 0.0;
            m[i] = b1 * m[i] + (1.0 - b1) * gi;
            v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
            p[i] -= lr * m[i] / (v[i].sqrt() + eps);
        }
    }
}

/// Adam's constants for a hash-table block.
#[derive(Clone, Copy)]
struct GridHyper {
    b1: f32,
    b2: f32,
    eps: f32,
    lr: f32,
}

/// The hash tables' Adam step on the summed gradient `g` (zeroed): entries
/// with a zero gradient are left alone.
fn grid_block_scalar(h: GridHyper, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &mut [f32]) {
    let GridHyper { b1, b2, eps, lr } = h;
    for i in 0..p.len() {
        let gi = g[i];
        if gi == 0.0 {
            continue;
        }
        g[i] = 0.0;
        m[i] = b1 * m[i] + (1.0 - b1) * gi;
        v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
        p[i] -= lr * m[i] / (v[i].sqrt() + eps);
    }
}

/// The hash tables' Adam step on AVX-512: the workers' gradients summed,
/// zeroed and applied in one pass, 16 entries at a time, entries with a
/// zero gradient left alone; the same operations in the same order as the
/// scalar loop (no fused multiply-adds), so the same result bit for bit.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f")]
    pub(super) fn grid_block(h: super::GridHyper, p: &mut [f32], m: &mut [f32], v: &mut [f32], gs: &mut [&mut [f32]]) {
        let len = p.len();
        assert!(m.len() == len && v.len() == len && gs.iter().all(|g| g.len() == len));
        let (b1, c1) = (_mm512_set1_ps(h.b1), _mm512_set1_ps(1.0 - h.b1));
        let (b2, c2) = (_mm512_set1_ps(h.b2), _mm512_set1_ps(1.0 - h.b2));
        let (eps, lr, zero) = (_mm512_set1_ps(h.eps), _mm512_set1_ps(h.lr), _mm512_setzero_ps());
        let mut i = 0;
        while i < len {
            let k = (len - i).min(16);
            let lanes: __mmask16 = if k == 16 { 0xffff } else { ((1u32 << k) - 1) as __mmask16 };
            // SAFETY: lanes i .. i + k of slices `len` long (masked beyond).
            unsafe {
                let mut g = _mm512_maskz_loadu_ps(lanes, gs[0].as_ptr().add(i));
                for r in gs[1..].iter() {
                    g = _mm512_add_ps(g, _mm512_maskz_loadu_ps(lanes, r.as_ptr().add(i)));
                }
                // Each worker's nonzero entries cleared (clean lines stay clean).
                for r in gs.iter_mut() {
                    let q = r.as_mut_ptr().add(i);
                    let set = _mm512_mask_cmp_ps_mask::<_CMP_NEQ_UQ>(lanes, _mm512_maskz_loadu_ps(lanes, q), zero);
                    if set != 0 {
                        _mm512_mask_storeu_ps(q, set, zero);
                    }
                }
                let nz = _mm512_mask_cmp_ps_mask::<_CMP_NEQ_UQ>(lanes, g, zero);
                if nz != 0 {
                    let mo = _mm512_maskz_loadu_ps(nz, m.as_ptr().add(i));
                    let vo = _mm512_maskz_loadu_ps(nz, v.as_ptr().add(i));
                    let po = _mm512_maskz_loadu_ps(nz, p.as_ptr().add(i));
                    let mn = _mm512_add_ps(_mm512_mul_ps(b1, mo), _mm512_mul_ps(c1, g));
                    let vn = _mm512_add_ps(_mm512_mul_ps(b2, vo), _mm512_mul_ps(_mm512_mul_ps(c2, g), g));
                    let step = _mm512_div_ps(_mm512_mul_ps(lr, mn), _mm512_add_ps(_mm512_sqrt_ps(vn), eps));
                    _mm512_mask_storeu_ps(m.as_mut_ptr().add(i), nz, mn);
                    _mm512_mask_storeu_ps(v.as_mut_ptr().add(i), nz, vn);
                    _mm512_mask_storeu_ps(p.as_mut_ptr().add(i), nz, _mm512_sub_ps(po, step));
                }
            }
            i += 16;
        }
    }
}

/// The AVX-512 hash-table step's twin on AVX2: 8 entries at a time, the
/// same operations in the same order (no fused multiply-adds), so the
/// scalar loop's result bit for bit. Whole vectors are loaded and stored
/// with plain moves, the entries without gradient kept by a blend: AMD's
/// masked stores (`vmaskmovps`) are microcoded and cost several times the
/// update itself (measured on a 2-core AMD EPYC: docs/BENCHMARKS.md). The
/// last `len % 8` entries go through the scalar loop.
#[cfg(target_arch = "x86_64")]
mod x86_avx2 {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx2")]
    pub(super) fn grid_block(h: super::GridHyper, p: &mut [f32], m: &mut [f32], v: &mut [f32], gs: &mut [&mut [f32]]) {
        let len = p.len();
        assert!(m.len() == len && v.len() == len && gs.iter().all(|g| g.len() == len));
        let (b1, c1) = (_mm256_set1_ps(h.b1), _mm256_set1_ps(1.0 - h.b1));
        let (b2, c2) = (_mm256_set1_ps(h.b2), _mm256_set1_ps(1.0 - h.b2));
        let (eps, lr, zero) = (_mm256_set1_ps(h.eps), _mm256_set1_ps(h.lr), _mm256_setzero_ps());
        let full = len / 8 * 8;
        let mut i = 0;
        while i < full {
            // SAFETY: i + 8 <= full <= len, the length of every slice.
            unsafe {
                let mut g = _mm256_loadu_ps(gs[0].as_ptr().add(i));
                for r in gs[1..].iter() {
                    g = _mm256_add_ps(g, _mm256_loadu_ps(r.as_ptr().add(i)));
                }
                // Each worker's gradient cleared where it has a nonzero
                // entry (clean lines stay clean).
                for r in gs.iter_mut() {
                    let q = r.as_mut_ptr().add(i);
                    let set = _mm256_cmp_ps::<_CMP_NEQ_UQ>(_mm256_loadu_ps(q), zero);
                    if _mm256_movemask_ps(set) != 0 {
                        _mm256_storeu_ps(q, zero);
                    }
                }
                let nz = _mm256_cmp_ps::<_CMP_NEQ_UQ>(g, zero);
                if _mm256_movemask_ps(nz) != 0 {
                    let (mp, vp, pp) = (m.as_mut_ptr().add(i), v.as_mut_ptr().add(i), p.as_mut_ptr().add(i));
                    let (mo, vo, po) = (_mm256_loadu_ps(mp), _mm256_loadu_ps(vp), _mm256_loadu_ps(pp));
                    let mn = _mm256_add_ps(_mm256_mul_ps(b1, mo), _mm256_mul_ps(c1, g));
                    let vn = _mm256_add_ps(_mm256_mul_ps(b2, vo), _mm256_mul_ps(_mm256_mul_ps(c2, g), g));
                    let step = _mm256_div_ps(_mm256_mul_ps(lr, mn), _mm256_add_ps(_mm256_sqrt_ps(vn), eps));
                    _mm256_storeu_ps(mp, _mm256_blendv_ps(mo, mn, nz));
                    _mm256_storeu_ps(vp, _mm256_blendv_ps(vo, vn, nz));
                    _mm256_storeu_ps(pp, _mm256_blendv_ps(po, _mm256_sub_ps(po, step), nz));
                }
            }
            i += 8;
        }
        if full < len {
            let (first, rest) = gs.split_first_mut().expect("at least one gradient buffer");
            let g = &mut first[full..];
            for r in rest.iter_mut() {
                for (a, b) in g.iter_mut().zip(r[full..].iter_mut()) {
                    *a += *b;
                    *b = 0.0;
                }
            }
            super::grid_block_scalar(h, &mut p[full..], &mut m[full..], &mut v[full..], g);
        }
    }
}

#[derive(Clone, Copy)]
struct SyncPtr(*mut f32);
// SAFETY: used only to hand disjoint ranges to rayon workers (see `step`).
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}
impl SyncPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filled_levels_give_the_summed_gradients_step_bit_for_bit() {
        // A grid group of two filled levels and an unfilled tail, then an
        // MLP group; longer than a block so blocks split around the levels.
        let n = 3 * BLOCK + 100;
        let (l0, l1) = (0..BLOCK + 7, BLOCK + 7..2 * BLOCK + 50);
        let groups = [
            ParamGroup { name: "grid".into(), start: 0, end: 2 * BLOCK + 90, is_grid: true },
            ParamGroup { name: "mlp".into(), start: 2 * BLOCK + 90, end: n, is_grid: false },
        ];
        let cfg = AdamConfig { ema_decay: 0.9, l2_reg: 1e-3, ..Default::default() };
        let mut rng = crate::rng::Pcg32::new(3, 3);
        let params: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        // Some entries without gradient, as hash tables have.
        let grad: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { 0.0 } else { rng.uniform(-1.0, 1.0) }).collect();
        let (mut a, mut b) = (Adam::new(n), Adam::new(n));
        let (mut pa, mut pb) = (params.clone(), params);
        for _ in 0..2 {
            // Summed: the full gradient split over two workers (exactly:
            // every other entry in the second).
            let (mut g0, mut g1) = (grad.clone(), vec![0f32; n]);
            for (x, y) in g0.iter_mut().zip(g1.iter_mut()).step_by(2) {
                (*x, *y) = (0.0, *x);
            }
            a.step(&cfg, &groups, &mut pa, &mut [&mut g0, &mut g1]);
            // Filled: the levels' gradients written by the fill, the rest given.
            let (mut h0, mut h1) = (grad.clone(), vec![0f32; n]);
            for r in [&l0, &l1] {
                h0[r.clone()].fill(0.0);
            }
            let levels = [l0.clone(), l1.clone()];
            b.step_filling(&cfg, &groups, &mut pb, &mut [&mut h0, &mut h1], &levels, |l, g| {
                assert!(g.iter().all(|&x| x == 0.0));
                g.copy_from_slice(&grad[levels[l].clone()]);
            });
            assert!(h0.iter().chain(&h1).all(|&x| x == 0.0), "gradients consumed");
        }
        assert_eq!(pa, pb);
        assert_eq!((&a.m, &a.v, &a.ema), (&b.m, &b.v, &b.ema));
    }

    #[test]
    fn matches_a_hand_computed_step() {
        let cfg = AdamConfig { learning_rate: 0.1, grid_learning_rate: 0.5, l2_reg: 0.01, ..Default::default() };
        let groups = [
            ParamGroup { name: "grid".into(), start: 0, end: 2, is_grid: true },
            ParamGroup { name: "mlp".into(), start: 2, end: 3, is_grid: false },
        ];
        let mut adam = Adam::new(3);
        let mut params = vec![1.0f32, 2.0, 3.0];
        let mut g0 = vec![0.5f32, 0.0, 1.0];
        let mut g1 = vec![0.25f32, 0.0, -0.5];
        adam.step(&cfg, &groups, &mut params, &mut [&mut g0, &mut g1]);
        // Grid param 0: g = 0.75; m = 0.075, v = 0.0075*0.75 = 0.005625;
        // lr_t = 0.5 * sqrt(1 - 0.99) / (1 - 0.9) = 0.5; step = 0.5 * 0.075 / 0.075 = 0.5.
        assert!((params[0] - 0.5).abs() < 1e-6, "{}", params[0]);
        // Grid param 1 has no gradient: untouched, moments stay zero.
        assert_eq!(params[1], 2.0);
        assert_eq!((adam.m[1], adam.v[1]), (0.0, 0.0));
        // MLP param: g = 0.5 + 0.01 * 3 = 0.53; the first Adam step moves by lr_t = 0.1.
        assert!((params[2] - 2.9).abs() < 1e-6, "{}", params[2]);
        assert!((adam.m[2] - 0.053).abs() < 1e-7);
        assert!((adam.v[2] - 0.01 * 0.53 * 0.53).abs() < 1e-7);
        // Gradients are consumed.
        assert!(g0.iter().chain(&g1).all(|&x| x == 0.0));
        // Second step by hand.
        let mut g = vec![0.0f32, 0.0, 0.2];
        let (m, v) = (adam.m[2], adam.v[2]);
        let gi = 0.2 + 0.01 * params[2];
        let m2 = 0.9 * m + 0.1 * gi;
        let v2 = 0.99 * v + 0.01 * gi * gi;
        let lr = 0.1 * (1.0f32 - 0.99f32.powi(2)).sqrt() / (1.0 - 0.9f32.powi(2));
        let expect = params[2] - lr * m2 / (v2.sqrt() + 1e-15);
        adam.step(&cfg, &groups, &mut params, &mut [&mut g]);
        assert!((params[2] - expect).abs() < 1e-6, "{} vs {expect}", params[2]);
    }

    /// The EMA against a hand computation of tiny-cuda-nn's debiased
    /// average: the first step copies the weights, later steps average
    /// them with weights `d (1 - d^(t-1)) / (1 - d^t)` and `(1 - d) / (1 - d^t)`;
    /// it is off (and dropped) at decay 0.
    #[test]
    fn ema_follows_the_debiased_average() {
        let d = 0.9f32;
        assert_eq!(ema_coefficients(d, 1), (0.0, 1.0));
        let (a, b) = ema_coefficients(d, 2);
        assert!((a - 0.9 * 0.1 / 0.19).abs() < 1e-7 && (b - 0.1 / 0.19).abs() < 1e-7, "{a} {b}");
        assert!((a + b - 1.0).abs() < 1e-7);
        let cfg = AdamConfig { learning_rate: 0.1, ema_decay: d, l2_reg: 0.0, ..Default::default() };
        let groups = [ParamGroup { name: "mlp".into(), start: 0, end: 2, is_grid: false }];
        let mut adam = Adam::new(2);
        let mut params = vec![1.0f32, -1.0];
        assert!(adam.ema_weights().is_none());
        let mut raw = Vec::new();
        for g in [[1.0f32, -1.0], [0.5, 0.25], [-1.0, 2.0]] {
            let mut g = g.to_vec();
            adam.step(&cfg, &groups, &mut params, &mut [&mut g]);
            raw.push(params.clone());
        }
        // The raw average r_t = d r_{t-1} + (1 - d) w_t from 0, divided by 1 - d^t.
        for i in 0..2 {
            let mut r = 0.0f64;
            for w in &raw {
                r = d as f64 * r + (1.0 - d as f64) * w[i] as f64;
            }
            let want = r / (1.0 - (d as f64).powi(3));
            let got = adam.ema_weights().unwrap()[i] as f64;
            assert!((got - want).abs() < 1e-6, "param {i}: {got} vs {want}");
            assert!((got - params[i] as f64).abs() > 1e-3, "the EMA lags the weights");
        }
        assert_eq!(adam.eval_params(&params), adam.ema.as_slice());
        let mut g = vec![0.1f32, 0.1];
        adam.step(&AdamConfig { ema_decay: 0.0, ..cfg }, &groups, &mut params, &mut [&mut g]);
        assert!(adam.ema_weights().is_none());
        assert_eq!(adam.eval_params(&params), params.as_slice());
    }

    #[test]
    fn decay_schedule() {
        let cfg = AdamConfig { decay_start: 10, decay_interval: 5, decay_base: 0.5, ..Default::default() };
        assert_eq!(cfg.decay(10), 1.0);
        assert_eq!(cfg.decay(14), 1.0);
        assert_eq!(cfg.decay(15), 0.5);
        assert_eq!(cfg.decay(25), 0.125);
    }

    /// The AVX-512 and AVX2 hash-table steps (each where the CPU has it)
    /// give the scalar step's parameters and moments bit for bit (zero
    /// gradients, sums that cancel, odd lengths) and clear every worker's
    /// gradient.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_grid_step_matches_the_scalar_step() {
        let kernels: Vec<(&str, Step)> = [
            ("avx512f", x86::grid_block as Step, std::is_x86_feature_detected!("avx512f")),
            ("avx2", x86_avx2::grid_block as Step, std::is_x86_feature_detected!("avx2")),
        ]
        .into_iter()
        .filter(|k| k.2)
        .map(|(n, f, _)| (n, f))
        .collect();
        if kernels.is_empty() {
            eprintln!("simd_grid_step_matches_the_scalar_step: no SIMD path on this CPU");
        }
        for (name, kernel) in kernels {
            simd_grid_step_case(name, kernel);
        }
    }

    /// A hash-table step kernel.
    #[cfg(target_arch = "x86_64")]
    type Step = unsafe fn(GridHyper, &mut [f32], &mut [f32], &mut [f32], &mut [&mut [f32]]);

    #[cfg(target_arch = "x86_64")]
    fn simd_grid_step_case(name: &str, kernel: Step) {
        let h = GridHyper { b1: 0.9, b2: 0.99, eps: 1e-15, lr: 0.0123 };
        let mut rng = crate::rng::Pcg32::new(5, 6);
        for len in [1usize, 15, 16, 17, 1000] {
            let mut g0: Vec<f32> =
                (0..len).map(|_| if rng.uniform(0.0, 1.0) < 0.5 { 0.0 } else { rng.uniform(-1.0, 1.0) }).collect();
            let mut g1: Vec<f32> = g0.iter().map(|&x| if rng.uniform(0.0, 1.0) < 0.2 { -x } else { 0.5 * x }).collect();
            let m0: Vec<f32> = (0..len).map(|_| rng.uniform(-0.1, 0.1)).collect();
            let v0: Vec<f32> = (0..len).map(|_| rng.uniform(0.0, 0.01)).collect();
            let p0: Vec<f32> = (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let (mut p, mut m, mut v) = (p0.clone(), m0.clone(), v0.clone());
            let mut g: Vec<f32> = g0.iter().zip(&g1).map(|(a, b)| a + b).collect();
            grid_block_scalar(h, &mut p, &mut m, &mut v, &mut g);
            let (mut ps, mut ms, mut vs) = (p0, m0, v0);
            // SAFETY: the CPU has the kernel's features (its caller checked);
            // all slices are `len` long.
            unsafe { kernel(h, &mut ps, &mut ms, &mut vs, &mut [&mut g0, &mut g1]) };
            let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&ps), bits(&p), "{name}: params, len {len}");
            assert_eq!(bits(&ms), bits(&m), "{name}: m, len {len}");
            assert_eq!(bits(&vs), bits(&v), "{name}: v, len {len}");
            assert!(g0.iter().chain(&g1).all(|&x| x == 0.0), "{name}: gradients cleared, len {len}");
        }
    }
}
