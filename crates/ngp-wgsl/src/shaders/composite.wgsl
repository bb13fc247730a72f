// Volume compositing with the loss, forward and backward, one thread per
// ray over its packed samples (as ngp_core::nerf::composite):
// alpha_i = 1 - exp(-sigma_i dt_i), T_i = prod_{j<i} (1 - alpha_j),
// w_i = T_i alpha_i, C = sum_i w_i c_i + T_n bg, stopping once T < min_t;
// dL/dC from the loss against the ray's target, then
// dL/dc_i = w_i dL/dC, dL/dsigma_i = dt_i sum_k dL/dC_k (T_{i+1} c_ik - (C_k - sum_{j<=i} w_j c_jk)).
// Samples after the last used one get zero gradients. With `distortion`,
// mip-NeRF 360's distortion loss of every sample of the ray adds its
// gradient to dL/dsigma (`distortion_backward`).

struct CompositeParams {
    n_rays: u32,
    loss: u32,
    loss_delta: f32,
    // 1 / (3 x rays): the loss gradient's scale.
    inv_count: f32,
    min_transmittance: f32,
    // 0: forward only (d_samples is not written).
    backward: u32,
    // `wave`: bit 0 the first wave of a render batch, bit 1 the last.
    wave: u32,
    // The distortion loss's weight per ray (lambda / rays; 0: none).
    distortion: f32,
}

@group(0) @binding(0) var<uniform> prm: CompositeParams;
// Per sample: r, g, b, sigma (the field's output).
@group(0) @binding(1) var<storage, read> field_out: array<f32>;
// Ray r's samples are offsets[r] .. offsets[r + 1].
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
// Per ray: background r, g, b, target r, g, b.
@group(0) @binding(3) var<storage, read> rays: array<f32>;
// Per sample: dL/dr, dL/dg, dL/db, dL/dsigma.
@group(0) @binding(4) var<storage, read_write> d_samples: array<f32>;
// Per ray: r, g, b, opacity, depth, samples used (as f32).
@group(0) @binding(5) var<storage, read_write> ray_out: array<f32>;
// Per workgroup: sums of the loss and of the squared error.
@group(0) @binding(6) var<storage, read_write> partials: array<f32>;
// Per sample: dt, t.
@group(0) @binding(7) var<storage, read> dtt: array<f32>;
// Per ray: origin, direction, jitter, march state (march.wgsl; `wave`
// marks a ray that turned opaque done).
@group(0) @binding(8) var<storage, read_write> ray_geo: array<f32>;

var<workgroup> stats_sh: array<vec3<f32>, 64>;

fn sample_rgb(i: u32) -> vec3<f32> {
    return vec3<f32>(field_out[i * 4u], field_out[i * 4u + 1u], field_out[i * 4u + 2u]);
}

fn sample_alpha(i: u32) -> f32 {
    return 1.0 - exp(-field_out[i * 4u + 3u] * dtt[i * 2u]);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    var st = vec3<f32>(0.0);
    if r < prm.n_rays {
        let a0 = offsets[r];
        var a1 = offsets[r + 1u];
        var c = vec3<f32>(0.0);
        var trans = 1.0;
        var depth = 0.0;
        var used = a0;
        for (var i = a0; i < a1; i += 1u) {
            let a = sample_alpha(i);
            let w = trans * a;
            c += w * sample_rgb(i);
            depth += w * dtt[i * 2u + 1u];
            trans *= 1.0 - a;
            used = i + 1u;
            if trans < prm.min_transmittance { break; }
        }
        let bg = vec3<f32>(rays[r * 6u], rays[r * 6u + 1u], rays[r * 6u + 2u]);
        let tgt = vec3<f32>(rays[r * 6u + 3u], rays[r * 6u + 4u], rays[r * 6u + 5u]);
        c += trans * bg;
        var dc = vec3<f32>(0.0);
        for (var k = 0u; k < 3u; k += 1u) {
            let lg = loss_eval(prm.loss, prm.loss_delta, c[k], tgt[k]);
            st += vec3<f32>(lg.x, (c[k] - tgt[k]) * (c[k] - tgt[k]), 0.0);
            dc[k] = lg.y * prm.inv_count;
        }
        ray_out[r * 6u] = c.x;
        ray_out[r * 6u + 1u] = c.y;
        ray_out[r * 6u + 2u] = c.z;
        ray_out[r * 6u + 3u] = 1.0 - trans;
        ray_out[r * 6u + 4u] = depth;
        ray_out[r * 6u + 5u] = f32(used - a0);
        // Backward.
        if prm.backward == 0u { a1 = a0; }
        var tr = 1.0;
        var acc = vec3<f32>(0.0);
        for (var i = a0; i < a1; i += 1u) {
            if i >= used {
                for (var k = 0u; k < 4u; k += 1u) { d_samples[i * 4u + k] = 0.0; }
                continue;
            }
            let a = sample_alpha(i);
            let w = tr * a;
            let t_next = tr * (1.0 - a);
            let rgb = sample_rgb(i);
            var ds = 0.0;
            for (var k = 0u; k < 3u; k += 1u) {
                acc[k] += w * rgb[k];
                d_samples[i * 4u + k] = w * dc[k];
                ds += dc[k] * (t_next * rgb[k] - (c[k] - acc[k]));
            }
            d_samples[i * 4u + 3u] = dtt[i * 2u] * ds;
            tr = t_next;
        }
        if prm.distortion > 0.0 && a1 > a0 { st.z = distortion_backward(a0, a1); }
    }
    stats_sh[lid] = st;
    workgroupBarrier();
    if lid == 0u {
        var sum = vec3<f32>(0.0);
        for (var j = 0u; j < 64u; j += 1u) { sum += stats_sh[j]; }
        let g = workgroup_index(wid, nwg);
        partials[g * 3u] = sum.x;
        partials[g * 3u + 1u] = sum.y;
        partials[g * 3u + 2u] = sum.z;
    }
}

