//! The viewer's camera: an orbit camera (yaw, pitch, distance around a
//! target) that also pans, zooms and flies, and converts to the cameras the
//! core renderers take (a NeRF `Frame` + `Intrinsics`, an SDF `Camera`).
//! It projects world points (training-camera frustums) to the screen.
//!
//! Conventions are the core's: the unit cube, centre (0.5, 0.5, 0.5); NeRF
//! scenes are z up, meshes (SDF) y up; camera-to-world matrices are OpenGL
//! style (columns right, up, back, position; the camera looks down -back).

use glam::Vec3;
use ngp::core::nerf::scene::{Frame, Intrinsics};
use ngp::core::sdf::render::Camera as SdfCamera;

/// Which world axis points up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpAxis {
    /// NeRF scenes (and the CLI's `--orbit`).
    Z,
    /// Meshes / SDFs (OBJ and glTF convention).
    Y,
}

impl UpAxis {
    /// (a, b, up): yaw 0 looks from +a, yaw 90 degrees from +b.
    fn axes(self) -> (Vec3, Vec3, Vec3) {
        match self {
            UpAxis::Z => (Vec3::X, Vec3::Y, Vec3::Z),
            UpAxis::Y => (Vec3::Z, Vec3::X, Vec3::Y),
        }
    }
}

/// Largest |pitch|: keeps the basis defined (no looking straight down the up axis).
pub const MAX_PITCH: f32 = 89.0 * std::f32::consts::PI / 180.0;
pub const MIN_DISTANCE: f32 = 0.02;
pub const MAX_DISTANCE: f32 = 50.0;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target: Vec3,
    /// Radians around the up axis.
    pub yaw: f32,
    /// Radians above the horizontal plane.
    pub pitch: f32,
    pub distance: f32,
    /// Vertical field of view in degrees.
    pub fov_y_deg: f32,
    pub up_axis: UpAxis,
}

/// The camera's orthonormal basis and position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Basis {
    pub right: Vec3,
    pub up: Vec3,
    /// Points from the target towards the camera (the camera looks along -back).
    pub back: Vec3,
    pub position: Vec3,
}

impl OrbitCamera {
    /// The default view of a scene: the CLI's `--orbit` pose for NeRF
    /// (radius 1.3, 30 degrees up, 40 degree fov), the SDF render's for meshes.
    pub fn home(up_axis: UpAxis) -> Self {
        let (distance, pitch) = match up_axis {
            UpAxis::Z => (1.3, 30f32),
            UpAxis::Y => (2.0, 20f32),
        };
        Self { target: Vec3::splat(0.5), yaw: 0.0, pitch: pitch.to_radians(), distance, fov_y_deg: 40.0, up_axis }
    }

    /// Unit vector from the target to the camera.
    pub fn back(&self) -> Vec3 {
        let (a, b, up) = self.up_axis.axes();
        let (cp, sp) = (self.pitch.cos(), self.pitch.sin());
        a * (cp * self.yaw.cos()) + b * (cp * self.yaw.sin()) + up * sp
    }

    pub fn position(&self) -> Vec3 {
        self.target + self.back() * self.distance
    }

    pub fn basis(&self) -> Basis {
        let back = self.back();
        let world_up = self.up_axis.axes().2;
        let right = world_up.cross(back).normalize();
        let up = back.cross(right);
        Basis { right, up, back, position: self.target + back * self.distance }
    }

    /// A camera at `eye` looking at `target`.
    pub fn look_at(eye: Vec3, target: Vec3, up_axis: UpAxis, fov_y_deg: f32) -> Self {
        let d = eye - target;
        let distance = d.length().max(MIN_DISTANCE);
        let (yaw, pitch) = yaw_pitch(d / distance, up_axis);
        Self { target, yaw, pitch, distance, fov_y_deg, up_axis }
    }

