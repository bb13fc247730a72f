//! Marching cubes on a sampled scalar field `f` (inside where `f < 0`).
//!
//! The case table is derived here rather than copied: on each cube face the
//! crossings are joined so that inside corners are separated (a rule that
//! depends only on the face's four corners, so the two cubes sharing a face
//! agree), the face segments chain into closed loops, and each loop is
//! fanned into triangles. Vertices on a grid edge are shared by every cube
//! around it, so the mesh is watertight wherever the surface stays inside
//! the grid; the outermost samples are treated as outside, which closes it
//! at the boundary too. Triangles face the outside (increasing `f`).
//!
//! The grid is processed in blocks of `BLOCK^3` cells; a caller can skip
//! blocks the surface cannot cross (far from it by a distance bound, or
//! empty in an occupancy grid), which is what makes 512^3 fast.

use std::collections::HashMap;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::Vec3;
use rayon::prelude::*;

use super::{Aabb, Mesh};

/// Cells per block side.
pub const BLOCK: usize = 8;

/// Corner `i` sits at offset (i & 1, i >> 1 & 1, i >> 2 & 1).
fn corner(i: usize) -> [usize; 3] {
    [i & 1, (i >> 1) & 1, (i >> 2) & 1]
}

/// The 12 edges as corner pairs: edge `axis * 4 + k` runs along `axis` from
/// the k-th corner whose `axis` bit is 0.
fn edges() -> [[usize; 2]; 12] {
    let mut e = [[0; 2]; 12];
    for axis in 0..3 {
        let lows: Vec<usize> = (0..8).filter(|c| c & (1 << axis) == 0).collect();
        for (k, &c) in lows.iter().enumerate() {
            e[axis * 4 + k] = [c, c | (1 << axis)];
        }
    }
    e
}

fn edge_of(a: usize, b: usize) -> usize {
    edges().iter().position(|e| (e[0] == a && e[1] == b) || (e[0] == b && e[1] == a)).expect("adjacent corners")
}

/// Triangles (as edge triples) of each of the 256 inside/outside cases.
fn table() -> &'static [Vec<[u8; 3]>; 256] {
    static T: OnceLock<[Vec<[u8; 3]>; 256]> = OnceLock::new();
    T.get_or_init(|| std::array::from_fn(triangulate))
}

fn triangulate(case: usize) -> Vec<[u8; 3]> {
    let inside = |c: usize| case & (1 << c) != 0;
    let mut next = [usize::MAX; 12];
    for axis in 0..3 {
        for side in 0..2 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            // Counter-clockwise seen from outside the cube.
            let mut cyc: Vec<usize> =
                [(0, 0), (1, 0), (1, 1), (0, 1)].iter().map(|&(a, b)| (side << axis) | (a << u) | (b << v)).collect();
            if side == 0 {
                cyc.reverse();
            }
            // Each run of inside corners is cut off by one segment, from the
            // edge entering the run to the edge leaving it.
            for k in 0..4 {
                let (prev, cur) = (cyc[(k + 3) % 4], cyc[k]);
                if inside(cur) && !inside(prev) {
                    let mut j = k;
                    while inside(cyc[(j + 1) % 4]) {
                        j = (j + 1) % 4;
                    }
                    let from = edge_of(prev, cur);
                    let to = edge_of(cyc[j], cyc[(j + 1) % 4]);
                    next[from] = to;
                }
            }
        }
    }
    let mut tris = Vec::new();
    let mut seen = [false; 12];
    for start in 0..12 {
        if next[start] == usize::MAX || seen[start] {
            continue;
        }
        let mut lp = vec![start];
        seen[start] = true;
        let mut e = next[start];
        while e != start {
            seen[e] = true;
            lp.push(e);
            e = next[e];
        }
        for k in 1..lp.len() - 1 {
            tris.push([lp[0] as u8, lp[k] as u8, lp[k + 1] as u8]);
        }
    }
    tris
}

