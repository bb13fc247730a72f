//! Fields: a hash encoding chained with tiny MLPs, evaluated per chunk of
//! samples with the chunk's activations kept in scratch for the backward
//! pass. One parameter vector per field, laid out as documented in
//! docs/FORMATS.md (grid levels first, then the networks' layers).

use crate::adam::ParamGroup;
use crate::config::{Activation, HashGridConfig, MlpConfig};
use crate::grid::{GridGeometry, GridScratch};
use crate::mlp::{Mlp, MlpScratch};
use crate::rng::Pcg32;
use crate::sh::{sh_coeffs, sh_encode};

/// A hash grid followed by one MLP: position in [0, 1]^d -> `n_out` values
/// (2D for images, 3D for signed distance fields).
#[derive(Clone, Debug)]
pub struct ImageField {
    /// The hash grid's levels (2D for images, 3D for SDFs).
    pub grid: GridGeometry,
    /// The network from the grid's features to the `n_out` outputs.
    pub mlp: Mlp,
    /// Offset of the MLP within the parameters (= grid.n_params).
    pub mlp_offset: usize,
    /// Total parameters: grid, then MLP.
    pub n_params: usize,
}

/// Per-chunk buffers of an [`ImageField`]'s forward and backward passes
/// (one per worker thread).
#[derive(Default, Clone)]
pub struct ImageScratch {
    /// The encoding's corners and weights of the last forward.
    pub grid: GridScratch,
    /// The encoded positions, `n x grid.n_output_dims()`.
    pub enc: Vec<f32>,
    /// The MLP's activations; the field's output is `mlp.output()`.
    pub mlp: MlpScratch,
    /// Gradient of the loss with respect to `enc` (filled by the backward pass).
    pub d_enc: Vec<f32>,
    /// Gradient of the loss with respect to the output, `n x n_out`: set by the
    /// caller before [`ImageField::backward`].
    pub d_out: Vec<f32>,
}

impl ImageField {
    /// A 2D field (images): `grid` and a `net` to `n_out` outputs.
    pub fn new(grid: &HashGridConfig, net: &MlpConfig, n_out: usize) -> Self {
        Self::with_dims(grid, net, n_out, 2)
    }

    /// A field over `dims` dimensions (2 or 3): `grid` and a `net` to `n_out`
    /// outputs.
    pub fn with_dims(grid: &HashGridConfig, net: &MlpConfig, n_out: usize, dims: usize) -> Self {
        let grid = GridGeometry::new(grid, dims);
        let mlp = Mlp::new(net, grid.n_output_dims(), n_out);
        let mlp_offset = grid.n_params;
        let n_params = mlp_offset + mlp.n_params;
        Self { grid, mlp, mlp_offset, n_params }
    }

    /// Adam's parameter groups: `"grid"` (the hash tables) and `"mlp"`.
    pub fn groups(&self) -> Vec<ParamGroup> {
        vec![
            ParamGroup { name: "grid".into(), start: 0, end: self.mlp_offset, is_grid: true },
            ParamGroup { name: "mlp".into(), start: self.mlp_offset, end: self.n_params, is_grid: false },
        ]
    }

