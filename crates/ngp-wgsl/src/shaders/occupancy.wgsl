// The occupancy grid's update (as ngp_core::nerf::occupancy::OccupancyGrid::apply),
// in five entry points dispatched in order:
// `decay` (every cell *= 0.95), `apply` (sampled cells take the max with
// sigma * MIN_STEP * 2^cascade: atomicMax on the f32 bits, exact for
// non-negative values), `partial_sums` and `threshold` (mean of cascade 0,
// threshold min(0.01, mean)), `bits` (the bitfield, 32 cells per word, the
// same bytes as the CPU's u64 words), `occupied_fraction` (threshold[1]);
// and `occupied_prefix`, run at the
// start of an update that draws among occupied cells: per cascade the
// prefix sums of the occupied cells an update may draw (march.wgsl's
// `grid_cells` draws uniformly among them, as the CPU's
// OccupancyGrid::update_cells); and `accel_level`, once per level after
// the bitfield: the block pyramid the march jumps empty space with
// (cells.wgsl `accel_base`, as ngp_core::nerf::occupancy::MarchAccel).

struct OccParams {
    n_cells: u32,
    n_samples: u32,
    cells_per_cascade: u32,
    n_partials: u32,
    decay: f32,
    min_step: f32,
    // sigma of sample s: sigma[s * sigma_stride + sigma_offset].
    sigma_stride: u32,
    sigma_offset: u32,
    // 1: the values are log-densities (the density MLP's output 0):
    // sigma = exp(min(v, 15)) as the NeRF field.
    log_density: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> prm: OccParams;
// Optical thicknesses (f32 bits), cascade after cascade.
@group(0) @binding(1) var<storage, read_write> density: array<atomic<u32>>;
// Per sample: cascade * cells_per_cascade + cell (0xffffffff: skipped).
@group(0) @binding(2) var<storage, read> cells: array<u32>;
@group(0) @binding(3) var<storage, read> sigma: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;
@group(0) @binding(5) var<storage, read_write> threshold: array<f32>;
@group(0) @binding(6) var<storage, read_write> bits: array<u32>;
// Per cascade, CASCADE_WORDS + 1 words: before each bitfield word, the
// drawable occupied cells of the cascade's earlier words; last, their total.
@group(0) @binding(7) var<storage, read_write> prefix: array<u32>;

// One level of the block pyramid: `level` (1..=ACCEL_LEVELS) from the
// level below it (the bitfield for level 1).
struct AccelParams {
    level: u32,
    cascades: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(8) var<uniform> aprm: AccelParams;

var<workgroup> sums: array<f32, 256>;

fn density_at(i: u32) -> f32 {
    return bitcast<f32>(atomicLoad(&density[i]));
}

@compute @workgroup_size(256)
fn decay(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 256u);
    if i >= prm.n_cells { return; }
    atomicStore(&density[i], bitcast<u32>(density_at(i) * prm.decay));
}

@compute @workgroup_size(256)
fn apply(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let s = thread_index(wid, nwg, lid, 256u);
    if s >= prm.n_samples { return; }
    let c = cells[s];
    if c == 0xffffffffu { return; }
    let k = c / prm.cells_per_cascade;
    var sg = sigma[s * prm.sigma_stride + prm.sigma_offset];
    if prm.log_density != 0u { sg = exp(min(sg, MAX_LOG_DENSITY)); }
    let v = sg * prm.min_step * f32(1u << k);
    if v > 0.0 { atomicMax(&density[c], bitcast<u32>(v)); }
}

// Sums of 256 cells of cascade 0 per workgroup.
@compute @workgroup_size(256)
fn partial_sums(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 256u);
    sums[lid] = select(0.0, density_at(min(i, prm.cells_per_cascade - 1u)), i < prm.cells_per_cascade);
    workgroupBarrier();
    for (var w = 128u; w > 0u; w >>= 1u) {
        if lid < w { sums[lid] += sums[lid + w]; }
        workgroupBarrier();
    }
    if lid == 0u && i < prm.cells_per_cascade { partials[workgroup_index(wid, nwg)] = sums[0]; }
}

