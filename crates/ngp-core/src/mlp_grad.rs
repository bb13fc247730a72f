//! The weight gradient of a dense layer on AVX2 + FMA: `G += dz^T X` over
//! a chunk of samples, read in place.
//!
//! `matrixmultiply` packs both operands before its microkernel runs; for the
//! MLP backward's shapes (a chunk of 256 samples by widths of 3 to 64) the
//! packing cost a quarter of the product's time. This kernel reads the rows
//! of `X` and `dz` where they lie: a tile of [`ROWS`] outputs by 16 inputs
//! (8 accumulators) sums the chunk's samples in order, one broadcast of
//! `dz[s][o]` and one load of `X[s][i..i + 8]` per FMA pair, then adds the
//! tile into `G`. docs/BENCHMARKS.md has what it gained.

use std::arch::x86_64::*;

/// Outputs (rows of `G`) per tile.
const ROWS: usize = 4;
/// Inputs (columns of `G`) per tile: two 8-wide vectors.
const COLS: usize = 16;

/// The operands of one `G += dz^T X`.
struct Operands<'a> {
    n: usize,
    n_in: usize,
    n_out: usize,
    dz: &'a [f32],
    ldz: usize,
    x: &'a [f32],
    ldx: usize,
}

/// Lanes `0..rem.min(8)` set, as `maskload` wants them.
#[target_feature(enable = "avx2")]
fn lane_mask(rem: usize) -> __m256i {
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    _mm256_cmpgt_epi32(_mm256_set1_epi32(rem.min(8) as i32), lanes)
}

/// `g[o * n_in + i] += sum over s < n of dz[s * ldz + o] * x[s * ldx + i]`
/// for every o < n_out, i < n_in; the samples are summed in order, each
/// output by its own chain of FMAs.
///
/// # Panics
/// If a slice is shorter than the shapes say.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn weight_grad(
    n: usize,
    n_in: usize,
    n_out: usize,
    dz: &[f32],
    ldz: usize,
    x: &[f32],
    ldx: usize,
    g: &mut [f32],
) {
    if n == 0 || n_in == 0 || n_out == 0 {
        return;
    }
    assert!(ldz >= n_out && dz.len() >= (n - 1) * ldz + n_out);
    assert!(ldx >= n_in && x.len() >= (n - 1) * ldx + n_in);
    assert!(g.len() >= n_out * n_in);
    let op = Operands { n, n_in, n_out, dz, ldz, x, ldx };
    for i0 in (0..n_in).step_by(COLS) {
        let wide = n_in - i0 > 8;
        for o0 in (0..n_out).step_by(ROWS) {
            match (n_out - o0, wide) {
                (1, false) => op.tile::<1, 1>(o0, i0, g),
                (2, false) => op.tile::<2, 1>(o0, i0, g),
                (3, false) => op.tile::<3, 1>(o0, i0, g),
                (_, false) => op.tile::<ROWS, 1>(o0, i0, g),
                (1, true) => op.tile::<1, 2>(o0, i0, g),
                (2, true) => op.tile::<2, 2>(o0, i0, g),
                (3, true) => op.tile::<3, 2>(o0, i0, g),
                (_, true) => op.tile::<ROWS, 2>(o0, i0, g),
            }
        }
    }
}

impl Operands<'_> {
    /// Outputs `o0 .. o0 + R` by inputs `i0 .. i0 + 8 NV` (the last vector
    /// clipped to n_in).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn tile<const R: usize, const NV: usize>(&self, o0: usize, i0: usize, g: &mut [f32]) {
        let (n, n_in, ldz, ldx) = (self.n, self.n_in, self.ldz, self.ldx);
        // Vectors 0..NV-1 are full, the last has 1..=8 lanes.
        assert!(o0 + R <= self.n_out && i0 + 8 * (NV - 1) < n_in);
        let last = (n_in - i0 - 8 * (NV - 1)).min(8);
        let m = lane_mask(last);
        let mut acc = [[_mm256_setzero_ps(); NV]; R];
        let (zp, xp) = (self.dz.as_ptr(), self.x.as_ptr());
        for s in 0..n {
            let mut xv = [_mm256_setzero_ps(); NV];
            for (v, xv) in xv.iter_mut().enumerate() {
                // SAFETY: row s < n of x, columns i0 + 8 v .. + 8 <= n_in for
                // the full vectors; the last reads only its mask's lanes,
                // below n_in (masked-off lanes are not faulted on); all
                // within x (asserted in weight_grad).
                *xv = unsafe {
                    let p = xp.add(s * ldx + i0 + 8 * v);
                    if v + 1 < NV || last == 8 { _mm256_loadu_ps(p) } else { _mm256_maskload_ps(p, m) }
                };
            }
            for (r, acc) in acc.iter_mut().enumerate() {
                // SAFETY: s < n, o0 + r < n_out: within dz (asserted in
                // weight_grad).
                let b = _mm256_set1_ps(unsafe { *zp.add(s * ldz + o0 + r) });
                for v in 0..NV {
                    acc[v] = _mm256_fmadd_ps(b, xv[v], acc[v]);
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            for (v, a) in acc.iter().enumerate() {
                let c = i0 + 8 * v;
                let row = &mut g[(o0 + r) * n_in + c..(o0 + r) * n_in + c + (n_in - c).min(8)];
                if row.len() == 8 {
                    // SAFETY: row is 8 floats.
                    unsafe { _mm256_storeu_ps(row.as_mut_ptr(), _mm256_add_ps(_mm256_loadu_ps(row.as_ptr()), *a)) };
                } else {
                    let mut lanes = [0f32; 8];
                    // SAFETY: lanes is 8 floats.
                    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
                    for (g, l) in row.iter_mut().zip(lanes) {
                        *g += l;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    /// Against the sums in f64, for shapes around the tiles, strided rows
    /// and a gradient that already holds values.
    #[test]
    fn weight_grad_is_dz_transpose_x() {
        if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
            eprintln!("weight_grad_is_dz_transpose_x: no AVX2 + FMA on this CPU");
            return;
        }
        let mut rng = Pcg32::new(4, 4);
        for n_in in [1, 3, 7, 8, 9, 15, 16, 17, 31, 32, 64] {
            for n_out in [1, 2, 3, 4, 5, 16, 64] {
                for n in [0, 1, 6, 256] {
                    let (ldz, ldx) = (n_out + n % 3, n_in + n % 5);
                    let dz: Vec<f32> = (0..n * ldz).map(|_| rng.uniform(-1.0, 1.0)).collect();
                    let x: Vec<f32> = (0..n * ldx).map(|_| rng.uniform(-1.0, 1.0)).collect();
                    let g0: Vec<f32> = (0..n_out * n_in + 3).map(|_| rng.uniform(-1.0, 1.0)).collect();
                    let mut g = g0.clone();
                    // SAFETY: AVX2 and FMA are present (checked above).
                    unsafe { weight_grad(n, n_in, n_out, &dz, ldz, &x, ldx, &mut g) };
                    for o in 0..n_out {
                        for i in 0..n_in {
                            let want: f64 = g0[o * n_in + i] as f64
                                + (0..n).map(|s| dz[s * ldz + o] as f64 * x[s * ldx + i] as f64).sum::<f64>();
                            let got = g[o * n_in + i] as f64;
                            assert!((got - want).abs() <= 1e-5 * (1.0 + want.abs()), "{n_out}x{n_in} n={n} [{o}][{i}]");
                        }
                    }
                    assert_eq!(g[n_out * n_in..], g0[n_out * n_in..], "past the gradient");
                }
            }
        }
    }
}
