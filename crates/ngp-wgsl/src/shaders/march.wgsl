// NeRF rays and ray marching through the occupancy grid on the device, in
// entry points dispatched in order (as ngp_core::nerf::{camera::ray,
// occupancy::march} and the CPU trainer's batch):
// `gen_rays` (one thread per ray: training rays from a random frame, pixel,
// sub-pixel offset, background and start jitter, or render rays at the pixel
// centres of frame 0), `count` (each ray's samples), `scan_parts` / `scan` /
// `scan_offsets` (exclusive prefix sums of any number of rays, in blocks of
// 256, into packed offsets; rays that would overflow the
// sample capacity are dropped whole, so the kept rays are a prefix; writes
// the indirect dispatch arguments of the per-sample kernels and zeroes the
// gradient tail their last workgroup reads), `fill` (positions in field
// coordinates, directions, dt and t of every kept sample) and `grid_cells`
// (the points of an occupancy-grid update); then, after a density-only
// pass over the marched samples, `used` (each ray's samples until its
// transmittance falls below `min_t`, as composite::used_samples), `scan`
// again into the compacted offsets, and `compact` (the used samples into
// the compacted buffers), so the full field runs only where it matters.
// Render rays (mode 1, the rays of the render cursor) instead run `count`,
// `scan` and `fill` once a wave, each wave going on from the ray's march
// state, and composite.wgsl's `wave` stops a ray once it is opaque.
// Training rays of the occupancy sampler march in waves too (`waves` 1, as
// the CPU trainer's march_in_waves): each wave `count`, `scan` (appending
// to the step's samples), `fill`, a density pass over the wave's samples
// and `wave_keep` (each ray's samples until its transmittance falls below
// `min_t`; the ray stops there); then `kept_count`, `scan` and `gather`
// put each ray's kept samples together for the field.

struct MarchParams {
    n_rays: u32,
    seed: u32,
    step: u32,
    n_frames: u32,
    // Samples the packed buffers hold.
    capacity: u32,
    cascades: u32,
    max_samples: u32,
    // 0: training rays; 1: render rays (pixel `cursor[0] + r` of frame 0,
    // the first `cursor[1]` of the batch's `n_rays`).
    mode: u32,
    aabb_lo: f32,
    aabb_hi: f32,
    cone_angle: f32,
    max_step: f32,
    min_step: f32,
    has_alpha: u32,
    // The uniform sampler's samples per ray (0: march the occupancy grid).
    uniform_n: u32,
    // Workgroup size of the per-sample backward (its indirect arguments).
    bwd_wg: u32,
    // Render rays: background and start jitter.
    bg_r: f32,
    bg_g: f32,
    bg_b: f32,
    jitter: f32,
    // `used`: the early stop, and the density pass's floats per sample.
    min_t: f32,
    dens_stride: u32,
    // 1: a contracted (unbounded) scene, sampled from CONTRACT_NEAR to
    // CONTRACT_FAR linearly in disparity (uniform and proposal samplers).
    contract: u32,
    // The proposal sampler's fine samples per ray (N1 of the step; 0: not
    // the proposal sampler), their edges in `fine`.
    proposal_n: u32,
    // Wave marches: this dispatch's wave, 1 when training rays march in
    // waves (count and fill go on from the ray's march state, the scan
    // appends to the step's samples), the waves of the march.
    wave: u32,
    waves: u32,
    n_waves: u32,
    // 1: jump empty blocks of the pyramid (after the bitfield in `bits`) in one step.
    blocks: u32,
    // The crop box: rows (m, b) of the map from the unit-cube frame onto
    // the box's [0, 1]^3 (crop::CropMap; every point to the centre: no crop).
    crop: array<vec4<f32>, 3>,
}

// sampler::{CONTRACT_NEAR, CONTRACT_FAR}.
const CONTRACT_NEAR: f32 = 0.02;
const CONTRACT_FAR: f32 = 1000.0;

// Occupancy-grid update points: `n_per_cascade` cells per cascade, the first
// `n_uniform` of them uniform, the rest uniform among the occupied cells
// an update may draw (from occupancy.wgsl's `occupied_prefix`; none when
// the cascade has none); `all_cells`: cell j of each cascade. The schedule
// of ngp_core::nerf::occupancy::OccupancyGrid::update_cells.
struct CellParams {
    n_per_cascade: u32,
    n_uniform: u32,
    cascades: u32,
    all_cells: u32,
    seed: u32,
    update: u32,
    aabb_lo: f32,
    aabb_hi: f32,
    // First point of this batch.
    first: u32,
    // Points in this batch.
    count: u32,
    _pad1: u32,
    _pad2: u32,
}


