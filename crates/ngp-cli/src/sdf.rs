//! The SDF primitive in the CLI: `ngp train MESH`, sphere-traced
//! `ngp render`, `ngp eval SNAPSHOT MESH` and `ngp bench sdf` (`ngp
//! export` is in export.rs).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ngp::Trainer;
use ngp::core::config::SdfConfig;
use ngp::core::mesh::Mesh;
use ngp::core::progress::{Budget, Progress};
use ngp::core::sdf::eval::{IouProbe, SurfaceMetrics, chamfer, iou};
use ngp::core::sdf::render::{SdfView, orbit};
use ngp::core::sdf::{DistanceField, MeshTruth, SdfModel};
use serde::Serialize;

use crate::interrupt::OutDir;
use crate::options::{TrainArgs, TrainOptions};
use crate::output::Reporter;
use crate::output::fmt_bytes;

/// Camera distance from the cube's centre of SDF renders (the cube fills a 40 degree view).
const ORBIT_RADIUS: f32 = 2.0;

/// Whether `path` names a mesh file (SDF mode).
pub fn is_mesh(path: &Path) -> bool {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    matches!(ext.as_deref(), Some("obj" | "gltf" | "glb"))
}

pub fn sdf_config(o: &TrainOptions) -> Result<SdfConfig> {
    let mut cfg = match &o.config {
        Some(p) => SdfConfig::from_file(p)?,
        None => SdfConfig::default(),
    };
    if let Some(b) = o.batch {
        cfg.batch_size = b;
    }
    o.apply_optimizer(&mut cfg.optimizer, &mut cfg.loss)?;
    if let Some(w) = o.eikonal {
        cfg.eikonal_weight = w;
    }
    o.apply_grid(&mut cfg.encoding)?;
    cfg.validate()?;
    Ok(cfg)
}

pub fn progress_message(p: &Progress) -> String {
    format!(
        "step {:>6}  loss {:.6}  IoU {:.4}  {:.2} M samples/s  lr {:.1e}",
        p.step,
        p.loss,
        p.iou.unwrap_or(f64::NAN),
        p.samples_per_sec / 1e6,
        p.learning_rate
    )
}

/// The GPU to train an SDF on (`--device`), the Eikonal term included.
fn sdf_device(o: &TrainOptions, _cfg: &SdfConfig) -> Result<Option<ngp::gpu::context::GpuContext>> {
    o.device.pick()
}

pub fn train(a: TrainArgs) -> Result<()> {
    let mesh = Mesh::load(&a.input)?;
    let cfg = sdf_config(&a.opts)?;
    let budget = match (a.steps, a.seconds) {
        (None, None) => Budget::steps(1000),
        (s, t) => Budget { steps: s, seconds: t, stop: None },
    };
    let out = OutDir::create(&a.out)?;
    let budget = crate::interrupt::watch(budget);
    let backend = sdf_device(&a.opts, &cfg)?.into();
    let (batch, kind) = (cfg.batch_size, crate::options::grid_kind(&cfg.encoding));
    let mut t = Trainer::sdf(cfg, &mesh, a.opts.seed, &backend)?;
    println!(
        "training SDF of {} ({} vertices, {} triangles) on {}, {batch} samples per step, {kind} grid",
        a.input.display(),
        mesh.positions.len(),
        mesh.triangles.len(),
        t.where_(),
    );
    let reporter = Reporter::new(budget, a.quiet);
    let snap = a.out.join("snapshot.ngp");
    t.set_snapshots(a.snapshot_every, &snap);
    t.set_evaluations(a.eval_every, None)?;
    let mut saved_at = None;
    let res = t.train(budget, 10, &mut |e, _| {
        if let ngp::Event::SnapshotWritten { step, .. } = e {
            saved_at = Some(step);
        }
        let Some((p, _)) = reporter.step_of(e) else { return };
        reporter.report(p, progress_message(p));
    });
    reporter.finish();
    res.and_then(|()| Ok(t.snapshot()?.save(&snap)?)).map_err(|e| out.failed(e.into(), &snap, saved_at))?;
    crate::interrupt::check(t.steps_taken(), &snap)?;
    let (model, truth) = t.sdf_model()?;
    let score = iou(&model, truth, ngp::evaluate::EVAL_IOU_POINTS, ngp::evaluate::EVAL_IOU_SEED);
    let render = a.out.join("render.png");
    let cam = orbit(8, ORBIT_RADIUS, 20.0, 40.0)[1];
    ngp::SdfRenderer::new(&model, &backend)?.render(&cam, 512, 512)?.shaded.save(&render)?;
    println!(
        "trained {} steps; IoU {score:.4} on {} points of the mesh's bounds",
        model.step,
        ngp::evaluate::EVAL_IOU_POINTS
    );
    println!("wrote {} and {}", snap.display(), render.display());
    if let Some(b) = ngp::core::mem::peak_rss_bytes() {
        println!("peak memory {}", fmt_bytes(b));
    }
    Ok(())
}