// dL/dw_k of the distortion loss sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i
// w_i^2 d_i at sample k (midpoint m, width d, weight w; pw and pwm the sums
// of w and w m before k, tw and twm over the ray), times its weight.
fn distortion_dw(w: f32, m: f32, d: f32, pw: f32, pwm: f32, tw: f32, twm: f32) -> f32 {
    let below = m * pw - pwm;
    let above = (twm - pwm - w * m) - m * (tw - pw - w);
    return prm.distortion * (2.0 * (below + above) + 2.0 / 3.0 * w * d);
}

// Adds the distortion loss's dL/dsigma to ray samples a0..a1 (as
// ops::distortion: distances normalised by the samples' extent, then
// sampler::weights_backward: dL/dsigma_k = dt_k (g_k T_{k+1} - sum_{j>k}
// g_j w_j)), in three passes over the samples: the totals of w and w m,
// of g w, then the gradient. Returns the ray's loss (its weight applied,
// as ops::distortion's).
fn distortion_backward(a0: u32, a1: u32) -> f32 {
    let t0 = dtt[a0 * 2u + 1u] - 0.5 * dtt[a0 * 2u];
    let inv = 1.0 / max(dtt[(a1 - 1u) * 2u + 1u] + 0.5 * dtt[(a1 - 1u) * 2u] - t0, 1e-6);
    var tw = 0.0;
    var twm = 0.0;
    var tr = 1.0;
    for (var i = a0; i < a1; i += 1u) {
        let w = tr * sample_alpha(i);
        tw += w;
        twm += w * (dtt[i * 2u + 1u] - t0) * inv;
        tr *= 1.0 - sample_alpha(i);
    }
    var total = 0.0;
    var loss = 0.0;
    for (var round = 0u; round < 2u; round += 1u) {
        var pw = 0.0;
        var pwm = 0.0;
        var prefix = 0.0;
        tr = 1.0;
        for (var i = a0; i < a1; i += 1u) {
            let a = sample_alpha(i);
            let w = tr * a;
            let m = (dtt[i * 2u + 1u] - t0) * inv;
            let d = dtt[i * 2u] * inv;
            let g = distortion_dw(w, m, d, pw, pwm, tw, twm);
            prefix += g * w;
            if round == 0u {
                // sum_j w_j |m_i - m_j| over the other samples, as distortion_dw's.
                let others = (m * pw - pwm) + (twm - pwm - w * m) - m * (tw - pw - w);
                loss += w * others + w * w * d / 3.0;
            }
            if round == 1u {
                d_samples[i * 4u + 3u] += dtt[i * 2u] * (g * (tr - w) - (total - prefix));
            }
            pw += w;
            pwm += w * m;
            tr *= 1.0 - a;
        }
        total = prefix;
    }
    return prm.distortion * loss;
}

// One wave of a render batch (march.wgsl marches render rays in waves):
// each ray goes on compositing its wave's samples from where its last wave
// left it (ray_out holds r, g, b, transmittance, depth, samples used
// between waves), stopping once T < min_t, which marks it done for the
// march; the last wave adds the background and leaves ray_out as `main`
// does (r, g, b, opacity, depth, samples used).
@compute @workgroup_size(64)
fn wave(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    var c = vec3<f32>(0.0);
    var trans = 1.0;
    var depth = 0.0;
    var used = 0.0;
    if (prm.wave & 1u) == 0u {
        c = vec3<f32>(ray_out[r * 6u], ray_out[r * 6u + 1u], ray_out[r * 6u + 2u]);
        trans = ray_out[r * 6u + 3u];
        depth = ray_out[r * 6u + 4u];
        used = ray_out[r * 6u + 5u];
    }
    if trans >= prm.min_transmittance {
        for (var i = offsets[r]; i < offsets[r + 1u]; i += 1u) {
            let a = sample_alpha(i);
            let w = trans * a;
            c += w * sample_rgb(i);
            depth += w * dtt[i * 2u + 1u];
            trans *= 1.0 - a;
            used += 1.0;
            if trans < prm.min_transmittance {
                ray_geo[r * 8u + 7u] = -1.0;
                break;
            }
        }
    }
    if (prm.wave & 2u) != 0u {
        c += trans * vec3<f32>(rays[r * 6u], rays[r * 6u + 1u], rays[r * 6u + 2u]);
        trans = 1.0 - trans;
    }
    ray_out[r * 6u] = c.x;
    ray_out[r * 6u + 1u] = c.y;
    ray_out[r * 6u + 2u] = c.z;
    ray_out[r * 6u + 3u] = trans;
    ray_out[r * 6u + 4u] = depth;
    ray_out[r * 6u + 5u] = used;
}
