//! Synthetic captures with ground truth: a cluttered tabletop (the given
//! meshes and a few boxes standing on a checkered plane) ray-traced from
//! cameras on a hemisphere, written as a NeRF-synthetic scene with a depth
//! map per frame. Used for the proposal-sampler ablation (depth RMSE), for
//! tests, and wherever a scene with known geometry is needed.
//!
//! World frame: y up, the table top at y = 0 within |x|, |z| < 1.3, so that
//! instant-ngp's default transform (scale 0.33, offset 0.5) puts the whole
//! table inside the unit cube. Shading: Lambert under a sun with hard
//! shadows plus ambient, 2x2 supersampling; the background is transparent.
//! Depth: distance along each pixel-centre ray in world units, 0 where the
//! ray hits nothing.

use std::path::Path;

use glam::Vec3;
use rayon::prelude::*;

use crate::error::{NgpError, Result};
use crate::image_io::{LinearImage, finish_write, linear_to_srgb, temp_path};
use crate::mesh::Mesh;
use crate::mesh::bvh::Bvh;
use crate::rng::Pcg32;

/// Surface colour of a triangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    /// The mesh's vertex colours, interpolated.
    Vertex,
    /// One linear RGB colour.
    Solid([f32; 3]),
    /// A checkerboard in x/z with cells of `cell` world units.
    Checker {
        /// Linear RGB of the cells whose x and z cell indices sum to an even number.
        a: [f32; 3],
        /// Linear RGB of the other cells.
        b: [f32; 3],
        /// Side of a cell, world units.
        cell: f32,
    },
}

/// A brightness in 0.4..1.4 that is constant on each cube of `side` around
/// `p` and random from cube to cube (a hash of the cube's index).
fn speckle(p: Vec3, side: f32) -> f32 {
    let c = (p / side).floor();
    let mut h = (c.x as i32 as u32).wrapping_mul(0x8da6_b343)
        ^ (c.y as i32 as u32).wrapping_mul(0xd816_3841)
        ^ (c.z as i32 as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    0.4 + (h & 0xffff) as f32 / 65535.0
}

/// Geometry and materials of a synthetic scene.
pub struct SynthScene {
    /// All the scene's triangles, in world units (y up).
    pub mesh: Mesh,
    /// Index into `materials` per triangle.
    pub material_of: Vec<u16>,
    /// The materials that `material_of` indexes.
    pub materials: Vec<Material>,
    /// Speckle: every surface's colour scaled by a random brightness per
    /// cube of this side (world units), a texture for feature matching.
    pub speckle: Option<f32>,
    bvh: Bvh,
}

/// What `ngp synth` writes.
#[derive(Clone, Debug)]
pub struct SynthOptions {
    /// Number of views (default 100).
    pub views: u32,
    /// Image width in pixels (default 256; at most 8192).
    pub width: u32,
    /// Image height in pixels (default 256; at most 8192).
    pub height: u32,
    /// Seed of the camera placement (default 1337).
    pub seed: u64,
    /// Boxes added around the objects.
    pub boxes: u32,
    /// Every n-th view goes to the test split.
    pub test_every: u32,
    /// Horizontal field of view in degrees.
    pub fov_x_deg: f32,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self { views: 100, width: 256, height: 256, seed: 1337, boxes: 3, test_every: 8, fov_x_deg: 45.0 }
    }
}

const PALETTE: [[f32; 3]; 6] = [
    [0.80, 0.30, 0.25],
    [0.25, 0.55, 0.80],
    [0.85, 0.70, 0.25],
    [0.35, 0.70, 0.40],
    [0.65, 0.40, 0.75],
    [0.9, 0.9, 0.85],
];
const TABLE: f32 = 1.3;
const SUN: Vec3 = Vec3::new(0.45, 1.0, 0.3);