/// Sphere-traced orbit views on `backend`: NNNN.png (shaded) and NNNN_normals.png.
pub fn render(model: &SdfModel, n: u32, out: &Path, (width, height): (u32, u32), backend: &ngp::Backend) -> Result<()> {
    if width == 0 || height == 0 || width > 16384 || height > 16384 {
        bail!("render size {width}x{height} is out of range (1..=16384)");
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create output folder", out.display()))?;
    let renderer = ngp::SdfRenderer::new(model, backend)?;
    for (i, cam) in orbit(n, ORBIT_RADIUS, 20.0, 40.0).iter().enumerate() {
        let t = Instant::now();
        let v: SdfView = renderer.render(cam, width, height)?;
        let (a, b) = (out.join(format!("{i:04}.png")), out.join(format!("{i:04}_normals.png")));
        v.shaded.save(&a)?;
        v.normals.save(&b)?;
        println!(
            "{}: {width}x{height} in {:.2} s, {:.1} field evaluations per pixel",
            a.display(),
            t.elapsed().as_secs_f64(),
            v.evals_per_pixel
        );
    }
    Ok(())
}

#[derive(Serialize)]
pub struct SdfScores {
    pub iou: f64,
    #[serde(flatten)]
    pub surface: SurfaceMetrics,
    pub resolution: usize,
    pub triangles: usize,
}

/// IoU on 2^20 points, Chamfer and normal consistency from 2^18 samples per
/// surface of a `res`^3 marching-cubes mesh (unit-cube units), the model's
/// distances from `field` (the CPU's, or the device's).
pub fn score(model: &SdfModel, field: &dyn DistanceField, truth: &MeshTruth, res: usize) -> Result<SdfScores> {
    let m = model.extract_mesh_on(field, res, false)?;
    Ok(SdfScores {
        iou: IouProbe::new(truth, 1 << 20, 11).measure(field)?,
        surface: chamfer(&m, truth, 1 << 18, 12),
        resolution: res,
        triangles: m.triangles.len(),
    })
}

/// `ngp eval` of an SDF snapshot against its mesh, on `backend`.
pub fn eval(
    snapshot: &Path,
    model: &SdfModel,
    mesh_path: &Path,
    (res, backend): (usize, &ngp::Backend),
    json: Option<PathBuf>,
) -> Result<()> {
    let mesh = Mesh::load(mesh_path)?;
    let truth = MeshTruth::with_transform(&mesh, model.transform);
    let s = score(model, ngp::SdfRenderer::new(model, backend)?.field(), &truth, res)?;
    println!("{} against {}:", snapshot.display(), mesh_path.display());
    println!("IoU                 {:.4}", s.iou);
    println!("Chamfer distance    {:.3e} (unit cube; mean of both directions)", s.surface.chamfer);
    println!("normal consistency  {:.4}", s.surface.normal_consistency);
    println!("(marching cubes at {res}^3: {} triangles)", s.triangles);
    if let Some(p) = json {
        crate::output::write_json(Some(p), &s)?;
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct SdfBenchArgs {
    pub mesh: PathBuf,
    /// Training times (seconds) at which IoU and Chamfer are measured.
    #[arg(long, value_delimiter = ',', default_values_t = [5.0f64, 15.0, 60.0])]
    pub at: Vec<f64>,
    /// Marching-cubes resolution of the Chamfer measure.
    #[arg(long, default_value_t = 256)]
    pub resolution: usize,
    /// Resolution of the timed export at the end.
    #[arg(long, default_value_t = 512)]
    pub export_resolution: usize,
    #[command(flatten)]
    pub train: TrainOptions,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Serialize)]
struct SdfPoint {
    seconds: f64,
    steps: u32,
    #[serde(flatten)]
    scores: SdfScores,
}

#[derive(Serialize)]
struct SdfBenchReport {
    device: String,
    mesh: String,
    config: SdfConfig,
    points: Vec<SdfPoint>,
    samples_per_sec: f64,
    export_resolution: usize,
    export_seconds: f64,
    export_triangles: usize,
    peak_rss_bytes: Option<u64>,
    /// The GPU's work per training step (GPU runs only).
    #[serde(skip_serializing_if = "Option::is_none")]
    per_step: Option<crate::output::PerStep>,
    per_kernel: Option<ngp::gpu::profile::KernelTimes>,
}

pub fn bench(a: SdfBenchArgs) -> Result<()> {
    let mesh = Mesh::load(&a.mesh)?;
    let cfg = sdf_config(&a.train)?;
    println!(
        "mesh {}: {} triangles; {} threads; {} samples/step",
        a.mesh.display(),
        mesh.triangles.len(),
        rayon::current_num_threads(),
        cfg.batch_size
    );
    println!("{:>8} | {:>6} | {:>7} | {:>10} | {:>7}", "seconds", "steps", "IoU", "Chamfer", "normals");
    // Set-up (BVH, sampler, kernels) counts as training time.
    let gpu = sdf_device(&a.train, &cfg)?;
    let device = gpu.as_ref().map_or("CPU".to_string(), |c| c.info.name.clone());
    let t0 = Instant::now();
    let mut t = Trainer::sdf(cfg.clone(), &mesh, a.train.seed, &gpu.into())?;
    let setup = t0.elapsed().as_secs_f64();
    let mut at = a.at.clone();
    at.sort_by(|x, y| x.total_cmp(y));
    let (mut done, mut points) = (setup, Vec::new());
    let mut model = None;
    for &s in &at {
        if s > done {
            t.train(Budget::seconds(s - done), u32::MAX, &mut |_, _| {})?;
        }
        done = s.max(done);
        let (m, truth) = t.sdf_model()?;
        let sc = score(&m, &m, truth, a.resolution)?;
        println!(
            "{:>8.0} | {:>6} | {:>7.4} | {:>10.3e} | {:>7.4}",
            s, m.step, sc.iou, sc.surface.chamfer, sc.surface.normal_consistency
        );
        points.push(SdfPoint { seconds: s, steps: m.step, scores: sc });
        model = Some(m);
    }
    let model = model.context("--at needs at least one time")?;
    let samples_per_sec = model.step as f64 * cfg.batch_size as f64 / (done - setup).max(1e-9);
    let (per_step, per_kernel) = crate::output::gpu_work(&mut t)?;
    let te = Instant::now();
    let m = model.extract_mesh(a.export_resolution, true)?;
    let export_seconds = te.elapsed().as_secs_f64();
    let peak = ngp::core::mem::peak_rss_bytes();
    println!(
        "{:.0}k samples/s; marching cubes at {}^3 with normals in {export_seconds:.2} s ({} triangles); peak memory {}",
        samples_per_sec / 1e3,
        a.export_resolution,
        m.triangles.len(),
        peak.map(fmt_bytes).unwrap_or_default()
    );
    let r = SdfBenchReport {
        device,
        mesh: a.mesh.display().to_string(),
        config: cfg,
        points,
        samples_per_sec,
        export_resolution: a.export_resolution,
        export_seconds,
        export_triangles: m.triangles.len(),
        peak_rss_bytes: peak,
        per_step,
        per_kernel,
    };
    crate::output::write_json(a.json, &r)
}
