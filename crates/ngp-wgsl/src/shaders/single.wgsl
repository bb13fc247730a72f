// The seed's single network on one sample, as
// ngp_core::field_single::SingleNerfField: [enc, 1] -> WIDTH -> WIDTH ->
// WIDTH, [h2, enc, 1] -> WIDTH (the skip of the encoding), [h3, 1] -> 4;
// ReLU after the hidden layers, none on the output; softplus density
// (output 0) and sigmoid RGB (outputs 1..3), no view direction. Weights
// row-major `out x (in + 1)`, the bias in the last column, the layers at
// prm.mlp_offset + W_OFF1..W_OFF4 (header constants from the CPU's
// offsets; layer 0 at mlp_offset). MAXW = WIDTH + N_ENC. After field.wgsl.

// Inputs of hidden layer l (the bias column not counted).
fn single_inputs(l: u32) -> u32 {
    switch l {
        case 0u: { return N_ENC; }
        case 3u: { return WIDTH + N_ENC; }
        default: { return WIDTH; }
    }
}

// Offset of layer l's weights from prm.mlp_offset.
fn single_offset(l: u32) -> u32 {
    switch l {
        case 1u: { return W_OFF1; }
        case 2u: { return W_OFF2; }
        case 3u: { return W_OFF3; }
        case 4u: { return W_OFF4; }
        default: { return 0u; }
    }
}

// y = W [x, 1] over nin inputs and nout outputs, ReLU when `relu`.
fn single_layer(w: u32, nin: u32, nout: u32, relu: bool, x: ptr<function, array<f32, MAXW>>,
                y: ptr<function, array<f32, MAXW>>) {
    let cols = nin + 1u;
    for (var o = 0u; o < nout; o += 1u) {
        let row = w + o * cols;
        var acc = 0.0;
        for (var i = 0u; i < nin; i += 1u) { acc += f32(params[row + i]) * (*x)[i]; }
        acc += f32(params[row + nin]);
        (*y)[o] = select(acc, max(acc, 0.0), relu);
    }
}

// The network's raw outputs at `pos`; `enc` gets the encoding and h the
// four hidden layers' outputs (h[l * WIDTH + o]).
fn single_forward(pos: vec3<f32>, enc: ptr<function, array<f32, MAXW>>,
                  h: ptr<function, array<f32, H_ACTS>>) -> vec4<f32> {
    encode_point(pos, enc);
    var x = *enc;
    var y: array<f32, MAXW>;
    for (var l = 0u; l < 4u; l += 1u) {
        if l == 3u {
            for (var j = 0u; j < N_ENC; j += 1u) { x[WIDTH + j] = (*enc)[j]; }
        }
        single_layer(prm.mlp_offset + single_offset(l), single_inputs(l), WIDTH, true, &x, &y);
        for (var o = 0u; o < WIDTH; o += 1u) {
            (*h)[l * WIDTH + o] = y[o];
            x[o] = y[o];
        }
    }
    single_layer(prm.mlp_offset + W_OFF4, WIDTH, 4u, false, &x, &y);
    return vec4<f32>(y[0], y[1], y[2], y[3]);
}

// ln(1 + e^r) as the CPU's `r.exp().ln_1p()` (r itself past 15), with a
// series where 1 + e^r would round.
fn softplus(r: f32) -> f32 {
    if r > 15.0 { return r; }
    let u = exp(r);
    if u < 0.05 { return u * (1.0 - u * (0.5 - u * (1.0 / 3.0 - u * (0.25 - u * 0.2)))); }
    return log(1.0 + u);
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// ln(softplus(r)): the density pass's log-density (march.wgsl's `used` and
// the grid update take exp(min(., MAX_LOG_DENSITY)) of it).
fn single_log_density(r: f32) -> f32 {
    if r < -15.0 { return r - 0.5 * exp(r); }
    return log(softplus(r));
}
