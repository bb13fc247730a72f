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

// Corner `c` (bit d: upper neighbour along axis d) of `pos` at level `lv`.
fn grid_corner(lv: Level, pos: vec3<f32>, dims: u32, c: u32) -> Corner {
    var h = 0u;
    var stride = 1u;
    var w = 1.0;
    for (var d = 0u; d < dims; d += 1u) {
        let p = pos[d] * lv.scale + 0.5;
        let fl = floor(p);
        let fr = p - fl;
        let bit = (c >> d) & 1u;
        let cd = u32(max(fl, 0.0)) + bit;
        if bit == 1u { w *= fr; } else { w *= 1.0 - fr; }
        if lv.hashed != 0u {
            h ^= cd * grid_prime(d);
        } else {
            h += min(cd, lv.resolution - 1u) * stride;
            stride *= lv.resolution;
        }
    }
    if lv.hashed != 0u { h &= lv.entries - 1u; }
    return Corner(h, w);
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

// Vertex `c` (0..=dims) of the simplex holding `pos` at level `lv`.
fn simplex_corner(lv: Level, pos: vec3<f32>, dims: u32, c: u32) -> Corner {
    var p = vec3<f32>(0.0);
    var sum = 0.0;
    for (var d = 0u; d < dims; d += 1u) {
        p[d] = pos[d] * lv.scale + 0.5;
        sum += p[d];
    }
    let shift = simplex_skew(dims) * sum;
    var base = vec3<u32>(0u);
    var fr = vec3<f32>(0.0);
    for (var d = 0u; d < dims; d += 1u) {
        let u = p[d] + shift;
        let fl = floor(u);
        fr[d] = u - fl;
        base[d] = u32(max(fl, 0.0));
    }
    // Axis a's rank: the axes with a larger fraction (ties: the lower axis
    // first). Vertex c steps along the axes of rank < c; its weight is the
    // fraction of rank c - 1 (1 for c = 0) less that of rank c (0 for c = d).
    var v = base;
    var hi = 1.0;
    var lo = 0.0;
    for (var a = 0u; a < dims; a += 1u) {
        var rank = 0u;
        for (var b = 0u; b < dims; b += 1u) {
            if fr[b] > fr[a] || (fr[b] == fr[a] && b < a) { rank += 1u; }
        }
        if rank < c { v[a] += 1u; }
        if rank + 1u == c { hi = fr[a]; }
        if rank == c { lo = fr[a]; }
    }
    return Corner(level_index(lv, v, dims), hi - lo);
}

// Vertices a point reads at level `lv`: its cell's 2^d corners, or its simplex's d + 1.
fn level_corners(lv: Level, dims: u32) -> u32 {
    if lv.simplex != 0u { return dims + 1u; }
    return 1u << dims;
}

// Corner `c` (below `level_corners`) of `pos` at level `lv`, on either lattice.
fn level_corner(lv: Level, pos: vec3<f32>, dims: u32, c: u32) -> Corner {
    if lv.simplex != 0u { return simplex_corner(lv, pos, dims, c); }
    return grid_corner(lv, pos, dims, c);
}