impl SynthScene {
    /// The tabletop: `objects` (each scaled to a longest side of 0.8 and
    /// standing on the table, spread around its centre) plus `boxes` boxes
    /// of random size and yaw, on a checkered plane.
    pub fn tabletop(objects: &[Mesh], boxes: u32, seed: u64) -> Self {
        let mut rng = Pcg32::new(seed, 0x5e7);
        let mut s = Self {
            mesh: Mesh::default(),
            material_of: Vec::new(),
            materials: Vec::new(),
            speckle: None,
            bvh: Bvh::new(&plane()),
        };
        s.add(&plane(), Material::Checker { a: [0.75, 0.72, 0.66], b: [0.45, 0.42, 0.38], cell: 0.2 });
        // Footprints placed so they do not overlap: (centre x, z, radius).
        let mut placed: Vec<(f32, f32, f32)> = Vec::new();
        let mut place = |r: f32, rng: &mut Pcg32, first: bool| -> (f32, f32) {
            if first {
                placed.push((0.0, 0.0, r));
                return (0.0, 0.0);
            }
            for _ in 0..200 {
                let (x, z) = (rng.uniform(-TABLE + r, TABLE - r), rng.uniform(-TABLE + r, TABLE - r));
                if placed.iter().all(|&(px, pz, pr)| ((x - px).powi(2) + (z - pz).powi(2)).sqrt() > r + pr + 0.05) {
                    placed.push((x, z, r));
                    return (x, z);
                }
            }
            (rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0))
        };
        for (k, obj) in objects.iter().enumerate() {
            let b = obj.bounds();
            let scale = 0.8 / b.diag().max_element().max(1e-30);
            let half = b.diag() * scale * 0.5;
            let r = (half.x * half.x + half.z * half.z).sqrt();
            let (x, z) = place(r, &mut rng, k == 0);
            let c = b.center();
            let moved = Mesh {
                positions: obj
                    .positions
                    .iter()
                    .map(|&p| {
                        let q = (p - c) * scale;
                        Vec3::new(q.x + x, q.y + half.y, q.z + z)
                    })
                    .collect(),
                ..obj.clone()
            };
            let mat = if obj.colors.is_some() { Material::Vertex } else { Material::Solid(PALETTE[k % 5]) };
            s.add(&moved, mat);
        }
        for k in 0..boxes {
            let size = Vec3::new(rng.uniform(0.15, 0.4), rng.uniform(0.1, 0.45), rng.uniform(0.15, 0.4));
            let r = 0.5 * (size.x * size.x + size.z * size.z).sqrt();
            let (x, z) = place(r, &mut rng, objects.is_empty() && k == 0);
            let yaw = rng.uniform(0.0, std::f32::consts::PI);
            let (sn, cs) = yaw.sin_cos();
            let mut cube = crate::mesh::shapes_pub::cuboid(-size * 0.5, size * 0.5);
            for p in &mut cube.positions {
                *p = Vec3::new(cs * p.x + sn * p.z + x, p.y + size.y * 0.5, -sn * p.x + cs * p.z + z);
            }
            s.add(&cube, Material::Solid(PALETTE[(k as usize + objects.len()) % 6]));
        }
        s.bvh = Bvh::new(&s.mesh);
        s
    }

    fn add(&mut self, m: &Mesh, mat: Material) {
        let base = self.mesh.positions.len() as u32;
        self.mesh.positions.extend_from_slice(&m.positions);
        let colors = self.mesh.colors.get_or_insert_with(Vec::new);
        match &m.colors {
            Some(c) => colors.extend_from_slice(c),
            None => colors.extend(std::iter::repeat_n([0.8; 3], m.positions.len())),
        }
        self.mesh.triangles.extend(m.triangles.iter().map(|t| t.map(|i| i + base)));
        self.material_of.extend(std::iter::repeat_n(self.materials.len() as u16, m.triangles.len()));
        self.materials.push(mat);
    }

    fn albedo(&self, tri: u32, p: Vec3, u: f32, v: f32) -> Vec3 {
        let base = self.base_albedo(tri, p, u, v);
        match self.speckle {
            Some(side) => (base * speckle(p, side)).min(Vec3::ONE),
            None => base,
        }
    }

    fn base_albedo(&self, tri: u32, p: Vec3, u: f32, v: f32) -> Vec3 {
        match self.materials[self.material_of[tri as usize] as usize] {
            Material::Solid(c) => Vec3::from(c),
            Material::Checker { a, b, cell } => {
                let k = ((p.x / cell).floor() + (p.z / cell).floor()) as i64;
                Vec3::from(if k.rem_euclid(2) == 0 { a } else { b })
            }
            Material::Vertex => {
                let c = self.mesh.colors.as_ref().expect("vertex colours");
                let t = self.mesh.triangles[tri as usize];
                Vec3::from(c[t[0] as usize]) * (1.0 - u - v)
                    + Vec3::from(c[t[1] as usize]) * u
                    + Vec3::from(c[t[2] as usize]) * v
            }
        }
    }

    /// Linear radiance and hit distance of one ray (None: background).
    fn shade(&self, o: Vec3, d: Vec3) -> Option<(Vec3, f32)> {
        let h = self.bvh.ray_hit(o, d, 1e-4, f32::INFINITY)?;
        let p = o + d * h.t;
        let n = if h.normal.dot(d) > 0.0 { -h.normal } else { h.normal };
        let l = SUN.normalize();
        let lit = n.dot(l).max(0.0);
        let shadow =
            if lit > 0.0 && self.bvh.ray_hit(p + n * 1e-4, l, 1e-4, f32::INFINITY).is_some() { 0.0 } else { 1.0 };
        let a = self.albedo(h.triangle, p, h.u, h.v);
        Some((a * (0.3 + 0.7 * lit * shadow), h.t))
    }

    /// Renders one camera (`c2w`: columns right, up, back, position; OpenGL
    /// convention). Returns straight-alpha sRGB RGBA8 and depth.
    pub fn render(&self, c2w: &[[f32; 4]; 3], fov_x_deg: f32, w: u32, h: u32) -> (Vec<u8>, Vec<f32>) {
        let col = |c: usize| Vec3::new(c2w[0][c], c2w[1][c], c2w[2][c]);
        let (right, up, back, pos) = (col(0), col(1), col(2), col(3));
        let f = 0.5 * w as f32 / (0.5 * fov_x_deg.to_radians()).tan();
        let ray =
            |x: f32, y: f32| (right * ((x - 0.5 * w as f32) / f) - up * ((y - 0.5 * h as f32) / f) - back).normalize();
        let rows: Vec<(Vec<u8>, Vec<f32>)> = (0..h)
            .into_par_iter()
            .map(|y| {
                let mut rgba = Vec::with_capacity(w as usize * 4);
                let mut depth = Vec::with_capacity(w as usize);
                for x in 0..w {
                    let (mut c, mut cover) = (Vec3::ZERO, 0u32);
                    for (sx, sy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                        if let Some((rad, _)) = self.shade(pos, ray(x as f32 + sx, y as f32 + sy)) {
                            c += rad;
                            cover += 1;
                        }
                    }
                    let c = if cover > 0 { c / cover as f32 } else { Vec3::ZERO };
                    rgba.extend(c.to_array().map(|v| (linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0).round() as u8));
                    rgba.push((cover * 255 / 4) as u8);
                    let centre = self.bvh.ray_hit(pos, ray(x as f32 + 0.5, y as f32 + 0.5), 1e-4, f32::INFINITY);
                    depth.push(centre.map_or(0.0, |hh| hh.t));
                }
                (rgba, depth)
            })
            .collect();
        let mut rgba = Vec::with_capacity((w * h * 4) as usize);
        let mut depth = Vec::with_capacity((w * h) as usize);
        for (r, d) in rows {
            rgba.extend(r);
            depth.extend(d);
        }
        (rgba, depth)
    }
}

