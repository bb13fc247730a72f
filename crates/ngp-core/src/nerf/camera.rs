//! Camera rays: pinhole with OpenCV radial-tangential distortion (undone
//! by Newton iteration), pixel centres at +0.5, OpenGL camera convention
//! (looking down -Z, +Y up, image y down).

use super::scene::{Frame, Intrinsics};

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

/// OpenCV's forward distortion of normalised image coordinates.
#[inline]
pub fn distort(k: &Intrinsics, x: f32, y: f32) -> (f32, f32) {
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k.k1 + r2 * k.k2);
    (
        x * radial + 2.0 * k.p1 * x * y + k.p2 * (r2 + 2.0 * x * x),
        y * radial + k.p1 * (r2 + 2.0 * y * y) + 2.0 * k.p2 * x * y,
    )
}

/// Inverts [`distort`] by Newton's method (as instant-ngp).
pub fn undistort(k: &Intrinsics, u: f32, v: f32) -> (f32, f32) {
    let (mut x, mut y) = (u, v);
    for _ in 0..10 {
        let (fx, fy) = distort(k, x, y);
        let (ex, ey) = (fx - u, fy - v);
        if ex.abs() < 1e-7 && ey.abs() < 1e-7 {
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
        }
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
