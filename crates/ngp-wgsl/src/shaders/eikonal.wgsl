// The SDF's Eikonal term on the device, as ngp_core::sdf::SdfTrainer's: for
// each point j of the term, the field at its four tetrahedron probes
// p + h e_k (outputs 4j .. 4j + 3 of the field's forward) gives the
// finite-difference gradient g = sum_k e_k f_k / (4h); the penalty
// scale (|g| - 1)^2 has dL/df_k = scale 2 (|g| - 1) / |g| (g . e_k) / (4h),
// written for the field's backward. Each workgroup writes its penalty sum
// times `to_loss` (the data term's count, so one read of the trainer's
// partial sums gives the total loss) and 0 as a pair of `partials`.
// TETRA comes from the generated `shaders::sdf_constants`.

struct EikonalParams {
    n: u32,
    // lambda / points of the term.
    scale: f32,
    // 1 / (4h).
    inv_4h: f32,
    to_loss: f32,
}

@group(0) @binding(0) var<uniform> prm: EikonalParams;
@group(0) @binding(1) var<storage, read> probe_out: array<f32>;
@group(0) @binding(2) var<storage, read_write> d_probe: array<f32>;
@group(0) @binding(3) var<storage, read_write> partials: array<f32>;

var<workgroup> loss_sh: array<f32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let j = thread_index(wid, nwg, lid, 64u);
    var loss = 0.0;
    if j < prm.n {
        var g = vec3<f32>(0.0);
        for (var k = 0u; k < 4u; k += 1u) { g += TETRA[k] * probe_out[4u * j + k]; }
        g *= prm.inv_4h;
        let len = max(length(g), 1e-12);
        loss = (len - 1.0) * (len - 1.0);
        let dg = g * (prm.scale * 2.0 * (len - 1.0) / len);
        for (var k = 0u; k < 4u; k += 1u) { d_probe[4u * j + k] = dot(dg, TETRA[k]) * prm.inv_4h; }
    }
    loss_sh[lid] = loss;
    workgroupBarrier();
    if lid == 0u {
        var sum = 0.0;
        for (var r = 0u; r < 64u; r += 1u) { sum += loss_sh[r]; }
        let g = workgroup_index(wid, nwg);
        partials[g * 2u] = sum * prm.scale * prm.to_loss;
        partials[g * 2u + 1u] = 0.0;
    }
}
