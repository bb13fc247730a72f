// What the fused NeRF field kernels share (after field.wgsl, which gives
// the grid encoding and the density MLP's constants): the SH encoding of
// the view direction (degree 4, tiny-cuda-nn's constants, as ngp_core::sh),
// and the forward pass of a bias-free MLP whose weights start at `w_base`
// of `params` (its backward is net_bwd.wgsl). The colour MLP's constants are C_LAYERS, C_WIDTH,
// C_IN (= GEO + 16), C_WEIGHTS, C_HIDDEN_ACT, C_OUTPUT_ACT; ACTS_MAX bounds
// both networks' kept activations.

// GEO (the density MLP's outputs after the log-density that the colour
// MLP takes) and MAX_LOG_DENSITY come from the Rust side (the header and
// `nerf_constants`).

fn sh4(d: vec3<f32>, out: ptr<function, array<f32, MAXW>>, at: u32) {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    let xy = x * y;
    let xz = x * z;
    let yz = y * z;
    let x2 = x * x;
    let y2 = y * y;
    let z2 = z * z;
    (*out)[at] = 0.28209479;
    (*out)[at + 1u] = -0.48860251 * y;
    (*out)[at + 2u] = 0.48860251 * z;
    (*out)[at + 3u] = -0.48860251 * x;
    (*out)[at + 4u] = 1.0925484 * xy;
    (*out)[at + 5u] = -1.0925484 * yz;
    (*out)[at + 6u] = 0.9461747 * z2 - 0.31539157;
    (*out)[at + 7u] = -1.0925484 * xz;
    (*out)[at + 8u] = 0.5462742 * x2 - 0.5462742 * y2;
    (*out)[at + 9u] = 0.5900436 * y * (-3.0 * x2 + y2);
    (*out)[at + 10u] = 2.8906114 * xy * z;
    (*out)[at + 11u] = 0.4570458 * y * (1.0 - 5.0 * z2);
    (*out)[at + 12u] = 0.37317633 * z * (5.0 * z2 - 3.0);
    (*out)[at + 13u] = 0.4570458 * x * (1.0 - 5.0 * z2);
    (*out)[at + 14u] = 1.4453057 * z * (x2 - y2);
    (*out)[at + 15u] = 0.5900436 * x * (-x2 + 3.0 * y2);
}

// Forward through n_layers layers (n_in0 -> width ... -> n_out); on return
// `x` holds the output and acts[l * width + o] each layer's outputs.
fn net_forward(w_base: u32, n_layers: u32, n_in0: u32, width: u32, n_out: u32, hid: u32, outa: u32,
               x: ptr<function, array<f32, MAXW>>, acts: ptr<function, array<f32, ACTS_MAX>>) {
    var y: array<f32, MAXW>;
    var off = w_base;
    for (var l = 0u; l < n_layers; l += 1u) {
        let nin = select(width, n_in0, l == 0u);
        let last = l + 1u == n_layers;
        let nout = select(width, n_out, last);
        let act = select(hid, outa, last);
        for (var o = 0u; o < nout; o += 1u) {
            var acc = 0.0;
            let row = off + o * nin;
            for (var i = 0u; i < nin; i += 1u) { acc += f32(params[row + i]) * (*x)[i]; }
            y[o] = activate(act, acc);
            (*acts)[l * width + o] = y[o];
        }
        for (var o = 0u; o < nout; o += 1u) { (*x)[o] = y[o]; }
        off += nin * nout;
    }
}
