//! End-to-end tests of the `ngp` binary on the bundled asset and on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `ngp` on the CPU (`--device cpu` unless the arguments name a
/// device): these tests check the commands, not the GPU path, which
/// `gpu.rs` exercises at the smallest sizes on its own.
fn ngp(args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ngp"));
    cmd.args(args);
    if !args.contains(&"--device") && args.len() > 1 {
        cmd.args(["--device", "cpu"]);
    }
    cmd.output().expect("ngp runs")
}

fn asset() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/pattern.png")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A failure is one line on stderr, names `needle`, no panic.
fn assert_clean_error(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected failure, stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {err}");
    assert!(lines[0].starts_with("error: ") && lines[0].contains(needle), "{needle:?} not in {err}");
}

#[test]
fn train_then_render_the_bundled_image() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = ngp(&[
        "train",
        s(&asset()),
        "--out",
        s(&out),
        "--steps",
        "60",
        "--batch",
        "16384",
        "--quiet",
        "--device",
        "cpu",
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let psnr: f64 = stdout
        .split("PSNR of the full image ")
        .nth(1)
        .and_then(|r| r.split(" dB").next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no PSNR in {stdout}"));
    assert!(psnr > 20.0, "PSNR {psnr} after 60 steps");
    let snap = out.join("snapshot.ngp");
    let render = image::open(out.join("render.png")).unwrap();
    assert_eq!((render.width(), render.height()), (256, 256));

    // Any resolution, PNG or EXR; one given side keeps the aspect ratio.
    let png = dir.path().join("r/x.png");
    let o = ngp(&["render", s(&snap), "--out", s(&png), "--width", "100", "--height", "40"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (100, 40));
    let exr = dir.path().join("x.exr");
    assert!(ngp(&["render", s(&snap), "--out", s(&exr), "--width", "64"]).status.success());
    let e = ngp::core::image_io::LinearImage::load(&exr).unwrap();
    assert_eq!((e.width, e.height), (64, 64));

    // The render resembles the target: compare at the native size.
    let target = ngp::core::image_io::LinearImage::load(&asset()).unwrap();
    let full = dir.path().join("full.exr");
    assert!(ngp(&["render", s(&snap), "--out", s(&full)]).status.success());
    let r = ngp::core::image_io::LinearImage::load(&full).unwrap();
    assert!(ngp::core::image_io::psnr(&r.data, &target.data) > 20.0);

    // bench view renders NeRF snapshots only: one error naming the file.
    assert_clean_error(&ngp(&["bench", "view", s(&snap), "--device", "cpu"]), "bench view renders NeRF snapshots");
    assert_clean_error(&ngp(&["bench", "view", s(&snap), "--size", "12"]), "expected WxH");
}

/// `--encoding simplex` trains (the snapshot records the lattice and
/// renders), and `bench field --encoding hash,simplex` writes one row per
/// encoding and batch.
#[test]
fn simplex_encoding_trains_renders_and_benches() {
    let dir = tempfile::tempdir().unwrap();
    let (out, image) = (dir.path().join("run"), asset());
    let args = ["train", s(&image), "--out", s(&out), "--steps", "60", "--batch", "16384", "--encoding", "simplex"];
    let o = ngp(&args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("simplex grid"), "{stdout}");
    let psnr = number_after(&stdout, "PSNR of the full image ");
    assert!(psnr > 20.0, "PSNR {psnr} after 60 steps");
    let snap = std::fs::read(out.join("snapshot.ngp")).unwrap();
    let header = String::from_utf8_lossy(&snap[..snap.len().min(4096)]);
    assert!(header.contains(r#""lattice":"Simplex""#), "{header}");
    let png = dir.path().join("x.png");
    assert!(ngp(&["render", s(&out.join("snapshot.ngp")), "--out", s(&png)]).status.success());
    assert_clean_error(&ngp(&["train", s(&image), "--encoding", "simplx"]), "unknown encoding");

    let json = dir.path().join("field.json");
    let args =
        ["bench", "field", "--encoding", "hash,simplex", "--batch", "256,512", "--seconds", "0.05", "--trials", "1"];
    let o = ngp(&[&args[..], &["--json", s(&json)]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 4, "{v}");
    for (row, (enc, batch)) in rows.iter().zip([("hash", 256), ("simplex", 256), ("hash", 512), ("simplex", 512)]) {
        assert_eq!((row["encoding"].as_str(), row["batch"].as_u64()), (Some(enc), Some(batch)), "{row}");
        for k in ["train_samples_per_sec", "inference_samples_per_sec"] {
            assert!(row[k].as_f64().is_some_and(|x| x > 0.0), "{k} in {row}");
        }
    }
    assert_clean_error(&ngp(&["bench", "field", "--encoding", "dense"]), "unknown encoding");
}

#[test]
fn bad_input_gives_one_clear_error_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out");
    let train = |input: &Path, extra: &[&str]| {
        let mut a = vec!["train", s(input), "--out", s(&out), "--steps", "2"];
        a.extend_from_slice(extra);
        ngp(&a)
    };

    assert_clean_error(&train(&d.join("missing.png"), &[]), "missing.png");
    let junk = d.join("junk.png");
    std::fs::write(&junk, b"definitely not a png").unwrap();
    assert_clean_error(&train(&junk, &[]), "junk.png: cannot decode image");
    let tiff = d.join("a.tiff");
    std::fs::write(&tiff, b"II*\0").unwrap();
    assert_clean_error(&train(&tiff, &[]), "unsupported file type");
    // A zero-size image (a PNG whose header says 0 x 0).
    let zero = d.join("zero.png");
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let ihdr = [&0u32.to_be_bytes()[..], &0u32.to_be_bytes(), &[8, 2, 0, 0, 0]].concat();
    let mut chunk = 13u32.to_be_bytes().to_vec();
    chunk.extend_from_slice(b"IHDR");
    chunk.extend_from_slice(&ihdr);
    chunk.extend_from_slice(&crc32(&[b"IHDR".as_slice(), &ihdr].concat()).to_be_bytes());
    png.extend_from_slice(&chunk);
    std::fs::write(&zero, &png).unwrap();
    assert_clean_error(&train(&zero, &[]), "zero.png");
    // A preset with a misspelt key.
    let cfg = d.join("preset.json");
    std::fs::write(&cfg, r#"{"encoding": {"otype": "HashGrid", "n_levles": 8}}"#).unwrap();
    assert_clean_error(&train(&asset(), &["--config", s(&cfg)]), "encoding.n_levles");
    std::fs::write(&cfg, r#"{"encoding": {"n_levels": 8,}"#).unwrap();
    assert_clean_error(&train(&asset(), &["--config", s(&cfg)]), "malformed JSON");
    assert!(!out.exists(), "a failed run left {out:?} behind");

    // A corrupted snapshot.
    let snap = d.join("bad.ngp");
    std::fs::write(&snap, b"NGPSNAP\0\x01\0\0\0\xff\0\0\0{").unwrap();
    let o = ngp(&["render", s(&snap), "--out", s(&d.join("x.png"))]);
    assert_clean_error(&o, "bad.ngp: not a valid ngp snapshot: truncated");
    assert!(!d.join("x.png").exists());
    // An image snapshot renders to .png or .exr only.
    let good = d.join("good");
    let o = ngp(&["train", s(&asset()), "--out", s(&good), "--steps", "1", "--batch", "1024", "--quiet"]);
    assert!(o.status.success());
    let o = ngp(&["render", s(&good.join("snapshot.ngp")), "--out", s(&d.join("x.jpg"))]);
    assert_clean_error(&o, "unsupported output type");
    assert!(!d.join("x.jpg").exists());
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// The vertices of a binary little-endian PLY (float properties, then
/// uchar colours), each record's floats: a reader independent of ngp's.
fn read_ply(path: &Path) -> Vec<Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes.windows(11).position(|w| w == b"end_header\n").expect("a PLY header") + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).to_string();
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"), "{header}");
    let mut n = 0usize;
    let (mut floats, mut uchars) = (0usize, 0usize);
    let mut in_vertex = false;
    for l in header.lines() {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["element", "vertex", c] => {
                n = c.parse().unwrap();
                in_vertex = true;
            }
            ["element", ..] => in_vertex = false,
            ["property", "float", _] if in_vertex => floats += 1,
            ["property", "uchar", _] if in_vertex => uchars += 1,
            _ => {}
        }
    }
    let rec = 4 * floats + uchars;
    assert!(bytes.len() >= end + n * rec, "{} bytes for {n} records of {rec}", bytes.len() - end);
    (0..n)
        .map(|i| {
            let r = &bytes[end + i * rec..end + (i + 1) * rec];
            (0..floats).map(|k| f32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap())).collect()
        })
        .collect()
}

#[test]
fn nerf_train_render_eval_on_the_bundled_scene() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let train_json = dir.path().join("train.json");
    let evals = ["--eval-every", "20", "--eval-views", "8", "--json", s(&train_json)];
    let args = ["train", s(&scene), "--out", s(&out), "--steps", "40", "--batch", "16384", "--quiet"];
    let o = ngp(&[&args[..], &evals[..]].concat());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("test view") && stdout.contains("PSNR"), "{stdout}");
    assert!(stdout.contains("evaluation at step 20: PSNR "), "{stdout}");
    let snap = out.join("snapshot.ngp");
    let tv = image::open(out.join("test_view.png")).unwrap();
    assert_eq!((tv.width(), tv.height()), (80, 80));

    let views = dir.path().join("views");
    let o =
        ngp(&["render", s(&snap), "--orbit", "2", "--width", "48", "--height", "32", "--depth", "--out", s(&views)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = image::open(views.join("orbit_001.png")).unwrap();
    assert_eq!((v.width(), v.height()), (48, 32));
    let d = ngp::core::image_io::LinearImage::load(&views.join("orbit_001_depth.exr")).unwrap();
    assert!(d.data.iter().any(|&x| x > 0.0), "depth is all zero");
    let o = ngp(&["render", s(&snap), "--transforms", s(&scene.join("transforms_test.json")), "--out", s(&views)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(views.join("r_7.png").exists());

    let json = dir.path().join("eval.json");
    let o = ngp(&["eval", s(&snap), s(&scene), "--json", s(&json)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(r["views"].as_array().unwrap().len(), 8);
    assert_eq!(r["views_left_out"], 0);
    // A full-size view renders within the 10 s floor of the bound.
    assert_eq!(r["downscale"], 1);
    let p = r["mean_psnr"].as_f64().unwrap();
    let q = r["mean_ssim"].as_f64().unwrap();
    assert!(p > 12.0 && p < 60.0 && q > 0.0 && q <= 1.0, "{p} {q}");
    // The training's evaluations (--eval-every): at steps 20 and 40, the
    // last one the very measure `ngp eval` gives of the saved snapshot.
    let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&train_json).unwrap()).unwrap();
    let ev = t["evaluations"].as_array().unwrap();
    let steps: Vec<u64> = ev.iter().map(|e| e["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [20, 40], "{t}");
    let (ep, eq) = (ev[1]["psnr"].as_f64().unwrap(), ev[1]["ssim"].as_f64().unwrap());
    assert!((ep - p).abs() < 0.01 && (eq - q).abs() < 1e-3, "training's evaluation {ep} {eq} vs ngp eval's {p} {q}");

    // A mesh of the density level set, with vertex colours from the field.
    let ply = dir.path().join("m/scene.ply");
    let o = ngp(&["export", s(&snap), "--mesh", s(&ply), "--resolution", "48", "--threshold", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&ply).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(400)]).to_string();
    assert!(header.contains("property uchar red") && header.contains("property float nx"), "{header}");
    let faces: usize =
        header.split("element face ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    assert!(faces > 50, "{faces} faces");
    // In the scene's coordinates by default, the unit cube's with --unit-cube:
    // the same vertices mapped by (p - offset) / scale (0.5 and 0.33 here).
    let unit = dir.path().join("m/unit.ply");
    let o = ngp(&["export", s(&snap), "--mesh", s(&unit), "--resolution", "48", "--threshold", "1", "--unit-cube"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (read_ply(&ply), read_ply(&unit));
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(&b).take(50) {
        assert!((0..3).all(|i| (p[i] - (q[i] - 0.5) / 0.33).abs() < 1e-4), "{p:?} vs {q:?}");
    }

    // A point cloud from the training views' rays (the scene folder from the snapshot).
    let points = dir.path().join("p/points.ply");
    let json = dir.path().join("p/points.json");
    let args = ["export", s(&snap), "--points", s(&points), "--count", "5000", "--min-opacity", "0.5"];
    let o = ngp(&[&args[..], &["--json", s(&json)]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cloud = read_ply(&points);
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(summary["points"].as_u64().unwrap() as usize, cloud.len());
    assert!(cloud.len() > 500 && cloud.len() <= 5000, "{} points", cloud.len());
    // A 40-step model's points are rough: the fraction is measured, its
    // quality checked on lego in the second tier (tests/points.rs).
    assert!((0.0..=1.0).contains(&summary["silhouette_fraction"].as_f64().unwrap()), "{summary}");
    // Normals are unit length; positions lie in the scene's (source) frame.
    assert!(cloud.iter().all(|v| ((v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt() - 1.0).abs() < 1e-3));
    assert!(cloud.iter().all(|v| v[..3].iter().all(|x| x.abs() < 0.5 / 0.33 + 1e-3)));

    // Bad scenes: one error line naming the file.
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    std::fs::write(bad.join("transforms.json"), r#"{"fl_x": 5, "w": 4, "h": 4, "frames": [{"file_path": "a.png"}]}"#)
        .unwrap();
    let o = ngp(&["train", s(&bad), "--out", s(&dir.path().join("o2")), "--steps", "1"]);
    assert_clean_error(&o, "transforms.json: frame 0 (a.png) has no `transform_matrix`");
    assert!(!dir.path().join("o2").exists());
    let o = ngp(&["train", s(dir.path()), "--out", s(&dir.path().join("o3"))]);
    assert_clean_error(&o, "not a scene folder");
}

fn knot() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/knot.obj")
}

/// The first number after `key` in `text`.
fn number_after(text: &str, key: &str) -> f64 {
    text.split(key)
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.trim_end_matches(';').parse().ok())
        .unwrap_or_else(|| panic!("no {key:?} in {text}"))
}

#[test]
fn sdf_train_render_export_eval_on_the_bundled_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = ngp(&["train", s(&knot()), "--out", s(&out), "--steps", "120", "--quiet", "--device", "cpu"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let iou = number_after(&stdout, "IoU ");
    assert!(iou > 0.85, "IoU {iou} after 120 steps");
    let snap = out.join("snapshot.ngp");
    let preview = image::open(out.join("render.png")).unwrap().to_rgb8();
    assert_eq!(preview.dimensions(), (512, 512));
    // The knot covers part of the view: some pixels are background, some shaded.
    let white = preview.pixels().filter(|p| p.0 == [255, 255, 255]).count();
    assert!(white > 512 * 512 / 10 && white < 512 * 512 * 9 / 10, "{white} background pixels");

    let views = dir.path().join("views");
    let o = ngp(&["render", s(&snap), "--orbit", "2", "--width", "64", "--height", "48", "--out", s(&views)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in ["0000.png", "0000_normals.png", "0001.png", "0001_normals.png"] {
        let img = image::open(views.join(name)).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (64, 48), "{name}");
        let first = img.get_pixel(0, 0);
        assert!(img.pixels().any(|p| p != first), "{name} is uniform");
    }

    // Marching cubes: watertight, in the source mesh's coordinates, in every format.
    for ext in ["glb", "gltf", "obj", "ply"] {
        let mesh = dir.path().join(format!("knot.{ext}"));
        let o = ngp(&["export", s(&snap), "--mesh", s(&mesh), "--resolution", "64"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        if ext == "ply" {
            assert!(std::fs::metadata(&mesh).unwrap().len() > 1000);
            continue;
        }
        let m = ngp::core::mesh::Mesh::load(&mesh).unwrap();
        assert!(m.triangles.len() > 500, "{ext}: {} triangles", m.triangles.len());
        assert_eq!(ngp::core::mesh::mcubes::edge_use_counts(&m).0, 0, "{ext}: open edges");
        let src = ngp::core::mesh::Mesh::load(&knot()).unwrap().bounds();
        let b = m.bounds();
        assert!((b.min - src.min).abs().max_element() < 0.1 && (b.max - src.max).abs().max_element() < 0.1);
    }

    let json = dir.path().join("eval.json");
    let o = ngp(&["eval", s(&snap), s(&knot()), "--resolution", "64", "--json", s(&json)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let (iou, ch, nc) =
        (r["iou"].as_f64().unwrap(), r["chamfer"].as_f64().unwrap(), r["normal_consistency"].as_f64().unwrap());
    assert!(iou > 0.85 && ch < 0.02 && nc > 0.8 && nc <= 1.0, "{r}");
}

#[test]
fn bad_meshes_and_exports_give_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap();
    let o = ngp(&["train", s(&bad), "--out", s(&dir.path().join("o")), "--steps", "1"]);
    assert_clean_error(&o, "bad.obj: bad mesh: line 4: vertex reference 4 is out of range");
    assert!(!dir.path().join("o").exists());
    let empty = dir.path().join("empty.glb");
    std::fs::write(&empty, b"glTF").unwrap();
    let o = ngp(&["train", s(&empty), "--out", s(&dir.path().join("o")), "--steps", "1"]);
    assert_clean_error(&o, "empty.glb: bad mesh");

    // An image snapshot has no surface to export; unknown output types are refused.
    let img = dir.path().join("img");
    let o = ngp(&["train", s(&asset()), "--out", s(&img), "--steps", "2", "--batch", "1024", "--quiet"]);
    assert!(o.status.success());
    let snap = img.join("snapshot.ngp");
    let o = ngp(&["export", s(&snap), "--mesh", s(&dir.path().join("x.glb"))]);
    assert_clean_error(&o, "cannot export a mesh from a \"image\" snapshot");
    let o = ngp(&["export", s(&snap), "--mesh", s(&dir.path().join("x.stl"))]);
    assert_clean_error(&o, "x.stl: unsupported mesh type");
    assert!(!dir.path().join("x.glb").exists());
}

#[test]
fn synth_scene_trains_and_evaluates_depth() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("table");
    let o = ngp(&[
        "synth",
        "--mesh",
        s(&knot()),
        "--views",
        "12",
        "--width",
        "48",
        "--height",
        "40",
        "--test-every",
        "4",
        "--out",
        s(&scene),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(scene.join("transforms_train.json")).unwrap()).unwrap();
    let frames = t["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 9);
    assert!(frames.iter().all(|f| f["depth_path"].as_str().is_some_and(|p| p.ends_with("_depth.exr"))));
    let img = image::open(scene.join("test/0003.png")).unwrap().to_rgba8();
    assert_eq!(img.dimensions(), (48, 40));
    assert!(img.pixels().any(|p| p.0[3] == 0) && img.pixels().any(|p| p.0[3] == 255), "no background or no scene");

    let out = dir.path().join("run");
    let o = ngp(&["train", s(&scene), "--out", s(&out), "--steps", "30", "--batch", "8192", "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = dir.path().join("eval.json");
    let o = ngp(&["eval", s(&out.join("snapshot.ngp")), s(&scene), "--json", s(&json)]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("depth RMSE"), "{stdout}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let d = r["mean_depth_rmse"].as_f64().unwrap();
    assert!(d.is_finite() && d > 0.0 && d < 5.0, "{d}");
    assert!(r["views"][0]["depth_rmse"].as_f64().is_some());

    // Nothing to render is an error.
    let o = ngp(&["synth", "--boxes", "0", "--out", s(&dir.path().join("none"))]);
    assert_clean_error(&o, "nothing to render");

    // The ablation table, at toy scale: one process per row, every column filled.
    let md = dir.path().join("ablation.md");
    let o = ngp(&[
        "ablate",
        s(&scene),
        "--out",
        s(&dir.path().join("abl")),
        "--rays",
        "256",
        "--steps",
        "4",
        "--rows",
        "A,B",
        "--max-resolution",
        "64",
        "--markdown",
        s(&md),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = std::fs::read_to_string(&md).unwrap();
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| A ") || l.starts_with("| B ")).collect();
    assert_eq!(rows.len(), 2, "{table}");
    assert!(rows.iter().all(|r| r.contains(" GiB ") && r.contains(" dB ") && !r.contains("NaN")), "{table}");
    assert!(rows[0].ends_with("| 32.0 |") && rows[1].ends_with("| 64.0 |"), "{table}");
    assert!(table.contains("faster than B") && table.contains("depth RMSE"), "{table}");
}
