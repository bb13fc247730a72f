// Loss snippet of the fused backward: dL/d output given in a buffer
// (`n x N_OUT`), no statistics. For the MLP backward op on its own.

@group(0) @binding(4) var<storage, read> d_out: array<f32>;

fn output_grad(s: u32, valid: bool, pos: vec3<f32>, y: ptr<function, array<f32, MAXW>>,
               dy: ptr<function, array<f32, MAXW>>) {
    for (var o = 0u; o < N_OUT; o += 1u) { (*dy)[o] = d_out[s * N_OUT + o]; }
}

fn finish_stats(lid: u32, group: u32) {}
