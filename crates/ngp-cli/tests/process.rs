//! End to end: `ngp process` and `ngp check`. Bad inputs (an empty folder,
//! one photo, unreadable files, a video with no frames, COLMAP absent,
//! COLMAP registering nothing) each give one clear error and leave no
//! scene; the second tier closes the loop: a trained scene's orbit video,
//! processed, gives back the rendered cameras.
//!
//! Tests that run COLMAP skip with a message when it is not on PATH, and
//! fail instead when `NGP_REQUIRE_COLMAP=1` (CI sets it and installs it).

use std::path::Path;
use std::process::{Command, Output};

fn ngp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ngp")).args(args).output().expect("ngp runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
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

fn tool_present(bin: &str, arg: &str) -> bool {
    Command::new(bin).arg(arg).env("QT_QPA_PLATFORM", "offscreen").output().is_ok()
}

/// Whether COLMAP runs here; panics when it must (`NGP_REQUIRE_COLMAP=1`).
fn has_colmap() -> bool {
    if tool_present("colmap", "help") {
        return true;
    }
    assert!(std::env::var("NGP_REQUIRE_COLMAP").is_err(), "NGP_REQUIRE_COLMAP is set but colmap is not on PATH");
    eprintln!("skipped: colmap is not on PATH (apt-get install colmap)");
    false
}

/// `n` photos of `w` x `h`: smooth noise, each image seeded by its index.
fn noise_photos(dir: &Path, n: u32, w: u32, h: u32) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..n {
        let mut state = 0x9e37_79b9_u32.wrapping_mul(i + 1);
        let img = image::RgbImage::from_fn(w, h, |_, _| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            image::Rgb([state as u8, (state >> 8) as u8, (state >> 16) as u8])
        });
        img.save(dir.join(format!("p{i:02}.png"))).unwrap();
    }
}

#[test]
fn bad_inputs_give_one_clear_error_and_no_scene() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("scene");
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert_clean_error(&ngp(&["process", s(&empty), "--out", s(&out)]), "no photos");
    let one = d.path().join("one");
    noise_photos(&one, 1, 16, 16);
    assert_clean_error(&ngp(&["process", s(&one), "--out", s(&out)]), "needs at least 3");
    assert_clean_error(&ngp(&["process", s(&one.join("p00.png")), "--out", s(&out)]), "is one photo");
    assert_clean_error(&ngp(&["process", s(&d.path().join("nothing")), "--out", s(&out)]), "does not exist");
    let three = d.path().join("three");
    noise_photos(&three, 3, 16, 16);
    let o = ngp(&["process", s(&three), "--out", s(&out), "--colmap", "/nonexistent/colmap"]);
    assert_clean_error(&o, "apt-get install colmap");
    // ngp train on bare photos says what to run.
    assert_clean_error(&ngp(&["train", s(&three), "--out", s(&d.path().join("run"))]), "ngp process");
    assert!(!out.exists());
    if !has_colmap() {
        return;
    }
    std::fs::write(three.join("p01.png"), b"not a png").unwrap();
    assert_clean_error(&ngp(&["process", s(&three), "--out", s(&out)]), "p01.png: cannot be read");
    if tool_present("ffmpeg", "-version") {
        let video = d.path().join("clip.mp4");
        std::fs::write(&video, b"not a video").unwrap();
        assert_clean_error(&ngp(&["process", s(&video), "--out", s(&out)]), "no video frames");
    }
    assert!(!out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "work folders left behind: {leftovers:?}");
}

#[test]
fn colmap_registering_nothing_fails_with_the_capture_table() {
    if !has_colmap() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let photos = d.path().join("noise");
    noise_photos(&photos, 4, 96, 96);
    let out = d.path().join("scene");
    let o = ngp(&["process", s(&photos), "--out", s(&out), "--quiet"]);
    assert_clean_error(&o, "registered 0 of 4 photos");
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("p03.png") && table.contains("COLMAP registered only 0 of 4"), "{table}");
    assert!(!out.exists(), "a failed run left a scene");
    assert!(d.path().join("scene.colmap.log").is_file(), "COLMAP's log is kept beside");
}

#[cfg(unix)]
#[test]
fn ctrl_c_stops_colmap_and_leaves_no_scene() {
    if !has_colmap() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let photos = d.path().join("noise");
    noise_photos(&photos, 40, 320, 320);
    let out = d.path().join("scene");
    let child = Command::new(env!("CARGO_BIN_EXE_ngp"))
        .args(["process", s(&photos), "--out", s(&out), "--quiet"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until COLMAP runs (its log exists in the work folder), then interrupt.
    let started = std::time::Instant::now();
    let work_log = || {
        std::fs::read_dir(d.path()).unwrap().filter_map(|e| e.ok()).any(|e| {
            e.file_name().to_string_lossy().starts_with(".scene.partial") && e.path().join("colmap.log").exists()
        })
    };
    while !work_log() && started.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(work_log(), "COLMAP never started");
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("nothing was written"), "{err}");
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().filter_map(|e| e.ok()).map(|e| e.file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("noise")], "left behind: {left:?}");
}

