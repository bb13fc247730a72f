//! The CPU's loss ops of a NeRF training step, on a batch of samples
//! already drawn and marched: the photometric loss (field forward,
//! compositing onto each ray's background, the loss against its target,
//! back through compositing), the distortion loss and the proposal
//! (interlevel) loss. The CPU trainer runs them per worker task; the GPU
//! parity tests run [`photometric`] on the device's batch as the oracle, so
//! the code checked is the code that trains.

use super::composite::{composite, composite_backward};
use super::model::NerfModel;
use super::occupancy::MIN_TRANSMITTANCE;
use super::sampler::{Stage1, distortion_loss, interlevel_loss, weights, weights_backward};
use crate::field::NerfScratch;

/// A batch of samples to train on: each ray's samples in march order.
#[derive(Clone, Copy, Debug)]
pub struct SampleBatch<'a> {
    /// Field-space positions, 3 per sample.
    pub pos: &'a [f32],
    /// View directions, 3 per sample.
    pub dirs: &'a [f32],
    /// Each sample's interval length along its ray.
    pub dt: &'a [f32],
    /// Each sample's distance along its ray.
    pub t: &'a [f32],
    /// Ray `r`'s samples are `ray_start[r]..ray_start[r + 1]` (`rays + 1` entries).
    pub ray_start: &'a [usize],
    /// Each ray's background colour.
    pub bg: &'a [[f32; 3]],
    /// Each ray's target colour (composited onto its background).
    pub target: &'a [[f32; 3]],
    /// The samples' encodings (`n x` the grid's output dims) when a
    /// density pass has already computed them (the trainer's march): the
    /// forward then skips the grid. `None`: encoded from `pos`.
    pub enc: Option<&'a [f32]>,
}

impl SampleBatch<'_> {
    /// Rays in the batch.
    pub fn rays(&self) -> usize {
        self.bg.len()
    }

    /// Ray `r`'s samples.
    pub fn ray(&self, r: usize) -> std::ops::Range<usize> {
        self.ray_start[r]..self.ray_start[r + 1]
    }
}

/// Sums over a batch's colour values (3 per ray) of the loss and the
/// squared error.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossSums {
    /// Sum of the configured loss.
    pub loss: f64,
    /// Sum of squared errors.
    pub mse: f64,
}

/// The photometric loss of a batch: the field forward at every sample,
/// each ray composited onto its background, the configured loss against
/// its target (each value's gradient scaled by `inv`), and back through
/// compositing. Leaves dL/dRGB and dL/dsigma in `s` for the field's
/// backward pass; returns the loss sums.
pub fn photometric(model: &NerfModel, b: &SampleBatch, inv: f32, s: &mut NerfScratch) -> LossSums {
    let k = b.dt.len();
    match b.enc {
        Some(enc) => model.field.forward_encoded(&model.params, b.pos, enc, b.dirs, k, s),
        None => model.field.forward(&model.params, b.pos, b.dirs, k, s),
    }
    s.d_rgb.clear();
    s.d_rgb.resize(k * 3, 0.0);
    s.d_sigma.clear();
    s.d_sigma.resize(k, 0.0);
    let mut sums = LossSums::default();
    for ri in 0..b.rays() {
        let r = b.ray(ri);
        let (a, e) = (r.start, r.end);
        let rgb = &s.out_rgb[a * 3..e * 3];
        let out = composite(rgb, &s.sigma[r.clone()], &b.dt[r.clone()], &b.t[r.clone()], b.bg[ri], MIN_TRANSMITTANCE);
        let t = b.target[ri];
        let mut dc = [0f32; 3];
        for c in 0..3 {
            let (l, g) = model.config.loss.eval(out.rgb[c], t[c]);
            sums.loss += l as f64;
            sums.mse += ((out.rgb[c] - t[c]) * (out.rgb[c] - t[c])) as f64;
            dc[c] = g * inv;
        }
        let (d_rgb, d_sigma) = (&mut s.d_rgb[a * 3..e * 3], &mut s.d_sigma[r.clone()]);
        composite_backward(rgb, &s.sigma[r.clone()], &b.dt[r], &out, dc, d_rgb, d_sigma);
    }
    sums
}

/// Reused buffers of the distortion and proposal losses.
#[derive(Default)]
pub struct LossScratch {
    fw: Vec<f32>,
    fe: Vec<f32>,
    dpw: Vec<f32>,
    dps: Vec<f32>,
    dw: Vec<f32>,
}

