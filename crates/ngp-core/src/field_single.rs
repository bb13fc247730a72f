//! The seed's single-network NeRF variant (seed 000, section 2): hash
//! encoding f(x) -> four hidden layers of 64 with ReLU, f(x) concatenated to
//! the third hidden layer's output, a softplus density head and a sigmoid
//! colour head (no view direction). Layers have biases.
//!
//! Parameters: grid, then five dense layers, each row-major
//! `out x (in + 1)` with the bias in the last column.

use crate::adam::ParamGroup;
use crate::config::{Activation, HashGridConfig, MlpConfig};
use crate::field::NerfScratch;
use crate::grid::GridGeometry;
use crate::mlp::{Mlp, MlpScratch};
use crate::rng::Pcg32;

const WIDTH: usize = 64;

/// The seed's single-network NeRF field (see the module docs): position ->
/// density (softplus) and RGB (sigmoid), without the view direction.
#[derive(Clone, Debug)]
pub struct SingleNerfField {
    /// The 3D hash grid.
    pub grid: GridGeometry,
    /// Dense layers with a bias column: 32 -> 64 -> 64 -> 64, [64 + 32] -> 64, 64 -> 4.
    pub layers: Vec<Mlp>,
    /// Offset of each of the five layers within the parameters.
    pub offsets: Vec<usize>,
    /// Total parameters: grid, then the five layers.
    pub n_params: usize,
}

/// Scratch of the single network: each layer's input with its bias column.
#[derive(Default, Clone)]
pub(crate) struct SingleScratch {
    /// Each layer's input, `n x layers[i].n_in`, the last column ones (the bias).
    pub(crate) x: Vec<Vec<f32>>,
    /// Each layer's activations.
    pub(crate) m: Vec<MlpScratch>,
    dx: Vec<f32>,
    dy: Vec<f32>,
    pub(crate) d_enc: Vec<f32>,
    d_out: Vec<f32>,
}

fn dense(n_in: usize, n_out: usize, act: Activation) -> Mlp {
    Mlp::new(
        &MlpConfig { n_neurons: 16, n_hidden_layers: 0, activation: Activation::ReLU, output_activation: act },
        n_in + 1,
        n_out,
    )
}

/// Copies `n` rows of `w` columns from `src` (row stride `ls`, column offset
/// `cs`) into `dst` (row stride `ld`, column offset `cd`).
fn copy_cols(src: &[f32], ls: usize, cs: usize, dst: &mut [f32], ld: usize, cd: usize, n: usize, w: usize) {
    for i in 0..n {
        dst[i * ld + cd..i * ld + cd + w].copy_from_slice(&src[i * ls + cs..i * ls + cs + w]);
    }
}

impl SingleNerfField {
    /// The network on a grid of `grid`, whose hidden layers are 64 wide.
    pub fn new(grid: &HashGridConfig) -> Self {
        let grid = GridGeometry::new(grid, 3);
        let ne = grid.n_output_dims();
        let layers = vec![
            dense(ne, WIDTH, Activation::ReLU),
            dense(WIDTH, WIDTH, Activation::ReLU),
            dense(WIDTH, WIDTH, Activation::ReLU),
            dense(WIDTH + ne, WIDTH, Activation::ReLU),
            dense(WIDTH, 4, Activation::None),
        ];
        let mut offsets = Vec::new();
        let mut o = grid.n_params;
        for l in &layers {
            offsets.push(o);
            o += l.n_params;
        }
        Self { grid, layers, offsets, n_params: o }
    }

    /// Adam's parameter groups: `"grid"` and `"mlp"` (all five layers).
    pub fn groups(&self) -> Vec<ParamGroup> {
        vec![
            ParamGroup { name: "grid".into(), start: 0, end: self.offsets[0], is_grid: true },
            ParamGroup { name: "mlp".into(), start: self.offsets[0], end: self.n_params, is_grid: false },
        ]
    }

