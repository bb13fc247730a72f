//! Quality checks on the reference data in ../shared/data (skipped, with a
//! message, when it is absent). Fixed step counts, never wall-clock time.

use std::path::PathBuf;

use ngp_core::config::ImageConfig;
use ngp_core::image_io::LinearImage;
use ngp_core::image_trainer::ImageTrainer;

fn shared(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} not found (reference data is optional)", p.display());
        None
    }
}

#[test]
fn albert_reaches_35_db_in_100_steps() {
    let Some(path) = shared("image/albert.exr") else {
        return;
    };
    let target = LinearImage::load(&path).unwrap();
    assert_eq!((target.width, target.height), (1024, 1024));
    let mut t = ImageTrainer::new(ImageConfig::default(), target, 1337).unwrap();
    for _ in 0..100 {
        t.step();
    }
    let (lin, srgb) = t.full_psnr_both();
    eprintln!("albert after 100 steps: {lin:.2} dB linear, {srgb:.2} dB sRGB");
    assert!(lin > 35.0, "linear PSNR {lin}");
    assert!(srgb > 32.0, "sRGB PSNR {srgb}");
}
