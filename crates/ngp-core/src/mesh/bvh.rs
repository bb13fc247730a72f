//! A bounding volume hierarchy over a mesh's triangles for the two queries
//! signed distance needs: the closest point on the surface, and the
//! generalised winding number (Jacobson et al. 2013), evaluated fast with
//! the dipole approximation of far clusters (Barill et al. 2018). The
//! winding number makes the sign robust on meshes that are not watertight
//! (holes, cracks, open bases): inside is where it exceeds 1/2.

use glam::Vec3;

use super::{Aabb, Mesh};

const LEAF: usize = 4;
/// A cluster counts as far when the query point is farther than BETA times
/// its radius from its centre (the device's winding number uses the same).
pub const BETA: f32 = 2.0;
/// The side shortcut of [`Bvh::signed_distance_within`] holds within this
/// fraction of the closest triangle's shortest edge...
pub const SIDE_EDGE_FRACTION: f32 = 0.05;
/// ...when the closest point's smallest barycentric coordinate exceeds this.
pub const SIDE_MIN_MARGIN: f32 = 0.02;
/// Depth of the traversal stacks (a median-split tree of 2^32 triangles is
/// 31 levels deep; each level leaves at most one node on the stack).
pub const STACK: usize = 64;

/// One node of the hierarchy as plain data, for a backend that runs the
/// queries elsewhere (the GPU's): what [`Bvh::closest`] and
/// [`Bvh::winding_number`] read, in the tree's order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlatNode {
    /// The node's bounds.
    pub min: [f32; 3],
    /// Leaf: first triangle (BVH order). Inner: left child (right at `start + 1`).
    pub start: u32,
    /// The node's bounds.
    pub max: [f32; 3],
    /// Triangles of a leaf; 0 for an inner node.
    pub count: u32,
    /// The cluster's dipole: the sum of its triangles' area-weighted normals.
    pub dipole: [f32; 3],
    /// The cluster's radius around `centre`.
    pub radius: f32,
    /// The cluster's area-weighted centre.
    pub centre: [f32; 3],
}

#[derive(Clone, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first triangle and count. Inner: left child at `start`, right at `start + 1`, count = 0.
    start: u32,
    count: u32,
    /// Area-weighted normal sum (half the cross products) and area-weighted centre.
    dipole: Vec3,
    centre: Vec3,
    radius: f32,
}

/// The BVH; triangles are stored in node order.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    tris: Vec<[Vec3; 3]>,
    /// The mesh's index of each triangle in node order.
    orig: Vec<u32>,
}

/// A ray's first hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) direction.
    pub t: f32,
    /// The triangle's index in the mesh.
    pub triangle: u32,
    /// Barycentric weight of vertex 1 of the hit.
    pub u: f32,
    /// Barycentric weight of vertex 2.
    pub v: f32,
    /// The triangle's unit normal (its winding's side).
    pub normal: Vec3,
}

/// The closest surface point to a query.
#[derive(Clone, Copy, Debug)]
pub struct Closest {
    /// Distance from the query to `point`.
    pub dist: f32,
    /// The closest point on the surface.
    pub point: Vec3,
    /// Index into the BVH's triangle order (use [`Bvh::normal`]).
    pub triangle: u32,
}

