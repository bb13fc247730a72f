//! Tiny fully connected networks without biases (as tiny-cuda-nn's fully
//! fused MLP), evaluated batch-major over chunks of samples: each layer is a
//! small matrix product `Y[n x out] = act(X[n x in] W^T)`.
//!
//! Parameters: layer after layer, each a row-major `out x in` matrix
//! (`W[o * in + i]`), input layer first.

use crate::config::{Activation, MlpConfig};
use crate::rng::Pcg32;

/// One dense layer within the network's parameter slice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layer {
    pub n_in: usize,
    pub n_out: usize,
    /// Offset of the weights within the network's parameters.
    pub offset: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub n_in: usize,
    pub n_out: usize,
    pub layers: Vec<Layer>,
    pub hidden_activation: Activation,
    pub output_activation: Activation,
    pub n_params: usize,
}

/// Per-chunk activations of a network, kept for the backward pass.
#[derive(Default, Clone)]
pub struct MlpScratch {
    /// Output of each layer (post-activation), `n x n_out(layer)`.
    pub acts: Vec<Vec<f32>>,
    /// Gradients, two ping-pong buffers.
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
    n: usize,
}

impl MlpScratch {
    /// The network's output of the last forward pass (`n x n_out`).
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(|v| v.as_slice()).unwrap_or(&[])
    }
}

#[inline(always)]
fn activate(a: Activation, x: f32) -> f32 {
    match a {
        Activation::None => x,
        Activation::ReLU => x.max(0.0),
        Activation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        Activation::Exponential => x.exp(),
        Activation::Softplus => {
            if x > 15.0 {
                x
            } else {
                x.exp().ln_1p()
            }
        }
    }
}

/// d act / d x, written in terms of the activation's output y.
#[inline(always)]
fn activation_grad(a: Activation, y: f32) -> f32 {
    match a {
        Activation::None => 1.0,
        Activation::ReLU => (y > 0.0) as u32 as f32,
        Activation::Sigmoid => y * (1.0 - y),
        Activation::Exponential => y,
        Activation::Softplus => -(-y).exp_m1(),
    }
}

/// `C[m x n] = alpha * A B + beta * C` with general strides.
#[inline]
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    beta: f32,
    c: &mut [f32],
    rsc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() > (m - 1) * rsa + (k.max(1) - 1) * csa || k == 0);
    assert!(b.len() > (k.max(1) - 1) * rsb + (n - 1) * csb || k == 0);
    assert!(c.len() > (m - 1) * rsc + (n - 1));
    // SAFETY: the asserts above bound every element the product touches.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            rsc as isize,
            1,
        );
    }
}

impl Mlp {
    pub fn new(cfg: &MlpConfig, n_in: usize, n_out: usize) -> Self {
        let w = cfg.n_neurons as usize;
        let mut dims = vec![n_in];
        dims.extend(std::iter::repeat_n(w, cfg.n_hidden_layers as usize));
        dims.push(n_out);
        let mut offset = 0;
        let layers = dims
            .windows(2)
            .map(|p| {
                let l = Layer { n_in: p[0], n_out: p[1], offset };
                offset += p[0] * p[1];
                l
            })
            .collect();
        Self {
            n_in,
            n_out,
            layers,
            hidden_activation: cfg.activation,
            output_activation: cfg.output_activation,
            n_params: offset,
        }
    }

    /// Initial weights: uniform in +-sqrt(6 / (fan_in + fan_out)) (Xavier,
    /// as tiny-cuda-nn).
    pub fn init_params(&self, out: &mut [f32], rng: &mut Pcg32) {
        for l in &self.layers {
            let s = (6.0 / (l.n_in + l.n_out) as f32).sqrt();
            for p in &mut out[l.offset..l.offset + l.n_in * l.n_out] {
                *p = rng.uniform(-s, s);
            }
        }
    }

    fn act_of(&self, layer: usize) -> Activation {
        if layer + 1 == self.layers.len() { self.output_activation } else { self.hidden_activation }
    }

    /// Forward pass over `n` inputs `x[i * ldx + j]`; activations go to
    /// `s.acts`, the output is `s.output()`.
    pub fn forward(&self, params: &[f32], x: &[f32], ldx: usize, n: usize, s: &mut MlpScratch) {
        assert!(params.len() >= self.n_params);
        s.n = n;
        s.acts.resize(self.layers.len(), Vec::new());
        for (li, l) in self.layers.iter().enumerate() {
            let (prev, rest) = s.acts.split_at_mut(li);
            let y = &mut rest[0];
            y.resize(n * l.n_out, 0.0);
            let (inp, ld) = if li == 0 { (x, ldx) } else { (prev[li - 1].as_slice(), l.n_in) };
            let w = &params[l.offset..l.offset + l.n_in * l.n_out];
            gemm(n, l.n_in, l.n_out, inp, ld, 1, w, 1, l.n_in, 0.0, y, l.n_out);
            let a = self.act_of(li);
            if a != Activation::None {
                for v in y.iter_mut() {
                    *v = activate(a, *v);
                }
            }
        }
    }

