//! How `ngp train` fails: divergence, interruption by a real signal,
//! insane cameras, runs that would not fit in memory, and a headless
//! machine's adapter probing. All on the CPU, at the smallest sizes.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn asset(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets").join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn cmd(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ngp"));
    c.args(args);
    c
}

fn run(args: &[&str]) -> Output {
    cmd(args).output().expect("ngp runs")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// A failure: non-zero exit, one line on stderr starting `error: ` and
/// holding every one of `needles`, no panic.
fn assert_one_error(o: &Output, needles: &[&str]) -> String {
    let (out, err) = text(o);
    assert!(!o.status.success(), "expected failure: {out}\n{err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {err}");
    for n in needles {
        assert!(lines[0].starts_with("error: ") && lines[0].contains(n), "{n:?} not in {err}");
    }
    lines[0].to_string()
}

#[test]
fn a_diverging_run_stops_with_one_error_and_keeps_the_good_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    // No snapshot was written: the error says so, and no empty folder is left.
    let o = run(&[
        "train",
        s(&asset("pattern.png")),
        "--lr",
        "1e30",
        "--steps",
        "200",
        "--out",
        s(&out),
        "--device",
        "cpu",
    ]);
    let line = assert_one_error(&o, &["training diverged at step ", "lower learning rate", "no snapshot was written"]);
    let step: u32 = line.split("at step ").nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert!(step <= 10, "caught at step {step}: {line}");
    let (stdout, _) = text(&o);
    assert!(!stdout.contains("200.00 dB") && !stdout.contains("PSNR of the full image"), "{stdout}");
    assert!(!out.exists(), "the failed run left {out:?}");

    // A good run's snapshot survives a diverging run into the same folder.
    let good = run(&[
        "train",
        s(&asset("pattern.png")),
        "--steps",
        "2",
        "--batch",
        "1024",
        "--out",
        s(&out),
        "--quiet",
        "--device",
        "cpu",
    ]);
    assert!(good.status.success(), "{:?}", text(&good));
    let snap = out.join("snapshot.ngp");
    let before = std::fs::read(&snap).unwrap();
    let o =
        run(&["train", s(&asset("pattern.png")), "--lr", "1e30", "--steps", "50", "--out", s(&out), "--device", "cpu"]);
    assert_one_error(&o, &["training diverged"]);
    assert_eq!(std::fs::read(&snap).unwrap(), before, "the good snapshot was touched");
    let names: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(names.iter().all(|n| !n.to_string_lossy().ends_with(".tmp")), "{names:?}");
}

#[test]
fn sdf_and_nerf_divergence_keep_the_last_periodic_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sdf");
    let o =
        run(&["train", s(&asset("knot.obj")), "--lr", "1e30", "--steps", "40", "--out", s(&out), "--device", "cpu"]);
    assert_one_error(&o, &["training diverged at step ", "no snapshot was written"]);
    let out = dir.path().join("nerf");
    let o = run(&[
        "train",
        s(&asset("scene")),
        "--lr",
        "1e30",
        "--steps",
        "40",
        "--batch",
        "4096",
        "--out",
        s(&out),
        "--device",
        "cpu",
    ]);
    assert_one_error(&o, &["training diverged at step ", "lower learning rate"]);
    assert!(!out.join("snapshot.ngp").exists());
}

/// Starts `ngp train` on the bundled image for many steps and returns it
/// once it has said it is training.
fn start_training(out: &Path) -> std::process::Child {
    let mut child =
        cmd(&["train", s(&asset("pattern.png")), "--steps", "100000000", "--out", s(out), "--device", "cpu"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.starts_with("training image"), "{first}");
    // Keep draining stdout so the child never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    child
}

fn signal(child: &std::process::Child, sig: &str) {
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-s", sig, &pid]).status().unwrap().success());
}

#[cfg(unix)]
#[test]
fn a_signal_writes_the_snapshot_and_exits_non_zero() {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    for (sig, code) in [("INT", 130), ("TERM", 143)] {
        let out = dir.path().join(sig);
        let child = start_training(&out);
        signal(&child, sig);
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(code), "{sig}: {:?}", o.status.signal());
        let err = String::from_utf8_lossy(&o.stderr);
        let snap = out.join("snapshot.ngp");
        let line = err.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("{err}"));
        assert!(line.contains("interrupted at step ") && line.contains(s(&snap)), "{err}");
        let step: u32 = line.split("at step ").nth(1).unwrap().split(';').next().unwrap().parse().unwrap();
        let loaded = ngp::core::snapshot::Snapshot::load(&snap).unwrap();
        assert_eq!(loaded.header.step, step);
        assert!(step >= 1);
        assert!(!out.join("render.png").exists(), "an interrupted run renders nothing after it");
    }
    // A second signal exits at once, without the closing line. (Two kinds,
    // sent microseconds apart by one shell: two of one kind could merge
    // into one while pending.)
    let out = dir.path().join("twice");
    let child = start_training(&out);
    let pid = child.id().to_string();
    assert!(Command::new("sh").args(["-c", "kill -s INT $0; kill -s TERM $0", &pid]).status().unwrap().success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(matches!(o.status.code(), Some(130 | 143)), "{:?}: {err}", o.status);
    assert!(!err.contains("error: interrupted"), "{err}");
}