// One workgroup: the mean of cascade 0 and the threshold.
@compute @workgroup_size(256)
fn threshold_of_mean(@builtin(local_invocation_index) lid: u32) {
    var acc = 0.0;
    for (var j = lid; j < prm.n_partials; j += 256u) { acc += partials[j]; }
    sums[lid] = acc;
    workgroupBarrier();
    for (var w = 128u; w > 0u; w >>= 1u) {
        if lid < w { sums[lid] += sums[lid + w]; }
        workgroupBarrier();
    }
    if lid == 0u { threshold[0] = min(0.01, sums[0] / f32(prm.cells_per_cascade)); }
}

@compute @workgroup_size(256)
fn bitfield(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let w = thread_index(wid, nwg, lid, 256u);
    if w * 32u >= prm.n_cells { return; }
    let thr = threshold[0];
    var b = 0u;
    for (var j = 0u; j < 32u; j += 1u) {
        if density_at(w * 32u + j) > thr { b |= 1u << j; }
    }
    bits[w] = b;
}

// One workgroup: the occupied fraction of the bitfield (every cascade)
// into threshold[1], as ngp_core's OccupancyGrid::occupancy.
@compute @workgroup_size(256)
fn occupied_fraction(@builtin(local_invocation_index) lid: u32) {
    var own = 0u;
    for (var w = lid; w * 32u < prm.n_cells; w += 256u) { own += countOneBits(bits[w]); }
    sums[lid] = f32(own);
    workgroupBarrier();
    for (var w = 128u; w > 0u; w >>= 1u) {
        if lid < w { sums[lid] += sums[lid + w]; }
        workgroupBarrier();
    }
    if lid == 0u { threshold[1] = sums[0] / f32(prm.n_cells); }
}

// Bitfield words per thread of `occupied_prefix`.
const PREFIX_WORDS: u32 = CASCADE_WORDS / 256u;

fn drawable_count(k: u32, w: u32) -> u32 {
    return countOneBits(bits[k * CASCADE_WORDS + w] & drawable_mask(k, w));
}

// One workgroup per cascade: thread t sums the drawable occupied cells of
// its PREFIX_WORDS words, the workgroup scans the sums, and each thread
// writes its words' exclusive prefix sums (the last thread the total).
@compute @workgroup_size(256)
fn occupied_prefix(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let k = wid.x;
    let first = lid * PREFIX_WORDS;
    var own = 0u;
    for (var j = 0u; j < PREFIX_WORDS; j += 1u) { own += drawable_count(k, first + j); }
    scan_sh[lid] = own;
    scan_workgroup(lid);
    let out = k * (CASCADE_WORDS + 1u);
    var run = scan_sh[lid] - own;
    for (var j = 0u; j < PREFIX_WORDS; j += 1u) {
        prefix[out + first + j] = run;
        run += drawable_count(k, first + j);
    }
    if lid == 255u { prefix[out + CASCADE_WORDS] = run; }
}

// Word j of the rows of level l (the bitfield at level 0).
fn pyramid_word(l: u32, j: u32) -> u32 {
    return bits[accel_base(l, aprm.cascades) + j];
}

// One word of level `aprm.level` a thread: 32 blocks of a row, each the OR
// of its 8 halves one level down (pairs of bits of 4 finer rows).
@compute @workgroup_size(64)
fn accel_level(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 64u);
    let l = aprm.level;
    let s = accel_side(l);
    let wpr = accel_row_words(l);
    if i >= aprm.cascades * s * s * wpr { return; }
    let wx = i % wpr;
    let row = i / wpr;
    let k = row / (s * s);
    let y = row % s;
    let z = (row / s) % s;
    let fs = 2u * s;
    let fine = accel_row_words(l - 1u);
    var lo = 0u;
    var hi = 0u;
    for (var q = 0u; q < 4u; q += 1u) {
        let frow = k * fs * fs + (2u * y + (q & 1u)) + fs * (2u * z + (q >> 1u));
        if fine >= 2u {
            lo |= pyramid_word(l - 1u, frow * fine + 2u * wx);
            hi |= pyramid_word(l - 1u, frow * fine + 2u * wx + 1u);
        } else {
            lo |= pyramid_word(l - 1u, frow);
        }
    }
    bits[accel_base(l, aprm.cascades) + i] = even_bits(lo | (lo >> 1u)) | (even_bits(hi | (hi >> 1u)) << 16u);
}
