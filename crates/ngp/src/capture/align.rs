//! How far recovered cameras are from known ones: a similarity (scale,
//! rotation, translation) fitted to the camera centres by Horn's
//! closed-form quaternion method, then each camera's rotation error in
//! degrees and centre error as a percentage of the reference cameras'
//! spread (their RMS distance from their centroid).

use serde::Serialize;

pub use ngp_core::nerf::colmap::normalize::{Mat3, matmul};

/// A camera's pose: camera-to-world rotation (either axis convention, the
/// same for both sides of a comparison) and its centre.
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    /// Camera-to-world rotation.
    pub rotation: Mat3,
    /// Camera centre in world coordinates.
    pub centre: [f64; 3],
}

/// `y = scale * rotation * x + translation`.
#[derive(Clone, Debug, PartialEq)]
pub struct Similarity {
    /// Uniform scale.
    pub scale: f64,
    /// Rotation (proper: determinant +1).
    pub rotation: Mat3,
    /// Translation.
    pub translation: [f64; 3],
}

impl Similarity {
    /// The transformed point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = mul_vec(&self.rotation, p);
        [0, 1, 2].map(|i| self.scale * r[i] + self.translation[i])
    }
}

/// One camera's errors after the alignment.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoseError {
    /// Rotation error, degrees.
    pub rotation_deg: f64,
    /// Centre error, percent of the reference cameras' spread.
    pub centre_pct: f64,
}

/// Recovered cameras against reference ones, aligned.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// Each camera's errors, in the order given.
    pub errors: Vec<PoseError>,
    /// Median rotation error, degrees.
    pub median_rotation_deg: f64,
    /// Median centre error, percent of the spread.
    pub median_centre_pct: f64,
    /// Largest rotation error, degrees.
    pub max_rotation_deg: f64,
    /// Largest centre error, percent of the spread.
    pub max_centre_pct: f64,
    /// The reference cameras' spread: RMS distance from their centroid, in
    /// the reference's units.
    pub spread: f64,
    /// The fitted similarity's scale (reference units per recovered unit).
    pub scale: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn mul_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| dot(m[i], v))
}

/// `m` transposed.
pub fn transpose(m: &Mat3) -> Mat3 {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}

/// The angle of a rotation matrix, degrees (from both its symmetric and
/// skew parts, so small angles keep their precision).
pub fn rotation_angle_deg(r: &Mat3) -> f64 {
    let cos = (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0;
    let skew = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let sin = 0.5 * dot(skew, skew).sqrt();
    sin.atan2(cos).to_degrees()
}

fn centroid(p: &[[f64; 3]]) -> [f64; 3] {
    let n = p.len().max(1) as f64;
    [0, 1, 2].map(|i| p.iter().map(|q| q[i]).sum::<f64>() / n)
}

/// The similarity taking `src[i]` closest to `dst[i]` in least squares;
/// none for fewer than 3 pairs or points that do not span a plane.
pub fn fit(src: &[[f64; 3]], dst: &[[f64; 3]]) -> Option<Similarity> {
    if src.len() != dst.len() || src.len() < 3 {
        return None;
    }
    let (ms, md) = (centroid(src), centroid(dst));
    let mut s = [[0.0; 3]; 3];
    let mut norm = 0.0;
    for (a, b) in src.iter().zip(dst) {
        let (x, y) = (sub(*a, ms), sub(*b, md));
        norm += dot(x, x);
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += x[i] * y[j];
            }
        }
    }
    let [[xx, xy, xz], [yx, yy, yz], [zx, zy, zz]] = s;
    let n = [
        [xx + yy + zz, yz - zy, zx - xz, xy - yx],
        [yz - zy, xx - yy - zz, xy + yx, zx + xz],
        [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
        [xy - yx, zx + xz, yz + zy, -xx - yy + zz],
    ];
    let q = largest_eigenvector(n);
    let rotation = quat_to_matrix(q);
    let num: f64 = src.iter().zip(dst).map(|(a, b)| dot(sub(*b, md), mul_vec(&rotation, sub(*a, ms)))).sum();
    if norm <= 1e-300 || !num.is_finite() {
        return None;
    }
    let scale = num / norm;
    let rm = mul_vec(&rotation, ms);
    let translation = [0, 1, 2].map(|i| md[i] - scale * rm[i]);
    (scale > 0.0).then_some(Similarity { scale, rotation, translation })
}