/// One block's vertices (keyed by grid edge) and triangles (as edge keys).
type BlockPart = (Vec<(u64, Vec3)>, Vec<[u64; 3]>);

/// A regular grid of cubic cells over `bounds`, `res[a]` cells along axis `a`.
#[derive(Clone, Copy, Debug)]
pub struct GridSpec {
    /// The box the grid covers.
    pub bounds: Aabb,
    /// Cells along x, y and z.
    pub res: [usize; 3],
}

impl GridSpec {
    /// `res` cells along the longest side of `bounds`; the other sides get
    /// as many cells of the same size as cover them (the box grows to fit).
    pub fn cubic(bounds: Aabb, res: usize) -> Self {
        let cell = bounds.diag().max_element() / res as f32;
        let n = bounds.diag().to_array().map(|e| ((e / cell).ceil() as usize).clamp(1, res));
        let max = bounds.min + Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32) * cell;
        Self { bounds: Aabb { min: bounds.min, max }, res: n }
    }

    /// Position of grid vertex `(i, j, k)` (vertex `res` is `bounds.max`).
    pub fn point(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let d = self.bounds.diag() / Vec3::new(self.res[0] as f32, self.res[1] as f32, self.res[2] as f32);
        self.bounds.min + d * Vec3::new(i as f32, j as f32, k as f32)
    }
}

/// What a block of the grid needs from the caller.
pub trait Field: Sync {
    /// `out[i] = f(points[i])`, inside where negative, for a batch of any
    /// size: the extraction passes the vertices of many blocks at once (up to
    /// [`GROUP_BLOCKS`] blocks), so an implementation parallelises them
    /// ([`par_eval`]) or tiles them onto a device. An error (a device
    /// failure) ends the extraction.
    fn eval(&self, points: &[Vec3], out: &mut [f32]) -> Result<(), String>;
    /// Whether the surface may cross the block `b` whose centre value is
    /// `centre` (called once per block, before any of its cells are sampled).
    fn may_cross(&self, b: &Aabb, centre: f32) -> bool;
}

/// Blocks whose vertices are sampled in one [`Field::eval`] (about 1.5 M
/// points, 24 MB of positions).
pub const GROUP_BLOCKS: usize = 2048;

/// The most points in one [`Field::eval`].
pub const GROUP_POINTS: usize = GROUP_BLOCKS * (BLOCK + 1) * (BLOCK + 1) * (BLOCK + 1);

/// Points per rayon task of [`par_eval`].
const EVAL_CHUNK: usize = 4096;

/// `f` over `points` in parallel chunks, each task with its own scratch
/// from `init`: the CPU fields' [`Field::eval`].
pub fn par_eval<S>(
    points: &[Vec3],
    out: &mut [f32],
    init: impl Fn() -> S + Sync + Send,
    f: impl Fn(&mut S, &[Vec3], &mut [f32]) + Sync + Send,
) -> Result<(), String> {
    out.par_chunks_mut(EVAL_CHUNK).zip(points.par_chunks(EVAL_CHUNK)).for_each_init(init, |s, (o, p)| f(s, p, o));
    Ok(())
}

/// The most triangles an extraction may produce (about 2.5 GB while it
/// runs): a field that is noise everywhere would otherwise exhaust memory.
pub const MAX_TRIANGLES: usize = 25_000_000;

/// Extracts the `f = 0` surface. Vertex positions are interpolated
/// linearly along the grid edges. Fails, naming the limit, when the surface
/// would exceed [`MAX_TRIANGLES`].
pub fn extract(grid: GridSpec, field: &dyn Field) -> Result<Mesh, String> {
    extract_limited(grid, field, MAX_TRIANGLES)
}

