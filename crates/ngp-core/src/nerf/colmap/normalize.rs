//! From COLMAP's world to the trainer's unit cube: poses turned into
//! camera-to-world in OpenGL axes, the world rotated so the cameras' mean
//! up is +z, centred on the cameras' common focus and scaled so the mean
//! camera distance from it is [`CAMERA_DISTANCE`] (as colmap2nerf.py
//! does), then instant-ngp's `scale` 0.33 and `offset` 0.5; `aabb_scale`
//! from the sparse points' robust extent (the scene loader then grows it to
//! hold the cameras too: [`super::super::scene::camera_bound`]).

/// The mean distance of the cameras from their focus after normalising, in
/// transforms units (colmap2nerf's 4; 1.32 in the unit cube).
pub const CAMERA_DISTANCE: f64 = 4.0;
/// instant-ngp's default `scale` from transforms units to the unit cube.
pub const DEFAULT_SCALE: f64 = 0.33;
/// The unit cube's centre, instant-ngp's default `offset`.
pub const CUBE_CENTRE: f64 = 0.5;
/// The fraction of the sparse points the bound must hold (the rest are
/// taken as outliers).
pub const POINT_QUANTILE: f64 = 0.95;
/// The largest `aabb_scale`.
pub const MAX_AABB_SCALE: f32 = 128.0;

/// A 3x3 matrix, rows.
pub type Mat3 = [[f64; 3]; 3];

/// How a COLMAP world maps into the unit cube: `p' = rotation * p * scale + offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    /// Turns the cameras' mean up direction to +z.
    pub rotation: Mat3,
    /// COLMAP units to the unit cube.
    pub scale: f64,
    /// Added after rotating and scaling.
    pub offset: [f64; 3],
    /// The bound's side in unit cubes: the smallest power of two holding
    /// [`POINT_QUANTILE`] of the points (in 1..=128).
    pub aabb_scale: f32,
}

fn mul(a: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| a[r][0] * v[0] + a[r][1] * v[1] + a[r][2] * v[2])
}

/// `a * b`.
pub fn matmul(a: &Mat3, b: &Mat3) -> Mat3 {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

fn transpose(a: &Mat3) -> Mat3 {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| a[c][r]))
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// A COLMAP world-to-camera pose `(R, t)` (OpenCV axes) as camera-to-world
/// in OpenGL axes: rotation `R^T` with its y and z columns negated, centre
/// `-R^T t`.
pub fn c2w_opengl(r: &Mat3, t: [f64; 3]) -> (Mat3, [f64; 3]) {
    let rt = transpose(r);
    let c = mul(&rt, t).map(|x| -x);
    (rt.map(|row| [row[0], -row[1], -row[2]]), c)
}

/// The inverse of [`c2w_opengl`]: COLMAP's `(R, t)` of an OpenGL camera-to-world.
pub fn w2c_opencv(rot: &Mat3, c: [f64; 3]) -> (Mat3, [f64; 3]) {
    let cv = rot.map(|row| [row[0], -row[1], -row[2]]);
    let r = transpose(&cv);
    let t = mul(&r, c).map(|x| -x);
    (r, t)
}

