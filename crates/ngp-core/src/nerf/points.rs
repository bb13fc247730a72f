//! Point clouds from a NeRF: each rendered training view's pixels whose
//! opacity is high, placed at the ray's expected depth, with the rendered
//! colour; isolated points removed (fewer than [`PointOptions::min_neighbours`]
//! other points within a few voxels); normals from the density's gradient,
//! turned towards the camera that saw the point; written as binary PLY.

use std::collections::HashMap;

use rayon::prelude::*;

use super::camera::{distort, ray};
use glam::Vec3;

use super::export::{NerfPointField, density_normals};
use super::model::{NerfModel, RenderedView, SceneFrame};
use super::scene::{Frame, Intrinsics, Scene};
use crate::error::{NgpError, Result};

/// How points are taken and cleaned.
#[derive(Clone, Debug, PartialEq)]
pub struct PointOptions {
    /// Pixels below this opacity give no point (their depth is a blend of
    /// surface and background).
    pub min_opacity: f32,
    /// The outlier test's voxel side, in pixel footprints (the median
    /// distance between neighbouring pixels' rays at the points' depth).
    pub voxel_pixels: f32,
    /// A point is kept when more than this many points fall in its voxel
    /// and the 26 around it.
    pub min_neighbours: u32,
    /// At most this many points are kept (evenly thinned).
    pub count: usize,
}

impl Default for PointOptions {
    fn default() -> Self {
        Self { min_opacity: 0.95, voxel_pixels: 2.0, min_neighbours: 8, count: 1_000_000 }
    }
}

/// A coloured point cloud with normals, in the unit-cube frame until
/// mapped out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit normals (facing the cameras that saw the points).
    pub normals: Vec<[f32; 3]>,
    /// Colours as rendered (sRGB-encoded, 0..1).
    pub colors: Vec<[f32; 3]>,
    /// Each point's camera centre (for orienting normals).
    pub eyes: Vec<[f32; 3]>,
    /// Each point's pixel footprint: the distance between neighbouring
    /// pixels' rays at its depth.
    pub footprints: Vec<f32>,
}

/// The points of one rendered view: every pixel with opacity at least
/// `min_opacity`, at its ray's expected depth (the view's depth is in the
/// scene's units: `scale` turns it into the unit cube's).
pub fn view_points(
    frame: &Frame,
    k: &Intrinsics,
    view: &RenderedView,
    scale: f32,
    min_opacity: f32,
    out: &mut PointCloud,
) {
    for y in 0..view.height {
        for x in 0..view.width {
            let i = (y * view.width + x) as usize;
            if view.opacity[i] < min_opacity || !view.depth[i].is_finite() {
                continue;
            }
            let t = view.depth[i] * scale;
            if t <= 0.0 {
                continue;
            }
            let r = ray(frame, k, x as f32 + 0.5, y as f32 + 0.5);
            out.positions.push(r.at(t));
            out.colors.push([view.rgb[3 * i], view.rgb[3 * i + 1], view.rgb[3 * i + 2]]);
            out.eyes.push(r.origin);
            out.footprints.push(t / k.fx.max(1e-6));
        }
    }
}

impl PointCloud {
    /// Removes the points outside `model`'s crop box; returns how many.
    pub fn keep_in_crop(&mut self, model: &NerfModel) -> usize {
        let keep: Vec<bool> = self.positions.iter().map(|&p| model.in_crop(p)).collect();
        self.retain(&keep);
        keep.iter().filter(|k| !**k).count()
    }

    /// Keeps the points `keep` says.
    fn retain(&mut self, keep: &[bool]) {
        let pick = |v: &mut Vec<[f32; 3]>| {
            if !v.is_empty() {
                *v = v.iter().zip(keep).filter(|(_, k)| **k).map(|(p, _)| *p).collect();
            }
        };
        pick(&mut self.positions);
        pick(&mut self.normals);
        pick(&mut self.colors);
        pick(&mut self.eyes);
        if !self.footprints.is_empty() {
            self.footprints = self.footprints.iter().zip(keep).filter(|(_, k)| **k).map(|(f, _)| *f).collect();
        }
    }

