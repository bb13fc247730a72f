//! nerfstudio's variant of `transforms.json`: the keys instant-ngp's files
//! do not have. `camera_model` (OPENCV, OPENCV_FISHEYE, PINHOLE,
//! SIMPLE_PINHOLE), `k3`/`k4`, `applied_transform`, per-frame `mask_path`
//! (training skips the pixels where the mask is 0) and `depth_file_path`
//! (z-depth maps, in `depth_unit_scale_factor` units, default 1e-3: mm).
//!
//! A `transforms.json` is read as nerfstudio's ([`SceneFormat::Nerfstudio`](super::scene::SceneFormat))
//! when it has any of [`MARKER_KEYS`] at the top level or in a frame.

use std::path::Path;

use serde_json::Value;

use super::scene::LensModel;
use crate::error::{NgpError, Result};

/// Keys that only nerfstudio's files have: one of them, at the top level or
/// in any frame, makes a `transforms.json` a nerfstudio dataset.
pub const MARKER_KEYS: [&str; 5] =
    ["camera_model", "applied_transform", "mask_path", "depth_file_path", "ply_file_path"];

/// nerfstudio's default `depth_unit_scale_factor`: depth PNGs in millimetres.
pub const DEFAULT_DEPTH_UNIT_SCALE: f32 = 1e-3;

/// Whether a parsed transforms file is nerfstudio's variant.
pub fn is_nerfstudio(v: &Value) -> bool {
    let has = |o: &Value| MARKER_KEYS.iter().any(|k| o.get(k).is_some());
    has(v) || v.get("frames").and_then(Value::as_array).is_some_and(|f| f.iter().any(has))
}

/// The lens model named by a `camera_model` value (absent: OpenCV's).
pub fn lens_model(v: Option<&Value>) -> std::result::Result<LensModel, String> {
    match v.map(|v| v.as_str().ok_or_else(|| format!("`camera_model` must be a string, got {v}"))).transpose()? {
        None | Some("OPENCV" | "PINHOLE" | "SIMPLE_PINHOLE") => Ok(LensModel::RadialTangential),
        Some("OPENCV_FISHEYE") => Ok(LensModel::Fisheye),
        Some(o) => {
            Err(format!("camera model {o:?} is not supported (OPENCV, OPENCV_FISHEYE, PINHOLE, SIMPLE_PINHOLE)"))
        }
    }
}

/// The file's `applied_transform` (3x4 or 4x4 rows, finite), if any.
pub fn applied_transform(v: &Value) -> std::result::Result<Option<[[f32; 4]; 3]>, String> {
    let Some(m) = v.get("applied_transform") else {
        return Ok(None);
    };
    let bad = || format!("`applied_transform` must be a 3x4 or 4x4 matrix of finite numbers, got {m}");
    let rows = m.as_array().filter(|r| r.len() == 3 || r.len() == 4).ok_or_else(bad)?;
    let mut out = [[0f32; 4]; 3];
    for (r, row) in rows.iter().take(3).enumerate() {
        let row = row.as_array().filter(|r| r.len() == 4).ok_or_else(bad)?;
        for (c, x) in row.iter().enumerate() {
            out[r][c] = x.as_f64().map(|x| x as f32).filter(|x| x.is_finite()).ok_or_else(bad)?;
        }
    }
    Ok(Some(out))
}

/// The pixels of an image that training may draw: those where the mask at
/// `path` is non-zero (nerfstudio: 0 = ignore), as row-major indices;
/// `None` when every pixel may be drawn. The mask must be `width x height`
/// and keep at least one pixel.
pub fn load_mask(path: &Path, width: u32, height: u32) -> Result<Option<Vec<u32>>> {
    let err = |reason: String| NgpError::Image { path: path.into(), reason };
    if !path.exists() {
        return Err(err("missing mask (no such file)".into()));
    }
    let img = image::ImageReader::open(path)
        .map_err(|e| NgpError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| NgpError::io(path, e))?
        .decode()
        .map_err(|e| err(e.to_string()))?
        .to_luma8();
    if img.dimensions() != (width, height) {
        let (w, h) = img.dimensions();
        return Err(err(format!("mask is {w}x{h} but its image is {width}x{height}")));
    }
    let keep: Vec<u32> = img.as_raw().iter().enumerate().filter(|(_, m)| **m > 0).map(|(i, _)| i as u32).collect();
    if keep.is_empty() {
        return Err(err("the mask excludes every pixel".into()));
    }
    Ok((keep.len() < img.as_raw().len()).then_some(keep))
}

/// A nerfstudio depth map (`depth_file_path`): a 16-bit PNG or an EXR of
/// z-depth (along the camera's axis) times `unit_scale`, row-major.
pub fn load_z_depth(path: &Path, unit_scale: f32) -> Result<(u32, u32, Vec<f32>)> {
    let is_exr = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("exr"));
    if is_exr {
        let img = crate::image_io::LinearImage::load(path)?;
        let d = img.data.chunks_exact(3).map(|c| c[0] * unit_scale).collect();
        return Ok((img.width, img.height, d));
    }
    let img = super::scene::decode_image(path)?.to_luma16();
    let (w, h) = img.dimensions();
    Ok((w, h, img.as_raw().iter().map(|&d| d as f32 * unit_scale).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn camera_models_and_markers() {
        assert_eq!(lens_model(None), Ok(LensModel::RadialTangential));
        assert_eq!(lens_model(Some(&json!("OPENCV_FISHEYE"))), Ok(LensModel::Fisheye));
        let e = lens_model(Some(&json!("EQUIRECTANGULAR"))).unwrap_err();
        assert!(e.contains("\"EQUIRECTANGULAR\" is not supported"), "{e}");
        assert!(is_nerfstudio(&json!({"frames": [{"mask_path": "m.png"}]})));
        assert!(!is_nerfstudio(&json!({"fl_x": 3, "frames": [{"file_path": "a.png"}]})));
        let e = applied_transform(&json!({"applied_transform": [[1, 0, 0]]})).unwrap_err();
        assert!(e.contains("3x4 or 4x4"), "{e}");
    }

    #[test]
    fn masks_keep_the_non_zero_pixels() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("m.png");
        let mut m = image::GrayImage::new(3, 2);
        m.put_pixel(1, 0, image::Luma([255]));
        m.put_pixel(2, 1, image::Luma([1]));
        m.save(&p).unwrap();
        assert_eq!(load_mask(&p, 3, 2).unwrap(), Some(vec![1, 5]));
        let e = load_mask(&p, 4, 2).unwrap_err().to_string();
        assert!(e.contains("m.png") && e.contains("mask is 3x2 but its image is 4x2"), "{e}");
        image::GrayImage::new(3, 2).save(&p).unwrap();
        assert!(load_mask(&p, 3, 2).unwrap_err().to_string().contains("excludes every pixel"));
        image::GrayImage::from_pixel(3, 2, image::Luma([9])).save(&p).unwrap();
        assert_eq!(load_mask(&p, 3, 2).unwrap(), None);
    }
}