#[test]
fn check_a_video_picks_the_sharpest_frame_of_each_window() {
    if !tool_present("ffmpeg", "-version") {
        assert!(std::env::var("NGP_REQUIRE_COLMAP").is_err(), "CI installs ffmpeg");
        eprintln!("skipped: no ffmpeg");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let video = d.path().join("clip.mp4");
    // 30 frames of ffmpeg's test pattern, all blurred but frames 7, 17 and 27.
    let filter = "testsrc=duration=3:size=96x64:rate=10,boxblur=enable='not(eq(mod(n,10),7))':luma_radius=4";
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-f", "lavfi", "-i", filter, "-pix_fmt", "yuv420p", s(&video)])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = d.path().join("check.json");
    ok(&ngp(&["check", s(&video), "--frames", "3", "--json", s(&json)]));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v["report"]["images"].as_array().unwrap();
    let frames: Vec<u64> = rows.iter().map(|r| r["source_frame"].as_u64().unwrap()).collect();
    assert_eq!(frames.len(), 3, "{v}");
    // The one sharp frame of each window of 10.
    assert_eq!(frames, vec![7, 17, 27], "{v}");
}

#[test]
fn check_a_photo_folder_flags_the_blurred_photo() {
    let d = tempfile::tempdir().unwrap();
    let photos = d.path().join("photos");
    noise_photos(&photos, 5, 64, 64);
    // p02 blurred: every pixel the mean of its 5x5 block.
    let p = photos.join("p02.png");
    let img = image::open(&p).unwrap().to_rgb8();
    let blurred = image::imageops::blur(&img, 3.0);
    blurred.save(&p).unwrap();
    let json = d.path().join("check.json");
    let out = ok(&ngp(&["check", s(&photos), "--json", s(&json)]));
    assert!(out.contains("blurred") && out.contains("p02.png"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let w = &v["report"]["warnings"][0];
    assert_eq!(w["kind"], "blurred", "{v}");
    assert_eq!(w["images"], serde_json::json!(["p02.png"]), "{v}");
    assert_eq!(v["report"]["total"], 5);
}

/// A NeRF-synthetic camera file of 256 x 256 views: `n` cameras on three
/// quarters of a circle (radius, height) around the y axis (synth scenes
/// are y up), looking at the origin, in transforms_*.json's form.
fn orbit_cameras(path: &Path, n: usize, radius: f64, height: f64, fov: f64) {
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let unit = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    let frames: Vec<serde_json::Value> = (0..n)
        .map(|i| {
            let a = i as f64 / n as f64 * 0.75 * std::f64::consts::TAU;
            let pos = [radius * a.cos(), height, radius * a.sin()];
            let back = unit(pos);
            let right = unit(cross([0.0, 1.0, 0.0], back));
            let up = cross(back, right);
            let m: Vec<Vec<f64>> =
                (0..3).map(|r| vec![right[r], up[r], back[r], pos[r]]).chain([vec![0.0, 0.0, 0.0, 1.0]]).collect();
            serde_json::json!({ "file_path": format!("./orbit/{i:03}"), "transform_matrix": m })
        })
        .collect();
    let v = serde_json::json!({ "camera_angle_x": fov.to_radians(), "w": 256, "h": 256, "frames": frames });
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn an_orbit_video_of_a_trained_scene_gives_back_its_cameras() {
    if !has_colmap() || !tool_present("ffmpeg", "-version") {
        eprintln!("skipped: needs colmap and ffmpeg");
        return;
    }
    let d = tempfile::tempdir().unwrap();
    // A speckled tabletop (boxes on a plane): SIFT needs texture.
    let table = d.path().join("table");
    let synth = ["synth", "--boxes", "4", "--views", "40", "--width", "192", "--height", "192", "--speckle", "0.04"];
    ok(&ngp(&[&synth[..], &["--out", s(&table)]].concat()));
    let run = d.path().join("run");
    ok(&ngp(&["train", s(&table), "--steps", "400", "--out", s(&run), "--quiet", "--device", "cpu"]));
    let cams = d.path().join("orbit.json");
    orbit_cameras(&cams, 48, 3.0, 1.6, 45.0);
    let video = d.path().join("orbit.mp4");
    let snap = run.join("snapshot.ngp");
    let args =
        ["render", s(&snap), "--transforms", s(&cams), "--width", "256", "--height", "256", "--video", s(&video)];
    ok(&ngp(&[&args[..], &["--fps", "24", "--device", "cpu"]].concat()));
    let out = d.path().join("scene");
    let json = d.path().join("process.json");
    let stdout = ok(&ngp(&["process", s(&video), "--out", s(&out), "--frames", "24", "--json", s(&json), "--quiet"]));
    assert!(stdout.contains("sequential matching"), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let frames: Vec<u64> =
        v["report"]["images"].as_array().unwrap().iter().map(|i| i["source_frame"].as_u64().unwrap()).collect();
    // 24 windows of 2 frames each: one frame from each.
    assert_eq!(frames.len(), 24, "{frames:?}");
    assert!(frames.iter().enumerate().all(|(k, &f)| f / 2 == k as u64), "{frames:?}");
    let registered = v["report"]["registered"].as_u64().unwrap();
    assert!(registered >= 20, "only {registered} of 24 frames registered: {stdout}");
    let cmp = d.path().join("check.json");
    let stdout = ok(&ngp(&["check", s(&out), "--against", s(&cams), "--json", s(&cmp)]));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cmp).unwrap()).unwrap();
    let e = &v["against"]["errors"];
    let (rot, centre) = (e["median_rotation_deg"].as_f64().unwrap(), e["median_centre_pct"].as_f64().unwrap());
    // Stated tolerance: medians under 2 degrees and 3% of the cameras' spread.
    assert!(rot < 2.0 && centre < 3.0, "rotation {rot} deg, centre {centre}%: {stdout}");
    assert_eq!(v["against"]["matched"].as_u64().unwrap(), registered);
}