@group(0) @binding(0) var<uniform> prm: MarchParams;
// Per frame: c2w (3 x 4, row-major), fx, fy, cx, cy, k1, k2, p1, p2, then
// the bits of width, height, image chunk and first pixel within it (u32),
// then of the mask's runs: their first word, their number, the pixels the
// mask keeps (0: unmasked), padding; then k3, k4, the bits of the lens
// model (0: radial-tangential, 1: equidistant fisheye), padding. The
// masks' runs follow the frames (march.rs `pack_masks`): first pixel, kept
// pixels before the run.
@group(0) @binding(1) var<storage, read> frames: array<f32>;
// Occupancy bits, 32 cells per word, then their block pyramid
// (cells.wgsl `accel_base`).
@group(0) @binding(2) var<storage, read> bits: array<u32>;
// Per ray: origin, direction, start jitter, march state (render rays,
// marched in waves: 0 not started, > 0 the t to go on from, < 0 done).
@group(0) @binding(3) var<storage, read_write> ray_geo: array<f32>;
// Per ray: background rgb, target rgb (compositing's input).
@group(0) @binding(4) var<storage, read_write> rays: array<f32>;
@group(0) @binding(5) var<storage, read_write> counts: array<u32>;
// n_rays + 1 packed offsets.
@group(0) @binding(6) var<storage, read_write> offsets: array<u32>;
@group(0) @binding(7) var<storage, read_write> positions: array<f32>;
@group(0) @binding(8) var<storage, read_write> dirs: array<f32>;
// Per sample: dt, t.
@group(0) @binding(9) var<storage, read_write> dtt: array<f32>;
// Indirect arguments (x, y, z, _) of the 64-wide forward and of the
// backward, then kept samples, marched samples, kept rays.
@group(0) @binding(10) var<storage, read_write> info: MarchInfo;
@group(0) @binding(11) var<storage, read_write> d_samples: array<f32>;
// Training images, RGBA8 packed, in up to four chunks.
@group(0) @binding(12) var<storage, read> img0: array<u32>;
@group(0) @binding(13) var<storage, read> img1: array<u32>;
@group(0) @binding(14) var<storage, read> img2: array<u32>;
@group(0) @binding(15) var<storage, read> img3: array<u32>;
@group(0) @binding(16) var<uniform> cprm: CellParams;
// Update points: cascade * CELLS + cell, or SKIP_CELL.
@group(0) @binding(17) var<storage, read_write> cells: array<u32>;
// The compacted samples (`compact` writes them).
@group(0) @binding(18) var<storage, read_write> positions_c: array<f32>;
@group(0) @binding(19) var<storage, read_write> dirs_c: array<f32>;
@group(0) @binding(20) var<storage, read_write> dtt_c: array<f32>;
@group(0) @binding(21) var<storage, read_write> offsets_c: array<u32>;
// The density pass's output: log-density first of `dens_stride` floats.
@group(0) @binding(22) var<storage, read> dens: array<f32>;
// Render batches (march.rs CURSOR_WORDS): first pixel, rays of this batch,
// end of the pixel range, rays per batch (display.wgsl's `advance` moves it).
@group(0) @binding(23) var<storage, read> cursor: array<u32>;
// Per cascade: the prefix sums of its drawable occupied cells per bitfield
// word, then their total (occupancy.wgsl's `occupied_prefix`).
@group(0) @binding(24) var<storage, read> prefix: array<u32>;
// The proposal sampler's fine interval edges: per ray `proposal_n + 1`
// values of the normalised ray coordinate s (proposal.wgsl writes them).
@group(0) @binding(25) var<storage, read_write> fine: array<f32>;
// Wave marches: the wave's sample positions, for its density pass (the
// step's samples, wave after wave, are in positions and dtt from
// `info.base`).
@group(0) @binding(26) var<storage, read_write> positions_w: array<f32>;
// Wave marches: per ray, its transmittance after the waves so far.
@group(0) @binding(27) var<storage, read_write> trans: array<f32>;
// Wave marches: per wave and ray, its kept samples (first, count).
@group(0) @binding(28) var<storage, read_write> segs: array<u32>;
// The scan's blocks of 256 rays: their counts' sums, then their first offsets.
@group(0) @binding(30) var<storage, read_write> parts: array<u32>;

// The rays of this batch that exist: render batches past the end of the
// pixel range have fewer (or none); they count no samples.
fn live_rays() -> u32 {
    return select(prm.n_rays, min(cursor[1], prm.n_rays), prm.mode == 1u);
}

fn frame_u32(f: u32, j: u32) -> u32 {
    return bitcast<u32>(frames[f * FRAME_FLOATS + j]);
}

// Pixel k (raster order) of those frame f's mask keeps: the last of its
// runs with at most k kept pixels before it (a binary search), then k's
// place in that run.
fn masked_pixel(f: u32, k: u32) -> u32 {
    let first = frame_u32(f, 24u);
    var lo = 0u;
    var hi = frame_u32(f, 25u);
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if bitcast<u32>(frames[first + 2u * mid + 1u]) <= k { lo = mid; } else { hi = mid; }
    }
    return bitcast<u32>(frames[first + 2u * lo]) + k - bitcast<u32>(frames[first + 2u * lo + 1u]);
}

fn image_word(chunk: u32, i: u32) -> u32 {
    switch chunk {
        case 1u: { return img1[i]; }
        case 2u: { return img2[i]; }
        case 3u: { return img3[i]; }
        default: { return img0[i]; }
    }
}

// A frame's lens (camera::distort): k1 k2 p1 p2, k3 k4, and whether it is
// the equidistant fisheye (p1, p2 unused) rather than radial-tangential.
struct Lens {
    k: vec4<f32>,
    k34: vec2<f32>,
    fisheye: bool,
}

fn frame_lens(f: u32) -> Lens {
    let b = f * FRAME_FLOATS;
    let k = vec4<f32>(frames[b + 16u], frames[b + 17u], frames[b + 18u], frames[b + 19u]);
    return Lens(k, vec2<f32>(frames[b + 28u], frames[b + 29u]), frame_u32(f, 30u) == 1u);
}

