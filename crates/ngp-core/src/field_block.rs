//! Level-major blocks and the grid's backward by level: training and
//! inference of many samples whose loss is per sample (images, the field
//! benchmark).
//!
//! Forward: the grid encodes a block of [`BLOCK`] samples one level at a
//! time while the MLPs run [`CHUNK`] rows at a time. Chunk by chunk, every
//! level of a chunk is gathered before the next chunk, so all of a field's
//! tables are in use at once: 40 MiB for the standard 16 x 2 field's hashed
//! levels, more than a desktop CPU's L3, and every fine-level corner is a
//! DRAM access. Level by level over a block, one level's table (4 MiB at 16
//! x 2, T = 2^19) is in use at a time and stays in the cache while the
//! block's samples read it; the MLPs' small activations still stay in L1/L2
//! because they run on chunks.
//!
//! Backward: [`ImageField::train_mlps`] and [`NerfField::train_mlps`] leave
//! every sample's dL/d encoding in the worker's scratch and add only the
//! MLPs' gradients; the grid's backward then runs one level per task over
//! every worker's samples ([`fill_level`] inside
//! [`Adam::step_filling`], through [`step_by_level`]), and Adam
//! updates the level while its gradient is in the cache. Against a
//! gradient buffer per worker summed by Adam, that is one hash-table
//! gradient instead of one per worker streamed through DRAM and summed, no
//! corners kept from the forward (the backward recomputes them), and a
//! grid gradient that adds every sample in sample order whatever the
//! thread count. docs/BENCHMARKS.md has the measured gains.

use crate::adam::{Adam, ParamGroup};
use crate::config::AdamConfig;
use crate::field::{ImageField, ImageScratch, NerfField, NerfScratch};
use crate::grid::{GridGeometry, GridScratch};
use crate::parallel::CHUNK;

/// Samples per level-major block: a multiple of [`CHUNK`], so a block's
/// chunks start where chunk-by-chunk work would start them.
pub const BLOCK: usize = 128 * CHUNK;
const _: () = assert!(BLOCK.is_multiple_of(CHUNK));

/// The chunks of `n` samples: (first sample, samples).
pub(crate) fn chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).step_by(CHUNK).map(move |a| (a, CHUNK.min(n - a)))
}

/// The blocks of `n` samples: (first sample, samples).
fn blocks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).step_by(BLOCK).map(move |a| (a, BLOCK.min(n - a)))
}

/// The backward of `grid`'s level `l` over the samples of `parts`, in
/// order: each part is (positions, dL/d encoding) of consecutive samples,
/// as a worker left them. Accumulates into `g`, the level's gradient.
pub fn fill_level(grid: &GridGeometry, parts: &[(&[f32], &[f32])], l: usize, g: &mut [f32]) {
    let (dims, ne) = (grid.dims, grid.n_output_dims());
    let mut s = GridScratch::default();
    for (pos, d_enc) in parts {
        let n = pos.len() / dims;
        assert_eq!(d_enc.len(), n * ne, "positions and gradients of one part");
        grid.backward_level(l, pos, n, d_enc, ne, g, &mut s);
    }
}

/// Every level's backward ([`fill_level`]) over `parts` into `grad`, the
/// field's whole gradient (the grid's parameters first), without an Adam
/// step: the gradient a chunk-by-chunk backward would leave.
pub(crate) fn fill_levels(grid: &GridGeometry, parts: &[(&[f32], &[f32])], grad: &mut [f32]) {
    for (l, r) in grid.level_ranges(0).into_iter().enumerate() {
        fill_level(grid, parts, l, &mut grad[r]);
    }
}

