//! Fits an image (.png, .jpg, .exr) through the library handle, writes
//! `DIR/snapshot.ngp` (which `ngp render` reads) and a render at twice the
//! size as `DIR/render_2x.png`:
//!
//! ```text
//! cargo run --release --example train_image -- assets/pattern.png --steps 500 --out run/pattern [--device gpu]
//! cargo run --release -p ngp-cli -- render run/pattern/snapshot.ngp --out run/pattern_2k.png --width 2048 --height 2048
//! ```

#[path = "common/args.rs"]
mod args;

use ngp::Trainer;
use ngp::core::config::ImageConfig;
use ngp::core::image_io::LinearImage;
use ngp::core::progress::Budget;
use ngp::gpu::shaders::Storage;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = args::Args::parse("assets/pattern.png", 500)?;
    let target = LinearImage::load(&a.input)?;
    let backend = a.backend(true)?;
    let mut t = Trainer::image(ImageConfig::default(), &target, 1337, &backend, Storage::F32)?;
    println!("fitting {} for {} steps on {}", a.input.display(), a.steps, t.where_());
    t.train(Budget::steps(a.steps), 100, &mut |e, _| {
        let Some((p, _)) = e.step() else { return };
        println!("step {:>5}  loss {:.6}  PSNR {:5.2} dB", p.step, p.loss, p.psnr)
    })?;
    let snap = a.snapshot_path()?;
    t.snapshot()?.save(&snap)?;
    let render = a.out.join("render_2x.png");
    t.image_render(target.width * 2, target.height * 2)?.save(&render)?;
    println!("wrote {} and {}", snap.display(), render.display());
    Ok(())
}
