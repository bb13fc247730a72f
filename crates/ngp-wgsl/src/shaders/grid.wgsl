// The hash-grid level geometry, written once (mirrors ngp_core::grid):
// level `l` maps a point p in [0,1]^d to p * scale + 0.5; its floor is corner
// 0 of the cell, the fraction the d-linear weights. Dense levels index
// x + y*res + z*res^2 with coordinates clamped to res - 1; hashed levels
// XOR the corner times the primes (1, 2654435761, 805459861) mod T.

struct Level {
    scale: f32,
    resolution: u32,
    entries: u32,
    // Offset of the level's first parameter within the grid parameters.
    offset: u32,
    hashed: u32,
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