/// A square plane at y = 0 facing up.
fn plane() -> Mesh {
    let t = TABLE;
    Mesh {
        positions: vec![Vec3::new(-t, 0.0, -t), Vec3::new(t, 0.0, -t), Vec3::new(t, 0.0, t), Vec3::new(-t, 0.0, t)],
        triangles: vec![[0, 2, 1], [0, 3, 2]],
        ..Default::default()
    }
}

/// Camera `i` of `n` on the hemisphere: azimuths evenly spaced (jittered),
/// elevations between 15 and 65 degrees, radius 3.2, looking at the table's
/// centre 0.2 above it.
pub(crate) fn hemisphere_camera(i: u32, n: u32, rng: &mut Pcg32) -> [[f32; 4]; 3] {
    let az = (i as f32 + rng.uniform(-0.3, 0.3)) / n.max(1) as f32 * std::f32::consts::TAU;
    let el = rng.uniform(15f32, 65.0).to_radians();
    let target = Vec3::new(0.0, 0.2, 0.0);
    let pos = target + 3.2 * Vec3::new(el.cos() * az.cos(), el.sin(), el.cos() * az.sin());
    let back = (pos - target).normalize();
    let right = Vec3::Y.cross(back).normalize();
    let up = back.cross(right);
    let mut m = [[0f32; 4]; 3];
    for r in 0..3 {
        m[r] = [right[r], up[r], back[r], pos[r]];
    }
    m
}

