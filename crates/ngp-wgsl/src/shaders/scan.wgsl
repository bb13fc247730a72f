// A workgroup's prefix sums over 256 threads, shared by march.wgsl's
// `scan` and occupancy.wgsl's `occupied_prefix`: each thread puts its
// value in `scan_sh[lid]`; after `scan_workgroup`, `scan_sh[lid]` is the
// inclusive sum of threads 0..=lid. Every thread of the workgroup calls it.

var<workgroup> scan_sh: array<u32, 256>;

fn scan_workgroup(lid: u32) {
    workgroupBarrier();
    for (var off = 1u; off < 256u; off <<= 1u) {
        var v = 0u;
        if lid >= off { v = scan_sh[lid - off]; }
        workgroupBarrier();
        scan_sh[lid] += v;
        workgroupBarrier();
    }
}
