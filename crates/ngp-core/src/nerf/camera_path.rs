//! nerfstudio's camera-path JSON (what its viewer's "render" panel saves):
//! top-level `render_width`, `render_height`, `fps`, `seconds`,
//! `camera_type` (only `perspective`), and the interpolated `camera_path`
//! list, each `{camera_to_world: 16 numbers (row-major 4x4), fov: vertical
//! degrees, aspect}`. Poses are camera-to-world, OpenGL axes, in the
//! trained scene's frame before its `scale` and `offset` (a transforms
//! file's own frame; a COLMAP scene's up-aligned frame, see
//! [`Scene::rotation`](super::scene::Scene::rotation)).

use std::path::Path;

use serde_json::Value;

use super::model::SceneFrame;
use super::scene::{Frame, Intrinsics};
use crate::error::{NgpError, Result};

/// Frames per second when the file gives none (nerfstudio's default).
pub const DEFAULT_FPS: f32 = 24.0;
/// The largest render side a camera path may ask for, in pixels.
pub const MAX_SIDE: u64 = 16384;

/// A loaded camera path: its views, in order, and its timing.
#[derive(Clone, Debug)]
pub struct CameraPath {
    /// One view per entry of `camera_path` (poses in the unit-cube frame).
    pub views: Vec<(Frame, Intrinsics)>,
    /// Frames per second of the video.
    pub fps: f32,
    /// The path's length in seconds, as the file says (if it does).
    pub seconds: Option<f32>,
}

/// Whether a parsed JSON file is a nerfstudio camera path (it has `camera_path`).
pub fn is_camera_path(v: &Value) -> bool {
    v.get("camera_path").is_some()
}

fn positive(v: &Value, key: &str) -> std::result::Result<Option<f64>, String> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(x) => x
            .as_f64()
            .filter(|x| x.is_finite() && *x > 0.0)
            .map(Some)
            .ok_or_else(|| format!("`{key}` must be a positive number, got {x}")),
    }
}

fn side(v: &Value, key: &str) -> std::result::Result<u32, String> {
    match v.get(key).and_then(Value::as_u64) {
        Some(s) if (1..=MAX_SIDE).contains(&s) => Ok(s as u32),
        _ => Err(format!(
            "`{key}` must be a whole number of pixels in 1..={MAX_SIDE}, got {}",
            v.get(key).unwrap_or(&Value::Null)
        )),
    }
}

/// One camera: its pose (unit-cube frame) and intrinsics at `w x h`.
fn camera(c: &Value, w: u32, h: u32, frame: &SceneFrame) -> std::result::Result<([[f32; 4]; 3], Intrinsics), String> {
    let m = c
        .get("camera_to_world")
        .and_then(Value::as_array)
        .filter(|m| m.len() == 16)
        .ok_or("`camera_to_world` must be 16 numbers (a row-major 4x4)")?;
    let m: Vec<f32> = m
        .iter()
        .map(|x| x.as_f64().map(|x| x as f32).filter(|x| x.is_finite()))
        .collect::<Option<_>>()
        .ok_or("`camera_to_world` holds a non-number")?;
    let mut c2w = [0, 1, 2].map(|r| [m[4 * r], m[4 * r + 1], m[4 * r + 2], m[4 * r + 3]]);
    let last = Value::from(m[12..16].iter().map(|&x| x as f64).collect::<Vec<_>>());
    super::scene::check_rigid(&c2w, Some(&last)).map_err(|e| format!("`camera_to_world` {e}"))?;
    for r in 0..3 {
        c2w[r][3] = c2w[r][3] * frame.scale + frame.offset[r];
    }
    let fov = positive(c, "fov")?.ok_or("no `fov` (vertical, degrees)")?;
    if fov >= 180.0 {
        return Err(format!("`fov` must be below 180 degrees, got {fov}"));
    }
    positive(c, "aspect")?;
    let f = 0.5 * h as f32 / (0.5 * (fov as f32).to_radians()).tan();
    Ok((c2w, Intrinsics::pinhole(w, h, f)))
}