/// Adam's step with the grid's backward by level: each level of `grid`
/// (whose parameters come first in the field's) filled from `parts`
/// ([`fill_level`]) and updated inside [`Adam::step_filling`]; the rest of
/// the parameters from the workers' `grads`, as [`Adam::step`] does.
pub fn step_by_level(
    adam: &mut Adam,
    cfg: &AdamConfig,
    groups: &[ParamGroup],
    params: &mut [f32],
    grads: &mut [&mut [f32]],
    grid: &GridGeometry,
    parts: &[(&[f32], &[f32])],
) {
    let levels = grid.level_ranges(0);
    adam.step_filling(cfg, groups, params, grads, &levels, |l, g| fill_level(grid, parts, l, g));
}

impl ImageField {
    /// The forward and the MLP's backward of `n` samples at `pos` (see the
    /// module docs); `loss(a, out, d_out)` is given the outputs of samples
    /// `a..a + m` (`m x n_out`) and fills their dL/doutput. The MLP's
    /// gradient adds into `grad` (the field's whole gradient; the grid's
    /// part is not touched); dL/d encoding of the `n` samples is left in
    /// `s.d_enc` for [`fill_level`].
    pub fn train_mlps(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        grad: &mut [f32],
        s: &mut ImageScratch,
        mut loss: impl FnMut(usize, &[f32], &mut [f32]),
    ) {
        let (ne, no, dims) = (self.grid.n_output_dims(), self.mlp.n_out, self.grid.dims);
        s.grid.no_grad = true;
        s.d_enc.resize(n * ne, 0.0);
        let g_mlp = &mut grad[self.mlp_offset..];
        let w = &params[self.mlp_offset..];
        for (b, nb) in blocks(n) {
            s.enc.resize(nb * ne, 0.0);
            self.grid.forward(&params[..self.mlp_offset], &pos[b * dims..], nb, &mut s.enc, ne, &mut s.grid);
            for (a, m) in chunks(nb) {
                let enc = &s.enc[a * ne..(a + m) * ne];
                self.mlp.forward(w, enc, ne, m, &mut s.mlp);
                s.d_out.resize(m * no, 0.0);
                loss(b + a, s.mlp.output(), &mut s.d_out);
                let d_enc = &mut s.d_enc[(b + a) * ne..(b + a + m) * ne];
                self.mlp.backward(w, enc, ne, &s.d_out, g_mlp, Some(d_enc), &mut s.mlp);
            }
        }
    }
}

impl NerfField {
    /// The forward and the networks' backward of `n` samples (positions and
    /// unit directions; see the module docs); `loss(a, s)` is given the
    /// samples `a..a + m` as `s.rgb()` and `s.sigma` and sets `s.d_rgb` and
    /// `s.d_sigma` for them. The networks' gradients add into `grad` (the
    /// field's whole gradient; the grid's part is not touched); dL/d
    /// encoding of the `n` samples is left in `s.d_enc` for [`fill_level`].
    pub fn train_mlps(
        &self,
        params: &[f32],
        pos: &[f32],
        dirs: &[f32],
        n: usize,
        grad: &mut [f32],
        s: &mut NerfScratch,
        mut loss: impl FnMut(usize, &mut NerfScratch),
    ) {
        let ne = self.grid.n_output_dims();
        let (mut enc, mut d_enc) = (std::mem::take(&mut s.enc), std::mem::take(&mut s.d_enc));
        s.grid.no_grad = true;
        d_enc.resize(n * ne, 0.0);
        let g_mlps = &mut grad[self.density_offset..];
        for (b, nb) in blocks(n) {
            enc.resize(nb * ne, 0.0);
            self.grid.forward(&params[..self.density_offset], &pos[b * 3..], nb, &mut enc, ne, &mut s.grid);
            for (a, m) in chunks(nb) {
                let e = &enc[a * ne..(a + m) * ne];
                self.forward_mlps(params, e, &dirs[(b + a) * 3..(b + a + m) * 3], m, s);
                loss(b + a, s);
                self.backward_mlps(params, e, g_mlps, &mut d_enc[(b + a) * ne..(b + a + m) * ne], s);
            }
        }
        (s.enc, s.d_enc) = (enc, d_enc);
    }

