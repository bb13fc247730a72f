//! Multiresolution hash encoding (Müller et al. 2022): level geometry,
//! indexing, forward and backward. Written once; the GPU kernels take their
//! level table from [`GridGeometry`] so both backends index identically.
//!
//! Geometry of level `l` (tiny-cuda-nn's convention):
//! `scale_l = N_min * b^l - 1`, `resolution_l = ceil(scale_l) + 1`, a point
//! `x in [0, 1]^d` maps to `p = x * scale_l + 0.5`, whose floor is the cell and
//! whose fraction the d-linear weights. A level whose dense grid
//! `resolution_l^d` fits in T is indexed densely (row-major, x fastest;
//! coordinates clamped to the grid) and holds `resolution_l^d` entries
//! rounded up to a multiple of 8; finer levels hash the integer corner with
//! `XOR_i (c_i * PRIMES[i]) mod T` and hold T entries.
//!
//! The simplex lattice ([`Lattice::Simplex`], Wen and Yang 2023) cuts space
//! into simplices instead of cubes, so a point reads d + 1 vertices instead
//! of 2^d (4 instead of 8 in 3D). It uses simplex noise's skew (Perlin
//! 2001; Gustavson 2005): `u = p + F_d * sum(p)` with
//! `F_d = (sqrt(d + 1) - 1) / d` maps the lattice of near-regular simplices onto the integer grid,
//! where every unit cube splits into d! simplices along the order of the
//! fractional coordinates. With the fraction `f = u - floor(u)` sorted
//! descending (`f_(1) >= ... >= f_(d)`, ties broken by axis), vertex `k`
//! adds 1 to the `k` axes with the largest fractions and has the barycentric
//! weight `f_(k) - f_(k+1)` (with `f_(0) = 1`, `f_(d+1) = 0`). The skew was
//! picked over the permutohedral lattice's elevation into d + 1 dimensions
//! because it keeps d integer coordinates, so the vertices hash and index
//! exactly as the cubic grid's corners (the same primes, the same dense
//! layout) and every backend's table code is shared. The skewed lattice has
//! `sqrt(d + 1)` vertices per unit cell of the cubic one (2 in 3D) at the
//! same scale; a dense simplex level spans
//! `floor((scale + 0.5) * sqrt(d + 1)) + 2` vertices per axis. No per-level
//! offset is used.
//!
//! Parameters of the grid are one flat `f32` vector: level after level,
//! entry after entry, `F` features per entry
//! (`params[level.offset + index * F + f]`).

use crate::config::{HashGridConfig, Lattice};

/// The primes of the spatial hash (seed 001 and tiny-cuda-nn); the first is 1
/// so that neighbours along x stay in the same cache line.
pub const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

/// The simplex lattice's skew `F_d = (sqrt(d + 1) - 1) / d`, indexed by d
/// (the same f32 values in grid.wgsl).
pub const SIMPLEX_SKEW: [f32; 4] = [0.0, 0.414_213_57, 0.366_025_42, 0.333_333_34];

/// `scale_l = N_min * b^l - 1` of level `l`.
pub(crate) fn level_scale(cfg: &HashGridConfig, l: u32) -> f32 {
    (l as f32 * cfg.per_level_scale.log2()).exp2() * cfg.base_resolution as f32 - 1.0
}

/// Vertices per axis of a level's dense lattice (f64: a check of a far too
/// large grid must not overflow).
pub fn lattice_resolution(lattice: Lattice, scale: f32, dims: usize) -> f64 {
    match lattice {
        Lattice::Cubic => scale.ceil() as f64 + 1.0,
        Lattice::Simplex => ((scale + 0.5) * (1.0 + dims as f32 * SIMPLEX_SKEW[dims])).floor() as f64 + 2.0,
    }
}

/// `f` sorted descending, by a min/max network for d <= 3 (no indexed
/// stores, so that the loops over points vectorise).
#[inline(always)]
fn sorted_descending<const D: usize>(mut f: [f32; D]) -> [f32; D] {
    let max = |a: f32, b: f32| if a > b { a } else { b };
    let min = |a: f32, b: f32| if a < b { a } else { b };
    match D {
        1 => {}
        2 => (f[0], f[1]) = (max(f[0], f[1]), min(f[0], f[1])),
        3 => {
            let (hi01, lo01) = (max(f[0], f[1]), min(f[0], f[1]));
            (f[0], f[1], f[2]) = (max(hi01, f[2]), max(lo01, min(hi01, f[2])), min(lo01, f[2]));
        }
        _ => f.sort_by(|a, b| b.total_cmp(a)),
    }
    f
}

/// The simplex containing a skewed point: its first vertex, the order of
/// its fractional coordinates and their sorted values.
#[derive(Clone, Copy, Debug)]
pub struct SimplexCell<const D: usize> {
    /// Vertex 0: the floor of the skewed point (clamped at 0).
    pub base: [u32; D],
    /// Per axis: how many axes have a larger fraction (ties: the lower axis first).
    pub rank: [usize; D],
    /// The fractions sorted descending.
    pub sorted: [f32; D],
}