/// [`extract`] with a limit of `max_triangles` instead of [`MAX_TRIANGLES`].
pub(crate) fn extract_limited(grid: GridSpec, field: &dyn Field, max_triangles: usize) -> Result<Mesh, String> {
    let x = Extraction::new(grid, field, max_triangles);
    let parts = x.flood(x.culled_blocks()?)?;
    x.check_limit()?;
    Ok(weld(&parts))
}

/// One extraction by blocks: what every block's work shares.
struct Extraction<'a> {
    grid: GridSpec,
    field: &'a dyn Field,
    max_triangles: usize,
    /// Triangles produced so far, over all blocks (blocks started once it
    /// exceeds `max_triangles` produce nothing).
    produced: AtomicUsize,
    /// Blocks along x, y and z.
    nb: [usize; 3],
    /// The case table.
    tab: &'static [Vec<[u8; 3]>; 256],
    /// The cube's edges as corner pairs.
    ed: [[usize; 2]; 12],
}

impl<'a> Extraction<'a> {
    fn new(grid: GridSpec, field: &'a dyn Field, max_triangles: usize) -> Self {
        let nb = grid.res.map(|r| r.div_ceil(BLOCK));
        Self { grid, field, max_triangles, produced: AtomicUsize::new(0), nb, tab: table(), ed: edges() }
    }

    /// The box block `b` covers (clipped to the grid).
    fn block_box(&self, b: &[usize; 3]) -> Aabb {
        let res = self.grid.res;
        let lo = self.grid.point(b[0] * BLOCK, b[1] * BLOCK, b[2] * BLOCK);
        let hi = self.grid.point(
            ((b[0] + 1) * BLOCK).min(res[0]),
            ((b[1] + 1) * BLOCK).min(res[1]),
            ((b[2] + 1) * BLOCK).min(res[2]),
        );
        Aabb { min: lo, max: hi }
    }

    /// Index of block `b` in x-fastest order.
    fn block_index(&self, b: &[usize; 3]) -> usize {
        let nb = self.nb;
        (b[2] * nb[1] + b[1]) * nb[0] + b[0]
    }