impl Bvh {
    /// Builds the hierarchy over `mesh`'s triangles (top-down, median splits).
    pub fn new(mesh: &Mesh) -> Self {
        let mut tris: Vec<[Vec3; 3]> = (0..mesh.triangles.len()).map(|i| mesh.triangle(i)).collect();
        let mut cent: Vec<(Vec3, u32)> =
            tris.iter().enumerate().map(|(i, t)| ((t[0] + t[1] + t[2]) / 3.0, i as u32)).collect();
        let mut nodes =
            vec![Node { bounds: Aabb::EMPTY, start: 0, count: 0, dipole: Vec3::ZERO, centre: Vec3::ZERO, radius: 0.0 }];
        // Build top-down by median split on the longest axis of the centroids.
        let mut stack = vec![(0usize, 0usize, cent.len())];
        while let Some((ni, lo, hi)) = stack.pop() {
            let mut cb = Aabb::EMPTY;
            for c in &cent[lo..hi] {
                cb.grow(c.0);
            }
            if hi - lo <= LEAF {
                nodes[ni].start = lo as u32;
                nodes[ni].count = (hi - lo) as u32;
                continue;
            }
            let axis =
                cb.diag().to_array().iter().enumerate().fold(0, |a, (i, &v)| if v > cb.diag()[a] { i } else { a });
            let mid = (lo + hi) / 2;
            cent[lo..hi].select_nth_unstable_by(mid - lo, |a, b| a.0[axis].total_cmp(&b.0[axis]));
            let left = nodes.len();
            let blank = nodes[0].clone();
            nodes.push(blank.clone());
            nodes.push(blank);
            nodes[ni].start = left as u32;
            nodes[ni].count = 0;
            stack.push((left, lo, mid));
            stack.push((left + 1, mid, hi));
        }
        tris = cent.iter().map(|&(_, i)| tris[i as usize]).collect();
        let orig = cent.iter().map(|&(_, i)| i).collect();
        let mut bvh = Self { nodes, tris, orig };
        bvh.refit(0);
        bvh
    }

    /// Bounds and dipole data, bottom-up.
    fn refit(&mut self, ni: usize) {
        let (start, count) = (self.nodes[ni].start as usize, self.nodes[ni].count as usize);
        let (mut b, mut dip, mut wc, mut area) = (Aabb::EMPTY, Vec3::ZERO, Vec3::ZERO, 0f32);
        if count > 0 {
            for t in &self.tris[start..start + count] {
                t.iter().for_each(|&p| b.grow(p));
                let n = 0.5 * (t[1] - t[0]).cross(t[2] - t[0]);
                let a = n.length();
                dip += n;
                wc += a * (t[0] + t[1] + t[2]) / 3.0;
                area += a;
            }
        } else {
            for c in [start, start + 1] {
                self.refit(c);
                let n = &self.nodes[c];
                b = Aabb::union(b, n.bounds);
                dip += n.dipole;
                let a = self.cluster_area(c);
                wc += a * n.centre;
                area += a;
            }
        }
        let centre = if area > 0.0 { wc / area } else { b.center() };
        // The radius bounds every vertex of the cluster: the box corners do.
        let radius = (b.max - centre).abs().max((centre - b.min).abs()).length();
        let n = &mut self.nodes[ni];
        (n.bounds, n.dipole, n.centre, n.radius) = (b, dip, centre, radius);
    }

    fn cluster_area(&self, ni: usize) -> f32 {
        let n = &self.nodes[ni];
        if n.count > 0 {
            self.tris[n.start as usize..(n.start + n.count) as usize]
                .iter()
                .map(|t| 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length())
                .sum()
        } else {
            self.cluster_area(n.start as usize) + self.cluster_area(n.start as usize + 1)
        }
    }

    /// The nodes as plain data, root first (see [`FlatNode`]).
    pub fn flat_nodes(&self) -> Vec<FlatNode> {
        let a = |v: Vec3| v.to_array();
        let flat = |n: &Node| FlatNode {
            min: a(n.bounds.min),
            start: n.start,
            max: a(n.bounds.max),
            count: n.count,
            dipole: a(n.dipole),
            radius: n.radius,
            centre: a(n.centre),
        };
        self.nodes.iter().map(flat).collect()
    }

    /// The triangles in BVH order (the order [`FlatNode::start`] and [`Closest::triangle`] index).
    pub fn triangles(&self) -> &[[Vec3; 3]] {
        &self.tris
    }

    /// The mesh's index of each triangle in BVH order.
    pub fn mesh_indices(&self) -> &[u32] {
        &self.orig
    }

    /// Number of triangles.
    pub fn n_triangles(&self) -> usize {
        self.tris.len()
    }