// Whether the lens moves any point (Intrinsics::has_distortion).
fn lens_distorts(l: Lens) -> bool {
    return l.fisheye || any(l.k != vec4<f32>(0.0)) || any(l.k34 != vec2<f32>(0.0));
}

// OpenCV radial-tangential distortion of normalised coordinates.
fn distort(l: Lens, p: vec2<f32>) -> vec2<f32> {
    let k = l.k;
    let r2 = p.x * p.x + p.y * p.y;
    let radial = 1.0 + r2 * (k.x + r2 * (k.y + r2 * (l.k34.x + r2 * l.k34.y)));
    return vec2<f32>(
        p.x * radial + 2.0 * k.z * p.x * p.y + k.w * (r2 + 2.0 * p.x * p.x),
        p.y * radial + k.z * (r2 + 2.0 * p.y * p.y) + 2.0 * k.w * p.x * p.y);
}

// The fisheye's distorted angle theta_d(theta) and its derivative
// (camera::fisheye_theta_d).
fn fisheye_theta_d(l: Lens, theta: f32) -> vec2<f32> {
    let t2 = theta * theta;
    let poly = 1.0 + t2 * (l.k.x + t2 * (l.k.y + t2 * (l.k34.x + t2 * l.k34.y)));
    let dpoly = 1.0 + t2 * (3.0 * l.k.x + t2 * (5.0 * l.k.y + t2 * (7.0 * l.k34.x + t2 * 9.0 * l.k34.y)));
    return vec2<f32>(theta * poly, dpoly);
}

// Inverts the fisheye (camera::undistort_fisheye): Newton on the angle,
// then back to a pinhole direction.
fn undistort_fisheye(l: Lens, uv: vec2<f32>) -> vec2<f32> {
    let rd = sqrt(uv.x * uv.x + uv.y * uv.y);
    if rd < 1e-9 { return uv; }
    var theta = min(rd, FISHEYE_MAX_THETA);
    for (var it = 0; it < 10; it += 1) {
        let td = fisheye_theta_d(l, theta);
        let e = td.x - rd;
        if abs(e) < 1e-7 || abs(td.y) < 1e-12 { break; }
        theta = clamp(theta - e / td.y, 0.0, FISHEYE_MAX_THETA);
    }
    return uv * (tan(theta) / rd);
}

// Newton's method with a central-difference Jacobian (as camera::undistort).
fn undistort(l: Lens, uv: vec2<f32>) -> vec2<f32> {
    if l.fisheye { return undistort_fisheye(l, uv); }
    var p = uv;
    for (var it = 0; it < 10; it += 1) {
        let e = distort(l, p) - uv;
        if abs(e.x) < 1e-7 && abs(e.y) < 1e-7 { break; }
        let h = 1e-4;
        let a = distort(l, p + vec2<f32>(h, 0.0));
        let b = distort(l, p - vec2<f32>(h, 0.0));
        let c = distort(l, p + vec2<f32>(0.0, h));
        let d = distort(l, p - vec2<f32>(0.0, h));
        let j00 = (a.x - b.x) / (2.0 * h);
        let j10 = (a.y - b.y) / (2.0 * h);
        let j01 = (c.x - d.x) / (2.0 * h);
        let j11 = (c.y - d.y) / (2.0 * h);
        let det = j00 * j11 - j01 * j10;
        if abs(det) < 1e-12 { break; }
        p.x -= (j11 * e.x - j01 * e.y) / det;
        p.y -= (-j10 * e.x + j00 * e.y) / det;
    }
    return p;
}

// The ray of frame f through pixel position (px, py): origin and unit direction.
fn camera_ray(f: u32, px: f32, py: f32, o: ptr<function, vec3<f32>>, dir: ptr<function, vec3<f32>>) {
    let b = f * FRAME_FLOATS;
    var p = vec2<f32>((px - frames[b + 14u]) / frames[b + 12u], (py - frames[b + 15u]) / frames[b + 13u]);
    let lens = frame_lens(f);
    if lens_distorts(lens) { p = undistort(lens, p); }
    let d = vec3<f32>(p.x, -p.y, -1.0);
    var w = vec3<f32>(0.0);
    for (var r = 0u; r < 3u; r += 1u) {
        let m = b + r * 4u;
        w[r] = frames[m] * d.x + frames[m + 1u] * d.y + frames[m + 2u] * d.z;
    }
    let n = sqrt(w.x * w.x + w.y * w.y + w.z * w.z);
    *dir = vec3<f32>(w.x / n, w.y / n, w.z / n);
    *o = vec3<f32>(frames[b + 3u], frames[b + 7u], frames[b + 11u]);
}

