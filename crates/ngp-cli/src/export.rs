//! `ngp export SNAPSHOT --mesh FILE | --points FILE`: marching-cubes meshes
//! of SDF and NeRF snapshots, and NeRF point clouds (each training view's
//! opaque pixels at their expected depth, cleaned, with normals), written
//! in the scene's own coordinates unless `--unit-cube`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use ngp::core::nerf::model::NerfModel;
use ngp::core::nerf::points::{PointCloud, PointOptions, silhouette_fraction, view_points};
use ngp::core::nerf::scene::{LoadOptions, Scene};
use ngp::core::sdf::SdfModel;
use ngp::core::snapshot::Snapshot;
use serde::Serialize;

use crate::output::ensure_parent;

#[derive(clap::Args)]
pub struct ExportArgs {
    /// An SDF or NeRF snapshot.
    pub snapshot: PathBuf,
    /// Output mesh: .glb, .gltf, .ply or .obj.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// NeRF: output point cloud (binary .ply: positions, normals, colours).
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Points: at most this many (evenly thinned).
    #[arg(long, default_value_t = PointOptions::default().count)]
    pub count: usize,
    /// Points: the scene folder whose training views' rays give the points
    /// (default: the one the snapshot was trained on).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Points: render each training view with this many pixels on its longer side.
    #[arg(long, default_value_t = 256)]
    pub view_size: u32,
    /// Points: only the first N training views.
    #[arg(long)]
    pub views: Option<usize>,
    /// Points: pixels below this opacity give no point.
    #[arg(long, default_value_t = PointOptions::default().min_opacity)]
    pub min_opacity: f32,
    /// Marching-cubes cells per side.
    #[arg(long, default_value_t = 256)]
    pub resolution: usize,
    /// NeRF: density threshold of the surface (instant-ngp's 2.5).
    #[arg(long, default_value_t = ngp::core::nerf::export::DEFAULT_THRESHOLD)]
    pub threshold: f32,
    /// Write unit-cube coordinates instead of the scene's own (a NeRF's
    /// transforms or COLMAP frame; an SDF's source mesh).
    #[arg(long)]
    pub unit_cube: bool,
    /// Points: write a summary as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub crop: crate::crop::CropArgs,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
}

pub fn run(a: ExportArgs) -> Result<()> {
    if a.device.f16 {
        bail!("--f16: export evaluates the field in f32");
    }
    match (&a.mesh, &a.points) {
        (Some(m), None) => mesh(&a, m),
        (None, Some(p)) => points(&a, p),
        (Some(_), Some(_)) => bail!("give --mesh FILE or --points FILE, not both"),
        (None, None) => bail!("nothing to export: give --mesh FILE or --points FILE"),
    }
}

fn mesh(a: &ExportArgs, out: &Path) -> Result<()> {
    if !(8..=2048).contains(&a.resolution) {
        bail!("--resolution must be in 8..=2048, got {}", a.resolution);
    }
    let ext = out.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    if !matches!(ext.as_deref(), Some("glb" | "gltf" | "ply" | "obj")) {
        bail!("{}: unsupported mesh type (expected .glb, .gltf, .ply or .obj)", out.display());
    }
    let snap = Snapshot::load(&a.snapshot)?;
    let t = Instant::now();
    let mut on = "the CPU";
    let mesh = match snap.header.kind.as_str() {
        "sdf" => {
            a.crop.refuse("SDF snapshots")?;
            let model = SdfModel::from_snapshot(&snap, &a.snapshot)?;
            match a.device.pick()? {
                Some(ctx) => {
                    let gpu = ngp::gpu::export::GpuSdfField::new(&ctx, &model)?;
                    on = "the GPU";
                    model.extract_mesh_on(&gpu, a.resolution, !a.unit_cube)?
                }
                None => model.extract_mesh(a.resolution, !a.unit_cube)?,
            }
        }
        "nerf" => {
            let mut model = NerfModel::from_snapshot(&snap, &a.snapshot)?;
            a.crop.apply(&mut model)?;
            let (res, thr) = (a.resolution, a.threshold);
            let mut m = match crate::nerf_backend::nerf_device(&a.device, &model.config)? {
                Some(ctx) => {
                    let gpu = ngp::gpu::export::GpuNerfPoints::new(&ctx, &model)?;
                    on = "the GPU";
                    ngp::core::nerf::export::extract_mesh_on(&model, &gpu, res, thr)?
                }
                None => ngp::core::nerf::export::extract_mesh(&model, res, thr)?,
            };
            if !a.unit_cube {
                ngp::core::nerf::export::mesh_to_source(&mut m, &model.frame);
            }
            m
        }
        k => bail!("{}: cannot export a mesh from a {k:?} snapshot (SDF or NeRF only)", a.snapshot.display()),
    };
    let secs = t.elapsed().as_secs_f64();
    if mesh.triangles.is_empty() {
        bail!("{}: the surface is empty at this resolution/threshold; nothing written", a.snapshot.display());
    }
    ensure_parent(out)?;
    mesh.save(out)?;
    println!(
        "marching cubes at {}^3, the field on {on}, in {secs:.2} s: {} vertices, {} triangles, {}; wrote {}",
        a.resolution,
        mesh.positions.len(),
        mesh.triangles.len(),
        if a.unit_cube { "unit-cube coordinates" } else { "the scene's coordinates" },
        out.display()
    );
    Ok(())
}

