//! The device's training rays for what a real capture brings: masked
//! frames (nerfstudio `mask_path`: a masked frame's pixel drawn uniformly
//! among those its mask keeps, as `schedule::training_ray`) and distorted
//! lenses (OpenCV radial-tangential with k1..k4, p1, p2; the equidistant
//! fisheye), against the CPU's `camera::ray` from the Rust mirror of the
//! random numbers.

use ngp_core::nerf::camera::ray;
use ngp_core::nerf::scene::{Intrinsics, LensModel, Scene};
use ngp_core::nerf::schedule::target_on_background;

use crate::context::test_context;
use crate::march::RAY_GEO_FLOATS;
use crate::nerf_train::GpuNerfTrainer;
use crate::parity_nerf::{model, rays_only, scene};
use crate::sample::uniform;

/// Generates a training batch of `n_rays` rays of `sc` on the device and
/// checks each ray's pixel (the mirrored draw: frame, then the pixel, or
/// the k-th kept pixel of a masked frame), origin and direction (atol
/// `dir_atol`) and target colour (atol 1e-6) against the CPU's. Returns
/// the rays per frame.
fn check_rays(sc: &Scene, n_rays: usize, dir_atol: f32) -> Vec<usize> {
    let ctx = test_context().expect("a GPU");
    let m = model(sc, 1.0, n_rays as u32);
    let seed = 13u32;
    let mut t = GpuNerfTrainer::new(&ctx, &m, None, sc, seed as u64).unwrap();
    rays_only(&mut t, n_rays);
    let geo: Vec<f32> = ctx.read("geo", &t.bufs.ray_geo, n_rays * RAY_GEO_FLOATS).unwrap();
    let rays: Vec<f32> = ctx.read("rays", &t.bufs.rays, n_rays * 6).unwrap();
    let mut per_frame = vec![0usize; sc.frames.len()];
    for r in 0..n_rays {
        let u = |j: u32| uniform(seed, 0, r as u32 * 16 + j);
        let f = ((u(0) * sc.frames.len() as f32) as usize).min(sc.frames.len() - 1);
        per_frame[f] += 1;
        let (fr, im) = (&sc.frames[f], &sc.images[f]);
        let (x, y) = match sc.masks.get(f).and_then(Option::as_ref) {
            Some(keep) => {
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
            let e = (g[3 + k] - cr.dir[k]).abs();
            assert!(e < dir_atol, "ray {r} (frame {f}, pixel {x} {y}) direction {g:?} vs {cr:?}");
        }
        let tgt = target_on_background(im.pixel(x, y), [u(5), u(6), u(7)]);
        for k in 0..3 {
            assert!((rays[r * 6 + 3 + k] - tgt[k]).abs() < 1e-6, "ray {r} target {:?} vs {tgt:?}", &rays[r * 6..]);
        }
    }
    per_frame
}

/// One batch over frames that cycle through the lenses (OpenCV
/// radial-tangential with k3 and k4, the equidistant fisheye with four
/// coefficients, the fisheye with none: still a fisheye projection), two of
/// them masked (the first keeps a disc and every ninth column: many runs;
/// the second five scattered pixels, the image's first and last among
/// them): every ray's pixel is the mirrored draw's and its direction within
/// 2e-5 of `camera::ray`'s (the Newton iterations' f32 residual, the
/// device's tan), and rays fall in both masked frames and in every lens.
/// One trainer for both (building one compiles the step's pipelines).
#[test]
fn masked_frames_and_distorted_lenses_give_the_cpus_rays() {
    if test_context().is_none() {
        return;
    }
    let mut sc = scene("train");
    for (i, fr) in sc.frames.iter_mut().enumerate() {
        let k = fr.intrinsics;
        fr.intrinsics = match i % 3 {
            0 => Intrinsics { k1: 0.05, k2: -0.02, p1: 0.001, p2: -0.0005, k3: 0.004, k4: -0.001, ..k },
            1 => Intrinsics { k1: 0.03, k2: -0.01, k3: 0.002, k4: -0.0005, lens: LensModel::Fisheye, ..k },
            _ => Intrinsics { lens: LensModel::Fisheye, ..k },
        };
    }
    let (w, h) = (sc.images[0].width, sc.images[0].height);
    let disc = |p: u32| {
        let (dx, dy) = ((p % w) as f32 - 0.5 * w as f32, (p / w) as f32 - 0.4 * h as f32);
        dx * dx + dy * dy < (0.25 * w as f32).powi(2) || (p % w).is_multiple_of(9)
    };
    sc.masks = vec![None; sc.frames.len()];
    sc.masks[0] = Some((0..w * h).filter(|&p| disc(p)).collect());
    let (w1, h1) = (sc.images[1].width, sc.images[1].height);
    sc.masks[1] = Some(vec![0, 1, 2, 5 * w1 + 7, w1 * h1 - 1]);
    let per_frame = check_rays(&sc, 512, 2e-5);
    assert!(per_frame[0] > 5 && per_frame[1] > 5, "rays in the masked frames: {per_frame:?}");
    let lens = |l: usize| per_frame.iter().skip(l).step_by(3).sum::<usize>();
    assert!((0..3).all(|l| lens(l) > 20), "rays per lens: {per_frame:?}");
}