    /// The unit normal of triangle `i` (BVH order).
    pub fn normal(&self, i: u32) -> Vec3 {
        let t = &self.tris[i as usize];
        (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero()
    }

    /// The closest point on the surface to `p`, searching only within
    /// `max_dist` (use `f32::INFINITY` for no bound). None when nothing is that close.
    pub fn closest(&self, p: Vec3, max_dist: f32) -> Option<Closest> {
        let mut best = max_dist * max_dist;
        let mut found: Option<(Vec3, u32)> = None;
        let mut stack = [0u32; STACK];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            if n.bounds.dist2(p) >= best {
                continue;
            }
            if n.count > 0 {
                for i in n.start..n.start + n.count {
                    let q = closest_on_triangle(p, &self.tris[i as usize]);
                    let d = (q - p).length_squared();
                    if d < best {
                        best = d;
                        found = Some((q, i));
                    }
                }
            } else {
                let (l, r) = (n.start, n.start + 1);
                let (dl, dr) = (self.nodes[l as usize].bounds.dist2(p), self.nodes[r as usize].bounds.dist2(p));
                // Push the farther child first so the nearer is searched first.
                let (far, near) = if dl < dr { (r, l) } else { (l, r) };
                stack[sp] = far;
                stack[sp + 1] = near;
                sp += 2;
            }
        }
        found.map(|(point, triangle)| Closest { dist: best.sqrt(), point, triangle })
    }

    /// The first triangle the ray `o + t d` (d of unit length) hits with
    /// `t_min < t < t_max` (Moller-Trumbore, both sides).
    pub fn ray_hit(&self, o: Vec3, d: Vec3, t_min: f32, t_max: f32) -> Option<Hit> {
        let inv = d.recip();
        let mut best: Option<(f32, usize, f32, f32)> = None;
        let mut t_far = t_max;
        let mut stack = [0u32; STACK];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            match n.bounds.ray(o, inv) {
                Some((near, _)) if near < t_far => {}
                _ => continue,
            }
            if n.count > 0 {
                for i in n.start as usize..(n.start + n.count) as usize {
                    if let Some((t, u, v)) = ray_triangle(o, d, &self.tris[i])
                        && t > t_min
                        && t < t_far
                    {
                        t_far = t;
                        best = Some((t, i, u, v));
                    }
                }
            } else {
                let (l, r) = (n.start, n.start + 1);
                let near = |c: u32| self.nodes[c as usize].bounds.ray(o, inv).map_or(f32::INFINITY, |x| x.0);
                let (first, second) = if near(l) <= near(r) { (l, r) } else { (r, l) };
                stack[sp] = second;
                stack[sp + 1] = first;
                sp += 2;
            }
        }
        best.map(|(t, i, u, v)| Hit { t, triangle: self.orig[i], u, v, normal: self.normal(i as u32) })
    }

    /// The generalised winding number of the surface at `p` (1 inside a
    /// closed, outward-oriented surface, 0 outside).
    pub fn winding_number(&self, p: Vec3) -> f32 {
        let mut w = 0f32;
        let mut stack = [0u32; STACK];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            let d = n.centre - p;
            let dl = d.length();
            if n.count == 0 && dl > BETA * n.radius {
                w += d.dot(n.dipole) / (dl * dl * dl);
            } else if n.count > 0 {
                for t in &self.tris[n.start as usize..(n.start + n.count) as usize] {
                    w += solid_angle(p, t);
                }
            } else {
                stack[sp] = n.start;
                stack[sp + 1] = n.start + 1;
                sp += 2;
            }
        }
        w / (4.0 * std::f32::consts::PI)
    }

    /// Signed distance: negative inside (winding number above 1/2).
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.signed_distance_within(p, f32::INFINITY)
    }

    /// Signed distance of a point known to lie within `bound` of the surface
    /// (`bound` is returned, signed, if nothing is that close).
    ///
    /// The sign is the winding number's, with one shortcut: when the closest
    /// point lies strictly inside a triangle and `p` is within a small
    /// distance of it, `p` is on that triangle's front or back side, which
    /// is exactly where the winding number jumps by one across the face; the
    /// side is used directly. Points near edges, vertices, holes or far
    /// away get the full winding number.
    pub fn signed_distance_within(&self, p: Vec3, bound: f32) -> f32 {
        let Some(c) = self.closest(p, bound) else {
            return if self.winding_number(p) > 0.5 { -bound } else { bound };
        };
        let t = &self.tris[c.triangle as usize];
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let edge = t[0].distance(t[1]).min(t[1].distance(t[2])).min(t[2].distance(t[0]));
        if c.dist < SIDE_EDGE_FRACTION * edge && interior_margin(c.point, t) > SIDE_MIN_MARGIN {
            let front = (p - c.point).dot(n) > 0.0;
            return if front { c.dist } else { -c.dist };
        }
        if self.winding_number(p) > 0.5 { -c.dist } else { c.dist }
    }
}

