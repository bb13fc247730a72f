// Fused NeRF field backward, one thread per sample (as
// ngp_core::field::NerfField::backward), with dL/d(r, g, b, sigma) given in
// d_out (4 per sample): the forward is recomputed, the colour MLP is back-
// propagated to its input, the features' gradients and d sigma * sigma
// (zero where the log-density was clipped) go into the density MLP, whose
// input gradient is scattered into the hash tables. Weight gradients are
// reduced per workgroup (net_backward).

@group(0) @binding(4) var<storage, read> dirs: array<f32>;
@group(0) @binding(5) var<storage, read> d_out: array<f32>;

var<workgroup> tile_dz: array<f32, WG * MAXW>;
var<workgroup> tile_x: array<f32, WG * MAXW>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid, WG);
    let valid = t < prm.n;
    let s = min(t, prm.n - 1u);
    let pos = load_pos(s);
    var enc: array<f32, MAXW>;
    encode_point(pos, &enc);
    var x = enc;
    var dacts: array<f32, ACTS_MAX>;
    net_forward(prm.mlp_offset, N_LAYERS, N_ENC, WIDTH, N_OUT, HIDDEN_ACT, OUTPUT_ACT, &x, &dacts);
    let raw = x[0];
    let sigma = exp(min(raw, MAX_LOG_DENSITY));
    var cin: array<f32, MAXW>;
    for (var j = 0u; j < GEO; j += 1u) { cin[j] = x[1u + j]; }
    sh4(vec3<f32>(dirs[s * 3u], dirs[s * 3u + 1u], dirs[s * 3u + 2u]), &cin, GEO);
    var c = cin;
    var cacts: array<f32, ACTS_MAX>;
    let c_base = prm.mlp_offset + N_WEIGHTS;
    net_forward(c_base, C_LAYERS, C_IN, C_WIDTH, 3u, C_HIDDEN_ACT, C_OUTPUT_ACT, &c, &cacts);
    var dz: array<f32, MAXW>;
    for (var k = 0u; k < 3u; k += 1u) {
        dz[k] = select(0.0, d_out[s * 4u + k] * activation_grad(C_OUTPUT_ACT, c[k]), valid);
    }
    net_backward(c_base, C_LAYERS, C_IN, C_WIDTH, 3u, C_HIDDEN_ACT, &cin, &cacts, &dz, lid, valid);
    // dz: dL/d colour input; its first GEO entries are the features' gradients.
    var dd: array<f32, MAXW>;
    dd[0] = select(0.0, d_out[s * 4u + 3u] * sigma, raw < MAX_LOG_DENSITY && valid);
    for (var j = 0u; j < GEO; j += 1u) { dd[1u + j] = dz[j]; }
    for (var o = 0u; o < N_OUT; o += 1u) { dd[o] *= activation_grad(OUTPUT_ACT, x[o]); }
    net_backward(prm.mlp_offset, N_LAYERS, N_ENC, WIDTH, N_OUT, HIDDEN_ACT, &enc, &dacts, &dd, lid, valid);
    if valid { scatter_encoding(pos, &dd); }
}