/// The rotation of unit quaternion `w x y z`.
fn quat_to_matrix(q: [f64; 4]) -> Mat3 {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
    let [w, x, y, z] = q.map(|v| v / n);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// The eigenvector of the largest eigenvalue of a symmetric 4x4 matrix
/// (cyclic Jacobi rotations).
fn largest_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0; 4]; 4];
    (0..4).for_each(|i| v[i][i] = 1.0);
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (theta.abs() + (theta * theta + 1.0).sqrt());
                let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for k in 0..4 {
                    let (vkp, vkq) = (v[k][p], v[k][q]);
                    v[k][p] = c * vkp - s * vkq;
                    v[k][q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let best = (0..4).max_by(|&i, &j| a[i][i].total_cmp(&a[j][j])).expect("four");
    [v[0][best], v[1][best], v[2][best], v[3][best]]
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// Aligns `recovered[i]` to `reference[i]` by their centres and measures
/// each camera's rotation and centre error; none for fewer than 3 pairs or
/// cameras on one line.
pub fn compare(recovered: &[Pose], reference: &[Pose]) -> Option<Comparison> {
    let src: Vec<[f64; 3]> = recovered.iter().map(|p| p.centre).collect();
    let dst: Vec<[f64; 3]> = reference.iter().map(|p| p.centre).collect();
    let sim = fit(&src, &dst)?;
    let mid = centroid(&dst);
    let spread = (dst.iter().map(|c| dot(sub(*c, mid), sub(*c, mid))).sum::<f64>() / dst.len() as f64).sqrt();
    if spread <= 0.0 {
        return None;
    }
    let errors: Vec<PoseError> = recovered
        .iter()
        .zip(reference)
        .map(|(r, t)| {
            let rot = matmul(&sim.rotation, &r.rotation);
            let d = sub(sim.apply(r.centre), t.centre);
            PoseError {
                rotation_deg: rotation_angle_deg(&matmul(&transpose(&t.rotation), &rot)),
                centre_pct: 100.0 * dot(d, d).sqrt() / spread,
            }
        })
        .collect();
    let rots: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
    let cens: Vec<f64> = errors.iter().map(|e| e.centre_pct).collect();
    Some(Comparison {
        median_rotation_deg: median(&rots),
        median_centre_pct: median(&cens),
        max_rotation_deg: rots.iter().copied().fold(0.0, f64::max),
        max_centre_pct: cens.iter().copied().fold(0.0, f64::max),
        errors,
        spread,
        scale: sim.scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(axis: [f64; 3], deg: f64) -> Mat3 {
        let n = dot(axis, axis).sqrt();
        let h = deg.to_radians() / 2.0;
        quat_to_matrix([h.cos(), axis[0] / n * h.sin(), axis[1] / n * h.sin(), axis[2] / n * h.sin()])
    }

    fn cameras() -> Vec<Pose> {
        (0..12)
            .map(|i| {
                let a = i as f64 * 0.5;
                Pose {
                    rotation: rot([0.0, 0.0, 1.0], a.to_degrees()),
                    centre: [3.0 * a.cos(), 3.0 * a.sin(), 0.3 * i as f64],
                }
            })
            .collect()
    }

    #[test]
    fn a_known_similarity_is_recovered_and_scores_zero() {
        let truth = cameras();
        let r = rot([0.3, -1.0, 0.5], 73.0);
        let s = Similarity { scale: 0.37, rotation: r, translation: [1.0, -2.0, 5.0] };
        // The recovered frame: the truth mapped by the inverse similarity.
        let rt = transpose(&r);
        let recovered: Vec<Pose> = truth
            .iter()
            .map(|p| {
                let c = mul_vec(&rt, sub(p.centre, s.translation)).map(|x| x / s.scale);
                Pose { rotation: matmul(&rt, &p.rotation), centre: c }
            })
            .collect();
        let c = compare(&recovered, &truth).unwrap();
        assert!(c.max_rotation_deg < 1e-6 && c.max_centre_pct < 1e-6, "{c:?}");
        assert!((c.scale - 0.37).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn a_perturbed_camera_shows_its_error() {
        let truth = cameras();
        let mut recovered = truth.clone();
        recovered[4].rotation = matmul(&rot([1.0, 0.0, 0.0], 2.0), &recovered[4].rotation);
        let c = compare(&recovered, &truth).unwrap();
        assert!((c.errors[4].rotation_deg - 2.0).abs() < 1e-6, "{:?}", c.errors[4]);
        assert!(c.errors[3].rotation_deg < 1e-6);
        assert!(compare(&truth[..2], &truth[..2]).is_none());
    }
}
