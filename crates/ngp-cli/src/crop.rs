//! `--crop`: a NeRF's crop box from the command line. `ngp train` saves it
//! in the snapshot (training skips the samples outside it); `render`,
//! `eval` and `export` take it over the snapshot's own.

use anyhow::{Result, bail};
use ngp::core::nerf::crop::CropBox;
use ngp::core::nerf::model::NerfModel;

#[derive(clap::Args, Clone, Default)]
pub struct CropArgs {
    /// NeRF: crop to the box `xmin,ymin,zmin,xmax,ymax,zmax` in the scene's
    /// coordinates (transforms.json's or the COLMAP model's frame): outside
    /// it the scene is empty. Over the snapshot's own box; `none` drops it.
    #[arg(long, value_name = "BOX|none", allow_hyphen_values = true)]
    pub crop: Option<String>,
}

impl CropArgs {
    /// Sets the model's crop box when `--crop` was given; prints the box in force.
    pub fn apply(&self, model: &mut NerfModel) -> Result<()> {
        if let Some(s) = &self.crop {
            model.set_crop(CropBox::parse_option(s)?)?;
        }
        if let Some(b) = model.crop() {
            println!("crop box {b} (scene coordinates; --crop none to drop it)");
        }
        Ok(())
    }

    /// Refuses `--crop` for what is not a NeRF.
    pub fn refuse(&self, what: &str) -> Result<()> {
        if self.crop.is_some() {
            bail!("--crop applies to NeRF scenes and snapshots, not to {what}");
        }
        Ok(())
    }
}
