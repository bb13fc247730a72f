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
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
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

#[test]
fn reference_scenes_load() {
    use ngp_core::nerf::scene::{Scene, SceneFormat};
    if let Some(lego) = shared("nerf/lego") {
        let s = Scene::load_cameras_only(&lego.join("transforms_test.json"), SceneFormat::Synthetic).unwrap();
        assert_eq!(s.frames.len(), 10);
        let k = s.frames[0].intrinsics;
        assert_eq!((k.width, k.height), (800, 800));
        assert!((k.fx - 1111.11).abs() < 0.1, "{}", k.fx);
        // Cameras sit outside the unit cube, looking at it.
        for f in &s.frames {
            let o = [f.c2w[0][3], f.c2w[1][3], f.c2w[2][3]];
            let d = ((o[0] - 0.5).powi(2) + (o[1] - 0.5).powi(2) + (o[2] - 0.5).powi(2)).sqrt();
            assert!(d > 1.0 && d < 2.0, "camera at distance {d}");
        }
    }
    if let Some(fox) = shared("nerf/fox") {
        // Its transforms.json lists 67 frames for 50 photos.
        let e = Scene::load(&fox, "train").unwrap_err().to_string();
        assert!(e.contains("transforms.json: frame 4 (images/0005.jpg)") && e.contains("missing image"), "{e}");
        let s = Scene::load_with(&fox, "train", true).unwrap();
        assert_eq!(s.format, SceneFormat::InstantNgp);
        assert_eq!((s.frames.len(), s.aabb_scale), (50, 4.0));
        let k = s.frames[0].intrinsics;
        assert_eq!((k.width, k.height), (1080, 1920));
        assert!(k.has_distortion());
        assert!(!s.has_alpha);
        assert_eq!((s.images[0].width, s.images[0].height), (1080, 1920));
    }
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn bunny_sdf_passes_iou_097_in_300_steps() {
    let Some(path) = shared("sdf/bunny.obj") else {
        return;
    };
    let mesh = ngp_core::mesh::Mesh::load(&path).unwrap();
    assert_eq!((mesh.positions.len(), mesh.triangles.len()), (2503, 4968));
    let mut t = ngp_core::sdf::SdfTrainer::new(ngp_core::config::SdfConfig::default(), &mesh, 1337).unwrap();
    t.train(ngp_core::progress::Budget::steps(300), 100, &mut |_, _| {}).unwrap();
    let iou = ngp_core::sdf::eval::iou(&t.model, &t.truth, 1 << 18, 1);
    assert!(iou > 0.97, "IoU {iou} after 300 steps");
    let m = t.model.extract_mesh(128, false).unwrap();
    assert_eq!(ngp_core::mesh::mcubes::edge_use_counts(&m).0, 0, "the extracted bunny is not closed");
    let c = ngp_core::sdf::eval::chamfer(&m, &t.truth, 1 << 16, 2);
    assert!(c.chamfer < 3e-3, "{c:?}");
}
