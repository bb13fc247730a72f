// The proposal sampler on the device (as ngp_core::nerf::sampler's
// `Sampler::Proposal` and ops::proposal_level), one thread per ray
// (training rays; render rays, mode 1, sample without jitter), composed after march.wgsl (its uniform `prm`, ray geometry, spans,
// `s_to_t`, `sample_field`, the fine edges and the compacted samples).
// Per proposal level, in order:
// - `prop_samples`: the level's interval edges in the normalised ray
//   coordinate s (stratified at the first level, else by inverse-CDF
//   sampling of the previous level's weights), as distances, and the
//   field positions of its samples (jittered in their stratum at the first
//   level, interval middles after);
// - the level's network (mlp_fwd.wgsl) writes each sample's density;
// - `prop_weights`: the weights `w_i = T_i alpha_i`, and at the last level
//   the fine edges (`proposal_n + 1` per ray) by inverse-CDF sampling;
// then march.wgsl's count / scan / fill take the fine samples, and after
// the main field's forward and compositing:
// - `prop_loss`: mip-NeRF 360's interlevel loss of the level's weights
//   against the fine weights (held constant) and its gradient in the
//   level's densities, into the network's dL/d output (mlp_bwd.wgsl).

struct ProposalParams {
    // Samples of this level per ray.
    n: u32,
    // Samples of the previous level per ray (0: this is the first level).
    n_prev: u32,
    // Fine samples per ray drawn from this level (the last level; 0: none).
    n1: u32,
    // The level's index, in the key of its random values.
    level: u32,
    // Weight of the uniform PDF in the inverse-CDF mixture.
    mix: f32,
    // The loss weight per ray (loss_weight / rays).
    scale: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(26) var<uniform> pp: ProposalParams;
// The previous level's s-edges (n_prev + 1 per ray) and weights (n_prev per ray).
@group(0) @binding(27) var<storage, read> prev_s: array<f32>;
@group(0) @binding(28) var<storage, read> prev_w: array<f32>;
// This level's edges: s (n + 1 per ray), and distances along the ray.
@group(0) @binding(29) var<storage, read_write> lv_s: array<f32>;
@group(0) @binding(30) var<storage, read_write> lv_t: array<f32>;
// This level's samples in field coordinates (3 per sample, n per ray).
@group(0) @binding(31) var<storage, read_write> lv_pos: array<f32>;
// The level's network's output: one density per sample.
@group(0) @binding(32) var<storage, read> lv_sigma: array<f32>;
// The level's weights (n per ray).
@group(0) @binding(33) var<storage, read_write> lv_w: array<f32>;
// dL/d density of the level's samples (the network's dL/d output).
@group(0) @binding(34) var<storage, read_write> lv_dsig: array<f32>;
// Per ray: its interlevel loss at this level (scaled).
@group(0) @binding(35) var<storage, read_write> lv_loss: array<f32>;
// The main field's outputs on the compacted samples: r, g, b, sigma.
@group(0) @binding(36) var<storage, read> field_out: array<f32>;

// The key of the random values of level `level` at this step.
fn prop_key(level: u32) -> u32 {
    return pcg_hash(step_key(prm.seed, prm.step) ^ (0x3c6ef372u + level));
}

// Value k of a level's random values: the middle (0.5) for render rays
// (mode 1), as the CPU's evaluation samples without jitter.
fn prop_random(key: u32, k: u32) -> f32 {
    if prm.mode == 1u { return 0.5; }
    return random_value(key, k);
}

// Ray r's span (march.wgsl's sample_span, as sampler::ray_span); (0, 1e-3)
// for a ray that misses it.
fn ray_span(r: u32) -> vec2<f32> {
    let o = vec3<f32>(ray_geo[r * 8u], ray_geo[r * 8u + 1u], ray_geo[r * 8u + 2u]);
    let d = vec3<f32>(ray_geo[r * 8u + 3u], ray_geo[r * 8u + 4u], ray_geo[r * 8u + 5u]);
    let span = sample_span(o, d);
    if !(span.x <= span.y) { return vec2<f32>(0.0, 1e-3); }
    return span;
}

// Edge i and weight i of the intervals inverse_cdf samples: the previous
// level's, or this level's.
fn src_edge(from_prev: bool, i: u32) -> f32 {
    if from_prev { return prev_s[i]; }
    return lv_s[i];
}

fn src_weight(from_prev: bool, i: u32) -> f32 {
    if from_prev { return prev_w[i]; }
    return lv_w[i];
}

// The mixture PDF's mass of interval j (sampler::inverse_cdf): edges from
// `e0`, weights from `w0` with their total `total`, span length `len`.
fn mix_mass(from_prev: bool, e0: u32, w0: u32, j: u32, total: f32, len: f32) -> f32 {
    let width = src_edge(from_prev, e0 + j + 1u) - src_edge(from_prev, e0 + j);
    return (1.0 - pp.mix) * (src_weight(from_prev, w0 + j) + 1e-5) / total + pp.mix * width / max(len, 1e-12);
}

// Inverse-CDF sampling (sampler::inverse_cdf) of `n` intervals (edges from
// `e0`, weights from `w0`, of the previous level or of this one):
// `n_edges` sorted positions from stratified quantiles offset by `u0`,
// written to `lv_s` (from_prev) or to `fine`, from `out0`.
fn inverse_cdf(from_prev: bool, e0: u32, w0: u32, n: u32, n_edges: u32, u0: f32, out0: u32) {
    var total = 0.0;
    for (var j = 0u; j < n; j += 1u) { total += src_weight(from_prev, w0 + j) + 1e-5; }
    let len = src_edge(from_prev, e0 + n) - src_edge(from_prev, e0);
    var j = 0u;
    var c = 0.0;
    var p = mix_mass(from_prev, e0, w0, 0u, total, len);
    for (var k = 0u; k < n_edges; k += 1u) {
        let u = min((f32(k) + u0) / f32(n_edges), 1.0 - 1e-7);
        while j + 1u < n && c + p <= u {
            c += p;
            j += 1u;
            p = mix_mass(from_prev, e0, w0, j, total, len);
        }
        let f = clamp((u - c) / max(p, 1e-12), 0.0, 1.0);
        let a = src_edge(from_prev, e0 + j);
        let x = a + f * (src_edge(from_prev, e0 + j + 1u) - a);
        if from_prev { lv_s[out0 + k] = x; } else { fine[out0 + k] = x; }
    }
}

@compute @workgroup_size(64)
fn prop_samples(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let n = pp.n;
    let e0 = r * (n + 1u);
    let key = prop_key(pp.level);
    if pp.n_prev == 0u {
        for (var j = 0u; j <= n; j += 1u) { lv_s[e0 + j] = f32(j) / f32(n); }
    } else {
        let np = pp.n_prev;
        inverse_cdf(true, r * (np + 1u), r * np, np, n + 1u, prop_random(key, r), e0);
    }
    let span = ray_span(r);
    for (var j = 0u; j <= n; j += 1u) { lv_t[e0 + j] = s_to_t(lv_s[e0 + j], span.x, span.y); }
    let o = vec3<f32>(ray_geo[r * 8u], ray_geo[r * 8u + 1u], ray_geo[r * 8u + 2u]);
    let d = vec3<f32>(ray_geo[r * 8u + 3u], ray_geo[r * 8u + 4u], ray_geo[r * 8u + 5u]);
    for (var j = 0u; j < n; j += 1u) {
        let a = lv_s[e0 + j];
        let b = lv_s[e0 + j + 1u];
        var sx = 0.5 * (a + b);
        if pp.n_prev == 0u { sx = a + prop_random(key, r * n + j) * (b - a); }
        let q = sample_field(o + s_to_t(sx, span.x, span.y) * d);
        for (var k = 0u; k < 3u; k += 1u) { lv_pos[(r * n + j) * 3u + k] = q[k]; }
    }
}

// Width of interval j of ray r's level intervals (distances, at least 0).
fn level_dt(r: u32, j: u32) -> f32 {
    let e0 = r * (pp.n + 1u);
    return max(lv_t[e0 + j + 1u] - lv_t[e0 + j], 0.0);
}

@compute @workgroup_size(64)
fn prop_weights(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let n = pp.n;
    var trans = 1.0;
    for (var j = 0u; j < n; j += 1u) {
        let a = 1.0 - exp(-lv_sigma[r * n + j] * level_dt(r, j));
        lv_w[r * n + j] = trans * a;
        trans *= 1.0 - a;
    }
    if pp.n1 > 0u {
        let u0 = prop_random(prop_key(pp.level + 1u), r);
        inverse_cdf(false, r * (n + 1u), r * n, n, pp.n1 + 1u, u0, r * (pp.n1 + 1u));
    }
}

// The fine weight of compacted sample i, given the transmittance before it;
// updates the transmittance.
fn fine_weight(i: u32, trans: ptr<function, f32>) -> f32 {
    let a = 1.0 - exp(-field_out[i * 4u + 3u] * dtt_c[i * 2u]);
    let w = *trans * a;
    *trans *= 1.0 - a;
    return w;
}

@compute @workgroup_size(64)
fn prop_loss(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let n = pp.n;
    let w0 = r * n;
    let e0 = r * (n + 1u);
    // dL/dw of the level's weights, accumulated in place of dL/dsigma.
    for (var j = 0u; j < n; j += 1u) { lv_dsig[w0 + j] = 0.0; }
    let a0 = offsets_c[r];
    let a1 = offsets_c[r + 1u];
    var loss = 0.0;
    if a1 > a0 {
        var trans = 1.0;
        var j0 = 0u;
        // Fine interval i spans [t_i - dt_i / 2 (the first) or the last
        // one's end, t_i + dt_i / 2], as ops::proposal_level.
        var lo = dtt_c[a0 * 2u + 1u] - 0.5 * dtt_c[a0 * 2u];
        for (var i = a0; i < a1; i += 1u) {
            let hi = dtt_c[i * 2u + 1u] + 0.5 * dtt_c[i * 2u];
            let fw = fine_weight(i, &trans);
            while j0 < n && lv_t[e0 + j0 + 1u] <= lo { j0 += 1u; }
            var bound = 0.0;
            var j = j0;
            while j < n && lv_t[e0 + j] < hi {
                bound += lv_w[w0 + j];
                j += 1u;
            }
            let excess = max(fw - bound, 0.0);
            if excess > 0.0 {
                let den = fw + 1e-7;
                loss += excess * excess / den;
                let g = -2.0 * excess / den * pp.scale;
                for (var k = j0; k < j; k += 1u) { lv_dsig[w0 + k] += g; }
            }
            lo = hi;
        }
        // dL/dsigma_k = dt_k (g_k (T_k - w_k) - sum_{j>k} g_j w_j) (weights_backward).
        var total = 0.0;
        for (var k = 0u; k < n; k += 1u) { total += lv_dsig[w0 + k] * lv_w[w0 + k]; }
        var tr = 1.0;
        var prefix = 0.0;
        for (var k = 0u; k < n; k += 1u) {
            let g = lv_dsig[w0 + k];
            let w = lv_w[w0 + k];
            prefix += g * w;
            lv_dsig[w0 + k] = level_dt(r, k) * (g * (tr - w) - (total - prefix));
            tr -= w;
        }
    }
    lv_loss[r] = loss * pp.scale;
}