    /// Backward pass of the last `forward` (same `x`): `d_out` is dL/d output
    /// (`n x n_out`). Adds dL/dW into `grad` and, if `d_x` is given, writes
    /// dL/dx (`n x n_in`, row stride `n_in`).
    pub fn backward(
        &self,
        params: &[f32],
        x: &[f32],
        ldx: usize,
        d_out: &[f32],
        grad: &mut [f32],
        d_x: Option<&mut [f32]>,
        s: &mut MlpScratch,
    ) {
        let n = s.n;
        let nl = self.layers.len();
        // dz of the output layer = d_out * act'(y).
        let mut dz = std::mem::take(&mut s.grad_a);
        let mut dnext = std::mem::take(&mut s.grad_b);
        dz.clear();
        let a = self.act_of(nl - 1);
        dz.extend(d_out[..n * self.n_out].iter().zip(&s.acts[nl - 1]).map(|(d, y)| d * activation_grad(a, *y)));
        let mut d_x = d_x;
        for li in (0..nl).rev() {
            let l = self.layers[li];
            let w = &params[l.offset..l.offset + l.n_in * l.n_out];
            let (inp, ld) = if li == 0 { (x, ldx) } else { (s.acts[li - 1].as_slice(), l.n_in) };
            // dW += dz^T X
            gemm(
                l.n_out,
                n,
                l.n_in,
                &dz,
                1,
                l.n_out,
                inp,
                ld,
                1,
                1.0,
                &mut grad[l.offset..l.offset + l.n_in * l.n_out],
                l.n_in,
            );
            if li == 0 {
                if let Some(dx) = d_x.take() {
                    gemm(n, l.n_out, l.n_in, &dz, l.n_out, 1, w, l.n_in, 1, 0.0, dx, l.n_in);
                }
                break;
            }
            // d(prev act) = dz W, then through the hidden activation.
            dnext.resize(n * l.n_in, 0.0);
            gemm(n, l.n_out, l.n_in, &dz, l.n_out, 1, w, l.n_in, 1, 0.0, &mut dnext, l.n_in);
            let a = self.act_of(li - 1);
            for (d, y) in dnext.iter_mut().zip(&s.acts[li - 1]) {
                *d *= activation_grad(a, *y);
            }
            std::mem::swap(&mut dz, &mut dnext);
        }
        s.grad_a = dz;
        s.grad_b = dnext;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(cfg: MlpConfig, n_in: usize, n_out: usize) {
        let mlp = Mlp::new(&cfg, n_in, n_out);
        let mut rng = Pcg32::new(11, 0);
        let mut params = vec![0f32; mlp.n_params];
        mlp.init_params(&mut params, &mut rng);
        let n = 9;
        let ldx = n_in + 3; // a strided input
        let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let dl: Vec<f32> = (0..n * n_out).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32], x: &[f32]| -> f64 {
            let mut s = MlpScratch::default();
            mlp.forward(p, x, ldx, n, &mut s);
            s.output().iter().zip(&dl).map(|(a, b)| *a as f64 * *b as f64).sum()
        };
        let mut s = MlpScratch::default();
        mlp.forward(&params, &x, ldx, n, &mut s);
        let mut grad = vec![0f32; mlp.n_params];
        let mut dx = vec![0f32; n * n_in];
        mlp.backward(&params, &x, ldx, &dl, &mut grad, Some(&mut dx), &mut s);
        let idx: Vec<usize> = (0..mlp.n_params).step_by(7).collect();
        crate::testutil::fd_check(|p| loss(p, &x), &params, &grad, &idx, 1e-3, 2e-3);
        let h = 1e-3f32;
        for r in 0..n {
            for j in 0..n_in {
                let mut xp = x.clone();
                xp[r * ldx + j] += h;
                let up = loss(&params, &xp);
                xp[r * ldx + j] -= 2.0 * h;
                let fd = (up - loss(&params, &xp)) / (2.0 * h as f64);
                let g = dx[r * n_in + j] as f64;
                assert!((fd - g).abs() < 2e-3 * (1.0 + fd.abs()), "{cfg:?} x[{r},{j}]: {fd} vs {g}");
            }
        }
    }

    #[test]
    fn mlp_backward_matches_finite_differences() {
        for out_act in
            [Activation::None, Activation::Sigmoid, Activation::Exponential, Activation::Softplus, Activation::ReLU]
        {
            check(
                MlpConfig {
                    n_neurons: 16,
                    n_hidden_layers: 2,
                    activation: Activation::ReLU,
                    output_activation: out_act,
                },
                5,
                3,
            );
        }
        check(
            MlpConfig {
                n_neurons: 32,
                n_hidden_layers: 0,
                activation: Activation::ReLU,
                output_activation: Activation::None,
            },
            4,
            2,
        );
        check(MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() }, 32, 16);
    }

    #[test]
    fn forward_is_the_matrix_product() {
        let cfg = MlpConfig { n_neurons: 16, n_hidden_layers: 0, ..Default::default() };
        let mlp = Mlp::new(&cfg, 2, 2);
        let params = [1.0, 2.0, 3.0, -4.0]; // W = [[1,2],[3,-4]]
        let mut s = MlpScratch::default();
        mlp.forward(&params, &[1.0, 1.0, 0.5, -1.0], 2, 2, &mut s);
        assert_eq!(s.output(), &[3.0, -1.0, -1.5, 5.5]);
    }
}