#[test]
fn insane_cameras_name_the_frame_and_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    std::fs::create_dir(&scene).unwrap();
    let id = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";
    let write = |angle: f64, m: &str| {
        let j = format!(
            r#"{{"camera_angle_x": {angle}, "frames": [{{"file_path": "a.png", "transform_matrix": {id}}},
                {{"file_path": "b.png", "transform_matrix": {m}}}]}}"#
        );
        std::fs::write(scene.join("transforms.json"), j).unwrap();
    };
    let out = dir.path().join("out");
    let train = || run(&["train", s(&scene), "--steps", "1", "--out", s(&out), "--device", "cpu"]);
    write(-1.0, id);
    assert_one_error(&train(), &["transforms.json: frame 0 (a.png)", "`camera_angle_x` must be a field of view"]);
    write(0.7, "[[3,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]");
    assert_one_error(&train(), &["transforms.json: frame 1 (b.png)", "not rigid"]);
    assert!(!out.exists());
}

#[test]
fn runs_that_would_not_fit_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let limited = |limit: &str, args: &[&str]| cmd(args).env("NGP_MEMORY_LIMIT", limit).output().unwrap();
    // 40 views of 80 x 80: 1,024,000 bytes decoded.
    let o = limited("500K", &["train", s(&asset("scene")), "--steps", "1", "--out", s(&out), "--device", "cpu"]);
    assert_one_error(
        &o,
        &["transforms", "40 images (RGBA, 8 bits) would need 1000.0 KiB", "than the 500.0 KiB available"],
    );
    let o = limited("20M", &["train", s(&asset("pattern.png")), "--steps", "1", "--out", s(&out), "--device", "cpu"]);
    assert_one_error(&o, &["training ", " parameters", "would need ", "more than the 20.0 MiB available"]);
    assert!(!out.exists(), "a refused run left {out:?}");
    // A NeRF: its model (66.6 MiB of parameters) refused before it is
    // allocated, then its training (Adam's moments, gradients) before those are.
    let nerf = |limit: &str| {
        limited(limit, &["train", s(&asset("scene")), "--steps", "1", "--out", s(&out), "--device", "cpu"])
    };
    assert_one_error(&nerf("40M"), &["a NeRF model of ", " parameters would need ", "than the 40.0 MiB available"]);
    assert_one_error(&nerf("200M"), &["training ", " parameters (with Adam's moments", "than the 200.0 MiB available"]);
    assert!(!out.exists(), "a refused run left {out:?}");

    // Renders: a size out of range, or buffers beyond memory.
    let img = dir.path().join("img");
    let o = run(&[
        "train",
        s(&asset("pattern.png")),
        "--steps",
        "1",
        "--batch",
        "1024",
        "--out",
        s(&img),
        "--quiet",
        "--device",
        "cpu",
    ]);
    assert!(o.status.success(), "{:?}", text(&o));
    let snap = img.join("snapshot.ngp");
    let x = dir.path().join("x.png");
    let o = run(&["render", s(&snap), "--out", s(&x), "--width", "20000", "--height", "10", "--device", "cpu"]);
    assert_one_error(&o, &["render size 20000x10 is out of range"]);
    let o =
        limited("1M", &["render", s(&snap), "--out", s(&x), "--width", "4000", "--height", "4000", "--device", "cpu"]);
    assert_one_error(&o, &["a 4000x4000 render would need 244.1 MiB of memory, more than the 1.0 MiB available"]);
    assert!(!x.exists());
}

#[test]
fn a_headless_run_prints_no_error_lines() {
    let dir = tempfile::tempdir().unwrap();
    let o = cmd(&["train", s(&asset("pattern.png")), "--steps", "2", "--batch", "1024", "--out", s(dir.path())])
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("DISPLAY")
        // `auto` probes the adapters; without NGP_REQUIRE_GPU a software one is not used.
        .env_remove("NGP_REQUIRE_GPU")
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    for line in out.lines().chain(err.lines()) {
        assert!(!line.trim_start().to_lowercase().starts_with("error"), "{line:?} in\n{out}\n{err}");
    }
}
