//! NeRF commands: `ngp train DIR`, `ngp render` of NeRF snapshots, `ngp eval`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use ngp::core::image_io::LinearImage;
use ngp::core::metrics::{psnr, ssim};
use ngp::core::nerf::model::{NerfConfig, NerfModel, NetworkKind, RenderedView, SceneFrame};
use ngp::core::nerf::occupancy::MIN_TRANSMITTANCE;
use ngp::core::nerf::scene::{Frame, Intrinsics, LoadOptions, Scene, SceneFormat, detect, transforms_path};
use ngp::core::progress::Budget;
use serde::Serialize;

use crate::closing_view::{ClosingView, EvalBudget, ViewBound, ground_truth, scaled};
use crate::options::{TrainArgs, TrainOptions};
use crate::output::{Reporter, ensure_parent, fmt_bytes};
use ngp::NerfRenderer;
use ngp::Trainer;

pub fn nerf_config(a: &TrainOptions, aabb_scale: f32) -> Result<NerfConfig> {
    let mut cfg = NerfConfig::for_aabb_scale(aabb_scale);
    if let Some(p) = &a.config {
        let v = ngp::core::config::read_json_file(p)?;
        cfg.apply_json(&v).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    if let Some(b) = a.batch {
        cfg.target_samples = b;
    }
    a.apply_optimizer(&mut cfg.optimizer, &mut cfg.loss)?;
    match a.network.as_deref() {
        None => {}
        Some("split") => cfg.network = NetworkKind::Split,
        Some("single") => cfg.network = NetworkKind::Single,
        Some(o) => bail!("unknown network {o:?} (split, single)"),
    }
    a.apply_grid(&mut cfg.encoding)?;
    use ngp::core::nerf::sampler::{ProposalConfig, Sampler};
    let n = &a.samples;
    cfg.sampler = match a.sampler.as_deref() {
        None if n.is_empty() => cfg.sampler,
        None | Some("occupancy") if !n.is_empty() => bail!("--samples needs --sampler uniform or proposal"),
        None | Some("occupancy") => Sampler::Occupancy,
        Some("uniform") => match n[..] {
            [] => Sampler::Uniform { n: 64 },
            [k] => Sampler::Uniform { n: k },
            _ => bail!("--sampler uniform takes one sample count (--samples 64)"),
        },
        Some("proposal") => {
            let (n0, lo, hi) = match n[..] {
                [] => (32, 32, 32),
                [a, b] => (a, b, b),
                [a, b, c] => (a, b, c),
                _ => bail!("--sampler proposal takes --samples N0,N1 or N0,N1MIN,N1MAX"),
            };
            let n0b = a.proposal_b.unwrap_or(0);
            let mut pc = ProposalConfig { n0, n0b, n1_min: lo, n1_max: hi, ..Default::default() };
            if let Some(s) = a.anneal_steps {
                pc.anneal_steps = s;
            }
            Sampler::Proposal(pc)
        }
        Some(o) => bail!("unknown sampler {o:?} (occupancy, uniform, proposal)"),
    };
    if let Some(r) = a.rays_per_step {
        cfg.rays_per_step = Some(r);
    }
    if a.proposal_b.is_some() && !matches!(cfg.sampler, Sampler::Proposal(_)) {
        bail!("--proposal-b needs --sampler proposal");
    }
    cfg.contract = a.contract;
    if let Some(w) = a.distortion {
        cfg.distortion_weight = w;
    }
    // The options' ranges are the configuration's own checks.
    cfg.validate()?;
    Ok(cfg)
}

/// Writes sRGB values in [0,1] as an 8-bit PNG (atomically).
pub fn save_srgb_png(path: &Path, w: u32, h: u32, rgb: &[f32]) -> Result<()> {
    // LinearImage::save encodes linear -> sRGB; decode first so the bytes are ours.
    let lin: Vec<f32> = rgb.iter().map(|&c| ngp::core::image_io::srgb_to_linear(c.clamp(0.0, 1.0))).collect();
    LinearImage { width: w, height: h, data: lin }.save(path)?;
    Ok(())
}

fn save_depth(path: &Path, v: &RenderedView) -> Result<()> {
    let data = v.depth.iter().flat_map(|&d| [d, d, d]).collect();
    LinearImage { width: v.width, height: v.height, data }.save(path)?;
    Ok(())
}

pub fn train(a: TrainArgs) -> Result<()> {
    let format = detect(&a.input)?;
    let t0 = std::time::Instant::now();
    let load = a.opts.load_options();
    let scene = Scene::open(&a.input, &a.split, &load)?;
    let cfg = nerf_config(&a.opts, scene.aabb_scale)?;
    let test = closing_test_scene(&a.input, format, &a.split, &load)?;
    println!(
        "scene {} ({}, {} split): {} training views {}x{}, aabb_scale {}, loaded in {:.1} s",
        a.input.display(),
        format.describe(),
        a.split,
        scene.frames.len(),
        scene.images[0].width,
        scene.images[0].height,
        scene.aabb_scale,
        t0.elapsed().as_secs_f64()
    );
    if let Some(line) = normalization_line(&scene) {
        println!("{line}");
    }
    let out = crate::interrupt::OutDir::create(&a.out)?;
    let frame = SceneFrame::of(&scene);
    let mut cfg = cfg;
    let backend = crate::nerf_backend::training_backend(&a.opts.device, &mut cfg, a.opts.batch_chosen())?;
    let mut model = NerfModel::new(cfg, frame, a.opts.seed)?;
    a.opts.crop.apply(&mut model)?;
    let grid_params = ngp::core::grid::GridGeometry::count_params(&model.config.encoding, 3);
    let budget = match (a.steps, a.seconds) {
        (None, None) => Budget::steps(2000),
        (s, t) => Budget { steps: s, seconds: t, stop: None },
    };
    let budget = crate::interrupt::watch(budget);
    let target_samples = model.config.target_samples;
    let grid_kind = crate::options::grid_kind(&model.config.encoding);
    let mut trainer = Trainer::nerf(model, scene, a.opts.seed, &backend)?;
    println!(
        "training on {}, ~{target_samples} samples per step; {} grid: {grid_params} parameters ({})",
        trainer.where_(),
        grid_kind,
        fmt_bytes(grid_params * 4)
    );
    let reporter = Reporter::new(budget, a.quiet);
    let snap = a.out.join("snapshot.ngp");
    let t_train = std::time::Instant::now();
    trainer.set_snapshots(a.snapshot_every, &snap);
    if a.eval_every > 0 {
        let Some(t) = &test else {
            anyhow::bail!(
                "{}: --eval-every needs held-out views, and this scene has no test split apart from the one \
                 trained on (--split {})",
                a.input.display(),
                a.split
            );
        };
        let views = ngp::NerfEvalViews::first(t, a.eval_views.max(1), a.eval_downscale);
        trainer.set_evaluations(a.eval_every, Some(views))?;
    }
    let mut saved_at = None;
    let mut trained_s = 0.0;
    let res = trainer.train(budget, 1, &mut |e, _| {
        if let ngp::Event::SnapshotWritten { step, .. } = e {
            saved_at = Some(step);
        }
        let Some((p, stats)) = reporter.step_of(e) else { return };
        trained_s = p.elapsed_s;
        let msg = format!(
            "step {:>5}  loss {:.5}  PSNR {:5.2}  {:.2} M samples/s  {stats}",
            p.step,
            p.loss,
            p.psnr,
            p.samples_per_sec / 1e6,
        );
        reporter.report(p, msg);
    });
    reporter.finish();
    let train_s = t_train.elapsed().as_secs_f64();
    res.and_then(|()| Ok(trainer.snapshot()?.with_train_seconds(trained_s).save(&snap)?))
        .map_err(|e| out.failed(e.into(), &snap, saved_at))?;
    crate::interrupt::check(trainer.steps_taken(), &snap)?;
    let (view_scene, which) = match &test {
        Some(t) => (t, "test"),
        None => (trainer.nerf_scene()?, "training"),
    };
    let view_scene = view_scene.clone();
    let f = &view_scene.frames[0];
    let bg = trainer.nerf_eval_background()?;
    let closing = ClosingView::render(&mut trainer, &view_scene, bg, train_s)?;
    let v = &closing.view;
    let out_png = a.out.join("test_view.png");
    save_srgb_png(&out_png, v.width, v.height, &v.rgb)?;
    println!(
        "trained {} steps in {:.1} s; {which} view {} ({}): PSNR {:.2} dB, rendered in {:.2} s",
        trainer.steps_taken(),
        train_s,
        f.name,
        closing.bound.size_note(&f.intrinsics),
        closing.psnr,
        closing.render_s
    );
    println!("wrote {} and {}", snap.display(), out_png.display());
    let peak = ngp::core::mem::peak_rss_bytes();
    if let Some(b) = peak {
        println!("peak memory {}", fmt_bytes(b));
    }
    if let Some(p) = a.json {
        let summary = serde_json::json!({
            "scene": a.input.display().to_string(),
            "config": trainer.nerf_config()?,
            "device": trainer.where_(),
            "steps": trainer.steps_taken(),
            "train_seconds": trained_s,
            "peak_rss_bytes": peak,
            "grid_parameters": grid_params,
            "field_evals_per_ray": trainer.nerf_evals_per_ray()?,
            "march": trainer.nerf_march_counters()?,
            "view": f.name,
            "view_psnr": closing.psnr,
            "view_downscale": closing.bound.scale,
            "evaluations": reporter.evaluations(),
        });
        crate::output::write_json(Some(p), &summary)?;
    }
    Ok(())
}

/// The scene of the closing view: the first test frame where the layout
/// has a test split apart from the one trained on (NeRF-synthetic's file;
/// COLMAP and nerfstudio's held-out images unless training on `all` or
/// `test`), else none (the first training frame is used).
fn closing_test_scene(dir: &Path, format: SceneFormat, split: &str, load: &LoadOptions) -> Result<Option<Scene>> {
    if format == SceneFormat::Synthetic && transforms_path(dir, format, "test").exists() {
        let file = transforms_path(dir, format, "test");
        return Ok(Some(Scene::load_file_with(&file, format, load.skip_missing_images)?));
    }
    if format.has_hold_out() && split == "train" {
        return Ok(Some(Scene::open(dir, "test", load)?));
    }
    Ok(None)
}

/// How a COLMAP or normalised scene's world maps into the unit cube (none
/// for a transforms file's plain scale and offset).
pub fn normalization_line(scene: &Scene) -> Option<String> {
    (scene.format == SceneFormat::Colmap).then(|| {
        format!(
            "COLMAP world -> unit cube: p' = R p * {:.6} + [{:.4}, {:.4}, {:.4}], R = {:?} (cameras' mean up to +z, \
             centred on their common focus, mean camera distance 4 / 0.33 units); {}",
            scene.scale,
            scene.offset[0],
            scene.offset[1],
            scene.offset[2],
            scene.rotation,
            aabb_line(scene)
        )
    })
}

/// How the scene's `aabb_scale` was chosen, for the load line.
fn aabb_line(scene: &Scene) -> String {
    match scene.aabb_bound {
        Some(b) if b.cameras > b.given => format!(
            "aabb_scale {} to hold the cameras (95% of the sparse points fit in {}; --aabb-scale to choose)",
            scene.aabb_scale, b.given
        ),
        Some(_) => format!("aabb_scale {} from 95% of the sparse points (the cameras fit)", scene.aabb_scale),
        None => format!("aabb_scale {} (--aabb-scale)", scene.aabb_scale),
    }
}

/// Orbit cameras around the scene centre (z up), in the unit-cube frame.
pub fn orbit(
    n: u32,
    width: u32,
    height: u32,
    radius: f32,
    elevation_deg: f32,
    fov_deg: f32,
) -> Vec<(Frame, Intrinsics)> {
    let f = 0.5 * width as f32 / (0.5 * fov_deg.to_radians()).tan();
    let k = Intrinsics::pinhole(width, height, f);
    let el = elevation_deg.to_radians();
    (0..n)
        .map(|i| {
            let az = i as f32 / n as f32 * std::f32::consts::TAU;
            let back = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            let pos = [0.5 + radius * back[0], 0.5 + radius * back[1], 0.5 + radius * back[2]];
            let right = normalize([-back[1], back[0], 0.0]);
            let up = [
                back[1] * right[2] - back[2] * right[1],
                back[2] * right[0] - back[0] * right[2],
                back[0] * right[1] - back[1] * right[0],
            ];
            let c2w = [0, 1, 2].map(|r| [right[r], up[r], back[r], pos[r]]);
            (Frame { name: format!("orbit_{i:03}"), c2w, intrinsics: k }, k)
        })
        .collect()
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n, v[2] / n]
}