    /// Removes isolated points (see [`PointOptions::min_neighbours`]) and
    /// points outside `[lo, hi]^3`; how many were removed.
    pub fn remove_outliers(&mut self, lo: f32, hi: f32, o: &PointOptions) -> usize {
        let mut f = self.footprints.clone();
        f.sort_by(f32::total_cmp);
        let median = f.get(f.len() / 2).copied().unwrap_or((hi - lo) / 512.0);
        let cell = (o.voxel_pixels * median).max((hi - lo) / 65536.0);
        let key = |p: &[f32; 3]| p.map(|x| ((x - lo) / cell).floor() as i32);
        let mut counts: HashMap<[i32; 3], u32> = HashMap::new();
        for p in &self.positions {
            *counts.entry(key(p)).or_default() += 1;
        }
        let inside = |p: &[f32; 3]| p.iter().all(|x| (lo..=hi).contains(x));
        let keep: Vec<bool> = self
            .positions
            .par_iter()
            .map(|p| {
                let c = key(p);
                let mut n = 0u32;
                for dz in -1..=1 {
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            n += counts.get(&[c[0] + dx, c[1] + dy, c[2] + dz]).copied().unwrap_or(0);
                        }
                    }
                }
                inside(p) && n > o.min_neighbours
            })
            .collect();
        let removed = keep.iter().filter(|k| !**k).count();
        self.retain(&keep);
        removed
    }

    /// Keeps at most `count` points, evenly spaced in their order.
    pub fn thin(&mut self, count: usize) {
        let n = self.positions.len();
        if n <= count {
            return;
        }
        let mut keep = vec![false; n];
        (0..count).for_each(|i| keep[i * n / count] = true);
        self.retain(&keep);
    }

    /// Normals from the density's gradient ([`density_normals`]), turned
    /// towards each point's camera (towards it where the gradient vanishes).
    pub fn estimate_normals(&mut self, model: &NerfModel, field: &dyn NerfPointField) -> Result<()> {
        let pos: Vec<Vec3> = self.positions.iter().map(|p| Vec3::from(*p)).collect();
        let normals = density_normals(model, field, &pos)?;
        self.normals = normals
            .iter()
            .zip(pos.iter().zip(&self.eyes))
            .map(|(n, (p, eye))| {
                let to_eye = Vec3::from(*eye) - *p;
                let n = if *n == Vec3::ZERO { to_eye.normalize_or(Vec3::Z) } else { *n };
                (if n.dot(to_eye) < 0.0 { -n } else { n }).to_array()
            })
            .collect();
        Ok(())
    }

    /// Binary little-endian PLY: `x y z` (float), `nx ny nz` (float) when
    /// there are normals, `red green blue` (uchar, sRGB).
    pub fn to_ply(&self) -> Vec<u8> {
        let normals = self.normals.len() == self.positions.len() && !self.positions.is_empty();
        let mut h = format!(
            "ply\nformat binary_little_endian 1.0\ncomment ngp {} point cloud\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n",
            env!("CARGO_PKG_VERSION"),
            self.positions.len()
        );
        if normals {
            h += "property float nx\nproperty float ny\nproperty float nz\n";
        }
        h += "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
        let mut out = h.into_bytes();
        for (i, p) in self.positions.iter().enumerate() {
            p.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            if normals {
                self.normals[i].iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            out.extend(self.colors[i].iter().map(|&c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
        }
        out
    }

    /// Writes [`PointCloud::to_ply`] to `path` (a temporary file, then renamed).
    pub fn save_ply(&self, path: &std::path::Path) -> Result<()> {
        let tmp = crate::image_io::temp_path(path);
        std::fs::write(&tmp, self.to_ply()).map_err(|e| NgpError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| NgpError::io(path, e))
    }
}

impl PointCloud {
    /// The cloud in the scene's own coordinates ([`SceneFrame::to_source`]).
    pub fn to_source(&mut self, frame: &SceneFrame) {
        self.positions.iter_mut().for_each(|p| *p = frame.to_source(*p));
        self.normals.iter_mut().for_each(|n| *n = frame.dir_to_source(*n));
        self.eyes.iter_mut().for_each(|e| *e = frame.to_source(*e));
    }
}

/// Pixel position of unit-cube point `p` in a view, if it is in front of
/// the camera and inside the image.
fn project(frame: &Frame, k: &Intrinsics, p: [f32; 3]) -> Option<(u32, u32)> {
    let m = &frame.c2w;
    let d = [p[0] - m[0][3], p[1] - m[1][3], p[2] - m[2][3]];
    // Camera axes: columns of the rotation (OpenGL: looking down -z, y up).
    let c = [0, 1, 2].map(|j| m[0][j] * d[0] + m[1][j] * d[1] + m[2][j] * d[2]);
    if c[2] >= -1e-6 {
        return None;
    }
    let (mut x, mut y) = (c[0] / -c[2], -c[1] / -c[2]);
    if k.has_distortion() {
        (x, y) = distort(k, x, y);
    }
    let (px, py) = (x * k.fx + k.cx, y * k.fy + k.cy);
    let inside = px >= 0.0 && py >= 0.0 && px < k.width as f32 && py < k.height as f32;
    inside.then_some((px as u32, py as u32))
}

/// Of the (point, training view) pairs where a point lands inside a view,
/// the fraction that land on the object's silhouette (alpha at least 0.5
/// within a pixel of the projection); none for a scene without alpha.
/// Points in the unit-cube frame, the scene's images decoded.
pub fn silhouette_fraction(cloud: &PointCloud, scene: &Scene) -> Option<f64> {
    if !scene.has_alpha || scene.images.len() != scene.frames.len() {
        return None;
    }
    let (inside, seen) = cloud
        .positions
        .par_iter()
        .map(|p| {
            let (mut inside, mut seen) = (0u64, 0u64);
            for (f, img) in scene.frames.iter().zip(&scene.images) {
                let Some((x, y)) = project(f, &f.intrinsics, *p) else { continue };
                seen += 1;
                let near = (y.saturating_sub(1)..=(y + 1).min(img.height - 1))
                    .any(|v| (x.saturating_sub(1)..=(x + 1).min(img.width - 1)).any(|u| img.pixel(u, v)[3] >= 0.5));
                inside += near as u64;
            }
            (inside, seen)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    (seen > 0).then(|| inside as f64 / seen as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(points: &[[f32; 3]]) -> PointCloud {
        PointCloud {
            positions: points.to_vec(),
            normals: Vec::new(),
            colors: vec![[0.5; 3]; points.len()],
            eyes: vec![[0.0; 3]; points.len()],
            footprints: vec![1e-3; points.len()],
        }
    }

    #[test]
    fn isolated_points_are_removed_and_clusters_kept() {
        let mut pts: Vec<[f32; 3]> =
            (0..100).map(|i| [0.5 + (i % 10) as f32 * 1e-3, 0.5 + (i / 10) as f32 * 1e-3, 0.5]).collect();
        pts.push([0.1, 0.9, 0.2]);
        pts.push([2.0, 0.5, 0.5]);
        let mut c = cloud(&pts);
        let removed =
            c.remove_outliers(0.0, 1.0, &PointOptions { voxel_pixels: 2.0, min_neighbours: 4, ..Default::default() });
        assert_eq!(removed, 2);
        assert_eq!(c.positions.len(), 100);
        assert_eq!(c.colors.len(), 100);
        c.thin(10);
        assert_eq!(c.positions.len(), 10);
    }

    #[test]
    fn ply_header_and_records() {
        let mut c = cloud(&[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        c.normals = vec![[0.0, 0.0, 1.0]; 2];
        let ply = c.to_ply();
        let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let head = String::from_utf8_lossy(&ply[..end]);
        assert!(
            head.contains("element vertex 2") && head.contains("property float nx") && !head.contains("face"),
            "{head}"
        );
        assert_eq!(ply.len() - end, 2 * (12 + 12 + 3));
        assert_eq!(f32::from_le_bytes(ply[end + 27..end + 31].try_into().unwrap()), 4.0);
        assert_eq!(f32::from_le_bytes(ply[end + 20..end + 24].try_into().unwrap()), 1.0);
        assert_eq!(ply[end + 24], 128);
    }
}