impl<const D: usize> SimplexCell<D> {
    /// The simplex of `p` (a point already scaled to the level: `x * scale + 0.5`).
    #[inline(always)]
    pub fn of(p: [f32; D]) -> Self {
        let mut sum = 0f32;
        for v in p {
            sum += v;
        }
        let shift = SIMPLEX_SKEW[D] * sum;
        let (mut base, mut frac) = ([0u32; D], [0f32; D]);
        for d in 0..D {
            let u = p[d] + shift;
            let fl = floor_i32(u);
            frac[d] = u - fl as f32;
            base[d] = fl.max(0) as u32;
        }
        let mut rank = [0usize; D];
        for i in 0..D {
            for j in 0..D {
                rank[i] += (frac[j] > frac[i] || (frac[j] == frac[i] && j < i)) as usize;
            }
        }
        let sorted = sorted_descending(frac);
        Self { base, rank, sorted }
    }

    /// Integer coordinates of vertex `k` (0..=D).
    #[inline(always)]
    pub fn vertex(&self, k: usize) -> [u32; D] {
        let mut v = self.base;
        for d in 0..D {
            v[d] += (self.rank[d] < k) as u32;
        }
        v
    }

    /// Barycentric weight of vertex `k`: `f_(k) - f_(k+1)`.
    #[inline(always)]
    pub fn weight(&self, k: usize) -> f32 {
        let hi = if k == 0 { 1.0 } else { self.sorted[k - 1] };
        let lo = if k == D { 0.0 } else { self.sorted[k] };
        hi - lo
    }
}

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
    /// Cubic cells (2^d corners) or simplices (d + 1 vertices).
    pub lattice: Lattice,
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
                let resolution = lattice_resolution(cfg.lattice, level_scale(cfg, l), dims) as u64;
                let dense = resolution.pow(dims as u32);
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
                let scale = level_scale(cfg, l);
                let resolution = lattice_resolution(cfg.lattice, scale, dims) as u32;
                let dense = (resolution as u64).pow(dims as u32);
                let hashed = cfg.hashed && dense > t;
                let entries = if hashed { t } else { dense.div_ceil(8) * 8 };
                let lvl = GridLevel { scale, resolution, entries: entries as u32, offset, hashed };
                offset += entries as usize * features;
                lvl
            })
            .collect();
        Self { dims, lattice: cfg.lattice, features, levels, n_params: offset }
    }

    /// Vertices a point reads per level: 2^d (cubic) or d + 1 (simplex).
    pub fn corners(&self) -> usize {
        self.lattice.corners(self.dims)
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

    /// The parameter range of each level, the grid's parameters starting
    /// at `offset` of a field's parameters.
    pub fn level_ranges(&self, offset: usize) -> Vec<std::ops::Range<usize>> {
        let f = self.features;
        self.levels.iter().map(|l| offset + l.offset..offset + l.offset + l.entries as usize * f).collect()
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

    /// Corner indices, weights, cells and fractions for one run of up to
    /// [`LEVEL_POINTS`] of `n` points (`D` dimensions, `NC` corners).
    fn size_for_runs<const D: usize, const NC: usize>(&mut self, n: usize) {
        let m_max = LEVEL_POINTS.min(n);
        self.idx.resize(m_max * NC, 0);
        self.w.resize(m_max * NC, 0.0);
        self.base.resize(D * m_max, 0);
        self.frac.resize(D * m_max, 0.0);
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
            for k in 0..4 {
                prefetch_corners::<NC, 2>(table, idx, n, i + PREFETCH_AHEAD + k);
            }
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

/// How many points ahead of the one being gathered (or scattered) the
/// table entries are prefetched: far enough to hide a last-level-cache or
/// DRAM access behind the work on the points in between, near enough that
/// the prefetched lines are still in L1 when their point comes. Chosen on
/// a 2-core AMD EPYC (AVX2, 32 MB L3) against 8, 32 and prefetching a whole
/// level before its gather (docs/BENCHMARKS.md, 2026-12-22).
const PREFETCH_AHEAD: usize = 16;

/// One level's backward: the level, the points and their dL/d encoding
/// (`ld` floats a row), as [`GridGeometry::backward_level`] takes them.
#[derive(Clone, Copy)]
struct LevelJob<'a> {
    l: usize,
    pos: &'a [f32],
    n: usize,
    d_out: &'a [f32],
    ld: usize,
}

/// Points whose corners [`GridGeometry::backward_level`] and the inference
/// forward compute at a time: their indices and weights (8 corners x 8
/// bytes x 512 = 32 KiB in 3D) stay in L1/L2 beside the table lines being
/// read or written. On a 2-core AMD EPYC (32 KiB L1, 512 KiB L2 per core),
/// 512 against 1024 made one level's backward x1.5 and the forward x1.15
/// (256 and 384 no better; docs/BENCHMARKS.md, 2026-12-23).
pub const LEVEL_POINTS: usize = 512;

/// The runs of [`LEVEL_POINTS`] points among `n`: (first point, points).
fn level_runs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).step_by(LEVEL_POINTS).map(move |a| (a, LEVEL_POINTS.min(n - a)))
}

/// `pos` (`n` points of `D` coordinates) as structure of arrays run by run
/// ([`level_runs`]): coordinate d of point a + i of run (a, m) at `a * D +
/// d * m + i`, so that each run's per-level loops vectorise.
fn runs_soa<const D: usize>(pos: &[f32], n: usize, pos_t: &mut Vec<f32>) {
    pos_t.resize(D * n, 0.0);
    for (a, m) in level_runs(n) {
        soa_run::<D>(pos, a, m, &mut pos_t[a * D..(a + m) * D]);
    }
}

