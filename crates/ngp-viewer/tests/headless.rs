//! Headless viewer runs under Xvfb (software Vulkan via lavapipe): the
//! window starts, trains / renders, and writes a screenshot we look at.
//! Skips with a message when `xvfb-run` is missing, unless NGP_REQUIRE_GPU=1.

use std::path::{Path, PathBuf};
use std::process::Command;

const W: u32 = 800;
const H: u32 = 500;
/// The side panel's width in points (the view is to its right).
const PANEL: u32 = 330;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn have_xvfb() -> bool {
    let ok = Command::new("sh").args(["-c", "command -v xvfb-run"]).output().is_ok_and(|o| o.status.success());
    if !ok {
        if std::env::var("NGP_REQUIRE_GPU").is_ok_and(|v| v == "1") {
            panic!("xvfb-run is missing and NGP_REQUIRE_GPU=1");
        }
        eprintln!("skipping: xvfb-run not found (install xvfb)");
    }
    ok
}

/// Runs the viewer with `args` (on the CPU path unless they name a
/// `--device`) and returns the screenshot.
fn run(args: &[&str], shot: &Path) -> image::RgbaImage {
    let runtime = tempfile::tempdir().unwrap();
    let device: &[&str] = if args.contains(&"--device") { &[] } else { &["--device", "cpu"] };
    let out = Command::new("xvfb-run")
        .arg("-a")
        .arg(env!("CARGO_BIN_EXE_ngp-viewer"))
        .args(args)
        .args(device)
        .arg("--screenshot")
        .arg(shot)
        .args(["--exit", "--hide-frustums", "--timeout", "400", "--size", &format!("{W}x{H}")])
        .current_dir(repo())
        .env("XDG_RUNTIME_DIR", runtime.path())
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("run xvfb-run");
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "viewer failed: {log}");
    image::open(shot).unwrap_or_else(|e| panic!("no screenshot ({e}): {log}")).to_rgba8()
}

