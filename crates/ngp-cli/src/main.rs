//! `ngp`: train, render and benchmark instant neural graphics primitives.

mod ablate;
mod bench;
mod bench_view;
mod check;
mod closing_view;
mod convert;
mod crop;
mod device;
mod export;
mod interrupt;
mod nerf;
mod nerf_backend;
mod options;
mod output;
mod process;
mod sdf;
mod train;
mod video;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "ngp", version, about = "Instant neural graphics primitives: hash encodings + tiny MLPs")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a model: an image (.png, .jpg, .jpeg, .exr), a mesh's SDF (.obj,
    /// .gltf, .glb) or a NeRF scene folder.
    Train(options::TrainArgs),
    /// Evaluate a snapshot. NeRF: PSNR and SSIM per view of a scene split.
    /// SDF: IoU, Chamfer distance and normal consistency against a mesh.
    Eval(EvalArgs),
    /// Export a mesh (marching cubes) from an SDF or NeRF snapshot, or a
    /// NeRF's point cloud.
    Export(export::ExportArgs),
    /// Render a synthetic tabletop scene (meshes, boxes, a plane) with depth
    /// ground truth, as a NeRF-synthetic scene folder.
    Synth(SynthArgs),
    /// Seed 001's ablation (proposal vs uniform vs dense vs occupancy) on a
    /// scene with depth maps: one training run per row, then a table.
    Ablate(ablate::AblateArgs),
    /// Render a snapshot to an image (.png sRGB 8-bit, .exr linear float).
    Render(train::RenderArgs),
    /// Benchmarks (figures for docs/BENCHMARKS.md).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Convert a scene's cameras to another layout: `--to colmap` writes a
    /// COLMAP model (sparse/0/) of a transforms scene.
    Convert(convert::ConvertArgs),
    /// Make a scene folder from a folder of photos or a video: runs COLMAP
    /// (features, matching, mapper), writes SCENE/sparse/0 and SCENE/images,
    /// and prints the capture check.
    Process(process::ProcessArgs),
    /// Check a capture: per image its sharpness, exposure, registration,
    /// features, matches and reprojection error, and what to do about it.
    Check(check::CheckArgs),
    /// List the GPU adapters wgpu can see (honours WGPU_BACKEND, WGPU_ADAPTER_NAME).
    Devices,
    /// Open the interactive viewer on a scene folder (trains live), a mesh, an image or a snapshot.
    View(ngp_viewer::ViewArgs),
}

fn main() -> ExitCode {
    // `ngp ... | head` should end quietly, not panic on a closed pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default SIGPIPE action at start-up, before any
    // thread exists, is what C programs get by default.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // SAFETY: no other thread exists yet.
    unsafe { ngp::gpu::quiet_vulkan_layers() };
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("NGP_LOG").unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let res = match cli.command {
        Command::Train(a) => train::train(a),
        Command::Render(a) => train::render(a),
        Command::Eval(a) => eval(a),
        Command::Export(a) => export::run(a),
        Command::Synth(a) => synth(a),
        Command::Ablate(a) => ablate::run(a),
        Command::Bench(b) => bench::run(b),
        Command::Convert(a) => convert::run(a),
        Command::Process(a) => process::run(a),
        Command::Check(a) => check::run(a),
        Command::Devices => devices(),
        Command::View(a) => ngp_viewer::run(a),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(interrupt::exit_code(&e))
        }
    }
}

#[derive(clap::Args)]
struct EvalArgs {
    snapshot: PathBuf,
    /// NeRF: the scene folder. SDF: the ground-truth mesh (.obj, .gltf, .glb).
    dir: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Only the first N views of the split.
    #[arg(long)]
    views: Option<usize>,
    /// Drop frames whose image file is missing (else an error).
    #[arg(long)]
    skip_missing_images: bool,
    /// COLMAP and nerfstudio folders: read the photos from `images_N/`.
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// SDF: marching-cubes resolution of the Chamfer measure.
    #[arg(long, default_value_t = 256)]
    resolution: usize,
    /// NeRF: render every view at full size, however long it takes. By
    /// default an evaluation takes no longer than the snapshot's training
    /// (at least 10 s): a young model's views are rendered smaller when
    /// their full-size renders would take longer than their share of it, and
    /// the evaluation stops before a view that would pass it (the output
    /// says so).
    #[arg(long)]
    full_size: bool,
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    crop: crop::CropArgs,
    #[command(flatten)]
    device: device::DeviceArgs,
}

fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let snap = ngp::core::snapshot::Snapshot::load(&a.snapshot)?;
    if snap.header.kind == "sdf" {
        a.crop.refuse("SDF snapshots")?;
        let model = ngp::core::sdf::SdfModel::from_snapshot(&snap, &a.snapshot)?;
        if !(8..=2048).contains(&a.resolution) {
            anyhow::bail!("--resolution must be in 8..=2048, got {}", a.resolution);
        }
        let backend: ngp::Backend = a.device.pick()?.into();
        return sdf::eval(&a.snapshot, &model, &a.dir, (a.resolution, &backend), a.json);
    }
    let mut model = ngp::core::nerf::model::NerfModel::from_snapshot(&snap, &a.snapshot)?;
    a.crop.apply(&mut model)?;
    let load = ngp::core::nerf::scene::LoadOptions {
        skip_missing_images: a.skip_missing_images,
        downscale: a.downscale,
        aabb_scale: None,
    };
    let bound_by = if a.full_size { None } else { snap.train_seconds() };
    let views = nerf::EvalViews { split: &a.split, first: a.views, bound_by };
    nerf::eval(&a.snapshot, &a.dir, &views, &load, a.json, &model, &a.device)
}

#[derive(clap::Args)]
struct SynthArgs {
    /// Objects on the table (.obj, .gltf, .glb); repeat for several.
    #[arg(long)]
    mesh: Vec<PathBuf>,
    #[arg(long, default_value_t = 100)]
    views: u32,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 256)]
    width: u32,
    #[arg(long, default_value_t = 256)]
    height: u32,
    #[arg(long, default_value_t = 1337)]
    seed: u64,
    /// Boxes placed around the objects.
    #[arg(long, default_value_t = 3)]
    boxes: u32,
    /// Every N-th view goes to the test split.
    #[arg(long, default_value_t = 8)]
    test_every: u32,
    /// Speckle every surface: its colour scaled by a random brightness per
    /// cube of this side (world units; the table is 2.6 wide), a texture
    /// that feature matchers (COLMAP, `ngp process`) can hold on to.
    #[arg(long)]
    speckle: Option<f32>,
    #[command(flatten)]
    device: device::DeviceArgs,
}

fn synth(a: SynthArgs) -> anyhow::Result<()> {
    use ngp::core::synth::{SynthOptions, SynthScene, write_scene};
    a.device.cpu_only("Synthetic rendering")?;
    let meshes = a.mesh.iter().map(|p| ngp::core::mesh::Mesh::load(p)).collect::<Result<Vec<_>, _>>()?;
    if meshes.is_empty() && a.boxes == 0 {
        anyhow::bail!("nothing to render: give --mesh FILE and/or --boxes N");
    }
    let t = std::time::Instant::now();
    let mut scene = SynthScene::tabletop(&meshes, a.boxes, a.seed);
    if let Some(side) = a.speckle {
        if !(side.is_finite() && side > 0.0) {
            anyhow::bail!("--speckle must be a positive size, got {side}");
        }
        scene.speckle = Some(side);
    }
    let opts = SynthOptions {
        views: a.views,
        width: a.width,
        height: a.height,
        seed: a.seed,
        boxes: a.boxes,
        test_every: a.test_every,
        ..Default::default()
    };
    write_scene(&scene, &opts, &a.out)?;
    println!(
        "rendered {} views of {}x{} ({} triangles) in {:.1} s to {} (RGBA PNGs, depth EXRs, transforms_{{train,test}}.json, transforms.json)",
        a.views,
        a.width,
        a.height,
        scene.mesh.triangles.len(),
        t.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}

fn devices() -> anyhow::Result<()> {
    let list = ngp::gpu::adapters();
    if list.is_empty() {
        println!("no GPU adapter found (the CPU path is always available)");
    }
    for a in list {
        println!("{} ({}, {}{})", a.name, a.backend, a.device_type, if a.is_software { ", software" } else { "" });
    }
    Ok(())
}
