//! Times the viewer's interactive NeRF preview of a snapshot on the CPU:
//! the home view at 256 x 232 (rays stop at transmittance 0.01 and step a
//! pixel's footprint, as the viewer renders while training), repeated.
//!
//! cargo run --release -p ngp-viewer --example preview_bench -- SNAPSHOT [REPEATS]
//!
//! `TILE=N`: rays per `Chain::work` call; `FLUSH_MB=M`: between tiles, write
//! M MiB (as a training step evicts the caches in the viewer; not timed);
//! `DUMP=PATH`: write the preview's colour, depth and opacity (f32s);
//! `REF=PATH`: the same of an evaluation-quality render of the same rays.

use ngp::core::nerf::render::{RenderOut, RenderQuality};
use std::time::Instant;

use ngp::core::nerf::model::NerfModel;
use ngp::core::snapshot::Snapshot;
use ngp_viewer::camera::{OrbitCamera, UpAxis};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = std::path::PathBuf::from(
        args.first().ok_or_else(|| anyhow::anyhow!("usage: preview_bench SNAPSHOT [REPEATS]"))?,
    );
    let repeats: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let m = NerfModel::from_snapshot(&Snapshot::load(&path)?, &path)?;
    let (w, h) = (256u32, 232u32);
    let (f, k) = OrbitCamera::home(UpAxis::Z).nerf_view(w, h);
    let rays: Vec<_> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| ngp::core::nerf::camera::ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
        .collect();
    let n = rays.len();
    let bg = m.eval_background();
    let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
    let mut times = Vec::new();
    let mut samples = 0;
    for _ in 0..repeats {
        let t0 = Instant::now();
        samples = m.render(
            &rays,
            bg,
            0.01,
            RenderQuality::Interactive { cone_angle: 1.0 / k.fx },
            RenderOut::of(&mut c, &mut d, &mut o),
        );
        times.push(t0.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    // Colour, depth and opacity as little-endian f32s.
    let dump = |path: std::ffi::OsString, c: &[f32], d: &[f32], o: &[f32]| {
        let bytes: Vec<u8> = c.iter().chain(d).chain(o).flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(path, bytes)
    };
    if let Some(out) = std::env::var_os("DUMP") {
        dump(out, &c, &d, &o)?;
    }
    if let Some(out) = std::env::var_os("REF") {
        // The evaluation-quality render of the same rays, for comparison.
        m.render(&rays, bg, 1e-4, RenderQuality::Eval, RenderOut::of(&mut c, &mut d, &mut o));
        dump(out, &c, &d, &o)?;
    }
    // As the viewer renders it: a progressive chain (64, 128, 256 px
    // passes) in tiles of TILE rays, one `Chain::work` call per tile.
    let tile: usize = std::env::var("TILE").ok().and_then(|v| v.parse().ok()).unwrap_or(4096);
    let vm = std::sync::Arc::new(ngp_viewer::render::ViewModel::Nerf(Box::new(m.clone())));
    let spec = ngp_viewer::render::ViewSpec {
        camera: OrbitCamera::home(UpAxis::Z),
        training_view: None,
        mode: ngp_viewer::render::Mode::Colour,
    };
    let views = ngp_viewer::render::TrainingViews::default();
    let mut chain_times = Vec::new();
    let mut flush = vec![0f32; std::env::var("FLUSH_MB").ok().and_then(|v| v.parse::<usize>().ok()).unwrap_or(0) << 18];
    for _ in 0..repeats {
        let t0 = Instant::now();
        let mut c = ngp_viewer::render::Chain::new(vm.clone(), spec, w, h, 64, &views);
        let mut tiles = 0;
        let mut flushed = 0.0;
        while !c.finished() {
            c.work(tile, &views);
            tiles += 1;
            if !flush.is_empty() {
                let t1 = Instant::now();
                use rayon::prelude::*;
                flush.par_chunks_mut(1 << 16).for_each(|ch| {
                    for v in ch.iter_mut() {
                        *v += 1.0;
                    }
                });
                flushed += t1.elapsed().as_secs_f64();
            }
        }
        chain_times.push((t0.elapsed().as_secs_f64() - flushed, tiles));
    }
    chain_times.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (ct, tiles) = chain_times[chain_times.len() / 2];
    println!("progressive chain in tiles of {tile} rays: median {:.0} ms ({tiles} tiles)", ct * 1e3);
    println!(
        "{} step {}: {w}x{h} preview, median {:.0} ms, best {:.0} ms over {repeats}, {:.1} samples/ray",
        path.display(),
        m.step,
        times[times.len() / 2] * 1e3,
        times[0] * 1e3,
        samples as f64 / n as f64
    );
    Ok(())
}
