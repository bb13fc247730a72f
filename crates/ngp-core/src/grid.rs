//! Multiresolution hash encoding (Müller et al. 2022): level geometry,
//! indexing, forward and backward. Written once; the GPU kernels take their
//! level table from [`GridGeometry`] so both backends index identically.
//!
//! Geometry of level `l` (tiny-cuda-nn's convention):
//! `scale_l = N_min * b^l - 1`, `resolution_l = ceil(scale_l) + 1`, a point
//! `x in [0, 1]^d` maps to `x * scale_l + 0.5`, whose floor is the cell and
//! whose fraction the d-linear weights. A level whose dense grid
//! `resolution_l^d` fits in T is indexed densely (row-major, x fastest;
//! coordinates clamped to the grid) and holds `resolution_l^d` entries
//! rounded up to a multiple of 8; finer levels hash the integer corner with
//! `XOR_i (c_i * PRIME_i) mod T` and hold T entries.
//!
//! Parameters of the grid are one flat `f32` vector: level after level,
//! entry after entry, `F` features per entry
//! (`params[level.offset + index * F + f]`).

use crate::config::HashGridConfig;

/// The primes of the spatial hash (seed 001 and tiny-cuda-nn); the first is 1
/// so that neighbours along x stay in the same cache line.
pub const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

/// One level of the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridLevel {
    /// `N_min * b^l - 1`.
    pub scale: f32,
    /// Vertices per axis of the (virtual) dense grid.
    pub resolution: u32,
    /// Table entries held by this level.
    pub entries: u32,
    /// Offset of this level's first parameter within the grid parameters.
    pub offset: usize,
    /// Whether the level is hashed (else dense).
    pub hashed: bool,
}

/// The geometry of a `D`-dimensional grid: what every backend indexes by.
#[derive(Clone, Debug, PartialEq)]
pub struct GridGeometry {
    /// Dimensions of the input (2 or 3).
    pub dims: usize,
    /// F: features per entry (and per level of the output).
    pub features: usize,
    /// The levels, coarsest first.
    pub levels: Vec<GridLevel>,
    /// Total number of parameters (`sum entries * F`).
    pub n_params: usize,
}

impl GridGeometry {
    /// Parameters of a grid of `cfg` in `dims` dimensions, without building
    /// it (u64: a dense grid can exceed any allocation).
    pub fn count_params(cfg: &HashGridConfig, dims: usize) -> u64 {
        let t = 1u64 << cfg.log2_hashmap_size;
        (0..cfg.n_levels)
            .map(|l| {
                let scale = (l as f32 * cfg.per_level_scale.log2()).exp2() * cfg.base_resolution as f32 - 1.0;
                let dense = (scale.ceil() as u64 + 1).pow(dims as u32);
                let entries = if cfg.hashed && dense > t { t } else { dense.div_ceil(8) * 8 };
                entries * cfg.n_features_per_level as u64
            })
            .sum()
    }

    /// The geometry of `cfg` in `dims` (2 or 3) dimensions. Panics on other
    /// dimensions and on grids of 2^31 parameters or more (which
    /// [`HashGridConfig::check_size`] refuses first).
    pub fn new(cfg: &HashGridConfig, dims: usize) -> Self {
        assert!(dims == 2 || dims == 3, "hash grids are 2D or 3D");
        assert!(Self::count_params(cfg, dims) < 1 << 31, "grid size is checked by HashGridConfig::check_size");
        let t = 1u64 << cfg.log2_hashmap_size;
        let features = cfg.n_features_per_level as usize;
        let mut offset = 0usize;
        let levels = (0..cfg.n_levels)
            .map(|l| {
                let scale = (l as f32 * cfg.per_level_scale.log2()).exp2() * cfg.base_resolution as f32 - 1.0;
                let resolution = scale.ceil() as u32 + 1;
                let dense = (resolution as u64).pow(dims as u32);
                let hashed = cfg.hashed && dense > t;
                let entries = if hashed { t } else { dense.div_ceil(8) * 8 };
                let lvl = GridLevel { scale, resolution, entries: entries as u32, offset, hashed };
                offset += entries as usize * features;
                lvl
            })
            .collect();
        Self { dims, features, levels, n_params: offset }
    }

