//! COLMAP model readers: the three binary readers and the three text
//! readers of `ngp_core::nerf::colmap::read` on the same bytes, and the
//! nerfstudio camera-path parser. No file is written: the readers take
//! bytes and a path to name in errors.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ngp_core::nerf::camera_path;
use ngp_core::nerf::colmap::read;
use ngp_core::nerf::model::SceneFrame;

fuzz_target!(|data: &[u8]| {
    let p = Path::new("fuzz");
    let _ = read::cameras_bin(data, p);
    let _ = read::images_bin(data, p);
    let _ = read::points_bin(data, p);
    let text = String::from_utf8_lossy(data);
    let _ = read::cameras_txt(&text, p);
    let _ = read::images_txt(&text, p);
    let _ = read::points_txt(&text, p);
    let frame = SceneFrame { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: false };
    let _ = camera_path::parse(&text, p, &frame);
});
