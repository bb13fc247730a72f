// Backward through a bias-free MLP (the inverse of nerf.wgsl's net_forward),
// for kernels that declare the workgroup tiles tile_dz and tile_x
// (WG x MAXW) and compose a scatter snippet.

// Backward of net_forward: `dz` holds dL/d(pre-activation) of the output
// layer on entry and dL/d input on return; `x0` is the network's input.
// Weight gradients are reduced over the workgroup's points (tiles) and
// added to global memory once per workgroup. Call in uniform control flow.
fn net_backward(w_base: u32, n_layers: u32, n_in0: u32, width: u32, n_out: u32, hid: u32,
                x0: ptr<function, array<f32, MAXW>>, acts: ptr<function, array<f32, ACTS_MAX>>,
                dz: ptr<function, array<f32, MAXW>>, lid: u32, valid: bool) {
    var off = w_base + n_in0 * select(n_out, width, n_layers > 1u)
        + (n_layers - min(n_layers, 2u)) * width * width + select(0u, width * n_out, n_layers > 1u);
    for (var li = n_layers; li > 0u; li -= 1u) {
        let l = li - 1u;
        let nin = select(width, n_in0, l == 0u);
        let nout = select(width, n_out, l + 1u == n_layers);
        off -= nin * nout;
        for (var o = 0u; o < nout; o += 1u) { tile_dz[lid * MAXW + o] = (*dz)[o]; }
        for (var i = 0u; i < nin; i += 1u) {
            var xin = (*x0)[i];
            if l > 0u { xin = (*acts)[(l - 1u) * width + i]; }
            tile_x[lid * MAXW + i] = select(0.0, xin, valid);
        }
        var dp: array<f32, MAXW>;
        for (var i = 0u; i < nin; i += 1u) {
            var acc = 0.0;
            for (var o = 0u; o < nout; o += 1u) { acc += (*dz)[o] * f32(params[off + o * nin + i]); }
            if l > 0u { acc *= activation_grad(hid, (*acts)[(l - 1u) * width + i]); }
            dp[i] = acc;
        }
        workgroupBarrier();
        for (var k = lid; k < nin * nout; k += WG) {
            let o = k / nin;
            let i = k % nin;
            var acc = 0.0;
            for (var r = 0u; r < WG; r += 1u) { acc += tile_dz[r * MAXW + o] * tile_x[r * MAXW + i]; }
            scatter_add(off + k, acc);
        }
        workgroupBarrier();
        for (var i = 0u; i < MAXW; i += 1u) { (*dz)[i] = dp[i]; }
    }
}
