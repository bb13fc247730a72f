// Fused NeRF field forward, one thread per sample (as ngp_core::field::NerfField::forward):
// grid -> density MLP (output 0: log-density, sigma = exp(min(., 15)); 1..15:
// geometry features) -> [features, SH4(direction)] -> colour MLP -> RGB.
// out[s * 4 ..] = (r, g, b, sigma). The colour MLP's weights follow the
// density MLP's in `params`, read from storage (two networks' weights
// exceed the workgroup memory many adapters have).

@group(0) @binding(4) var<storage, read> dirs: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let s = thread_index(wid, nwg, lid, WG);
    if s >= prm.n { return; }
    var x: array<f32, MAXW>;
    encode_point(load_pos(s), &x);
    var acts: array<f32, ACTS_MAX>;
    net_forward(prm.mlp_offset, N_LAYERS, N_ENC, WIDTH, N_OUT, HIDDEN_ACT, OUTPUT_ACT, &x, &acts);
    let sigma = exp(min(x[0], MAX_LOG_DENSITY));
    var c: array<f32, MAXW>;
    for (var j = 0u; j < GEO; j += 1u) { c[j] = x[1u + j]; }
    sh4(vec3<f32>(dirs[s * 3u], dirs[s * 3u + 1u], dirs[s * 3u + 2u]), &c, GEO);
    net_forward(prm.mlp_offset + N_WEIGHTS, C_LAYERS, C_IN, C_WIDTH, 3u, C_HIDDEN_ACT, C_OUTPUT_ACT, &c, &acts);
    out[s * 4u] = c[0];
    out[s * 4u + 1u] = c[1];
    out[s * 4u + 2u] = c[2];
    out[s * 4u + 3u] = sigma;
}
