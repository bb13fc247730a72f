// Loss snippet of the fused backward for images: the target is looked up
// bilinearly at the point (as ngp_core::image_io::LinearImage::bilinear),
// the loss gradient is scaled by 1 / (3 * batch), and each workgroup writes
// its sums of loss and squared error to `partials` (read back only when
// the trainer reports progress).

@group(0) @binding(4) var<storage, read> target_rgb: array<f32>;
@group(0) @binding(5) var<storage, read_write> partials: array<f32>;

var<workgroup> stats_sh: array<vec2<f32>, WG>;
var<private> my_stats: vec2<f32>;

fn target_pixel(x: u32, y: u32) -> vec3<f32> {
    let k = (y * prm.width + x) * 3u;
    return vec3<f32>(target_rgb[k], target_rgb[k + 1u], target_rgb[k + 2u]);
}

fn bilinear(u: f32, v: f32) -> vec3<f32> {
    let x = clamp(u * f32(prm.width) - 0.5, 0.0, f32(prm.width - 1u));
    let y = clamp(v * f32(prm.height) - 0.5, 0.0, f32(prm.height - 1u));
    let x0 = u32(x);
    let y0 = u32(y);
    let x1 = min(x0 + 1u, prm.width - 1u);
    let y1 = min(y0 + 1u, prm.height - 1u);
    let fx = x - f32(x0);
    let fy = y - f32(y0);
    let a = target_pixel(x0, y0);
    let b = target_pixel(x1, y0);
    let c = target_pixel(x0, y1);
    let d = target_pixel(x1, y1);
    let top = a + (b - a) * fx;
    let bot = c + (d - c) * fx;
    return top + (bot - top) * fy;
}

fn output_grad(s: u32, valid: bool, pos: vec3<f32>, y: ptr<function, array<f32, MAXW>>,
               dy: ptr<function, array<f32, MAXW>>) {
    let t = bilinear(pos.x, pos.y);
    var st = vec2<f32>(0.0);
    for (var c = 0u; c < 3u; c += 1u) {
        let x = (*y)[c];
        let lg = loss_eval(prm.loss, prm.loss_delta, x, t[c]);
        st += vec2<f32>(lg.x, (x - t[c]) * (x - t[c]));
        (*dy)[c] = lg.y * prm.inv_count;
    }
    my_stats = select(vec2<f32>(0.0), st, valid);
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
