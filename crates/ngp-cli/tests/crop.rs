//! The crop box end to end on the bundled scene: `ngp train --crop` saves
//! it in the snapshot; mesh and point export, rendering and evaluation
//! respect it (`--crop none` drops it, `--crop BOX` replaces it); bad boxes
//! and boxes for what is not a NeRF give one clear error.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ngp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ngp")).args(args).args(["--device", "cpu"]).output().expect("ngp runs")
}

fn ok(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene")
}

/// The x coordinates of an ASCII OBJ's vertices.
fn obj_xs(path: &Path) -> Vec<f32> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect()
}

/// The bundled scene's cube is -1.5..1.5 in its transforms' frame: this box is its x > 0 half.
const HALF: &str = "0,-1.5,-1.5,1.5,1.5,1.5";

#[test]
fn a_crop_box_is_saved_by_training_and_respected_by_export_render_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let out = ok(&ngp(&["train", s(&scene()), "--out", s(&run), "--steps", "40", "--batch", "16384", "--crop", HALF]));
    assert!(out.contains("crop box 0,-1.5,-1.5,1.5,1.5,1.5"), "{out}");
    let snap = run.join("snapshot.ngp");
    let model =
        ngp::core::nerf::model::NerfModel::from_snapshot(&ngp::core::snapshot::Snapshot::load(&snap).unwrap(), &snap)
            .unwrap();
    assert_eq!(model.crop().unwrap().min, [0.0, -1.5, -1.5]);

    // Meshes: within a cell (1/48 of the box's 3-unit side) of the box, or across the scene without it.
    let mesh = |name: &str, crop: &[&str]| {
        let path = dir.path().join(name);
        ok(&ngp(
            &[&["export", s(&snap), "--mesh", s(&path), "--resolution", "48", "--threshold", "1"][..], crop].concat()
        ));
        obj_xs(&path)
    };
    let cropped = mesh("cropped.obj", &[]);
    let whole = mesh("whole.obj", &["--crop", "none"]);
    let cell = 3.0 / 48.0;
    assert!(
        cropped.len() > 50 && cropped.iter().all(|&x| x >= -cell),
        "{:?}",
        cropped.iter().cloned().fold(f32::MAX, f32::min)
    );
    assert!(whole.iter().any(|&x| x < -0.3), "the uncropped mesh should reach x < 0");
    let other = mesh("other.obj", &["--crop", "-1.5,-1.5,-1.5,0,1.5,1.5"]);
    assert!(other.len() > 50 && other.iter().all(|&x| x <= cell), "--crop BOX replaces the snapshot's");

    // Points: inside the box.
    let ply = dir.path().join("points.ply");
    ok(&ngp(&["export", s(&snap), "--points", s(&ply), "--count", "3000", "--min-opacity", "0.5"]));
    let n = ngp_core_points(&ply);
    assert!(
        !n.is_empty() && n.iter().all(|&x| x >= -1e-4),
        "{} points, min x {:?}",
        n.len(),
        n.iter().cloned().fold(f32::MAX, f32::min)
    );

    // Renders and evaluation see less through a smaller box (the snapshot's
    // less its y < 0 half; the model learned nothing outside its own box).
    let render = |name: &str, crop: &[&str]| {
        let views = dir.path().join(name);
        let args = ["render", s(&snap), "--orbit", "1", "--width", "64", "--height", "64", "--out", s(&views)];
        ok(&ngp(&[&args[..], crop].concat()));
        image::open(views.join("orbit_000.png")).unwrap().to_rgb8()
    };
    let smaller = ["--crop", "0,0,-1.5,1.5,1.5,1.5"];
    let (a, b) = (render("v_small", &smaller), render("v_snap", &[]));
    let differ = a.pixels().zip(b.pixels()).filter(|(p, q)| (0..3).any(|k| p[k].abs_diff(q[k]) > 40)).count();
    assert!(differ > 100, "{differ} pixels differ between the two boxes' renders");
    let eval = |name: &str, crop: &[&str]| {
        let json = dir.path().join(name);
        ok(&ngp(&[&["eval", s(&snap), s(&scene()), "--views", "2", "--json", s(&json)][..], crop].concat()));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        v["mean_psnr"].as_f64().unwrap()
    };
    let (pc, pw) = (eval("e_small.json", &smaller), eval("e_snap.json", &[]));
    assert!(pc < pw - 0.5, "PSNR {pc:.2} dB in the smaller box, {pw:.2} dB in the snapshot's");
}

/// The x coordinates of a point cloud's points (binary PLY, x first).
fn ngp_core_points(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).to_string();
    let n: usize = header.split("element vertex ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    // x y z nx ny nz (float) red green blue (uchar).
    let rec = 6 * 4 + 3;
    (0..n).map(|i| f32::from_le_bytes(bytes[end + i * rec..end + i * rec + 4].try_into().unwrap())).collect()
}

#[test]
fn bad_crop_boxes_give_one_clear_error_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    for (crop, needle) in [
        ("1,2,3", "expected 6 numbers"),
        ("0,0,0,1,x,1", "\"x\" is not a number"),
        ("0,0,1,1,1,1", "z min 1 must be below its max 1"),
    ] {
        let o = ngp(&["train", s(&scene()), "--out", s(&out), "--steps", "1", "--crop", crop]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(needle) && err.contains("--crop"), "{crop}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(!out.exists(), "{crop}: an output folder was left");
    }
    let img = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/pattern.png");
    let o = ngp(&["train", s(&img), "--out", s(&out), "--steps", "1", "--crop", HALF]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--crop applies to NeRF"), "{err}");
    assert!(!out.exists());
}
