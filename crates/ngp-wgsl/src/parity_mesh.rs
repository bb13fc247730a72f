//! Parity of the mesh's ground truth on the device (bvh.wgsl, sdf_sample.wgsl)
//! against the CPU's (`ngp_core::mesh::bvh::Bvh`, `ngp_core::sdf::MeshTruth`):
//! closest distances, winding numbers and signed distances at random points
//! of a closed mesh (the bunny, when ../shared/data has it) and an open one
//! (the knot with a hole cut), and the batches the device draws for a step.
//!
//! Tolerances, in unit-cube units: distances 1e-5 (both sides compute the
//! same f32 expressions; the device may fuse multiply-adds), winding
//! numbers 1e-4 (sums of a few hundred solid angles and dipoles), and a
//! sign may differ only where the CPU's winding number is within 0.01 of
//! the 1/2 threshold (a point on a hole's rim, where float order decides).

use glam::Vec3;
use ngp_core::mesh::{Aabb, Mesh};
use ngp_core::rng::Pcg32;
use ngp_core::sdf::{Kind, MeshTruth, NEAR_STDDEV, kind, near_bound, near_scale};

use crate::context::{GpuContext, test_context};
use crate::mesh_truth::{GpuMeshQuery, GpuMeshTruth};
use crate::sdf_sample::{BatchBuffers, GpuSdfSampler};
use crate::shaders;

/// Distances agree to this (unit cube).
const DIST_TOL: f32 = 1e-5;
/// Winding numbers agree to this.
const WINDING_TOL: f32 = 1e-4;
/// Signs may differ only this close to the winding number's threshold.
const SIGN_BAND: f32 = 0.01;
/// Random points per kind of the query tests.
const POINTS: usize = 1500;

fn asset(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets").join(name)
}

/// The bunny of ../shared/data/sdf, or None (after saying so) when it is absent.
fn bunny() -> Option<Mesh> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/sdf/bunny.obj");
    if !p.exists() {
        eprintln!("skipping: {} is absent", p.display());
        return None;
    }
    Some(Mesh::load(&p).unwrap())
}

/// The knot with the triangles of a ball around one vertex removed (an open mesh with one hole).
fn holed_knot() -> Mesh {
    let mut m = Mesh::load(&asset("knot.obj")).unwrap();
    let c = m.positions[0];
    let r = 0.15 * m.bounds().diag().length();
    let before = m.triangles.len();
    let pos = m.positions.clone();
    m.triangles.retain(|t| t.iter().all(|&v| pos[v as usize].distance(c) > r));
    assert!(m.triangles.len() < before && m.triangles.len() > before / 2, "{} of {before}", m.triangles.len());
    m
}

/// A flat square in the plane z = 0 (two triangles): a near sample's
/// offset along z is its height above the plane.
fn square() -> Mesh {
    let positions =
        vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 0.0), Vec3::new(0.0, 1.0, 0.0)];
    Mesh { positions, triangles: vec![[0, 1, 2], [0, 2, 3]], normals: None, colors: None }
}

/// Uniform points in the region (unbounded queries), then points near the
/// surface by the training rule (bounded by their offsets), then points a
/// little farther off (unbounded).
fn query_points(truth: &MeshTruth, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = Pcg32::new(seed, 1);
    let r = truth.region;
    let mut pts = Vec::new();
    for _ in 0..POINTS {
        let u = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        pts.push((r.min + u * r.diag()).extend(f32::MAX).to_array());
    }
    for scale in [near_scale(), 30.0 * near_scale()] {
        for _ in 0..POINTS {
            let mut logistic = || {
                let u = rng.next_f32().clamp(1e-7, 1.0 - 1e-7);
                scale * (u / (1.0 - u)).ln()
            };
            let off = Vec3::new(logistic(), logistic(), logistic());
            let p = truth.sampler.sample(&mut rng).0 + off;
            let bound = if scale == near_scale() { near_bound(off.length()) } else { f32::MAX };
            pts.push(p.extend(bound).to_array());
        }
    }
    pts
}

/// The CPU's bound of a query (f32::MAX stands for none on the device).
fn cpu_bound(b: f32) -> f32 {
    if b == f32::MAX { f32::INFINITY } else { b }
}