/// (standard deviation of luma, distinct colours) over the view, right of the panel.
fn view_stats(img: &image::RgbaImage) -> (f64, usize) {
    let mut luma = Vec::new();
    let mut colours = std::collections::HashSet::new();
    for y in (10..img.height() - 10).step_by(2) {
        for x in (PANEL + 10..img.width() - 10).step_by(2) {
            let p = img.get_pixel(x, y).0;
            luma.push((p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0);
            colours.insert([p[0], p[1], p[2]]);
        }
    }
    let m = luma.iter().sum::<f64>() / luma.len() as f64;
    ((luma.iter().map(|l| (l - m) * (l - m)).sum::<f64>() / luma.len() as f64).sqrt(), colours.len())
}

#[test]
fn trains_the_bundled_scene_and_screenshots_it() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let shot = d.path().join("shot.png");
    let img = run(&["assets/scene", "--after-steps", "3", "--preview", "96"], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    eprintln!("view: luma std {std:.2}, {colours} colours");
    // A trained-for-a-few-steps NeRF is a blurry blob, but not a flat image.
    assert!(std > 2.0 && colours > 100, "the view looks blank: std {std}, {colours} colours");
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn renders_an_image_snapshot() {
    if !have_xvfb() {
        return;
    }
    use ngp::core::image_trainer::ImageTrainer;
    let d = tempfile::tempdir().unwrap();
    let target = ngp::core::image_io::LinearImage::load(&repo().join("assets/pattern.png")).unwrap();
    let mut t = ImageTrainer::new(Default::default(), target, 0).unwrap();
    for _ in 0..30 {
        t.step();
    }
    let snap = d.path().join("image.ngp");
    t.model.to_snapshot(None).save(&snap).unwrap();
    let shot = d.path().join("shot.png");
    let img = run(&[snap.to_str().unwrap()], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    eprintln!("view: luma std {std:.2}, {colours} colours");
    assert!(std > 10.0 && colours > 100, "the view looks blank: std {std}, {colours} colours");
}

#[test]
fn a_bad_snapshot_shows_an_error_in_the_window() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("corrupt.ngp");
    std::fs::write(&bad, b"NGPSNAP\0not a snapshot").unwrap();
    let shot = d.path().join("shot.png");
    let img = run(&[bad.to_str().unwrap()], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    // The error line is drawn in the panel in red (255, 90, 90).
    let red = (0..H)
        .flat_map(|y| (0..PANEL).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = img.get_pixel(x, y).0;
            p[0] > 180 && p[1] < 120 && p[2] < 120
        })
        .count();
    assert!(red > 50, "no error text in the window ({red} red pixels)");
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn error_view_on_a_training_camera() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let shot = d.path().join("shot.png");
    let args = ["assets/scene", "--after-steps", "3", "--preview", "96", "--training-view", "2", "--mode", "error"];
    let img = run(&args, &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    eprintln!("error view: luma std {std:.2}, {colours} colours");
    assert!(std > 2.0 && colours > 20, "the error view looks blank: std {std}, {colours} colours");
}

#[test]
fn renders_an_sdf_snapshot_with_normals() {
    if !have_xvfb() {
        return;
    }
    use ngp::core::sdf::SdfTrainer;
    let d = tempfile::tempdir().unwrap();
    let mesh = ngp::core::mesh::Mesh::load(&repo().join("assets/knot.obj")).unwrap();
    let mut t = SdfTrainer::new(Default::default(), &mesh, 0).unwrap();
    for _ in 0..20 {
        t.step();
    }
    let snap = d.path().join("sdf.ngp");
    t.model.to_snapshot(None).save(&snap).unwrap();
    let shot = d.path().join("shot.png");
    let img = run(&[snap.to_str().unwrap(), "--mode", "normals"], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    eprintln!("sdf normals view: luma std {std:.2}, {colours} colours");
    assert!(std > 2.0 && colours > 20, "the SDF view looks blank: std {std}, {colours} colours");
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn occupancy_grid_view_of_the_bundled_scene() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let shot = d.path().join("shot.png");
    // Past the second grid update (step 16), so the grid has pruned empty space.
    let img = run(&["assets/scene", "--after-steps", "20", "--preview", "96", "--mode", "occupancy"], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    // Rays that meet no occupied cell are black; lit cell faces are not.
    let (mut black, mut lit, mut n) = (0usize, 0usize, 0usize);
    for y in (10..H - 10).step_by(2) {
        for x in (PANEL + 10..W - 10).step_by(2) {
            let p = img.get_pixel(x, y).0;
            n += 1;
            black += (p[0] < 4 && p[1] < 4 && p[2] < 4) as usize;
            lit += (p[0] as u32 + p[1] as u32 + p[2] as u32 > 120) as usize;
        }
    }
    eprintln!("occupancy view: luma std {std:.2}, {colours} colours, {black}/{n} black, {lit}/{n} lit");
    assert!(std > 2.0 && colours > 20, "the occupancy view looks blank: std {std}, {colours} colours");
    assert!(black > n / 20 && lit > n / 50, "no empty space or no occupied cells: {black} black, {lit} lit of {n}");
}

/// A NeRF snapshot of the bundled scene trained for `steps` CPU steps
/// (with the proposal sampler when `proposal`, else the occupancy grid).
fn nerf_snapshot(dir: &Path, steps: u32, proposal: bool) -> PathBuf {
    use ngp::core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
    use ngp::core::nerf::sampler::Sampler;
    use ngp::core::nerf::scene::Scene;
    use ngp::core::nerf::trainer::NerfTrainer;
    let scene = Scene::load(&repo().join("assets/scene"), "train").unwrap();
    let frame = SceneFrame::of(&scene);
    let mut cfg = NerfConfig::for_aabb_scale(scene.aabb_scale);
    if proposal {
        cfg.sampler = Sampler::Proposal(Default::default());
        cfg.rays_per_step = Some(1024);
    }
    let model = NerfModel::new(cfg, frame, 0).unwrap();
    let mut t = NerfTrainer::new(model, scene, 0).unwrap();
    for _ in 0..steps {
        t.step();
    }
    let path = dir.join("nerf.ngp");
    t.model.to_snapshot(None).save(&path).unwrap();
    path
}

/// PSNR between two screenshots over the view (right of the panel).
fn view_psnr(a: &image::RgbaImage, b: &image::RgbaImage) -> f64 {
    let (mut se, mut n) = (0f64, 0usize);
    for y in 10..H - 10 {
        for x in PANEL + 10..W - 10 {
            let (p, q) = (a.get_pixel(x, y).0, b.get_pixel(x, y).0);
            for k in 0..3 {
                se += (p[k] as f64 - q[k] as f64).powi(2);
                n += 1;
            }
        }
    }
    10.0 * (255f64.powi(2) / (se / n as f64).max(1e-9)).log10()
}

/// The GPU path (`--device gpu`: lavapipe here) shares the window's wgpu
/// device, renders a NeRF snapshot into a display image on it and draws
/// that with an egui_wgpu paint callback; the screenshot matches the CPU
/// path's (rendered on the CPU, uploaded into a texture). Small renders
/// (--render-scale): lavapipe runs the NeRF kernels slowly.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn gpu_view_of_a_nerf_snapshot_matches_the_cpu_view() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let snap = nerf_snapshot(d.path(), 40, false);
    let snap = snap.to_str().unwrap();
    let shot = |device: &str| {
        let path = d.path().join(format!("{device}.png"));
        run(&[snap, "--device", device, "--render-scale", "0.25"], &path)
    };
    let (cpu, gpu) = (shot("cpu"), shot("gpu"));
    assert_eq!((gpu.width(), gpu.height()), (W, H));
    let (std, colours) = view_stats(&gpu);
    let psnr = view_psnr(&cpu, &gpu);
    eprintln!("GPU view: luma std {std:.2}, {colours} colours; {psnr:.2} dB against the CPU view");
    assert!(std > 10.0 && colours > 100, "the GPU view looks blank: std {std}, {colours} colours");
    assert!(psnr > 30.0, "the GPU and CPU views differ: {psnr:.2} dB");
}

/// A NeRF scene trains on the GPU path's device and the preview shows it.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn trains_the_bundled_scene_on_the_gpu_and_screenshots_it() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let shot = d.path().join("shot.png");
    let args = ["assets/scene", "--device", "gpu", "--max-steps", "2", "--after-steps", "2", "--preview", "32"];
    let img = run(&[&args[..], &["--render-scale", "0.1"]].concat(), &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    eprintln!("GPU-trained view: luma std {std:.2}, {colours} colours");
    assert!(std > 2.0 && colours > 20, "the view looks blank: std {std}, {colours} colours");
}

/// The "occupancy grid / proposal density" mode of a proposal-sampler
/// snapshot shows the proposal network's density (opacity x depth ramp):
/// dark where it sees nothing, lit where it does.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn proposal_density_view_of_a_snapshot() {
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let snap = nerf_snapshot(d.path(), 100, true);
    let shot = d.path().join("shot.png");
    let img = run(&[snap.to_str().unwrap(), "--mode", "proposal", "--render-scale", "0.5"], &shot);
    assert_eq!((img.width(), img.height()), (W, H));
    let (std, colours) = view_stats(&img);
    let (mut dark, mut lit, mut n) = (0usize, 0usize, 0usize);
    for y in (10..H - 10).step_by(2) {
        for x in (PANEL + 10..W - 10).step_by(2) {
            let p = img.get_pixel(x, y).0;
            let sum = p[0] as u32 + p[1] as u32 + p[2] as u32;
            n += 1;
            dark += (sum < 40) as usize;
            lit += (sum > 120) as usize;
        }
    }
    eprintln!("proposal view: luma std {std:.2}, {colours} colours, {dark}/{n} dark, {lit}/{n} lit");
    assert!(std > 2.0 && colours > 20, "the proposal view looks blank: std {std}, {colours} colours");
    assert!(dark > n / 20 && lit > n / 50, "no empty space or no density: {dark} dark, {lit} lit of {n}");
}

/// The camera-path editor and the crop box: `--camera-path` loads a path's
/// keyframes and `--crop` a box; both are drawn over the view (their
/// colours, absent otherwise), and the crop changes the render.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn a_camera_path_and_a_crop_box_are_drawn_over_the_view() {
    use ngp::core::nerf::keyframes::{Keyframe, PathTiming, to_json};
    if !have_xvfb() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let snap = nerf_snapshot(d.path(), 2, false);
    let frame = ngp::core::nerf::model::SceneFrame::of(
        &ngp::core::nerf::scene::Scene::load(&repo().join("assets/scene"), "train").unwrap(),
    );
    // Four keyframes on an arc 0.6 around the unit cube's centre, looking at it.
    let keys: Vec<Keyframe> = (0..4)
        .map(|i| {
            let a = (-60.0 + 40.0 * i as f32).to_radians();
            let pos = glam::Vec3::new(0.5 + 0.6 * a.cos(), 0.5 + 0.6 * a.sin(), 0.6 + 0.05 * i as f32);
            let back = (pos - glam::Vec3::splat(0.5)).normalize();
            let right = glam::Vec3::Z.cross(back).normalize();
            let up = back.cross(right);
            let c2w = [0, 1, 2].map(|r| [right[r], up[r], back[r], pos[r]]);
            Keyframe { c2w, fov_y_deg: 40.0 }
        })
        .collect();
    let t = PathTiming { seconds: 2.0, fps: 12.0, constant_speed: true };
    let file = d.path().join("path.json");
    std::fs::write(&file, to_json(&keys, &t, 320, 180, &frame).to_string()).unwrap();
    let path_pixels = |img: &image::RgbaImage| {
        img.enumerate_pixels().filter(|(x, _, p)| *x > PANEL && p.0[..3] == [80, 200, 255]).count()
    };
    let box_pixels = |img: &image::RgbaImage| {
        img.enumerate_pixels().filter(|(x, _, p)| *x > PANEL && p.0[..3] == [255, 220, 60]).count()
    };
    // Half the scene's x range (its cube is -1.5..1.5 in the transforms' frame).
    let crop = ["--crop", "0,-1.5,-1.5,1.5,1.5,1.5"];
    let with = run(&[&[s(&snap), "--camera-path", s(&file)][..], &crop].concat(), &d.path().join("with.png"));
    let without = run(&[s(&snap)], &d.path().join("without.png"));
    assert!(path_pixels(&with) > 200, "the path is not drawn: {} pixels", path_pixels(&with));
    assert!(box_pixels(&with) > 200, "the crop box is not drawn: {} pixels", box_pixels(&with));
    assert_eq!(path_pixels(&without), 0);
    assert_eq!(box_pixels(&without), 0);
    let psnr = view_psnr(&with, &without);
    assert!(psnr < 30.0, "the crop does not change the view: PSNR {psnr:.1} dB between them");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