    /// The forward of `n` samples in level-major form (see the module
    /// docs); `out(a, s)` is given the samples `a..a + m` as `s.rgb()` and
    /// `s.sigma`, the results [`NerfField::forward`] gives.
    pub fn infer_block(
        &self,
        params: &[f32],
        pos: &[f32],
        dirs: &[f32],
        n: usize,
        s: &mut NerfScratch,
        mut out: impl FnMut(usize, &NerfScratch),
    ) {
        let ne = self.grid.n_output_dims();
        let mut enc = std::mem::take(&mut s.enc);
        enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.density_offset], pos, n, &mut enc, ne, &mut s.grid);
        for (a, m) in chunks(n) {
            self.forward_mlps(params, &enc[a * ne..(a + m) * ne], &dirs[a * 3..(a + m) * 3], m, s);
            out(a, s);
        }
        s.enc = enc;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MlpConfig;
    use crate::rng::Pcg32;
    use crate::testutil::small_grid;

    fn random(n: usize, rng: &mut Pcg32) -> Vec<f32> {
        (0..n).map(|_| rng.next_f32()).collect()
    }

    /// A sample's loss gradient, made up from its outputs and its index.
    fn fake_grad(i: usize, x: f32) -> f32 {
        (x - 0.3) * (1.0 + (i % 7) as f32 * 0.1)
    }

    /// Each level's gradient filled from `parts`, as Adam's fill does it.
    #[test]
    fn image_mlps_then_levels_give_the_chunks_gradients_bit_for_bit() {
        let f = ImageField::new(&small_grid(), &MlpConfig::default(), 3);
        let p = f.init_params(5);
        // Two parts (two workers' ranges), the first over two blocks.
        let (k, n) = (BLOCK + 2 * CHUNK, BLOCK + 5 * CHUNK + 77);
        let pos = random(n * 2, &mut Pcg32::new(1, 1));
        let mut by_chunk = vec![0f32; f.n_params];
        let mut s = ImageScratch::default();
        for (a, m) in chunks(n) {
            f.forward(&p, &pos[a * 2..(a + m) * 2], m, &mut s);
            s.d_out = s.mlp.output().iter().enumerate().map(|(k, &x)| fake_grad(a + k / 3, x)).collect();
            f.backward(&p, &mut by_chunk, &mut s);
        }
        let mut split = vec![0f32; f.n_params];
        let mut scratch = [ImageScratch::default(), ImageScratch::default()];
        for (sc, (s0, m)) in scratch.iter_mut().zip([(0, k), (k, n - k)]) {
            f.train_mlps(&p, &pos[s0 * 2..(s0 + m) * 2], m, &mut split, sc, |a, out, d| {
                for (j, (d, &x)) in d.iter_mut().zip(out).enumerate() {
                    *d = fake_grad(s0 + a + j / 3, x);
                }
            });
        }
        assert!(split[..f.mlp_offset].iter().all(|&g| g == 0.0), "train_mlps left the grid alone");
        let parts = [(&pos[..k * 2], &scratch[0].d_enc[..]), (&pos[k * 2..], &scratch[1].d_enc[..])];
        fill_levels(&f.grid, &parts, &mut split);
        assert!(split.iter().any(|&g| g != 0.0));
        assert_eq!(split, by_chunk);
    }

    #[test]
    fn nerf_mlps_then_levels_give_the_chunks_outputs_and_gradients_bit_for_bit() {
        let f = NerfField::new(&small_grid());
        let p = f.init_params(6);
        let n = BLOCK + 2 * CHUNK + 31;
        let mut rng = Pcg32::new(2, 2);
        let pos = random(n * 3, &mut rng);
        let dirs: Vec<f32> =
            (0..n).flat_map(|i| [0.6, 0.0, 0.8].map(|c: f32| c * (1.0 - (i % 2) as f32 * 2.0))).collect();
        let set_grads = |a: usize, s: &mut NerfScratch| {
            s.d_rgb = s.rgb().iter().enumerate().map(|(k, &x)| fake_grad(a + k / 3, x)).collect();
            s.d_sigma = s.sigma.iter().enumerate().map(|(k, &x)| fake_grad(a + k, x) * 1e-2).collect();
        };
        let (mut by_chunk, mut out_chunk) = (vec![0f32; f.n_params], Vec::new());
        let mut s = NerfScratch::default();
        for (a, m) in chunks(n) {
            f.forward(&p, &pos[a * 3..(a + m) * 3], &dirs[a * 3..(a + m) * 3], m, &mut s);
            out_chunk.extend(s.rgb().iter().chain(&s.sigma).copied());
            set_grads(a, &mut s);
            f.backward(&p, &mut by_chunk, &mut s);
        }
        let mut split = vec![0f32; f.n_params];
        let mut s = NerfScratch::default();
        f.train_mlps(&p, &pos, &dirs, n, &mut split, &mut s, set_grads);
        assert!(split[..f.density_offset].iter().all(|&g| g == 0.0), "train_mlps left the grid alone");
        fill_levels(&f.grid, &[(&pos[..], &s.d_enc[..])], &mut split);
        assert!(split.iter().any(|&g| g != 0.0));
        assert_eq!(split, by_chunk);
        let mut out_block = Vec::new();
        f.infer_block(&p, &pos, &dirs, n, &mut NerfScratch::no_grad(), |_, s| {
            out_block.extend(s.rgb().iter().chain(&s.sigma).copied())
        });
        assert_eq!(out_block, out_chunk);
    }

    /// The NeRF trainer's split: the networks' backward of a forward that
    /// kept no corners, then the levels over the samples in two parts, is
    /// the whole backward, bit for bit, for both networks.
    #[test]
    fn nerf_networks_then_levels_give_the_backwards_gradient_bit_for_bit() {
        use crate::field::NerfNetwork;
        use crate::field_single::SingleNerfField;
        let nets = [
            NerfNetwork::Split(NerfField::new(&small_grid())),
            NerfNetwork::Single(SingleNerfField::new(&small_grid())),
        ];
        for net in nets {
            let p = net.init_params(7);
            let n = 3 * CHUNK + 5;
            let mut rng = Pcg32::new(4, 4);
            let pos = random(n * 3, &mut rng);
            let dirs: Vec<f32> = (0..n).flat_map(|_| [0.0, 0.6, -0.8]).collect();
            let set_grads = |s: &mut NerfScratch| {
                s.d_rgb = s.rgb().iter().enumerate().map(|(k, &x)| fake_grad(k / 3, x)).collect();
                s.d_sigma = s.sigma.iter().enumerate().map(|(k, &x)| fake_grad(k, x) * 1e-2).collect();
            };
            let mut whole = vec![0f32; net.n_params()];
            let mut s = NerfScratch::default();
            net.forward(&p, &pos, &dirs, n, &mut s);
            set_grads(&mut s);
            net.backward(&p, &mut whole, &mut s);
            let mut split = vec![0f32; net.n_params()];
            let mut s = NerfScratch::no_grad();
            net.forward(&p, &pos, &dirs, n, &mut s);
            set_grads(&mut s);
            let d_enc = net.backward_networks(&p, &mut split, &mut s).to_vec();
            let ne = net.grid().n_output_dims();
            let k = 2 * CHUNK + 1;
            let parts = [(&pos[..k * 3], &d_enc[..k * ne]), (&pos[k * 3..], &d_enc[k * ne..])];
            fill_levels(net.grid(), &parts, &mut split);
            assert!(split[..net.grid().n_params].iter().any(|&g| g != 0.0));
            assert_eq!(split, whole);
        }
    }
}