/// Renders `opts.views` cameras into `out` as a NeRF-synthetic scene:
/// `train/NNNN.png` + `train/NNNN_depth.exr` (every `test_every`-th view
/// in `test/`), `transforms_train.json`, `transforms_test.json` and
/// `transforms.json` (all views), each frame with its `depth_path`.
pub fn write_scene(scene: &SynthScene, opts: &SynthOptions, out: &Path) -> Result<()> {
    if opts.views == 0 || opts.width == 0 || opts.height == 0 || opts.width > 8192 || opts.height > 8192 {
        return Err(NgpError::Other(format!(
            "views and size must be positive (size at most 8192), got {} views of {}x{}",
            opts.views, opts.width, opts.height
        )));
    }
    for split in ["train", "test"] {
        std::fs::create_dir_all(out.join(split)).map_err(|e| NgpError::io(out.join(split), e))?;
    }
    let mut rng = Pcg32::new(opts.seed, 0xca3);
    let mut frames: [Vec<serde_json::Value>; 2] = [Vec::new(), Vec::new()];
    for i in 0..opts.views {
        let c2w = hemisphere_camera(i, opts.views, &mut rng);
        let test = opts.test_every > 0 && i % opts.test_every == opts.test_every - 1;
        let split = if test { "test" } else { "train" };
        let (rgba, depth) = scene.render(&c2w, opts.fov_x_deg, opts.width, opts.height);
        let png = out.join(split).join(format!("{i:04}.png"));
        let tmp = temp_path(&png);
        let res = image::RgbaImage::from_raw(opts.width, opts.height, rgba)
            .expect("buffer size matches")
            .save_with_format(&tmp, image::ImageFormat::Png)
            .map_err(|e| NgpError::Image { path: png.clone(), reason: e.to_string() });
        finish_write(res, &tmp, &png)?;
        let data = depth.iter().flat_map(|&d| [d, d, d]).collect();
        LinearImage { width: opts.width, height: opts.height, data }
            .save(&out.join(split).join(format!("{i:04}_depth.exr")))?;
        let mut m: Vec<Vec<f32>> = c2w.iter().map(|r| r.to_vec()).collect();
        m.push(vec![0.0, 0.0, 0.0, 1.0]);
        frames[test as usize].push(serde_json::json!({
            "file_path": format!("./{split}/{i:04}"),
            "depth_path": format!("./{split}/{i:04}_depth.exr"),
            "transform_matrix": m,
        }));
    }
    let doc = |f: &[serde_json::Value]| {
        serde_json::json!({
            "camera_angle_x": opts.fov_x_deg.to_radians(),
            "aabb_scale": 1,
            "scale": 0.33,
            "offset": [0.5, 0.5, 0.5],
            "frames": f,
        })
    };
    let all: Vec<serde_json::Value> = frames.iter().flatten().cloned().collect();
    for (name, f) in [
        ("transforms_train.json", &frames[0][..]),
        ("transforms_test.json", &frames[1][..]),
        ("transforms.json", &all[..]),
    ] {
        let mut d = doc(f);
        if name == "transforms.json" {
            // instant-ngp's format wants the intrinsics in pixels and the file paths with extension.
            let fl = 0.5 * opts.width as f32 / (0.5 * opts.fov_x_deg.to_radians()).tan();
            d["fl_x"] = fl.into();
            d["fl_y"] = fl.into();
            d["w"] = opts.width.into();
            d["h"] = opts.height.into();
            for fr in d["frames"].as_array_mut().expect("frames") {
                let p = format!("{}.png", fr["file_path"].as_str().unwrap_or_default());
                fr["file_path"] = p.into();
            }
        }
        let path = out.join(name);
        let tmp = temp_path(&path);
        let res =
            std::fs::write(&tmp, serde_json::to_vec_pretty(&d).expect("JSON")).map_err(|e| NgpError::io(&path, e));
        finish_write(res, &tmp, &path)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_scene_loads_with_depth_that_matches_its_geometry() {
        let knot = crate::mesh::shapes_pub::cuboid(Vec3::ZERO, Vec3::new(1.0, 0.5, 0.7));
        let scene = SynthScene::tabletop(&[knot], 2, 4);
        assert_eq!(scene.materials.len(), 1 + 1 + 2);
        let dir = tempfile::tempdir().unwrap();
        let opts = SynthOptions { views: 9, width: 40, height: 30, test_every: 3, ..Default::default() };
        write_scene(&scene, &opts, dir.path()).unwrap();
        let train = crate::nerf::scene::Scene::load(dir.path(), "train").unwrap();
        let test = crate::nerf::scene::Scene::load(dir.path(), "test").unwrap();
        assert_eq!((train.frames.len(), test.frames.len()), (6, 3));
        assert!(train.has_alpha, "the background is transparent");
        let all = crate::nerf::scene::Scene::load_file(
            &dir.path().join("transforms.json"),
            crate::nerf::scene::SceneFormat::InstantNgp,
        )
        .unwrap();
        assert_eq!(all.frames.len(), 9);
        // Depth: the centre pixel's depth is the distance to the geometry
        // along its ray; the camera looks at the table, so it is a hit.
        let d = test.load_depth(0).unwrap().unwrap();
        let (w, h) = (40, 30);
        let centre = d[(h / 2) * w + w / 2];
        assert!(centre > 1.0 && centre < 4.5, "{centre}");
        // Pixels with depth are the opaque ones.
        let img = &test.images[0];
        for (i, &z) in d.iter().enumerate() {
            let a = img.data[i * 4 + 3];
            if z == 0.0 {
                assert!(a < 255, "pixel {i} has no depth but is opaque");
            }
        }
        // The frames map into the unit cube with instant-ngp's transform:
        // the table's centre (world (0, 0.2, 0)) is at (0.5, 0.566, 0.5).
        let p = train.frames[0].c2w;
        let pos = Vec3::new(p[0][3], p[1][3], p[2][3]);
        assert!((pos - Vec3::new(0.5, 0.566, 0.5)).length() > 0.9 && (pos - Vec3::new(0.5, 0.566, 0.5)).length() < 1.1);
    }
}