    /// Initial parameters for `seed`: the grid uniform in +-1e-4, the layers
    /// Xavier-uniform with zero biases. Deterministic.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        let mut p = crate::mem::zeroed_f32(self.n_params);
        let mut rng = Pcg32::new(seed, 0x51e6);
        self.grid.init_params(&mut p[..self.offsets[0]], &mut rng);
        for (l, &o) in self.layers.iter().zip(&self.offsets) {
            l.init_params(&mut p[o..o + l.n_params], &mut rng);
            let cols = l.n_in;
            for r in 0..l.n_out {
                p[o + r * cols + cols - 1] = 0.0; // biases start at zero
            }
        }
        p
    }

    fn w<'a>(&self, params: &'a [f32], i: usize) -> &'a [f32] {
        &params[self.offsets[i]..self.offsets[i] + self.layers[i].n_params]
    }

    /// Forward; fills `s.sigma` and `s.out_rgb`.
    pub fn forward(&self, params: &[f32], pos: &[f32], n: usize, s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        s.enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.offsets[0]], pos, n, &mut s.enc, ne, &mut s.grid);
        let ss = &mut s.single;
        ss.x.resize(5, Vec::new());
        ss.m.resize(5, MlpScratch::default());
        for li in 0..5 {
            let l = &self.layers[li];
            let w = l.n_in; // includes the bias column
            let x = &mut ss.x[li];
            x.resize(n * w, 0.0);
            match li {
                0 => copy_cols(&s.enc, ne, 0, x, w, 0, n, ne),
                3 => {
                    copy_cols(ss.m[2].output(), WIDTH, 0, x, w, 0, n, WIDTH);
                    copy_cols(&s.enc, ne, 0, x, w, WIDTH, n, ne);
                }
                _ => copy_cols(ss.m[li - 1].output(), WIDTH, 0, x, w, 0, n, WIDTH),
            }
            for i in 0..n {
                x[i * w + w - 1] = 1.0;
            }
            l.forward(self.w(params, li), x, w, n, &mut ss.m[li]);
        }
        let out = ss.m[4].output();
        s.sigma.clear();
        s.out_rgb.clear();
        for i in 0..n {
            let r = out[i * 4];
            s.sigma.push(if r > 15.0 { r } else { r.exp().ln_1p() });
            for k in 1..4 {
                s.out_rgb.push(1.0 / (1.0 + (-out[i * 4 + k]).exp()));
            }
        }
    }

    /// Backward of the last [`forward`](Self::forward) with `s.d_rgb` and
    /// `s.d_sigma` set: adds the gradient to `grad`.
    pub fn backward(&self, params: &[f32], grad: &mut [f32], s: &mut NerfScratch) {
        self.backward_networks(params, grad, s);
        let ne = self.grid.n_output_dims();
        self.grid.backward(&s.single.d_enc, ne, &mut grad[..self.offsets[0]], &s.grid);
    }

    /// The network's part of [`backward`](Self::backward): its gradient adds
    /// into `grad` (the grid's part is not touched) and dL/d encoding is
    /// left in `s.single.d_enc`.
    pub(crate) fn backward_networks(&self, params: &[f32], grad: &mut [f32], s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        let n = s.sigma.len();
        let ss = &mut s.single;
        ss.d_out.resize(n * 4, 0.0);
        let out = ss.m[4].output();
        for i in 0..n {
            let sig = 1.0 / (1.0 + (-out[i * 4]).exp()); // softplus' = sigmoid
            ss.d_out[i * 4] = s.d_sigma[i] * sig;
            for k in 0..3 {
                let c = s.out_rgb[i * 3 + k];
                ss.d_out[i * 4 + 1 + k] = s.d_rgb[i * 3 + k] * c * (1.0 - c);
            }
        }
        ss.d_enc.clear();
        ss.d_enc.resize(n * ne, 0.0);
        std::mem::swap(&mut ss.dy, &mut ss.d_out);
        for li in (0..5).rev() {
            let l = &self.layers[li];
            let w = l.n_in;
            ss.dx.resize(n * w, 0.0);
            let o = self.offsets[li];
            l.backward(
                self.w(params, li),
                &ss.x[li],
                w,
                &ss.dy,
                &mut grad[o..o + l.n_params],
                Some(&mut ss.dx),
                &mut ss.m[li],
            );
            if li == 0 {
                for i in 0..n {
                    for j in 0..ne {
                        ss.d_enc[i * ne + j] += ss.dx[i * w + j];
                    }
                }
                break;
            }
            if li == 3 {
                for i in 0..n {
                    for j in 0..ne {
                        ss.d_enc[i * ne + j] += ss.dx[i * w + WIDTH + j];
                    }
                }
            }
            ss.dy.resize(n * WIDTH, 0.0);
            copy_cols(&ss.dx, w, 0, &mut ss.dy, WIDTH, 0, n, WIDTH);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_network_matches_finite_differences() {
        let f = SingleNerfField::new(&crate::testutil::small_grid());
        let mut params = f.init_params(5);
        let mut rng = Pcg32::new(6, 6);
        for p in &mut params[..f.offsets[0]] {
            *p = rng.uniform(-1.0, 1.0);
        }
        for p in &mut params[f.offsets[0]..] {
            *p += rng.uniform(-0.05, 0.05); // non-zero biases
        }
        let n = 6;
        let pos: Vec<f32> = (0..n * 3).map(|_| rng.next_f32()).collect();
        let wr: Vec<f32> = (0..n * 3).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let ws: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32]| -> f64 {
            let mut s = NerfScratch::default();
            f.forward(p, &pos, n, &mut s);
            let a: f64 = s.out_rgb.iter().zip(&wr).map(|(x, w)| (x * w) as f64).sum();
            a + s.sigma.iter().zip(&ws).map(|(x, w)| (x * w) as f64).sum::<f64>()
        };
        let mut s = NerfScratch::default();
        f.forward(&params, &pos, n, &mut s);
        s.d_rgb = wr.clone();
        s.d_sigma = ws.clone();
        let mut grad = vec![0f32; f.n_params];
        f.backward(&params, &mut grad, &mut s);
        let idx: Vec<usize> =
            (0..f.n_params).filter(|&i| if i < f.offsets[0] { grad[i] != 0.0 } else { i % 7 == 0 }).collect();
        let checked = crate::testutil::fd_check(loss, &params, &grad, &idx, 1e-3, 5e-3);
        assert!(checked.iter().filter(|&&i| i < f.offsets[0]).count() > 20);
        assert!(checked.iter().filter(|&&i| i >= f.offsets[4]).count() > 10);
    }
}
