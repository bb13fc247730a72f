//! Where a ray is sampled. Three samplers:
//! - `Occupancy`: instant-ngp's march through the occupancy grid (the default);
//! - `Uniform { n }`: n stratified samples between the ray's entry into and
//!   exit from the scene's cube;
//! - `Proposal`: seed 001's sampler. Stage 1 puts N0 stratified samples
//!   through a ProposalMLP (a small hash grid, 5 levels, T = 2^17, finest
//!   resolution 128, and one hidden layer of 64 -> density); its weights
//!   `w_i = alpha_i prod_{j<i} (1 - alpha_j)` give a PDF `p_i ~ w_i + eps`,
//!   mixed with the uniform one at lambda = 0.1. Stage 2 draws N1 + 1
//!   interval edges by inverse-CDF sampling of that PDF (one jitter per ray
//!   in training, centred at evaluation); the N1 intervals between them are
//!   the main field's samples. N1 is annealed,
//!   `N1(t) = N1min + (N1max - N1min) (t / T)^0.5` after a warm-up at N1min.
//!   The ProposalMLP learns from mip-NeRF 360's proposal (interlevel) loss,
//!   which asks its weights to bound the main field's:
//!   `sum_i max(0, w_i - bound_i)^2 / (w_i + eps)`, `bound_i` the sum of the
//!   proposal weights over the intervals overlapping fine interval i.

use serde::{Deserialize, Serialize};

use super::camera::Ray;
use super::model::NerfModel;
use super::occupancy::{MAX_SAMPLES_PER_RAY, MarchParams, march};
use crate::adam::ParamGroup;
use crate::config::{Activation, AdamConfig, HashGridConfig, MlpConfig};
use crate::field::{ImageField, ImageScratch};
use crate::rng::Pcg32;

/// How rays are sampled (`--sampler`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum Sampler {
    /// instant-ngp's march through the occupancy grid (the default).
    #[default]
    Occupancy,
    /// `n` stratified samples between the ray's entry into and exit from the
    /// scene's cube (from [`CONTRACT_NEAR`] to [`CONTRACT_FAR`], linear in
    /// disparity, in a contracted scene).
    Uniform {
        /// Samples per ray.
        n: u32,
    },
    /// Seed 001's proposal sampler (see the module docs).
    Proposal(ProposalConfig),
}

/// Settings of the proposal sampler; the defaults are seed 001's row A.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProposalConfig {
    /// Stage-1 samples through the ProposalMLP.
    pub n0: u32,
    /// Samples of a second proposal network, resampled from the first's
    /// weights, between stage 1 and the fine samples (0: one level). For
    /// unbounded scenes: e.g. 256 -> 96 -> 48.
    #[serde(default)]
    pub n0b: u32,
    /// Fine samples: N1min during warm-up, annealed to N1max.
    pub n1_min: u32,
    /// N1max, the fine samples after annealing (default 32).
    pub n1_max: u32,
    /// Steps at N1min before annealing starts (default 0).
    pub warmup_steps: u32,
    /// T of the annealing schedule (steps after warm-up).
    pub anneal_steps: u32,
    /// Weight of the uniform PDF in the mixture.
    pub uniform_mix: f32,
    /// Weight of the proposal loss.
    pub loss_weight: f32,
}

impl Default for ProposalConfig {
    /// Seed 001's row A: 32 + 32 samples, no annealing.
    fn default() -> Self {
        Self {
            n0: 32,
            n0b: 0,
            n1_min: 32,
            n1_max: 32,
            warmup_steps: 0,
            anneal_steps: 1000,
            uniform_mix: 0.1,
            loss_weight: 1.0,
        }
    }
}

impl Sampler {
    /// Whether rays march the occupancy grid (the occupancy sampler): in
    /// waves, a density pass over each wave's samples, each ray stopped
    /// once opaque (training: at [`Sampler::training_min_t`]), empty blocks
    /// jumped in training and interactive renders; the grid updated every
    /// 16 training steps. The uniform and proposal samplers place every
    /// sample up front and keep them all. Both backends ask this.
    pub fn marches_grid(&self) -> bool {
        matches!(self, Sampler::Occupancy)
    }

    /// The transmittance below which a training ray stops, its later
    /// samples dropped: `MIN_TRANSMITTANCE` when marching the grid, 0
    /// (every sample kept) for the other samplers.
    pub fn training_min_t(&self) -> f32 {
        if self.marches_grid() { super::occupancy::MIN_TRANSMITTANCE } else { 0.0 }
    }
}

