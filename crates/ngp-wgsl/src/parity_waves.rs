//! Parity of the GPU trainer's wave march (march.wgsl `count` / `scan` /
//! `fill` / `wave_keep` per wave of `TRAIN_WAVES`, then `kept_count` /
//! `scan` / `gather`) against the march the CPU trainer trains with
//! (`ngp_core::nerf::trainer::kept_samples`: waves, empty blocks jumped
//! through the occupancy grid's pyramid, rays stopped once opaque), on
//! the device's own rays and start jitters: a constant step (one cascade)
//! and cone-angle steps (three cascades).

use ngp_core::nerf::camera::Ray;
use ngp_core::nerf::trainer::kept_samples;

use crate::context::test_context;
use crate::march::{INFO_WORDS, MarchInfo, RAY_GEO_FLOATS};
use crate::nerf_train::GpuNerfTrainer;
use crate::parity_nerf::{model, rays_only, read_compacted, scene};

/// The offset of the test model's grid features (their random part
/// halved): a field dense enough to stop most rays early.
const DENSE: f32 = -6.0;

/// Each ray's kept samples on the device against the CPU's from the same
/// ray and jitter: at least 98% of the rays with the same samples (t, dt
/// rtol 1e-5, positions atol 1e-5, directions exact), the rest within two
/// samples (a step on a cell boundary, or a transmittance at the stop, in
/// the other rounding); the density evaluations (samples marched) within
/// 1%; and some rays stopped by their transmittance before their march
/// ended, so that the early stop is exercised.
#[test]
fn the_gpu_trainer_marches_in_waves_as_the_cpu_trainer() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    for aabb in [1.0f32, 4.0] {
        let n_rays = 512;
        // Densities high enough to stop most rays before their march ends.
        let mut m = model(&sc, aabb, n_rays as u32);
        let grid_end = m.field.groups()[0].end;
        for p in &mut m.params[..grid_end] {
            *p = *p * 0.5 + DENSE;
        }
        let mut t = GpuNerfTrainer::new(&ctx, &m, None, &sc, 11).unwrap();
        rays_only(&mut t, n_rays);
        let b = read_compacted(&t, n_rays);
        let info = MarchInfo::of(&ctx.read::<u32>("info", &t.bufs.info, INFO_WORDS).unwrap());
        assert_eq!(info.kept_rays as usize, n_rays, "rays dropped: {info:?}");
        let rays: Vec<Ray> =
            b.geo.chunks(RAY_GEO_FLOATS).map(|g| Ray { origin: [g[0], g[1], g[2]], dir: [g[3], g[4], g[5]] }).collect();
        let jitters: Vec<f32> = b.geo.chunks(RAY_GEO_FLOATS).map(|g| g[6]).collect();
        let (cpu, marched) = kept_samples(&m, &rays, &jitters);
        let (mut same, mut kept) = (0, 0usize);
        for (r, want) in cpu.iter().enumerate() {
            let (a, e) = (b.offsets[r] as usize, b.offsets[r + 1] as usize);
            kept += want.len();
            if want.len() != e - a {
                assert!(want.len().abs_diff(e - a) <= 2, "ray {r}: GPU {} kept samples, CPU {}", e - a, want.len());
                continue;
            }
            same += 1;
            let d = rays[r].dir;
            for (j, &(ct, cdt)) in want.iter().enumerate() {
                let s = a + j;
                let (gdt, gt) = (b.dtt[s * 2], b.dtt[s * 2 + 1]);
                assert!((gt - ct).abs() <= 1e-5 * ct.abs().max(1.0), "ray {r} sample {j}: t {gt} vs {ct}");
                assert!((gdt - cdt).abs() <= 1e-5 * cdt, "ray {r} sample {j}: dt {gdt} vs {cdt}");
                let p = m.to_field(rays[r].at(gt));
                for k in 0..3 {
                    assert!((b.pos[s * 3 + k] - p[k]).abs() < 1e-5, "ray {r} sample {j} position");
                    assert_eq!(b.dirs[s * 3 + k], d[k], "ray {r} sample {j} direction");
                }
            }
        }
        let gpu_marched = info.marched as usize;
        eprintln!(
            "aabb_scale {aabb}: {same} of {n_rays} rays keep the same samples; kept {kept}, marched CPU {marched} GPU {gpu_marched}"
        );
        assert!(same * 100 >= n_rays * 98, "only {same} of {n_rays} rays keep the same samples");
        assert!(kept > n_rays * 4, "{kept} kept samples: the grid should be crossed");
        assert!(marched * 20 > kept * 21, "few rays stopped early: {marched} marched, {kept} kept");
        assert!(gpu_marched.abs_diff(marched) * 100 <= marched, "marched: GPU {gpu_marched}, CPU {marched}");
    }
}
