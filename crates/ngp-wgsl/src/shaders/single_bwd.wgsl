// The single network's backward, one thread per sample (as
// SingleNerfField::backward), with dL/d(r, g, b, sigma) given in d_out (4
// per sample): the forward is recomputed (the hidden layers kept), the
// heads' derivatives (softplus' = sigmoid of the raw output, c (1 - c) of
// the colours) start dz, then layer by layer from the output each layer's
// weight and bias gradients are reduced over the workgroup's samples
// (tiles) and added once per workgroup; dz goes back through the weights
// and the ReLU; the skip's and layer 0's input gradients sum into dL/d
// encoding, scattered into the hash tables. Weights read as f32.

@group(0) @binding(4) var<storage, read> d_out: array<f32>;

var<workgroup> tile_dz: array<f32, WG * WIDTH>;
var<workgroup> tile_x: array<f32, WG * MAXW>;

// A layer of nin inputs x and nout outputs with dz given: its weight and bias
// gradients, reduced over the workgroup (call in uniform control flow).
fn layer_grad(w: u32, nin: u32, nout: u32, x: ptr<function, array<f32, MAXW>>,
              dz: ptr<function, array<f32, MAXW>>, lid: u32, valid: bool) {
    for (var o = 0u; o < nout; o += 1u) { tile_dz[lid * WIDTH + o] = select(0.0, (*dz)[o], valid); }
    for (var i = 0u; i < nin; i += 1u) { tile_x[lid * MAXW + i] = select(0.0, (*x)[i], valid); }
    workgroupBarrier();
    let cols = nin + 1u;
    for (var k = lid; k < nout * cols; k += WG) {
        let o = k / cols;
        let i = k % cols;
        var acc = 0.0;
        if i == nin {
            for (var r = 0u; r < WG; r += 1u) { acc += tile_dz[r * WIDTH + o]; }
        } else {
            for (var r = 0u; r < WG; r += 1u) { acc += tile_dz[r * WIDTH + o] * tile_x[r * MAXW + i]; }
        }
        scatter_add(w + k, acc);
    }
    workgroupBarrier();
}

// dL/d input of a layer: W^T dz over its nin inputs.
fn layer_dx(w: u32, nin: u32, nout: u32, dz: ptr<function, array<f32, MAXW>>,
            dx: ptr<function, array<f32, MAXW>>) {
    let cols = nin + 1u;
    for (var i = 0u; i < nin; i += 1u) {
        var acc = 0.0;
        for (var o = 0u; o < nout; o += 1u) { acc += (*dz)[o] * f32(params[w + o * cols + i]); }
        (*dx)[i] = acc;
    }
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = thread_index(wid, nwg, lid, WG);
    let valid = t < prm.n;
    let s = min(t, prm.n - 1u);
    let pos = load_pos(s);
    var enc: array<f32, MAXW>;
    var h: array<f32, H_ACTS>;
    let r = single_forward(pos, &enc, &h);
    var dz: array<f32, MAXW>;
    dz[0] = d_out[s * 4u + 3u] * sigmoid(r.x);
    let c = vec3<f32>(sigmoid(r.y), sigmoid(r.z), sigmoid(r.w));
    for (var k = 0u; k < 3u; k += 1u) { dz[1u + k] = d_out[s * 4u + k] * c[k] * (1.0 - c[k]); }
    var d_enc: array<f32, MAXW>;
    var x: array<f32, MAXW>;
    var dx: array<f32, MAXW>;
    for (var li = 5u; li > 0u; li -= 1u) {
        let l = li - 1u;
        let w = prm.mlp_offset + single_offset(l);
        let nin = select(single_inputs(l), WIDTH, l == 4u);
        let nout = select(WIDTH, 4u, l == 4u);
        // The layer's input: the encoding (layer 0), [h2, enc] (layer 3), else the layer before's output.
        for (var i = 0u; i < nin; i += 1u) {
            if l == 0u { x[i] = enc[i]; } else if i < WIDTH { x[i] = h[(l - 1u) * WIDTH + i]; } else { x[i] = enc[i - WIDTH]; }
        }
        layer_grad(w, nin, nout, &x, &dz, lid, valid);
        layer_dx(w, nin, nout, &dz, &dx);
        if l == 0u {
            for (var j = 0u; j < N_ENC; j += 1u) { d_enc[j] += dx[j]; }
        } else {
            if l == 3u {
                for (var j = 0u; j < N_ENC; j += 1u) { d_enc[j] += dx[WIDTH + j]; }
            }
            for (var i = 0u; i < WIDTH; i += 1u) {
                dz[i] = select(0.0, dx[i], h[(l - 1u) * WIDTH + i] > 0.0);
            }
        }
    }
    if valid { scatter_encoding(pos, &d_enc); }
}