    /// Initial parameters for `seed`: the grid uniform in +-1e-4, the MLP
    /// Xavier-uniform ([`Mlp::init_params`]). Deterministic.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        let mut p = crate::mem::zeroed_f32(self.n_params);
        let mut rng = Pcg32::new(seed, 0x1a5e);
        self.grid.init_params(&mut p[..self.mlp_offset], &mut rng);
        self.mlp.init_params(&mut p[self.mlp_offset..], &mut rng);
        p
    }

    /// Forward over `n` positions (`dims` floats each); the output is `s.mlp.output()`.
    pub fn forward(&self, params: &[f32], pos: &[f32], n: usize, s: &mut ImageScratch) {
        let ne = self.grid.n_output_dims();
        s.enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.mlp_offset], pos, n, &mut s.enc, ne, &mut s.grid);
        self.mlp.forward(&params[self.mlp_offset..], &s.enc, ne, n, &mut s.mlp);
    }

    /// Backward of the last forward with dL/doutput in `s.d_out` (`n x n_out`).
    pub fn backward(&self, params: &[f32], grad: &mut [f32], s: &mut ImageScratch) {
        self.backward_mlp(params, grad, s);
        let ne = self.grid.n_output_dims();
        self.grid.backward(&s.d_enc, ne, &mut grad[..self.mlp_offset], &s.grid);
    }

    /// The MLP's half of [`ImageField::backward`] (the forward may have run
    /// with a no-grad grid scratch): the MLP's gradient adds into `grad`
    /// (the field's whole gradient; the grid's part is not touched) and
    /// dL/d encoding is left in `s.d_enc`, for
    /// [`crate::field_block::fill_level`].
    pub fn backward_mlp(&self, params: &[f32], grad: &mut [f32], s: &mut ImageScratch) {
        let ne = self.grid.n_output_dims();
        let n = s.enc.len() / ne;
        s.d_enc.resize(n * ne, 0.0);
        let g_mlp = &mut grad[self.mlp_offset..];
        self.mlp.backward(&params[self.mlp_offset..], &s.enc, ne, &s.d_out, g_mlp, Some(&mut s.d_enc), &mut s.mlp);
    }
}

/// instant-ngp's NeRF network: 3D hash grid -> density MLP (-> 16; output 0
/// is log-density, exp activation; outputs 1..16 are geometry features) ->
/// [15 features, SH degree 4 of the view direction] -> colour MLP -> RGB
/// (sigmoid).
#[derive(Clone, Debug)]
pub struct NerfField {
    /// The 3D hash grid.
    pub grid: GridGeometry,
    /// The density network: encoding -> 1 log-density + 15 geometry features.
    pub density: Mlp,
    /// The colour network: 15 geometry features + SH of the view direction -> RGB.
    pub colour: Mlp,
    /// Degree of the view direction's spherical-harmonics encoding (4 in
    /// instant-ngp's network: 16 coefficients).
    pub sh_degree: usize,
    /// Offset of the density MLP within the parameters (= `grid.n_params`).
    pub density_offset: usize,
    /// Offset of the colour MLP within the parameters.
    pub colour_offset: usize,
    /// Total parameters: grid, density MLP, colour MLP.
    pub n_params: usize,
}

/// Per-chunk buffers of a NeRF network's forward and backward passes (one
/// per worker thread); inputs and outputs of the passes are its public fields.
#[derive(Default, Clone)]
pub struct NerfScratch {
    /// The encoding's corners and weights of the last forward.
    pub grid: GridScratch,
    /// The encoded positions, `n x grid.n_output_dims()`.
    pub enc: Vec<f32>,
    /// The density MLP's activations (`n x 16`: log-density, then features).
    pub dens: MlpScratch,
    /// The colour MLP's input: geometry features then SH coefficients per sample.
    pub cin: Vec<f32>,
    /// The colour MLP's activations; its output is the RGB in [0, 1].
    pub col: MlpScratch,
    /// exp(log-density), `n`.
    pub sigma: Vec<f32>,
    /// Gradient in: dL/dRGB (`n x 3`), set before the backward pass.
    pub d_rgb: Vec<f32>,
    /// Gradient in: dL/dsigma (`n`), set before the backward pass.
    pub d_sigma: Vec<f32>,
    d_cin: Vec<f32>,
    d_dens: Vec<f32>,
    pub(crate) d_enc: Vec<f32>,
    /// RGB of the last forward (`n x 3`).
    pub out_rgb: Vec<f32>,
    /// Scratch of the single-network variant.
    pub(crate) single: crate::field_single::SingleScratch,
}

impl NerfScratch {
    /// Scratch for inference only (no backward pass).
    pub fn no_grad() -> Self {
        Self { grid: GridScratch::no_grad(), ..Self::default() }
    }

    /// The RGB of the last forward, `n x 3`, in [0, 1].
    pub fn rgb(&self) -> &[f32] {
        &self.out_rgb
    }
}

/// The geometry features passed from the density to the colour network.
pub const NERF_GEO_FEATURES: usize = 15;
/// exp() argument bound of the density activation.
pub const MAX_LOG_DENSITY: f32 = 15.0;