pub struct NerfRenderArgs<'a> {
    pub model: &'a NerfModel,
    pub device: &'a crate::device::DeviceArgs,
    pub transforms: Option<&'a Path>,
    pub orbit: Option<u32>,
    pub out: Option<&'a Path>,
    pub video: Option<&'a Path>,
    pub fps: Option<f32>,
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub depth: bool,
    pub min_transmittance: f32,
}

/// Cameras to render: each one's pose and its intrinsics at the render size.
type Views = Vec<(Frame, Intrinsics)>;

/// The views of `--transforms`/`--camera-path FILE`: a nerfstudio camera
/// path (it has `camera_path`; with its fps), else a transforms file's
/// cameras; `--width`/`--height` rescale them.
fn file_views(t: &Path, model: &NerfModel, width: Option<u32>, height: Option<u32>) -> Result<(Views, Option<f32>)> {
    let text = std::fs::read_to_string(t).with_context(|| format!("{}: cannot read", t.display()))?;
    let json: Option<serde_json::Value> = serde_json::from_str(&text).ok();
    let (frames, fps) = if json.as_ref().is_some_and(ngp::core::nerf::camera_path::is_camera_path) {
        let p = ngp::core::nerf::camera_path::parse(&text, t, &model.frame)?;
        (p.views.into_iter().map(|(f, _)| f).collect::<Vec<_>>(), Some(p.fps))
    } else {
        let format = if t.file_name().is_some_and(|n| n == "transforms.json") {
            SceneFormat::InstantNgp
        } else {
            SceneFormat::Synthetic
        };
        (Scene::load_cameras_only(t, format)?.frames, None)
    };
    let views = frames
        .into_iter()
        .map(|f| {
            let k = match (width, height) {
                (None, None) => f.intrinsics,
                (w, h) => f.intrinsics.resized(w.unwrap_or(f.intrinsics.width), h.unwrap_or(f.intrinsics.height)),
            };
            (f, k)
        })
        .collect();
    Ok((views, fps))
}