/// The distortion loss of every ray (weight `lambda`, per ray
/// `lambda / rays`), distances normalised by the ray's sampled extent;
/// its gradient is added to dL/dsigma in `s` (after [`photometric`]).
/// Returns the loss.
pub fn distortion(b: &SampleBatch, lambda: f32, rays: usize, s: &mut NerfScratch, x: &mut LossScratch) -> f64 {
    let (kts, kdt) = (b.t, b.dt);
    let mut loss = 0f64;
    for ri in 0..b.rays() {
        let (a, e) = (b.ray_start[ri], b.ray_start[ri + 1]);
        if e == a {
            continue;
        }
        let (t0, t1) = (kts[a] - 0.5 * kdt[a], kts[e - 1] + 0.5 * kdt[e - 1]);
        let span = (t1 - t0).max(1e-6);
        x.fe.clear();
        x.fe.extend(kts[a..e].iter().map(|t| (t - t0) / span));
        x.dpw.clear();
        x.dpw.extend(kdt[a..e].iter().map(|d| d / span));
        weights(&s.sigma[a..e], &kdt[a..e], &mut x.fw);
        // dL/dw, then dL/dsigma.
        x.dw.clear();
        x.dw.resize(e - a, 0.0);
        loss += distortion_loss(&x.fe, &x.dpw, &x.fw, lambda / rays as f32, &mut x.dw) as f64;
        x.dps.clear();
        x.dps.resize(e - a, 0.0);
        weights_backward(&s.sigma[a..e], &kdt[a..e], &x.dw, &mut x.dps);
        for (d, g) in s.d_sigma[a..e].iter_mut().zip(&x.dps) {
            *d += g;
        }
    }
    loss
}

/// The proposal loss of every level: the fine weights (from `s`, held
/// constant) against the level's weights, back through its network into
/// `grads[level]` (`scale` per ray: the loss weight over the step's rays).
/// Returns the loss.
pub(crate) fn proposal(
    model: &NerfModel,
    b: &SampleBatch,
    scale: f32,
    s: &NerfScratch,
    stage1: &mut Stage1,
    grads: &mut Vec<Vec<f32>>,
    x: &mut LossScratch,
) -> f64 {
    grads.resize_with(model.proposals.len(), Vec::new);
    let mut pl = 0f64;
    for (li, prop) in model.proposals.iter().enumerate() {
        let lv = &mut stage1.levels[li];
        let sigma = lv.s.mlp.output();
        let level = ProposalLevel { n: lv.n, edges: &lv.edges, w: &lv.w, sigma, dt: &lv.dt };
        let mut d_sigma = std::mem::take(&mut lv.s.d_out);
        pl += proposal_level(b, &s.sigma, &level, scale, x, &mut d_sigma);
        lv.s.d_out = d_sigma;
        let g = &mut grads[li];
        if g.len() != prop.params.len() {
            *g = vec![0.0; prop.params.len()];
        }
        prop.field.backward(&prop.params, g, &mut lv.s);
    }
    pl
}

/// One proposal level's samples of a batch's rays (`n` per ray, ray after
/// ray, every ray of the batch).
#[derive(Clone, Copy, Debug)]
pub struct ProposalLevel<'a> {
    /// Samples per ray.
    pub n: usize,
    /// Per ray: the `n + 1` interval edges, distances along the ray.
    pub edges: &'a [f32],
    /// Per ray: the `n` proposal weights `w_i = T_i alpha_i`.
    pub w: &'a [f32],
    /// Per ray: the `n` densities the weights are of.
    pub sigma: &'a [f32],
    /// Per ray: the `n` interval widths.
    pub dt: &'a [f32],
}

/// The proposal loss of one level over a batch: each ray's fine weights
/// (from the main field's densities `sigma` of the batch's samples, held
/// constant; fine edges from the samples' t and dt) against the level's
/// weights ([`interlevel_loss`], `scale` per ray), and its gradient in the
/// level's densities ([`weights_backward`]) into `d_sigma` (resized to
/// `rays x n`; zero for rays without samples). Returns the loss.
pub fn proposal_level(
    b: &SampleBatch,
    sigma: &[f32],
    lv: &ProposalLevel,
    scale: f32,
    x: &mut LossScratch,
    d_sigma: &mut Vec<f32>,
) -> f64 {
    let (kts, kdt, n0) = (b.t, b.dt, lv.n);
    d_sigma.clear();
    d_sigma.resize(b.rays() * n0, 0.0);
    let mut pl = 0f64;
    for ri in 0..b.rays() {
        let (a, e) = (b.ray_start[ri], b.ray_start[ri + 1]);
        if a == e {
            continue;
        }
        weights(&sigma[a..e], &kdt[a..e], &mut x.fw);
        x.fe.clear();
        x.fe.push(kts[a] - 0.5 * kdt[a]);
        for j in a..e {
            x.fe.push(kts[j] + 0.5 * kdt[j]);
        }
        x.dpw.clear();
        x.dpw.resize(n0, 0.0);
        let pe = &lv.edges[ri * (n0 + 1)..(ri + 1) * (n0 + 1)];
        let range = ri * n0..(ri + 1) * n0;
        pl += interlevel_loss(&x.fe, &x.fw, pe, &lv.w[range.clone()], scale, &mut x.dpw) as f64;
        weights_backward(&lv.sigma[range.clone()], &lv.dt[range.clone()], &x.dpw, &mut d_sigma[range]);
    }
    pl
}
