//! Sphere-traced views of a learned SDF: shaded (Lambert with a key light
//! and ambient), normals, and depth. Rays are traced in chunks (256 pixels
//! per CPU task, 2^16 per device batch), each iteration one batched field
//! evaluation of the chunk's live rays; one tracer for both backends.

use glam::Vec3;
use rayon::prelude::*;

use super::{DistanceField, NORMAL_H, SdfModel, TETRA, tetra_normal};
use crate::error::Result;
use crate::field::ImageScratch;
use crate::grid::GridScratch;
use crate::image_io::{LinearImage, srgb_to_linear};
use crate::mesh::Aabb;

/// A pinhole camera in the unit cube.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// The eye, in unit-cube coordinates.
    pub origin: Vec3,
    /// Unit viewing direction.
    pub forward: Vec3,
    /// Unit up vector, orthogonal to `forward`.
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov_y_deg: f32,
}

impl Camera {
    /// A camera at `origin` looking at `target`, with `up` made orthogonal to the
    /// view direction.
    pub fn look_at(origin: Vec3, target: Vec3, up: Vec3, fov_y_deg: f32) -> Self {
        let forward = (target - origin).normalize();
        let right = forward.cross(up).normalize();
        Self { origin, forward, up: right.cross(forward), fov_y_deg }
    }

    /// The direction through pixel (x, y) (continuous, top-left origin).
    pub fn ray(&self, x: f32, y: f32, width: u32, height: u32) -> Vec3 {
        let right = self.forward.cross(self.up);
        let t = (0.5 * self.fov_y_deg.to_radians()).tan();
        let u = (2.0 * x / width as f32 - 1.0) * t * width as f32 / height as f32;
        let v = (1.0 - 2.0 * y / height as f32) * t;
        (self.forward + right * u + self.up * v).normalize()
    }
}

/// `n` cameras on a circle around the cube's centre, `elevation_deg` above
/// the horizontal plane, y up (the convention of OBJ and glTF files).
pub fn orbit(n: u32, radius: f32, elevation_deg: f32, fov_y_deg: f32) -> Vec<Camera> {
    let c = Vec3::splat(0.5);
    let el = elevation_deg.to_radians();
    (0..n)
        .map(|i| {
            let az = i as f32 / n.max(1) as f32 * std::f32::consts::TAU;
            let dir = Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
            Camera::look_at(c + dir * radius, c, Vec3::Y, fov_y_deg)
        })
        .collect()
}

/// A rendered view.
pub struct SdfView {
    /// Lambert-shaded surface (key light and ambient) on a white background.
    pub shaded: LinearImage,
    /// (n + 1) / 2 per channel, stored so that a PNG holds those values.
    pub normals: LinearImage,
    /// Distance along the ray to the hit (unit-cube units), infinity on a miss.
    pub depth: Vec<f32>,
    /// Pixels whose ray hit the surface.
    pub hits: usize,
    /// Field evaluations per pixel, on average.
    pub evals_per_pixel: f64,
}

const MAX_STEPS: u32 = 256;
const HIT_EPS: f32 = 2e-4;
/// Steps are shortened a little: a learned SDF is only roughly 1-Lipschitz.
const STEP_SCALE: f32 = 0.9;

/// Pixels a CPU task traces together.
const CPU_CHUNK: usize = 256;

/// Pixels one device batch traces together ([`render_on`]).
pub const DEVICE_CHUNK: usize = 1 << 16;

/// Signed distances of a batch of unit-cube points into the slice given.
type DistanceFn<'a, E> = dyn FnMut(&[Vec3], &mut [f32]) -> std::result::Result<(), E> + 'a;

/// One chunk of pixels traced: each pixel's hit distance (infinity on a
/// miss), the hits' normals in pixel order, and the field evaluations.
type Traced = (Vec<f32>, Vec<Vec3>, u64);

/// Sphere-traces `cam` at `width x height` on the CPU, chunks of
/// [`CPU_CHUNK`] pixels in parallel.
pub fn render(model: &SdfModel, cam: &Camera, width: u32, height: u32) -> SdfView {
    let n = width as usize * height as usize;
    let bounds = model.region.inflate(1e-3);
    let results: Vec<Traced> = (0..n.div_ceil(CPU_CHUNK))
        .into_par_iter()
        .map_init(
            || (ImageScratch { grid: GridScratch::no_grad(), ..Default::default() }, Vec::new()),
            |(s, pos), c| {
                let (start, len) = (c * CPU_CHUNK, CPU_CHUNK.min(n - c * CPU_CHUNK));
                let dist = &mut |p: &[Vec3], d: &mut [f32]| -> std::result::Result<(), std::convert::Infallible> {
                    model.distances_with(p, d, s, pos);
                    Ok(())
                };
                let Ok(t) = trace_chunk(dist, &bounds, cam, (width, height), start..start + len);
                t
            },
        )
        .collect();
    shade(cam, width, height, &results, CPU_CHUNK)
}