    /// Orbit by a mouse drag of (dx, dy) pixels.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        const RAD_PER_PX: f32 = 0.008;
        self.yaw -= dx * RAD_PER_PX;
        self.pitch = (self.pitch + dy * RAD_PER_PX).clamp(-MAX_PITCH, MAX_PITCH);
    }

    /// Pan so that the point under the cursor follows a drag of (dx, dy)
    /// pixels in a viewport `viewport_h` pixels high.
    pub fn pan(&mut self, dx: f32, dy: f32, viewport_h: f32) {
        let b = self.basis();
        let world_per_px = 2.0 * self.distance * (0.5 * self.fov_y_deg.to_radians()).tan() / viewport_h.max(1.0);
        self.target += (-b.right * dx + b.up * dy) * world_per_px;
    }

    /// Zoom by `scroll` (pixels of wheel scroll; positive moves closer).
    pub fn zoom(&mut self, scroll: f32) {
        self.distance = (self.distance * (-scroll * 0.002).exp()).clamp(MIN_DISTANCE, MAX_DISTANCE);
    }

    /// Fly: moves camera and target together, `forward`/`right`/`up` in
    /// [-1, 1] (WASD / QE) for `dt` seconds at `speed` units per second.
    pub fn fly(&mut self, forward: f32, right: f32, up: f32, dt: f32, speed: f32) {
        let b = self.basis();
        let world_up = self.up_axis.axes().2;
        self.target += (-b.back * forward + b.right * right + world_up * up) * (speed * dt);
    }

    /// Camera-to-world matrix (OpenGL convention, 3 x 4 rows).
    pub fn c2w(&self) -> [[f32; 4]; 3] {
        let b = self.basis();
        [0, 1, 2].map(|r| [b.right[r], b.up[r], b.back[r], b.position[r]])
    }

    /// Pinhole intrinsics of this camera at `width x height` (square pixels, centred).
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        Intrinsics::pinhole(width, height, focal(height, self.fov_y_deg))
    }

    /// The NeRF renderer's camera at `width x height`.
    pub fn nerf_view(&self, width: u32, height: u32) -> (Frame, Intrinsics) {
        let k = self.intrinsics(width, height);
        (Frame { name: "viewer".into(), c2w: self.c2w(), intrinsics: k }, k)
    }

    /// The SDF sphere tracer's camera.
    pub fn sdf_camera(&self) -> SdfCamera {
        let b = self.basis();
        SdfCamera { origin: b.position, forward: -b.back, up: b.up, fov_y_deg: self.fov_y_deg }
    }

    /// The orbit camera closest to a camera-to-world pose: same position
    /// and viewing direction (roll about the view axis is dropped), the
    /// target where the view axis passes closest to `pivot`.
    pub fn from_c2w(c2w: &[[f32; 4]; 3], up_axis: UpAxis, pivot: Vec3, fov_y_deg: f32) -> Self {
        let pos = Vec3::new(c2w[0][3], c2w[1][3], c2w[2][3]);
        let back = Vec3::new(c2w[0][2], c2w[1][2], c2w[2][2]).normalize();
        let distance = (pos - pivot).dot(back).max(0.1);
        let (yaw, pitch) = yaw_pitch(back, up_axis);
        Self { target: pos - back * distance, yaw, pitch, distance, fov_y_deg, up_axis }
    }

    /// Projects a world point to pixel coordinates (x right, y down) of a
    /// `width x height` view; `None` behind (or nearly at) the camera.
    pub fn project(&self, p: Vec3, width: f32, height: f32) -> Option<[f32; 2]> {
        let b = self.basis();
        let d = p - b.position;
        let (x, y, z) = (d.dot(b.right), d.dot(b.up), -d.dot(b.back));
        if z < 1e-3 {
            return None;
        }
        let f = 0.5 * height / (0.5 * self.fov_y_deg.to_radians()).tan();
        Some([width / 2.0 + f * x / z, height / 2.0 - f * y / z])
    }

    /// Projects a world-space segment, clipped to the part in front of the camera.
    pub fn project_segment(&self, a: Vec3, b: Vec3, width: f32, height: f32) -> Option<[[f32; 2]; 2]> {
        const NEAR: f32 = 1e-2;
        let basis = self.basis();
        let depth = |p: Vec3| -(p - basis.position).dot(basis.back);
        let (da, db) = (depth(a), depth(b));
        if da < NEAR && db < NEAR {
            return None;
        }
        let clip = |p: Vec3, dp: f32, q: Vec3, dq: f32| {
            if dp >= NEAR { p } else { p + (q - p) * ((NEAR - dp) / (dq - dp)) }
        };
        let (a2, b2) = (clip(a, da, b, db), clip(b, db, a, da));
        Some([self.project(a2, width, height)?, self.project(b2, width, height)?])
    }
}

/// Focal length in pixels for a vertical field of view.
pub fn focal(height: u32, fov_y_deg: f32) -> f32 {
    0.5 * height as f32 / (0.5 * fov_y_deg.to_radians()).tan()
}

/// Vertical field of view (degrees) of intrinsics.
pub fn fov_y_deg(k: &Intrinsics) -> f32 {
    (2.0 * (0.5 * k.height as f32 / k.fy).atan()).to_degrees()
}

/// Yaw and pitch of a unit "back" vector.
fn yaw_pitch(back: Vec3, up_axis: UpAxis) -> (f32, f32) {
    let (a, b, up) = up_axis.axes();
    let pitch = back.dot(up).clamp(-1.0, 1.0).asin().clamp(-MAX_PITCH, MAX_PITCH);
    (back.dot(b).atan2(back.dot(a)), pitch)
}