/// Points `a .. a + m` of `pos` as structure of arrays: coordinate d of
/// point a + i at `dst[d * m + i]`.
#[inline(always)]
fn soa_run<const D: usize>(pos: &[f32], a: usize, m: usize, dst: &mut [f32]) {
    for i in 0..m {
        for d in 0..D {
            dst[d * m + i] = pos[(a + i) * D + d];
        }
    }
}

/// Prefetches the line holding `p` into every cache level.
#[inline(always)]
fn prefetch(p: *const f32) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetching is a hint; it never faults, whatever the address.
    unsafe {
        core::arch::x86_64::_mm_prefetch(p as *const i8, core::arch::x86_64::_MM_HINT_T0);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Prefetches the entries (`F` floats each) of the `NC` corners of point
/// `i` of `n` (indices corner-major, as `idx[c * n + i]`) in `table`; a
/// point past the end is skipped.
#[inline(always)]
fn prefetch_corners<const NC: usize, const F: usize>(table: &[f32], idx: &[u32], n: usize, i: usize) {
    if i < n {
        for c in 0..NC {
            prefetch(table.as_ptr().wrapping_add(idx[c * n + i] as usize * F));
        }
    }
}

/// The corners of `n` points at `level` on the lattice `SIMPLEX` names:
/// [`simplex_corners`] or [`cubic_corners`].
#[inline(always)]
fn level_corners<const D: usize, const NC: usize, const SIMPLEX: bool>(
    level: &GridLevel,
    pos_t: &[f32],
    n: usize,
    base: &mut [u32],
    frac: &mut [f32],
    idx: &mut [u32],
    w: &mut [f32],
) {
    if SIMPLEX {
        simplex_corners::<D, NC>(level, pos_t, n, base, frac, idx, w);
    } else {
        cubic_corners::<D, NC>(level, pos_t, n, base, frac, idx, w);
    }
}

/// Cubic corners of `n` points (`pos_t`: structure of arrays) at `level`:
/// cells and fractions of all points first, then each corner's index and
/// d-linear weight over all points (loops that vectorise).
#[inline(always)]
fn cubic_corners<const D: usize, const NC: usize>(
    level: &GridLevel,
    pos_t: &[f32],
    n: usize,
    base: &mut [u32],
    frac: &mut [f32],
    idx: &mut [u32],
    w: &mut [f32],
) {
    for d in 0..D {
        let (b, f) = (&mut base[d * n..(d + 1) * n], &mut frac[d * n..(d + 1) * n]);
        let pd = &pos_t[d * n..(d + 1) * n];
        for i in 0..n {
            let p = pd[i] * level.scale + 0.5;
            let fl = floor_i32(p);
            f[i] = p - fl as f32;
            b[i] = fl.max(0) as u32;
        }
    }
    let r = level.resolution;
    let mask = level.entries.wrapping_sub(1);
    for c in 0..NC {
        let (ic, wc) = (&mut idx[c * n..(c + 1) * n], &mut w[c * n..(c + 1) * n]);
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
}

/// Simplex vertices of `n` points (`pos_t`: structure of arrays) at
/// `level`: index and barycentric weight of vertex `k` of point `i` at
/// `k * n + i`. The same arithmetic as [`SimplexCell::of`], in passes over
/// all points (structure of arrays, so that each loop vectorises).
#[inline(always)]
fn simplex_corners<const D: usize, const NC: usize>(
    level: &GridLevel,
    pos_t: &[f32],
    n: usize,
    base: &mut [u32],
    frac: &mut [f32],
    idx: &mut [u32],
    w: &mut [f32],
) {
    let (skew, r, mask) = (SIMPLEX_SKEW[D], level.resolution, level.entries.wrapping_sub(1));
    for i in 0..n {
        let mut p = [0f32; D];
        let mut sum = 0f32;
        for d in 0..D {
            p[d] = pos_t[d * n + i] * level.scale + 0.5;
            sum += p[d];
        }
        let shift = skew * sum;
        for d in 0..D {
            let u = p[d] + shift;
            let fl = floor_i32(u);
            frac[d * n + i] = u - fl as f32;
            base[d * n + i] = fl.max(0) as u32;
        }
    }
    // Ranks of the fractions (in `frac`'s place, which is then no longer
    // needed) and the weights from the sorted fractions.
    for i in 0..n {
        let f: [f32; D] = std::array::from_fn(|d| frac[d * n + i]);
        let sorted = sorted_descending(f);
        for a in 0..D {
            let mut rank = 0u32;
            for b in 0..D {
                rank += ((f[b] > f[a]) | ((f[b] == f[a]) & (b < a))) as u32;
            }
            frac[a * n + i] = rank as f32;
        }
        for k in 0..NC {
            let hi = if k == 0 { 1.0 } else { sorted[k - 1] };
            let lo = if k == D { 0.0 } else { sorted[k] };
            w[k * n + i] = hi - lo;
        }
    }
    let rank = &*frac;
    for k in 0..NC {
        let ic = &mut idx[k * n..(k + 1) * n];
        for i in 0..n {
            let (mut h, mut stride) = (0u32, 1u32);
            for d in 0..D {
                let cd = base[d * n + i] + (rank[d * n + i] < k as f32) as u32;
                if level.hashed {
                    h ^= cd.wrapping_mul(PRIMES[d]);
                } else {
                    h += cd.min(r - 1) * stride;
                    stride *= r;
                }
            }
            ic[i] = if level.hashed { h & mask } else { h };
        }
    }
}

/// Gradient in `p` (a point scaled to its level) of the d-linear
/// interpolation of `value` at the cell's corners.
fn cubic_point_gradient<const D: usize>(p: [f32; D], value: impl Fn([u32; D]) -> f32) -> [f32; D] {
    let (mut base, mut frac) = ([0u32; D], [0f32; D]);
    for d in 0..D {
        let fl = floor_i32(p[d]);
        frac[d] = p[d] - fl as f32;
        base[d] = fl.max(0) as u32;
    }
    let mut g = [0f32; D];
    for c in 0..1usize << D {
        let mut v = base;
        for d in 0..D {
            v[d] += ((c >> d) & 1) as u32;
        }
        let val = value(v);
        for d in 0..D {
            let mut dw = 1.0f32;
            for e in 0..D {
                let bit = (c >> e) & 1 == 1;
                dw *= match (e == d, bit) {
                    (true, true) => 1.0,
                    (true, false) => -1.0,
                    (false, true) => frac[e],
                    (false, false) => 1.0 - frac[e],
                };
            }
            g[d] += val * dw;
        }
    }
    g
}

/// Gradient in `p` (a point scaled to its level) of the barycentric
/// interpolation of `value` at the simplex's vertices: along the skewed
/// axis of rank r, `value(v_{r+1}) - value(v_r)`; then back through the
/// skew `u = p + F * sum(p)`.
fn simplex_point_gradient<const D: usize>(p: [f32; D], value: impl Fn([u32; D]) -> f32) -> [f32; D] {
    let cell = SimplexCell::<D>::of(p);
    let mut vals = [0f32; 4];
    for (k, v) in vals.iter_mut().enumerate().take(D + 1) {
        *v = value(cell.vertex(k));
    }
    let mut gu = [0f32; D];
    let mut sum = 0f32;
    for d in 0..D {
        gu[d] = vals[cell.rank[d] + 1] - vals[cell.rank[d]];
        sum += gu[d];
    }
    gu.map(|x| x + SIMPLEX_SKEW[D] * sum)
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
        match (self.dims, self.lattice) {
            (2, Lattice::Cubic) => self.fwd_dims::<2, 4, false>(params, pos, n, out, ld, scratch),
            (3, Lattice::Cubic) => self.fwd_dims::<3, 8, false>(params, pos, n, out, ld, scratch),
            (2, Lattice::Simplex) => self.fwd_dims::<2, 3, true>(params, pos, n, out, ld, scratch),
            (3, Lattice::Simplex) => self.fwd_dims::<3, 4, true>(params, pos, n, out, ld, scratch),
            _ => unreachable!("validated configuration"),
        }
    }

    /// [`forward`](Self::forward) for `D` dimensions and `NC` corners per level.
    fn fwd_dims<const D: usize, const NC: usize, const SIMPLEX: bool>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        match self.features {
            1 => self.fwd::<D, NC, 1, SIMPLEX>(params, pos, n, out, ld, s),
            2 => self.fwd::<D, NC, 2, SIMPLEX>(params, pos, n, out, ld, s),
            4 => self.fwd::<D, NC, 4, SIMPLEX>(params, pos, n, out, ld, s),
            8 => self.fwd::<D, NC, 8, SIMPLEX>(params, pos, n, out, ld, s),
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
        match self.corners() {
            3 => self.bwd_corners::<3>(d_out, ld, grad, scratch),
            4 => self.bwd_corners::<4>(d_out, ld, grad, scratch),
            8 => self.bwd_corners::<8>(d_out, ld, grad, scratch),
            _ => unreachable!("validated configuration"),
        }
    }

    /// [`backward`](Self::backward) for `NC` corners per level.
    fn bwd_corners<const NC: usize>(&self, d_out: &[f32], ld: usize, grad: &mut [f32], s: &GridScratch) {
        match self.features {
            1 => self.bwd::<NC, 1>(d_out, ld, grad, s),
            2 => self.bwd::<NC, 2>(d_out, ld, grad, s),
            4 => self.bwd::<NC, 4>(d_out, ld, grad, s),
            8 => self.bwd::<NC, 8>(d_out, ld, grad, s),
            _ => unreachable!("validated configuration"),
        }
    }

    /// The gradient of the encoding with respect to its input points, for
    /// SDF normals and the Eikonal term: `d_pos[i * D + d] = sum_{l,f}
    /// d_out[i * ld + l * F + f] * d out[i, l, f] / d pos[i, d]`. The encoding
    /// is piecewise (multi)linear; on a face between two cells or simplices
    /// this is one side's gradient.
    pub fn input_gradient(&self, params: &[f32], pos: &[f32], n: usize, d_out: &[f32], ld: usize, d_pos: &mut [f32]) {
        assert!(params.len() >= self.n_params && pos.len() >= n * self.dims && d_pos.len() >= n * self.dims);
        assert!(n == 0 || d_out.len() >= (n - 1) * ld + self.n_output_dims());
        match self.dims {
            2 => self.input_grad::<2>(params, pos, n, d_out, ld, d_pos),
            3 => self.input_grad::<3>(params, pos, n, d_out, ld, d_pos),
            _ => unreachable!("validated configuration"),
        }
    }

    fn input_grad<const D: usize>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        d_out: &[f32],
        ld: usize,
        d_pos: &mut [f32],
    ) {
        let f = self.features;
        for i in 0..n {
            let mut g = [0f32; D];
            for (l, level) in self.levels.iter().enumerate() {
                let mut p = [0f32; D];
                for d in 0..D {
                    p[d] = pos[i * D + d] * level.scale + 0.5;
                }
                let table = &params[level.offset..level.offset + level.entries as usize * f];
                let dv = &d_out[i * ld + l * f..i * ld + l * f + f];
                // d (dv . out) / d p_d, then the chain rule through p = x * scale + 0.5.
                let dot = |v: [u32; D]| {
                    let k = Self::index::<D>(level, v) as usize * f;
                    dv.iter().zip(&table[k..k + f]).map(|(a, b)| a * b).sum::<f32>()
                };
                let gp = match self.lattice {
                    Lattice::Cubic => cubic_point_gradient::<D>(p, dot),
                    Lattice::Simplex => simplex_point_gradient::<D>(p, dot),
                };
                for d in 0..D {
                    g[d] += gp[d] * level.scale;
                }
            }
            d_pos[i * D..(i + 1) * D].copy_from_slice(&g);
        }
    }

    fn fwd<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool>(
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
            unsafe { self.fwd_avx2::<D, NC, F, SIMPLEX>(params, pos, n, out, ld, s) };
            return;
        }
        self.fwd_impl::<D, NC, F, SIMPLEX, false>(params, pos, n, out, ld, s)
    }

    /// The same code compiled for AVX2 + FMA (chosen at run time).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fwd_avx2<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        self.fwd_impl::<D, NC, F, SIMPLEX, true>(params, pos, n, out, ld, s)
    }

    /// Per level: cells and fractions of all points (structure of arrays),
    /// then each corner's index and weight over all points (vectorisable
    /// loops), then the gather ([`Self::gather_level`]); every level's
    /// corners are kept for [`Self::backward`]. A no-grad scratch takes
    /// [`Self::fwd_no_grad`] instead. Measured on a 2-core Xeon: a pipeline
    /// that prefetches level l + 1 while gathering level l is no faster
    /// (tried twice).
    #[inline(always)]
    fn fwd_impl<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool, const AVX2: bool>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        if s.no_grad {
            return self.fwd_no_grad::<D, NC, F, SIMPLEX, AVX2>(params, pos, n, out, ld, s);
        }
        let slots = self.levels.len();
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
            let idx = &mut s.idx[l * n * NC..(l + 1) * n * NC];
            let w = &mut s.w[l * n * NC..(l + 1) * n * NC];
            level_corners::<D, NC, SIMPLEX>(level, &s.pos_t, n, &mut s.base, &mut s.frac, idx, w);
            Self::gather_level::<NC, F, AVX2>(table, idx, w, n, out, ld, l * F);
        }
    }

    /// The no-grad forward ([`GridScratch::no_grad`]: inference, and the
    /// trainers whose backward recomputes the corners): level by level,
    /// the corners of [`LEVEL_POINTS`] points at a time, so that their
    /// indices and weights stay in L1 beside the table lines being read.
    #[inline(always)]
    fn fwd_no_grad<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool, const AVX2: bool>(
        &self,
        params: &[f32],
        pos: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        s: &mut GridScratch,
    ) {
        s.n = n;
        s.size_for_runs::<D, NC>(n);
        runs_soa::<D>(pos, n, &mut s.pos_t);
        for (l, level) in self.levels.iter().enumerate() {
            let table = &params[level.offset..level.offset + level.entries as usize * F];
            for (a, m) in level_runs(n) {
                let (idx, w) = (&mut s.idx[..m * NC], &mut s.w[..m * NC]);
                let pos_t = &s.pos_t[a * D..(a + m) * D];
                level_corners::<D, NC, SIMPLEX>(level, pos_t, m, &mut s.base, &mut s.frac, idx, w);
                Self::gather_level::<NC, F, AVX2>(table, idx, w, m, &mut out[a * ld..], ld, l * F);
            }
        }
    }

    /// Writes the `n` points' interpolated features of one level (F floats
    /// at `out[i * ld + col]`) from `table` at the corners `idx` with the
    /// weights `w` (corner-major), prefetching the corners of the point
    /// [`PREFETCH_AHEAD`] points on; AVX2 for F = 2.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn gather_level<const NC: usize, const F: usize, const AVX2: bool>(
        table: &[f32],
        idx: &[u32],
        w: &[f32],
        n: usize,
        out: &mut [f32],
        ld: usize,
        col: usize,
    ) {
        let mut i0 = 0;
        #[cfg(target_arch = "x86_64")]
        if AVX2 && F == 2 {
            // SAFETY: AVX2 is enabled in this instantiation (fwd_avx2); every
            // index is < the level's entries and `table` holds entries * 2
            // floats.
            i0 = unsafe { gather2_avx2::<NC>(table, idx, w, n, out, ld, col) };
        }
        for i in i0..n {
            prefetch_corners::<NC, F>(table, idx, n, i + PREFETCH_AHEAD);
            let mut acc = [0f32; F];
            for c in 0..NC {
                let k = idx[c * n + i] as usize * F;
                let wt = w[c * n + i];
                let e = &table[k..k + F];
                for f in 0..F {
                    acc[f] += wt * e[f];
                }
            }
            out[i * ld + col..i * ld + col + F].copy_from_slice(&acc);
        }
    }

    /// Accumulates the `n` points' `d_out` (F floats each at `d_out[i * ld +
    /// col]`) into the level's gradient `g` at the corners `idx` with the
    /// weights `w` (corner-major), in point order.
    #[inline(always)]
    fn scatter_level<const NC: usize, const F: usize>(
        idx: &[u32],
        w: &[f32],
        n: usize,
        d_out: &[f32],
        ld: usize,
        col: usize,
        g: &mut [f32],
    ) {
        for i in 0..n {
            prefetch_corners::<NC, F>(g, idx, n, i + PREFETCH_AHEAD);
            let mut dv = [0f32; F];
            dv.copy_from_slice(&d_out[i * ld + col..i * ld + col + F]);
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

    /// The backward of one level without a stored forward: accumulates
    /// `d_out` (laid out as [`forward`](Self::forward)'s output) of the `n`
    /// points `pos` into `g`, the gradient of level `l`'s table (`entries x
    /// F` floats), recomputing the corners [`LEVEL_POINTS`] points at a
    /// time (so they stay in L1/L2). The points' contributions add in point
    /// order, as [`backward`](Self::backward) adds them; a level's
    /// gradient is then one worker's to write, whoever encoded the points.
    pub fn backward_level(
        &self,
        l: usize,
        pos: &[f32],
        n: usize,
        d_out: &[f32],
        ld: usize,
        g: &mut [f32],
        s: &mut GridScratch,
    ) {
        let level = &self.levels[l];
        assert!(pos.len() >= n * self.dims && g.len() == level.entries as usize * self.features);
        assert!(n == 0 || d_out.len() >= (n - 1) * ld + self.n_output_dims());
        let job = LevelJob { l, pos, n, d_out, ld };
        match (self.dims, self.lattice) {
            (2, Lattice::Cubic) => self.bwd_level_dims::<2, 4, false>(job, g, s),
            (3, Lattice::Cubic) => self.bwd_level_dims::<3, 8, false>(job, g, s),
            (2, Lattice::Simplex) => self.bwd_level_dims::<2, 3, true>(job, g, s),
            (3, Lattice::Simplex) => self.bwd_level_dims::<3, 4, true>(job, g, s),
            _ => unreachable!("validated configuration"),
        }
    }

    /// [`backward_level`](Self::backward_level) for `D` dimensions and `NC` corners.
    fn bwd_level_dims<const D: usize, const NC: usize, const SIMPLEX: bool>(
        &self,
        job: LevelJob,
        g: &mut [f32],
        s: &mut GridScratch,
    ) {
        match self.features {
            1 => self.bwd_level::<D, NC, 1, SIMPLEX>(job, g, s),
            2 => self.bwd_level::<D, NC, 2, SIMPLEX>(job, g, s),
            4 => self.bwd_level::<D, NC, 4, SIMPLEX>(job, g, s),
            8 => self.bwd_level::<D, NC, 8, SIMPLEX>(job, g, s),
            _ => unreachable!("validated configuration"),
        }
    }

    fn bwd_level<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool>(
        &self,
        job: LevelJob,
        g: &mut [f32],
        s: &mut GridScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if !crate::simd_disabled() && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            unsafe { self.bwd_level_avx2::<D, NC, F, SIMPLEX>(job, g, s) };
            return;
        }
        self.bwd_level_impl::<D, NC, F, SIMPLEX>(job, g, s)
    }

    /// The same code compiled for AVX2 + FMA (chosen at run time).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn bwd_level_avx2<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool>(
        &self,
        job: LevelJob,
        g: &mut [f32],
        s: &mut GridScratch,
    ) {
        self.bwd_level_impl::<D, NC, F, SIMPLEX>(job, g, s)
    }

    #[inline(always)]
    fn bwd_level_impl<const D: usize, const NC: usize, const F: usize, const SIMPLEX: bool>(
        &self,
        job: LevelJob,
        g: &mut [f32],
        s: &mut GridScratch,
    ) {
        let LevelJob { l, pos, n, d_out, ld } = job;
        let level = &self.levels[l];
        s.size_for_runs::<D, NC>(n);
        s.pos_t.resize(D * LEVEL_POINTS.min(n), 0.0);
        for (a, m) in level_runs(n) {
            soa_run::<D>(pos, a, m, &mut s.pos_t[..D * m]);
            let (idx, w) = (&mut s.idx[..m * NC], &mut s.w[..m * NC]);
            level_corners::<D, NC, SIMPLEX>(level, &s.pos_t, m, &mut s.base, &mut s.frac, idx, w);
            Self::scatter_level::<NC, F>(idx, w, m, &d_out[a * ld..], ld, l * F, g);
        }
    }

    fn bwd<const NC: usize, const F: usize>(&self, d_out: &[f32], ld: usize, grad: &mut [f32], s: &GridScratch) {
        let n = s.n;
        for (l, level) in self.levels.iter().enumerate() {
            let g = &mut grad[level.offset..level.offset + level.entries as usize * F];
            let idx = &s.idx[l * n * NC..(l + 1) * n * NC];
            let w = &s.w[l * n * NC..(l + 1) * n * NC];
            Self::scatter_level::<NC, F>(idx, w, n, d_out, ld, l * F, g);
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
            lattice: crate::config::Lattice::Cubic,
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

    fn simplex(c: HashGridConfig) -> HashGridConfig {
        HashGridConfig { lattice: Lattice::Simplex, ..c }
    }

    #[test]
    fn simplex_backward_matches_finite_differences() {
        fd_check(2, simplex(cfg(6, 8, 4, 1.8, 2)));
        fd_check(3, simplex(cfg(5, 9, 4, 1.6, 2)));
        fd_check(3, simplex(cfg(3, 7, 3, 2.0, 4)));
        fd_check(3, simplex(cfg(3, 10, 3, 2.0, 1)));
    }

    #[test]
    fn simplex_weights_are_barycentric() {
        fn check<const D: usize>(rng: &mut Pcg32) {
            for _ in 0..500 {
                let p: [f32; D] = std::array::from_fn(|_| rng.uniform(0.5, 40.0));
                let cell = SimplexCell::<D>::of(p);
                let sum: f32 = p.iter().sum();
                let u: [f32; D] = std::array::from_fn(|d| p[d] + SIMPLEX_SKEW[D] * sum);
                let mut total = 0.0;
                let mut centre = [0f32; D];
                for k in 0..=D {
                    let w = cell.weight(k);
                    assert!(w >= 0.0, "{p:?}: weight {k} is {w}");
                    total += w;
                    let v = cell.vertex(k);
                    for d in 0..D {
                        centre[d] += w * v[d] as f32;
                    }
                }
                assert!((total - 1.0).abs() < 1e-5, "{p:?}: weights sum to {total}");
                for d in 0..D {
                    assert!((centre[d] - u[d]).abs() < 1e-4, "{p:?}: the weights place it at {centre:?}, not {u:?}");
                }
                // Consecutive vertices differ by one unit step; the last is base + 1.
                for k in 1..=D {
                    let (a, b) = (cell.vertex(k - 1), cell.vertex(k));
                    assert_eq!((0..D).map(|d| b[d] - a[d]).sum::<u32>(), 1);
                }
                assert_eq!(cell.vertex(D), cell.base.map(|b| b + 1));
            }
        }
        let mut rng = Pcg32::new(5, 0);
        check::<2>(&mut rng);
        check::<3>(&mut rng);
    }

    #[test]
    fn simplex_reproduces_a_linear_function_of_the_skewed_point() {
        // A dense level (no collisions) holding a . v + b at every vertex v
        // interpolates to a . u + b, u the skewed point: the vertices and the
        // weights are right.
        for dims in [2usize, 3] {
            let g = GridGeometry::new(&simplex(cfg(1, 16, 9, 2.0, 1)), dims);
            let lvl = g.levels[0];
            assert!(!lvl.hashed);
            let r = lvl.resolution as usize;
            let a = [0.3f32, -0.7, 0.45];
            let mut params = vec![0f32; g.n_params];
            for (k, p) in params.iter_mut().enumerate().take(r.pow(dims as u32)) {
                let v = [k % r, (k / r) % r, k / (r * r)];
                *p = 0.25 + (0..dims).map(|d| a[d] * v[d] as f32).sum::<f32>();
            }
            let mut rng = Pcg32::new(9, dims as u64);
            let n = 200;
            let pos: Vec<f32> = (0..n * dims).map(|_| rng.next_f32()).collect();
            let mut out = vec![0f32; n];
            g.forward(&params, &pos, n, &mut out, 1, &mut GridScratch::default());
            for i in 0..n {
                let p: Vec<f32> = (0..dims).map(|d| pos[i * dims + d] * lvl.scale + 0.5).collect();
                let sum: f32 = p.iter().sum();
                let expect = 0.25 + (0..dims).map(|d| a[d] * (p[d] + SIMPLEX_SKEW[dims] * sum)).sum::<f32>();
                assert!((out[i] - expect).abs() < 1e-4, "point {i}: {} vs {expect}", out[i]);
            }
        }
    }

    #[test]
    fn simplex_levels_read_d_plus_one_vertices_and_span_the_skewed_lattice() {
        let c = simplex(HashGridConfig::nerf(1.0));
        let g = GridGeometry::new(&c, 3);
        assert_eq!(g.corners(), 4);
        assert_eq!(GridGeometry::new(&c, 2).corners(), 3);
        assert_eq!(GridGeometry::new(&HashGridConfig::nerf(1.0), 3).corners(), 8);
        // Level 0: scale 15, the skewed lattice spans (15.5 * 2) + 2 = 33 vertices per axis.
        assert_eq!(g.levels[0].resolution, 33);
        assert!(!g.levels[0].hashed && g.levels[0].entries == 33 * 33 * 33 / 8 * 8 + 8);
        assert_eq!(GridGeometry::count_params(&c, 3) as usize, g.n_params);
        // Every vertex of a point in the unit cube lies inside the dense lattice.
        let mut rng = Pcg32::new(1, 1);
        for _ in 0..1000 {
            let p: [f32; 3] = std::array::from_fn(|_| rng.next_f32() * 15.0 + 0.5);
            let cell = SimplexCell::<3>::of(p);
            assert!(cell.vertex(3).iter().all(|&v| v < 33), "{p:?}");
        }
        // Old snapshots' configurations (no `lattice` key) read as the cubic grid.
        let mut v = serde_json::to_value(HashGridConfig::nerf(1.0)).unwrap();
        v.as_object_mut().unwrap().remove("lattice");
        assert_eq!(serde_json::from_value::<HashGridConfig>(v).unwrap().lattice, Lattice::Cubic);
    }

    /// The input gradient against one-sided finite differences. The
    /// encoding is piecewise linear along an axis, so one side's difference
    /// must equal the analytic gradient everywhere (a face within the step
    /// bends the other), and both sides most of the time.
    fn input_gradient_check(dims: usize, c: HashGridConfig) {
        let g = GridGeometry::new(&c, dims);
        let mut rng = Pcg32::new(21, dims as u64);
        let params: Vec<f32> = (0..g.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let (n, nout) = (64, g.n_output_dims());
        let pos: Vec<f32> = (0..n * dims).map(|_| rng.uniform(0.05, 0.95)).collect();
        let dl: Vec<f32> = (0..n * nout).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let mut d_pos = vec![f32::NAN; n * dims];
        g.input_gradient(&params, &pos, n, &dl, nout, &mut d_pos);
        let loss = |i: usize, x: &[f32]| -> f64 {
            let mut out = vec![0f32; nout];
            g.forward(&params, x, 1, &mut out, nout, &mut GridScratch::default());
            out.iter().zip(&dl[i * nout..]).map(|(a, b)| *a as f64 * *b as f64).sum()
        };
        // f32 rounding of the scaled points errs in proportion to the
        // gradient's typical size, not to one component's.
        let rms = (d_pos.iter().map(|x| (*x as f64).powi(2)).sum::<f64>() / d_pos.len() as f64).sqrt();
        let (h, tol) = (2e-4f32, 1e-2 * (1.0 + rms));
        let (mut both, mut total) = (0, 0);
        for i in 0..n {
            let x0 = &pos[i * dims..(i + 1) * dims];
            let l0 = loss(i, x0);
            for d in 0..dims {
                let mut x = x0.to_vec();
                x[d] += h;
                let fwd = (loss(i, &x) - l0) / h as f64;
                x[d] -= 2.0 * h;
                let bwd = (l0 - loss(i, &x)) / h as f64;
                let a = d_pos[i * dims + d] as f64;
                let (ef, eb) = ((fwd - a).abs(), (bwd - a).abs());
                assert!(
                    ef.min(eb) < tol,
                    "{:?} point {i} axis {d}: analytic {a}, differences {fwd} / {bwd}",
                    c.lattice
                );
                both += (ef.max(eb) < tol) as usize;
                total += 1;
            }
        }
        assert!(both * 10 >= total * 7, "{:?}: both sides agree on only {both} of {total}", c.lattice);
        assert!(d_pos.iter().all(|x| x.is_finite()), "every component is computed");
    }

    #[test]
    fn input_gradient_matches_finite_differences() {
        for lattice in [Lattice::Cubic, Lattice::Simplex] {
            input_gradient_check(2, HashGridConfig { lattice, ..cfg(4, 8, 4, 1.8, 2) });
            input_gradient_check(3, HashGridConfig { lattice, ..cfg(4, 9, 4, 1.6, 2) });
            input_gradient_check(3, HashGridConfig { lattice, ..cfg(3, 7, 3, 2.0, 4) });
        }
    }

    #[test]
    fn simd_forward_matches_scalar_forward() {
        let cases = [(3usize, 2u32, Lattice::Cubic), (2, 2, Lattice::Cubic), (3, 4, Lattice::Cubic)];
        let simplex = [(3, 2, Lattice::Simplex), (2, 2, Lattice::Simplex), (3, 4, Lattice::Simplex)];
        for (dims, f, lattice) in cases.into_iter().chain(simplex) {
            let g = GridGeometry::new(&HashGridConfig { lattice, ..cfg(8, 12, 8, 1.7, f) }, dims);
            let mut rng = Pcg32::new(77, 1);
            let params: Vec<f32> = (0..g.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let n = LEVEL_POINTS + 103; // runs of LEVEL_POINTS and a rest, not a multiple of 4
            let pos: Vec<f32> = (0..n * dims).map(|_| rng.next_f32()).collect();
            let no = g.n_output_dims();
            let mut a = vec![f32::NAN; n * no];
            let mut b = vec![f32::NAN; n * no];
            g.forward(&params, &pos, n, &mut a, no, &mut GridScratch::default());
            // The no-grad forward (what training runs now, the backward
            // recomputing the corners) is the same sums bit for bit.
            let mut c = vec![f32::NAN; n * no];
            g.forward(&params, &pos, n, &mut c, no, &mut GridScratch::no_grad());
            assert_eq!(
                a.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                c.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            let s = &mut GridScratch::default();
            match (dims, f, lattice) {
                (3, 2, Lattice::Cubic) => g.fwd_impl::<3, 8, 2, false, false>(&params, &pos, n, &mut b, no, s),
                (2, 2, Lattice::Cubic) => g.fwd_impl::<2, 4, 2, false, false>(&params, &pos, n, &mut b, no, s),
                (3, 4, Lattice::Cubic) => g.fwd_impl::<3, 8, 4, false, false>(&params, &pos, n, &mut b, no, s),
                (3, 2, _) => g.fwd_impl::<3, 4, 2, true, false>(&params, &pos, n, &mut b, no, s),
                (2, 2, _) => g.fwd_impl::<2, 3, 2, true, false>(&params, &pos, n, &mut b, no, s),
                _ => g.fwd_impl::<3, 4, 4, true, false>(&params, &pos, n, &mut b, no, s),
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
