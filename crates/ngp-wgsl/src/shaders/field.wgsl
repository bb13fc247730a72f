// What the fused field kernels share: their uniform, the first four
// bindings, the point loader and the encoding of one point into the first
// layer's input (N_LEVELS * FEATURES values, level-major as ngp_core).
// Needs the header constants DIMS, N_LEVELS, FEATURES, N_ENC, WIDTH,
// N_LAYERS, N_OUT, MAXW, and common.wgsl + grid.wgsl before it.

struct MlpParams {
    n: u32,
    // 0: points from `positions`; 1: pixel centres of a width x height grid.
    pos_mode: u32,
    width: u32,
    height: u32,
    // Offset of the first MLP weight in `params`.
    mlp_offset: u32,
    loss: u32,
    loss_delta: f32,
    // 1 / (values in the batch): the loss gradient's scale.
    inv_count: f32,
}

@group(0) @binding(0) var<uniform> prm: MlpParams;
@group(0) @binding(1) var<storage, read> levels: array<Level>;
// The flat parameter vector (grid levels, then the MLP's layers).
@group(0) @binding(2) var<storage, read> params: array<store>;
@group(0) @binding(3) var<storage, read> positions: array<f32>;

fn load_pos(s: u32) -> vec3<f32> {
    var pos = vec3<f32>(0.0);
    if prm.pos_mode == 1u {
        pos.x = (f32(s % prm.width) + 0.5) / f32(prm.width);
        pos.y = (f32(s / prm.width) + 0.5) / f32(prm.height);
    } else {
        for (var d = 0u; d < DIMS; d += 1u) { pos[d] = positions[s * DIMS + d]; }
    }
    return pos;
}

fn encode_point(pos: vec3<f32>, x: ptr<function, array<f32, MAXW>>) {
    for (var j = 0u; j < MAXW; j += 1u) { (*x)[j] = 0.0; }
    for (var l = 0u; l < N_LEVELS; l += 1u) {
        let lv = levels[l];
        let lp = level_point(lv, pos, DIMS);
        for (var c = 0u; c < level_corners(lv, DIMS); c += 1u) {
            let k = level_corner(lv, lp, DIMS, c);
            let base = lv.offset + k.index * FEATURES;
            for (var f = 0u; f < FEATURES; f += 1u) {
                (*x)[l * FEATURES + f] += k.weight * f32(params[base + f]);
            }
        }
    }
}

fn layer_in(l: u32) -> u32 {
    return select(WIDTH, N_ENC, l == 0u);
}

fn layer_out(l: u32) -> u32 {
    return select(WIDTH, N_OUT, l + 1u == N_LAYERS);
}

fn layer_act(l: u32) -> u32 {
    return select(HIDDEN_ACT, OUTPUT_ACT, l + 1u == N_LAYERS);
}