/// Parses a camera path (`file` names it in errors); poses are mapped into
/// the unit cube with `frame`'s scale and offset.
pub fn parse(text: &str, file: &Path, frame: &SceneFrame) -> Result<CameraPath> {
    let err = |reason: String| NgpError::Config { path: file.into(), reason };
    let v: Value = serde_json::from_str(text).map_err(|e| err(format!("malformed JSON: {e}")))?;
    match v.get("camera_type").map(|t| t.as_str()) {
        None | Some(Some("perspective")) => {}
        Some(t) => return Err(err(format!("camera_type {t:?} is not supported (perspective)"))),
    }
    let w = side(&v, "render_width").map_err(err)?;
    let h = side(&v, "render_height").map_err(err)?;
    let fps = positive(&v, "fps").map_err(err)?.map_or(DEFAULT_FPS, |f| f as f32);
    let seconds = positive(&v, "seconds").map_err(err)?.map(|s| s as f32);
    let list =
        v.get("camera_path").and_then(Value::as_array).ok_or_else(|| err("`camera_path` must be a list".into()))?;
    if list.is_empty() {
        return Err(err("`camera_path` is empty".into()));
    }
    let views = list
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let (c2w, k) = camera(c, w, h, frame).map_err(|m| err(format!("camera {i}: {m}")))?;
            Ok((Frame { name: format!("frame_{i:05}"), c2w, intrinsics: k }, k))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(CameraPath { views, fps, seconds })
}

/// Reads and parses a camera-path file.
pub fn load(file: &Path, frame: &SceneFrame) -> Result<CameraPath> {
    let text = std::fs::read_to_string(file).map_err(|e| NgpError::io(file, e))?;
    parse(&text, file, frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> SceneFrame {
        SceneFrame { aabb_scale: 1.0, scale: 0.5, offset: [0.5; 3], has_alpha: false, ..Default::default() }
    }

    #[test]
    fn a_nerfstudio_path_loads() {
        let j = r#"{"camera_type": "perspective", "render_height": 40, "render_width": 60, "fps": 30, "seconds": 2,
            "camera_path": [{"camera_to_world": [1,0,0,1, 0,1,0,2, 0,0,1,3, 0,0,0,1], "fov": 90, "aspect": 1.5}]}"#;
        let p = parse(j, Path::new("p.json"), &frame()).unwrap();
        assert_eq!((p.fps, p.seconds, p.views.len()), (30.0, Some(2.0), 1));
        let (f, k) = &p.views[0];
        assert_eq!([f.c2w[0][3], f.c2w[1][3], f.c2w[2][3]], [1.0, 1.5, 2.0]);
        assert_eq!((k.width, k.height), (60, 40));
        assert!((k.fy - 20.0).abs() < 1e-4 && k.fx == k.fy, "vertical fov 90: f = h / 2");
    }

    #[test]
    fn bad_paths_name_the_file_and_camera() {
        let base = |cams: &str, top: &str| {
            format!(r#"{{"render_height": 4, "render_width": 4{top}, "camera_path": [{cams}]}}"#)
        };
        let ok = r#"{"camera_to_world": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1], "fov": 50}"#;
        let cases = [
            (base(ok, r#", "camera_type": "fisheye""#), "camera_type Some(\"fisheye\") is not supported"),
            (base(ok, r#", "fps": -1"#), "`fps` must be a positive number"),
            (base(r#"{"camera_to_world": [1,0,0], "fov": 50}"#, ""), "camera 0: `camera_to_world` must be 16 numbers"),
            (
                base(&format!(r#"{ok}, {{"camera_to_world": [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1], "fov": 50}}"#), ""),
                "camera 1: `camera_to_world` is not rigid",
            ),
            (base(r#"{"camera_to_world": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1], "fov": 190}"#, ""), "below 180"),
            (base("", ""), "`camera_path` is empty"),
            (
                r#"{"render_height": 0, "render_width": 4, "camera_path": []}"#.into(),
                "`render_height` must be a whole number",
            ),
        ];
        for (j, want) in cases {
            let e = parse(&j, Path::new("path.json"), &frame()).unwrap_err().to_string();
            assert!(e.contains("path.json") && e.contains(want), "want {want:?}: {e}");
        }
    }
}
