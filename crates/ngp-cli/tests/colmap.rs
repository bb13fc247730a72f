//! End to end: a COLMAP model written by `ngp convert` from the bundled
//! scene trains, evaluates on the hold-out split and renders a camera path
//! and a video; bad models give one clear error and leave nothing behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ngp(args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ngp"));
    cmd.args(args);
    if !args.contains(&"--device") && !matches!(args.first(), Some(&"convert")) {
        cmd.args(["--device", "cpu"]);
    }
    cmd.output().expect("ngp runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene")
}

fn ok(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn assert_clean_error(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !err.contains("panicked"), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty() && !l.contains(" WARN ")).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {err}");
    assert!(lines[0].starts_with("error: ") && lines[0].contains(needle), "{needle:?} not in {err}");
}

/// The bundled scene as a COLMAP folder (its photos linked in).
fn colmap_scene(dir: &Path, text: bool) -> PathBuf {
    let out = dir.join(if text { "colmap_txt" } else { "colmap" });
    let src = scene();
    let mut args = vec!["convert", s(&src), "--to", "colmap", "--out", s(&out)];
    if text {
        args.push("--text");
    }
    let o = ok(&ngp(&args));
    assert!(o.contains("lattice points") && out.join("images").exists(), "{o}");
    out
}

/// ffprobe's frame count and size of a video; `None` without ffprobe.
fn probe(video: &Path) -> Option<(u32, u32, u32)> {
    let o = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries"])
        .args(["stream=nb_read_frames,width,height", "-of", "csv=p=0"])
        .arg(video)
        .output()
        .ok()?;
    let t = String::from_utf8_lossy(&o.stdout);
    let v: Vec<u32> = t.trim().split(',').map(|x| x.parse().unwrap()).collect();
    Some((v[0], v[1], v[2]))
}

fn has_ffmpeg() -> bool {
    Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success())
}

#[test]
fn a_colmap_folder_trains_evaluates_and_renders_a_path_and_video() {
    let dir = tempfile::tempdir().unwrap();
    let cm = colmap_scene(dir.path(), false);
    let run = dir.path().join("run");
    let o = ok(&ngp(&["train", s(&cm), "--out", s(&run), "--steps", "20", "--batch", "8192", "--quiet"]));
    assert!(o.contains("(COLMAP model, train split)") && o.contains("COLMAP world -> unit cube"), "{o}");
    assert!(o.contains("test view"), "the closing view is a held-out image: {o}");
    let snap = run.join("snapshot.ngp");
    let json = dir.path().join("eval.json");
    let o = ok(&ngp(&["eval", s(&snap), s(&cm), "--split", "test", "--json", s(&json)]));
    assert!(o.contains("(COLMAP model, test split)"), "{o}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let n_test = r["views"].as_array().unwrap().len();
    assert!(n_test >= 1, "every 8th image is held out");

    // A nerfstudio camera path: two cameras, its render size.
    let path = dir.path().join("path.json");
    let cam =
        |x: f32| format!(r#"{{"camera_to_world": [1,0,0,{x}, 0,1,0,0, 0,0,1,4, 0,0,0,1], "fov": 50, "aspect": 1.5}}"#);
    let j = format!(
        r#"{{"camera_type": "perspective", "render_height": 16, "render_width": 24, "fps": 10, "seconds": 0.2, "camera_path": [{}, {}]}}"#,
        cam(0.0),
        cam(0.5)
    );
    std::fs::write(&path, j).unwrap();
    let frames = dir.path().join("frames");
    ok(&ngp(&["render", s(&snap), "--camera-path", s(&path), "--out", s(&frames)]));
    let f = image::open(frames.join("frame_00001.png")).unwrap();
    assert_eq!((f.width(), f.height()), (24, 16));

    if !has_ffmpeg() {
        eprintln!("skipped the video checks: ffmpeg is not installed");
        let o = ngp(&["render", s(&snap), "--orbit", "3", "--video", s(&dir.path().join("o.mp4"))]);
        assert_clean_error(&o, "needs ffmpeg");
        return;
    }
    let mp4 = dir.path().join("v/orbit.mp4");
    let o = ok(&ngp(&["render", s(&snap), "--orbit", "5", "--width", "32", "--height", "24", "--video", s(&mp4)]));
    assert!(o.contains("5 frames of 32x24"), "{o}");
    match probe(&mp4) {
        Some(p) => assert_eq!(p, (32, 24, 5), "width, height, frames"),
        None => eprintln!("skipped the ffprobe check: ffprobe is not installed"),
    }
    let mp4 = dir.path().join("path.mp4");
    ok(&ngp(&["render", s(&snap), "--camera-path", s(&path), "--video", s(&mp4)]));
    if let Some(p) = probe(&mp4) {
        assert_eq!(p, (24, 16, 2));
    }
    let o = ngp(&[
        "render",
        s(&snap),
        "--orbit",
        "2",
        "--width",
        "33",
        "--height",
        "24",
        "--video",
        s(&dir.path().join("odd.mp4")),
    ]);
    assert_clean_error(&o, "even width and height");
    assert!(!dir.path().join("odd.mp4").exists());
}

#[test]
fn text_models_load_and_bad_models_give_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let cm = colmap_scene(dir.path(), true);
    let run = dir.path().join("run");
    let o =
        ok(&ngp(&["train", s(&cm), "--out", s(&run), "--steps", "2", "--batch", "4096", "--quiet", "--split", "all"]));
    assert!(o.contains("(COLMAP model, all split)"), "{o}");

    let cm = colmap_scene(dir.path(), false);
    let bin = cm.join("sparse/0/cameras.bin");
    let bytes = std::fs::read(&bin).unwrap();
    let bad_out = dir.path().join("bad_run");
    let train = |extra: &[&str]| {
        let mut a = vec!["train", s(&cm), "--out", s(&bad_out), "--steps", "1"];
        a.extend_from_slice(extra);
        ngp(&a)
    };
    std::fs::write(&bin, &bytes[..bytes.len() - 3]).unwrap();
    assert_clean_error(&train(&[]), "cameras.bin: camera 1 (record 0): truncated");
    assert!(!bad_out.exists(), "nothing written");
    std::fs::write(&bin, &bytes).unwrap();
    std::fs::write(cm.join("sparse/0/points3D.bin"), 0u64.to_le_bytes()).unwrap();
    assert_clean_error(&train(&[]), "points3D.bin: the model has no 3D points");
    assert_clean_error(&train(&["--downscale", "3"]), "--downscale must be one of 1, 2, 4, 8");
    assert!(!bad_out.exists(), "nothing written");
}
