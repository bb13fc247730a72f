//! The cascaded occupancy grid of instant-ngp and ray marching through it.
//!
//! Cascade `k` covers the cube of side `2^k` centred on (0.5, 0.5, 0.5) in
//! 128^3 cells; a point uses the finest cascade that contains it. Each cell
//! holds the optical thickness of one ray-marching step (`sigma * dt`) as
//! a decaying maximum; a bitfield marks cells above `min(0.01, mean)`.

use super::crop::CropMap;
use crate::rng::Pcg32;

/// Cells per side of one cascade.
pub const GRID: usize = 128;
/// Cells in one cascade (`GRID^3`).
pub const CELLS: usize = GRID * GRID * GRID;
/// instant-ngp's NERF_STEPS: the finest step is sqrt(3) / 1024.
pub const MIN_STEP: f32 = 1.732_050_8 / 1024.0;
/// Early stop of a ray's compositing.
pub const MIN_TRANSMITTANCE: f32 = 1e-4;
/// Samples marched per ray at most.
pub const MAX_SAMPLES_PER_RAY: usize = 1024;

/// instant-ngp's cascaded occupancy grid: per-cell optical thickness and
/// the occupancy bitfield the marcher skips empty space with.
#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    /// Number of cascades (log2(aabb_scale) + 1, at most 8).
    pub cascades: usize,
    /// `cascades * CELLS` optical thicknesses.
    pub density: Vec<f32>,
    /// `cascades * CELLS` bits.
    pub bits: Vec<u64>,
    /// Updates done (the first ones are warm-up).
    pub updates: u32,
}

/// The cascade of a position: the finest whose cube contains it.
#[inline]
pub fn cascade_of(p: [f32; 3], cascades: usize) -> usize {
    let m = (p[0] - 0.5).abs().max((p[1] - 0.5).abs()).max((p[2] - 0.5).abs()) * 2.0;
    if m < 1.0 {
        return 0;
    }
    // m in [2^(k-1), 2^k) -> cascade k.
    let k = (m.log2().floor() as i32 + 1).max(0) as usize;
    k.min(cascades - 1)
}

/// Side of one cell of cascade `k` in scene units.
#[inline]
pub fn cell_size(k: usize) -> f32 {
    (1u32 << k) as f32 / GRID as f32
}

#[inline]
fn cascade_min(k: usize) -> f32 {
    0.5 - 0.5 * (1u32 << k) as f32
}

/// Cell index (x fastest) of `p` within cascade `k`, clamped.
#[inline]
pub fn cell_of(p: [f32; 3], k: usize) -> usize {
    let [x, y, z] = cell_xyz(p, k);
    x + GRID * (y + GRID * z)
}

/// 1 / [`cell_size`]: exact, a power of two (so `v * inv_cell_size(k)` is
/// `v / cell_size(k)` to the bit, without a division).
#[inline]
fn inv_cell_size(k: usize) -> f32 {
    GRID as f32 / (1u32 << k) as f32
}

/// The cell coordinates of [`cell_of`].
#[inline]
fn cell_xyz(p: [f32; 3], k: usize) -> [usize; 3] {
    let (lo, inv) = (cascade_min(k), inv_cell_size(k));
    p.map(|v| (((v - lo) * inv) as i32).clamp(0, GRID as i32 - 1) as usize)
}

/// Centre-relative position of cell `i` of cascade `k`, jittered inside it.
pub fn cell_point(i: usize, k: usize, rng: &mut Pcg32) -> [f32; 3] {
    let (x, y, z) = (i % GRID, (i / GRID) % GRID, i / (GRID * GRID));
    let (lo, s) = (cascade_min(k), cell_size(k));
    [lo + (x as f32 + rng.next_f32()) * s, lo + (y as f32 + rng.next_f32()) * s, lo + (z as f32 + rng.next_f32()) * s]
}

/// The cells one grid update evaluates per cascade, by the number of
/// updates done before it (the CPU and GPU trainers' one schedule).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpdateCounts {
    /// Every cell (the first update).
    pub all: bool,
    /// Uniformly drawn cells.
    pub uniform: usize,
    /// Cells drawn among the occupied ones.
    pub occupied: usize,
}

