//! Fits an image (.png, .jpg, .exr) through the library handle, writes a
//! snapshot that `ngp render` reads and a render at twice the size:
//!
//! ```text
//! cargo run --release -p ngp --example train_image -- assets/pattern.png 500 run/pattern.ngp
//! cargo run --release -p ngp-cli -- render run/pattern.ngp --out run/pattern_2k.png --width 2048 --height 2048
//! ```

use std::path::PathBuf;

use ngp::core::config::ImageConfig;
use ngp::core::image_io::LinearImage;
use ngp::core::progress::Budget;
use ngp::gpu::shaders::Storage;
use ngp::{Backend, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let image = PathBuf::from(args.next().unwrap_or_else(|| "assets/pattern.png".into()));
    let steps: u32 = args.next().map_or(Ok(500), |s| s.parse())?;
    let out = PathBuf::from(args.next().unwrap_or_else(|| "image.ngp".into()));

    let target = LinearImage::load(&image)?;
    let mut t = Trainer::image(ImageConfig::default(), &target, 1337, &Backend::Cpu, Storage::F32)?;
    t.train(Budget::steps(steps), 100, &mut |p, _, _| {
        println!("step {:>5}  loss {:.6}  PSNR {:5.2} dB", p.step, p.loss, p.psnr)
    })?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    t.snapshot()?.save(&out)?;
    let render = out.with_extension("png");
    t.image_render(target.width * 2, target.height * 2)?.save(&render)?;
    println!("wrote {} and {}", out.display(), render.display());
    Ok(())
}
