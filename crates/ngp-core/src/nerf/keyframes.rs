//! Camera paths made from keyframes: positions and fields of view on a
//! Catmull-Rom spline through the keyframes, rotations by slerp between
//! them, optionally at constant speed (re-timed by arc length), written as
//! nerfstudio's camera-path JSON (what [`super::camera_path`] reads and
//! `ngp render --camera-path` renders), with the keyframes kept in it
//! (`ngp_keyframes`) so that the path can be loaded and edited again.

use glam::{Mat3, Quat, Vec3};
use serde_json::{Value, json};

use super::model::SceneFrame;

/// The most keyframes a loaded path without `ngp_keyframes` is thinned to.
pub const MAX_LOADED_KEYFRAMES: usize = 32;
/// Spline samples per segment for the arc length (constant speed).
const ARC_SAMPLES: usize = 64;

/// One keyframe: a camera-to-world pose (OpenGL axes, unit-cube frame) and
/// a vertical field of view.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keyframe {
    /// Camera-to-world, rows of `[R | t]`.
    pub c2w: [[f32; 4]; 3],
    /// Vertical field of view, degrees.
    pub fov_y_deg: f32,
}

impl Keyframe {
    fn position(&self) -> Vec3 {
        Vec3::new(self.c2w[0][3], self.c2w[1][3], self.c2w[2][3])
    }

    fn rotation(&self) -> Quat {
        let c = |j: usize| Vec3::new(self.c2w[0][j], self.c2w[1][j], self.c2w[2][j]);
        Quat::from_mat3(&Mat3::from_cols(c(0), c(1), c(2))).normalize()
    }

    fn from_parts(p: Vec3, q: Quat, fov_y_deg: f32) -> Self {
        let m = Mat3::from_quat(q.normalize());
        let c2w = [0, 1, 2].map(|r| [m.col(0)[r], m.col(1)[r], m.col(2)[r], p[r]]);
        Self { c2w, fov_y_deg }
    }
}

/// How a path is timed and rendered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathTiming {
    /// Length of the path, seconds.
    pub seconds: f32,
    /// Frames per second.
    pub fps: f32,
    /// Move at constant speed (else equal time between keyframes).
    pub constant_speed: bool,
}

impl PathTiming {
    /// Frames of the path (at least 1).
    pub fn frames(&self) -> usize {
        ((self.seconds * self.fps).round() as usize).max(1)
    }
}

/// Uniform Catmull-Rom through `p1` and `p2` (neighbours `p0`, `p3`) at `t` in 0..1.
fn catmull_rom<T>(p0: T, p1: T, p2: T, p3: T, t: f32) -> T
where
    T: std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T> + std::ops::Sub<Output = T> + Copy,
{
    let (t2, t3) = (t * t, t * t * t);
    (p1 * 2.0 + (p2 - p0) * t + (p0 * 2.0 - p1 * 5.0 + p2 * 4.0 - p3) * t2 + (p1 * 3.0 - p0 - p2 * 3.0 + p3) * t3) * 0.5
}

/// The path's pose at spline parameter `u` in `0..=keys.len() - 1`.
pub fn at(keys: &[Keyframe], u: f32) -> Keyframe {
    let n = keys.len();
    if n == 1 {
        return keys[0];
    }
    let u = u.clamp(0.0, (n - 1) as f32);
    let i = (u.floor() as usize).min(n - 2);
    let t = u - i as f32;
    let k = |j: isize| keys[j.clamp(0, n as isize - 1) as usize];
    let (k0, k1, k2, k3) = (k(i as isize - 1), k(i as isize), k(i as isize + 1), k(i as isize + 2));
    let p = catmull_rom(k0.position(), k1.position(), k2.position(), k3.position(), t);
    let fov = catmull_rom(k0.fov_y_deg, k1.fov_y_deg, k2.fov_y_deg, k3.fov_y_deg, t).clamp(1.0, 179.0);
    Keyframe::from_parts(p, k1.rotation().slerp(k2.rotation(), t), fov)
}

