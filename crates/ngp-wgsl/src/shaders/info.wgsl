// The counters a march leaves (march.rs `MarchInfo`, checked against it):
// the indirect arguments (x, y, z) of the 64-wide forward and of the
// backward, the batch's kept samples, marched samples and kept rays, and
// running totals (lo, hi words) of kept and of marched samples.
struct MarchInfo {
    fwd_x: u32,
    fwd_y: u32,
    fwd_z: u32,
    _pad0: u32,
    bwd_x: u32,
    bwd_y: u32,
    bwd_z: u32,
    _pad1: u32,
    kept: u32,
    marched: u32,
    kept_rays: u32,
    // A wave march: the step's first sample of the wave.
    base: u32,
    kept_lo: u32,
    kept_hi: u32,
    marched_lo: u32,
    marched_hi: u32,
}