impl NerfField {
    /// `grid` as configured; density MLP 1 hidden layer of 64 -> 16; colour
    /// MLP 2 hidden layers of 64 -> 3 (sigmoid); SH degree 4.
    pub fn new(grid: &HashGridConfig) -> Self {
        Self::with_networks(
            grid,
            &MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() },
            &MlpConfig {
                n_neurons: 64,
                n_hidden_layers: 2,
                output_activation: Activation::Sigmoid,
                ..Default::default()
            },
            4,
        )
    }

    /// A NeRF field of `grid` with the given density and colour networks (the
    /// colour network's output activation is forced to sigmoid) and view
    /// directions encoded in SH of degree `sh_degree`.
    pub fn with_networks(grid: &HashGridConfig, density: &MlpConfig, colour: &MlpConfig, sh_degree: usize) -> Self {
        let grid = GridGeometry::new(grid, 3);
        let density = Mlp::new(density, grid.n_output_dims(), 1 + NERF_GEO_FEATURES);
        let colour = Mlp::new(
            &MlpConfig { output_activation: Activation::Sigmoid, ..colour.clone() },
            NERF_GEO_FEATURES + sh_coeffs(sh_degree),
            3,
        );
        let density_offset = grid.n_params;
        let colour_offset = density_offset + density.n_params;
        let n_params = colour_offset + colour.n_params;
        Self { grid, density, colour, sh_degree, density_offset, colour_offset, n_params }
    }

    /// Adam's parameter groups: `"grid"`, `"density_mlp"` and `"colour_mlp"`.
    pub fn groups(&self) -> Vec<ParamGroup> {
        vec![
            ParamGroup { name: "grid".into(), start: 0, end: self.density_offset, is_grid: true },
            ParamGroup {
                name: "density_mlp".into(),
                start: self.density_offset,
                end: self.colour_offset,
                is_grid: false,
            },
            ParamGroup { name: "colour_mlp".into(), start: self.colour_offset, end: self.n_params, is_grid: false },
        ]
    }

    /// Initial parameters for `seed`: the grid uniform in +-1e-4, the MLPs
    /// Xavier-uniform. Deterministic.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        let mut p = crate::mem::zeroed_f32(self.n_params);
        let mut rng = Pcg32::new(seed, 0xbe4f);
        self.grid.init_params(&mut p[..self.density_offset], &mut rng);
        self.density.init_params(&mut p[self.density_offset..self.colour_offset], &mut rng);
        self.colour.init_params(&mut p[self.colour_offset..], &mut rng);
        p
    }

    /// Forward over `n` samples: positions in [0, 1]^3 and unit directions
    /// (3 floats each). Results: `s.sigma`, `s.rgb()`.
    pub fn forward(&self, params: &[f32], pos: &[f32], dirs: &[f32], n: usize, s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        s.enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.density_offset], pos, n, &mut s.enc, ne, &mut s.grid);
        let enc = std::mem::take(&mut s.enc);
        self.forward_mlps(params, &enc, dirs, n, s);
        s.enc = enc;
    }

    /// [`NerfField::forward`] of `n` samples already encoded as `enc` (`n x
    /// grid.n_output_dims()`, e.g. by a [`NerfField::forward_density`] of
    /// the same positions): the same results, without the grid's forward.
    /// `enc` is kept in `s.enc` for the backward.
    pub fn forward_encoded(&self, params: &[f32], enc: &[f32], dirs: &[f32], n: usize, s: &mut NerfScratch) {
        let mut e = std::mem::take(&mut s.enc);
        e.clear();
        e.extend_from_slice(&enc[..n * self.grid.n_output_dims()]);
        self.forward_mlps(params, &e, dirs, n, s);
        s.enc = e;
    }

    /// The networks' forward over `n` samples encoded as `enc` (`n x
    /// grid.n_output_dims()`), with their unit directions. Results:
    /// `s.sigma`, `s.rgb()`.
    pub(crate) fn forward_mlps(&self, params: &[f32], enc: &[f32], dirs: &[f32], n: usize, s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        let nd = self.density.n_out;
        let nc = self.colour.n_in;
        self.density.forward(&params[self.density_offset..self.colour_offset], enc, ne, n, &mut s.dens);
        let dout = s.dens.output();
        s.cin.resize(n * nc, 0.0);
        s.sigma.resize(n, 0.0);
        for i in 0..n {
            let row = &mut s.cin[i * nc..(i + 1) * nc];
            row[..NERF_GEO_FEATURES].copy_from_slice(&dout[i * nd + 1..i * nd + 1 + NERF_GEO_FEATURES]);
            sh_encode(self.sh_degree, [dirs[i * 3], dirs[i * 3 + 1], dirs[i * 3 + 2]], &mut row[NERF_GEO_FEATURES..]);
            s.sigma[i] = dout[i * nd].min(MAX_LOG_DENSITY).exp();
        }
        self.colour.forward(&params[self.colour_offset..], &s.cin, nc, n, &mut s.col);
        s.out_rgb.clear();
        s.out_rgb.extend_from_slice(s.col.output());
    }

    /// Density only (grid + density MLP), for occupancy updates and for
    /// finding where rays stop: fills `s.sigma`.
    pub fn forward_density(&self, params: &[f32], pos: &[f32], n: usize, s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        let nd = self.density.n_out;
        s.enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.density_offset], pos, n, &mut s.enc, ne, &mut s.grid);
        self.density.forward(&params[self.density_offset..self.colour_offset], &s.enc, ne, n, &mut s.dens);
        let dout = s.dens.output();
        s.sigma.clear();
        s.sigma.extend((0..n).map(|i| dout[i * nd].min(MAX_LOG_DENSITY).exp()));
    }

    /// Colour of the samples `sel` (indices into the last
    /// [`NerfField::forward_density`]'s batch, with their unit directions
    /// `dirs`, 3 floats per sample of that batch): `s.rgb()`, 3 floats per
    /// selected sample. Rendering evaluates colour only where a sample's
    /// weight counts.
    pub fn forward_colour(&self, params: &[f32], dirs: &[f32], sel: &[usize], s: &mut NerfScratch) {
        let nd = self.density.n_out;
        let nc = self.colour.n_in;
        let n = sel.len();
        let dout = s.dens.output();
        s.cin.resize(n * nc, 0.0);
        for (q, &j) in sel.iter().enumerate() {
            let row = &mut s.cin[q * nc..(q + 1) * nc];
            row[..NERF_GEO_FEATURES].copy_from_slice(&dout[j * nd + 1..j * nd + 1 + NERF_GEO_FEATURES]);
            sh_encode(self.sh_degree, [dirs[j * 3], dirs[j * 3 + 1], dirs[j * 3 + 2]], &mut row[NERF_GEO_FEATURES..]);
        }
        self.colour.forward(&params[self.colour_offset..], &s.cin, nc, n, &mut s.col);
        s.out_rgb.clear();
        s.out_rgb.extend_from_slice(s.col.output());
    }

    /// Backward of the last forward with `s.d_rgb` and `s.d_sigma` set.
    pub fn backward(&self, params: &[f32], grad: &mut [f32], s: &mut NerfScratch) {
        self.backward_networks(params, grad, s);
        let ne = self.grid.n_output_dims();
        self.grid.backward(&s.d_enc, ne, &mut grad[..self.density_offset], &s.grid);
    }

    /// The networks' part of [`backward`](Self::backward): their gradients
    /// add into `grad` (the field's whole gradient; the grid's part is not
    /// touched) and dL/d encoding is left in `s.d_enc`, for the grid's
    /// backward by level ([`crate::field_block::fill_level`]).
    pub fn backward_networks(&self, params: &[f32], grad: &mut [f32], s: &mut NerfScratch) {
        let ne = self.grid.n_output_dims();
        let n = s.sigma.len();
        let g_mlps = &mut grad[self.density_offset..];
        let (enc, mut d_enc) = (std::mem::take(&mut s.enc), std::mem::take(&mut s.d_enc));
        d_enc.resize(n * ne, 0.0);
        self.backward_mlps(params, &enc, g_mlps, &mut d_enc, s);
        (s.enc, s.d_enc) = (enc, d_enc);
    }

    /// The networks' backward of the last [`NerfField::forward_mlps`] of
    /// `enc` with `s.d_rgb` and `s.d_sigma` set: their gradients add into
    /// `g_mlps` (the parameters from `density_offset` on), dL/d`enc` is
    /// written to `d_enc`.
    pub(crate) fn backward_mlps(
        &self,
        params: &[f32],
        enc: &[f32],
        g_mlps: &mut [f32],
        d_enc: &mut [f32],
        s: &mut NerfScratch,
    ) {
        let ne = self.grid.n_output_dims();
        let nd = self.density.n_out;
        let nc = self.colour.n_in;
        let n = s.sigma.len();
        let (g_dens, g_col) = g_mlps.split_at_mut(self.colour_offset - self.density_offset);
        s.d_cin.resize(n * nc, 0.0);
        let colour = &params[self.colour_offset..];
        self.colour.backward(colour, &s.cin, nc, &s.d_rgb, g_col, Some(&mut s.d_cin), &mut s.col);
        s.d_dens.resize(n * nd, 0.0);
        let dout = s.dens.output();
        for i in 0..n {
            let raw = dout[i * nd];
            s.d_dens[i * nd] = if raw < MAX_LOG_DENSITY { s.d_sigma[i] * s.sigma[i] } else { 0.0 };
            s.d_dens[i * nd + 1..i * nd + 1 + NERF_GEO_FEATURES]
                .copy_from_slice(&s.d_cin[i * nc..i * nc + NERF_GEO_FEATURES]);
        }
        let density = &params[self.density_offset..self.colour_offset];
        self.density.backward(density, enc, ne, &s.d_dens, g_dens, Some(d_enc), &mut s.dens);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::small_grid;

    /// The forward from a density pass's encodings (the trainer's march)
    /// gives the forward's densities, colours and gradient.
    #[test]
    fn forward_from_the_density_encoding_matches_the_forward() {
        let f = NerfField::new(&small_grid());
        let mut params = f.init_params(3);
        let mut rng = Pcg32::new(4, 4);
        for p in &mut params[..f.density_offset] {
            *p = rng.uniform(-1.0, 1.0);
        }
        let n = 300;
        let pos: Vec<f32> = (0..n * 3).map(|_| rng.next_f32()).collect();
        let dirs: Vec<f32> = (0..n).flat_map(|_| [0.6f32, 0.0, 0.8]).collect();
        let (d_rgb, d_sigma): (Vec<f32>, Vec<f32>) =
            ((0..n * 3).map(|_| rng.uniform(-1.0, 1.0)).collect(), (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect());
        let run = |encoded: bool| {
            let mut s = NerfScratch::no_grad();
            if encoded {
                let mut d = NerfScratch::no_grad();
                f.forward_density(&params, &pos, n, &mut d);
                f.forward_encoded(&params, &d.enc, &dirs, n, &mut s);
            } else {
                f.forward(&params, &pos, &dirs, n, &mut s);
            }
            (s.d_rgb, s.d_sigma) = (d_rgb.clone(), d_sigma.clone());
            let mut grad = vec![0f32; f.n_params];
            f.backward_networks(&params, &mut grad, &mut s);
            (s.sigma.clone(), s.rgb().to_vec(), grad, s.d_enc.clone())
        };
        let (a, b) = (run(false), run(true));
        let close = |x: &[f32], y: &[f32], what: &str| {
            assert_eq!(x.len(), y.len(), "{what}");
            let m = x.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(m > 0.0, "{what}: all zero");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert!((p - q).abs() <= 1e-5 * m, "{what}[{i}]: {p} vs {q}");
            }
        };
        close(&a.0, &b.0, "sigma");
        close(&a.1, &b.1, "rgb");
        close(&a.2, &b.2, "network gradient");
        close(&a.3, &b.3, "dL/d encoding");
    }

    #[test]
    fn chained_nerf_field_matches_finite_differences() {
        let f = NerfField::with_networks(
            &small_grid(),
            &MlpConfig { n_neurons: 16, n_hidden_layers: 1, ..Default::default() },
            &MlpConfig { n_neurons: 16, n_hidden_layers: 1, ..Default::default() },
            4,
        );
        let mut params = f.init_params(1);
        let mut rng = Pcg32::new(2, 2);
        // Larger grid values so the grid matters to the loss.
        for p in &mut params[..f.density_offset] {
            *p = rng.uniform(-1.0, 1.0);
        }
        let n = 7;
        let pos: Vec<f32> = (0..n * 3).map(|_| rng.next_f32()).collect();
        let dirs: Vec<f32> = (0..n)
            .flat_map(|_| {
                let v = [rng.normal(), rng.normal(), rng.normal()];
                let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                [v[0] / r, v[1] / r, v[2] / r]
            })
            .collect();
        let wr: Vec<f32> = (0..n * 3).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let ws: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32]| -> f64 {
            let mut s = NerfScratch::default();
            f.forward(p, &pos, &dirs, n, &mut s);
            let a: f64 = s.rgb().iter().zip(&wr).map(|(x, w)| (*x * *w) as f64).sum();
            let b: f64 = s.sigma.iter().zip(&ws).map(|(x, w)| (*x * *w) as f64).sum();
            a + b
        };
        let mut s = NerfScratch::default();
        f.forward(&params, &pos, &dirs, n, &mut s);
        s.d_rgb = wr.clone();
        s.d_sigma = ws.clone();
        let mut grad = vec![0f32; f.n_params];
        f.backward(&params, &mut grad, &mut s);
        let part = |i: usize| {
            if i < f.density_offset {
                0
            } else if i < f.colour_offset {
                1
            } else {
                2
            }
        };
        let idx: Vec<usize> =
            (0..f.n_params).filter(|&i| if part(i) == 0 { grad[i] != 0.0 } else { i % 5 == 0 }).collect();
        let checked = crate::testutil::fd_check(loss, &params, &grad, &idx, 1e-3, 5e-3);
        for p in 0..3 {
            assert!(checked.iter().filter(|&&i| part(i) == p).count() > 10, "part {p}");
        }
    }

    #[test]
    fn chained_image_field_matches_finite_differences() {
        let f =
            ImageField::new(&small_grid(), &MlpConfig { n_neurons: 16, n_hidden_layers: 2, ..Default::default() }, 3);
        let mut params = f.init_params(4);
        let mut rng = Pcg32::new(9, 9);
        for p in &mut params[..f.mlp_offset] {
            *p = rng.uniform(-1.0, 1.0);
        }
        let n = 11;
        let pos: Vec<f32> = (0..n * 2).map(|_| rng.next_f32()).collect();
        let w: Vec<f32> = (0..n * 3).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32]| -> f64 {
            let mut s = ImageScratch::default();
            f.forward(p, &pos, n, &mut s);
            s.mlp.output().iter().zip(&w).map(|(x, w)| (*x * *w) as f64).sum()
        };
        let mut s = ImageScratch::default();
        f.forward(&params, &pos, n, &mut s);
        s.d_out = w.clone();
        let mut grad = vec![0f32; f.n_params];
        f.backward(&params, &mut grad, &mut s);
        let idx: Vec<usize> =
            (0..f.n_params).filter(|&i| (i < f.mlp_offset && grad[i] != 0.0) || i % 13 == 0).collect();
        let checked = crate::testutil::fd_check(loss, &params, &grad, &idx, 1e-3, 5e-3);
        assert!(checked.len() > 50);
    }

    #[test]
    fn standard_nerf_field_sizes() {
        let f = NerfField::new(&HashGridConfig::nerf(1.0));
        assert_eq!(f.density.layers.len(), 2);
        assert_eq!((f.density.n_in, f.density.n_out), (32, 16));
        assert_eq!((f.colour.n_in, f.colour.n_out), (31, 3));
        assert_eq!(f.colour.layers.len(), 3);
        assert_eq!(f.density.n_params, 32 * 64 + 64 * 16);
        assert_eq!(f.colour.n_params, 31 * 64 + 64 * 64 + 64 * 3);
    }
}