impl UpdateCounts {
    /// The cells to visit at update number `updates` (instant-ngp's warm-up:
    /// every cell first, then a quarter uniformly, then 1/16 uniform + 1/16 occupied).
    pub fn of(updates: u32) -> Self {
        match updates {
            0 => Self { all: true, uniform: 0, occupied: 0 },
            1..16 => Self { all: false, uniform: CELLS / 4, occupied: 0 },
            _ => Self { all: false, uniform: CELLS / 16, occupied: CELLS / 16 },
        }
    }

    /// Cells visited per cascade (every cell at the first update).
    pub fn per_cascade(&self) -> usize {
        if self.all { CELLS } else { self.uniform + self.occupied }
    }

    /// Of those, the first ones drawn uniformly (all of them at the first update).
    pub fn uniform_per_cascade(&self) -> usize {
        if self.all { CELLS } else { self.uniform }
    }
}

impl OccupancyGrid {
    /// log2(aabb_scale) + 1 cascades, every cell occupied.
    pub fn new(aabb_scale: f32) -> Self {
        let cascades = (aabb_scale.max(1.0).log2().round() as usize + 1).min(8);
        Self { cascades, density: vec![0.0; cascades * CELLS], bits: vec![!0u64; cascades * CELLS / 64], updates: 0 }
    }

    /// Whether cell `cell` of cascade `k` is marked occupied.
    #[inline]
    pub fn occupied(&self, k: usize, cell: usize) -> bool {
        let i = k * CELLS + cell;
        self.bits[i >> 6] >> (i & 63) & 1 != 0
    }

    /// Fraction of occupied cells over all cascades.
    pub fn occupancy(&self) -> f64 {
        self.bits.iter().map(|b| b.count_ones() as u64).sum::<u64>() as f64 / (self.cascades * CELLS) as f64
    }

    /// Whether cell `i` of cascade `k` lies inside cascade `k - 1` (never queried).
    pub fn covered_by_finer(i: usize, k: usize) -> bool {
        if k == 0 {
            return false;
        }
        let (x, y, z) = (i % GRID, (i / GRID) % GRID, i / (GRID * GRID));
        let inner = |c: usize| (GRID / 4..3 * GRID / 4).contains(&c);
        inner(x) && inner(y) && inner(z)
    }

    /// Cells to evaluate in one update: the first update evaluates every
    /// cell; the rest of the warm-up (the first 16 updates, 256 steps at one
    /// update per 16 steps) `CELLS / 4` uniform cells per cascade;
    /// afterwards `CELLS / 16` uniform plus `CELLS / 16` among the occupied.
    /// (instant-ngp: all cells during warm-up, then `CELLS / 4` + `CELLS / 4`;
    /// fewer here to fit a CPU budget.)
    pub fn update_cells(&self, rng: &mut Pcg32) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let counts = UpdateCounts::of(self.updates);
        for k in 0..self.cascades {
            if counts.all {
                out.extend((0..CELLS).filter(|&i| !Self::covered_by_finer(i, k)).map(|i| (k, i)));
                continue;
            }
            for _ in 0..counts.uniform {
                let i = rng.below(CELLS as u32) as usize;
                if !Self::covered_by_finer(i, k) {
                    out.push((k, i));
                }
            }
            if counts.occupied > 0 {
                let occ: Vec<usize> =
                    (0..CELLS).filter(|&i| self.occupied(k, i) && !Self::covered_by_finer(i, k)).collect();
                if !occ.is_empty() {
                    for _ in 0..counts.occupied {
                        out.push((k, occ[rng.below(occ.len() as u32) as usize]));
                    }
                }
            }
        }
        out
    }

    /// Applies the densities `sigma` measured at `cells`: every cell decays
    /// by 0.95, sampled ones take the max with `sigma * step(k)`; then the
    /// bitfield is rebuilt with threshold min(0.01, mean of cascade 0).
    pub fn apply(&mut self, cells: &[(usize, usize)], sigma: &[f32]) {
        for d in self.density.iter_mut() {
            *d *= 0.95;
        }
        for (&(k, i), &s) in cells.iter().zip(sigma) {
            let v = s * MIN_STEP * (1u32 << k) as f32;
            let d = &mut self.density[k * CELLS + i];
            *d = d.max(v);
        }
        self.rebuild_bits();
        self.updates += 1;
    }

    /// The bitfield from the densities: threshold min(0.01, mean of cascade 0).
    pub fn rebuild_bits(&mut self) {
        let mean = self.density[..CELLS].iter().map(|&d| d as f64).sum::<f64>() / CELLS as f64;
        let thr = (0.01f64).min(mean) as f32;
        for (w, chunk) in self.bits.iter_mut().zip(self.density.chunks_exact(64)) {
            let mut b = 0u64;
            for (j, &d) in chunk.iter().enumerate() {
                b |= ((d > thr) as u64) << j;
            }
            *w = b;
        }
    }
}

