//! `ngp bench`: throughput and quality benchmarks. Each prints a table and
//! can write JSON; docs/BENCHMARKS.md records the figures.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use ngp::core::progress::Budget;
use serde::Serialize;

use crate::nerf::NerfArgs;
use crate::options::{image_config, load_target};
use crate::output::{PerStep, write_json};
use ngp::gpu::GpuContext;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Training (forward + backward + Adam) and inference samples/s of the
    /// standard instant-ngp NeRF field on the CPU.
    Field(FieldArgs),
    /// Image fitting: full-image PSNR after given seconds of training.
    Image(ImageArgs),
    /// NeRF: test-view PSNR/SSIM after given seconds of training, steps/s,
    /// render time, peak memory.
    Nerf(NerfArgs),
    /// SDF: IoU, Chamfer distance and normal consistency after given seconds
    /// of training on a mesh, and the time of a marching-cubes export.
    Sdf(crate::sdf::SdfBenchArgs),
    /// The viewer's interactive NeRF rendering of a snapshot: frames per
    /// second at a window size, on the CPU or the GPU path.
    View(crate::bench_view::ViewArgs),
}

#[derive(Args)]
pub struct FieldArgs {
    /// Batch sizes, comma separated.
    #[arg(long, value_delimiter = ',', default_values_t = [65536usize, 262144])]
    pub batch: Vec<usize>,
    /// Seconds per measurement (training and inference each).
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Repeated measurements per batch size; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub trials: usize,
    /// Encodings measured, comma separated, in one run with their trials
    /// interleaved: `hash` (instant-ngp's grid) and/or `simplex` (the same
    /// levels, features and table size on the simplex lattice).
    #[arg(long, value_delimiter = ',', default_values_t = [String::from("hash")])]
    pub encoding: Vec<String>,
    /// Grid shapes measured, comma separated (levels x features per level,
    /// e.g. `16x2,8x4,6x8`), each with every encoding, trials interleaved;
    /// the table size and the resolutions 16..2048 are kept.
    #[arg(long, value_delimiter = ',', value_parser = crate::options::parse_grid_shape, default_values = ["16x2"])]
    pub grid: Vec<(u32, u32)>,
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
}

impl FieldArgs {
    /// The grids of `--encoding` x `--grid`, each with its name: instant-ngp's
    /// NeRF grid (T=2^19, N 16..2048; L=16, F=2 unless `--grid` says
    /// otherwise) on the cubic or simplex lattice. The name is the
    /// encoding's, with the shape when it is not 16x2.
    pub fn grids(&self) -> Result<Vec<(String, ngp::core::config::HashGridConfig)>> {
        use ngp::core::config::{HashGridConfig, Lattice};
        let mut grids = Vec::new();
        for e in &self.encoding {
            let lattice = match e.as_str() {
                "hash" => Lattice::Cubic,
                "simplex" => Lattice::Simplex,
                o => anyhow::bail!("unknown encoding {o:?} for bench field (hash, simplex)"),
            };
            for &(levels, features) in &self.grid {
                let grid = HashGridConfig { lattice, ..HashGridConfig::nerf(1.0) }.with_levels(levels, features);
                let name = if (levels, features) == (16, 2) { e.clone() } else { format!("{e} {levels}x{features}") };
                grids.push((name, grid));
            }
        }
        Ok(grids)
    }
}

