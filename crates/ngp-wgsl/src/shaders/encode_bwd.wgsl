// Hash-grid encoding backward: one thread per (point, level) scatters
// w_c * d_enc into the gradient of each corner's entry (scatter_add comes
// from scatter_atomic.wgsl or scatter_cas.wgsl).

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
@group(0) @binding(2) var<storage, read> positions: array<f32>;
@group(0) @binding(3) var<storage, read> d_enc: array<f32>;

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
    for (var c = 0u; c < (1u << prm.dims); c += 1u) {
        let k = grid_corner(lv, pos, prm.dims, c);
        let base = lv.offset + k.index * prm.features;
        for (var f = 0u; f < prm.features; f += 1u) {
            scatter_add(base + f, k.weight * d_enc[i * prm.ld_out + l * prm.features + f]);
        }
    }
}