@compute @workgroup_size(64)
fn gen_rays(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= live_rays() { return; }
    var f = 0u;
    var px: f32;
    var py: f32;
    var bg = vec3<f32>(prm.bg_r, prm.bg_g, prm.bg_b);
    var jitter = prm.jitter;
    var x: u32;
    var y: u32;
    if prm.mode == 0u {
        let key = step_key(prm.seed, prm.step);
        let u = r * 16u;
        f = min(u32(random_value(key, u) * f32(prm.n_frames)), prm.n_frames - 1u);
        let w = frame_u32(f, 20u);
        let h = frame_u32(f, 21u);
        let kept = frame_u32(f, 26u);
        if kept > 0u {
            // A masked frame draws among the pixels its mask keeps (schedule::training_ray).
            let p = masked_pixel(f, min(u32(random_value(key, u + 1u) * f32(kept)), kept - 1u));
            x = p % w;
            y = p / w;
        } else {
            x = min(u32(random_value(key, u + 1u) * f32(w)), w - 1u);
            y = min(u32(random_value(key, u + 2u) * f32(h)), h - 1u);
        }
        px = f32(x) + random_value(key, u + 3u);
        py = f32(y) + random_value(key, u + 4u);
        bg = vec3<f32>(0.0);
        if prm.has_alpha != 0u {
            bg = vec3<f32>(random_value(key, u + 5u), random_value(key, u + 6u), random_value(key, u + 7u));
        }
        jitter = random_value(key, u + 8u);
    } else {
        let w = frame_u32(0u, 20u);
        let i = cursor[0] + r;
        x = i % w;
        y = i / w;
        px = f32(x) + 0.5;
        py = f32(y) + 0.5;
    }
    var o: vec3<f32>;
    var d: vec3<f32>;
    camera_ray(f, px, py, &o, &d);
    for (var k = 0u; k < 3u; k += 1u) {
        ray_geo[r * 8u + k] = o[k];
        ray_geo[r * 8u + 3u + k] = d[k];
        rays[r * 6u + k] = bg[k];
    }
    ray_geo[r * 8u + 6u] = jitter;
    ray_geo[r * 8u + 7u] = 0.0;
    var tgt = vec3<f32>(0.0);
    if prm.mode == 0u {
        let wd = image_word(frame_u32(f, 22u), frame_u32(f, 23u) + y * frame_u32(f, 20u) + x);
        let a = f32((wd >> 24u) & 0xffu) / 255.0;
        for (var k = 0u; k < 3u; k += 1u) {
            tgt[k] = f32((wd >> (8u * k)) & 0xffu) / 255.0 * a + bg[k] * (1.0 - a);
        }
    }
    for (var k = 0u; k < 3u; k += 1u) { rays[r * 6u + 3u + k] = tgt[k]; }
}

// The finest cascade containing p (as occupancy::cascade_of).
fn cascade_of(p: vec3<f32>) -> u32 {
    let m = max(max(abs(p.x - 0.5), abs(p.y - 0.5)), abs(p.z - 0.5)) * 2.0;
    if m < 1.0 { return 0u; }
    // m = f 2^e with f in [0.5, 1): e = floor(log2 m) + 1.
    return min(u32(frexp(m).exp), prm.cascades - 1u);
}

fn cascade_min(k: u32) -> f32 {
    return 0.5 - 0.5 * f32(1u << k);
}

fn cell_size(k: u32) -> f32 {
    return f32(1u << k) / f32(GRID);
}

fn cell_of(p: vec3<f32>, k: u32) -> u32 {
    let lo = cascade_min(k);
    let s = cell_size(k);
    var c = vec3<u32>(0u);
    for (var a = 0u; a < 3u; a += 1u) { c[a] = u32(clamp(i32((p[a] - lo) / s), 0, i32(GRID) - 1)); }
    return c.x + GRID * (c.y + GRID * c.z);
}

fn occupied(k: u32, cell: u32) -> bool {
    let i = k * CELLS + cell;
    return ((bits[i >> 5u] >> (i & 31u)) & 1u) != 0u;
}

fn step_dt(t: f32) -> f32 {
    return clamp(t * prm.cone_angle, prm.min_step, prm.max_step);
}

// A sample's field position (as NerfModel::to_field): in a contracted
// scene, mip-NeRF 360's L-inf contraction of the unit cube's [-1, 1]
// coordinates into [-2, 2], then into [0, 1]; else over the aabb.
fn sample_field(p: vec3<f32>) -> vec3<f32> {
    if prm.contract != 0u {
        let x = (p - vec3<f32>(0.5)) * 2.0;
        let m = max(abs(x.x), max(abs(x.y), abs(x.z)));
        let f = select((2.0 - 1.0 / m) / m, 1.0, m <= 1.0);
        return (x * f + vec3<f32>(2.0)) * 0.25;
    }
    return to_field(p, prm.aabb_lo, prm.aabb_hi);
}

fn to_field(p: vec3<f32>, lo: f32, hi: f32) -> vec3<f32> {
    let s = 1.0 / (hi - lo);
    return vec3<f32>((p.x - lo) * s, (p.y - lo) * s, (p.z - lo) * s);
}

// Distance at normalised coordinate s of the span (sampler::s_to_t):
// linear, or linear in disparity in a contracted scene.
fn s_to_t(s: f32, t0: f32, t1: f32) -> f32 {
    if prm.contract != 0u { return 1.0 / ((1.0 - s) / t0 + s / t1); }
    return t0 + s * (t1 - t0);
}

// Writes sample s: its field position, direction, dt and t. A wave's
// sample s: its position for the density pass, then position, dt and t
// after the step's earlier waves (`gather` takes the ray's direction).
fn put_sample(s: u32, o: vec3<f32>, d: vec3<f32>, t: f32, dt: f32) {
    let q = sample_field(o + t * d);
    var at = s;
    if prm.waves != 0u {
        at = info.base + s;
        for (var a = 0u; a < 3u; a += 1u) { positions_w[s * 3u + a] = q[a]; }
    }
    for (var a = 0u; a < 3u; a += 1u) {
        positions[at * 3u + a] = q[a];
        if prm.waves == 0u { dirs[at * 3u + a] = d[a]; }
    }
    dtt[at * 2u] = dt;
    dtt[at * 2u + 1u] = t;
}

