//! `ngp ablate`: seed 001's comparison of samplers and encodings on one
//! scene with depth ground truth. Each row trains in its own process (so
//! its peak memory is its own) and is then evaluated on the test split.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde_json::Value;

#[derive(clap::Args)]
pub struct AblateArgs {
    /// Scene folder with depth maps (NeRF-synthetic layout, e.g. from `ngp synth`).
    pub dir: PathBuf,
    /// Working folder: one sub-folder per row.
    #[arg(long)]
    pub out: PathBuf,
    /// Rays per step (the seed: 8192).
    #[arg(long, default_value_t = 8192)]
    pub rays: u32,
    /// Training steps (the seed: 1200).
    #[arg(long, default_value_t = 1200)]
    pub steps: u32,
    /// Finest grid resolution of every row (a dense grid at instant-ngp's
    /// 2048 would need about 100 GiB).
    #[arg(long, default_value_t = 256.0)]
    pub max_resolution: f32,
    /// Rows to run (A, B, C, D).
    #[arg(long, value_delimiter = ',', default_values_t = ["A".to_string(), "B".into(), "C".into(), "D".into()])]
    pub rows: Vec<String>,
    /// Also write the table (markdown) here.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    #[arg(long, default_value_t = 1337)]
    pub seed: u64,
    #[command(flatten)]
    pub device: crate::device::DeviceArgs,
}

struct Row {
    key: &'static str,
    what: &'static str,
    flags: &'static [&'static str],
}

const ROWS: [Row; 4] = [
    Row {
        key: "A",
        what: "hash + proposal (32 + 32 samples)",
        flags: &["--sampler", "proposal", "--samples", "32,32"],
    },
    Row { key: "B", what: "hash, 64 uniform samples", flags: &["--sampler", "uniform", "--samples", "64"] },
    Row {
        key: "C",
        what: "dense grid, 64 uniform samples",
        flags: &["--encoding", "dense", "--sampler", "uniform", "--samples", "64"],
    },
    Row { key: "D", what: "hash + occupancy grid (instant-ngp)", flags: &[] },
];

fn read_json(p: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: malformed JSON", p.display()))
}

/// `--device` as the rows' `train` and `eval` take it.
fn device_flag(a: &AblateArgs) -> &'static str {
    use crate::device::Device;
    match a.device.device {
        Device::Cpu => "cpu",
        Device::Auto => "auto",
        Device::Gpu => "gpu",
    }
}

pub fn run(a: AblateArgs) -> Result<()> {
    if a.device.f16 {
        bail!("--f16: the ablation trains in f32");
    }
    let device = device_flag(&a);
    let exe = std::env::current_exe().context("cannot find the ngp executable")?;
    if !a.dir.join("transforms_train.json").exists() {
        bail!(
            "{}: expected a NeRF-synthetic scene folder (transforms_train.json), e.g. from `ngp synth`",
            a.dir.display()
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: cannot create folder", a.out.display()))?;
    let mut lines = vec![
        format!(
            "| row | model | device | training time | peak memory | depth RMSE | test PSNR | fine-network evaluations per ray |"
        ),
        "| --- | --- | --- | --- | --- | --- | --- | --- |".to_string(),
    ];
    let mut times = std::collections::HashMap::new();
    let mut rmses = std::collections::HashMap::new();
    for row in ROWS.iter().filter(|r| a.rows.iter().any(|k| k.eq_ignore_ascii_case(r.key))) {
        let dir = a.out.join(row.key);
        let (steps, rays, res, seed) =
            (a.steps.to_string(), a.rays.to_string(), a.max_resolution.to_string(), a.seed.to_string());
        let mut args = vec![
            "train",
            a.dir.to_str().context("scene path is not UTF-8")?,
            "--out",
            dir.to_str().context("output path is not UTF-8")?,
            "--steps",
            &steps,
            "--rays-per-step",
            &rays,
            "--max-resolution",
            &res,
            "--seed",
            &seed,
            "--snapshot-every",
            "0",
            "--quiet",
            "--device",
            device,
        ];
        let tj = dir.join("train.json");
        let tjs = tj.to_str().context("output path is not UTF-8")?.to_string();
        args.extend(["--json", &tjs]);
        args.extend(row.flags);
        println!("row {}: {} ...", row.key, row.what);
        let o = Command::new(&exe).args(&args).output().context("cannot run ngp train")?;
        if !o.status.success() {
            let err = String::from_utf8_lossy(&o.stderr).trim().to_string();
            println!("row {} failed: {err}", row.key);
            lines.push(format!("| {} | {} | | failed: {} | | | | |", row.key, row.what, err.replace('|', "/")));
            continue;
        }
        let ej = dir.join("eval.json");
        let snap = dir.join("snapshot.ngp");
        let o = Command::new(&exe)
            .args(["eval", snap.to_str().unwrap_or_default(), a.dir.to_str().unwrap_or_default()])
            .args(["--json", ej.to_str().unwrap_or_default(), "--device", device])
            // Rows are compared at full size, with their depth RMSE.
            .arg("--full-size")
            .output()
            .context("cannot run ngp eval")?;
        if !o.status.success() {
            bail!("row {}: eval failed: {}", row.key, String::from_utf8_lossy(&o.stderr).trim());
        }
        let (t, e) = (read_json(&tj)?, read_json(&ej)?);
        let secs = t["train_seconds"].as_f64().unwrap_or(f64::NAN);
        let rss = t["peak_rss_bytes"].as_f64().unwrap_or(f64::NAN) / (1u64 << 30) as f64;
        let evals = t["field_evals_per_ray"].as_f64().unwrap_or(f64::NAN);
        let rmse = e["mean_depth_rmse"].as_f64().unwrap_or(f64::NAN);
        let psnr = e["mean_psnr"].as_f64().unwrap_or(f64::NAN);
        let on = t["device"].as_str().unwrap_or("?").trim_start_matches("the ").to_string();
        times.insert(row.key, secs);
        rmses.insert(row.key, rmse);
        let line = format!(
            "| {} | {} | {on} | {:.1} min ({secs:.0} s) | {rss:.2} GiB | {rmse:.4} | {psnr:.2} dB | {evals:.1} |",
            row.key,
            row.what,
            secs / 60.0
        );
        println!("{line}");
        lines.push(line);
    }
    let mut notes = Vec::new();
    if let (Some(ta), Some(tb)) = (times.get("A"), times.get("B")) {
        notes.push(format!("A is {:.2}x faster than B (target >= 1.3x).", tb / ta));
    }
    if let (Some(ra), Some(rb)) = (rmses.get("A"), rmses.get("B")) {
        notes.push(format!("A's depth RMSE is {:+.1}% of B's (target within 5%).", (ra / rb - 1.0) * 100.0));
    }
    let table = lines.join("\n") + "\n\n" + &notes.join("\n") + "\n";
    println!("\n{table}");
    if let Some(p) = a.markdown {
        crate::output::ensure_parent(&p)?;
        std::fs::write(&p, &table).with_context(|| format!("{}: cannot write", p.display()))?;
        println!("wrote {}", p.display());
    }
    Ok(())
}
