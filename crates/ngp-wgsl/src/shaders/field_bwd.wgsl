// The encoding's backward of one point, shared by the fused backward
// kernels (mlp_bwd, nerf_bwd, single_bwd): dL/d encoding `d` (level-major,
// as encode_point writes the encoding) scattered into the hash tables'
// gradient with the corners' weights. Needs field.wgsl and a scatter
// snippet (`scatter_add`) before it.

fn scatter_encoding(pos: vec3<f32>, d: ptr<function, array<f32, MAXW>>) {
    for (var l = 0u; l < N_LEVELS; l += 1u) {
        let lv = levels[l];
        let lp = level_point(lv, pos, DIMS);
        for (var c = 0u; c < level_corners(lv, DIMS); c += 1u) {
            let k = level_corner(lv, lp, DIMS, c);
            let base = lv.offset + k.index * FEATURES;
            for (var f = 0u; f < FEATURES; f += 1u) {
                scatter_add(base + f, k.weight * (*d)[l * FEATURES + f]);
            }
        }
    }
}
