//! NeRF `transforms.json` camera loader: `Scene::load_cameras` for both
//! scene formats. Cameras only: no image is decoded.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use ngp_core::nerf::scene::{Scene, SceneFormat};

/// One temporary folder per fuzzing process (the loader takes a path).
fn file() -> &'static PathBuf {
    static FILE: OnceLock<PathBuf> = OnceLock::new();
    FILE.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ngp-fuzz-transforms-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temporary folder");
        dir.join("transforms.json")
    })
}

fuzz_target!(|data: &[u8]| {
    let file = file();
    std::fs::write(file, data).expect("write the input");
    for format in [SceneFormat::Synthetic, SceneFormat::InstantNgp] {
        let _ = Scene::load_cameras(file, format);
    }
});