/// Ray-box intersection with the cube [lo, hi]^3: (t_near, t_far).
#[inline]
pub fn intersect_cube(o: [f32; 3], d: [f32; 3], lo: f32, hi: f32) -> Option<(f32, f32)> {
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for a in 0..3 {
        let inv = 1.0 / d[a];
        let (mut ta, mut tb) = ((lo - o[a]) * inv, (hi - o[a]) * inv);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    (t0 <= t1).then_some((t0, t1))
}

/// Marching parameters of a scene.
#[derive(Clone, Copy, Debug)]
pub struct MarchParams {
    /// Lower corner of the scene's bounding cube on every axis.
    pub aabb_lo: f32,
    /// Upper corner of the scene's bounding cube on every axis.
    pub aabb_hi: f32,
    /// 1/256 when aabb_scale > 1 (steps grow with distance), else 0.
    pub cone_angle: f32,
    /// The largest step: one cell of the coarsest cascade.
    pub max_step: f32,
    /// The crop box rays are clipped to ([`NerfModel::set_crop`](super::model::NerfModel::set_crop)), if any.
    pub crop: Option<CropMap>,
}

impl MarchParams {
    /// instant-ngp's marching parameters for a scene of `aabb_scale` with `cascades` cascades.
    pub fn new(aabb_scale: f32, cascades: usize) -> Self {
        Self {
            aabb_lo: 0.5 - 0.5 * aabb_scale,
            aabb_hi: 0.5 + 0.5 * aabb_scale,
            cone_angle: if aabb_scale > 1.0 { 1.0 / 256.0 } else { 0.0 },
            max_step: MIN_STEP * (1u32 << (cascades - 1)) as f32 * 1024.0 / GRID as f32,
            crop: None,
        }
    }

    /// Where a ray's samples may lie: its span through the scene's cube,
    /// clipped to the crop box; `None` when it misses either.
    #[inline]
    pub fn span(&self, o: [f32; 3], d: [f32; 3]) -> Option<(f32, f32)> {
        self.clip(o, d, intersect_cube(o, d, self.aabb_lo, self.aabb_hi)?)
    }

    /// `span` clipped to the crop box (unchanged without one): for spans
    /// not through the cube (a contracted scene's near to far).
    #[inline]
    pub fn clip(&self, o: [f32; 3], d: [f32; 3], span: (f32, f32)) -> Option<(f32, f32)> {
        match &self.crop {
            Some(c) => c.clip(o, d, span),
            None => Some(span),
        }
    }

    /// The step at distance `t`: `t * cone_angle` clamped to [MIN_STEP, max_step].
    #[inline]
    pub fn dt(&self, t: f32) -> f32 {
        (t * self.cone_angle).clamp(MIN_STEP, self.max_step)
    }
}

/// Marches one ray through the grid; pushes each sample's (t, dt) onto
/// `out` (at most `max` samples). `jitter` in [0,1) offsets the start.
pub fn march(
    grid: &OccupancyGrid,
    mp: &MarchParams,
    o: [f32; 3],
    d: [f32; 3],
    jitter: f32,
    max: usize,
    out: &mut Vec<(f32, f32)>,
) {
    march_with(grid, None, mp, o, d, jitter, max, out);
}

/// Samples per alive ray of each wave of the training march (the CPU trainer's `march_in_waves`, the GPU's wave march) (the last
/// repeats); any sizes give the same samples. Four short waves first: a
/// trained lego ray keeps about 12 samples, and with 8 then 16 it marched
/// 1.41 samples a kept one (1.21 with these; in-process A/B, 0.89-0.93x
/// the step time).
pub const TRAIN_WAVES: [usize; 10] = [8, 8, 8, 8, 16, 32, 64, 128, 256, 512];

/// The coarsest blocks [`MarchAccel`] keeps: 2^5 = 32 cells a side (larger
/// ones would straddle the edge of the next finer cascade's cube, whose
/// cells the coarser cascade never marks).
pub const ACCEL_LEVELS: usize = 5;

/// Coarser copies of the occupancy bitfield for marching through empty
/// space in long jumps: for blocks of 2, 4, .., 32 cells a side, per
/// cascade, whether any cell of the block is occupied. Level `l` holds
/// `(128 >> l)^2` rows of `128 >> l` bits (one word a row).
#[derive(Clone, Debug)]
pub struct MarchAccel {
    levels: Vec<Vec<u64>>,
}

/// The even bits of `x`, packed into its low half (bit 2i -> bit i).
#[inline]
fn even_bits(mut x: u64) -> u64 {
    x &= 0x5555_5555_5555_5555;
    x = (x | (x >> 1)) & 0x3333_3333_3333_3333;
    x = (x | (x >> 2)) & 0x0f0f_0f0f_0f0f_0f0f;
    x = (x | (x >> 4)) & 0x00ff_00ff_00ff_00ff;
    x = (x | (x >> 8)) & 0x0000_ffff_0000_ffff;
    (x | (x >> 16)) & 0x0000_0000_ffff_ffff
}

impl MarchAccel {
    /// Built from the grid's bitfield, level by level (each block the OR
    /// of its 8 halves); about 100k word operations per cascade.
    pub fn new(grid: &OccupancyGrid) -> Self {
        let mut levels: Vec<Vec<u64>> = Vec::with_capacity(ACCEL_LEVELS);
        for l in 1..=ACCEL_LEVELS {
            let side = GRID >> l;
            let mut out = vec![0u64; grid.cascades * side * side];
            for k in 0..grid.cascades {
                for z in 0..side {
                    for y in 0..side {
                        let mut row = 0u64;
                        for (dy, dz) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            let (fy, fz) = (2 * y + dy, 2 * z + dz);
                            row |= if l == 1 {
                                // The finest level: rows of 128 cells, two words.
                                let w = (k * CELLS + GRID * (fy + GRID * fz)) >> 6;
                                let (a, b) = (grid.bits[w], grid.bits[w + 1]);
                                even_bits(a | (a >> 1)) | (even_bits(b | (b >> 1)) << 32)
                            } else {
                                let fine = 2 * side;
                                let r = levels[l - 2][k * fine * fine + fy + fine * fz];
                                even_bits(r | (r >> 1))
                            };
                        }
                        out[k * side * side + y + side * z] = row;
                    }
                }
            }
            levels.push(out);
        }
        Self { levels }
    }

    /// Whether the block of `2^l` cells a side (1 <= l <= ACCEL_LEVELS)
    /// holding cell (x, y, z) of cascade `k` has any occupied cell.
    #[inline]
    pub fn occupied(&self, l: usize, k: usize, [x, y, z]: [usize; 3]) -> bool {
        let side = GRID >> l;
        self.levels[l - 1][k * side * side + (y >> l) + side * (z >> l)] >> (x >> l) & 1 != 0
    }
}

