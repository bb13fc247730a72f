//! The crop box: an axis-aligned box in the scene's own coordinates (the
//! transforms' frame or the COLMAP model's world, as
//! [`SceneFrame::to_source`] gives them) outside which a NeRF is empty.
//! Rays are clipped to it ([`CropMap::clip`], on both backends), so
//! rendering, evaluation, point export and, when a snapshot is trained with
//! one, training see nothing outside; mesh export zeroes the density there.
//!
//! In the unit-cube frame the rays march in, a box of the scene's frame is
//! a rotated box (COLMAP scenes are rotated up): [`CropMap`] is the affine
//! map from the unit-cube frame onto the box's own `[0, 1]^3`, which keeps a
//! ray's parameter `t`.

use serde::{Deserialize, Serialize};

use super::model::SceneFrame;
use crate::error::{NgpError, Result};

/// A crop box in the scene's own coordinates: `min` and `max` corners.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CropBox {
    /// The lower corner (x, y, z).
    pub min: [f32; 3],
    /// The upper corner (x, y, z), above `min` on every axis.
    pub max: [f32; 3],
}

impl CropBox {
    /// A box from its corners; fails unless they are finite and `min < max`
    /// on every axis.
    pub fn new(min: [f32; 3], max: [f32; 3]) -> Result<Self> {
        let b = Self { min, max };
        b.validate()?;
        Ok(b)
    }

    /// Parses `xmin,ymin,zmin,xmax,ymax,zmax` (the CLI's `--crop`).
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |why: String| NgpError::InvalidConfig(format!("--crop {s:?}: {why}"));
        let v: Vec<f32> = s
            .split(',')
            .map(|x| x.trim().parse::<f32>().map_err(|_| bad(format!("{:?} is not a number", x.trim()))))
            .collect::<Result<_>>()?;
        if v.len() != 6 {
            return Err(bad(format!("expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {}", v.len())));
        }
        let b = Self { min: [v[0], v[1], v[2]], max: [v[3], v[4], v[5]] };
        b.problem().map_or(Ok(b), |why| Err(bad(why)))
    }

    /// Parses a front end's crop option: a box as [`parse`](Self::parse)
    /// reads it, or `none` (no crop: a snapshot's box is ignored).
    pub fn parse_option(s: &str) -> Result<Option<Self>> {
        if s.trim().eq_ignore_ascii_case("none") { Ok(None) } else { Self::parse(s).map(Some) }
    }

    /// Fails unless the corners are finite and `min < max` on every axis.
    pub fn validate(&self) -> Result<()> {
        self.problem().map_or(Ok(()), |why| Err(NgpError::InvalidConfig(why)))
    }

    /// What makes the box invalid, if anything.
    fn problem(&self) -> Option<String> {
        if !self.min.iter().chain(&self.max).all(|v| v.is_finite()) {
            return Some(format!("crop box corners must be finite, got {self}"));
        }
        let a = (0..3).find(|&a| self.min[a] >= self.max[a])?;
        let axis = ["x", "y", "z"][a];
        Some(format!("crop box's {axis} min {} must be below its max {}", self.min[a], self.max[a]))
    }

    /// The scene's cube (the unit-cube frame's `aabb_scale` cube) in the
    /// scene's coordinates: the bounding box of its corners (the box a crop
    /// starts from, e.g. the viewer's sliders).
    pub fn of_scene(frame: &SceneFrame) -> Self {
        let (lo, hi) = (0.5 - 0.5 * frame.aabb_scale, 0.5 + 0.5 * frame.aabb_scale);
        let (mut min, mut max) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for c in 0..8 {
            let p = [0, 1, 2].map(|a| if c >> a & 1 == 1 { hi } else { lo });
            let q = frame.to_source(p);
            for a in 0..3 {
                min[a] = min[a].min(q[a]);
                max[a] = max[a].max(q[a]);
            }
        }
        Self { min, max }
    }

    /// The box's eight corners in the scene's coordinates (corner `c` takes
    /// `max` on axis `a` where bit `a` of `c` is set).
    pub fn corners(&self) -> [[f32; 3]; 8] {
        std::array::from_fn(|c| [0, 1, 2].map(|a| if c >> a & 1 == 1 { self.max[a] } else { self.min[a] }))
    }

    /// The map from `frame`'s unit-cube coordinates onto the box's `[0, 1]^3`.
    pub fn to_map(&self, frame: &SceneFrame) -> CropMap {
        // u = D (to_source(p) - min), to_source(p) = R^T (p - offset) / scale.
        let r = &frame.rotation;
        let inv = [0, 1, 2].map(|a| 1.0 / (self.max[a] - self.min[a]));
        let rows = [0, 1, 2].map(|a| {
            let m = [0, 1, 2].map(|j| r[j][a] / frame.scale * inv[a]);
            let b = -(m[0] * frame.offset[0] + m[1] * frame.offset[1] + m[2] * frame.offset[2]) - self.min[a] * inv[a];
            [m[0], m[1], m[2], b]
        });
        CropMap { rows }
    }
}

impl std::fmt::Display for CropBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [a, b, c] = self.min;
        let [d, e, g] = self.max;
        write!(f, "{a},{b},{c},{d},{e},{g}")
    }
}

/// The affine map from the unit-cube frame onto a crop box's `[0, 1]^3`:
/// row `a` is `(m_a, b_a)` with `u_a = m_a . p + b_a`. The identity crop
/// ([`CropMap::NONE`]) maps everything to the box's centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropMap {
    /// The rows of the 3 x 4 matrix.
    pub rows: [[f32; 4]; 3],
}