/// Moller-Trumbore: (t, u, v) of the ray's hit with `t`, either side.
fn ray_triangle(o: Vec3, d: Vec3, t: &[Vec3; 3]) -> Option<(f32, f32, f32)> {
    let (e1, e2) = (t[1] - t[0], t[2] - t[0]);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - t[0];
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = d.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some((e2.dot(q) * inv, u, v))
}

/// The smallest barycentric coordinate of `q` (a point in the plane of `t`).
fn interior_margin(q: Vec3, t: &[Vec3; 3]) -> f32 {
    let (e0, e1, v) = (t[1] - t[0], t[2] - t[0], q - t[0]);
    let (d00, d01, d11) = (e0.dot(e0), e0.dot(e1), e1.dot(e1));
    let (d20, d21) = (v.dot(e0), v.dot(e1));
    let den = d00 * d11 - d01 * d01;
    if den <= 0.0 {
        return -1.0;
    }
    let b1 = (d11 * d20 - d01 * d21) / den;
    let b2 = (d00 * d21 - d01 * d20) / den;
    b1.min(b2).min(1.0 - b1 - b2)
}

/// The signed solid angle of triangle `t` seen from `p` (Van Oosterom and
/// Strackee); positive when its counter-clockwise side faces away from `p`.
fn solid_angle(p: Vec3, t: &[Vec3; 3]) -> f32 {
    let (a, b, c) = (t[0] - p, t[1] - p, t[2] - p);
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let num = a.dot(b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * num.atan2(den)
}

/// The closest point to `p` on triangle `t` (Ericson, Real-Time Collision Detection 5.1.5).
pub fn closest_on_triangle(p: Vec3, t: &[Vec3; 3]) -> Vec3 {
    let [a, b, c] = *t;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Aabb, shapes};
    use crate::rng::Pcg32;

    fn random_point(rng: &mut Pcg32, lo: f32, hi: f32) -> Vec3 {
        Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * (hi - lo) + Vec3::splat(lo)
    }

    fn box_sdf(p: Vec3, min: Vec3, max: Vec3) -> f32 {
        let c = (min + max) * 0.5;
        let h = (max - min) * 0.5;
        let q = (p - c).abs() - h;
        q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
    }

    #[test]
    fn closest_point_matches_brute_force() {
        let m = shapes::sphere(Vec3::splat(0.5), 0.3, 16, 32);
        let bvh = Bvh::new(&m);
        let mut rng = Pcg32::new(1, 2);
        for _ in 0..300 {
            let p = random_point(&mut rng, -0.2, 1.2);
            let brute = (0..m.triangles.len())
                .map(|i| (closest_on_triangle(p, &m.triangle(i)) - p).length())
                .fold(f32::INFINITY, f32::min);
            let c = bvh.closest(p, f32::INFINITY).unwrap();
            assert!((c.dist - brute).abs() < 1e-6, "{} vs {brute}", c.dist);
            assert!(((c.point - p).length() - c.dist).abs() < 1e-6);
        }
        // A bound closer than the surface finds nothing.
        assert!(bvh.closest(Vec3::splat(0.5), 0.1).is_none());
    }

    #[test]
    fn rays_hit_the_first_surface_and_report_the_mesh_triangle() {
        let (bmin, bmax) = (Vec3::new(0.2, 0.3, 0.25), Vec3::new(0.8, 0.6, 0.7));
        let m = shapes::cuboid(bmin, bmax);
        let bvh = Bvh::new(&m);
        let mut rng = Pcg32::new(3, 3);
        for _ in 0..500 {
            let o = random_point(&mut rng, -1.0, 2.0);
            let target = random_point(&mut rng, 0.3, 0.6);
            let d = (target - o).normalize();
            let want =
                Aabb { min: bmin, max: bmax }.ray(o, d.recip()).map(|(near, far)| if near > 0.0 { near } else { far });
            let got = bvh.ray_hit(o, d, 0.0, f32::INFINITY);
            match (want, got) {
                (Some(w), Some(h)) => {
                    assert!((w - h.t).abs() < 1e-4, "{w} vs {}", h.t);
                    let [a, b, c] = m.triangle(h.triangle as usize);
                    let p = a + (b - a) * h.u + (c - a) * h.v;
                    assert!((p - (o + d * h.t)).length() < 1e-4);
                }
                (None, None) => {}
                (w, g) => panic!("{w:?} vs {g:?}"),
            }
        }
        assert!(bvh.ray_hit(Vec3::new(0.5, 0.45, -1.0), Vec3::Z, 0.0, 1.0).is_none(), "t_max is honoured");
    }

    #[test]
    fn signed_distance_matches_analytic_sphere_and_box() {
        let c = Vec3::splat(0.5);
        let sphere = shapes::sphere(c, 0.3, 64, 128);
        let (bmin, bmax) = (Vec3::new(0.2, 0.3, 0.25), Vec3::new(0.8, 0.6, 0.7));
        let cuboid = shapes::cuboid(bmin, bmax);
        let (bs, bb) = (Bvh::new(&sphere), Bvh::new(&cuboid));
        let mut rng = Pcg32::new(7, 0);
        for _ in 0..2000 {
            let p = random_point(&mut rng, 0.0, 1.0);
            // The tessellated sphere lies within 0.3 * (1 - cos(pi/64)) of the true one.
            let want = (p - c).length() - 0.3;
            let got = bs.signed_distance(p);
            assert!((got - want).abs() < 5e-4, "sphere at {p}: {got} vs {want}");
            let want = box_sdf(p, bmin, bmax);
            let got = bb.signed_distance(p);
            assert!((got - want).abs() < 1e-5, "box at {p}: {got} vs {want}");
        }
    }

    #[test]
    fn winding_number_is_one_inside_and_the_sign_survives_holes() {
        let c = Vec3::splat(0.5);
        let mut m = shapes::sphere(c, 0.3, 32, 64);
        let bvh = Bvh::new(&m);
        let w = bvh.winding_number(c);
        // The dipole approximation of far clusters is good to a few percent.
        assert!((w - 1.0).abs() < 0.03, "{w}");
        assert!(bvh.winding_number(Vec3::new(0.95, 0.1, 0.5)).abs() < 0.03);
        let mut rng = Pcg32::new(4, 0);
        for _ in 0..200 {
            let p = random_point(&mut rng, 0.0, 1.0);
            let exact: f32 = (0..m.triangles.len()).map(|i| solid_angle(p, &m.triangle(i))).sum::<f32>()
                / (4.0 * std::f32::consts::PI);
            assert!((bvh.winding_number(p) - exact).abs() < 0.03, "{p}: {} vs {exact}", bvh.winding_number(p));
        }
        // Cut a hole: drop the triangles of the bottom cap (about 3% of the
        // surface). Single-ray parity would flip for rays through the hole;
        // the winding number keeps the inside inside.
        m.triangles.retain(|t| t.iter().any(|&v| m.positions[v as usize].y > 0.5 - 0.3 * 0.93));
        let holed = Bvh::new(&m);
        assert!(holed.n_triangles() < bvh.n_triangles());
        let mut rng = Pcg32::new(9, 0);
        let mut checked = 0;
        for _ in 0..2000 {
            let p = random_point(&mut rng, 0.0, 1.0);
            let r = (p - c).length();
            if (r - 0.3).abs() < 0.03 {
                continue; // too close to the surface or the hole to call
            }
            let inside = holed.signed_distance(p) < 0.0;
            assert_eq!(inside, r < 0.3, "{p}: winding number {}", holed.winding_number(p));
            checked += 1;
        }
        assert!(checked > 1500);
    }
}
