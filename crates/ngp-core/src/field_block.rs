//! Level-major blocks: training and inference of many samples whose loss
//! is per sample (images, the field benchmark), with the grid encoding a
//! whole block of [`BLOCK`] samples one level at a time while the MLPs run
//! [`CHUNK`] rows at a time.
//!
//! Chunk by chunk, every level of a chunk is gathered before the next
//! chunk, so all of a field's tables are in use at once: 40 MiB for the
//! standard 16 x 2 field's hashed levels, more than a desktop CPU's L3, and
//! every fine-level corner is a DRAM access. Level by level over a block,
//! one level's table (4 MiB at 16 x 2, T = 2^19) is in use at a time and
//! stays in the cache while the block's samples read it; the MLPs' small
//! activations still stay in L1/L2 because they run on chunks. The same
//! sums happen in the same order as chunk by chunk (an entry's gradient
//! gathers its samples in sample order either way), so the results are the
//! same bit for bit. docs/BENCHMARKS.md has the measured gain.

use crate::field::{ImageField, ImageScratch, NerfField, NerfScratch};
use crate::parallel::CHUNK;

/// Samples per level-major block: a multiple of [`CHUNK`], so a block's
/// chunks start where chunk-by-chunk work would start them.
pub const BLOCK: usize = 128 * CHUNK;
const _: () = assert!(BLOCK.is_multiple_of(CHUNK));

/// The chunks of `n` samples: (first sample, samples).
pub(crate) fn chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).step_by(CHUNK).map(move |a| (a, CHUNK.min(n - a)))
}

impl ImageField {
    /// Forward and backward of `n` samples at `pos` in level-major form
    /// (see the module docs); `loss(a, out, d_out)` is given the outputs of
    /// samples `a..a + m` (`m x n_out`) and fills their dL/doutput. The
    /// gradients add into `grad`, as [`ImageField::forward`] then
    /// [`ImageField::backward`] on each chunk would add them.
    pub fn train_block(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        grad: &mut [f32],
        s: &mut ImageScratch,
        mut loss: impl FnMut(usize, &[f32], &mut [f32]),
    ) {
        let (ne, no) = (self.grid.n_output_dims(), self.mlp.n_out);
        s.enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.mlp_offset], pos, n, &mut s.enc, ne, &mut s.grid);
        s.d_enc.resize(n * ne, 0.0);
        let (g_grid, g_mlp) = grad.split_at_mut(self.mlp_offset);
        let w = &params[self.mlp_offset..];
        for (a, m) in chunks(n) {
            let enc = &s.enc[a * ne..(a + m) * ne];
            self.mlp.forward(w, enc, ne, m, &mut s.mlp);
            s.d_out.resize(m * no, 0.0);
            loss(a, s.mlp.output(), &mut s.d_out);
            self.mlp.backward(w, enc, ne, &s.d_out, g_mlp, Some(&mut s.d_enc[a * ne..(a + m) * ne]), &mut s.mlp);
        }
        self.grid.backward(&s.d_enc, ne, g_grid, &s.grid);
    }
}

impl NerfField {
    /// Forward and backward of `n` samples (positions and unit directions)
    /// in level-major form (see the module docs); `loss(a, s)` is given the
    /// samples `a..a + m` as `s.rgb()` and `s.sigma` and sets `s.d_rgb` and
    /// `s.d_sigma` for them. The gradients add into `grad`, as
    /// [`NerfField::forward`] then [`NerfField::backward`] on each chunk
    /// would add them.
    pub fn train_block(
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
        enc.resize(n * ne, 0.0);
        self.grid.forward(&params[..self.density_offset], pos, n, &mut enc, ne, &mut s.grid);
        d_enc.resize(n * ne, 0.0);
        let (g_grid, g_mlps) = grad.split_at_mut(self.density_offset);
        for (a, m) in chunks(n) {
            let e = &enc[a * ne..(a + m) * ne];
            self.forward_mlps(params, e, &dirs[a * 3..(a + m) * 3], m, s);
            loss(a, s);
            self.backward_mlps(params, e, g_mlps, &mut d_enc[a * ne..(a + m) * ne], s);
        }
        self.grid.backward(&d_enc, ne, g_grid, &s.grid);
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

    #[test]
    fn image_blocks_give_the_chunks_gradients_bit_for_bit() {
        let f = ImageField::new(&small_grid(), &MlpConfig::default(), 3);
        let p = f.init_params(5);
        let n = 3 * CHUNK + 77;
        let pos = random(n * 2, &mut Pcg32::new(1, 1));
        let mut by_chunk = vec![0f32; f.n_params];
        let mut s = ImageScratch::default();
        for (a, m) in chunks(n) {
            f.forward(&p, &pos[a * 2..(a + m) * 2], m, &mut s);
            s.d_out = s.mlp.output().iter().enumerate().map(|(k, &x)| fake_grad(a + k / 3, x)).collect();
            f.backward(&p, &mut by_chunk, &mut s);
        }
        let mut by_block = vec![0f32; f.n_params];
        f.train_block(&p, &pos, n, &mut by_block, &mut ImageScratch::default(), |a, out, d| {
            for (k, (d, &x)) in d.iter_mut().zip(out).enumerate() {
                *d = fake_grad(a + k / 3, x);
            }
        });
        assert!(by_block.iter().any(|&g| g != 0.0));
        assert_eq!(by_block, by_chunk);
    }

    #[test]
    fn nerf_blocks_give_the_chunks_outputs_and_gradients_bit_for_bit() {
        let f = NerfField::new(&small_grid());
        let p = f.init_params(6);
        let n = 2 * CHUNK + 31;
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
        let mut by_block = vec![0f32; f.n_params];
        f.train_block(&p, &pos, &dirs, n, &mut by_block, &mut NerfScratch::default(), set_grads);
        assert!(by_block.iter().any(|&g| g != 0.0));
        assert_eq!(by_block, by_chunk);
        let mut out_block = Vec::new();
        f.infer_block(&p, &pos, &dirs, n, &mut NerfScratch::no_grad(), |_, s| {
            out_block.extend(s.rgb().iter().chain(&s.sigma).copied())
        });
        assert_eq!(out_block, out_chunk);
    }
}