impl CropMap {
    /// No crop: every point maps to the centre (the device's uniform when
    /// a model has no crop box).
    pub const NONE: CropMap = CropMap { rows: [[0.0, 0.0, 0.0, 0.5]; 3] };

    /// The box coordinates of `p`.
    #[inline]
    fn apply(&self, p: [f32; 3], w: f32) -> [f32; 3] {
        self.rows.map(|m| m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3] * w)
    }

    /// Whether the unit-cube point `p` lies in the box (faces included).
    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        self.apply(p, 1.0).iter().all(|u| (0.0..=1.0).contains(u))
    }

    /// The part of the ray span `(t0, t1)` inside the box, `None` when there
    /// is none (march.wgsl's `crop_span`, operation for operation).
    #[inline]
    pub fn clip(&self, o: [f32; 3], d: [f32; 3], (mut t0, mut t1): (f32, f32)) -> Option<(f32, f32)> {
        let (uo, ud) = (self.apply(o, 1.0), self.apply(d, 0.0));
        for a in 0..3 {
            if ud[a] == 0.0 {
                if !(0.0..=1.0).contains(&uo[a]) {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ud[a];
            let (ta, tb) = ((0.0 - uo[a]) * inv, (1.0 - uo[a]) * inv);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        (t0 <= t1).then_some((t0, t1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotated() -> SceneFrame {
        let (c, s) = (0.6f32, 0.8f32);
        SceneFrame {
            aabb_scale: 4.0,
            scale: 0.25,
            offset: [0.5, 0.4, 0.6],
            rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            ..Default::default()
        }
    }

    #[test]
    fn the_map_takes_the_box_onto_the_unit_cube_in_a_rotated_frame() {
        let f = rotated();
        let b = CropBox::new([-1.0, -0.5, 0.2], [1.5, 2.0, 0.7]).unwrap();
        let m = b.to_map(&f);
        // Unit-cube points whose scene coordinates are known: inverse of to_source.
        let r = f.rotation;
        let to_cube = |q: [f32; 3]| {
            let p = [0, 1, 2].map(|i| r[i][0] * q[0] + r[i][1] * q[1] + r[i][2] * q[2]);
            [0, 1, 2].map(|i| p[i] * f.scale + f.offset[i])
        };
        for (c, q) in b.corners().iter().enumerate() {
            let u = m.apply(to_cube(*q), 1.0);
            for a in 0..3 {
                let want = (c >> a & 1) as f32;
                assert!((u[a] - want).abs() < 1e-5, "corner {c} axis {a}: {u:?}");
            }
        }
        assert!(m.contains(to_cube([0.0, 0.0, 0.5])));
        assert!(!m.contains(to_cube([0.0, 0.0, 0.8])));
        assert!(!m.contains(to_cube([-1.1, 0.0, 0.5])));
    }

    #[test]
    fn clipping_keeps_the_part_of_the_ray_inside_the_box() {
        let f = SceneFrame { scale: 1.0, offset: [0.0; 3], ..Default::default() };
        let m = CropBox::new([0.2, 0.3, 0.4], [0.6, 0.7, 0.8]).unwrap().to_map(&f);
        // Along +x through the box's middle: enters at x = 0.2, leaves at 0.6.
        let (t0, t1) = m.clip([0.0, 0.5, 0.6], [1.0, 0.0, 0.0], (0.0, 10.0)).unwrap();
        assert!((t0 - 0.2).abs() < 1e-6 && (t1 - 0.6).abs() < 1e-6, "{t0} {t1}");
        // The incoming span limits it.
        assert_eq!(m.clip([0.0, 0.5, 0.6], [1.0, 0.0, 0.0], (0.0, 0.3)), Some((t0, 0.3)));
        // Parallel to a face, outside it: no span; a diagonal miss: none.
        assert_eq!(m.clip([0.0, 0.9, 0.6], [1.0, 0.0, 0.0], (0.0, 10.0)), None);
        assert_eq!(m.clip([0.0, 0.0, 0.0], [1.0, -1.0, 0.0], (0.0, 10.0)), None);
        // No crop leaves every span as it was.
        assert_eq!(CropMap::NONE.clip([3.0, -2.0, 1.0], [0.0, 0.6, 0.8], (0.5, 2.0)), Some((0.5, 2.0)));
    }

    #[test]
    fn parsing_rejects_what_is_not_a_box() {
        let b = CropBox::parse("-1, -1, -1, 1, 1, 1").unwrap();
        assert_eq!(CropBox::parse_option("none").unwrap(), None);
        assert_eq!(CropBox::parse_option("-1,-1,-1,1,1,1").unwrap(), Some(b));
        assert_eq!(b.min, [-1.0; 3]);
        assert_eq!(CropBox::parse(&b.to_string()).unwrap(), b);
        for bad in ["1,2,3", "a,0,0,1,1,1", "0,0,0,1,1,nan", "0,0,1,1,1,1", "0,0,0,1,1,1,1"] {
            let e = CropBox::parse(bad).unwrap_err().to_string();
            assert!(e.contains("--crop"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_scene_box_holds_the_cube() {
        let f = rotated();
        let b = CropBox::of_scene(&f);
        let m = b.to_map(&f);
        for p in [[-1.5f32, -1.5, -1.5], [2.5, 2.5, 2.5], [0.5, 0.5, 0.5], [-1.5, 2.5, 0.0]] {
            let u = m.apply(p, 1.0);
            assert!(u.iter().all(|v| (-1e-5..=1.0 + 1e-5).contains(v)), "{p:?} -> {u:?}");
        }
    }
}
