//! The examples' arguments: `INPUT [--steps N] [--out DIR] [--device cpu|gpu|auto]`.

use std::path::PathBuf;

use ngp::Backend;
use ngp::gpu::{AdapterPolicy, GpuContext};

/// What an example was asked to do.
pub struct Args {
    pub input: PathBuf,
    pub steps: u32,
    pub out: PathBuf,
    /// `cpu`, `gpu` (any adapter, software ones included) or `auto` (a hardware GPU when there is one).
    pub device: String,
}

impl Args {
    /// Parses the command line, with `input` and `steps` as defaults.
    pub fn parse(input: &str, steps: u32) -> Result<Self, String> {
        let mut a = Args { input: input.into(), steps, out: "run".into(), device: "cpu".into() };
        let mut it = std::env::args().skip(1);
        while let Some(s) = it.next() {
            let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
            match s.as_str() {
                "--steps" => a.steps = value("--steps")?.parse().map_err(|e| format!("--steps: {e}"))?,
                "--out" => a.out = value("--out")?.into(),
                "--device" => a.device = value("--device")?,
                _ if s.starts_with("--") => return Err(format!("unknown option {s}")),
                _ => a.input = s.into(),
            }
        }
        Ok(a)
    }

    /// The backend `--device` names (`auto`: a hardware GPU if `usable`
    /// says the primitive's configuration runs there, else the CPU).
    pub fn backend(&self, usable: bool) -> Result<Backend, Box<dyn std::error::Error>> {
        Ok(match self.device.as_str() {
            "cpu" => Backend::Cpu,
            "gpu" => Backend::Gpu(GpuContext::new(AdapterPolicy::AllowSoftware)?),
            "auto" => match GpuContext::new(AdapterPolicy::HardwareOnly) {
                Ok(ctx) if usable => Backend::Gpu(ctx),
                _ => Backend::Cpu,
            },
            d => return Err(format!("--device {d}: expected cpu, gpu or auto").into()),
        })
    }

    /// `DIR/snapshot.ngp`, the folder made.
    pub fn snapshot_path(&self) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(&self.out)?;
        Ok(self.out.join("snapshot.ngp"))
    }
}