/// `frames` poses along the path through `keys` (at least one keyframe):
/// equal spline time between keyframes, or equal distance with
/// `constant_speed` (where the path moves at all).
pub fn interpolate(keys: &[Keyframe], frames: usize, constant_speed: bool) -> Vec<Keyframe> {
    assert!(!keys.is_empty(), "a path needs a keyframe");
    let last = (keys.len() - 1) as f32;
    let frames = frames.max(1);
    let along = |i: usize| if frames == 1 { 0.0 } else { last * i as f32 / (frames - 1) as f32 };
    if !constant_speed || keys.len() == 1 {
        return (0..frames).map(|i| at(keys, along(i))).collect();
    }
    // Arc length at dense spline parameters, then each frame at an equal share of it.
    let m = ARC_SAMPLES * (keys.len() - 1);
    let us: Vec<f32> = (0..=m).map(|j| last * j as f32 / m as f32).collect();
    let pos: Vec<Vec3> = us.iter().map(|&u| at(keys, u).position()).collect();
    let mut len = vec![0f32; us.len()];
    for j in 1..us.len() {
        len[j] = len[j - 1] + (pos[j] - pos[j - 1]).length();
    }
    let total = len[m];
    if total <= 1e-9 {
        return (0..frames).map(|i| at(keys, along(i))).collect();
    }
    (0..frames)
        .map(|i| {
            let s = if frames == 1 { 0.0 } else { total * i as f32 / (frames - 1) as f32 };
            let j = len.partition_point(|&l| l < s).clamp(1, m);
            let f = ((s - len[j - 1]) / (len[j] - len[j - 1]).max(1e-12)).clamp(0.0, 1.0);
            at(keys, us[j - 1] + f * (us[j] - us[j - 1]))
        })
        .collect()
}

/// Row-major 4x4 of a unit-cube pose, in the camera-path file's frame (the
/// scene's before `scale` and `offset`).
fn to_file(k: &Keyframe, frame: &SceneFrame) -> Vec<f32> {
    let mut m = Vec::with_capacity(16);
    for r in 0..3 {
        m.extend_from_slice(&k.c2w[r][..3]);
        m.push((k.c2w[r][3] - frame.offset[r]) / frame.scale);
    }
    m.extend_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    m
}

fn camera_json(k: &Keyframe, frame: &SceneFrame, aspect: f32) -> Value {
    json!({ "camera_to_world": to_file(k, frame), "fov": k.fov_y_deg, "aspect": aspect })
}

/// nerfstudio's camera-path JSON of the path through `keys` rendered at
/// `width` x `height`, with the keyframes and the timing kept for editing.
pub fn to_json(keys: &[Keyframe], t: &PathTiming, width: u32, height: u32, frame: &SceneFrame) -> Value {
    let aspect = width as f32 / height.max(1) as f32;
    let path: Vec<Value> =
        interpolate(keys, t.frames(), t.constant_speed).iter().map(|k| camera_json(k, frame, aspect)).collect();
    json!({
        "camera_type": "perspective",
        "render_width": width,
        "render_height": height,
        "fps": t.fps,
        "seconds": t.seconds,
        "camera_path": path,
        "ngp_keyframes": keys.iter().map(|k| camera_json(k, frame, aspect)).collect::<Vec<_>>(),
        "ngp_constant_speed": t.constant_speed,
    })
}