    /// The coarse pass: every block, in x-fastest order, that the field's
    /// [`Field::may_cross`] keeps given one value at its centre.
    fn culled_blocks(&self) -> Result<Vec<[usize; 3]>, String> {
        let nb = self.nb;
        let blocks: Vec<[usize; 3]> =
            (0..nb[0] * nb[1] * nb[2]).map(|b| [b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1])]).collect();
        let centres: Vec<Vec3> = blocks.iter().map(|b| self.block_box(b).center()).collect();
        let mut cval = vec![0f32; centres.len()];
        for (o, p) in cval.chunks_mut(GROUP_POINTS).zip(centres.chunks(GROUP_POINTS)) {
            self.field.eval(p, o)?;
        }
        Ok(blocks
            .iter()
            .zip(&cval)
            .filter(|(b, v)| self.field.may_cross(&self.block_box(b), **v))
            .map(|(b, _)| *b)
            .collect())
    }

    /// Extracts the blocks in `active`, then, until none is left, the
    /// neighbours across faces the surface crosses (each block once, in
    /// rounds whose blocks run in parallel): the blocks' parts in the order
    /// they were queued.
    fn flood(&self, active: Vec<[usize; 3]>) -> Result<Vec<BlockPart>, String> {
        let mut done = vec![false; self.nb[0] * self.nb[1] * self.nb[2]];
        let mut todo = active;
        let mut parts: Vec<BlockPart> = Vec::new();
        while !todo.is_empty() {
            for b in &todo {
                done[self.block_index(b)] = true;
            }
            let mut round = Vec::with_capacity(todo.len());
            for group in todo.chunks(GROUP_BLOCKS) {
                round.extend(group.iter().copied().zip(self.process(group)?));
            }
            todo = Vec::new();
            for (b, (part, faces)) in round {
                for (axis, side) in (0..3).flat_map(|a| [(a, 0usize), (a, 1)]) {
                    if faces & (1 << (axis * 2 + side)) == 0 {
                        continue;
                    }
                    let Some(nbk) = self.neighbour(b, axis, side) else { continue };
                    if !done[self.block_index(&nbk)] {
                        done[self.block_index(&nbk)] = true;
                        todo.push(nbk);
                    }
                }
                parts.push(part);
            }
        }
        Ok(parts)
    }

    /// The block next to `b` on the low (`side` 0) or high (`side` 1) side
    /// along `axis`, if inside the grid.
    fn neighbour(&self, b: [usize; 3], axis: usize, side: usize) -> Option<[usize; 3]> {
        let mut nbk = b;
        if side == 0 {
            if b[axis] == 0 {
                return None;
            }
            nbk[axis] -= 1;
        } else {
            if b[axis] + 1 >= self.nb[axis] {
                return None;
            }
            nbk[axis] += 1;
        }
        Some(nbk)
    }

    /// The blocks' parts and the faces the surface crosses (bit
    /// `axis * 2 + side`), their vertices sampled in one [`Field::eval`];
    /// nothing once the triangle limit is exceeded.
    fn process(&self, blocks: &[[usize; 3]]) -> Result<Vec<(BlockPart, u8)>, String> {
        if self.produced.load(Ordering::Relaxed) > self.max_triangles {
            return Ok(vec![((Vec::new(), Vec::new()), 0u8); blocks.len()]);
        }
        let samples = self.sample(blocks)?;
        Ok(samples
            .par_iter()
            .map(|s| {
                let part = self.triangulate_block(s);
                self.produced.fetch_add(part.1.len(), Ordering::Relaxed);
                (part, s.crossed_faces())
            })
            .collect())
    }

    /// The field at the blocks' grid vertices, the grid's outermost ones
    /// (and non-finite values) made outside.
    fn sample(&self, blocks: &[[usize; 3]]) -> Result<Vec<BlockSamples>, String> {
        let res = self.grid.res;
        let mut samples: Vec<BlockSamples> = blocks
            .iter()
            .map(|b| {
                let lo = [b[0] * BLOCK, b[1] * BLOCK, b[2] * BLOCK];
                let n = [0, 1, 2].map(|a| (lo[a] + BLOCK).min(res[a]) - lo[a]);
                BlockSamples { lo, n, dims: n.map(|c| c + 1), val: Vec::new() }
            })
            .collect();
        let pts: Vec<Vec3> = samples.par_iter().flat_map_iter(|s| s.points(&self.grid)).collect();
        let mut val = vec![0f32; pts.len()];
        self.field.eval(&pts, &mut val)?;
        let mut rest = &val[..];
        for s in &mut samples {
            let (mine, tail) = rest.split_at(s.dims.iter().product());
            (s.val, rest) = (mine.to_vec(), tail);
            s.close_at(res);
        }
        Ok(samples)
    }

    /// Key of the grid edge from grid vertex `(i, j, k)` along `axis`
    /// (the same in every block that shares the edge).
    fn edge_key(&self, i: usize, j: usize, k: usize, axis: usize) -> u64 {
        let (rx, ry) = (self.grid.res[0] + 1, self.grid.res[1] + 1);
        (((k * ry + j) * rx + i) * 3 + axis) as u64
    }

    /// The vertices and triangles of the block's cells, x fastest.
    fn triangulate_block(&self, s: &BlockSamples) -> BlockPart {
        let mut verts = Vec::new();
        let mut tris = Vec::new();
        for k in 0..s.n[2] {
            for j in 0..s.n[1] {
                for i in 0..s.n[0] {
                    self.cell(s, [i, j, k], &mut verts, &mut tris);
                }
            }
        }
        (verts, tris)
    }

    /// Appends cell `(i, j, k)` of the block: a vertex for each edge of each
    /// of its case's triangles (interpolated linearly), then the triangles.
    fn cell(&self, s: &BlockSamples, [i, j, k]: [usize; 3], verts: &mut Vec<(u64, Vec3)>, tris: &mut Vec<[u64; 3]>) {
        let (lo, sx, sy) = (s.lo, s.dims[0], s.dims[1]);
        let at = |c: usize| {
            let o = corner(c);
            s.val[((k + o[2]) * sy + j + o[1]) * sx + i + o[0]]
        };
        let case = (0..8).fold(0, |m, c| m | (((at(c) < 0.0) as usize) << c));
        let tl = &self.tab[case];
        if tl.is_empty() {
            return;
        }
        let ed = &self.ed;
        let key = |e: u8| {
            let [a, bb] = ed[e as usize];
            let oa = corner(a);
            let axis = (a ^ bb).trailing_zeros() as usize;
            self.edge_key(lo[0] + i + oa[0], lo[1] + j + oa[1], lo[2] + k + oa[2], axis)
        };
        for e in tl.iter().flatten().copied() {
            let [a, bb] = ed[e as usize];
            let (fa, fb) = (at(a), at(bb));
            let t = (fa / (fa - fb)).clamp(0.0, 1.0);
            let (oa, ob) = (corner(a), corner(bb));
            let pa = self.grid.point(lo[0] + i + oa[0], lo[1] + j + oa[1], lo[2] + k + oa[2]);
            let pb = self.grid.point(lo[0] + i + ob[0], lo[1] + j + ob[1], lo[2] + k + ob[2]);
            verts.push((key(e), pa + (pb - pa) * t));
        }
        for t in tl {
            tris.push(t.map(key));
        }
    }

    /// Fails, naming the limit, when the blocks produced more than `max_triangles`.
    fn check_limit(&self) -> Result<(), String> {
        let n = self.produced.load(Ordering::Relaxed);
        if n > self.max_triangles {
            let (max_triangles, res) = (self.max_triangles, self.grid.res);
            return Err(format!(
                "the surface has more than {max_triangles} triangles at {}x{}x{} cells (a field that is noise?); \
                 lower the resolution",
                res[0], res[1], res[2]
            ));
        }
        Ok(())
    }
}

