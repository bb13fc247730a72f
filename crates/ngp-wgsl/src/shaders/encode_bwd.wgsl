// Hash-grid encoding backward: one thread per (point, level) scatters
// w_c * d_enc into the gradient of each corner's entry (scatter_add comes
// from scatter_atomic.wgsl or scatter_cas.wgsl).

@group(0) @binding(2) var<storage, read> d_enc: array<f32>;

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
    let lp = level_point(lv, pos, prm.dims);
    for (var c = 0u; c < level_corners(lv, prm.dims); c += 1u) {
        let k = level_corner(lv, lp, prm.dims, c);
        let base = lv.offset + k.index * prm.features;
        for (var f = 0u; f < prm.features; f += 1u) {
            scatter_add(base + f, k.weight * d_enc[i * prm.ld_out + l * prm.features + f]);
        }
    }
}