/// Frames per second of an orbit video without `--fps`.
pub const ORBIT_FPS: f32 = 24.0;

pub fn render(a: NerfRenderArgs) -> Result<()> {
    if !(a.min_transmittance > 0.0 && a.min_transmittance < 1.0) {
        bail!("--min-transmittance must be in (0, 1), got {}", a.min_transmittance);
    }
    if a.out.is_none() && a.video.is_none() {
        bail!("a NeRF render needs --out FOLDER (PNG frames) and/or --video FILE.mp4");
    }
    let (views, path_fps): (Views, Option<f32>) = match (a.transforms, a.orbit) {
        (Some(t), None) => file_views(t, a.model, a.width, a.height)?,
        (None, Some(n)) if n > 0 => {
            // Square by default: one given side gives the other.
            let (w, h) = (a.width.or(a.height).unwrap_or(800), a.height.or(a.width).unwrap_or(800));
            (orbit(n, w, h, 1.3, 30.0, 40.0), None)
        }
        _ => bail!("a NeRF render needs exactly one of --transforms/--camera-path FILE or --orbit N (N > 0)"),
    };
    for (_, k) in &views {
        // Colour, depth and opacity in f32, and the PNG's bytes.
        crate::output::check_render_size(k.width, k.height, 24)?;
    }
    let fps = a.fps.or(path_fps).unwrap_or(ORBIT_FPS);
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps must be a positive number, got {fps}");
    }
    if let Some(v) = a.video {
        let (w, h) = (views[0].1.width, views[0].1.height);
        if let Some((f, k)) = views.iter().find(|(_, k)| (k.width, k.height) != (w, h)) {
            bail!("a video needs one size: {} is {}x{}, the first view {w}x{h}", f.name, k.width, k.height);
        }
        crate::video::check(v, w, h)?;
    }
    if let Some(out) = a.out {
        std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create output folder", out.display()))?;
    }
    let bg = a.model.eval_background();
    let mut renderer = crate::nerf_backend::renderer(a.model, a.device)?;
    let mut video = match a.video {
        Some(v) => {
            Some(crate::video::VideoWriter::start(v, views[0].1.width, views[0].1.height, fps, views.len() as u64)?)
        }
        None => None,
    };
    for (f, k) in &views {
        let t = std::time::Instant::now();
        let v = renderer.render(f, k, bg, a.min_transmittance)?;
        let secs = t.elapsed().as_secs_f64();
        if let Some(w) = video.as_mut() {
            w.push(&v.rgb)?;
        }
        let Some(out) = a.out else { continue };
        let stem =
            Path::new(&f.name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| f.name.clone());
        let png = out.join(format!("{stem}.png"));
        save_srgb_png(&png, v.width, v.height, &v.rgb)?;
        if a.depth {
            save_depth(&out.join(format!("{stem}_depth.exr")), &v)?;
        }
        if video.is_none() {
            println!(
                "{} ({}x{}) in {secs:.2} s, {:.1} samples/ray",
                png.display(),
                v.width,
                v.height,
                v.samples as f64 / (v.width * v.height) as f64
            );
        }
    }
    if let Some(w) = video {
        let path = w.finish()?;
        println!(
            "wrote {} ({} frames of {}x{} at {fps} fps, H.264)",
            path.display(),
            views.len(),
            views[0].1.width,
            views[0].1.height
        );
    }
    Ok(())
}

