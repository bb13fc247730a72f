// What the hash-grid encoding kernels share (after common.wgsl and
// grid.wgsl): their uniform, the level table and the points, and the
// (point, level) of a thread: one thread per (point, level).

struct EncodeParams {
    n: u32,
    dims: u32,
    n_levels: u32,
    features: u32,
    ld_out: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> prm: EncodeParams;
@group(0) @binding(1) var<storage, read> levels: array<Level>;
@group(0) @binding(3) var<storage, read> positions: array<f32>;

struct PointLevel {
    // Point, level, and the point's position.
    i: u32,
    l: u32,
    pos: vec3<f32>,
}

fn point_level(t: u32) -> PointLevel {
    let i = t / prm.n_levels;
    var pos = vec3<f32>(0.0);
    for (var d = 0u; d < prm.dims; d += 1u) { pos[d] = positions[i * prm.dims + d]; }
    return PointLevel(i, t % prm.n_levels, pos);
}
