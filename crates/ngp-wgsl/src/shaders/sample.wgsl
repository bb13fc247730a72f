// Uniform random numbers in [0, 1) for training batches: value k of a step
// is a hash of (seed, step, k), mirrored by `sample::uniform` in Rust.

struct SampleParams {
    n_values: u32,
    seed: u32,
    step: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> prm: SampleParams;
@group(0) @binding(1) var<storage, read_write> values: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let k = thread_index(wid, nwg, lid, 256u);
    if k >= prm.n_values { return; }
    values[k] = random_value(step_key(prm.seed, prm.step), k);
}
