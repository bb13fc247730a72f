//! Quality of a learned SDF against its ground-truth mesh: IoU of the
//! inside on random points, and Chamfer distance and normal consistency
//! between the extracted and the true surface (unit-cube units).

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use super::{MeshTruth, SdfModel};
use crate::mesh::bvh::Bvh;
use crate::mesh::{Mesh, SurfaceSampler};
use crate::rng::Pcg32;

/// IoU of inside (negative distance) on `n` uniform points of the truth's
/// sample region (instant-ngp's measure): [`IouProbe`]'s definition.
pub fn iou(model: &SdfModel, truth: &MeshTruth, n: usize, seed: u64) -> f64 {
    let probe = IouProbe::new(truth, n, seed);
    probe.iou(&model.distances_at(&probe.points))
}

/// Points of the IoU that every SDF training report carries, on both
/// backends ([`IouProbe::report`]).
pub const REPORT_IOU_POINTS: usize = 1 << 14;

/// The seed of a report's IoU points (fixed: every report of a run, and
/// every run of a mesh, measures at the same points).
pub const REPORT_IOU_SEED: u64 = 0x10u64;

/// The one IoU of an SDF: at fixed uniform points of the truth's sample
/// region, the intersection over the union of the points the model puts
/// inside (negative distance) and those inside the mesh (winding number
/// above 1/2). The points and the mesh's side of each are made once; the
/// model's distances come from either backend ([`IouProbe::measure`]).
#[derive(Clone, Debug)]
pub struct IouProbe {
    /// The points, in the unit cube.
    pub points: Vec<Vec3>,
    inside: Vec<bool>,
}

impl IouProbe {
    /// `n` points drawn with `seed` and the mesh's side of each.
    pub fn new(truth: &MeshTruth, n: usize, seed: u64) -> Self {
        let points = Self::points_of(truth, n, seed);
        let inside = points.par_iter().map(|&p| truth.bvh.winding_number(p) > 0.5).collect();
        Self { points, inside }
    }

    /// The probe of a training report: [`REPORT_IOU_POINTS`] points, [`REPORT_IOU_SEED`].
    pub fn report(truth: &MeshTruth) -> Self {
        Self::new(truth, REPORT_IOU_POINTS, REPORT_IOU_SEED)
    }

    fn points_of(truth: &MeshTruth, n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = Pcg32::new(seed, 0x10);
        let r = truth.region;
        (0..n).map(|_| r.min + Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * r.diag()).collect()
    }

    /// The IoU of a model whose distances at [`IouProbe::points`] are
    /// `distances` (1 when neither side holds a point).
    pub fn iou(&self, distances: &[f32]) -> f64 {
        debug_assert_eq!(distances.len(), self.inside.len());
        let (inter, union) = distances.iter().zip(&self.inside).fold((0u64, 0u64), |(i, u), (&d, &b)| {
            let a = d < 0.0;
            (i + (a && b) as u64, u + (a || b) as u64)
        });
        if union == 0 { 1.0 } else { inter as f64 / union as f64 }
    }

    /// The IoU of `field` (the CPU's model or a device's).
    pub fn measure(&self, field: &dyn super::DistanceField) -> crate::Result<f64> {
        let mut d = vec![0f32; self.points.len()];
        field.distances(&self.points, &mut d)?;
        Ok(self.iou(&d))
    }
}

/// Surface agreement of two meshes in the unit cube.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SurfaceMetrics {
    /// (mean distance predicted -> true + mean distance true -> predicted) / 2.
    pub chamfer: f64,
    /// Mean of the two directed distances' 95th... (kept simple: the larger mean).
    pub chamfer_max_side: f64,
    /// Mean |n_pred . n_true| at the closest points, both directions.
    pub normal_consistency: f64,
}

/// Chamfer distance and normal consistency from `n` area-uniform samples
/// on each surface.
pub fn chamfer(pred: &Mesh, truth: &MeshTruth, n: usize, seed: u64) -> SurfaceMetrics {
    if pred.triangles.is_empty() {
        return SurfaceMetrics { chamfer: f64::INFINITY, chamfer_max_side: f64::INFINITY, normal_consistency: 0.0 };
    }
    let pbvh = Bvh::new(pred);
    let psamp = SurfaceSampler::new(pred);
    let side = |from: &SurfaceSampler, to: &Bvh, stream: u64| {
        (0..n)
            .into_par_iter()
            .chunks(1024)
            .map(|c| {
                let mut rng = Pcg32::new(seed, stream ^ (c[0] as u64) << 8);
                let (mut d, mut nc) = (0f64, 0f64);
                for _ in &c {
                    let (p, np) = from.sample(&mut rng);
                    let cl = to.closest(p, f32::INFINITY).expect("a non-empty mesh");
                    d += cl.dist as f64;
                    nc += np.dot(to.normal(cl.triangle)).abs() as f64;
                }
                (d, nc)
            })
            .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
    };
    let (d1, n1) = side(&psamp, &truth.bvh, 1);
    let (d2, n2) = side(&truth.sampler, &pbvh, 2);
    let (d1, d2) = (d1 / n as f64, d2 / n as f64);
    let _ = Vec3::ZERO;
    SurfaceMetrics {
        chamfer: 0.5 * (d1 + d2),
        chamfer_max_side: d1.max(d2),
        normal_consistency: (n1 + n2) / (2 * n) as f64,
    }
}