#[derive(Args)]
pub struct ImageArgs {
    pub image: PathBuf,
    /// Training times (seconds) at which the full-image PSNR is measured.
    #[arg(long, value_delimiter = ',', default_values_t = [5.0f64, 15.0, 60.0])]
    pub at: Vec<f64>,
    #[command(flatten)]
    pub train: crate::options::TrainOptions,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(c: BenchCommand) -> Result<()> {
    match c {
        BenchCommand::Sdf(a) => a.train.crop.refuse("SDF benchmarks").and_then(|()| crate::sdf::bench(a)),
        BenchCommand::Field(a) => field(a),
        BenchCommand::Image(a) => a.train.crop.refuse("image benchmarks").and_then(|()| image(a)),
        BenchCommand::Nerf(a) => crate::nerf::bench(a),
        BenchCommand::View(a) => crate::bench_view::bench(a),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[derive(Serialize)]
struct FieldRow {
    encoding: String,
    batch: usize,
    threads: usize,
    train_samples_per_sec: f64,
    inference_samples_per_sec: f64,
    train_trials: Vec<f64>,
    inference_trials: Vec<f64>,
    n_params: usize,
}

fn field(a: FieldArgs) -> Result<()> {
    let grids = a.grids()?;
    if let Some(ctx) = a.device.pick()? {
        return bench_field(&ctx, &a, &grids);
    }
    println!(
        "standard NeRF field: grid L=16 F=2 T=2^19 N_min=16 N_max=2048 (or --grid's L x F), density 32->64->16, colour 31->64->64->3"
    );
    println!(
        "CPU, {} threads, {} s per measurement, median of {} trials (encodings interleaved)",
        rayon::current_num_threads(),
        a.seconds,
        a.trials
    );
    println!(
        "{:>12} | {:>8} | {:>22} | {:>22} | {:>9}",
        "encoding", "batch", "train samples/s", "inference samples/s", "params"
    );
    let mut rows = Vec::new();
    for &b in &a.batch {
        // Trial t of every encoding before trial t + 1 of any: the machine's
        // drift falls on all of them alike.
        let mut runs: Vec<Vec<ngp::core::bench::FieldBench>> = vec![Vec::new(); grids.len()];
        for _ in 0..a.trials.max(1) {
            for (g, (_, grid)) in grids.iter().enumerate() {
                runs[g].push(ngp::core::bench::bench_nerf_field(grid, b, a.seconds));
            }
        }
        for ((name, _), runs) in grids.iter().zip(runs) {
            let tr: Vec<f64> = runs.iter().map(|r| r.train_samples_per_sec).collect();
            let inf: Vec<f64> = runs.iter().map(|r| r.inference_samples_per_sec).collect();
            let row = FieldRow {
                encoding: name.clone(),
                batch: b,
                threads: runs[0].threads,
                train_samples_per_sec: median(tr.clone()),
                inference_samples_per_sec: median(inf.clone()),
                train_trials: tr,
                inference_trials: inf,
                n_params: runs[0].n_params,
            };
            println!(
                "{:>12} | {:>8} | {:>22.0} | {:>22.0} | {:>9}",
                name, b, row.train_samples_per_sec, row.inference_samples_per_sec, row.n_params
            );
            rows.push(row);
        }
    }
    write_json(a.json, &rows)
}

#[derive(Serialize)]
struct ImagePoint {
    seconds: f64,
    steps: u32,
    psnr_db: f64,
    psnr_srgb_db: f64,
    samples_per_sec: f64,
}

#[derive(Serialize)]
struct ImageReport {
    image: String,
    width: u32,
    height: u32,
    batch: u32,
    /// Where it ran ("the CPU with N threads" or "the GPU <adapter>").
    device: String,
    points: Vec<ImagePoint>,
    peak_rss_bytes: Option<u64>,
    /// GPU work per step (`null` on the CPU).
    per_step: Option<PerStep>,
    per_kernel: Option<ngp::gpu::profile::KernelTimes>,
}

/// `ngp bench image`: full-image PSNR after given training times, on
/// either backend through the one trainer handle.
fn image(a: ImageArgs) -> Result<()> {
    let gpu = a.train.device.pick()?;
    let storage = match &gpu {
        Some(ctx) => a.train.device.storage(ctx)?,
        None => ngp::gpu::shaders::Storage::F32,
    };
    let target = load_target(&a.image)?;
    let cfg = image_config(&a.train)?;
    let (w, h, batch) = (target.width, target.height, cfg.batch_size);
    let mut t = ngp::Trainer::image(cfg, &target, a.train.seed, &gpu.into(), storage)?;
    println!("image {} ({w}x{h}), batch {batch}, on {}", a.image.display(), t.where_());
    println!("mean linear value {:.3}", t_mean(&target));
    println!(
        "{:>8} | {:>7} | {:>15} | {:>13} | {:>12}",
        "seconds", "steps", "PSNR linear dB", "PSNR sRGB dB", "M samples/s"
    );
    let mut points = Vec::new();
    let mut at = a.at.clone();
    at.sort_by(|x, y| x.total_cmp(y));
    let mut done = 0.0;
    for &s in &at {
        // `train` counts only training time; the PSNR evaluation sits outside it.
        let mut rate = 0.0;
        t.train(Budget::seconds(s - done), u32::MAX, &mut |e, _| {
            if let Some((p, _)) = e.step() {
                rate = p.samples_per_sec
            }
        })?;
        done = s;
        let (lin, srgb) = crate::device::psnr_both(&t.image_render(w, h)?, &target);
        let p =
            ImagePoint { seconds: s, steps: t.steps_taken(), psnr_db: lin, psnr_srgb_db: srgb, samples_per_sec: rate };
        println!("{s:>8.1} | {:>7} | {lin:>15.2} | {srgb:>13.2} | {:>12.3}", p.steps, rate / 1e6);
        points.push(p);
    }
    let (per_step, per_kernel) = crate::output::gpu_work(&mut t)?;
    let peak = ngp::core::mem::peak_rss_bytes();
    if let Some(b) = peak {
        println!("peak memory {}", crate::output::fmt_bytes(b));
    }
    let r = ImageReport {
        image: a.image.display().to_string(),
        width: w,
        height: h,
        batch,
        device: t.where_(),
        points,
        peak_rss_bytes: peak,
        per_step,
        per_kernel,
    };
    write_json(a.json, &r)
}

fn t_mean(img: &ngp::core::image_io::LinearImage) -> f64 {
    img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len() as f64
}

/// `ngp bench field --device gpu`: the standard NeRF field on the GPU, and
/// the CPU's measurement of the same field in the same run for the ratio.
fn bench_field(
    ctx: &GpuContext,
    a: &crate::bench::FieldArgs,
    grids: &[(String, ngp::core::config::HashGridConfig)],
) -> Result<()> {
    let storage = a.device.storage(ctx)?;
    println!("standard NeRF field: grid L=16 F=2 T=2^19 N_min=16 N_max=2048, density 32->64->16, colour 31->64->64->3");
    println!(
        "GPU {} (forward storage {storage:?}) vs CPU ({} threads), {} s per measurement, median of {} trials",
        ctx.info.name,
        rayon::current_num_threads(),
        a.seconds,
        a.trials
    );
    println!(
        "{:>8} | {:>8} | {:>16} | {:>16} | {:>16} | {:>16} | {:>11}",
        "encoding", "batch", "GPU train/s", "GPU infer/s", "CPU train/s", "CPU infer/s", "GPU/CPU t,i"
    );
    let med = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let mut rows = Vec::new();
    for &b in &a.batch {
        for (name, grid) in grids {
            let (mut gt, mut gi, mut ct, mut ci) = (vec![], vec![], vec![], vec![]);
            for _ in 0..a.trials.max(1) {
                let g = ngp::gpu::bench::bench_nerf_field_gpu(ctx, grid, b, a.seconds, storage)?;
                let c = ngp::core::bench::bench_nerf_field(grid, b, a.seconds);
                gt.push(g.train_samples_per_sec);
                gi.push(g.inference_samples_per_sec);
                ct.push(c.train_samples_per_sec);
                ci.push(c.inference_samples_per_sec);
            }
            let (gt, gi, ct, ci) = (med(gt), med(gi), med(ct), med(ci));
            println!(
                "{name:>8} | {b:>8} | {gt:>16.0} | {gi:>16.0} | {ct:>16.0} | {ci:>16.0} | {:>5.2},{:>5.2}",
                gt / ct,
                gi / ci
            );
            rows.push(serde_json::json!({"encoding": name, "batch": b, "adapter": ctx.info.name,
                "storage": format!("{storage:?}"),
                "gpu_train_samples_per_sec": gt, "gpu_inference_samples_per_sec": gi,
                "cpu_train_samples_per_sec": ct, "cpu_inference_samples_per_sec": ci,
                "train_samples_per_sec": gt, "inference_samples_per_sec": gi,
                "cpu_threads": rayon::current_num_threads()}));
        }
    }
    crate::output::write_json(a.json.clone(), &rows)
}