// The uniform sampler (as sampler::sample_rays): `uniform_n` stratified
// samples of ray r over its span (entry, exit), each at a random point of its stratum
// in training (one value per sample) and at the ray's jitter (0.5: the
// centre) for render rays; like march_ray, writes the first `limit` from
// `base` with `fill`, a render ray's waves going on from the next sample.
fn uniform_ray(r: u32, fill: bool, base: u32, limit: u32, state: f32, span: vec2<f32>) -> u32 {
    let o = vec3<f32>(ray_geo[r * 8u], ray_geo[r * 8u + 1u], ray_geo[r * 8u + 2u]);
    let d = vec3<f32>(ray_geo[r * 8u + 3u], ray_geo[r * 8u + 4u], ray_geo[r * 8u + 5u]);
    let t0 = span.x;
    let t1 = span.y;
    let total = prm.uniform_n;
    let key = pcg_hash(step_key(prm.seed, prm.step) ^ 0x68bc21ebu);
    var j = select(0u, u32(state), state > 0.0);
    var n = 0u;
    while j < total && n < limit {
        let a = f32(j) / f32(total);
        let b = f32(j + 1u) / f32(total);
        let u = select(ray_geo[r * 8u + 6u], random_value(key, r * total + j), prm.mode == 0u);
        if fill {
            let dt = s_to_t(b, t0, t1) - s_to_t(a, t0, t1);
            put_sample(base + n, o, d, s_to_t(a + u * (b - a), t0, t1), dt);
        }
        n += 1u;
        j += 1u;
    }
    if fill && marches_on() {
        ray_geo[r * 8u + 7u] = select(f32(j), -1.0, j >= total);
    }
    return n;
}

// Where a ray meets the scene's cube (as occupancy::intersect_cube):
// (t0, t1), t0 > t1 when it misses.
fn cube_span(o: vec3<f32>, d: vec3<f32>) -> vec2<f32> {
    var t0 = 0.0;
    var t1 = 3.0e38;
    for (var a = 0u; a < 3u; a += 1u) {
        if d[a] == 0.0 {
            if o[a] < prm.aabb_lo || o[a] > prm.aabb_hi { return vec2<f32>(1.0, 0.0); }
            continue;
        }
        let inv = 1.0 / d[a];
        var ta = (prm.aabb_lo - o[a]) * inv;
        var tb = (prm.aabb_hi - o[a]) * inv;
        if ta > tb {
            let s = ta;
            ta = tb;
            tb = s;
        }
        t0 = max(t0, ta);
        t1 = min(t1, tb);
    }
    return vec2<f32>(t0, t1);
}

// `span` clipped to the crop box (as crop::CropMap::clip): t0 > t1 when
// the ray misses it.
fn crop_span(o: vec3<f32>, d: vec3<f32>, span: vec2<f32>) -> vec2<f32> {
    var t0 = span.x;
    var t1 = span.y;
    for (var a = 0u; a < 3u; a += 1u) {
        let m = prm.crop[a];
        let uo = m.x * o.x + m.y * o.y + m.z * o.z + m.w;
        let ud = m.x * d.x + m.y * d.y + m.z * d.z;
        if ud == 0.0 {
            if uo < 0.0 || uo > 1.0 { return vec2<f32>(1.0, 0.0); }
            continue;
        }
        let inv = 1.0 / ud;
        let ta = (0.0 - uo) * inv;
        let tb = (1.0 - uo) * inv;
        t0 = max(t0, min(ta, tb));
        t1 = min(t1, max(ta, tb));
    }
    return vec2<f32>(t0, t1);
}

// Ray r's span (as sampler::ray_span): near to far for the uniform and
// proposal samplers in a contracted scene, else through the cube; clipped
// to the crop box. t0 > t1 when it misses.
fn sample_span(o: vec3<f32>, d: vec3<f32>) -> vec2<f32> {
    var span = cube_span(o, d);
    if prm.contract != 0u && (prm.uniform_n > 0u || prm.proposal_n > 0u) {
        span = vec2<f32>(CONTRACT_NEAR, CONTRACT_FAR);
    }
    return crop_span(o, d, span);
}

// The proposal sampler's fine samples of ray r (as sampler::sample_rays):
// `proposal_n` intervals between the edges in `fine` (normalised ray
// coordinates of the span), each sampled at its middle with its width
// (at least 1e-6); like uniform_ray, the first `limit` from `base` with
// `fill`, a render ray's waves going on from the next sample.
fn proposal_ray(r: u32, fill: bool, base: u32, limit: u32, state: f32, span: vec2<f32>) -> u32 {
    let o = vec3<f32>(ray_geo[r * 8u], ray_geo[r * 8u + 1u], ray_geo[r * 8u + 2u]);
    let d = vec3<f32>(ray_geo[r * 8u + 3u], ray_geo[r * 8u + 4u], ray_geo[r * 8u + 5u]);
    let total = prm.proposal_n;
    let e0 = r * (total + 1u);
    var j = select(0u, u32(state), state > 0.0);
    var n = 0u;
    while j < total && n < limit {
        if fill {
            let a = s_to_t(fine[e0 + j], span.x, span.y);
            let b = s_to_t(fine[e0 + j + 1u], span.x, span.y);
            put_sample(base + n, o, d, 0.5 * (a + b), max(b - a, 1e-6));
        }
        n += 1u;
        j += 1u;
    }
    if fill && prm.mode == 1u {
        ray_geo[r * 8u + 7u] = select(f32(j), -1.0, j >= total);
    }
    return n;
}

