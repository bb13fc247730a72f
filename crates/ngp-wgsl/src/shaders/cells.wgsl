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
