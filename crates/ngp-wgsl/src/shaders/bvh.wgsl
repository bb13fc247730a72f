// A mesh's BVH on the device and its queries, mirroring
// ngp_core::mesh::bvh::Bvh line for line: the closest point on the surface
// (`closest`, a stack traversal nearer child first), the generalised winding
// number with the dipole approximation of far clusters (`winding_number`),
// and the signed distance of a point within a bound of the surface, with
// the CPU's side shortcut (`signed_distance_within`). Owns its two bindings
// (the nodes and the triangles, uploaded once by `crate::mesh_truth`).
// Needs common.wgsl and the generated `shaders::sdf_constants` before it.

// Mirror of `crate::mesh_truth::BvhNode` (ngp_core's FlatNode).
struct BvhNode {
    lo: vec3<f32>,
    // Leaf: first triangle. Inner: left child (right at start + 1).
    start: u32,
    hi: vec3<f32>,
    // Triangles of a leaf; 0 for an inner node.
    count: u32,
    dipole: vec3<f32>,
    radius: f32,
    centre: vec3<f32>,
    _pad: u32,
}

@group(0) @binding(10) var<storage, read> nodes: array<BvhNode>;
// Nine floats per triangle (three vertices), in BVH order.
@group(0) @binding(11) var<storage, read> tris: array<f32>;

// The largest f32: a search bound of it (or more) is no bound.
const F32_MAX: f32 = 3.40282347e38;
// Bounds from here up square past F32_MAX.
const UNBOUNDED: f32 = 1.8e19;
const PI: f32 = 3.14159265358979;

struct Tri {
    a: vec3<f32>,
    b: vec3<f32>,
    c: vec3<f32>,
}

fn triangle(i: u32) -> Tri {
    let o = 9u * i;
    return Tri(vec3<f32>(tris[o], tris[o + 1u], tris[o + 2u]),
               vec3<f32>(tris[o + 3u], tris[o + 4u], tris[o + 5u]),
               vec3<f32>(tris[o + 6u], tris[o + 7u], tris[o + 8u]));
}

// Aabb::dist2: squared distance from p to a node's box (0 inside).
fn box_dist2(i: u32, p: vec3<f32>) -> f32 {
    let d = max(max(nodes[i].lo - p, p - nodes[i].hi), vec3<f32>(0.0));
    return dot(d, d);
}

// closest_on_triangle (Ericson 5.1.5).
fn closest_on_triangle(p: vec3<f32>, t: Tri) -> vec3<f32> {
    let ab = t.b - t.a;
    let ac = t.c - t.a;
    let ap = p - t.a;
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 { return t.a; }
    let bp = p - t.b;
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 { return t.b; }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 { return t.a + ab * (d1 / (d1 - d3)); }
    let cp = p - t.c;
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 { return t.c; }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 { return t.a + ac * (d2 / (d2 - d6)); }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return t.b + (t.c - t.b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    return t.a + ab * (vb * denom) + ac * (vc * denom);
}

// The closest surface point within a search bound (Bvh::closest).
struct Closest {
    found: bool,
    dist: f32,
    point: vec3<f32>,
    // BVH order.
    tri: u32,
}

fn closest(p: vec3<f32>, bound: f32) -> Closest {
    var best = select(bound * bound, F32_MAX, bound >= UNBOUNDED);
    var c = Closest(false, 0.0, vec3<f32>(0.0), 0u);
    var stack: array<u32, STACK>;
    stack[0] = 0u;
    var sp = 1u;
    while sp > 0u {
        sp -= 1u;
        let ni = stack[sp];
        if box_dist2(ni, p) >= best { continue; }
        let n = nodes[ni];
        if n.count > 0u {
            for (var i = n.start; i < n.start + n.count; i += 1u) {
                let q = closest_on_triangle(p, triangle(i));
                let d = dot(q - p, q - p);
                if d < best {
                    best = d;
                    c = Closest(true, 0.0, q, i);
                }
            }
        } else {
            let l = n.start;
            let r = n.start + 1u;
            // Push the farther child first so the nearer is searched first.
            let near_left = box_dist2(l, p) < box_dist2(r, p);
            stack[sp] = select(l, r, near_left);
            stack[sp + 1u] = select(r, l, near_left);
            sp += 2u;
        }
    }
    c.dist = sqrt(best);
    return c;
}

// The signed solid angle of t seen from p (Van Oosterom and Strackee).
fn solid_angle(p: vec3<f32>, t: Tri) -> f32 {
    let a = t.a - p;
    let b = t.b - p;
    let c = t.c - p;
    let la = length(a);
    let lb = length(b);
    let lc = length(c);
    let num = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    return 2.0 * atan2(num, den);
}

// The generalised winding number at p (Bvh::winding_number): far clusters
// (beyond BETA times their radius) by their dipole, leaves exactly.
fn winding_number(p: vec3<f32>) -> f32 {
    var w = 0.0;
    var stack: array<u32, STACK>;
    stack[0] = 0u;
    var sp = 1u;
    while sp > 0u {
        sp -= 1u;
        let n = nodes[stack[sp]];
        let d = n.centre - p;
        let dl = length(d);
        if n.count == 0u && dl > BETA * n.radius {
            w += dot(d, n.dipole) / (dl * dl * dl);
        } else if n.count > 0u {
            for (var i = n.start; i < n.start + n.count; i += 1u) { w += solid_angle(p, triangle(i)); }
        } else {
            stack[sp] = n.start;
            stack[sp + 1u] = n.start + 1u;
            sp += 2u;
        }
    }
    return w / (4.0 * PI);
}

// The smallest barycentric coordinate of q (in the plane of t).
fn interior_margin(q: vec3<f32>, t: Tri) -> f32 {
    let e0 = t.b - t.a;
    let e1 = t.c - t.a;
    let v = q - t.a;
    let d00 = dot(e0, e0);
    let d01 = dot(e0, e1);
    let d11 = dot(e1, e1);
    let d20 = dot(v, e0);
    let d21 = dot(v, e1);
    let den = d00 * d11 - d01 * d01;
    if den <= 0.0 { return -1.0; }
    let b1 = (d11 * d20 - d01 * d21) / den;
    let b2 = (d00 * d21 - d01 * d20) / den;
    return min(min(b1, b2), 1.0 - b1 - b2);
}

// Bvh::signed_distance_within: negative inside; the side of the closest
// triangle where p is just off its interior, else the winding number's
// sign; +-bound when nothing is within bound (UNBOUNDED or more: no bound).
fn signed_distance_within(p: vec3<f32>, bound: f32) -> f32 {
    let c = closest(p, bound);
    if !c.found { return select(bound, -bound, winding_number(p) > 0.5); }
    let t = triangle(c.tri);
    let n = cross(t.b - t.a, t.c - t.a);
    let edge = min(min(distance(t.a, t.b), distance(t.b, t.c)), distance(t.c, t.a));
    if c.dist < SIDE_EDGE_FRACTION * edge && interior_margin(c.point, t) > SIDE_MIN_MARGIN {
        return select(-c.dist, c.dist, dot(p - c.point, n) > 0.0);
    }
    return select(c.dist, -c.dist, winding_number(p) > 0.5);
}
