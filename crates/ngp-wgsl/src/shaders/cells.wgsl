// Occupancy-grid cells shared by the march and occupancy kernels (the
// constants GRID, CELLS and CASCADE_WORDS come from the generated
// `nerf_constants`): which cells of a bitfield word an update may draw.

// Cells of cascade k's bitfield word w (32 consecutive x cells of a row)
// that an update may draw, as a mask: all but those inside the next finer
// cascade (the cube [GRID/4, 3 GRID/4)^3 of cascade k > 0, which no query
// reaches; with GRID a multiple of 128 its x range is whole words).
fn drawable_mask(k: u32, w: u32) -> u32 {
    let row = GRID / 32u;
    let xb = w % row;
    let y = (w / row) % GRID;
    let z = w / (row * GRID);
    let q = GRID / 4u;
    let qb = q / 32u;
    let inner = k > 0u && xb >= qb && xb < 3u * qb && y >= q && y < 3u * q && z >= q && z < 3u * q;
    return select(0xffffffffu, 0u, inner);
}

// The occupancy grid's block pyramid (ngp_core::nerf::occupancy::MarchAccel),
// for marching through empty space in long jumps: level l in
// 1..=ACCEL_LEVELS holds, per cascade, blocks of 2^l cells a side as rows
// of GRID >> l bits (row y + side z, at least one word a row), a bit set
// when any cell of the block is occupied; the levels one after another,
// in the bitfield's buffer after its cascades' words. Level 0 is the
// bitfield itself (rows of GRID bits).
fn accel_side(l: u32) -> u32 {
    return GRID >> l;
}

fn accel_row_words(l: u32) -> u32 {
    return max(accel_side(l) / 32u, 1u);
}

// The first word of level l in the bitfield's buffer (0: the bitfield;
// ACCEL_LEVELS + 1: the end of the pyramid).
fn accel_base(l: u32, cascades: u32) -> u32 {
    if l == 0u { return 0u; }
    var b = cascades * CASCADE_WORDS;
    for (var j = 1u; j < l; j += 1u) {
        let s = accel_side(j);
        b += cascades * s * s * accel_row_words(j);
    }
    return b;
}

// The word of level l >= 1 holding the block of cell c of cascade k, and
// the block's bit in it.
fn accel_word(l: u32, k: u32, c: vec3<u32>, cascades: u32) -> vec2<u32> {
    let s = accel_side(l);
    let b = c >> vec3<u32>(l);
    let w = accel_base(l, cascades) + (k * s * s + b.y + s * b.z) * accel_row_words(l) + (b.x >> 5u);
    return vec2<u32>(w, b.x & 31u);
}

// The even bits of x packed into its low half (bit 2i -> bit i).
fn even_bits(v: u32) -> u32 {
    var x = v & 0x55555555u;
    x = (x | (x >> 1u)) & 0x33333333u;
    x = (x | (x >> 2u)) & 0x0f0f0f0fu;
    x = (x | (x >> 4u)) & 0x00ff00ffu;
    return (x | (x >> 8u)) & 0x0000ffffu;
}
