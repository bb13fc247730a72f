//! Where a live preview's time goes: trains a scene (alone, no viewer)
//! and, at chosen steps, times the first grid update / training steps and
//! a preview render of the viewer's home view at two early-stop
//! transmittances, with samples evaluated per ray.
//!
//! cargo run --release -p ngp-viewer --example preview_profile -- DIR [STEPS...]

use ngp::core::nerf::render::{RenderOut, RenderQuality};
use std::time::Instant;

use ngp::core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp::core::nerf::scene::Scene;
use ngp::core::nerf::trainer::NerfTrainer;
use ngp_viewer::camera::{OrbitCamera, UpAxis};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = args.first().ok_or_else(|| anyhow::anyhow!("usage: preview_profile DIR [STEPS...]"))?;
    let mut at: Vec<u32> = args[1..].iter().map(|s| s.parse()).collect::<Result<_, _>>()?;
    if at.is_empty() {
        at = vec![0, 1, 17, 50, 100, 200];
    }
    let scene = Scene::load(dir.as_ref(), "train")?;
    let frame = SceneFrame::of(&scene);
    let model = NerfModel::new(NerfConfig::for_aabb_scale(scene.aabb_scale), frame, 0)?;
    let mut probe = NerfTrainer::new(model.clone(), scene.clone(), 0)?;
    let t0 = Instant::now();
    probe.update_grid();
    println!(
        "first grid update alone: {:.0} ms, occupancy {:.1}%",
        t0.elapsed().as_secs_f64() * 1e3,
        probe.model.grid.occupancy() * 100.0
    );
    drop(probe);
    let mut t = NerfTrainer::new(model, scene, 0)?;
    let (w, h) = (256u32, 232u32);
    let (f, k) = OrbitCamera::home(UpAxis::Z).nerf_view(w, h);
    let bg = t.model.eval_background();
    for &s in &at {
        while t.model.step < s {
            let t0 = Instant::now();
            let st = t.step();
            let dt = t0.elapsed().as_secs_f64();
            if t.model.step <= 2 || t.model.step % 16 == 1 {
                println!(
                    "step {} {:.0} ms ({} rays, {:.1} marched/ray, {:.1} used/ray, occupancy {:.1}%)",
                    t.model.step,
                    dt * 1e3,
                    st.rays,
                    st.samples_marched as f64 / st.rays as f64,
                    st.samples_used as f64 / st.rays as f64,
                    t.model.grid.occupancy() * 100.0
                );
            }
        }
        let rays: Vec<_> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| ngp::core::nerf::camera::ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
            .collect();
        let n = rays.len();
        let t0 = Instant::now();
        let hits = t.model.trace_occupancy(&rays).iter().filter(|h| h.is_some()).count();
        println!(
            "  at step {s}: walking the grid alone (first occupied cell per ray): {:.0} ms, {:.0}% of rays meet an occupied cell",
            t0.elapsed().as_secs_f64() * 1e3,
            hits as f64 * 100.0 / n as f64
        );
        let mut reference = None;
        for (min_t, cone) in [(1e-4f32, 0.0f32), (0.01, 0.0), (0.01, 1.0 / k.fx)] {
            let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
            let t0 = Instant::now();
            let samples = t.model.render(
                &rays,
                bg,
                min_t,
                RenderQuality::Interactive { cone_angle: cone },
                RenderOut::of(&mut c, &mut d, &mut o),
            );
            let dt = t0.elapsed().as_secs_f64();
            let psnr = reference.as_ref().map_or(f64::INFINITY, |r: &Vec<f32>| ngp::core::metrics::psnr(&c, r));
            println!(
                "  at step {s}: {w}x{h} min_t {min_t} cone {cone:.4}: {:.0} ms, {:.1} samples/ray ({:.2} M samples/s), PSNR vs min_t 1e-4 and trained steps {psnr:.1} dB",
                dt * 1e3,
                samples as f64 / n as f64,
                samples as f64 / dt / 1e6,
            );
            reference.get_or_insert(c);
        }
    }
    // PREVIEW_REPEAT=N: N more preview renders at the last step (for perf).
    let repeat: usize = std::env::var("PREVIEW_REPEAT").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    if repeat > 0 {
        let rays: Vec<_> = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| ngp::core::nerf::camera::ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
            .collect();
        let n = rays.len();
        let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
        let t0 = Instant::now();
        for _ in 0..repeat {
            t.model.render(
                &rays,
                bg,
                0.01,
                RenderQuality::Interactive { cone_angle: 1.0 / k.fx },
                RenderOut::of(&mut c, &mut d, &mut o),
            );
        }
        println!("{repeat} preview renders: {:.0} ms each", t0.elapsed().as_secs_f64() * 1e3 / repeat as f64);
    }
    let t0 = Instant::now();
    t.update_grid();
    println!("one grid update at step {}: {:.0} ms", t.model.step, t0.elapsed().as_secs_f64() * 1e3);
    Ok(())
}
