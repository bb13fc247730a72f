//! End-to-end tests of `--device`: the image, NeRF and SDF commands on the
//! GPU (skipped without an adapter unless NGP_REQUIRE_GPU=1), the choice of
//! device, and `--device gpu` refused where the GPU path lacks a feature.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ngp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ngp")).args(args).output().expect("ngp runs")
}

fn asset(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets").join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn have_gpu() -> bool {
    if ngp::gpu::GpuContext::new(ngp::gpu::AdapterPolicy::AllowSoftware).is_ok() {
        return true;
    }
    assert!(!ngp::gpu::require_gpu(), "NGP_REQUIRE_GPU=1 but no GPU adapter");
    eprintln!("skipping: no GPU adapter");
    false
}

/// Whether the adapter the tests get is a software one (lavapipe).
fn software_adapter() -> bool {
    ngp::gpu::GpuContext::new(ngp::gpu::AdapterPolicy::AllowSoftware).is_ok_and(|c| c.info.is_software)
}

fn ok(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    out
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn image_train_render_and_bench_on_the_gpu() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = ngp(&[
        "train",
        s(&asset("pattern.png")),
        "--out",
        s(&out),
        "--steps",
        "30",
        "--batch",
        "4096",
        "--device",
        "gpu",
    ]);
    let stdout = ok(&o);
    assert!(stdout.contains("GPU: ") && stdout.contains("on the GPU"), "{stdout}");
    let psnr: f64 = stdout
        .split("PSNR of the full image ")
        .nth(1)
        .and_then(|r| r.split(" dB").next())
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no PSNR in {stdout}"));
    assert!(psnr > 18.0, "PSNR {psnr} after 30 GPU steps");
    // The GPU's snapshot renders the same on both devices (and with 16-bit storage).
    let snap = out.join("snapshot.ngp");
    let render = |dev: &str, extra: &[&str]| {
        let p = dir.path().join(format!("{dev}{}.exr", extra.len()));
        let mut args = vec!["render", s(&snap), "--out", s(&p), "--width", "96", "--device", dev];
        args.extend_from_slice(extra);
        ok(&ngp(&args));
        ngp::core::image_io::LinearImage::load(&p).unwrap()
    };
    let (g, c) = (render("gpu", &[]), render("cpu", &[]));
    assert_eq!((g.width, g.height), (96, 96));
    let same = ngp::core::image_io::psnr(&g.data, &c.data);
    assert!(same > 70.0, "GPU and CPU renders differ: PSNR {same} dB between them");
    if ngp::gpu::GpuContext::new(ngp::gpu::AdapterPolicy::AllowSoftware).unwrap().features.f16 {
        let h = render("gpu", &["--f16"]);
        let close = ngp::core::image_io::psnr(&h.data, &c.data);
        assert!(close > 40.0, "f16 render: PSNR {close} dB against the f32 CPU render");
    }
    // bench field on the GPU writes its figures, for both lattices.
    let json = dir.path().join("field.json");
    let o = ngp(&[
        "bench",
        "field",
        "--encoding",
        "hash,simplex",
        "--device",
        "gpu",
        "--batch",
        "512",
        "--seconds",
        "0.1",
        "--trials",
        "1",
        "--json",
        s(&json),
    ]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for (row, enc) in [(0, "hash"), (1, "simplex")] {
        assert_eq!(v[row]["encoding"].as_str(), Some(enc), "{v}");
        for k in ["gpu_train_samples_per_sec", "gpu_inference_samples_per_sec", "cpu_train_samples_per_sec"] {
            assert!(v[row][k].as_f64().is_some_and(|x| x > 0.0), "{k} in {v}");
        }
    }
}

/// `ngp bench image` runs through the one trainer handle: the same JSON
/// on both backends, the GPU's with its per-step counts (0 buffers and
/// bind groups created, 0 blocking waits, 1 submit) and each kernel's time
/// per step, the CPU's with neither.
#[test]
fn bench_image_writes_one_report_on_both_backends() {
    let dir = tempfile::tempdir().unwrap();
    let devices: &[&str] = if have_gpu() { &["cpu", "gpu"] } else { &["cpu"] };
    let image = asset("pattern.png");
    for dev in devices {
        let json = dir.path().join(format!("{dev}.json"));
        let args = ["bench", "image", s(&image), "--at", "0.2", "--batch", "1024", "--device", dev];
        ok(&ngp(&[&args[..], &["--json", s(&json)]].concat()));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let p = &v["points"][0];
        assert!(p["steps"].as_u64().is_some_and(|n| n > 0), "{dev}: {v}");
        for k in ["psnr_db", "psnr_srgb_db", "samples_per_sec"] {
            assert!(p[k].as_f64().is_some_and(|x| x > 0.0), "{dev}: {k} in {v}");
        }
        assert_eq!(v["batch"], 1024, "{dev}: {v}");
        let per = &v["per_step"];
        if *dev == "gpu" {
            assert!(v["device"].as_str().unwrap().starts_with("the GPU"), "{v}");
            for (k, want) in [("buffers_created", 0.0), ("bind_groups_created", 0.0), ("blocking_waits", 0.0)] {
                assert_eq!(per[k].as_f64(), Some(want), "{k} in {v}");
            }
            assert_eq!(per["submits"].as_f64(), Some(1.0), "{v}");
            // Each kernel's GPU time per step (timestamp queries; lavapipe has them).
            let k = &v["per_kernel"];
            if !k.is_null() {
                let kernels = k["kernels"].as_array().unwrap();
                assert!(kernels.iter().any(|e| e["name"] == "adam"), "{k}");
                let share: f64 = kernels.iter().map(|e| e["share"].as_f64().unwrap()).sum();
                assert!((share - 1.0).abs() < 1e-6 && k["total_ms"].as_f64().unwrap() > 0.0, "{k}");
            }
        } else {
            assert!(v["device"].as_str().unwrap().starts_with("the CPU") && per.is_null(), "{v}");
            assert!(v["per_kernel"].is_null(), "{v}");
        }
    }
}

#[test]
fn device_cpu_stays_on_the_cpu_and_gpu_refuses_what_it_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let o = ngp(&[
        "train",
        s(&asset("pattern.png")),
        "--out",
        s(dir.path()),
        "--steps",
        "2",
        "--batch",
        "1024",
        "--device",
        "cpu",
    ]);
    let stdout = ok(&o);
    assert!(stdout.contains("on the CPU") && !stdout.contains("GPU: "), "{stdout}");
    // Every training option runs on the GPU; a command without a GPU path is refused by name.
    let n = dir.path().join("n");
    let o = ngp(&["synth", "--mesh", s(&asset("knot.obj")), "--out", s(&n), "--device", "gpu"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("Synthetic rendering does not run on the GPU"), "{err}");
    assert!(!n.exists(), "a refused run wrote its folder");
    assert!(!err.contains("panicked"), "{err}");
    let o = ngp(&["train", s(&asset("pattern.png")), "--out", s(dir.path()), "--device", "tpu"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("tpu"));
}

/// The proposal sampler (two levels) trains on the GPU through the CLI,
/// with its closing view; `eval --device gpu` of its snapshot renders on
/// the GPU and agrees with `--device cpu` (mean PSNR within 0.05 dB).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn proposal_sampler_trains_on_the_gpu() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (out, scene) = (dir.path().join("p"), asset("scene"));
    let mut args = vec!["train", s(&scene), "--out", s(&out), "--steps", "6", "--rays-per-step", "256"];
    args.extend(["--sampler", "proposal", "--samples", "16,16", "--proposal-b", "8", "--device", "gpu"]);
    let stdout = ok(&ngp(&args));
    assert!(stdout.contains("training on the GPU"), "{stdout}");
    let snap = out.join("snapshot.ngp");
    assert!(snap.exists(), "{stdout}");
    let eval = |dev: &str| {
        let json = dir.path().join(format!("eval_{dev}.json"));
        ok(&ngp(&["eval", s(&snap), s(&scene), "--views", "1", "--json", s(&json), "--device", dev]));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        v["mean_psnr"].as_f64().filter(|p| p.is_finite() && *p > 0.0).unwrap_or_else(|| panic!("{v}"))
    };
    let (eg, ec) = (eval("gpu"), eval("cpu"));
    assert!((eg - ec).abs() < 0.05, "eval on the GPU {eg} dB vs the CPU {ec} dB");
}

/// A diverging run on the GPU stops within a few steps (the loss is read
/// back every `DIVERGENCE_CHECK_EVERY` steps), as on the CPU.
#[test]
fn gpu_divergence_stops_training_with_one_error() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let img = asset("pattern.png");
    let args = ["train", s(&img), "--out", s(&out), "--steps", "200", "--batch", "1024", "--lr", "1e30"];
    let o = ngp(&[&args[..], &["--device", "gpu"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with("error: training diverged at step ") && lines[0].contains("lower learning rate"),
        "{err}"
    );
    let step: u32 = lines[0].split("at step ").nth(1).unwrap().split(':').next().unwrap().parse().unwrap();
    assert!(step <= 2 * ngp::core::train::DIVERGENCE_CHECK_EVERY, "caught at step {step}");
    assert!(!out.exists(), "{out:?} left behind");
}

#[test]
fn wgpu_adapter_name_is_honoured() {
    let dir = tempfile::tempdir().unwrap();
    let run = |device: &str| {
        Command::new(env!("CARGO_BIN_EXE_ngp"))
            .args(["train", s(&asset("pattern.png")), "--out", s(dir.path()), "--steps", "1", "--batch", "256"])
            .args(["--device", device])
            .env("WGPU_ADAPTER_NAME", "no-such-adapter-xyz")
            .output()
            .expect("ngp runs")
    };
    let o = run("gpu");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    // One error line: the adapter probing adds none of its own (no OpenGL
    // probe, whose EGL/Wayland loader prints "error: XDG_RUNTIME_DIR ...").
    let lines: Vec<&str> = err.lines().filter(|l| l.to_lowercase().starts_with("error")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("WGPU_ADAPTER_NAME") && lines[0].contains("no-such-adapter-xyz"), "{err}");
    // auto falls back to the CPU.
    let stdout = ok(&run("auto"));
    assert!(stdout.contains("on the CPU"), "{stdout}");
}

/// `ngp export --device gpu` and `--device cpu` of `snap` at 32^3 write
/// meshes whose vertex and triangle counts agree within 1% (+2: a grid
/// value within rounding of the surface may flip a cell); `--f16` is refused.
fn assert_exports_agree(snap: &Path, dir: &Path, extra: &[&str]) {
    let export = |dev: &str| {
        let mesh = dir.join(format!("mesh_{dev}.obj"));
        let mut args = vec!["export", s(snap), "--mesh", s(&mesh), "--resolution", "32", "--device", dev];
        args.extend_from_slice(extra);
        let out = ok(&ngp(&args));
        assert!(out.contains(&format!("the field on the {}", dev.to_uppercase())), "{out}");
        let text = std::fs::read_to_string(&mesh).unwrap();
        let count = |p: &str| text.lines().filter(|l| l.starts_with(p)).count();
        (count("v "), count("f "))
    };
    let (g, c) = (export("gpu"), export("cpu"));
    assert!(c.1 > 50, "the CPU's mesh has {} triangles", c.1);
    let near = |a: usize, b: usize| a.abs_diff(b) <= 2 + b / 100;
    assert!(near(g.0, c.0) && near(g.1, c.1), "GPU mesh {g:?} vs CPU {c:?} (vertices, triangles)");
    let o = ngp(&["export", s(snap), "--mesh", s(&dir.join("h.obj")), "--device", "gpu", "--f16"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--f16") && !dir.join("h.obj").exists(), "{err}");
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn sdf_training_on_the_gpu_writes_a_snapshot_the_cpu_renders() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let knot = asset("knot.obj");
    let o =
        ngp(&["train", s(&knot), "--out", s(&out), "--steps", "20", "--batch", "2048", "--device", "gpu", "--quiet"]);
    let text = ok(&o);
    assert!(text.contains("on the GPU") && text.contains("IoU"), "{text}");
    let snap = out.join("snapshot.ngp");
    assert_exports_agree(&snap, dir.path(), &[]);
    // Its views render on the GPU (the CPU's tracer over the device's distances) as on the CPU.
    let views = |d: &str| {
        let v = dir.path().join(d);
        let text = ok(&ngp(&["render", s(&snap), "--orbit", "2", "--width", "64", "--out", s(&v), "--device", d]));
        assert_eq!(text.contains("GPU: "), d == "gpu", "{text}");
        image::open(v.join("0001.png")).unwrap().to_rgb8()
    };
    let (g, c) = (views("gpu"), views("cpu"));
    let off = g.pixels().zip(c.pixels()).filter(|(a, b)| (0..3).any(|k| a[k].abs_diff(b[k]) > 3)).count();
    assert!(off <= 20, "{off} of 4096 pixels differ between the GPU's and the CPU's render");
    // The Eikonal term trains on the GPU too.
    let e_out = dir.path().join("e");
    let mut args = vec!["train", s(&knot), "--out", s(&e_out), "--steps", "10", "--eikonal", "0.1"];
    args.extend(["--device", "gpu", "--quiet"]);
    let text = ok(&ngp(&args));
    assert!(text.contains("on the GPU") && dir.path().join("e/snapshot.ngp").exists(), "{text}");
}

/// NeRF on the GPU end to end: `train DIR --device gpu` learns the bundled
/// scene and writes a snapshot; `render` and `eval` of it on the GPU agree
/// with the CPU's.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn nerf_train_render_and_eval_on_the_gpu() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o =
        ngp(&["train", s(&asset("scene")), "--out", s(&out), "--steps", "24", "--batch", "4096", "--device", "gpu"]);
    let stdout = ok(&o);
    assert!(stdout.contains("training on the GPU"), "{stdout}");
    let psnr = |text: &str, key: &str| -> f64 {
        text.split(key)
            .nth(1)
            .and_then(|r| r.split(" dB").next())
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("no {key:?} in {text}"))
    };
    let view = psnr(&stdout, "): PSNR ");
    let snap = out.join("snapshot.ngp");
    assert!(snap.exists() && view > 9.0, "{stdout}");
    let render = |dev: &str, extra: &[&str]| {
        let p = dir.path().join(format!("{dev}{}", extra.len()));
        let mut args = vec!["render", s(&snap), "--orbit", "1", "--width", "40", "--height", "40", "--out", s(&p)];
        args.extend_from_slice(&["--device", dev]);
        args.extend_from_slice(extra);
        ok(&ngp(&args));
        ngp::core::image_io::LinearImage::load(&p.join("orbit_000.png")).unwrap()
    };
    let (g, c) = (render("gpu", &[]), render("cpu", &[]));
    assert_eq!((g.width, g.height), (40, 40));
    let same = ngp::core::image_io::psnr(&g.data, &c.data);
    assert!(same > 40.0, "GPU and CPU renders of the snapshot differ: {same} dB");
    if ngp::gpu::GpuContext::new(ngp::gpu::AdapterPolicy::AllowSoftware).unwrap().features.f16 {
        let h = render("gpu", &["--f16"]);
        let close = ngp::core::image_io::psnr(&h.data, &c.data);
        assert!(close > 30.0, "f16 render: {close} dB against the f32 CPU render");
    }
    // NeRF training runs in f32: --f16 is refused with the reason.
    let o = ngp(&["train", s(&asset("scene")), "--out", s(&dir.path().join("f16")), "--f16", "--device", "gpu"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--f16") && !err.contains("panicked"), "{err}");
    let eval = |dev: &str| {
        let o = ngp(&["eval", s(&snap), s(&asset("scene")), "--views", "1", "--device", dev]);
        psnr(&ok(&o), "views: PSNR ")
    };
    let (eg, ec) = (eval("gpu"), eval("cpu"));
    assert!((eg - ec).abs() < 0.05, "eval PSNR on the GPU {eg} vs the CPU {ec}");
    assert_exports_agree(&snap, dir.path(), &["--threshold", "1"]);
    // Point clouds from two training views: the same points on both paths.
    let points = |dev: &str| {
        let json = dir.path().join(format!("points_{dev}.json"));
        let ply = dir.path().join(format!("points_{dev}.ply"));
        ok(&ngp(&["export", s(&snap), "--points", s(&ply), "--views", "2", "--json", s(&json), "--device", dev]));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        (v["points"].as_u64().unwrap(), v["device"].as_str().unwrap().to_string())
    };
    let (pg, pc) = (points("gpu"), points("cpu"));
    assert_eq!((pg.1.as_str(), pc.1.as_str()), ("gpu", "cpu"));
    assert!(pc.0 > 100 && pg.0.abs_diff(pc.0) <= 2 + pc.0 / 100, "GPU {} vs CPU {} points", pg.0, pc.0);
    // bench view: the viewer's interactive rendering on both paths.
    for dev in ["gpu", "cpu"] {
        let json = dir.path().join(format!("view_{dev}.json"));
        let args = ["bench", "view", s(&snap), "--size", "40x30", "--frames", "2", "--device", dev, "--json", s(&json)];
        ok(&ngp(&args));
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let num = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
        assert_eq!((num("width"), num("height"), num("frames")), (40.0, 30.0, 2.0), "{v}");
        assert!(num("ms_median") > 0.0 && num("samples_per_ray") > 0.0, "{v}");
        assert!(v["device"].as_str().unwrap().starts_with(&dev.to_uppercase()), "{v}");
    }
}

/// The uniform sampler, contraction and the distortion loss train on the
/// GPU; `ngp ablate --device gpu` fills the four rows on the device (row
/// A only on a hardware GPU).
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn uniform_sampler_contraction_distortion_and_the_ablation_on_the_gpu() {
    if !have_gpu() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (out, bundled, knot, abl_dir) =
        (dir.path().join("u"), asset("scene"), asset("knot.obj"), dir.path().join("abl"));
    let mut args = vec!["train", s(&bundled), "--out", s(&out), "--steps", "20", "--rays-per-step", "512"];
    args.extend(["--sampler", "uniform", "--samples", "32", "--contract", "--distortion", "0.01", "--device", "gpu"]);
    let stdout = ok(&ngp(&args));
    assert!(stdout.contains("training on the GPU"), "{stdout}");
    assert!(out.join("snapshot.ngp").exists(), "{stdout}");
    let scene = dir.path().join("synth");
    let synth = ["synth", "--mesh", s(&knot), "--views", "8", "--width", "32", "--height", "32"];
    ok(&ngp(&[&synth[..], &["--test-every", "4", "--out", s(&scene)]].concat()));
    let md = dir.path().join("ablation.md");
    let abl = |rows: &str| {
        let mut a = vec!["ablate", s(&scene), "--out", s(&abl_dir), "--rays", "256", "--steps", "4"];
        a.extend(["--rows", rows, "--max-resolution", "64", "--markdown", s(&md), "--device", "gpu"]);
        ngp(&a)
    };
    // Row A (the proposal sampler) too on a hardware GPU; on a software
    // adapter it would take this test past 10 minutes, and
    // `proposal_sampler_trains_on_the_gpu` trains it on the device instead.
    let all = !software_adapter();
    ok(&abl(if all { "A,B,C,D" } else { "B,C,D" }));
    let table = std::fs::read_to_string(&md).unwrap();
    let rows: Vec<&str> =
        table.lines().filter(|l| ["| A ", "| B ", "| C ", "| D "].iter().any(|k| l.starts_with(k))).collect();
    assert_eq!(rows.len(), if all { 4 } else { 3 }, "{table}");
    for r in &rows {
        assert!(r.contains("| GPU ") && r.contains(" GiB ") && r.contains(" dB ") && !r.contains("NaN"), "{table}");
    }
    let uniform = if all {
        assert!(rows[0].ends_with("| 32.0 |"), "row A: 32 fine evaluations: {table}");
        &rows[1..]
    } else {
        &rows[..]
    };
    assert!(
        uniform[0].ends_with("| 64.0 |") && uniform[1].ends_with("| 64.0 |"),
        "uniform rows: 64 evaluations: {table}"
    );
}

/// The seed's single network end to end on the GPU: `train --network
/// single --device gpu` writes a snapshot; `eval` of it on the GPU agrees
/// with the CPU's (PSNR within 0.05 dB) and `export --device gpu` with the
/// CPU's mesh.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn single_network_trains_evaluates_and_exports_on_the_gpu() {
    if !have_gpu() {
        return;
    }
    if software_adapter() {
        // On lavapipe the single network's first occupancy-grid update ran
        // for over 20 minutes (docs/BENCHMARKS.md); the library's parity
        // tests cover its training, render and export there.
        eprintln!("skipping: the single network end to end needs a hardware GPU");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("single");
    let small = dir.path().join("small.json");
    let grid = r#"{"encoding": {"otype": "HashGrid", "n_levels": 8, "n_features_per_level": 2, "log2_hashmap_size": 15, "base_resolution": 16, "per_level_scale": 1.5}}"#;
    std::fs::write(&small, grid).unwrap();
    let scene = asset("scene");
    let mut args = vec!["train", s(&scene), "--out", s(&out), "--steps", "16", "--batch", "4096"];
    args.extend(["--config", s(&small), "--network", "single", "--device", "gpu"]);
    let stdout = ok(&ngp(&args));
    assert!(stdout.contains("training on the GPU"), "{stdout}");
    let snap = out.join("snapshot.ngp");
    assert!(snap.exists(), "{stdout}");
    let eval = |dev: &str| {
        let o = ngp(&["eval", s(&snap), s(&asset("scene")), "--views", "1", "--device", dev]);
        let text = ok(&o);
        text.split("views: PSNR ")
            .nth(1)
            .and_then(|r| r.split(" dB").next())
            .and_then(|v| v.trim().parse::<f64>().ok())
            .unwrap_or_else(|| panic!("no PSNR in {text}"))
    };
    let (eg, ec) = (eval("gpu"), eval("cpu"));
    assert!((eg - ec).abs() < 0.05, "eval PSNR on the GPU {eg} vs the CPU {ec}");
    assert_exports_agree(&snap, dir.path(), &["--threshold", "1"]);
}