/// Asserts the device's answers at `truth`'s query points against the CPU's
/// BVH; returns how many signs fell in the threshold's band.
fn assert_queries_match(ctx: &GpuContext, truth: &MeshTruth, what: &str) -> usize {
    let mesh = GpuMeshTruth::new(ctx, truth).unwrap();
    let pts = query_points(truth, 7);
    let got = GpuMeshQuery::new(ctx).unwrap().run(ctx, &mesh, &pts).unwrap();
    let (mut band, mut inside) = (0, 0);
    for (q, a) in pts.iter().zip(&got) {
        let (p, bound) = (Vec3::new(q[0], q[1], q[2]), cpu_bound(q[3]));
        let c = truth.bvh.closest(p, bound).map(|c| c.dist);
        match (a.closest, c) {
            (Some(g), Some(w)) => assert!((g - w).abs() <= DIST_TOL, "{what} {p}: closest {g} vs {w}"),
            (g, w) => assert!(g.is_none() && w.is_none(), "{what} {p}: closest {g:?} vs {w:?}"),
        }
        let w = truth.bvh.winding_number(p);
        assert!((a.winding - w).abs() <= WINDING_TOL, "{what} {p}: winding number {} vs {w}", a.winding);
        let s = truth.bvh.signed_distance_within(p, bound);
        assert!((a.signed.abs() - s.abs()).abs() <= DIST_TOL, "{what} {p}: |signed| {} vs {s}", a.signed);
        if (a.signed < 0.0) != (s < 0.0) {
            assert!((w - 0.5).abs() < SIGN_BAND, "{what} {p}: sign {} vs {s}, winding number {w}", a.signed);
            band += 1;
        }
        inside += (s < 0.0) as usize;
    }
    // Both sides of the surface were tested.
    assert!(inside > pts.len() / 10 && inside < pts.len() * 9 / 10, "{what}: {inside} of {} inside", pts.len());
    eprintln!("{what}: {} points, {inside} inside, {band} signs in the threshold's band", pts.len());
    band
}

#[test]
fn bvh_distances_and_signs_match_the_cpu_on_the_bunny() {
    let Some(ctx) = test_context() else { return };
    let Some(m) = bunny() else { return };
    let band = assert_queries_match(&ctx, &MeshTruth::new(&m), "bunny");
    assert!(band <= 3, "{band} signs in the band");
}

#[test]
fn bvh_distances_and_signs_match_the_cpu_on_an_open_mesh() {
    let Some(ctx) = test_context() else { return };
    let band = assert_queries_match(&ctx, &MeshTruth::new(&holed_knot()), "holed knot");
    assert!(band <= 10, "{band} signs in the band");
}

/// A batch of `batch` samples drawn on the device for `step`, into
/// outputs poisoned with NaN: (positions, targets, probes).
fn device_batch(ctx: &GpuContext, truth: &MeshTruth, batch: usize, step: u32) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mesh = GpuMeshTruth::new(ctx, truth).unwrap();
    let n_probes = ngp_core::sdf::eikonal_points(batch) * 12;
    let (pos, tgt, probes) = (
        ctx.poisoned("pos", batch * 3).unwrap(),
        ctx.poisoned("tgt", batch).unwrap(),
        ctx.poisoned("probes", n_probes).unwrap(),
    );
    let out = BatchBuffers { positions: &pos, targets: &tgt, probes: Some(&probes) };
    let (mut sampler, bound) = GpuSdfSampler::new(ctx, &mesh, (&truth.region, batch, 11), out).unwrap();
    sampler.set_step(ctx, step);
    let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sample test") });
    shaders::record(&mut enc, [&bound]);
    ctx.submit([enc.finish()]);
    let read = |b: &wgpu::Buffer, n: usize| ctx.read::<f32>("batch", b, n).unwrap();
    (read(&pos, batch * 3), read(&tgt, batch), read(&probes, n_probes))
}

fn inside(r: &Aabb, p: Vec3) -> bool {
    p.cmpge(r.min).all() && p.cmple(r.max).all()
}

