// Loss snippet of the fused backward for signed distance fields: the target
// distance of sample s comes from `targets` (drawn on the device from the
// mesh's BVH by sdf_sample.wgsl), the loss gradient is scaled
// by 1 / batch, and each workgroup writes its sums of loss and squared error
// to `partials` (read back only when the trainer reports progress).

@group(0) @binding(4) var<storage, read> targets: array<f32>;
@group(0) @binding(5) var<storage, read_write> partials: array<f32>;

var<workgroup> stats_sh: array<vec2<f32>, WG>;
var<private> my_stats: vec2<f32>;

fn output_grad(s: u32, valid: bool, pos: vec3<f32>, y: ptr<function, array<f32, MAXW>>,
               dy: ptr<function, array<f32, MAXW>>) {
    let t = targets[s];
    let x = (*y)[0];
    let lg = loss_eval(prm.loss, prm.loss_delta, x, t);
    (*dy)[0] = lg.y * prm.inv_count;
    my_stats = select(vec2<f32>(0.0), vec2<f32>(lg.x, (x - t) * (x - t)), valid);
}

fn finish_stats(lid: u32, group: u32) {
    stats_sh[lid] = my_stats;
    workgroupBarrier();
    if lid == 0u {
        var sum = vec2<f32>(0.0);
        for (var r = 0u; r < WG; r += 1u) { sum += stats_sh[r]; }
        partials[group * 2u] = sum.x;
        partials[group * 2u + 1u] = sum.y;
    }
}