// Whether rays go on from their march state (render rays, wave marches).
fn marches_on() -> bool {
    return prm.mode == 1u || prm.waves != 0u;
}

// The cell of p in cascade k (as occupancy::cell_xyz).
fn cell_xyz(p: vec3<f32>, k: u32) -> vec3<u32> {
    let lo = cascade_min(k);
    let s = cell_size(k);
    var c = vec3<u32>(0u);
    for (var a = 0u; a < 3u; a += 1u) { c[a] = u32(clamp(i32((p[a] - lo) / s), 0, i32(GRID) - 1)); }
    return c;
}

// With `blocks`, the level of the coarsest empty block of the pyramid
// around empty point p of cascade k (as occupancy::Marcher::more); else 0.
fn empty_level(p: vec3<f32>, k: u32) -> u32 {
    if prm.blocks == 0u { return 0u; }
    let c = cell_xyz(p, k);
    var l = 0u;
    while l < ACCEL_LEVELS {
        let w = accel_word(l + 1u, k, c, prm.cascades);
        if ((bits[w.x] >> w.y) & 1u) != 0u { break; }
        l += 1u;
    }
    return l;
}

// Marches ray r (as occupancy::march); with `fill`, writes its first
// `limit` samples from `base`. Returns the samples marched (at most limit).
// Render rays (mode 1) march in waves of at most `max_samples` samples,
// each going on where the last stopped (the march state in ray_geo): the
// same samples as one march, waves summing to the CPU's cap.
fn march_ray(r: u32, fill: bool, base: u32, limit: u32) -> u32 {
    let state = select(0.0, ray_geo[r * 8u + 7u], marches_on());
    if state < 0.0 { return 0u; }
    let o = vec3<f32>(ray_geo[r * 8u], ray_geo[r * 8u + 1u], ray_geo[r * 8u + 2u]);
    let d = vec3<f32>(ray_geo[r * 8u + 3u], ray_geo[r * 8u + 4u], ray_geo[r * 8u + 5u]);
    let jitter = ray_geo[r * 8u + 6u];
    let span = sample_span(o, d);
    let t0 = span.x;
    let t1 = span.y;
    if !(t0 <= t1) { return 0u; }
    if prm.proposal_n > 0u {
        return proposal_ray(r, fill, base, limit, state, span);
    }
    if prm.uniform_n > 0u {
        return uniform_ray(r, fill, base, limit, state, span);
    }
    var t = t0 + step_dt(t0) * jitter;
    if state > 0.0 { t = state; }
    var n = 0u;
    while t < t1 && n < limit {
        let p = o + t * d;
        let dt = step_dt(t);
        let k = cascade_of(p);
        if occupied(k, cell_of(p, k)) {
            if fill { put_sample(base + n, o, d, t, dt); }
            n += 1u;
            t += dt;
        } else {
            // Skip to where the ray leaves this cell (or the coarsest empty
            // block around it), in whole steps.
            let lo = cascade_min(k);
            let cs = cell_size(k) * f32(1u << empty_level(p, k));
            var t_exit = 3.0e38;
            for (var a = 0u; a < 3u; a += 1u) {
                if d[a] == 0.0 { continue; }
                let c = floor((p[a] - lo) / cs);
                let edge = lo + (c + select(0.0, 1.0, d[a] > 0.0)) * cs;
                let te = (edge - o[a]) * (1.0 / d[a]);
                if te > t { t_exit = min(t_exit, te); }
            }
            if t_exit >= 3.0e38 { break; }
            t += max(ceil((t_exit - t) / dt), 1.0) * dt;
        }
    }
    // A render ray's state after its wave's samples: done when it has
    // fewer than the wave's samples (`count` found no more) or left the box.
    if fill && marches_on() {
        let done = limit < prm.max_samples || !(t < t1);
        ray_geo[r * 8u + 7u] = select(t, -1.0, done);
    }
    return n;
}

@compute @workgroup_size(64)
fn count(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    if r >= live_rays() {
        counts[r] = 0u;
        return;
    }
    let n = march_ray(r, false, 0u, prm.max_samples);
    counts[r] = n;
    // A render ray with no samples left is done (fill skips it).
    if n == 0u && marches_on() { ray_geo[r * 8u + 7u] = -1.0; }
}

var<workgroup> kept_sh: atomic<u32>;
var<workgroup> rays_sh: atomic<u32>;

// Wave marches: a later wave's scan goes on after the step's earlier
// waves (their samples, the room they left, the rays they kept).
fn wave_after() -> bool {
    return prm.waves != 0u && prm.wave > 0u;
}

// Ray counts are scanned in blocks of 256 rays, any number of them:
// `scan_parts` sums each block's counts, `scan` (one workgroup) turns the
// sums into each block's first offset, finds the kept samples (the largest
// prefix within the room; rays past it are dropped whole) and writes the
// counters, and `scan_offsets` writes each ray's offset.
// The counts of block b's rays scanned in `scan_sh` (inclusive); returns
// this thread's count (0 past the last ray). Every thread calls it.
fn scan_block(b: u32, lid: u32) -> u32 {
    let i = b * 256u + lid;
    var c = 0u;
    if i < prm.n_rays { c = counts[i]; }
    scan_sh[lid] = c;
    scan_workgroup(lid);
    return c;
}

