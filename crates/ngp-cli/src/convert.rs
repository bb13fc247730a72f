//! `ngp convert DIR --to colmap --out OUT`: a transforms scene's cameras as
//! a COLMAP model (`OUT/sparse/0/`, binary or `--text`), for checking the
//! COLMAP loader against a scene whose cameras are known (docs/BENCHMARKS.md's
//! fox table). COLMAP needs sparse points; a converter has none, so it
//! writes a lattice of [`LATTICE`]^3 points filling [`LATTICE_FILL`] of the
//! scene's bounding cube (so the loader's point bound gives back the
//! scene's `aabb_scale`): a stand-in, not a triangulation.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use ngp::core::nerf::colmap::write::{Encoding, write_model};
use ngp::core::nerf::colmap::{MODEL_DIRS, model_of_scene};
use ngp::core::nerf::scene::{Scene, SceneFormat, detect, transforms_path};

/// Points per side of the lattice written as `points3D`.
pub const LATTICE: usize = 10;
/// The fraction of the bounding cube's side the lattice spans.
pub const LATTICE_FILL: f32 = 0.9;

#[derive(clap::Args)]
pub struct ConvertArgs {
    /// A scene folder with transforms.json or transforms_train.json.
    pub input: PathBuf,
    /// The output format: `colmap`.
    #[arg(long)]
    pub to: String,
    /// The output scene folder (the model goes to OUT/sparse/0/).
    #[arg(long)]
    pub out: PathBuf,
    /// Write COLMAP's text format instead of its binary one.
    #[arg(long)]
    pub text: bool,
    /// Leave out frames whose image file is missing.
    #[arg(long)]
    pub skip_missing_images: bool,
}

pub fn run(a: ConvertArgs) -> Result<()> {
    if a.to != "colmap" {
        bail!("--to {:?} is not a known output (colmap)", a.to);
    }
    let format = detect(&a.input)?;
    if format == SceneFormat::Colmap {
        bail!("{}: is a COLMAP folder already", a.input.display());
    }
    let file = transforms_path(&a.input, format, "train");
    let (mut scene, mut paths) = Scene::load_cameras(&file, format)?;
    if a.skip_missing_images {
        let keep: Vec<bool> = paths.iter().map(|p| p.exists()).collect();
        scene.retain_frames(&mut paths, &keep);
    }
    if scene.frames.is_empty() {
        bail!("{}: no frame has an existing image", file.display());
    }
    for (f, p) in scene.frames.iter_mut().zip(&paths) {
        // COLMAP names an image by its file name (NeRF-synthetic paths may omit `.png`).
        f.name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if f.intrinsics.width == 0 {
            let (w, h) = image::image_dimensions(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            f.intrinsics.fill_size(w, h);
        }
    }
    let model =
        model_of_scene(&scene, &lattice(scene.aabb_scale)).map_err(|m| anyhow::anyhow!("{}: {m}", file.display()))?;
    let sparse = a.out.join(MODEL_DIRS[0]);
    write_model(&sparse, &model, if a.text { Encoding::Text } else { Encoding::Binary })?;
    println!(
        "wrote {} cameras, {} images and {} lattice points to {} (COLMAP {})",
        model.cameras.len(),
        model.images.len(),
        model.points.len(),
        sparse.display(),
        if a.text { "text" } else { "binary" }
    );
    link_images(&a.out, &paths)
}

/// [`LATTICE`]^3 points spanning [`LATTICE_FILL`] of the cube of side
/// `aabb_scale` centred on (0.5, 0.5, 0.5), in the unit-cube frame.
fn lattice(aabb_scale: f32) -> Vec<[f32; 3]> {
    let half = 0.5 * aabb_scale * LATTICE_FILL;
    let at = |i: usize| 0.5 - half + 2.0 * half * i as f32 / (LATTICE - 1) as f32;
    (0..LATTICE * LATTICE * LATTICE)
        .map(|i| [at(i % LATTICE), at(i / LATTICE % LATTICE), at(i / (LATTICE * LATTICE))])
        .collect()
}

/// Links OUT/images to the photos' folder when they all share one (unix),
/// else says where they must go.
fn link_images(out: &Path, paths: &[PathBuf]) -> Result<()> {
    let dir = paths[0].parent().map(Path::to_path_buf).unwrap_or_default();
    let link = out.join("images");
    if !paths.iter().all(|p| p.parent() == Some(dir.as_path())) || link.exists() {
        println!("put the photos in {} (COLMAP image names are file names)", link.display());
        return Ok(());
    }
    let target = std::fs::canonicalize(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    #[cfg(unix)]
    std::os::unix::fs::symlink(&target, &link).map_err(|e| anyhow::anyhow!("{}: cannot link: {e}", link.display()))?;
    #[cfg(not(unix))]
    println!("copy or link {} to {}", target.display(), link.display());
    println!("linked {} -> {}", link.display(), target.display());
    Ok(())
}
