// The EMA of the weights after an Adam step, as ngp_core::adam::Adam::step
// keeps it: ema = a * ema + b * params, with (a, b) from
// ngp_core::adam::ema_coefficients on the host (tiny-cuda-nn's debiased Ema).

struct EmaParams {
    n: u32,
    a: f32,
    b: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> prm: EmaParams;
@group(0) @binding(1) var<storage, read> params: array<f32>;
@group(0) @binding(2) var<storage, read_write> ema: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 256u);
    if i >= prm.n { return; }
    ema[i] = prm.a * ema[i] + prm.b * params[i];
}