#[derive(Serialize)]
struct ViewScore {
    name: String,
    psnr: f64,
    ssim: f64,
    render_seconds: f64,
    /// Expected depth against the frame's `depth_path`, where it has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    depth_rmse: Option<f64>,
}

#[derive(Serialize)]
struct EvalReport {
    snapshot: String,
    scene: String,
    split: String,
    views: Vec<ViewScore>,
    mean_psnr: f64,
    mean_ssim: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    mean_depth_rmse: Option<f64>,
    /// The views' downscale (1: full size; see `ngp eval --full-size`).
    downscale: u32,
    /// Views of the split not evaluated: the evaluation stopped at the
    /// training's time (0 with `--full-size`).
    views_left_out: usize,
}

/// Scores view `i` of `scene` at `bound`'s size: `rendered` (the view and
/// its seconds), or a render of it.
fn score_view(
    renderer: &mut NerfRenderer,
    scene: &Scene,
    i: usize,
    bg: [f32; 3],
    bound: &ViewBound,
    has_depth: bool,
    rendered: Option<(RenderedView, f64)>,
) -> Result<ViewScore> {
    let f = &scene.frames[i];
    let (v, render_seconds) = match rendered {
        Some(r) => r,
        None => {
            let t = std::time::Instant::now();
            let v = renderer.render(f, &scaled(&f.intrinsics, bound.scale), bg, MIN_TRANSMITTANCE)?;
            (v, t.elapsed().as_secs_f64())
        }
    };
    let gt = bound.ground_truth(&ground_truth(scene, i, bg), &f.intrinsics);
    let depth_rmse = match has_depth {
        true => scene.load_depth(i)?.map(|d| ngp::core::metrics::depth_rmse(&v.depth, &d)),
        false => None,
    };
    Ok(ViewScore {
        name: f.name.clone(),
        psnr: psnr(&v.rgb, &gt),
        ssim: ssim(&v.rgb, &gt, v.width as usize, v.height as usize, 3),
        render_seconds,
        depth_rmse,
    })
}