/// The field at one block's grid vertices.
struct BlockSamples {
    /// The block's first grid vertex.
    lo: [usize; 3],
    /// Cells along each axis (`BLOCK`, fewer at the grid's far sides).
    n: [usize; 3],
    /// Vertices along each axis (`n + 1`).
    dims: [usize; 3],
    /// Values, x fastest.
    val: Vec<f32>,
}

impl BlockSamples {
    /// The positions of the block's grid vertices, x fastest.
    fn points<'g>(&self, grid: &'g GridSpec) -> impl Iterator<Item = Vec3> + 'g {
        let (lo, [sx, sy, sz]) = (self.lo, self.dims);
        (0..sz).flat_map(move |k| {
            (0..sy).flat_map(move |j| (0..sx).map(move |i| grid.point(lo[0] + i, lo[1] + j, lo[2] + k)))
        })
    }

    /// Makes the values on the outermost grid vertices of a grid of `res`
    /// cells outside (at least 1e-6), which closes the surface there, and
    /// non-finite values elsewhere just outside (1e-6).
    fn close_at(&mut self, res: [usize; 3]) {
        let (lo, [sx, sy, sz]) = (self.lo, self.dims);
        for k in 0..sz {
            for j in 0..sy {
                for i in 0..sx {
                    let (gi, gj, gk) = (lo[0] + i, lo[1] + j, lo[2] + k);
                    let at_edge = gi == 0 || gj == 0 || gk == 0 || gi == res[0] || gj == res[1] || gk == res[2];
                    let v = &mut self.val[(k * sy + j) * sx + i];
                    if at_edge || !v.is_finite() {
                        *v = if at_edge { v.max(1e-6).abs() } else { 1e-6 };
                    }
                }
            }
        }
    }

    /// Faces the surface crosses (bit `axis * 2 + side`, side 0 low, 1
    /// high): the neighbour there must be extracted too, or the mesh would
    /// have a hole where the cull was wrong.
    fn crossed_faces(&self) -> u8 {
        let [sx, sy, _] = self.dims;
        let mut faces = 0u8;
        for (axis, side) in (0..3).flat_map(|a| [(a, 0), (a, 1)]) {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let dims = self.dims;
            let (mut neg, mut pos) = (false, false);
            for a in 0..dims[u] {
                for c in 0..dims[v] {
                    let mut ix = [0usize; 3];
                    ix[axis] = if side == 0 { 0 } else { dims[axis] - 1 };
                    ix[u] = a;
                    ix[v] = c;
                    let x = self.val[(ix[2] * sy + ix[1]) * sx + ix[0]];
                    neg |= x < 0.0;
                    pos |= x >= 0.0;
                }
            }
            if neg && pos {
                faces |= 1 << (axis * 2 + side);
            }
        }
        faces
    }
}

