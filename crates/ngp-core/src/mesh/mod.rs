//! Triangle meshes: loading (OBJ, glTF / GLB), normalisation into the unit
//! cube as instant-ngp does it, area-weighted surface sampling, and writing
//! (glTF / GLB, PLY, OBJ). [`bvh`] holds the distance and winding-number
//! queries, [`mcubes`] the marching-cubes extraction.

pub mod bvh;
pub mod mcubes;
mod read;
mod write;

use glam::Vec3;

use crate::rng::Pcg32;

/// An indexed triangle mesh with optional per-vertex normals and colours.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Triangles as indices into `positions`, counter-clockwise seen from
    /// outside.
    pub triangles: Vec<[u32; 3]>,
    /// Unit normals, one per vertex, if known (an extracted mesh has them; the
    /// readers leave them out). Written when present.
    pub normals: Option<Vec<Vec3>>,
    /// Linear RGB in [0, 1].
    pub colors: Option<Vec<[f32; 3]>>,
}

/// The similarity transform that maps a mesh into the unit cube:
/// `unit = (p - center) / scale + 0.5`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UnitTransform {
    /// Centre of the grown bounding box, in the mesh's coordinates.
    pub center: [f32; 3],
    /// Longest side of the grown bounding box, in the mesh's units.
    pub scale: f32,
}

impl UnitTransform {
    /// Maps a point of the mesh's space into the unit cube.
    pub fn to_unit(&self, p: Vec3) -> Vec3 {
        (p - Vec3::from(self.center)) / self.scale + Vec3::splat(0.5)
    }

    /// Maps a point of the unit cube back into the mesh's space.
    pub fn from_unit(&self, u: Vec3) -> Vec3 {
        (u - Vec3::splat(0.5)) * self.scale + Vec3::from(self.center)
    }
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// The smallest corner.
    pub min: Vec3,
    /// The largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (min at +inf, max at -inf): the start for [`grow`](Self::grow).
    pub const EMPTY: Aabb = Aabb { min: Vec3::INFINITY, max: Vec3::NEG_INFINITY };

    /// Grows the box to contain `p`.
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// The smallest box containing `a` and `b`.
    pub fn union(a: Aabb, b: Aabb) -> Aabb {
        Aabb { min: a.min.min(b.min), max: a.max.max(b.max) }
    }

    /// The diagonal, `max - min`.
    pub fn diag(&self) -> Vec3 {
        self.max - self.min
    }

    /// The centre.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Grows the box by `d` on every side.
    pub fn inflate(&self, d: f32) -> Aabb {
        Aabb { min: self.min - Vec3::splat(d), max: self.max + Vec3::splat(d) }
    }

    /// The intersection with `o` (empty, with min > max somewhere, if they do
    /// not overlap).
    pub fn intersect(&self, o: &Aabb) -> Aabb {
        Aabb { min: self.min.max(o.min), max: self.max.min(o.max) }
    }

    /// Whether `p` lies in the box, faces included.
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Squared distance from `p` to the box (0 inside).
    pub fn dist2(&self, p: Vec3) -> f32 {
        let d = (self.min - p).max(p - self.max).max(Vec3::ZERO);
        d.length_squared()
    }

    /// The entry and exit distances of a ray (`inv_d` = 1 / direction), or
    /// None when it misses.
    pub fn ray(&self, o: Vec3, inv_d: Vec3) -> Option<(f32, f32)> {
        let t0 = (self.min - o) * inv_d;
        let t1 = (self.max - o) * inv_d;
        let near = t0.min(t1).max_element();
        let far = t0.max(t1).min_element();
        (far >= near.max(0.0)).then_some((near, far))
    }
}

/// The unit cube.
pub const UNIT_CUBE: Aabb = Aabb { min: Vec3::ZERO, max: Vec3::ONE };

/// Relative growth of the bounding box before normalising (instant-ngp's).
const INFLATION: f32 = 0.005;