/// The proposal networks' optimiser, from the model's: the same Adam
/// without an EMA (the networks steer sampling during training, so
/// training and sampling use the same weights). Both backends use it.
pub fn proposal_optimizer(model: &AdamConfig) -> AdamConfig {
    AdamConfig { ema_decay: 0.0, ..model.clone() }
}

impl ProposalConfig {
    /// N1 at training step `step`.
    pub fn n1(&self, step: u32) -> usize {
        if step <= self.warmup_steps || self.n1_max <= self.n1_min {
            return self.n1_min as usize;
        }
        let f = ((step - self.warmup_steps) as f32 / self.anneal_steps.max(1) as f32).min(1.0);
        (self.n1_min as f32 + (self.n1_max - self.n1_min) as f32 * f.sqrt()).round() as usize
    }
}

/// The ProposalMLP and its parameters.
#[derive(Clone, Debug)]
pub struct ProposalNet {
    /// A 3D grid (5 levels, T = 2^17) and one hidden layer of 64 to a density
    /// (exponential activation).
    pub field: ImageField,
    /// The network's parameters.
    pub params: Vec<f32>,
}

impl ProposalNet {
    /// Level 0: finest resolution 128 (the seed's); level 1 (the second
    /// network of the multi-level sampler): 256.
    pub fn new(seed: u64, level: usize) -> Self {
        let grid = HashGridConfig::with_max_resolution(5, 2, 17, 16, if level == 0 { 128.0 } else { 256.0 });
        let net = MlpConfig {
            n_neurons: 64,
            n_hidden_layers: 1,
            activation: Activation::ReLU,
            output_activation: Activation::Exponential,
        };
        let field = ImageField::with_dims(&grid, &net, 1, 3);
        let params = field.init_params(seed ^ (0x9_0905 + level as u64));
        Self { field, params }
    }

    /// Adam's parameter groups of the network (`"grid"`, `"mlp"`).
    pub fn groups(&self) -> Vec<ParamGroup> {
        self.field.groups()
    }
}

/// One proposal level's state in a task, kept for the proposal loss.
#[derive(Default)]
pub(crate) struct Level {
    /// The network's scratch of the level's samples.
    pub s: ImageScratch,
    pos: Vec<f32>,
    /// Samples per ray.
    pub n: usize,
    /// Per ray: n + 1 interval edges as distances along the ray.
    pub edges: Vec<f32>,
    /// The same edges in the normalised ray coordinate s in [0, 1] that the
    /// PDFs are built in.
    pub sedges: Vec<f32>,
    /// Per ray: the n interval widths (along the ray).
    pub dt: Vec<f32>,
    /// Per ray: the n proposal weights `w_i = T_i alpha_i`.
    pub w: Vec<f32>,
}

/// Per-task state of the proposal stages.
#[derive(Default)]
pub(crate) struct Stage1 {
    /// The proposal levels in sampling order (the first network's first).
    pub levels: Vec<Level>,
    /// Per ray: whether it meets the scene, and its span (t0, t1).
    pub hit: Vec<bool>,
    span: Vec<(f32, f32)>,
    /// Rendering: no backward pass, lighter scratch.
    pub no_grad: bool,
}

/// Near distance of rays in a contracted (unbounded) scene, in the
/// unit-cube frame.
pub const CONTRACT_NEAR: f32 = 0.02;
/// Far distance of rays in a contracted (unbounded) scene, in the
/// unit-cube frame.
pub const CONTRACT_FAR: f32 = 1000.0;

/// Distance along a ray at normalised coordinate `s` in [0, 1]: linear in
/// bounded scenes, linear in disparity (mip-NeRF 360) in contracted ones.
#[inline]
pub fn s_to_t(s: f32, span: (f32, f32), contract: bool) -> f32 {
    if contract { 1.0 / ((1.0 - s) / span.0 + s / span.1) } else { span.0 + s * (span.1 - span.0) }
}

/// Weights `w_i = T_i alpha_i` of samples with densities `sigma`, widths `dt`.
pub fn weights(sigma: &[f32], dt: &[f32], out: &mut Vec<f32>) {
    out.clear();
    let mut t = 1.0f32;
    for (s, d) in sigma.iter().zip(dt) {
        let a = 1.0 - (-s * d).exp();
        out.push(t * a);
        t *= 1.0 - a;
    }
}