/// Which views `ngp eval` scores, and how large.
pub struct EvalViews<'a> {
    /// The scene split.
    pub split: &'a str,
    /// Only the first N views.
    pub first: Option<usize>,
    /// The snapshot's training seconds, when the evaluation is bounded by
    /// them ([`EvalBudget`]): views whose full-size renders would take
    /// longer than their share are rendered smaller (the first view's probe
    /// picks one size for all), and the evaluation stops at the budget.
    pub bound_by: Option<f64>,
}

pub fn eval(
    snapshot: &Path,
    dir: &Path,
    which: &EvalViews,
    load: &LoadOptions,
    json: Option<PathBuf>,
    model: &NerfModel,
    device: &crate::device::DeviceArgs,
) -> Result<()> {
    let split = which.split;
    let mut scene = Scene::open(dir, split, load)?;
    println!("scene {} ({}, {split} split): {} views", dir.display(), scene.format.describe(), scene.frames.len());
    if let Some(n) = which.first {
        scene.frames.truncate(n.max(1));
        scene.images.truncate(n.max(1));
        scene.depth_paths.truncate(n.max(1));
    }
    let bg = model.eval_background();
    let mut renderer = crate::nerf_backend::renderer(model, device)?;
    let budget = which.bound_by.map(EvalBudget::start);
    // The probe is the first view when the views are rendered at its size.
    let (bound, mut first) = match &budget {
        Some(b) => {
            let f = &scene.frames[0];
            let mut render = |k: &Intrinsics| Ok(renderer.render(f, k, bg, MIN_TRANSMITTANCE)?);
            let t = std::time::Instant::now();
            let (bound, probe) = ViewBound::probe(&f.intrinsics, b.per_view(scene.frames.len()), &mut render)?;
            (bound, probe.map(|v| (v, t.elapsed().as_secs_f64())))
        }
        None => (ViewBound::full(), None),
    };
    if bound.scale > 1 {
        println!(
            "views at 1/{} size ({}; trained {:.0} s); --full-size renders them whole; no depth RMSE",
            bound.scale,
            bound.size_note(&scene.frames[0].intrinsics),
            which.bound_by.unwrap_or_default()
        );
    }
    let mut views: Vec<ViewScore> = Vec::new();
    let has_depth = bound.scale == 1 && scene.depth_paths.iter().any(|d| d.is_some());
    println!(
        "{:>16} | {:>8} | {:>6} | {:>8}{}",
        "view",
        "PSNR dB",
        "SSIM",
        "render s",
        if has_depth { " | depth RMSE" } else { "" }
    );
    for i in 0..scene.frames.len() {
        let last_s = views.last().map(|v| v.render_seconds);
        if let (Some(b), Some(s)) = (&budget, last_s)
            && !b.fits(s)
        {
            break;
        }
        let s = score_view(&mut renderer, &scene, i, bg, &bound, has_depth, first.take())?;
        let dr = s.depth_rmse.map(|d| format!(" | {d:>10.4}")).unwrap_or_default();
        println!("{:>16} | {:>8.2} | {:>6.4} | {:>8.2}{dr}", s.name, s.psnr, s.ssim, s.render_seconds);
        views.push(s);
    }
    let views_left_out = scene.frames.len() - views.len();
    if let (Some(b), true) = (&budget, views_left_out > 0) {
        println!(
            "stopped after {} of {} views: one more would take the evaluation past the training's {:.0} s \
             (--full-size evaluates every view)",
            views.len(),
            scene.frames.len(),
            b.total_s
        );
    }
    let n = views.len() as f64;
    let with_depth: Vec<f64> = views.iter().filter_map(|v| v.depth_rmse).collect();
    let mean_depth_rmse = (!with_depth.is_empty()).then(|| with_depth.iter().sum::<f64>() / with_depth.len() as f64);
    let r = EvalReport {
        snapshot: snapshot.display().to_string(),
        scene: dir.display().to_string(),
        split: split.into(),
        mean_psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        mean_ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        mean_depth_rmse,
        views,
        downscale: bound.scale,
        views_left_out,
    };
    println!(
        "mean over {} views{}: PSNR {:.2} dB, SSIM {:.4} (sRGB, {} background)",
        r.views.len(),
        if bound.scale > 1 { format!(" at 1/{} size", bound.scale) } else { String::new() },
        r.mean_psnr,
        r.mean_ssim,
        if model.frame.has_alpha { "white" } else { "black" }
    );
    if let Some(d) = r.mean_depth_rmse {
        println!("mean depth RMSE {d:.4} (scene units, pixels with a ground-truth surface)");
    }
    if let Some(p) = json {
        ensure_parent(&p)?;
        std::fs::write(&p, serde_json::to_string_pretty(&r)?)
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

#[derive(Serialize)]
struct NerfPoint {
    seconds: f64,
    steps: u32,
    mean_psnr: f64,
    mean_ssim: f64,
    mean_render_seconds: f64,
    samples_per_ray: f64,
    /// Samples composited and back-propagated per second of training so far.
    train_samples_per_sec: f64,
}

#[derive(Serialize)]
struct NerfBenchReport {
    scene: String,
    device: String,
    views: usize,
    config: NerfConfig,
    points: Vec<NerfPoint>,
    steps_per_sec: f64,
    peak_rss_bytes: Option<u64>,
    /// GPU: the device work of a training step (`null` on the CPU).
    per_step: Option<crate::output::PerStep>,
    per_kernel: Option<ngp::gpu::profile::KernelTimes>,
    /// The training rays' march over the whole run.
    march: ngp::core::nerf::step::MarchCounters,
}

/// Mean PSNR/SSIM over views; (psnr, ssim, render seconds, samples/ray).
fn score(t: &mut Trainer, scene: &Scene, n: usize) -> Result<(f64, f64, f64, f64)> {
    let bg = t.nerf_eval_background()?;
    let (mut p, mut s, mut secs, mut spr) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..n {
        let f = &scene.frames[i];
        let t0 = std::time::Instant::now();
        let v = t.nerf_render(f, &f.intrinsics, bg)?;
        secs += t0.elapsed().as_secs_f64();
        let gt = ground_truth(scene, i, bg);
        p += psnr(&v.rgb, &gt);
        s += ssim(&v.rgb, &gt, v.width as usize, v.height as usize, 3);
        spr += v.samples as f64 / (v.width * v.height) as f64;
    }
    let n = n as f64;
    Ok((p / n, s / n, secs / n, spr / n))
}

/// `ngp bench nerf`: train a scene, evaluate its test views at the given times.
#[derive(Args)]
pub struct NerfArgs {
    /// Scene folder (NeRF-synthetic: trains on train, evaluates on test).
    pub dir: PathBuf,
    /// Training times (seconds) at which the test views are evaluated.
    #[arg(long, value_delimiter = ',', default_values_t = [60.0f64, 180.0, 600.0])]
    pub at: Vec<f64>,
    /// Evaluate on the first N test views (default: all).
    #[arg(long)]
    pub views: Option<usize>,
    #[command(flatten)]
    pub train: crate::options::TrainOptions,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn bench(a: NerfArgs) -> Result<()> {
    let load = a.train.load_options();
    let scene = Scene::open(&a.dir, "train", &load)?;
    let test = Scene::open(&a.dir, "test", &load)?;
    let n = a.views.unwrap_or(test.frames.len()).min(test.frames.len());
    let mut cfg = nerf_config(&a.train, scene.aabb_scale)?;
    let frame = SceneFrame::of(&scene);
    let backend = crate::nerf_backend::training_backend(&a.train.device, &mut cfg, a.train.batch_chosen())?;
    let mut model = NerfModel::new(cfg.clone(), frame, a.train.seed)?;
    a.train.crop.apply(&mut model)?;
    let n_train = scene.frames.len();
    let mut t = Trainer::nerf(model, scene, a.train.seed, &backend)?;
    println!(
        "scene {}: {n_train} training views, evaluating {n} test views; on {}, {} samples per step",
        a.dir.display(),
        t.where_(),
        cfg.target_samples
    );
    println!(
        "{:>8} | {:>6} | {:>8} | {:>6} | {:>9} | {:>11} | {:>15}",
        "seconds", "steps", "PSNR dB", "SSIM", "render s", "samples/ray", "train samples/s"
    );
    let mut at = a.at.clone();
    at.sort_by(|x, y| x.total_cmp(y));
    let (mut done, mut points) = (0.0, Vec::new());
    for &s in &at {
        t.train(Budget::seconds(s - done), u32::MAX, &mut |_, _| {})?;
        done = s;
        let (p, ss, rs, spr) = score(&mut t, &test, n)?;
        let pt = NerfPoint {
            seconds: s,
            steps: t.steps_taken(),
            mean_psnr: p,
            mean_ssim: ss,
            mean_render_seconds: rs,
            samples_per_ray: spr,
            train_samples_per_sec: t.nerf_samples_used()? as f64 / s.max(1e-9),
        };
        println!(
            "{:>8.0} | {:>6} | {:>8.2} | {:>6.4} | {:>9.2} | {:>11.1} | {:>15.0}",
            s, pt.steps, p, ss, rs, spr, pt.train_samples_per_sec
        );
        points.push(pt);
    }
    let steps_per_sec = t.steps_taken() as f64 / done.max(1e-9);
    let peak = ngp::core::mem::peak_rss_bytes();
    println!("{steps_per_sec:.2} steps/s; peak memory {}", peak.map(fmt_bytes).unwrap_or_default());
    let (per_step, per_kernel) = crate::output::gpu_work(&mut t)?;
    let r = NerfBenchReport {
        scene: a.dir.display().to_string(),
        device: t.where_(),
        views: n,
        config: cfg,
        points,
        steps_per_sec,
        peak_rss_bytes: peak,
        per_step,
        per_kernel,
        march: t.nerf_march_counters()?,
    };
    if let Some(p) = a.json {
        ensure_parent(&p)?;
        std::fs::write(&p, serde_json::to_string_pretty(&r)?)
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}
