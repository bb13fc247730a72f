// A rendered NeRF view as display pixels, on the device (the viewer's GPU
// path; nothing is read back). Two entry points:
// - `scatter`, after each render batch: the batch's kept rays (a prefix of
//   the batch, `info.kept_rays` of the march counters) land at pixels
//   c .. c + kept of a per-pixel buffer (r, g, b, opacity, depth), where
//   c is the render cursor's first pixel less `first` (the pixel at the
//   buffer's start),
//   and the depth range of the opaque pixels (opacity > 0.5) is tracked
//   with atomic min / max on the depth's bits (non-negative floats order
//   as their bits);
// - `advance`, after `scatter`: moves the cursor past the kept rays (and
//   shrinks the batches from there when rays were dropped), so the next
//   batch starts where this one stopped with nothing read back;
// - `colorize`, once all pixels are in: packed RGBA8 into `image`, whose
//   first two words are its width and height (what blit.wgsl draws).
// Colour is the model's sRGB output as is; depth is the ramp of
// ngp-viewer's CPU path (ngp_core::image_io::ramp) over that range (near = warm), black where not
// opaque; opacity is grey.

struct DisplayParams {
    // Rays in this batch (scatter) or pixels of the image (colorize).
    n: u32,
    // The pixel at the start of the per-pixel buffer (scatter).
    first: u32,
    width: u32,
    height: u32,
    // 0: colour, 1: depth, 2: opacity.
    mode: u32,
    // Depth is divided by this (the scene's scale: world units).
    depth_scale: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> prm: DisplayParams;
// Per ray: r, g, b, opacity, depth, samples used (composite.wgsl's output).
@group(0) @binding(1) var<storage, read> ray_out: array<f32>;
// The march counters of the batch.
@group(0) @binding(2) var<storage, read> info: MarchInfo;
// Per pixel: r, g, b, opacity, depth.
@group(0) @binding(3) var<storage, read_write> pixels: array<f32>;
// Bits of the smallest and largest opaque depth.
@group(0) @binding(4) var<storage, read_write> range: array<atomic<u32>, 2>;
// width, height, then width x height packed RGBA8.
@group(0) @binding(5) var<storage, read_write> image: array<u32>;
// The render cursor (march.rs CURSOR_WORDS): the batch's first pixel, its
// rays, the end of the pixel range, rays per batch.
@group(0) @binding(6) var<storage, read_write> cursor: array<u32>;

@compute @workgroup_size(64)
fn scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 64u);
    if i >= min(prm.n, info.kept_rays) {
        return;
    }
    let px = cursor[0] - prm.first + i;
    let d = ray_out[i * 6u + 4u] / prm.depth_scale;
    for (var k = 0u; k < 4u; k += 1u) {
        pixels[px * 5u + k] = ray_out[i * 6u + k];
    }
    pixels[px * 5u + 4u] = d;
    if ray_out[i * 6u + 3u] > 0.5 && d >= 0.0 {
        atomicMin(&range[0], bitcast<u32>(d));
        atomicMax(&range[1], bitcast<u32>(d));
    }
}

@compute @workgroup_size(1)
fn advance() {
    let live = min(cursor[1], prm.n);
    let kept = min(info.kept_rays, live);
    cursor[0] += kept;
    // Rays were dropped (their samples overflowed the batch's capacity):
    // smaller batches from here.
    if kept < live {
        cursor[3] = max(kept, 64u);
    }
    cursor[1] = min(cursor[3], cursor[2] - cursor[0]);
}

// ngp_core::image_io::ramp: dark blue -> cyan -> yellow -> red.
fn ramp(t: f32) -> vec3<f32> {
    var stops = array<vec3<f32>, 5>(
        vec3<f32>(0.05, 0.03, 0.25), vec3<f32>(0.1, 0.45, 0.85), vec3<f32>(0.3, 0.85, 0.6),
        vec3<f32>(0.98, 0.85, 0.2), vec3<f32>(0.85, 0.1, 0.1));
    let s = clamp(t, 0.0, 1.0) * 4.0;
    let i = min(u32(s), 3u);
    let f = s - f32(i);
    return stops[i] * (1.0 - f) + stops[i + 1u] * f;
}

// As ngp_core::image_io::to_u8: clamp, scale, round half up.
fn pack(c: vec3<f32>) -> u32 {
    let b = vec3<u32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)) * 255.0 + 0.5);
    return b.x | (b.y << 8u) | (b.z << 16u) | (255u << 24u);
}

@compute @workgroup_size(64)
fn colorize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let px = thread_index(wid, nwg, lid, 64u);
    if px == 0u {
        image[0] = prm.width;
        image[1] = prm.height;
    }
    if px >= prm.n {
        return;
    }
    let rgb = vec3<f32>(pixels[px * 5u], pixels[px * 5u + 1u], pixels[px * 5u + 2u]);
    let o = pixels[px * 5u + 3u];
    var c = rgb;
    if prm.mode == 1u {
        let lo = bitcast<f32>(atomicLoad(&range[0]));
        let hi = bitcast<f32>(atomicLoad(&range[1]));
        let d = pixels[px * 5u + 4u];
        if o > 0.5 && hi >= lo {
            c = ramp(1.0 - (d - lo) / max(hi - lo, 1e-6));
        } else {
            c = vec3<f32>(0.0);
        }
    } else if prm.mode == 2u {
        c = vec3<f32>(o);
    }
    image[2u + px] = pack(c);
}
