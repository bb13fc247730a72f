//! Camera rays: pinhole with OpenCV radial-tangential or equidistant
//! fisheye distortion (undone by Newton iteration), pixel centres at +0.5,
//! OpenGL camera convention (looking down -Z, +Y up, image y down).

use super::scene::{Frame, Intrinsics, LensModel};

/// Newton iterations of the undistortion (as instant-ngp).
const UNDISTORT_ITERATIONS: usize = 10;
/// The undistortion stops once the residual is below this (normalised units).
const UNDISTORT_TOLERANCE: f32 = 1e-7;
/// The fisheye's largest angle from the optical axis that a pinhole
/// direction `(x, y, 1)` can express: just short of 90 degrees.
pub const FISHEYE_MAX_THETA: f32 = std::f32::consts::FRAC_PI_2 - 1e-3;

/// A camera ray in world (scene) coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// The camera's centre.
    pub origin: [f32; 3],
    /// Unit length.
    pub dir: [f32; 3],
}

impl Ray {
    /// The point at distance `t` along the ray.
    #[inline]
    pub fn at(&self, t: f32) -> [f32; 3] {
        let (o, d) = (self.origin, self.dir);
        [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]]
    }
}

/// The forward distortion of normalised image coordinates: OpenCV's
/// radial-tangential model, or the equidistant fisheye.
#[inline]
pub fn distort(k: &Intrinsics, x: f32, y: f32) -> (f32, f32) {
    if k.lens == LensModel::Fisheye {
        return distort_fisheye(k, x, y);
    }
    let r2 = x * x + y * y;
    // With k3 = k4 = 0 this is bit for bit the k1 k2 polynomial.
    let radial = 1.0 + r2 * (k.k1 + r2 * (k.k2 + r2 * (k.k3 + r2 * k.k4)));
    (
        x * radial + 2.0 * k.p1 * x * y + k.p2 * (r2 + 2.0 * x * x),
        y * radial + k.p1 * (r2 + 2.0 * y * y) + 2.0 * k.p2 * x * y,
    )
}

/// The fisheye's distorted angle `theta_d(theta)` and its derivative.
#[inline]
fn fisheye_theta_d(k: &Intrinsics, theta: f32) -> (f32, f32) {
    let t2 = theta * theta;
    let poly = 1.0 + t2 * (k.k1 + t2 * (k.k2 + t2 * (k.k3 + t2 * k.k4)));
    let dpoly = 1.0 + t2 * (3.0 * k.k1 + t2 * (5.0 * k.k2 + t2 * (7.0 * k.k3 + t2 * 9.0 * k.k4)));
    (theta * poly, dpoly)
}

/// OpenCV's equidistant fisheye: the point at angle `theta = atan(r)` from
/// the axis lands at radius `theta_d(theta)`.
fn distort_fisheye(k: &Intrinsics, x: f32, y: f32) -> (f32, f32) {
    let r = (x * x + y * y).sqrt();
    if r < 1e-9 {
        return (x, y);
    }
    let (td, _) = fisheye_theta_d(k, r.atan());
    (x * td / r, y * td / r)
}

/// Inverts [`distort_fisheye`]: Newton on the one angle, then back to a
/// pinhole direction.
fn undistort_fisheye(k: &Intrinsics, u: f32, v: f32) -> (f32, f32) {
    let rd = (u * u + v * v).sqrt();
    if rd < 1e-9 {
        return (u, v);
    }
    let mut theta = rd.min(FISHEYE_MAX_THETA);
    for _ in 0..UNDISTORT_ITERATIONS {
        let (td, dtd) = fisheye_theta_d(k, theta);
        let e = td - rd;
        if e.abs() < UNDISTORT_TOLERANCE || dtd.abs() < 1e-12 {
            break;
        }
        theta = (theta - e / dtd).clamp(0.0, FISHEYE_MAX_THETA);
    }
    let s = theta.tan() / rd;
    (u * s, v * s)
}

/// Inverts [`distort`] by Newton's method (as instant-ngp).
pub fn undistort(k: &Intrinsics, u: f32, v: f32) -> (f32, f32) {
    if k.lens == LensModel::Fisheye {
        return undistort_fisheye(k, u, v);
    }
    let (mut x, mut y) = (u, v);
    for _ in 0..UNDISTORT_ITERATIONS {
        let (fx, fy) = distort(k, x, y);
        let (ex, ey) = (fx - u, fy - v);
        if ex.abs() < UNDISTORT_TOLERANCE && ey.abs() < UNDISTORT_TOLERANCE {
            break;
        }
        // Jacobian by central differences (small and robust).
        let h = 1e-4;
        let (ax, ay) = distort(k, x + h, y);
        let (bx, by) = distort(k, x - h, y);
        let (cx, cy) = distort(k, x, y + h);
        let (dx, dy) = distort(k, x, y - h);
        let (j00, j10) = ((ax - bx) / (2.0 * h), (ay - by) / (2.0 * h));
        let (j01, j11) = ((cx - dx) / (2.0 * h), (cy - dy) / (2.0 * h));
        let det = j00 * j11 - j01 * j10;
        if det.abs() < 1e-12 {
            break;
        }
        x -= (j11 * ex - j01 * ey) / det;
        y -= (-j10 * ex + j00 * ey) / det;
    }
    (x, y)
}

