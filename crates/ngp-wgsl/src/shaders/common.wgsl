// Shared helpers of every ngp kernel. Composed (prepended) into each kernel by
// shaders.rs, after the generated header; never copied into a kernel file.

// Activations, numbered as `shaders::act_code` (mirrors ngp_core::mlp).
const ACT_NONE: u32 = 0u;
const ACT_RELU: u32 = 1u;
const ACT_SIGMOID: u32 = 2u;
const ACT_EXP: u32 = 3u;
const ACT_SOFTPLUS: u32 = 4u;

fn activate(a: u32, x: f32) -> f32 {
    switch a {
        case 1u: { return max(x, 0.0); }
        case 2u: { return 1.0 / (1.0 + exp(-x)); }
        case 3u: { return exp(x); }
        case 4u: {
            if x > 15.0 { return x; }
            return log(1.0 + exp(x));
        }
        default: { return x; }
    }
}

// d act / d x in terms of the activation's output y.
fn activation_grad(a: u32, y: f32) -> f32 {
    switch a {
        case 1u: { return select(0.0, 1.0, y > 0.0); }
        case 2u: { return y * (1.0 - y); }
        case 3u: { return y; }
        case 4u: { return 1.0 - exp(-y); }
        default: { return 1.0; }
    }
}

// Losses, numbered as `shaders::loss_code` (mirrors ngp_core::config::Loss::eval):
// returns (loss, d loss / d x).
fn loss_eval(kind: u32, delta: f32, x: f32, t: f32) -> vec2<f32> {
    let d = x - t;
    switch kind {
        case 1u: { return vec2<f32>(abs(d), sign(d)); }
        case 2u: {
            if abs(d) <= delta { return vec2<f32>(0.5 * d * d / delta, d / delta); }
            return vec2<f32>(abs(d) - 0.5 * delta, sign(d));
        }
        case 3u: {
            let s = x * x + 0.01;
            return vec2<f32>(d * d / s, 2.0 * d / s);
        }
        case 4u: {
            let s = 1.0 / (abs(t) + 0.01);
            return vec2<f32>(abs(d) * s, sign(d) * s);
        }
        default: { return vec2<f32>(d * d, 2.0 * d); }
    }
}

// The global index of a thread in a 2D grid of workgroups of `wg` threads
// (dispatches larger than 65535 workgroups wrap into y; see Kernel::dispatch).
fn thread_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32, wg: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * wg + lid;
}

fn workgroup_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}

// PCG hash (mirrored by `sample::pcg_hash` in Rust).
fn pcg_hash(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

// The key of a step's random values, and value k in [0, 1) (as `sample::uniform`).
fn step_key(seed: u32, step: u32) -> u32 {
    return pcg_hash(seed ^ pcg_hash(step + 0x9e3779b9u));
}

fn random_value(key: u32, k: u32) -> f32 {
    return f32(pcg_hash(k ^ key) >> 8u) * (1.0 / 16777216.0);
}