    /// Width of the encoding, `levels * features`.
    pub fn n_output_dims(&self) -> usize {
        self.levels.len() * self.features
    }

    /// The table index of integer corner `c` at `level`.
    #[inline(always)]
    pub fn index<const D: usize>(level: &GridLevel, c: [u32; D]) -> u32 {
        if level.hashed {
            let mut h = 0u32;
            for d in 0..D {
                h ^= c[d].wrapping_mul(PRIMES[d]);
            }
            h & (level.entries - 1)
        } else {
            let r = level.resolution;
            let mut idx = 0u32;
            let mut stride = 1u32;
            for d in 0..D {
                idx += c[d].min(r - 1) * stride;
                stride *= r;
            }
            idx
        }
    }

    /// Initial parameters: U(-1e-4, 1e-4) (instant-ngp).
    pub fn init_params(&self, out: &mut [f32], rng: &mut crate::rng::Pcg32) {
        for p in out.iter_mut() {
            *p = rng.uniform(-1e-4, 1e-4);
        }
    }

    /// Bytes of the grid parameters (f32).
    pub fn param_bytes(&self) -> usize {
        self.n_params * 4
    }
}

/// Per-chunk scratch of the encoding: the corner indices and weights of the
/// last forward pass, kept for the backward pass.
#[derive(Default, Clone)]
pub struct GridScratch {
    idx: Vec<u32>,
    w: Vec<f32>,
    n: usize,
    base: Vec<u32>,
    frac: Vec<f32>,
    pos_t: Vec<f32>,
    /// Inference only: keep one level's corners at a time (cache-friendly),
    /// nothing for a backward pass.
    pub no_grad: bool,
}

impl GridScratch {
    /// Scratch for inference only: the `no_grad` flag set, nothing kept for
    /// a backward pass.
    pub fn no_grad() -> Self {
        Self { no_grad: true, ..Self::default() }
    }
}

/// The gather of a level with F = 2, four points at a time: one 64-bit
/// gather per corner fetches the feature pairs of four points. Returns how
/// many points it did (a multiple of 4); the caller does the rest.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gather2_avx2<const NC: usize>(
    table: &[f32],
    idx: &[u32],
    w: &[f32],
    n: usize,
    out: &mut [f32],
    ld: usize,
    col: usize,
) -> usize {
    use std::arch::x86_64::*;
    assert!(idx.len() >= NC * n && w.len() >= NC * n);
    assert!(n == 0 || out.len() >= (n - 1) * ld + col + 2);
    let tp = table.as_ptr() as *const f64;
    let mut i = 0;
    while i + 4 <= n {
        // SAFETY: loads at c * n + i .. + 4 <= NC * n (asserted); gathers
        // read pairs at indices < table.len() / 2 (the caller's promise);
        // stores hit out[(i + k) * ld + col .. + 2], in bounds (asserted).
        unsafe {
            let mut acc = _mm256_setzero_ps();
            for c in 0..NC {
                let vi = _mm_loadu_si128(idx.as_ptr().add(c * n + i) as *const __m128i);
                let g = _mm256_castpd_ps(_mm256_i32gather_pd::<8>(tp, vi));
                let wv = _mm_loadu_ps(w.as_ptr().add(c * n + i));
                let wd = _mm256_set_m128(_mm_unpackhi_ps(wv, wv), _mm_unpacklo_ps(wv, wv));
                acc = _mm256_fmadd_ps(g, wd, acc);
            }
            let lo = _mm_castps_si128(_mm256_castps256_ps128(acc));
            let hi = _mm_castps_si128(_mm256_extractf128_ps::<1>(acc));
            let o = out.as_mut_ptr().add(i * ld + col);
            _mm_storel_epi64(o as *mut __m128i, lo);
            _mm_storel_epi64(o.add(ld) as *mut __m128i, _mm_unpackhi_epi64(lo, lo));
            _mm_storel_epi64(o.add(2 * ld) as *mut __m128i, hi);
            _mm_storel_epi64(o.add(3 * ld) as *mut __m128i, _mm_unpackhi_epi64(hi, hi));
        }
        i += 4;
    }
    i
}