/// A training camera's frustum in world space: the apex and the four image
/// corners at `depth` along the view axis (top-left, top-right,
/// bottom-right, bottom-left).
pub fn frustum(c2w: &[[f32; 4]; 3], k: &Intrinsics, depth: f32) -> [Vec3; 5] {
    let col = |c: usize| Vec3::new(c2w[0][c], c2w[1][c], c2w[2][c]);
    let (r, u, b, pos) = (col(0), col(1), col(2), col(3));
    let corner = |px: f32, py: f32| {
        let (x, y) = ((px - k.cx) / k.fx, (py - k.cy) / k.fy);
        pos + (r * x - u * y - b) * depth
    };
    let (w, h) = (k.width as f32, k.height as f32);
    [pos, corner(0.0, 0.0), corner(w, 0.0), corner(w, h), corner(0.0, h)]
}

/// The eight segments that draw a frustum from [`frustum`]'s points.
pub const FRUSTUM_EDGES: [(usize, usize); 8] = [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1)];

#[cfg(test)]
mod tests {
    use super::*;
    use ngp::core::nerf::camera::ray;

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).length() < tol
    }

    #[test]
    fn home_matches_the_cli_orbit_pose() {
        // The CLI's orbit(): back = (cos el cos az, cos el sin az, sin el),
        // right = normalize(-back.y, back.x, 0), up = back x right.
        let mut cam = OrbitCamera::home(UpAxis::Z);
        cam.yaw = 0.7;
        let (el, az) = (30f32.to_radians(), 0.7f32);
        let back = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let right = Vec3::new(-back.y, back.x, 0.0).normalize();
        let up = back.cross(right);
        let b = cam.basis();
        assert!(close(b.back, back, 1e-6) && close(b.right, right, 1e-6) && close(b.up, up, 1e-6));
        assert!(close(b.position, Vec3::splat(0.5) + back * 1.3, 1e-6));
    }

    #[test]
    fn basis_is_orthonormal_and_right_handed() {
        for up_axis in [UpAxis::Z, UpAxis::Y] {
            for (yaw, pitch) in [(0.0, 0.0), (1.0, 0.5), (-2.5, -1.2), (3.0, 1.5)] {
                let cam = OrbitCamera { yaw, pitch, ..OrbitCamera::home(up_axis) };
                let b = cam.basis();
                for v in [b.right, b.up, b.back] {
                    assert!((v.length() - 1.0).abs() < 1e-5);
                }
                assert!(b.right.dot(b.up).abs() < 1e-5 && b.right.dot(b.back).abs() < 1e-5);
                assert!(close(b.right.cross(b.up), b.back, 1e-5));
                // The camera's up never points below the horizon: no roll.
                assert!(b.up.dot(up_axis.axes().2) > 0.0);
            }
        }
    }

    #[test]
    fn centre_pixel_ray_looks_at_the_target() {
        let cam = OrbitCamera { yaw: 2.0, pitch: -0.3, distance: 1.7, ..OrbitCamera::home(UpAxis::Z) };
        let (frame, k) = cam.nerf_view(64, 48);
        let r = ray(&frame, &k, 32.0, 24.0);
        let want = (cam.target - cam.position()).normalize();
        assert!(close(Vec3::from(r.dir), want, 1e-5));
        assert!(close(Vec3::from(r.origin), cam.position(), 1e-5));
        // The SDF camera agrees.
        let s = OrbitCamera { up_axis: UpAxis::Y, ..cam }.sdf_camera();
        let d = s.ray(32.0, 24.0, 64, 48);
        let want = (cam.target - OrbitCamera { up_axis: UpAxis::Y, ..cam }.position()).normalize();
        assert!(close(d, want, 1e-5));
    }

    #[test]
    fn look_at_and_from_c2w_round_trip() {
        for up_axis in [UpAxis::Z, UpAxis::Y] {
            let cam = OrbitCamera::look_at(Vec3::new(1.4, -0.2, 0.9), Vec3::splat(0.5), up_axis, 50.0);
            assert!(close(cam.position(), Vec3::new(1.4, -0.2, 0.9), 1e-5));
            let back = cam.c2w();
            let again = OrbitCamera::from_c2w(&back, up_axis, Vec3::splat(0.5), 50.0);
            assert!(close(again.position(), cam.position(), 1e-4));
            assert!(close(again.target, cam.target, 1e-4));
            assert!((again.distance - cam.distance).abs() < 1e-4);
        }
    }

    #[test]
    fn projection_agrees_with_the_core_ray() {
        // A point on the ray through pixel (px, py) projects back to (px, py).
        let cam = OrbitCamera { yaw: -0.4, pitch: 0.6, fov_y_deg: 55.0, ..OrbitCamera::home(UpAxis::Z) };
        let (frame, k) = cam.nerf_view(200, 120);
        for (px, py) in [(100.0, 60.0), (10.5, 3.5), (180.0, 110.0)] {
            let r = ray(&frame, &k, px, py);
            let p = Vec3::from(r.origin) + Vec3::from(r.dir) * 0.8;
            let q = cam.project(p, 200.0, 120.0).unwrap();
            assert!((q[0] - px).abs() < 1e-3 && (q[1] - py).abs() < 1e-3, "{q:?} vs {px},{py}");
        }
        // Behind the camera: nothing.
        assert!(cam.project(cam.position() + cam.back(), 200.0, 120.0).is_none());
    }

    #[test]
    fn frustum_corners_project_to_image_corners() {
        // Seen from its own pose, a frustum's corners land on the image corners.
        let cam = OrbitCamera { yaw: 1.1, pitch: 0.2, fov_y_deg: 45.0, ..OrbitCamera::home(UpAxis::Z) };
        let (w, h) = (160u32, 90u32);
        let k = cam.intrinsics(w, h);
        let f = frustum(&cam.c2w(), &k, 0.3);
        assert!(close(f[0], cam.position(), 1e-6));
        let want = [[0.0, 0.0], [160.0, 0.0], [160.0, 90.0], [0.0, 90.0]];
        for (c, want) in f[1..].iter().zip(want) {
            let q = cam.project(*c, w as f32, h as f32).unwrap();
            assert!((q[0] - want[0]).abs() < 1e-2 && (q[1] - want[1]).abs() < 1e-2, "{q:?} vs {want:?}");
        }
        // And the corners sit at the requested depth along the view axis.
        for c in &f[1..] {
            assert!(((*c - f[0]).dot(-cam.back()) - 0.3).abs() < 1e-5);
        }
    }

    #[test]
    fn segment_clipping_keeps_the_visible_part() {
        let cam = OrbitCamera::home(UpAxis::Z);
        let (w, h) = (100.0, 100.0);
        // From the target (visible) to far behind the camera.
        let behind = cam.position() + cam.back() * 2.0;
        let s = cam.project_segment(cam.target, behind, w, h).unwrap();
        assert!((s[0][0] - 50.0).abs() < 1e-3 && (s[0][1] - 50.0).abs() < 1e-3);
        assert!(s[1].iter().all(|v| v.is_finite()));
        // Entirely behind: nothing.
        assert!(cam.project_segment(behind, behind + cam.back(), w, h).is_none());
    }

    #[test]
    fn orbit_pan_zoom_fly() {
        let mut cam = OrbitCamera::home(UpAxis::Z);
        let t0 = cam.target;
        // Orbit keeps the target and distance; pitch is clamped.
        cam.orbit(100.0, 10_000.0);
        assert_eq!(cam.target, t0);
        assert!((cam.pitch - MAX_PITCH).abs() < 1e-6 && (cam.position() - t0).length() - cam.distance < 1e-5);
        // Pan moves the target in the image plane only.
        let b = cam.basis();
        cam.pan(30.0, -20.0, 400.0);
        let d = cam.target - t0;
        assert!(d.length() > 0.0 && d.dot(b.back).abs() < 1e-5);
        assert!(d.dot(b.right) < 0.0, "dragging right moves the target left");
        // Zoom in shortens the distance, within limits.
        let d0 = cam.distance;
        cam.zoom(100.0);
        assert!(cam.distance < d0);
        cam.zoom(-1e6);
        assert_eq!(cam.distance, MAX_DISTANCE);
        // Fly forward moves camera and target along the view direction.
        let mut cam = OrbitCamera::home(UpAxis::Y);
        let (p0, back) = (cam.position(), cam.back());
        cam.fly(1.0, 0.0, 0.0, 0.5, 2.0);
        assert!(close(cam.position(), p0 - back, 1e-5));
        cam.fly(0.0, 0.0, 1.0, 1.0, 1.0);
        assert!(close(cam.position(), p0 - back + Vec3::Y, 1e-5));
    }

    #[test]
    fn fov_round_trips_through_the_focal_length() {
        let k = OrbitCamera { fov_y_deg: 63.0, ..OrbitCamera::home(UpAxis::Z) }.intrinsics(300, 200);
        assert!((fov_y_deg(&k) - 63.0).abs() < 1e-4);
        assert!((k.fx - focal(200, 63.0)).abs() < 1e-6);
    }
}