impl Mesh {
    /// The bounding box of the vertices ([`Aabb::EMPTY`] for no vertices).
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for &p in &self.positions {
            b.grow(p);
        }
        b
    }

    /// instant-ngp's normalisation: the bounding box, grown by 0.5% of its
    /// diagonal, is centred at 0.5 with its longest side scaled to 1.
    pub fn unit_transform(&self) -> UnitTransform {
        let b = self.bounds();
        let b = b.inflate(b.diag().length() * INFLATION);
        UnitTransform { center: b.center().into(), scale: b.diag().max_element().max(1e-30) }
    }

    /// A copy mapped by `t` into the unit cube.
    pub fn transformed(&self, t: &UnitTransform) -> Mesh {
        Mesh { positions: self.positions.iter().map(|&p| t.to_unit(p)).collect(), ..self.clone() }
    }

    /// The region training samples and the IoU estimate cover: the bounds,
    /// grown by 0.5% of their diagonal, within the unit cube.
    pub fn sample_region(&self) -> Aabb {
        let b = self.bounds();
        b.inflate(b.diag().length() * INFLATION).intersect(&UNIT_CUBE)
    }

    /// The three corners of triangle `i`.
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[i];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// Area-weighted normals per vertex.
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for (i, t) in self.triangles.iter().enumerate() {
            let [a, b, c] = self.triangle(i);
            let f = (b - a).cross(c - a);
            for &v in t {
                n[v as usize] += f;
            }
        }
        n.iter().map(|v| v.normalize_or_zero()).collect()
    }

    /// Total area of the triangles, in the mesh's units squared.
    pub fn surface_area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.triangle(i);
                0.5 * (b - a).cross(c - a).length() as f64
            })
            .sum()
    }
}

/// Uniform sampling of a mesh's surface by area.
#[derive(Clone, Debug)]
pub struct SurfaceSampler {
    tris: Vec<[Vec3; 3]>,
    normals: Vec<Vec3>,
    cdf: Vec<f32>,
}

impl SurfaceSampler {
    /// A sampler of `mesh`'s triangles, each chosen with probability
    /// proportional to its area.
    pub fn new(mesh: &Mesh) -> Self {
        let tris: Vec<[Vec3; 3]> = (0..mesh.triangles.len()).map(|i| mesh.triangle(i)).collect();
        let mut acc = 0f64;
        let mut cdf = Vec::with_capacity(tris.len());
        let mut normals = Vec::with_capacity(tris.len());
        for t in &tris {
            let f = (t[1] - t[0]).cross(t[2] - t[0]);
            acc += 0.5 * f.length() as f64;
            cdf.push(acc as f32);
            normals.push(f.normalize_or_zero());
        }
        let total = acc.max(1e-30) as f32;
        for c in &mut cdf {
            *c /= total;
        }
        Self { tris, normals, cdf }
    }

    /// The cumulative area of the mesh's triangles, in the mesh's order,
    /// normalised to end at 1: triangle `i` is drawn for `u` in
    /// `(cdf[i - 1], cdf[i]]`.
    pub fn cdf(&self) -> &[f32] {
        &self.cdf
    }

    /// A uniformly distributed point on the surface, and its face normal.
    pub fn sample(&self, rng: &mut Pcg32) -> (Vec3, Vec3) {
        let u = rng.next_f32();
        let i = self.cdf.partition_point(|&c| c < u).min(self.tris.len() - 1);
        let (mut a, mut b) = (rng.next_f32(), rng.next_f32());
        if a + b > 1.0 {
            (a, b) = (1.0 - a, 1.0 - b);
        }
        let t = &self.tris[i];
        (t[0] + (t[1] - t[0]) * a + (t[2] - t[0]) * b, self.normals[i])
    }
}

/// Procedural meshes used by [`crate::synth`].
pub(crate) mod shapes_pub {
    pub use super::shapes::cuboid;
}