/// The NeRF network in use: instant-ngp's split density/colour networks, or
/// the seed's single network.
#[derive(Clone, Debug)]
pub enum NerfNetwork {
    /// instant-ngp's density and colour networks ([`NerfField`]).
    Split(NerfField),
    /// The seed's single network without view direction
    /// ([`SingleNerfField`](crate::field_single::SingleNerfField)).
    Single(crate::field_single::SingleNerfField),
}

impl NerfNetwork {
    /// Total parameters of the network, grid included.
    pub fn n_params(&self) -> usize {
        match self {
            Self::Split(f) => f.n_params,
            Self::Single(f) => f.n_params,
        }
    }

    /// Adam's parameter groups (the grid's first).
    pub fn groups(&self) -> Vec<ParamGroup> {
        match self {
            Self::Split(f) => f.groups(),
            Self::Single(f) => f.groups(),
        }
    }

    /// Initial parameters for `seed` (deterministic).
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        match self {
            Self::Split(f) => f.init_params(seed),
            Self::Single(f) => f.init_params(seed),
        }
    }

    /// Density and colour: `s.sigma`, `s.rgb()`.
    pub fn forward(&self, params: &[f32], pos: &[f32], dirs: &[f32], n: usize, s: &mut NerfScratch) {
        match self {
            Self::Split(f) => f.forward(params, pos, dirs, n, s),
            Self::Single(f) => f.forward(params, pos, n, s),
        }
    }

    /// As [`NerfNetwork::forward`], with the samples' encodings `enc` from
    /// a density pass of the same positions ([`NerfNetwork::density_encoding`]):
    /// the split networks skip the grid; the single network, whose density
    /// pass is its whole forward, encodes `pos` again.
    pub fn forward_encoded(
        &self,
        params: &[f32],
        pos: &[f32],
        enc: &[f32],
        dirs: &[f32],
        n: usize,
        s: &mut NerfScratch,
    ) {
        match self {
            Self::Split(f) => f.forward_encoded(params, enc, dirs, n, s),
            Self::Single(f) => f.forward(params, pos, n, s),
        }
    }

    /// The encodings of the last [`NerfNetwork::forward_density`]'s
    /// samples (`n x grid().n_output_dims()`), where the forward can reuse
    /// them ([`NerfNetwork::forward_encoded`]): the split networks'.
    pub fn density_encoding<'s>(&self, s: &'s NerfScratch) -> Option<&'s [f32]> {
        match self {
            Self::Split(_) => Some(&s.enc),
            Self::Single(_) => None,
        }
    }

    /// Density only where the network allows it: `s.sigma`.
    pub fn forward_density(&self, params: &[f32], pos: &[f32], n: usize, s: &mut NerfScratch) {
        match self {
            Self::Split(f) => f.forward_density(params, pos, n, s),
            Self::Single(f) => f.forward(params, pos, n, s),
        }
    }

    /// Backward of the last `forward` with `s.d_rgb` and `s.d_sigma` set.
    pub fn backward(&self, params: &[f32], grad: &mut [f32], s: &mut NerfScratch) {
        match self {
            Self::Split(f) => f.backward(params, grad, s),
            Self::Single(f) => f.backward(params, grad, s),
        }
    }

    /// The hash grid.
    pub fn grid(&self) -> &crate::grid::GridGeometry {
        match self {
            Self::Split(f) => &f.grid,
            Self::Single(f) => &f.grid,
        }
    }

    /// The networks' part of [`backward`](Self::backward) (the grid's
    /// gradient is not touched); returns dL/d encoding of the samples
    /// (`n x grid().n_output_dims()`), for the grid's backward by level
    /// ([`crate::field_block::fill_level`]).
    pub fn backward_networks<'s>(&self, params: &[f32], grad: &mut [f32], s: &'s mut NerfScratch) -> &'s [f32] {
        match self {
            Self::Split(f) => {
                f.backward_networks(params, grad, s);
                &s.d_enc
            }
            Self::Single(f) => {
                f.backward_networks(params, grad, s);
                &s.single.d_enc
            }
        }
    }
}