/// The rotation taking unit vector `u` to +z (Rodrigues).
fn rotation_to_z(u: [f64; 3]) -> Mat3 {
    let c = u[2];
    if c < -1.0 + 1e-9 {
        return [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    }
    // v = u x z, R = I + [v]x + [v]x^2 / (1 + c).
    let v = [u[1], -u[0], 0.0];
    let k = [[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]];
    let k2 = matmul(&k, &k);
    [0, 1, 2].map(|r| [0, 1, 2].map(|j| if r == j { 1.0 } else { 0.0 } + k[r][j] + k2[r][j] / (1.0 + c)))
}

/// The point closest, in least squares, to every camera's optical axis
/// (camera-to-world poses, OpenGL axes: looking down -z); `None` when the
/// axes are (near) parallel.
pub fn common_focus(poses: &[(Mat3, [f64; 3])]) -> Option<[f64; 3]> {
    let (mut a, mut b) = ([[0.0; 3]; 3], [0.0; 3]);
    for (rot, c) in poses {
        let d = [-rot[0][2], -rot[1][2], -rot[2][2]];
        for i in 0..3 {
            for j in 0..3 {
                let p = if i == j { 1.0 } else { 0.0 } - d[i] * d[j];
                a[i][j] += p;
                b[i] += p * c[j];
            }
        }
    }
    let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    let n = poses.len() as f64;
    if det.abs().partial_cmp(&(1e-6 * n * n * n)) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    // Cramer's rule.
    let solve = |col: usize| {
        let mut m = a;
        (0..3).for_each(|r| m[r][col] = b[r]);
        (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
            / det
    };
    let p = [solve(0), solve(1), solve(2)];
    p.iter().all(|x| x.is_finite()).then_some(p)
}

/// The normalisation of cameras `poses` (camera-to-world, OpenGL axes,
/// COLMAP's world) and sparse `points` (at least one).
pub fn normalize(poses: &[(Mat3, [f64; 3])], points: &[[f64; 3]]) -> Normalization {
    let up = poses.iter().fold([0.0; 3], |s, (r, _)| [s[0] + r[0][1], s[1] + r[1][1], s[2] + r[2][1]]);
    let n = norm(up);
    let rotation =
        if n > 1e-9 { rotation_to_z(up.map(|x| x / n)) } else { [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] };
    let rotated: Vec<(Mat3, [f64; 3])> =
        poses.iter().map(|(r, c)| (matmul(&rotation, r), mul(&rotation, *c))).collect();
    let pts: Vec<[f64; 3]> = points.iter().map(|p| mul(&rotation, *p)).collect();
    // Parallel axes (one camera, a forward-facing rig): the points' centroid.
    let focus = common_focus(&rotated).unwrap_or_else(|| {
        let s = pts.iter().fold([0.0; 3], |s, p| [s[0] + p[0], s[1] + p[1], s[2] + p[2]]);
        s.map(|x| x / pts.len().max(1) as f64)
    });
    let mean_dist =
        rotated.iter().map(|(_, c)| norm([0, 1, 2].map(|i| c[i] - focus[i]))).sum::<f64>() / poses.len() as f64;
    let s = if mean_dist > 1e-12 && mean_dist.is_finite() { CAMERA_DISTANCE / mean_dist } else { 1.0 };
    let scale = DEFAULT_SCALE * s;
    let offset = focus.map(|f| CUBE_CENTRE - scale * f);
    let mut extent: Vec<f64> = pts
        .iter()
        .map(|p| (0..3).map(|i| (p[i] * scale + offset[i] - CUBE_CENTRE).abs()).fold(0.0, f64::max))
        .filter(|e| e.is_finite())
        .collect();
    extent.sort_by(f64::total_cmp);
    let q =
        extent.get(((extent.len() as f64 * POINT_QUANTILE).ceil() as usize).saturating_sub(1)).copied().unwrap_or(0.5);
    let aabb_scale = crate::nerf::scene::aabb_scale_holding(2.0 * q).min(MAX_AABB_SCALE);
    Normalization { rotation, scale, offset, aabb_scale }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pose_flip_inverts() {
        let r = super::super::model::quat_to_rotation([0.3, -0.2, 0.9, 0.1]).unwrap();
        let t = [0.4, -1.0, 2.5];
        let (rot, c) = c2w_opengl(&r, t);
        let (r2, t2) = w2c_opencv(&rot, c);
        for i in 0..3 {
            assert!((t[i] - t2[i]).abs() < 1e-12);
            for j in 0..3 {
                assert!((r[i][j] - r2[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_ring_of_cameras_is_centred_scaled_and_turned_up() {
        // Eight cameras on a ring of radius 2 around (1, 2, 3), looking at
        // it, with up along -y (as COLMAP worlds often are).
        let centre = [1.0, 2.0, 3.0];
        let poses: Vec<(Mat3, [f64; 3])> = (0..8)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 8.0;
                let back = [a.cos(), 0.0, a.sin()];
                let up = [0.0, -1.0, 0.0];
                let right = [
                    up[1] * back[2] - up[2] * back[1],
                    up[2] * back[0] - up[0] * back[2],
                    up[0] * back[1] - up[1] * back[0],
                ];
                let rot = [0, 1, 2].map(|r| [right[r], up[r], back[r]]);
                (rot, [0, 1, 2].map(|k| centre[k] + 2.0 * back[k]))
            })
            .collect();
        let n = normalize(&poses, &[centre, [1.5, 2.0, 3.0]]);
        let up = mul(&n.rotation, [0.0, -1.0, 0.0]);
        assert!((up[2] - 1.0).abs() < 1e-9, "{up:?}");
        let c = mul(&n.rotation, centre).map(|x| x * n.scale);
        for i in 0..3 {
            assert!((c[i] + n.offset[i] - 0.5).abs() < 1e-9, "the focus lands on the cube's centre");
        }
        assert!((n.scale - DEFAULT_SCALE * CAMERA_DISTANCE / 2.0).abs() < 1e-9);
        assert_eq!(n.aabb_scale, 1.0);
    }
}
