// Adam over the flat parameter vector, as ngp_core::adam::Adam::step: the
// host passes the step's bias-corrected, decayed learning rates; hash-table
// groups use lr_grid, no L2, and skip entries whose gradient is exactly 0
// (sparse); MLP groups use lr_net with L2. The gradient is cleared.

struct AdamParams {
    n: u32,
    n_groups: u32,
    lr_net: f32,
    lr_grid: f32,
    beta1: f32,
    beta2: f32,
    epsilon: f32,
    l2_reg: f32,
}

struct Group {
    start: u32,
    end: u32,
    is_grid: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> prm: AdamParams;
@group(0) @binding(1) var<storage, read> groups: array<Group>;
@group(0) @binding(2) var<storage, read_write> params: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;
@group(0) @binding(5) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 256u);
    if i >= prm.n { return; }
    var grid = 2u;
    for (var g = 0u; g < prm.n_groups; g += 1u) {
        let gr = groups[g];
        if i >= gr.start && i < gr.end { grid = gr.is_grid; }
    }
    if grid == 2u { return; }
    let b1 = prm.beta1;
    let b2 = prm.beta2;
    var gi = grad[i];
    var lr = prm.lr_net;
    if grid == 1u {
        if gi == 0.0 { return; }
        lr = prm.lr_grid;
    } else {
        gi += prm.l2_reg * params[i];
    }
    grad[i] = 0.0;
    let mi = b1 * m[i] + (1.0 - b1) * gi;
    let vi = b2 * v[i] + (1.0 - b2) * gi * gi;
    m[i] = mi;
    v[i] = vi;
    params[i] -= lr * mi / (sqrt(vi) + prm.epsilon);
}