/// `ngp export --points`'s JSON summary.
#[derive(Serialize)]
struct PointsSummary {
    points: usize,
    views: usize,
    view_size: u32,
    outliers_removed: usize,
    thinned_from: usize,
    silhouette_fraction: Option<f64>,
    coordinates: &'static str,
    seconds: f64,
    device: String,
}

fn points(a: &ExportArgs, out: &Path) -> Result<()> {
    if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("ply")) {
        bail!("{}: point clouds are written as .ply", out.display());
    }
    if !(16..=8192).contains(&a.view_size) || !(0.0..=1.0).contains(&a.min_opacity) || a.count == 0 {
        bail!("--view-size must be in 16..=8192, --min-opacity in 0..=1 and --count at least 1");
    }
    let snap = Snapshot::load(&a.snapshot)?;
    if snap.header.kind != "nerf" {
        bail!(
            "{}: --points needs a NeRF snapshot (this is {:?}); SDFs export --mesh",
            a.snapshot.display(),
            snap.header.kind
        );
    }
    let mut model = NerfModel::from_snapshot(&snap, &a.snapshot)?;
    a.crop.apply(&mut model)?;
    let Some(dir) = a.scene.clone().or_else(|| model.frame.source.clone()) else {
        bail!("{}: the snapshot does not say which scene it was trained on; give --scene DIR", a.snapshot.display());
    };
    let load = LoadOptions { skip_missing_images: true, ..Default::default() };
    let mut scene = Scene::open(&dir, "train", &load)?;
    if let Some(n) = a.views {
        if n == 0 {
            bail!("--views must be at least 1");
        }
        scene.frames.truncate(n);
        scene.images.truncate(n);
    }
    let same = |x: f32, y: f32| (x - y).abs() <= 1e-4 * x.abs().max(1.0);
    if !same(scene.scale, model.frame.scale) || !(0..3).all(|i| same(scene.offset[i], model.frame.offset[i])) {
        bail!(
            "{}: its frame (scale, offset) is not the snapshot's: is it the scene the snapshot was trained on?",
            dir.display()
        );
    }
    let t = Instant::now();
    let mut renderer = crate::nerf_backend::renderer(&model, &a.device)?;
    let device = if renderer.on_gpu() { "gpu" } else { "cpu" };
    let bar = ProgressBar::new(scene.frames.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} views, ETA {eta}")?
            .progress_chars("=> "),
    );
    let mut cloud = PointCloud::default();
    let bg = if model.frame.has_alpha { [1.0; 3] } else { [0.0; 3] };
    for f in &scene.frames {
        let k0 = &f.intrinsics;
        let s = a.view_size as f32 / k0.width.max(k0.height) as f32;
        let k = if s < 1.0 {
            k0.resized(((k0.width as f32 * s).round() as u32).max(1), ((k0.height as f32 * s).round() as u32).max(1))
        } else {
            *k0
        };
        let view = renderer.render(f, &k, bg, ngp::core::nerf::occupancy::MIN_TRANSMITTANCE)?;
        view_points(f, &k, &view, model.frame.scale, a.min_opacity, &mut cloud);
        bar.inc(1);
    }
    bar.finish_and_clear();
    if cloud.positions.is_empty() {
        bail!(
            "{}: no pixel of the training views reached opacity {}; nothing written",
            a.snapshot.display(),
            a.min_opacity
        );
    }
    cloud.keep_in_crop(&model);
    let opts = PointOptions { min_opacity: a.min_opacity, count: a.count, ..Default::default() };
    let removed = cloud.remove_outliers(model.march.aabb_lo, model.march.aabb_hi, &opts);
    let before_thin = cloud.positions.len();
    cloud.thin(a.count);
    if cloud.positions.is_empty() {
        bail!(
            "{}: every point was an outlier (isolated, or outside the scene's box); nothing written",
            a.snapshot.display()
        );
    }
    match crate::nerf_backend::nerf_device(&a.device, &model.config)? {
        Some(ctx) => cloud.estimate_normals(&model, &ngp::gpu::export::GpuNerfPoints::new(&ctx, &model)?)?,
        None => cloud.estimate_normals(&model, &model)?,
    }
    let silhouette = silhouette_fraction(&cloud, &scene);
    if !a.unit_cube {
        cloud.to_source(&model.frame);
    }
    ensure_parent(out)?;
    cloud.save_ply(out)?;
    let summary = PointsSummary {
        points: cloud.positions.len(),
        views: scene.frames.len(),
        view_size: a.view_size,
        outliers_removed: removed,
        thinned_from: before_thin,
        silhouette_fraction: silhouette,
        coordinates: if a.unit_cube { "unit cube" } else { "scene" },
        seconds: t.elapsed().as_secs_f64(),
        device: device.into(),
    };
    let sil =
        silhouette.map_or_else(String::new, |f| format!("; {:.1}% on the training views' silhouettes", 100.0 * f));
    println!(
        "{} points from {} training views ({} outliers removed{sil}) on the {} in {:.1} s, in the {}'s coordinates; wrote {}",
        summary.points,
        summary.views,
        removed,
        device.to_uppercase(),
        summary.seconds,
        if a.unit_cube { "unit cube" } else { "scene" },
        out.display()
    );
    crate::output::write_json(a.json.clone(), &summary)
}