pub(crate) mod shapes {
    //! Analytic test meshes.
    use super::Mesh;
    use glam::Vec3;

    /// A UV sphere with outward-facing triangles.
    #[cfg(test)]
    pub fn sphere(center: Vec3, r: f32, n_lat: u32, n_lon: u32) -> Mesh {
        let mut positions = vec![center + Vec3::Y * r];
        for i in 1..n_lat {
            let th = std::f32::consts::PI * i as f32 / n_lat as f32;
            for j in 0..n_lon {
                let ph = std::f32::consts::TAU * j as f32 / n_lon as f32;
                positions.push(center + r * Vec3::new(th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()));
            }
        }
        positions.push(center - Vec3::Y * r);
        let bottom = positions.len() as u32 - 1;
        let ring = |i: u32, j: u32| 1 + (i - 1) * n_lon + j % n_lon;
        let mut triangles = Vec::new();
        for j in 0..n_lon {
            triangles.push([0, ring(1, j + 1), ring(1, j)]);
            triangles.push([bottom, ring(n_lat - 1, j), ring(n_lat - 1, j + 1)]);
        }
        for i in 1..n_lat - 1 {
            for j in 0..n_lon {
                let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
                triangles.push([a, b, d]);
                triangles.push([a, d, c]);
            }
        }
        Mesh { positions, triangles, ..Default::default() }
    }

    /// An axis-aligned box with outward-facing triangles.
    pub fn cuboid(min: Vec3, max: Vec3) -> Mesh {
        let p = |i: u32| {
            Vec3::new(
                if i & 1 != 0 { max.x } else { min.x },
                if i & 2 != 0 { max.y } else { min.y },
                if i & 4 != 0 { max.z } else { min.z },
            )
        };
        let positions = (0..8).map(p).collect();
        // Quads as corner lists, counter-clockwise seen from outside.
        let quads = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
        let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        Mesh { positions, triangles, ..Default::default() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn test_shapes_face_outwards_and_normalise_into_the_unit_cube() {
        for m in [shapes::sphere(Vec3::new(3.0, -1.0, 2.0), 2.0, 24, 48), shapes::cuboid(Vec3::ZERO, Vec3::ONE * 3.0)] {
            let c = m.bounds().center();
            for i in 0..m.triangles.len() {
                let [a, b, cc] = m.triangle(i);
                let n = (b - a).cross(cc - a);
                assert!(n.dot((a + b + cc) / 3.0 - c) > 0.0, "triangle {i} faces inwards");
            }
            let t = m.unit_transform();
            let u = m.transformed(&t).bounds();
            assert!(u.min.min_element() > 0.0 && u.max.max_element() < 1.0);
            assert!((u.diag().max_element() - 1.0 / (1.0 + 3f32.sqrt() * INFLATION * 2.0)).abs() < 0.02);
            let p = Vec3::new(0.3, 1.7, -2.0);
            assert!((t.from_unit(t.to_unit(p)) - p).length() < 1e-5);
        }
    }

    #[test]
    fn surface_samples_lie_on_the_surface_uniformly() {
        let m = shapes::cuboid(Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0));
        let s = SurfaceSampler::new(&m);
        let mut rng = Pcg32::new(3, 0);
        let mut on_big_face = 0;
        let n = 20000;
        for _ in 0..n {
            let (p, nrm) = s.sample(&mut rng);
            let on_face = [p.x, p.y, p.z, 1.0 - p.x, 2.0 - p.y, 3.0 - p.z].iter().any(|v| v.abs() < 1e-5);
            assert!(on_face, "{p} is not on the box");
            assert!((nrm.length() - 1.0).abs() < 1e-5);
            on_big_face += (p.x.abs() < 1e-5) as u32; // the x = 0 face has area 6 of 22
        }
        let frac = on_big_face as f64 / n as f64;
        assert!((frac - 6.0 / 22.0).abs() < 0.015, "{frac}");
    }
}
