//! tiny-cuda-nn style JSON presets: `strip_json_comments`, then the
//! `apply_json` of the image, SDF and NeRF configurations onto their
//! defaults, then `validate()` (what `read_json_file` + `from_file` do).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ngp_core::config::{ImageConfig, SdfConfig, strip_json_comments};
use ngp_core::nerf::model::NerfConfig;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&strip_json_comments(text)) else { return };
    let mut image = ImageConfig::default();
    if image.apply_json(&v).is_ok() {
        let _ = image.validate();
    }
    let mut sdf = SdfConfig::default();
    if sdf.apply_json(&v).is_ok() {
        let _ = sdf.validate();
    }
    for aabb_scale in [1.0, 16.0] {
        let mut nerf = NerfConfig::for_aabb_scale(aabb_scale);
        if nerf.apply_json(&v).is_ok() {
            let _ = nerf.validate();
        }
    }
});