/// The device's batch on the knot: every value written; the kinds at their
/// indices (surface points on the surface with target 0, near points with
/// the CPU's signed distance of the device's position as target, uniform
/// points in the region with theirs); the probes by the CPU's rule; another
/// step draws other samples.
#[test]
fn the_device_batch_has_the_cpus_kinds_and_targets() {
    let Some(ctx) = test_context() else { return };
    let truth = MeshTruth::new(&Mesh::load(&asset("knot.obj")).unwrap());
    let batch = 4096;
    let (pos, tgt, probes) = device_batch(&ctx, &truth, batch, 3);
    assert!(pos.iter().chain(&tgt).chain(&probes).all(|x| x.is_finite()), "a value was left unwritten");
    let mut near_off_surface = 0;
    for i in 0..batch {
        let p = Vec3::from_slice(&pos[3 * i..3 * i + 3]);
        let d = truth.bvh.closest(p, f32::INFINITY).unwrap().dist;
        let want = truth.signed_distance(p, f32::INFINITY);
        match kind(i) {
            Kind::Surface => assert!(d <= DIST_TOL && tgt[i] == 0.0, "surface sample {i} at {d}: {}", tgt[i]),
            Kind::Near | Kind::Uniform => {
                assert!((tgt[i].abs() - want.abs()).abs() <= DIST_TOL, "sample {i} at {p}: {} vs {want}", tgt[i]);
                let w = truth.bvh.winding_number(p);
                assert!((tgt[i] < 0.0) == (want < 0.0) || (w - 0.5).abs() < SIGN_BAND, "sample {i}: sign");
                near_off_surface += (kind(i) == Kind::Near && d > DIST_TOL) as usize;
            }
        }
        if kind(i) == Kind::Uniform {
            assert!(inside(&truth.region, p), "uniform sample {i} at {p} is outside {:?}", truth.region);
        }
    }
    assert!(near_off_surface > batch * 3 / 8 * 9 / 10, "{near_off_surface} near samples off the surface");
    let cpu = ngp_core::sdf::eikonal_probes(&pos);
    let worst = cpu.iter().zip(&probes).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(cpu.len() == probes.len() && worst <= 1e-6, "probes differ by {worst}");
    let (other, _, _) = device_batch(&ctx, &truth, batch, 4);
    assert!(other.iter().zip(&pos).filter(|(a, b)| a == b).count() < batch / 100, "step 4 drew step 3's samples");
}

/// On a flat square (z constant) a near sample's height is its offset's z:
/// its mean is 0 and its stddev the logistic's, NEAR_STDDEV, within
/// sampling error (6144 samples: the stddev's relative standard error is
/// about 1.2% for the logistic, whose excess kurtosis is 1.2; 5% is four of
/// them). Surface samples lie on the square, uniform ones fill the region.
#[test]
fn near_offsets_spread_as_the_logistic() {
    let Some(ctx) = test_context() else { return };
    let truth = MeshTruth::new(&square());
    let z0 = truth.mesh.positions[0].z;
    let batch = 16384;
    let (pos, _, _) = device_batch(&ctx, &truth, batch, 1);
    let at = |i: usize| Vec3::from_slice(&pos[3 * i..3 * i + 3]);
    let heights: Vec<f64> = (0..batch).filter(|&i| kind(i) == Kind::Near).map(|i| (at(i).z - z0) as f64).collect();
    let n = heights.len() as f64;
    let mean = heights.iter().sum::<f64>() / n;
    let sd = (heights.iter().map(|h| (h - mean) * (h - mean)).sum::<f64>() / n).sqrt();
    let want = NEAR_STDDEV as f64;
    assert!(mean.abs() < 4.0 * want / n.sqrt(), "mean height {mean} (stddev {want})");
    assert!((sd / want - 1.0).abs() < 0.05, "stddev {sd} vs {want}");
    let surface = (0..batch).filter(|&i| kind(i) == Kind::Surface);
    assert!(surface.clone().all(|i| at(i).z == z0 && inside(&truth.region, at(i))));
    let uniform: Vec<Vec3> = (0..batch).filter(|&i| kind(i) == Kind::Uniform).map(at).collect();
    let centre = uniform.iter().fold(Vec3::ZERO, |a, &p| a + p) / uniform.len() as f32;
    let off = (centre - truth.region.center()) / truth.region.diag().max(Vec3::splat(1e-6));
    assert!(off.abs().max_element() < 0.05, "uniform samples centred at {centre}, region {:?}", truth.region);
}
