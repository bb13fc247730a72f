// The single network's forward, one thread per sample (after single.wgsl):
// `main` writes out[s * 4 ..] = (r, g, b, sigma), the split field's layout
// (nerf_fwd.wgsl); `density` writes out[s] = ln(sigma), the density pass's
// log-density (one float per sample).

@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let s = thread_index(wid, nwg, lid, WG);
    if s >= prm.n { return; }
    var enc: array<f32, MAXW>;
    var h: array<f32, H_ACTS>;
    let r = single_forward(load_pos(s), &enc, &h);
    out[s * 4u] = sigmoid(r.y);
    out[s * 4u + 1u] = sigmoid(r.z);
    out[s * 4u + 2u] = sigmoid(r.w);
    out[s * 4u + 3u] = softplus(r.x);
}

@compute @workgroup_size(WG)
fn density(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let s = thread_index(wid, nwg, lid, WG);
    if s >= prm.n { return; }
    var enc: array<f32, MAXW>;
    var h: array<f32, H_ACTS>;
    let r = single_forward(load_pos(s), &enc, &h);
    out[s] = single_log_density(r.x);
}
