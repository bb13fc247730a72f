fn main() -> anyhow::Result<()> {
    let Some(path) = std::env::args_os().nth(1) else {
        anyhow::bail!("usage: ngp-viewer SNAPSHOT");
    };
    ngp_viewer::run(std::path::Path::new(&path))
}