@compute @workgroup_size(256)
fn scan_parts(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let b = workgroup_index(wid, nwg);
    scan_block(b, lid);
    if lid == 255u { parts[b] = scan_sh[255]; }
}

var<workgroup> cut_sh: atomic<u32>;

@compute @workgroup_size(256)
fn scan(@builtin(local_invocation_index) lid: u32) {
    let n = prm.n_rays;
    let nb = (n + 255u) / 256u;
    // Where this scan's samples start among the step's (0 but in a wave march).
    let base = select(0u, info.base + info.kept, wave_after());
    let marched_before = select(0u, info.marched, wave_after());
    let rays_before = select(n, info.kept_rays, wave_after());
    let room = prm.capacity - min(base, prm.capacity);
    let per = (nb + 255u) / 256u;
    let a = min(lid * per, nb);
    let b = min(a + per, nb);
    var s = 0u;
    for (var i = a; i < b; i += 1u) { s += parts[i]; }
    scan_sh[lid] = s;
    if lid == 0u {
        atomicStore(&kept_sh, 0u);
        atomicStore(&rays_sh, 0u);
        atomicStore(&cut_sh, nb);
    }
    scan_workgroup(lid);
    // Each block's first offset; the cut block, where the prefix first
    // exceeds the room (at most one block).
    var run = scan_sh[lid] - s;
    for (var i = a; i < b; i += 1u) {
        let first = run;
        run += parts[i];
        parts[i] = first;
        if first <= room && run > room { atomicMin(&cut_sh, i); }
    }
    // (Every thread has read `info` by now.)
    workgroupBarrier();
    let cut = atomicLoad(&cut_sh);
    let total = scan_sh[255];
    workgroupBarrier();
    // The cut block's rays, one a thread: the largest inclusive prefix
    // within the room (kept rays: those of it that exist).
    let live = live_rays();
    let cb = min(cut, max(nb, 1u) - 1u);
    let i = cb * 256u + lid;
    scan_block(cb, lid);
    let off = parts[cb];
    let incl = off + scan_sh[lid];
    if cut < nb && i < n && incl <= room {
        atomicMax(&kept_sh, incl);
        if i < live { atomicAdd(&rays_sh, 1u); }
    }
    workgroupBarrier();
    var kept = total;
    var kept_rays = min(n, live);
    if cut < nb {
        kept = max(atomicLoad(&kept_sh), off);
        kept_rays = min(cut * 256u, live) + atomicLoad(&rays_sh);
    }
    if lid == 0u {
        offsets[n] = kept;
        let wf = (kept + 63u) / 64u;
        let wb = select(0u, (kept + prm.bwd_wg - 1u) / max(prm.bwd_wg, 1u), prm.bwd_wg > 0u);
        info.fwd_x = max(wf, 1u);
        info.fwd_y = 1u;
        info.fwd_z = 1u;
        info.bwd_x = max(wb, 1u);
        info.bwd_y = 1u;
        info.bwd_z = 1u;
        info.kept = kept;
        info.base = base;
        // A wave march: the step's marched samples, and the rays no wave dropped.
        info.marched = marched_before + total;
        info.kept_rays = min(rays_before, kept_rays);
        // Running totals (lo, hi) of kept and of marched samples.
        let lo = info.kept_lo + kept;
        info.kept_hi += select(0u, 1u, lo < kept);
        info.kept_lo = lo;
        let ml = info.marched_lo + total;
        info.marched_hi += select(0u, 1u, ml < total);
        info.marched_lo = ml;
    }
    // The per-sample kernels' last workgroup reads past the kept samples:
    // their gradients must be zero there.
    if prm.bwd_wg > 0u && lid < 64u && kept + lid < prm.capacity {
        for (var k = 0u; k < 4u; k += 1u) { d_samples[(kept + lid) * 4u + k] = 0.0; }
    }
}

// Each ray's offset: its block's first plus the block's prefix, at most
// the kept samples (so a dropped ray has none).
@compute @workgroup_size(256)
fn scan_offsets(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let b = workgroup_index(wid, nwg);
    let i = b * 256u + lid;
    let c = scan_block(b, lid);
    if i < prm.n_rays { offsets[i] = min(parts[b] + scan_sh[lid] - c, info.kept); }
}

@compute @workgroup_size(64)
fn fill(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let a = offsets[r];
    let b = offsets[r + 1u];
    if b > a { march_ray(r, true, a, b - a); }
}

// Wave marches, after a wave's density pass: ray r keeps its wave samples
// while its transmittance is at least `min_t` (as the CPU trainer's
// march_in_waves); once it falls below, the ray stops.
@compute @workgroup_size(64)
fn wave_keep(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let a = offsets[r];
    let b = offsets[r + 1u];
    var tr = select(1.0, trans[r], prm.wave > 0u);
    var k = 0u;
    for (var i = a; i < b; i += 1u) {
        if tr < prm.min_t { break; }
        let sigma = exp(min(dens[i * prm.dens_stride], MAX_LOG_DENSITY));
        tr *= exp(-sigma * dtt[(info.base + i) * 2u]);
        k += 1u;
    }
    trans[r] = tr;
    if tr < prm.min_t { ray_geo[r * 8u + 7u] = -1.0; }
    let g = (prm.wave * prm.n_rays + r) * 2u;
    segs[g] = info.base + a;
    segs[g + 1u] = k;
}

