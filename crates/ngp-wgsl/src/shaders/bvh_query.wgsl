// Queries of a mesh's BVH at given points, one thread each: point i is
// (x, y, z, bound) and gets (closest distance within the bound or -1,
// winding number, signed distance within the bound, 0). What the parity
// tests compare with the CPU's Bvh.
// Needs common.wgsl, the generated SDF constants and bvh.wgsl before it.

struct QueryParams {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> qprm: QueryParams;
@group(0) @binding(1) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> answers: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = thread_index(wid, nwg, lid, 64u);
    if i >= qprm.n { return; }
    let q = queries[i];
    let c = closest(q.xyz, q.w);
    answers[i] = vec4<f32>(select(-1.0, c.dist, c.found), winding_number(q.xyz), signed_distance_within(q.xyz, q.w),
                           0.0);
}