/// The ray through image position (px, py) in pixels (pixel centres at +0.5).
#[inline]
pub fn ray(frame: &Frame, k: &Intrinsics, px: f32, py: f32) -> Ray {
    let (mut x, mut y) = ((px - k.cx) / k.fx, (py - k.cy) / k.fy);
    if k.has_distortion() {
        (x, y) = undistort(k, x, y);
    }
    let d = [x, -y, -1.0];
    let m = &frame.c2w;
    let mut w = [0f32; 3];
    for r in 0..3 {
        w[r] = m[r][0] * d[0] + m[r][1] * d[1] + m[r][2] * d[2];
    }
    let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    Ray { origin: [m[0][3], m[1][3], m[2][3]], dir: [w[0] / n, w[1] / n, w[2] / n] }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr() -> Intrinsics {
        Intrinsics {
            width: 100,
            height: 80,
            fx: 90.0,
            fy: 88.0,
            cx: 51.0,
            cy: 39.0,
            k1: 0.0578,
            k2: -0.0805,
            p1: -0.00098,
            p2: 0.000156,
            k3: 0.0,
            k4: 0.0,
            lens: LensModel::RadialTangential,
        }
    }

    #[test]
    fn undistort_inverts_the_k3_k4_polynomial_and_the_fisheye() {
        let rt = Intrinsics { k3: 0.012, k4: -0.004, ..intr() };
        let fish = Intrinsics {
            k1: 0.031,
            k2: -0.012,
            k3: 0.004,
            k4: -0.001,
            p1: 0.0,
            p2: 0.0,
            lens: LensModel::Fisheye,
            ..intr()
        };
        // The fisheye inverts out to wide angles; the polynomial within its monotonic range.
        for (k, far) in [(rt, (0.6, -0.4)), (fish, (1.2, -0.9))] {
            for &(x, y) in &[(0.0f32, 0.0f32), (0.3, -0.2), (-0.5, 0.45), (0.55, 0.5), far] {
                let (u, v) = distort(&k, x, y);
                let (x2, y2) = undistort(&k, u, v);
                let tol = 1e-5 * (1.0 + x.abs().max(y.abs()));
                assert!((x - x2).abs() < tol && (y - y2).abs() < tol, "{:?}: ({x},{y}) -> ({x2},{y2})", k.lens);
            }
        }
        // The equidistant projection itself: a ray 45 degrees off axis lands
        // at radius pi/4 with every coefficient zero.
        let ideal = Intrinsics { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0, ..fish };
        assert!(ideal.has_distortion());
        let (u, _) = distort(&ideal, 1.0, 0.0);
        assert!((u - std::f32::consts::FRAC_PI_4).abs() < 1e-6);
    }

    #[test]
    fn undistort_inverts_distort() {
        let k = intr();
        for &(x, y) in &[(0.0f32, 0.0f32), (0.3, -0.2), (-0.5, 0.45), (0.55, 0.5)] {
            let (u, v) = distort(&k, x, y);
            let (x2, y2) = undistort(&k, u, v);
            assert!((x - x2).abs() < 1e-5 && (y - y2).abs() < 1e-5, "({x},{y}) -> ({x2},{y2})");
        }
    }

    #[test]
    fn centre_ray_looks_down_minus_z() {
        let k = Intrinsics { k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, ..intr() };
        let f = Frame {
            name: "f".into(),
            c2w: [[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.5], [0.0, 0.0, 1.0, 2.0]],
            intrinsics: k,
        };
        let r = ray(&f, &k, k.cx, k.cy);
        assert_eq!(r.origin, [0.5, 0.5, 2.0]);
        assert!((r.dir[2] + 1.0).abs() < 1e-6);
        // A pixel below the centre points down (-y); right of it points +x.
        assert!(ray(&f, &k, k.cx, k.cy + 10.0).dir[1] < 0.0);
        assert!(ray(&f, &k, k.cx + 10.0, k.cy).dir[0] > 0.0);
    }
}
