// Hash-grid encoding forward: one thread per (point, level).
// out[i * ld_out + l * features + f] = sum_c w_c * table[offset_l + index_c * features + f].
// `store` (f32 or f16) is set by the header.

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
@group(0) @binding(2) var<storage, read> table: array<store>;
@group(0) @binding(3) var<storage, read> positions: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid, 64u);
    if t >= prm.n * prm.n_levels { return; }
    let i = t / prm.n_levels;
    let l = t % prm.n_levels;
    let lv = levels[l];
    var pos = vec3<f32>(0.0);
    for (var d = 0u; d < prm.dims; d += 1u) { pos[d] = positions[i * prm.dims + d]; }
    var acc: array<f32, 8>;
    for (var c = 0u; c < (1u << prm.dims); c += 1u) {
        let k = grid_corner(lv, pos, prm.dims, c);
        let base = lv.offset + k.index * prm.features;
        for (var f = 0u; f < prm.features; f += 1u) {
            acc[f] += k.weight * f32(table[base + f]);
        }
    }
    for (var f = 0u; f < prm.features; f += 1u) {
        out[i * prm.ld_out + l * prm.features + f] = acc[f];
    }
}
