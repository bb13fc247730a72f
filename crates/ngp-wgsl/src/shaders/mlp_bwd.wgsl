// Fully fused field backward: per thread one point. The forward pass is
// recomputed in registers (activations of every layer kept), the loss
// snippet gives dL/d output, then layer by layer from the output:
// - each thread's dz and layer input go to workgroup tiles, and the layer's
//   weight gradient dW[o][i] = sum over the workgroup's points of dz[o] x[i]
//   is reduced in the workgroup, then added to global memory once per
//   workgroup (scatter_add);
// - dz is propagated through W and the hidden activation;
// finally the encoding's gradient is scattered into the hash tables.
// Weights are read from `params` (the f32 master copy).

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
    // Forward, keeping every layer's output: layer l at acts[l * WIDTH ..].
    var acts: array<f32, N_ACTS>;
    var x = enc;
    var y: array<f32, MAXW>;
    var off = 0u;
    for (var l = 0u; l < N_LAYERS; l += 1u) {
        let nin = layer_in(l);
        let nout = layer_out(l);
        let act = layer_act(l);
        for (var o = 0u; o < nout; o += 1u) {
            var acc = 0.0;
            let row = prm.mlp_offset + off + o * nin;
            for (var i = 0u; i < nin; i += 1u) { acc += f32(params[row + i]) * x[i]; }
            y[o] = activate(act, acc);
            acts[l * WIDTH + o] = y[o];
        }
        for (var o = 0u; o < nout; o += 1u) { x[o] = y[o]; }
        off += nin * nout;
    }
    var dz: array<f32, MAXW>;
    output_grad(s, valid, pos, &x, &dz);
    for (var o = 0u; o < N_OUT; o += 1u) {
        dz[o] = select(0.0, dz[o] * activation_grad(OUTPUT_ACT, x[o]), valid);
    }
    finish_stats(lid, workgroup_index(wid, nwg));
    off = N_WEIGHTS;
    for (var li = N_LAYERS; li > 0u; li -= 1u) {
        let l = li - 1u;
        let nin = layer_in(l);
        let nout = layer_out(l);
        off -= nin * nout;
        for (var o = 0u; o < nout; o += 1u) { tile_dz[lid * MAXW + o] = dz[o]; }
        for (var i = 0u; i < nin; i += 1u) {
            var xin = enc[i];
            if l > 0u { xin = acts[(l - 1u) * WIDTH + i]; }
            tile_x[lid * MAXW + i] = select(0.0, xin, valid);
        }
        var dp: array<f32, MAXW>;
        for (var i = 0u; i < nin; i += 1u) {
            var acc = 0.0;
            for (var o = 0u; o < nout; o += 1u) {
                acc += dz[o] * f32(params[prm.mlp_offset + off + o * nin + i]);
            }
            if l > 0u { acc *= activation_grad(HIDDEN_ACT, acts[(l - 1u) * WIDTH + i]); }
            dp[i] = acc;
        }
        workgroupBarrier();
        for (var k = lid; k < nin * nout; k += WG) {
            let o = k / nin;
            let i = k % nin;
            var acc = 0.0;
            for (var r = 0u; r < WG; r += 1u) { acc += tile_dz[r * MAXW + o] * tile_x[r * MAXW + i]; }
            scatter_add(prm.mlp_offset + off + k, acc);
        }
        workgroupBarrier();
        dz = dp;
    }
    // dz is now dL/d encoding.
    if valid { scatter_encoding(pos, &dz); }
}