/// As [`march`], skipping empty space in one jump per empty block of
/// [`MarchAccel`] (the coarsest empty block around each point) instead of
/// cell by cell; with a constant step the samples are the same (up to
/// rounding). For rendering, where walking empty space costs as much as
/// the field in a sparse grid.
#[allow(clippy::too_many_arguments)]
pub fn march_blocks(
    grid: &OccupancyGrid,
    accel: &MarchAccel,
    mp: &MarchParams,
    o: [f32; 3],
    d: [f32; 3],
    jitter: f32,
    max: usize,
    out: &mut Vec<(f32, f32)>,
) {
    march_with(grid, Some(accel), mp, o, d, jitter, max, out);
}

/// [`march`] (no `accel`) and [`march_blocks`].
#[allow(clippy::too_many_arguments)]
fn march_with(
    grid: &OccupancyGrid,
    accel: Option<&MarchAccel>,
    mp: &MarchParams,
    o: [f32; 3],
    d: [f32; 3],
    jitter: f32,
    max: usize,
    out: &mut Vec<(f32, f32)>,
) {
    if let Some(mut m) = Marcher::new(mp, o, d, jitter, max) {
        m.more(grid, accel, mp, max, out);
    }
}

/// floor() without a libm call (baseline x86-64 has no SSE4.1 `roundss`);
/// exact: beyond 2^23 every f32 is an integer already.
#[inline(always)]
fn floor_f32(x: f32) -> f32 {
    if x.abs() < 8_388_608.0 {
        let t = x as i32 as f32;
        t - (t > x) as i32 as f32
    } else {
        x
    }
}

