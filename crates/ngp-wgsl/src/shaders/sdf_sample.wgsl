// An SDF training batch drawn on the device, one thread per sample, for
// step `prm.step`: instant-ngp's kinds at the indices ngp_core::sdf::kind
// gives them (per KIND_PERIOD indices: SURFACE_KINDS on the surface by
// area, NEAR_KINDS near it with logistic offsets, one uniform in the
// region), the target distances from the BVH (bvh.wgsl: 0 on the surface,
// the signed distance within the offset's bound near it, unbounded for
// uniform points), and with `prm.probes` the Eikonal term's four
// tetrahedron probes of each uniform sample (as ngp_core::sdf::eikonal_probes
// lays them out). Random values are a hash of (seed, step, sample, draw):
// the same distribution as the CPU's MeshTruth::sample_batch, not its
// stream. Needs common.wgsl, the generated SDF constants and bvh.wgsl.

struct SdfSampleParams {
    n: u32,
    seed: u32,
    step: u32,
    // 1: write the Eikonal probes.
    probes: u32,
    region_lo: vec3<f32>,
    n_tris: u32,
    region_size: vec3<f32>,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> prm: SdfSampleParams;
// The surface sampler's area CDF, in the mesh's triangle order.
@group(0) @binding(1) var<storage, read> cdf: array<f32>;
// The BVH index of each of the mesh's triangles.
@group(0) @binding(2) var<storage, read> bvh_index: array<u32>;
@group(0) @binding(3) var<storage, read_write> positions: array<f32>;
@group(0) @binding(4) var<storage, read_write> targets: array<f32>;
@group(0) @binding(5) var<storage, read_write> probes: array<f32>;

// Random values a sample may draw.
const DRAWS: u32 = 8u;
const KIND_SURFACE: u32 = 0u;
const KIND_NEAR: u32 = 1u;
const KIND_UNIFORM: u32 = 2u;

// ngp_core::sdf::kind.
fn kind(i: u32) -> u32 {
    let r = i % KIND_PERIOD;
    if r < SURFACE_KINDS { return KIND_SURFACE; }
    if r < SURFACE_KINDS + NEAR_KINDS { return KIND_NEAR; }
    return KIND_UNIFORM;
}

fn draw(key: u32, i: u32, j: u32) -> f32 {
    return random_value(key, i * DRAWS + j);
}

// SurfaceSampler::sample from draws j .. j + 2: a triangle by area (the first
// whose CDF reaches u), then a uniform point of it.
fn surface_point(key: u32, i: u32, j: u32) -> vec3<f32> {
    let u = draw(key, i, j);
    var lo = 0u;
    var hi = prm.n_tris;
    while lo < hi {
        let mid = (lo + hi) / 2u;
        if cdf[mid] < u { lo = mid + 1u; } else { hi = mid; }
    }
    var a = draw(key, i, j + 1u);
    var b = draw(key, i, j + 2u);
    if a + b > 1.0 {
        a = 1.0 - a;
        b = 1.0 - b;
    }
    let t = triangle(bvh_index[min(lo, prm.n_tris - 1u)]);
    return t.a + (t.b - t.a) * a + (t.c - t.a) * b;
}

// A logistic offset coordinate of scale NEAR_SCALE (stddev NEAR_STDDEV).
fn logistic(key: u32, i: u32, j: u32) -> f32 {
    let u = clamp(draw(key, i, j), LOGISTIC_CLAMP, 1.0 - LOGISTIC_CLAMP);
    return NEAR_SCALE * log(u / (1.0 - u));
}

fn write_probes(i: u32, p: vec3<f32>) {
    let j = i / KIND_PERIOD;
    for (var k = 0u; k < 4u; k += 1u) {
        let q = p + TETRA[k] * EIKONAL_H;
        for (var d = 0u; d < 3u; d += 1u) { probes[(4u * j + k) * 3u + d] = q[d]; }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 64u);
    if i >= prm.n { return; }
    let key = step_key(prm.seed, prm.step);
    var p: vec3<f32>;
    var t = 0.0;
    switch kind(i) {
        case KIND_SURFACE: { p = surface_point(key, i, 0u); }
        case KIND_NEAR: {
            let off = vec3<f32>(logistic(key, i, 0u), logistic(key, i, 1u), logistic(key, i, 2u));
            p = surface_point(key, i, 3u) + off;
            t = signed_distance_within(p, length(off) * NEAR_BOUND_SCALE + NEAR_BOUND_EPS);
        }
        default: {
            p = prm.region_lo + vec3<f32>(draw(key, i, 0u), draw(key, i, 1u), draw(key, i, 2u)) * prm.region_size;
            t = signed_distance_within(p, F32_MAX);
            if prm.probes == 1u { write_probes(i, p); }
        }
    }
    for (var d = 0u; d < 3u; d += 1u) { positions[i * 3u + d] = p[d]; }
    targets[i] = t;
}
