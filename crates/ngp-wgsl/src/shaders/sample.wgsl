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

fn pcg_hash(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let k = thread_index(wid, nwg, lid, 256u);
    if k >= prm.n_values { return; }
    let key = pcg_hash(prm.seed ^ pcg_hash(prm.step + 0x9e3779b9u));
    values[k] = f32(pcg_hash(k ^ key) >> 8u) * (1.0 / 16777216.0);
}
