// Hash-grid encoding forward: one thread per (point, level).
// out[i * ld_out + l * features + f] = sum_c w_c * table[offset_l + index_c * features + f].
// `store` (f32 or f16) is set by the header; encode.wgsl gives the rest.

@group(0) @binding(2) var<storage, read> table: array<store>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid, 64u);
    if t >= prm.n * prm.n_levels { return; }
    let pl = point_level(t);
    let i = pl.i;
    let l = pl.l;
    let pos = pl.pos;
    let lv = levels[l];
    var acc: array<f32, 8>;
    let lp = level_point(lv, pos, prm.dims);
    for (var c = 0u; c < level_corners(lv, prm.dims); c += 1u) {
        let k = level_corner(lv, lp, prm.dims, c);
        let base = lv.offset + k.index * prm.features;
        for (var f = 0u; f < prm.features; f += 1u) {
            acc[f] += k.weight * f32(table[base + f]);
        }
    }
    for (var f = 0u; f < prm.features; f += 1u) {
        out[i * prm.ld_out + l * prm.features + f] = acc[f];
    }
}
