use clap::Parser;

/// Interactive viewer for ngp scenes and snapshots.
#[derive(Parser)]
#[command(name = "ngp-viewer")]
struct Cli {
    #[command(flatten)]
    args: ngp_viewer::ViewArgs,
}

fn main() -> anyhow::Result<()> {
    // SAFETY: no other thread exists yet.
    unsafe { ngp::gpu::quiet_vulkan_layers() };
    ngp_viewer::run(Cli::parse().args)
}