/// As [`render`] with the distances of `field` (a device's copy of the
/// model: `ngp_wgsl::export::GpuSdfField`) over the model's `region`, in
/// batches of [`DEVICE_CHUNK`] pixels: the same steps, hits and shading.
pub fn render_on(field: &dyn DistanceField, region: &Aabb, cam: &Camera, width: u32, height: u32) -> Result<SdfView> {
    let n = width as usize * height as usize;
    let bounds = region.inflate(1e-3);
    let dist = &mut |p: &[Vec3], d: &mut [f32]| field.distances(p, d);
    let results = (0..n.div_ceil(DEVICE_CHUNK))
        .map(|c| {
            let (start, len) = (c * DEVICE_CHUNK, DEVICE_CHUNK.min(n - c * DEVICE_CHUNK));
            trace_chunk(dist, &bounds, cam, (width, height), start..start + len)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(shade(cam, width, height, &results, DEVICE_CHUNK))
}

/// Sphere-traces the pixels `px` of a `size` view from `cam` through the
/// cube `bounds`: each iteration one batch of `dist` over the live rays,
/// then the hits' normals (the tetrahedron gradient, [`super::NORMAL_H`]).
fn trace_chunk<E>(
    dist: &mut DistanceFn<'_, E>,
    bounds: &Aabb,
    cam: &Camera,
    (width, height): (u32, u32),
    px: std::ops::Range<usize>,
) -> std::result::Result<Traced, E> {
    let len = px.len();
    let dirs: Vec<Vec3> = px
        .map(|i| cam.ray((i % width as usize) as f32 + 0.5, (i / width as usize) as f32 + 0.5, width, height))
        .collect();
    let mut t = vec![f32::INFINITY; len];
    let mut t_far = vec![0f32; len];
    let mut live: Vec<usize> = Vec::with_capacity(len);
    for (k, d) in dirs.iter().enumerate() {
        if let Some((near, far)) = bounds.ray(cam.origin, d.recip()) {
            t[k] = near.max(0.0);
            t_far[k] = far;
            live.push(k);
        }
    }
    let mut hit = vec![false; len];
    let (mut p, mut d) = (Vec::new(), Vec::new());
    let mut evals = 0u64;
    for _ in 0..MAX_STEPS {
        if live.is_empty() {
            break;
        }
        p.clear();
        p.extend(live.iter().map(|&k| cam.origin + dirs[k] * t[k]));
        d.resize(p.len(), 0.0);
        dist(&p, &mut d)?;
        evals += p.len() as u64;
        let mut j = 0;
        live.retain(|&k| {
            let dist = d[j];
            j += 1;
            if dist.abs() < HIT_EPS {
                hit[k] = true;
                return false;
            }
            t[k] += dist * STEP_SCALE;
            if t[k] > t_far[k] {
                t[k] = f32::INFINITY;
                return false;
            }
            true
        });
    }
    for k in 0..len {
        if !hit[k] {
            t[k] = f32::INFINITY; // missed, or ran out of steps
        }
    }
    let hp: Vec<Vec3> = (0..len).filter(|&k| hit[k]).map(|k| cam.origin + dirs[k] * t[k]).collect();
    let probe: Vec<Vec3> = hp.iter().flat_map(|&q| TETRA.map(|e| q + e * NORMAL_H)).collect();
    let mut f = vec![0f32; probe.len()];
    dist(&probe, &mut f)?;
    let normals = f.chunks_exact(4).map(tetra_normal).collect();
    Ok((t, normals, evals + 4 * hp.len() as u64))
}

/// The view from the traced chunks (of `chunk` pixels each, in order).
fn shade(cam: &Camera, width: u32, height: u32, results: &[Traced], chunk: usize) -> SdfView {
    let n = width as usize * height as usize;
    let light = (cam.up * 0.8 - cam.forward * 0.6 + cam.forward.cross(cam.up) * -0.4).normalize();
    let mut shaded = vec![1f32; n * 3];
    let mut normals = vec![1f32; n * 3];
    let mut depth = Vec::with_capacity(n);
    let (mut hits, mut evals) = (0usize, 0u64);
    for (c, (t, nrm, e)) in results.iter().enumerate() {
        evals += e;
        let mut ni = nrm.iter();
        for (k, &tk) in t.iter().enumerate() {
            let i = c * chunk + k;
            depth.push(tk);
            if tk.is_finite() {
                hits += 1;
                let nv = *ni.next().expect("a normal per hit");
                let lambert = nv.dot(light).max(0.0);
                let shade = 0.12 + 0.88 * lambert;
                let albedo = [0.80, 0.74, 0.66];
                for ch in 0..3 {
                    shaded[i * 3 + ch] = albedo[ch] * shade;
                    normals[i * 3 + ch] = srgb_to_linear(nv[ch] * 0.5 + 0.5);
                }
            }
        }
    }
    SdfView {
        shaded: LinearImage { width, height, data: shaded },
        normals: LinearImage { width, height, data: normals },
        depth,
        hits,
        evals_per_pixel: evals as f64 / n as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orbit_cameras_look_at_the_centre_with_y_up() {
        for c in orbit(6, 1.5, 20.0, 40.0) {
            let to_centre = (Vec3::splat(0.5) - c.origin).normalize();
            assert!(c.forward.dot(to_centre) > 0.9999);
            assert!(c.up.dot(c.forward).abs() < 1e-5 && c.up.y > 0.0);
            assert!(((c.origin - Vec3::splat(0.5)).length() - 1.5).abs() < 1e-5);
            // The centre pixel looks along the forward axis; the top row looks up.
            assert!(c.ray(50.0, 50.0, 100, 100).dot(c.forward) > 0.9999);
            assert!(c.ray(50.0, 0.0, 100, 100).dot(c.up) > 0.3);
        }
    }
}