/// A ray's march that can be continued: [`march_blocks`]' samples (or
/// [`march`]'s without `accel`), a few at a time, so that a renderer
/// marches only as far as its rays get before they turn opaque.
#[derive(Clone, Copy, Debug)]
pub struct Marcher {
    o: [f32; 3],
    d: [f32; 3],
    inv: [f32; 3],
    t: f32,
    t1: f32,
    /// Samples still allowed (`max` less those pushed).
    left: usize,
    done: bool,
}

impl Marcher {
    /// `None` when the ray misses the marching box.
    pub fn new(mp: &MarchParams, o: [f32; 3], d: [f32; 3], jitter: f32, max: usize) -> Option<Self> {
        let (t0, t1) = mp.span(o, d)?;
        let t = t0 + mp.dt(t0) * jitter;
        Some(Self { o, d, inv: [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]], t, t1, left: max, done: false })
    }

    /// Pushes the next samples, at most `count`; false once the ray has no
    /// more (a later call pushes nothing).
    pub fn more(
        &mut self,
        grid: &OccupancyGrid,
        accel: Option<&MarchAccel>,
        mp: &MarchParams,
        count: usize,
        out: &mut Vec<(f32, f32)>,
    ) -> bool {
        let (o, d, inv) = (self.o, self.d, self.inv);
        let mut t = self.t;
        let mut n = 0;
        while !self.done && n < count {
            if t >= self.t1 || self.left == 0 {
                self.done = true;
                break;
            }
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let dt = mp.dt(t);
            let k = cascade_of(p, grid.cascades);
            let [x, y, z] = cell_xyz(p, k);
            if grid.occupied(k, x + GRID * (y + GRID * z)) {
                out.push((t, dt));
                n += 1;
                self.left -= 1;
                t += dt;
                continue;
            }
            // Skip to where the ray leaves this cell (or the coarsest empty
            // block around it), in whole steps. (Sizes are powers of two:
            // multiplying by the inverse is the division, exactly.)
            let mut l = 0;
            if let Some(acc) = accel {
                while l < ACCEL_LEVELS && !acc.occupied(l + 1, k, [x, y, z]) {
                    l += 1;
                }
            }
            let scale = (1u32 << l) as f32;
            let (lo, s, inv_s) = (cascade_min(k), cell_size(k) * scale, inv_cell_size(k) / scale);
            let mut t_exit = f32::INFINITY;
            for a in 0..3 {
                let c = floor_f32((p[a] - lo) * inv_s);
                let edge = lo + (c + if d[a] > 0.0 { 1.0 } else { 0.0 }) * s;
                let te = (edge - o[a]) * inv[a];
                if te.is_finite() && te > t {
                    t_exit = t_exit.min(te);
                }
            }
            if !t_exit.is_finite() {
                self.done = true;
                break;
            }
            // ceil(x) = -floor(-x)
            t += (-floor_f32(-((t_exit - t) / dt))).max(1.0) * dt;
        }
        self.t = t;
        !self.done
    }
}

