//! Masked training frames (nerfstudio `mask_path`) on the device: the
//! rays' pixels against `schedule::training_ray`'s rule (a masked frame's
//! pixel drawn uniformly among those its mask keeps) from the Rust mirror
//! of the random numbers.

use ngp_core::nerf::camera::ray;
use ngp_core::nerf::schedule::target_on_background;

use crate::context::test_context;
use crate::march::RAY_GEO_FLOATS;
use crate::nerf_train::GpuNerfTrainer;
use crate::parity_nerf::{model, rays_only, scene};
use crate::sample::uniform;

/// A batch's rays with two masked frames (the first keeps a disc and every
/// ninth column: many runs; the second a few scattered pixels, the last
/// pixel of the image among them), the others unmasked: each ray's frame,
/// pixel (the k-th kept pixel, k from the mirrored random number), origin
/// and direction (atol 1e-5) and target colour (atol 1e-6) as the CPU
/// computes them from the mirrored draw; rays fall in both masked frames.
#[test]
fn masked_frames_draw_among_their_kept_pixels() {
    let Some(ctx) = test_context() else { return };
    let mut sc = scene("train");
    let (w, h) = (sc.images[0].width, sc.images[0].height);
    let disc = |p: u32| {
        let (dx, dy) = ((p % w) as f32 - 0.5 * w as f32, (p / w) as f32 - 0.4 * h as f32);
        dx * dx + dy * dy < (0.25 * w as f32).powi(2) || (p % w).is_multiple_of(9)
    };
    sc.masks = vec![None; sc.frames.len()];
    sc.masks[0] = Some((0..w * h).filter(|&p| disc(p)).collect());
    let (w1, h1) = (sc.images[1].width, sc.images[1].height);
    sc.masks[1] = Some(vec![0, 1, 2, 5 * w1 + 7, w1 * h1 - 1]);
    let n_rays = 512;
    let m = model(&sc, 1.0, n_rays as u32);
    let seed = 13u32;
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, seed as u64).unwrap();
    rays_only(&mut t, n_rays);
    let geo: Vec<f32> = ctx.read("geo", &t.bufs.ray_geo, n_rays * RAY_GEO_FLOATS).unwrap();
    let rays: Vec<f32> = ctx.read("rays", &t.bufs.rays, n_rays * 6).unwrap();
    let mut in_masked = [0usize; 2];
    for r in 0..n_rays {
        let u = |j: u32| uniform(seed, 0, r as u32 * 16 + j);
        let f = ((u(0) * sc.frames.len() as f32) as usize).min(sc.frames.len() - 1);
        let (fr, im) = (&sc.frames[f], &sc.images[f]);
        let (x, y) = match &sc.masks[f] {
            Some(keep) => {
                in_masked[f] += 1;
                let p = keep[((u(1) * keep.len() as f32) as usize).min(keep.len() - 1)];
                (p % im.width, p / im.width)
            }
            None => (
                ((u(1) * im.width as f32) as u32).min(im.width - 1),
                ((u(2) * im.height as f32) as u32).min(im.height - 1),
            ),
        };
        let cr = ray(fr, &fr.intrinsics, x as f32 + u(3), y as f32 + u(4));
        let g = &geo[r * RAY_GEO_FLOATS..(r + 1) * RAY_GEO_FLOATS];
        for k in 0..3 {
            assert!((g[k] - cr.origin[k]).abs() < 1e-5, "ray {r} (frame {f}) origin {g:?} vs {cr:?}");
            assert!(
                (g[3 + k] - cr.dir[k]).abs() < 1e-5,
                "ray {r} (frame {f}, pixel {x} {y}) direction {g:?} vs {cr:?}"
            );
        }
        let bg = [u(5), u(6), u(7)];
        let tgt = target_on_background(im.pixel(x, y), bg);
        for k in 0..3 {
            assert!((rays[r * 6 + 3 + k] - tgt[k]).abs() < 1e-6, "ray {r} target {:?} vs {tgt:?}", &rays[r * 6..]);
        }
    }
    assert!(in_masked.iter().all(|&n| n > 10), "rays in the masked frames: {in_masked:?}");
}