/// The keyframes and timing of a camera-path file: its `ngp_keyframes`
/// when ngp wrote it, else its path's cameras thinned evenly to at most
/// [`MAX_LOADED_KEYFRAMES`]. Poses are mapped into the unit cube by `frame`.
pub fn from_json(text: &str, file: &std::path::Path, frame: &SceneFrame) -> crate::Result<(Vec<Keyframe>, PathTiming)> {
    let path = super::camera_path::parse(text, file, frame)?;
    let v: Value =
        serde_json::from_str(text).map_err(|e| crate::NgpError::Config { path: file.into(), reason: e.to_string() })?;
    let timing = PathTiming {
        seconds: path.seconds.unwrap_or(path.views.len() as f32 / path.fps),
        fps: path.fps,
        constant_speed: v.get("ngp_constant_speed").and_then(Value::as_bool).unwrap_or(false),
    };
    let fov = |k: &super::scene::Intrinsics| 2.0 * (0.5 * k.height as f32 / k.fy).atan().to_degrees();
    if let Some(list) = v.get("ngp_keyframes").and_then(Value::as_array).filter(|l| !l.is_empty()) {
        // The same schema as the path's cameras: parse it as a path.
        let mut as_path = v.clone();
        as_path["camera_path"] = Value::Array(list.clone());
        let keys = super::camera_path::parse(&as_path.to_string(), file, frame)?;
        let keys = keys.views.iter().map(|(f, k)| Keyframe { c2w: f.c2w, fov_y_deg: fov(k) }).collect();
        return Ok((keys, timing));
    }
    let n = path.views.len();
    let m = n.min(MAX_LOADED_KEYFRAMES);
    let pick = |i: usize| if m == 1 { 0 } else { i * (n - 1) / (m - 1) };
    let keys = (0..m).map(|i| &path.views[pick(i)]).map(|(f, k)| Keyframe { c2w: f.c2w, fov_y_deg: fov(k) }).collect();
    Ok((keys, timing))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(x: f32, yaw_deg: f32, fov: f32) -> Keyframe {
        Keyframe::from_parts(Vec3::new(x, 0.5, 0.5), Quat::from_rotation_z(yaw_deg.to_radians()), fov)
    }

    #[test]
    fn the_path_passes_through_its_keyframes() {
        let keys = [key(0.0, 0.0, 40.0), key(1.0, 30.0, 50.0), key(3.0, 60.0, 60.0)];
        let p = interpolate(&keys, 5, false);
        for (got, want) in [(&p[0], &keys[0]), (&p[2], &keys[1]), (&p[4], &keys[2])] {
            for r in 0..3 {
                for c in 0..4 {
                    assert!((got.c2w[r][c] - want.c2w[r][c]).abs() < 1e-5, "{got:?} vs {want:?}");
                }
            }
            assert!((got.fov_y_deg - want.fov_y_deg).abs() < 1e-4);
        }
        assert_eq!(interpolate(&keys[..1], 3, true), vec![keys[0]; 3]);
    }

    #[test]
    fn constant_speed_spaces_frames_evenly() {
        // Keyframes 1 and 2 units apart: equal time gives unequal steps.
        let keys = [key(0.0, 0.0, 40.0), key(1.0, 0.0, 40.0), key(3.0, 0.0, 40.0)];
        let steps = |p: &[Keyframe]| -> Vec<f32> {
            p.windows(2).map(|w| (w[1].position() - w[0].position()).length()).collect()
        };
        let even = steps(&interpolate(&keys, 13, true));
        let (lo, hi) = even.iter().fold((f32::MAX, 0f32), |(a, b), &s| (a.min(s), b.max(s)));
        assert!(hi / lo < 1.05, "{even:?}");
        let timed = steps(&interpolate(&keys, 13, false));
        let (lo, hi) = timed.iter().fold((f32::MAX, 0f32), |(a, b), &s| (a.min(s), b.max(s)));
        assert!(hi / lo > 1.5, "{timed:?}");
    }

    #[test]
    fn written_paths_read_back_with_their_keyframes() {
        let frame = SceneFrame { scale: 0.25, offset: [0.5, 0.4, 0.3], ..Default::default() };
        let keys = vec![key(0.2, 0.0, 40.0), key(0.6, 45.0, 55.0), key(0.9, 90.0, 35.0)];
        let t = PathTiming { seconds: 2.0, fps: 12.0, constant_speed: true };
        let text = to_json(&keys, &t, 320, 240, &frame).to_string();
        let file = std::path::Path::new("path.json");
        let path = super::super::camera_path::parse(&text, file, &frame).unwrap();
        assert_eq!(path.views.len(), 24);
        assert_eq!((path.views[0].1.width, path.views[0].1.height), (320, 240));
        let (back, t2) = from_json(&text, file, &frame).unwrap();
        assert_eq!(t2, t);
        assert_eq!(back.len(), 3);
        for (a, b) in back.iter().zip(&keys) {
            assert!((a.fov_y_deg - b.fov_y_deg).abs() < 1e-3);
            assert!((0..3).all(|r| (0..4).all(|c| (a.c2w[r][c] - b.c2w[r][c]).abs() < 1e-5)), "{a:?} vs {b:?}");
        }
        // A path without ngp's keyframes: its cameras, thinned.
        let mut v: Value = serde_json::from_str(&text).unwrap();
        v.as_object_mut().unwrap().remove("ngp_keyframes");
        let (thin, _) = from_json(&v.to_string(), file, &frame).unwrap();
        assert_eq!(thin.len(), 24.min(MAX_LOADED_KEYFRAMES));
    }
}
