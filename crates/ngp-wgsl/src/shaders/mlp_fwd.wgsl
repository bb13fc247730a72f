// Fully fused field forward: per thread one point; the hash lookups, the
// feature concatenation and every layer of the bias-free MLP in one launch.
// The MLP's weights are loaded into workgroup memory once per workgroup
// (in `store` precision: f16 with 16-bit storage); arithmetic is f32.

@group(0) @binding(4) var<storage, read_write> out: array<f32>;

var<workgroup> w_sh: array<store, N_WEIGHTS>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    for (var k = lid; k < N_WEIGHTS; k += WG) { w_sh[k] = params[prm.mlp_offset + k]; }
    workgroupBarrier();
    let s = thread_index(wid, nwg, lid, WG);
    if s >= prm.n { return; }
    var x: array<f32, MAXW>;
    encode_point(load_pos(s), &x);
    var y: array<f32, MAXW>;
    var off = 0u;
    for (var l = 0u; l < N_LAYERS; l += 1u) {
        let nin = layer_in(l);
        let nout = layer_out(l);
        let act = layer_act(l);
        for (var o = 0u; o < nout; o += 1u) {
            var acc = 0.0;
            let row = off + o * nin;
            for (var i = 0u; i < nin; i += 1u) { acc += f32(w_sh[row + i]) * x[i]; }
            y[o] = activate(act, acc);
        }
        for (var o = 0u; o < nout; o += 1u) { x[o] = y[o]; }
        off += nin * nout;
    }
    for (var o = 0u; o < N_OUT; o += 1u) { out[s * N_OUT + o] = x[o]; }
}
