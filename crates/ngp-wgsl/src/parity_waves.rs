//! Parity of the GPU trainer's wave march (march.wgsl `count` / `scan` /
//! `fill` / `wave_keep` per wave of `TRAIN_WAVES`, then `kept_count` /
//! `scan` / `gather`) against the march the CPU trainer trains with
//! (`ngp_core::nerf::step_sampler::kept_samples`: waves, empty blocks jumped
//! through the occupancy grid's pyramid, rays stopped once opaque), on
//! the device's own rays and start jitters: a constant step (one cascade)
//! and cone-angle steps (three cascades).

use ngp_core::nerf::camera::Ray;
use ngp_core::nerf::step_sampler::kept_samples;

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

/// The scan of any number of rays (march.wgsl `scan_parts` / `scan` /
/// `scan_offsets`, blocks of 256) against its Rust statement on random
/// counts of 1000 rays (four blocks): each ray's offset, the kept samples
/// (the largest prefix within the capacity, later rays dropped whole),
/// the kept rays and the marched samples, for a capacity holding every
/// ray, one cutting the first block, one cutting the third, and one on a
/// block's boundary exactly.
#[test]
fn the_scan_of_any_number_of_rays_matches_its_statement() {
    use crate::march::{GpuMarch, MarchParams, RayBuffers};
    use crate::shaders::{self, Uniform};
    let Some(ctx) = test_context() else { return };
    let n = 1000usize;
    let mut rng = ngp_core::rng::Pcg32::new(5, 5);
    let counts: Vec<u32> = (0..n).map(|i| if i % 7 == 3 { 0 } else { rng.below(40) }).collect();
    let incl: Vec<u32> = counts
        .iter()
        .scan(0, |s, &c| {
            *s += c;
            Some(*s)
        })
        .collect();
    let total = incl[n - 1];
    let march = GpuMarch::new(&ctx).unwrap();
    let b = RayBuffers::new(&ctx, n, total as usize + 64, 1, false).unwrap();
    ctx.write(&b.counts, &counts);
    for capacity in [total + 10, incl[100], incl[600] - 1, incl[511]] {
        let p = MarchParams { n_rays: n as u32, capacity, ..Default::default() };
        let u = Uniform::new(&ctx, "scan params", &p);
        ctx.write(&b.info, &[0u32; INFO_WORDS]);
        let steps = march.bind_scan(&ctx, u.buffer(), (&b.offsets, &b.info), &b, n as u64).unwrap();
        crate::parity::submit(&ctx, |e| shaders::record(e, &steps));
        let offsets: Vec<u32> = ctx.read("offsets", &b.offsets, n + 1).unwrap();
        let info = MarchInfo::of(&ctx.read::<u32>("info", &b.info, INFO_WORDS).unwrap());
        let kept = incl.iter().copied().filter(|&v| v <= capacity).max().unwrap_or(0);
        let kept_rays = incl.iter().filter(|&&v| v <= capacity).count();
        for i in 0..n {
            let excl = incl[i] - counts[i];
            assert_eq!(offsets[i], excl.min(kept), "capacity {capacity}: ray {i}'s offset");
        }
        assert_eq!(offsets[n], kept, "capacity {capacity}: the kept samples");
        assert_eq!((info.kept, info.kept_rays as usize, info.marched), (kept, kept_rays, total), "capacity {capacity}");
    }
}