/// dL/dsigma from dL/dw for [`weights`]:
/// `dL/dsigma_k = dt_k (g_k (T_k - w_k) - sum_{j>k} g_j w_j)`.
pub fn weights_backward(sigma: &[f32], dt: &[f32], g: &[f32], out: &mut [f32]) {
    let n = sigma.len();
    let mut w = Vec::with_capacity(n);
    weights(sigma, dt, &mut w);
    let mut trans = 1.0f32;
    let total: f32 = (0..n).map(|j| g[j] * w[j]).sum();
    let mut prefix = 0.0f32;
    for k in 0..n {
        prefix += g[k] * w[k];
        let after = total - prefix;
        out[k] = dt[k] * (g[k] * (trans - w[k]) - after);
        trans -= w[k];
    }
}

/// `n_edges` sorted positions by inverse-CDF sampling of the piecewise
/// constant PDF `(w + eps)` over `edges`, mixed with the uniform PDF at
/// `mix`; `u0` in [0, 1) offsets the stratified quantiles.
pub fn inverse_cdf(edges: &[f32], w: &[f32], mix: f32, n_edges: usize, u0: f32, out: &mut Vec<f32>) {
    let n = w.len();
    let total: f32 = w.iter().map(|x| x + 1e-5).sum();
    let len = edges[n] - edges[0];
    let p: Vec<f32> = (0..n)
        .map(|j| (1.0 - mix) * (w[j] + 1e-5) / total + mix * (edges[j + 1] - edges[j]) / len.max(1e-12))
        .collect();
    let (mut j, mut c) = (0usize, 0.0f32);
    for k in 0..n_edges {
        let u = ((k as f32 + u0) / n_edges as f32).min(1.0 - 1e-7);
        while j + 1 < n && c + p[j] <= u {
            c += p[j];
            j += 1;
        }
        let f = ((u - c) / p[j].max(1e-12)).clamp(0.0, 1.0);
        out.push(edges[j] + f * (edges[j + 1] - edges[j]));
    }
}

/// The proposal loss of one ray and its gradient in the proposal weights
/// (added to `d_pw`). Fine intervals `[fe_i, fe_{i+1}]` with weights `fw`
/// (held constant), proposal intervals `[pe_j, pe_{j+1}]` with weights `pw`.
pub fn interlevel_loss(fe: &[f32], fw: &[f32], pe: &[f32], pw: &[f32], scale: f32, d_pw: &mut [f32]) -> f32 {
    let mut loss = 0.0f32;
    let mut j0 = 0usize;
    for i in 0..fw.len() {
        let (a, b) = (fe[i], fe[i + 1]);
        while j0 < pw.len() && pe[j0 + 1] <= a {
            j0 += 1;
        }
        let mut bound = 0.0f32;
        let mut j = j0;
        while j < pw.len() && pe[j] < b {
            bound += pw[j];
            j += 1;
        }
        let excess = (fw[i] - bound).max(0.0);
        if excess > 0.0 {
            let den = fw[i] + 1e-7;
            loss += excess * excess / den;
            let g = -2.0 * excess / den * scale;
            for d in &mut d_pw[j0..j] {
                *d += g;
            }
        }
    }
    loss * scale
}

/// mip-NeRF 360's distortion loss of one ray, `sum_ij w_i w_j |m_i - m_j| +
/// 1/3 sum_i w_i^2 d_i` over intervals with sorted midpoints `m` and widths
/// `d` (normalised by the ray's extent), and its gradient in `w` (added to
/// `d_w`, times `scale`), in O(n) with prefix sums.
pub fn distortion_loss(m: &[f32], d: &[f32], w: &[f32], scale: f32, d_w: &mut [f32]) -> f32 {
    let n = w.len();
    let (tot_w, tot_wm): (f32, f32) = (w.iter().sum(), w.iter().zip(m).map(|(a, b)| a * b).sum());
    let (mut pw, mut pwm) = (0.0f32, 0.0f32);
    let mut loss = 0.0f32;
    for k in 0..n {
        // sum_j w_j |m_k - m_j| split at k (m sorted).
        let below = m[k] * pw - pwm;
        let (aw, awm) = (tot_w - pw - w[k], tot_wm - pwm - w[k] * m[k]);
        let above = awm - m[k] * aw;
        let s = below + above;
        loss += w[k] * s + w[k] * w[k] * d[k] / 3.0;
        d_w[k] += scale * (2.0 * s + 2.0 / 3.0 * w[k] * d[k]);
        pw += w[k];
        pwm += w[k] * m[k];
    }
    loss * scale
}

