// The hash-grid level geometry, written once (mirrors ngp_core::grid):
// level `l` maps a point p in [0,1]^d to p * scale + 0.5; its floor is corner
// 0 of the cell, the fraction the d-linear weights. Dense levels index
// x + y*res + z*res^2 with coordinates clamped to res - 1; hashed levels
// XOR the corner times the primes (1, 2654435761, 805459861) mod T.
// Simplex levels (`simplex` = 1) skew p by F_d * sum(p) and read the d + 1
// vertices of the simplex holding it, with barycentric weights (see
// ngp_core::grid: vertex k adds 1 along the k axes with the largest
// fractions and weighs f_(k) - f_(k+1)).

struct Level {
    scale: f32,
    resolution: u32,
    entries: u32,
    // Offset of the level's first parameter within the grid parameters.
    offset: u32,
    hashed: u32,
    simplex: u32,
}

struct Corner {
    index: u32,
    weight: f32,
}

fn grid_prime(d: u32) -> u32 {
    if d == 0u { return 1u; }
    if d == 1u { return 2654435761u; }
    return 805459861u;
}

// The skew F_d = (sqrt(d + 1) - 1) / d, as ngp_core::grid::SIMPLEX_SKEW.
fn simplex_skew(dims: u32) -> f32 {
    if dims == 2u { return 0.36602542; }
    if dims == 3u { return 0.33333334; }
    return 0.41421357;
}

// The table index of integer vertex `v` at level `lv`.
fn level_index(lv: Level, v: vec3<u32>, dims: u32) -> u32 {
    var h = 0u;
    var stride = 1u;
    for (var d = 0u; d < dims; d += 1u) {
        if lv.hashed != 0u {
            h ^= v[d] * grid_prime(d);
        } else {
            h += min(v[d], lv.resolution - 1u) * stride;
            stride *= lv.resolution;
        }
    }
    if lv.hashed != 0u { h &= lv.entries - 1u; }
    return h;
}

// A point at one level, computed once for all its corners: its cell's (or,
// skewed, its simplex's) vertex 0 and fractions; on the simplex lattice
// also each axis's rank (how many axes have a larger fraction; ties: the
// lower axis first).
struct LevelPoint {
    base: vec3<u32>,
    fr: vec3<f32>,
    rank: vec3<u32>,
}

fn level_point(lv: Level, pos: vec3<f32>, dims: u32) -> LevelPoint {
    var p = vec3<f32>(0.0);
    var sum = 0.0;
    for (var d = 0u; d < dims; d += 1u) {
        p[d] = pos[d] * lv.scale + 0.5;
        sum += p[d];
    }
    var shift = 0.0;
    if lv.simplex != 0u { shift = simplex_skew(dims) * sum; }
    var lp = LevelPoint(vec3<u32>(0u), vec3<f32>(0.0), vec3<u32>(0u));
    for (var d = 0u; d < dims; d += 1u) {
        let u = p[d] + shift;
        let fl = floor(u);
        lp.fr[d] = u - fl;
        lp.base[d] = u32(max(fl, 0.0));
    }
    if lv.simplex != 0u {
        for (var a = 0u; a < dims; a += 1u) {
            for (var b = 0u; b < dims; b += 1u) {
                if lp.fr[b] > lp.fr[a] || (lp.fr[b] == lp.fr[a] && b < a) { lp.rank[a] += 1u; }
            }
        }
    }
    return lp;
}

// Vertex `c` (0..=dims) of the simplex of `lp`: it steps along the axes of
// rank < c; its weight is the fraction of rank c - 1 (1 for c = 0) less
// that of rank c (0 for c = d).
fn simplex_vertex(lv: Level, lp: LevelPoint, dims: u32, c: u32) -> Corner {
    var v = lp.base;
    var hi = 1.0;
    var lo = 0.0;
    for (var a = 0u; a < dims; a += 1u) {
        if lp.rank[a] < c { v[a] += 1u; }
        if lp.rank[a] + 1u == c { hi = lp.fr[a]; }
        if lp.rank[a] == c { lo = lp.fr[a]; }
    }
    return Corner(level_index(lv, v, dims), hi - lo);
}

// Corner `c` (bit d: upper neighbour along axis d) of the cell of `lp`.
fn cube_corner(lv: Level, lp: LevelPoint, dims: u32, c: u32) -> Corner {
    var v = lp.base;
    var w = 1.0;
    for (var d = 0u; d < dims; d += 1u) {
        let bit = (c >> d) & 1u;
        v[d] += bit;
        if bit == 1u { w *= lp.fr[d]; } else { w *= 1.0 - lp.fr[d]; }
    }
    return Corner(level_index(lv, v, dims), w);
}

// Vertices a point reads at level `lv`: its cell's 2^d corners, or its simplex's d + 1.
fn level_corners(lv: Level, dims: u32) -> u32 {
    if lv.simplex != 0u { return dims + 1u; }
    return 1u << dims;
}

// Corner `c` (below `level_corners`) of the point `lp` at level `lv`, on either lattice.
fn level_corner(lv: Level, lp: LevelPoint, dims: u32, c: u32) -> Corner {
    if lv.simplex != 0u { return simplex_vertex(lv, lp, dims, c); }
    return cube_corner(lv, lp, dims, c);
}