/// floor() without a libm call (baseline x86-64 has no SSE4.1 `roundps`).
#[inline(always)]
fn floor_i32(p: f32) -> i32 {
    let t = p as i32;
    t - ((t as f32) > p) as i32
}

#[inline(always)]
fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching is a hint; it never faults, whatever the address.
    unsafe {
        core::arch::x86_64::_mm_prefetch(p as *const i8, core::arch::x86_64::_MM_HINT_T2);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

impl GridGeometry {
    /// Encodes `n` points (`pos`, `D` floats each, in [0, 1]) into
    /// `out[i * ld + l * F + f]`. Keeps what the backward pass needs in
    /// `scratch`.
    pub fn forward(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        scratch: &mut GridScratch,
    ) {
        assert!(params.len() >= self.n_params);
        assert!(pos.len() >= n * self.dims);
        assert!(n == 0 || out.len() >= (n - 1) * ld + self.n_output_dims());
        match (self.dims, self.features) {
            (2, 1) => self.fwd::<2, 4, 1>(params, pos, n, out, ld, scratch),
            (2, 2) => self.fwd::<2, 4, 2>(params, pos, n, out, ld, scratch),
            (2, 4) => self.fwd::<2, 4, 4>(params, pos, n, out, ld, scratch),
            (2, 8) => self.fwd::<2, 4, 8>(params, pos, n, out, ld, scratch),
            (3, 1) => self.fwd::<3, 8, 1>(params, pos, n, out, ld, scratch),
            (3, 2) => self.fwd::<3, 8, 2>(params, pos, n, out, ld, scratch),
            (3, 4) => self.fwd::<3, 8, 4>(params, pos, n, out, ld, scratch),
            (3, 8) => self.fwd::<3, 8, 8>(params, pos, n, out, ld, scratch),
            _ => unreachable!("validated configuration"),
        }
    }

    /// Accumulates `d_out` (laid out as `forward`'s output) into the grid's
    /// parameter gradient `grad` for the points of the last `forward`.
    pub fn backward(&self, d_out: &[f32], ld: usize, grad: &mut [f32], scratch: &GridScratch) {
        assert!(grad.len() >= self.n_params);
        assert!(!scratch.no_grad, "backward after a no-grad forward");
        let n = scratch.n;
        assert!(n == 0 || d_out.len() >= (n - 1) * ld + self.n_output_dims());
        match (self.dims, self.features) {
            (2, 1) => self.bwd::<4, 1>(d_out, ld, grad, scratch),
            (2, 2) => self.bwd::<4, 2>(d_out, ld, grad, scratch),
            (2, 4) => self.bwd::<4, 4>(d_out, ld, grad, scratch),
            (2, 8) => self.bwd::<4, 8>(d_out, ld, grad, scratch),
            (3, 1) => self.bwd::<8, 1>(d_out, ld, grad, scratch),
            (3, 2) => self.bwd::<8, 2>(d_out, ld, grad, scratch),
            (3, 4) => self.bwd::<8, 4>(d_out, ld, grad, scratch),
            (3, 8) => self.bwd::<8, 8>(d_out, ld, grad, scratch),
            _ => unreachable!("validated configuration"),
        }
    }

    fn fwd<const D: usize, const NC: usize, const F: usize>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if !crate::simd_disabled() && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            unsafe { self.fwd_avx2::<D, NC, F>(params, pos, n, out, ld, s) };
            return;
        }
        self.fwd_impl::<D, NC, F, false>(params, pos, n, out, ld, s)
    }

    /// The same code compiled for AVX2 + FMA (chosen at run time).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fwd_avx2<const D: usize, const NC: usize, const F: usize>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        self.fwd_impl::<D, NC, F, true>(params, pos, n, out, ld, s)
    }

    /// Per level: cells and fractions of all points (structure of arrays),
    /// then each corner's index and weight over all points (vectorisable
    /// loops), then prefetches of every entry so that many cache misses are
    /// in flight at once, then the gather (AVX2 for F = 2). Measured on a
    /// 2-core Xeon: a pipeline that prefetches level l + 1 while gathering
    /// level l is no faster (tried twice), and prefetching with the T2 hint
    /// beats T0.
    #[inline(always)]
    fn fwd_impl<const D: usize, const NC: usize, const F: usize, const AVX2: bool>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        let slots = if s.no_grad { 1 } else { self.levels.len() };
        s.n = n;
        s.idx.resize(slots * n * NC, 0);
        s.w.resize(slots * n * NC, 0.0);
        s.base.resize(D * n, 0);
        s.frac.resize(D * n, 0.0);
        // Positions as structure of arrays, so the per-level loops vectorise.
        s.pos_t.resize(D * n, 0.0);
        for i in 0..n {
            for d in 0..D {
                s.pos_t[d * n + i] = pos[i * D + d];
            }
        }
        for (l, level) in self.levels.iter().enumerate() {
            let table = &params[level.offset..level.offset + level.entries as usize * F];
            let slot = l % slots;
            let idx = &mut s.idx[slot * n * NC..(slot + 1) * n * NC];
            let w = &mut s.w[slot * n * NC..(slot + 1) * n * NC];
            for d in 0..D {
                let (b, f) = (&mut s.base[d * n..(d + 1) * n], &mut s.frac[d * n..(d + 1) * n]);
                let pd = &s.pos_t[d * n..(d + 1) * n];
                for i in 0..n {
                    let p = pd[i] * level.scale + 0.5;
                    let fl = floor_i32(p);
                    f[i] = p - fl as f32;
                    b[i] = fl.max(0) as u32;
                }
            }
            let (base, frac) = (&s.base[..], &s.frac[..]);
            for c in 0..NC {
                let (ic, wc) = (&mut idx[c * n..(c + 1) * n], &mut w[c * n..(c + 1) * n]);
                let r = level.resolution;
                let mask = level.entries.wrapping_sub(1);
                for i in 0..n {
                    let mut h = 0u32;
                    let mut stride = 1u32;
                    let mut wt = 1.0f32;
                    for d in 0..D {
                        let bit = ((c >> d) & 1) as u32;
                        let cd = base[d * n + i] + bit;
                        let fr = frac[d * n + i];
                        wt *= if bit == 1 { fr } else { 1.0 - fr };
                        if level.hashed {
                            h ^= cd.wrapping_mul(PRIMES[d]);
                        } else {
                            h += cd.min(r - 1) * stride;
                            stride *= r;
                        }
                    }
                    ic[i] = if level.hashed { h & mask } else { h };
                    wc[i] = wt;
                }
            }
            for &k in idx.iter() {
                prefetch(table.as_ptr().wrapping_add(k as usize * F));
            }
            let mut i0 = 0;
            #[cfg(target_arch = "x86_64")]
            if AVX2 && F == 2 {
                // SAFETY: AVX2 is enabled in this instantiation (fwd_avx2);
                // every index is < level.entries and `table` holds entries * 2 floats.
                i0 = unsafe { gather2_avx2::<NC>(table, idx, w, n, out, ld, l * F) };
            }
            for i in i0..n {
                let mut acc = [0f32; F];
                for c in 0..NC {
                    let k = idx[c * n + i] as usize * F;
                    let wt = w[c * n + i];
                    let e = &table[k..k + F];
                    for f in 0..F {
                        acc[f] += wt * e[f];
                    }
                }
                out[i * ld + l * F..i * ld + l * F + F].copy_from_slice(&acc);
            }
        }
    }

    fn bwd<const NC: usize, const F: usize>(&self, d_out: &[f32], ld: usize, grad: &mut [f32], s: &GridScratch) {
        let n = s.n;
        for (l, level) in self.levels.iter().enumerate() {
            let g = &mut grad[level.offset..level.offset + level.entries as usize * F];
            let idx = &s.idx[l * n * NC..(l + 1) * n * NC];
            let w = &s.w[l * n * NC..(l + 1) * n * NC];
            for &k in idx {
                prefetch(g.as_ptr().wrapping_add(k as usize * F));
            }
            for i in 0..n {
                let mut dv = [0f32; F];
                dv.copy_from_slice(&d_out[i * ld + l * F..i * ld + l * F + F]);
                for c in 0..NC {
                    let k = idx[c * n + i] as usize * F;
                    let wt = w[c * n + i];
                    let e = &mut g[k..k + F];
                    for f in 0..F {
                        e[f] += wt * dv[f];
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

    fn cfg(levels: u32, log2_t: u32, n_min: u32, b: f32, f: u32) -> HashGridConfig {
        HashGridConfig {
            n_levels: levels,
            n_features_per_level: f,
            log2_hashmap_size: log2_t,
            base_resolution: n_min,
            per_level_scale: b,
            hashed: true,
        }
    }

    #[test]
    fn level_geometry_of_the_nerf_grid() {
        let g = GridGeometry::new(&HashGridConfig::nerf(1.0), 3);
        assert_eq!(g.levels.len(), 16);
        assert_eq!(g.levels[0].scale, 15.0);
        assert_eq!(g.levels[0].resolution, 16);
        assert!(!g.levels[0].hashed);
        assert_eq!(g.levels[0].entries, 4096);
        // The finest level reaches N_max: 16 * b^15 - 1 = 2047.
        assert!((g.levels[15].scale - 2047.0).abs() < 0.5, "{}", g.levels[15].scale);
        assert!(g.levels[15].hashed && g.levels[15].entries == 1 << 19);
        // Dense exactly while resolution^3 <= 2^19 (resolution <= 80).
        for l in &g.levels {
            assert_eq!(l.hashed, (l.resolution as u64).pow(3) > 1 << 19, "{l:?}");
        }
        let total: usize = g.levels.iter().map(|l| l.entries as usize * 2).sum();
        assert_eq!(total, g.n_params);
        assert_eq!(g.levels[1].offset, 4096 * 2);
    }

    #[test]
    fn exact_hash_and_dense_indices() {
        let lvl = GridLevel { scale: 100.0, resolution: 102, entries: 1 << 19, offset: 0, hashed: true };
        // (1*x) ^ (2654435761*y) ^ (805459861*z) mod 2^19, computed by hand.
        let expect = (3u32 ^ 5u32.wrapping_mul(2_654_435_761) ^ 7u32.wrapping_mul(805_459_861)) & ((1 << 19) - 1);
        assert_eq!(GridGeometry::index::<3>(&lvl, [3, 5, 7]), expect);
        assert_eq!(expect, 0x50565); // the same, by hand (Python)
        let dense = GridLevel { scale: 15.0, resolution: 16, entries: 4096, offset: 0, hashed: false };
        assert_eq!(GridGeometry::index::<3>(&dense, [3, 5, 7]), 3 + 5 * 16 + 7 * 256);
        assert_eq!(GridGeometry::index::<2>(&dense, [15, 2]), 15 + 2 * 16);
        // Corners past the grid clamp to its last vertex.
        assert_eq!(GridGeometry::index::<2>(&dense, [16, 0]), 15);
    }

    #[test]
    fn a_point_on_a_vertex_reads_that_vertex() {
        // Level 0 of a 2D grid with N_min 16 has scale 15: x = (k - 0.5)/15 lands on vertex k.
        let g = GridGeometry::new(&cfg(1, 12, 16, 2.0, 2), 2);
        let mut params = vec![0f32; g.n_params];
        let k = GridGeometry::index::<2>(&g.levels[0], [4, 9]) as usize;
        params[k * 2] = 0.7;
        params[k * 2 + 1] = -0.3;
        let pos = [3.5 / 15.0, 8.5 / 15.0];
        let mut out = [0f32; 2];
        g.forward(&params, &pos, 1, &mut out, 2, &mut GridScratch::default());
        assert!((out[0] - 0.7).abs() < 1e-5 && (out[1] + 0.3).abs() < 1e-5, "{out:?}");
    }

    fn fd_check(dims: usize, c: HashGridConfig) {
        let g = GridGeometry::new(&c, dims);
        let mut rng = Pcg32::new(3, 0);
        let mut params = vec![0f32; g.n_params];
        for p in params.iter_mut() {
            *p = rng.uniform(-1.0, 1.0);
        }
        let n = 17;
        let pos: Vec<f32> = (0..n * dims).map(|_| rng.next_f32()).collect();
        let nout = g.n_output_dims();
        let dl: Vec<f32> = (0..n * nout).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let loss = |p: &[f32]| -> f64 {
            let mut out = vec![0f32; n * nout];
            g.forward(p, &pos, n, &mut out, nout, &mut GridScratch::default());
            out.iter().zip(&dl).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
        };
        let mut s = GridScratch::default();
        let mut out = vec![0f32; n * nout];
        g.forward(&params, &pos, n, &mut out, nout, &mut s);
        let mut grad = vec![0f32; g.n_params];
        g.backward(&dl, nout, &mut grad, &s);
        // Check every touched parameter and some untouched ones.
        let mut checked = 0;
        for i in (0..g.n_params).filter(|&i| grad[i] != 0.0 || i % 997 == 0) {
            let h = 1e-2;
            let mut p = params.clone();
            p[i] += h;
            let up = loss(&p);
            p[i] -= 2.0 * h;
            let dn = loss(&p);
            let fd = (up - dn) / (2.0 * h as f64);
            assert!((fd - grad[i] as f64).abs() < 1e-3 * (1.0 + fd.abs()), "param {i}: fd {fd} vs {}", grad[i]);
            checked += 1;
        }
        assert!(checked > 50);
    }

    #[test]
    fn encoding_backward_matches_finite_differences_2d() {
        fd_check(2, cfg(6, 8, 4, 1.8, 2));
    }

    #[test]
    fn encoding_backward_matches_finite_differences_3d() {
        fd_check(3, cfg(5, 9, 4, 1.6, 2));
        fd_check(3, cfg(3, 7, 3, 2.0, 4));
    }

    #[test]
    fn simd_forward_matches_scalar_forward() {
        for (dims, f) in [(3usize, 2u32), (2, 2), (3, 4)] {
            let g = GridGeometry::new(&cfg(8, 12, 8, 1.7, f), dims);
            let mut rng = Pcg32::new(77, 1);
            let params: Vec<f32> = (0..g.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let n = 103; // not a multiple of 4
            let pos: Vec<f32> = (0..n * dims).map(|_| rng.next_f32()).collect();
            let no = g.n_output_dims();
            let mut a = vec![f32::NAN; n * no];
            let mut b = vec![f32::NAN; n * no];
            g.forward(&params, &pos, n, &mut a, no, &mut GridScratch::default());
            match (dims, f) {
                (3, 2) => g.fwd_impl::<3, 8, 2, false>(&params, &pos, n, &mut b, no, &mut GridScratch::default()),
                (2, 2) => g.fwd_impl::<2, 4, 2, false>(&params, &pos, n, &mut b, no, &mut GridScratch::default()),
                _ => g.fwd_impl::<3, 8, 4, false>(&params, &pos, n, &mut b, no, &mut GridScratch::default()),
            }
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-5, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn dense_only_grid_grows_as_sum_of_n_cubed() {
        let mut c = cfg(4, 10, 8, 2.0, 2);
        c.hashed = false;
        let g = GridGeometry::new(&c, 3);
        assert!(g.levels.iter().all(|l| !l.hashed));
        let expect: usize = g.levels.iter().map(|l| (l.resolution as usize).pow(3).div_ceil(8) * 8 * 2).sum();
        assert_eq!(g.n_params, expect);
    }
}