// Wave marches: each ray's kept samples over the waves.
@compute @workgroup_size(64)
fn kept_count(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    var k = 0u;
    for (var w = 0u; w < prm.n_waves; w += 1u) { k += segs[(w * prm.n_rays + r) * 2u + 1u]; }
    counts[r] = k;
}

// Wave marches: each ray's kept samples, wave after wave, into the
// compacted buffers (as many as the compaction's scan kept).
@compute @workgroup_size(64)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let c = offsets_c[r];
    let n = offsets_c[r + 1u] - c;
    var j = 0u;
    for (var w = 0u; w < prm.n_waves; w += 1u) {
        let g = (w * prm.n_rays + r) * 2u;
        let first = segs[g];
        for (var i = 0u; i < segs[g + 1u] && j < n; i += 1u) {
            let s = first + i;
            for (var k = 0u; k < 3u; k += 1u) {
                positions_c[(c + j) * 3u + k] = positions[s * 3u + k];
                dirs_c[(c + j) * 3u + k] = ray_geo[r * 8u + 3u + k];
            }
            dtt_c[(c + j) * 2u] = dtt[s * 2u];
            dtt_c[(c + j) * 2u + 1u] = dtt[s * 2u + 1u];
            j += 1u;
        }
    }
}

// The r-th drawable occupied cell of cascade k (r below the cascade's
// total): a binary search of the prefix sums for its word, then its bit.
fn nth_occupied(k: u32, r: u32) -> u32 {
    let base = k * (CASCADE_WORDS + 1u);
    // prefix[lo] <= r < prefix[hi] throughout.
    var lo = 0u;
    var hi = CASCADE_WORDS;
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if prefix[base + mid] <= r { lo = mid; } else { hi = mid; }
    }
    var b = bits[k * CASCADE_WORDS + lo] & drawable_mask(k, lo);
    for (var i = prefix[base + lo]; i < r; i += 1u) { b &= b - 1u; }
    return lo * 32u + firstTrailingBit(b);
}

@compute @workgroup_size(64)
fn grid_cells(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let local = thread_index(wid, nwg, lid, 64u);
    let s = cprm.first + local;
    if local >= cprm.count || s >= cprm.n_per_cascade * cprm.cascades { return; }
    let k = s / cprm.n_per_cascade;
    let j = s % cprm.n_per_cascade;
    let key = step_key(cprm.seed, cprm.update);
    var cell = j;
    var skip = false;
    if cprm.all_cells == 0u {
        cell = min(u32(random_value(key, s * 16u) * f32(CELLS)), CELLS - 1u);
        if j >= cprm.n_uniform {
            let total = prefix[k * (CASCADE_WORDS + 1u) + CASCADE_WORDS];
            skip = total == 0u;
            cell = 0u;
            if !skip { cell = nth_occupied(k, min(u32(random_value(key, s * 16u + 1u) * f32(total)), total - 1u)); }
        }
    }
    let x = cell % GRID;
    let y = (cell / GRID) % GRID;
    let z = cell / (GRID * GRID);
    // Cells inside the next finer cascade are never queried.
    let q = GRID / 4u;
    let inner = k > 0u && x >= q && x < 3u * q && y >= q && y < 3u * q && z >= q && z < 3u * q;
    cells[local] = select(k * CELLS + cell, SKIP_CELL, inner || skip);
    let lo = cascade_min(k);
    let cs = cell_size(k);
    let p = vec3<f32>(lo + (f32(x) + random_value(key, s * 16u + 8u)) * cs,
                      lo + (f32(y) + random_value(key, s * 16u + 9u)) * cs,
                      lo + (f32(z) + random_value(key, s * 16u + 10u)) * cs);
    let f = to_field(p, cprm.aabb_lo, cprm.aabb_hi);
    for (var a = 0u; a < 3u; a += 1u) {
        positions[local * 3u + a] = f[a];
        dirs[local * 3u + a] = select(0.0, 1.0, a == 2u);
    }
}

@compute @workgroup_size(64)
fn used(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let a = offsets[r];
    let b = offsets[r + 1u];
    var tr = 1.0;
    var u = b - a;
    for (var i = a; i < b; i += 1u) {
        let sigma = exp(min(dens[i * prm.dens_stride], MAX_LOG_DENSITY));
        tr *= exp(-sigma * dtt[i * 2u]);
        if tr < prm.min_t {
            u = i + 1u - a;
            break;
        }
    }
    counts[r] = u;
}

@compute @workgroup_size(64)
fn compact(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let r = thread_index(wid, nwg, lid, 64u);
    if r >= prm.n_rays { return; }
    let a = offsets[r];
    let c = offsets_c[r];
    let n = offsets_c[r + 1u] - c;
    for (var j = 0u; j < n; j += 1u) {
        for (var k = 0u; k < 3u; k += 1u) {
            positions_c[(c + j) * 3u + k] = positions[(a + j) * 3u + k];
            dirs_c[(c + j) * 3u + k] = dirs[(a + j) * 3u + k];
        }
        dtt_c[(c + j) * 2u] = dtt[(a + j) * 2u];
        dtt_c[(c + j) * 2u + 1u] = dtt[(a + j) * 2u + 1u];
    }
}