/// The first occupied cell along a ray, walking the grid cell by cell
/// (each point in the finest cascade that holds it): the distance at which
/// the ray enters it and the axis (0, 1, 2) of the face it enters through.
/// `None` when the ray leaves the marching box first. For showing the grid.
pub fn first_occupied(grid: &OccupancyGrid, mp: &MarchParams, o: [f32; 3], d: [f32; 3]) -> Option<(f32, u8)> {
    let (t0, t1) = intersect_cube(o, d, mp.aabb_lo, mp.aabb_hi)?;
    let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
    // The entry face of the box: the slab entered last.
    let slab = |a: usize| {
        let (ta, tb) = ((mp.aabb_lo - o[a]) * inv[a], (mp.aabb_hi - o[a]) * inv[a]);
        if ta.is_nan() { f32::NEG_INFINITY } else { ta.min(tb) }
    };
    let mut axis = (0..3).max_by(|&a, &b| slab(a).total_cmp(&slab(b))).unwrap_or(0) as u8;
    let mut t = t0;
    // A ray crosses at most 3 * GRID cells per cascade.
    for _ in 0..3 * GRID * grid.cascades + 8 {
        if t >= t1 {
            return None;
        }
        // Evaluate just inside the cell the ray enters at t.
        let te = t + 1e-5;
        let p = [o[0] + te * d[0], o[1] + te * d[1], o[2] + te * d[2]];
        let k = cascade_of(p, grid.cascades);
        if grid.occupied(k, cell_of(p, k)) {
            return Some((t, axis));
        }
        let (lo, s) = (cascade_min(k), cell_size(k));
        let mut t_exit = f32::INFINITY;
        for a in 0..3 {
            let c = ((p[a] - lo) / s).floor();
            let edge = lo + (c + if d[a] > 0.0 { 1.0 } else { 0.0 }) * s;
            let e = (edge - o[a]) * inv[a];
            if e.is_finite() && e > te && e < t_exit {
                t_exit = e;
                axis = a as u8;
            }
        }
        if !t_exit.is_finite() {
            return None;
        }
        t = t_exit;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cascades_and_cells() {
        assert_eq!(cascade_of([0.5, 0.5, 0.5], 3), 0);
        assert_eq!(cascade_of([0.99, 0.2, 0.5], 3), 0);
        assert_eq!(cascade_of([1.2, 0.5, 0.5], 3), 1);
        assert_eq!(cascade_of([2.4, 0.5, 0.5], 3), 2);
        assert_eq!(cascade_of([9.0, 0.5, 0.5], 3), 2);
        assert_eq!(cell_of([0.0, 0.0, 0.0], 0), 0);
        assert_eq!(cell_of([0.999, 0.0, 0.0], 0), 127);
        assert_eq!(cell_of([0.5, 0.5, 0.5], 1), 64 + 128 * (64 + 128 * 64));
        assert!(OccupancyGrid::covered_by_finer(cell_of([0.5, 0.5, 0.5], 1), 1));
        assert_eq!(OccupancyGrid::new(4.0).cascades, 3);
    }

    #[test]
    fn marching_skips_empty_space_and_finds_the_occupied_cell() {
        let mut g = OccupancyGrid::new(1.0);
        g.bits.iter_mut().for_each(|b| *b = 0);
        let c = cell_of([0.5, 0.5, 0.5], 0);
        g.bits[c >> 6] |= 1 << (c & 63);
        let mp = MarchParams::new(1.0, 1);
        let mut out = Vec::new();
        march(&g, &mp, [0.503, 0.503, -1.0], [0.0, 0.0, 1.0], 0.0, 1024, &mut out);
        assert!(!out.is_empty());
        let cell = 1.0 / 128.0;
        for &(t, dt) in &out {
            let z = -1.0 + t;
            assert!((0.5 - 1e-3..0.5 + cell + 1e-3).contains(&z), "sample at z = {z}");
            assert!((dt - MIN_STEP).abs() < 1e-7);
        }
        // About one cell's worth of steps.
        assert!((out.len() as f32 - cell / MIN_STEP).abs() <= 2.0, "{}", out.len());
        // Fully occupied: the whole unit cube at the finest step.
        let full = OccupancyGrid::new(1.0);
        out.clear();
        march(&full, &mp, [0.5, 0.5, -1.0], [0.0, 0.0, 1.0], 0.5, 4096, &mut out);
        assert!((out.len() as f32 - 1.0 / MIN_STEP).abs() <= 2.0, "{}", out.len());
    }

    #[test]
    fn first_occupied_finds_the_cell_and_its_face() {
        let mut g = OccupancyGrid::new(1.0);
        g.bits.iter_mut().for_each(|b| *b = 0);
        let mp = MarchParams::new(1.0, 1);
        // Empty grid: nothing.
        assert_eq!(first_occupied(&g, &mp, [0.5, 0.5, -1.0], [0.0, 0.0, 1.0]), None);
        let c = cell_of([0.5, 0.5, 0.5], 0);
        g.bits[c >> 6] |= 1 << (c & 63);
        // Down the z axis: enters the cell through its z face at z = 0.5.
        let (t, axis) = first_occupied(&g, &mp, [0.503, 0.503, -1.0], [0.0, 0.0, 1.0]).unwrap();
        assert!((t - 1.5).abs() < 1e-4 && axis == 2, "t {t} axis {axis}");
        // Along x, from the other side: the far x face at x = 0.5 + 1/128.
        let (t, axis) = first_occupied(&g, &mp, [2.0, 0.503, 0.503], [-1.0, 0.0, 0.0]).unwrap();
        assert!((t - (1.5 - 1.0 / 128.0)).abs() < 1e-4 && axis == 0, "t {t} axis {axis}");
        // A ray that passes beside the cell misses it.
        assert_eq!(first_occupied(&g, &mp, [0.52, 0.503, -1.0], [0.0, 0.0, 1.0]), None);
        // A full grid stops at the box's entry face.
        let full = OccupancyGrid::new(1.0);
        let (t, axis) = first_occupied(&full, &mp, [0.3, -1.0, 0.4], [0.0, 1.0, 0.0]).unwrap();
        assert!((t - 1.0).abs() < 1e-4 && axis == 1, "t {t} axis {axis}");
    }

    #[test]
    fn block_skipping_march_matches_the_cell_march() {
        let mut rng = Pcg32::new(5, 5);
        for cascades in [1usize, 3] {
            let mut g = OccupancyGrid::new((1u32 << (cascades - 1)) as f32);
            // Sparse: a few clusters of occupied cells.
            g.bits.iter_mut().for_each(|b| *b = 0);
            for _ in 0..40 {
                let k = rng.below(cascades as u32) as usize;
                let (x, y, z) = (rng.below(120), rng.below(120), rng.below(120));
                for dz in 0..4 {
                    for dy in 0..4 {
                        let i = k * CELLS + (x as usize) + GRID * ((y + dy) as usize + GRID * (z + dz) as usize);
                        g.bits[i >> 6] |= 0xf << (i & 63);
                    }
                }
            }
            let blocks = MarchAccel::new(&g);
            // Every level against the bitfield, block by block.
            for l in 1..=ACCEL_LEVELS {
                let (side, n) = (GRID >> l, 1usize << l);
                let (mut some, mut empty) = (false, false);
                for k in 0..cascades {
                    for bz in 0..side {
                        for by in 0..side {
                            for bx in 0..side {
                                let any = (0..n * n * n).any(|j| {
                                    let (x, y, z) = (bx * n + j % n, by * n + (j / n) % n, bz * n + j / (n * n));
                                    g.occupied(k, x + GRID * (y + GRID * z))
                                });
                                assert_eq!(blocks.occupied(l, k, [bx * n, by * n + n - 1, bz * n]), any, "level {l}");
                                (some, empty) = (some || any, empty || !any);
                            }
                        }
                    }
                }
                assert!(some && empty, "level {l}: all blocks alike");
            }
            let mp = MarchParams { cone_angle: 0.0, ..MarchParams::new(g.cascades as f32, g.cascades) };
            let (mut a, mut b) = (Vec::new(), Vec::new());
            let mut total = 0;
            for _ in 0..300 {
                let o = [rng.uniform(-2.0, 3.0), rng.uniform(-2.0, 3.0), rng.uniform(-2.0, 3.0)];
                let target = [rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8)];
                let mut d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
                let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                d.iter_mut().for_each(|v| *v /= l);
                a.clear();
                b.clear();
                march(&g, &mp, o, d, 0.5, 4096, &mut a);
                march_blocks(&g, &blocks, &mp, o, d, 0.5, 4096, &mut b);
                assert_eq!(a.len(), b.len(), "ray {o:?} {d:?}");
                for (x, y) in a.iter().zip(&b) {
                    assert!((x.0 - y.0).abs() < 1e-4 && x.1 == y.1, "{x:?} vs {y:?}");
                }
                // Marched a few samples at a time, as the renderer does: the same samples.
                let mut c = Vec::new();
                if let Some(mut m) = Marcher::new(&mp, o, d, 0.5, 4096) {
                    let mut chunk = 1;
                    while m.more(&g, Some(&blocks), &mp, chunk, &mut c) {
                        chunk = chunk % 7 + 1;
                    }
                    assert!(!m.more(&g, Some(&blocks), &mp, 5, &mut c), "a finished march goes on");
                }
                assert_eq!(b, c, "ray {o:?} {d:?} marched in chunks");
                total += a.len();
            }
            assert!(total > 100, "the rays met too few occupied cells ({total} samples)");
        }
    }

    #[test]
    fn update_decays_and_thresholds() {
        let mut g = OccupancyGrid::new(1.0);
        let cells = vec![(0, 5), (0, 6)];
        for _ in 0..200 {
            g.apply(&cells, &[1000.0, 0.0]);
        }
        assert!(g.occupied(0, 5));
        assert!(!g.occupied(0, 6));
        assert!(!g.occupied(0, 7));
        assert!(g.occupancy() < 1e-5);
    }
}