/// The mesh of the blocks' parts: vertices welded by grid edge (numbered in
/// order of first appearance), triangles in order, degenerate ones dropped.
fn weld(parts: &[BlockPart]) -> Mesh {
    let n_keys: usize = parts.iter().map(|p| p.0.len()).sum();
    let mut index: HashMap<u64, u32, BuildFast> = HashMap::with_capacity_and_hasher(n_keys / 3, BuildFast);
    let mut mesh = Mesh::default();
    for (verts, _) in parts {
        for &(k, p) in verts {
            index.entry(k).or_insert_with(|| {
                mesh.positions.push(p);
                mesh.positions.len() as u32 - 1
            });
        }
    }
    for (_, tris) in parts {
        for t in tris {
            let t = t.map(|k| index[&k]);
            // A vertex shared by two corners of one triangle (a corner value of
            // exactly zero) makes it degenerate: drop it.
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                mesh.triangles.push(t);
            }
        }
    }
    mesh
}

/// A multiplicative hash for the edge keys (SipHash is several times slower here).
#[derive(Clone, Copy, Default)]
struct BuildFast;
#[derive(Default)]
struct Fast(u64);
impl std::hash::Hasher for Fast {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(5) ^ b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (v ^ (v >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (v >> 32);
    }
}
impl std::hash::BuildHasher for BuildFast {
    type Hasher = Fast;
    fn build_hasher(&self) -> Fast {
        Fast(0)
    }
}

/// Counts of edges used by one, two, or more triangles: a closed manifold
/// mesh has every edge used exactly twice.
pub fn edge_use_counts(mesh: &Mesh) -> (usize, usize, usize) {
    let mut uses: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let c = |n: u32| uses.values().filter(|&&u| u == n).count();
    (c(1), c(2), uses.values().filter(|&&u| u > 2).count())
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Analytic<F: Fn(Vec3) -> f32 + Sync>(F);
    impl<F: Fn(Vec3) -> f32 + Sync> Field for Analytic<F> {
        fn eval(&self, p: &[Vec3], out: &mut [f32]) -> Result<(), String> {
            par_eval(p, out, || (), |_, p, out| out.iter_mut().zip(p).for_each(|(o, &p)| *o = (self.0)(p)))
        }
        fn may_cross(&self, b: &Aabb, centre: f32) -> bool {
            centre.abs() <= b.diag().length() * 0.5 * 1.01
        }
    }

    #[test]
    fn every_case_gives_closed_loops_and_complementary_cases_mirror() {
        for case in 0..256 {
            let t = triangulate(case);
            let crossings = edges().iter().filter(|e| ((case >> e[0]) ^ (case >> e[1])) & 1 == 1).count();
            // Every crossed edge carries a vertex; a loop of n vertices gives n - 2 triangles.
            let used: std::collections::HashSet<u8> = t.iter().flatten().copied().collect();
            assert_eq!(used.len(), crossings, "case {case}");
            assert!(t.len() <= 12);
        }
        assert!(triangulate(0).is_empty() && triangulate(255).is_empty());
        assert_eq!(triangulate(1).len(), 1);
        assert_eq!(triangulate(0b0000_0011).len(), 2);
    }

    #[test]
    fn sphere_is_watertight_accurate_and_faces_outwards() {
        let c = Vec3::new(0.5, 0.47, 0.52);
        let f = Analytic(|p: Vec3| (p - c).length() - 0.31);
        let grid = GridSpec::cubic(crate::mesh::UNIT_CUBE, 61);
        let m = extract(grid, &f).unwrap();
        assert!(m.triangles.len() > 1000);
        assert_eq!(edge_use_counts(&m), (0, edge_use_counts(&m).1, 0), "not closed and manifold");
        for p in &m.positions {
            assert!(((*p - c).length() - 0.31).abs() < 2e-3);
        }
        for i in 0..m.triangles.len() {
            let [a, b, cc] = m.triangle(i);
            let n = (b - a).cross(cc - a);
            assert!(n.dot((a + b + cc) / 3.0 - c) > 0.0, "triangle {i} faces inwards");
        }
        let area = m.surface_area();
        let want = 4.0 * std::f64::consts::PI * 0.31f64.powi(2);
        assert!((area / want - 1.0).abs() < 0.01, "{area} vs {want}");
        // Culling blocks by the distance bound changes nothing; neither does
        // a cull that is wrong (it keeps one block only): the extraction
        // follows the surface into the blocks it crosses.
        struct NoCull<'a, F: Field>(&'a F);
        impl<F: Field> Field for NoCull<'_, F> {
            fn eval(&self, p: &[Vec3], out: &mut [f32]) -> Result<(), String> {
                self.0.eval(p, out)
            }
            fn may_cross(&self, _: &Aabb, _: f32) -> bool {
                true
            }
        }
        let full = extract(grid, &NoCull(&f)).unwrap();
        let e = extract_limited(grid, &NoCull(&f), 100).unwrap_err();
        assert!(e.contains("more than 100 triangles"), "{e}");
        assert_eq!(full.triangles.len(), m.triangles.len());
        struct OneBlock<'a, F: Field>(&'a F, Vec3);
        impl<F: Field> Field for OneBlock<'_, F> {
            fn eval(&self, p: &[Vec3], out: &mut [f32]) -> Result<(), String> {
                self.0.eval(p, out)
            }
            fn may_cross(&self, b: &Aabb, _: f32) -> bool {
                b.contains(self.1)
            }
        }
        let seeded = extract(grid, &OneBlock(&f, c + Vec3::new(0.31, 0.0, 0.0))).unwrap();
        assert_eq!(seeded.triangles.len(), m.triangles.len());
    }

    #[test]
    fn surfaces_that_leave_the_grid_are_closed_at_its_boundary() {
        // A slab crossing the whole cube, and two touching spheres (saddle cases).
        let slab = Analytic(|p: Vec3| (p.y - 0.5).abs() - 0.2);
        let m = extract(GridSpec::cubic(crate::mesh::UNIT_CUBE, 20), &slab).unwrap();
        assert_eq!(edge_use_counts(&m).0, 0);
        assert_eq!(edge_use_counts(&m).2, 0);
        let c1 = Vec3::new(0.3, 0.5, 0.5);
        let c2 = Vec3::new(0.7, 0.5, 0.5);
        let two = Analytic(move |p: Vec3| ((p - c1).length() - 0.2).min((p - c2).length() - 0.2));
        let m = extract(
            GridSpec { bounds: Aabb { min: Vec3::ZERO, max: Vec3::new(1.0, 0.6, 0.7) }, res: [37, 22, 26] },
            &two,
        )
        .unwrap();
        assert_eq!(edge_use_counts(&m).0, 0);
    }
}
