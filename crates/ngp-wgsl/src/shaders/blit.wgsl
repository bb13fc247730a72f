// Draws a display image (display.wgsl's `image`: width, height, then packed
// RGBA8) over the whole viewport, bilinearly filtered in linear light (as
// egui filters its sRGB textures): the viewer's egui_wgpu paint callback
// (the viewport is the view's rectangle). The image holds sRGB values;
// SRGB_TARGET (a generated constant) is 1 when the render target encodes
// sRGB itself (the shader hands it linear values), else the shader
// encodes.

@group(0) @binding(0) var<storage, read> image: array<u32>;

struct VsOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) uv: vec2<f32>,
}

// One triangle covering the viewport: uv (0, 0) is its top left corner.
@vertex
fn vs(@builtin(vertex_index) i: u32) -> VsOut {
    let p = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    var out: VsOut;
    out.pos = vec4<f32>(p.x * 2.0 - 1.0, 1.0 - p.y * 2.0, 0.0, 1.0);
    out.uv = p;
    return out;
}

fn texel(x: i32, y: i32, w: u32, h: u32) -> vec4<f32> {
    let cx = u32(clamp(x, 0, i32(w) - 1));
    let cy = u32(clamp(y, 0, i32(h) - 1));
    let c = unpack4x8unorm(image[2u + cy * w + cx]);
    return vec4<f32>(to_linear(c.rgb), c.a);
}

fn to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

fn to_srgb(c: vec3<f32>) -> vec3<f32> {
    let lo = c * 12.92;
    let hi = 1.055 * pow(max(c, vec3<f32>(0.0)), vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

@fragment
fn fs(v: VsOut) -> @location(0) vec4<f32> {
    let w = image[0];
    let h = image[1];
    if w == 0u || h == 0u {
        return vec4<f32>(0.08, 0.08, 0.08, 1.0);
    }
    let x = v.uv.x * f32(w) - 0.5;
    let y = v.uv.y * f32(h) - 0.5;
    let x0 = floor(x);
    let y0 = floor(y);
    let f = vec2<f32>(x - x0, y - y0);
    let ix = i32(x0);
    let iy = i32(y0);
    let top = mix(texel(ix, iy, w, h), texel(ix + 1, iy, w, h), f.x);
    let bottom = mix(texel(ix, iy + 1, w, h), texel(ix + 1, iy + 1, w, h), f.x);
    var c = mix(top, bottom, f.y).rgb;
    if SRGB_TARGET == 0u {
        c = to_srgb(c);
    }
    return vec4<f32>(c, 1.0);
}