/// Fills `out` with each ray's (t, dt) samples and `offsets` with where
/// each ray's start (`rays.len() + 1` entries). `rng`: training jitter
/// (None: evaluation, centred). For the proposal sampler, `st` keeps the
/// stage-1 state for the proposal loss.
pub(crate) fn sample_rays(
    model: &NerfModel,
    rays: &[Ray],
    rng: Option<&mut Pcg32>,
    out: &mut Vec<(f32, f32)>,
    offsets: &mut Vec<usize>,
    st: &mut Stage1,
) {
    sample_rays_with(model, &model.march, rays, rng, out, offsets, st)
}

/// Where the uniform and proposal samplers place a ray's samples: near to
/// far in a contracted scene, else its span through the scene's cube;
/// clipped to the crop box; `None` when it misses.
pub fn ray_span(mp: &MarchParams, contract: bool, o: [f32; 3], d: [f32; 3]) -> Option<(f32, f32)> {
    if contract { mp.clip(o, d, (CONTRACT_NEAR, CONTRACT_FAR)) } else { mp.span(o, d) }
}

/// As [`sample_rays`], marching the occupancy grid with `mp` (e.g. a
/// wider cone angle for a coarse interactive render).
pub(crate) fn sample_rays_with(
    model: &NerfModel,
    mp: &MarchParams,
    rays: &[Ray],
    mut rng: Option<&mut Pcg32>,
    out: &mut Vec<(f32, f32)>,
    offsets: &mut Vec<usize>,
    st: &mut Stage1,
) {
    out.clear();
    offsets.clear();
    let mut jit = || rng.as_mut().map_or(0.5, |r| r.next_f32());
    match model.config.sampler {
        Sampler::Occupancy => {
            for r in rays {
                offsets.push(out.len());
                march(&model.grid, mp, r.origin, r.dir, jit(), MAX_SAMPLES_PER_RAY, out);
            }
        }
        Sampler::Uniform { n } => {
            let contract = model.config.contract;
            for r in rays {
                offsets.push(out.len());
                let span = ray_span(mp, contract, r.origin, r.dir);
                if let Some(span) = span {
                    for j in 0..n {
                        let (a, b) = (j as f32 / n as f32, (j + 1) as f32 / n as f32);
                        let t = s_to_t(a + jit() * (b - a), span, contract);
                        out.push((t, s_to_t(b, span, contract) - s_to_t(a, span, contract)));
                    }
                }
            }
        }
        Sampler::Proposal(pc) => {
            let contract = model.config.contract;
            let props = &model.proposals;
            let counts: Vec<usize> = [pc.n0, pc.n0b].iter().filter(|&&n| n > 0).map(|&n| n as usize).collect();
            assert_eq!(props.len(), counts.len(), "one proposal network per level");
            let ng = st.no_grad;
            st.levels.resize_with(counts.len(), || Level {
                s: ImageScratch {
                    grid: if ng { crate::grid::GridScratch::no_grad() } else { Default::default() },
                    ..Default::default()
                },
                ..Default::default()
            });
            st.hit.clear();
            st.span.clear();
            for r in rays {
                let span = ray_span(mp, contract, r.origin, r.dir);
                st.hit.push(span.is_some());
                st.span.push(span.unwrap_or((0.0, 1e-3)));
            }
            let mut wr = Vec::new();
            let mut se = Vec::new();
            for (li, &n) in counts.iter().enumerate() {
                let (done, rest) = st.levels.split_at_mut(li);
                let lv = &mut rest[0];
                lv.n = n;
                lv.edges.clear();
                lv.sedges.clear();
                lv.dt.clear();
                lv.pos.clear();
                for (ri, r) in rays.iter().enumerate() {
                    se.clear();
                    match done.last() {
                        // Stage 1: stratified in s.
                        None => se.extend((0..=n).map(|j| j as f32 / n as f32)),
                        // Later stages: resampled from the previous level's weights.
                        Some(prev) => {
                            let (pn, pse, pw) = (prev.n, &prev.sedges, &prev.w);
                            let u0 = jit();
                            inverse_cdf(
                                &pse[ri * (pn + 1)..(ri + 1) * (pn + 1)],
                                &pw[ri * pn..(ri + 1) * pn],
                                pc.uniform_mix,
                                n + 1,
                                u0,
                                &mut se,
                            );
                        }
                    }
                    let span = st.span[ri];
                    for &x in &se {
                        lv.sedges.push(x);
                        lv.edges.push(s_to_t(x, span, contract));
                    }
                    for j in 0..n {
                        let sx = if done.is_empty() {
                            se[j] + jit() * (se[j + 1] - se[j])
                        } else {
                            0.5 * (se[j] + se[j + 1])
                        };
                        let t = s_to_t(sx, span, contract);
                        lv.pos.extend_from_slice(&model.to_field(r.at(t)));
                        let e = &lv.edges[ri * (n + 1)..];
                        lv.dt.push((e[j + 1] - e[j]).max(0.0));
                    }
                }
                props[li].field.forward(&props[li].params, &lv.pos, rays.len() * n, &mut lv.s);
                let sigma = lv.s.mlp.output();
                lv.w.clear();
                for ri in 0..rays.len() {
                    weights(&sigma[ri * n..(ri + 1) * n], &lv.dt[ri * n..(ri + 1) * n], &mut wr);
                    lv.w.extend_from_slice(&wr);
                }
            }
            let last = st.levels.last().expect("at least one level");
            let (n, n1) = (last.n, pc.n1(model.step));
            let mut fe = Vec::with_capacity(n1 + 1);
            for ri in 0..rays.len() {
                offsets.push(out.len());
                if !st.hit[ri] {
                    continue;
                }
                fe.clear();
                let (pse, pw) = (&last.sedges[ri * (n + 1)..(ri + 1) * (n + 1)], &last.w[ri * n..(ri + 1) * n]);
                inverse_cdf(pse, pw, pc.uniform_mix, n1 + 1, jit(), &mut fe);
                for k in 0..n1 {
                    let (a, b) = (s_to_t(fe[k], st.span[ri], contract), s_to_t(fe[k + 1], st.span[ri], contract));
                    out.push((0.5 * (a + b), (b - a).max(1e-6)));
                }
            }
        }
    }
    offsets.push(out.len());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::fd_check;

    #[test]
    fn weights_backward_matches_finite_differences() {
        let mut rng = Pcg32::new(1, 1);
        let sigma: Vec<f32> = (0..12).map(|_| rng.uniform(0.0, 8.0)).collect();
        let dt: Vec<f32> = (0..12).map(|_| rng.uniform(0.01, 0.2)).collect();
        let g: Vec<f32> = (0..12).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |s: &[f32]| {
            let mut w = Vec::new();
            weights(s, &dt, &mut w);
            w.iter().zip(&g).map(|(a, b)| (a * b) as f64).sum::<f64>()
        };
        let mut d = vec![0f32; 12];
        weights_backward(&sigma, &dt, &g, &mut d);
        fd_check(loss, &sigma, &d, &(0..12).collect::<Vec<_>>(), 1e-3, 1e-3);
    }

    #[test]
    fn interlevel_loss_gradient_matches_finite_differences_and_vanishes_when_bounded() {
        let pe: Vec<f32> = (0..=8).map(|j| j as f32 * 0.25).collect();
        let fe = [0.1f32, 0.3, 0.35, 0.9, 1.2, 1.9];
        let fw = [0.1f32, 0.3, 0.2, 0.25, 0.1];
        let mut rng = Pcg32::new(2, 2);
        let pw: Vec<f32> = (0..8).map(|_| rng.uniform(0.0, 0.2)).collect();
        let loss = |p: &[f32]| interlevel_loss(&fe, &fw, &pe, p, 0.7, &mut [0.0; 8]) as f64;
        let mut d = vec![0f32; 8];
        let l = interlevel_loss(&fe, &fw, &pe, &pw, 0.7, &mut d);
        assert!(l > 0.0);
        fd_check(loss, &pw, &d, &(0..8).collect::<Vec<_>>(), 1e-3, 1e-3);
        // Proposal weights of 1 everywhere bound every fine weight: no loss.
        let mut d = vec![0f32; 8];
        assert_eq!(interlevel_loss(&fe, &fw, &pe, &[1.0; 8], 1.0, &mut d), 0.0);
        assert!(d.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn distortion_loss_matches_its_definition_and_finite_differences() {
        let mut rng = Pcg32::new(4, 4);
        let mut edges: Vec<f32> = (0..11).map(|_| rng.next_f32()).collect();
        edges.sort_by(f32::total_cmp);
        let m: Vec<f32> = edges.windows(2).map(|e| 0.5 * (e[0] + e[1])).collect();
        let d: Vec<f32> = edges.windows(2).map(|e| e[1] - e[0]).collect();
        let w: Vec<f32> = (0..10).map(|_| rng.uniform(0.0, 0.3)).collect();
        let direct = |w: &[f32]| {
            let mut l = 0f64;
            for i in 0..10 {
                for j in 0..10 {
                    l += (w[i] * w[j] * (m[i] - m[j]).abs()) as f64;
                }
                l += (w[i] * w[i] * d[i] / 3.0) as f64;
            }
            l * 0.5
        };
        let mut g = vec![0f32; 10];
        let l = distortion_loss(&m, &d, &w, 0.5, &mut g);
        assert!((l as f64 - direct(&w)).abs() < 1e-5, "{l} vs {}", direct(&w));
        fd_check(direct, &w, &g, &(0..10).collect::<Vec<_>>(), 1e-3, 1e-3);
    }

    #[test]
    fn inverse_cdf_follows_the_weights_and_stays_sorted() {
        let edges: Vec<f32> = (0..=10).map(|j| j as f32).collect();
        let mut w = vec![0.0f32; 10];
        w[7] = 1.0;
        let mut out = Vec::new();
        inverse_cdf(&edges, &w, 0.1, 101, 0.5, &mut out);
        assert!(out.windows(2).all(|p| p[0] <= p[1]));
        let inside = out.iter().filter(|&&t| (7.0..8.0).contains(&t)).count();
        // 90% of the mass is in bin 7 (plus its 1% share of the uniform part).
        assert!((inside as f32 / 101.0 - 0.91).abs() < 0.03, "{inside}");
        assert!(out[0] >= 0.0 && *out.last().unwrap() <= 10.0);
    }

    #[test]
    fn contraction_maps_all_space_into_the_field_cube() {
        use crate::nerf::model::{NerfConfig, SceneFrame};
        let frame =
            SceneFrame { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: false, ..Default::default() };
        let cfg = NerfConfig { contract: true, sampler: Sampler::Uniform { n: 8 }, ..NerfConfig::for_aabb_scale(1.0) };
        let m = NerfModel::new(cfg.clone(), frame.clone(), 1).unwrap();
        // Inside the unit cube: linear onto [0.25, 0.75].
        let p = m.to_field([0.5, 0.25, 1.0]);
        assert!((p[0] - 0.5).abs() < 1e-6 && (p[1] - 0.375).abs() < 1e-6 && (p[2] - 0.75).abs() < 1e-6);
        // Far away: inside [0, 1], approaching the boundary.
        for q in [[1e4, 0.5, 0.5], [-300.0, 2.0, 7.0], [0.5, 0.5, -1e6]] {
            let f = m.to_field(q);
            assert!(f.iter().all(|v| (0.0..=1.0).contains(v)), "{f:?}");
            assert!(f.iter().any(|v| *v < 0.01 || *v > 0.99), "{f:?}");
        }
        // Rays sample from near to far, linearly in disparity.
        assert!((s_to_t(0.0, (CONTRACT_NEAR, CONTRACT_FAR), true) - CONTRACT_NEAR).abs() < 1e-6);
        assert!((s_to_t(1.0, (CONTRACT_NEAR, CONTRACT_FAR), true) - CONTRACT_FAR).abs() < 1e-2);
        assert!(s_to_t(0.5, (CONTRACT_NEAR, CONTRACT_FAR), true) < 0.05);
        // The occupancy grid does not cover contracted space.
        let bad = NerfConfig { sampler: Sampler::Occupancy, ..cfg };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn n1_anneals_from_min_to_max_with_the_square_root() {
        let c = ProposalConfig { n1_min: 16, n1_max: 64, warmup_steps: 100, anneal_steps: 400, ..Default::default() };
        assert_eq!(c.n1(0), 16);
        assert_eq!(c.n1(100), 16);
        assert_eq!(c.n1(200), 16 + (48.0f32 * 0.5).round() as usize);
        assert_eq!(c.n1(500), 64);
        assert_eq!(c.n1(10_000), 64);
    }
}
