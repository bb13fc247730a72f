// Gradient scatter with float atomics (SHADER_FLOAT32_ATOMIC): the target of
// every kernel that accumulates a gradient is @group(1) @binding(0).
@group(1) @binding(0) var<storage, read_write> grad: array<atomic<f32>>;

fn scatter_add(i: u32, v: f32) {
    if v != 0.0 { atomicAdd(&grad[i], v); }
}
