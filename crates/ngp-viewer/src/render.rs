//! Turns a model + a view into display pixels by calling the core's
//! renderers (CPU path). Only colour mapping of the outputs lives here.
//!
//! A GPU path would render into a wgpu texture shared with eframe and draw
//! it with an `egui_wgpu` paint callback instead of returning bytes; the
//! [`render`] signature is the seam where that backend plugs in.

use std::path::Path;

use anyhow::{Context, Result, bail};
use ngp_core::image_io::linear_to_srgb;
use ngp_core::image_trainer::ImageModel;
use ngp_core::nerf::model::NerfModel;
use ngp_core::nerf::scene::{Frame, Rgba8};
use ngp_core::sdf::SdfModel;
use ngp_core::snapshot::Snapshot;

use crate::camera::{OrbitCamera, UpAxis};

/// A model the viewer can show.
#[derive(Clone, Debug)]
pub enum ViewModel {
    Image(ImageModel),
    Nerf(Box<NerfModel>),
    Sdf(SdfModel),
}

impl ViewModel {
    pub fn load(path: &Path) -> Result<Self> {
        let snap = Snapshot::load(path)?;
        Ok(match snap.header.kind.as_str() {
            "image" => Self::Image(ImageModel::from_snapshot(&snap, path)?),
            "nerf" => Self::Nerf(Box::new(NerfModel::from_snapshot(&snap, path)?)),
            "sdf" => Self::Sdf(SdfModel::from_snapshot(&snap, path)?),
            k => bail!("{}: unknown snapshot kind {k:?} (image, nerf, sdf)", path.display()),
        })
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Self::Image(_) => "image",
            Self::Nerf(_) => "nerf",
            Self::Sdf(_) => "sdf",
        }
    }

    pub fn step(&self) -> u32 {
        match self {
            Self::Image(m) => m.step,
            Self::Nerf(m) => m.step,
            Self::Sdf(m) => m.step,
        }
    }

    pub fn up_axis(&self) -> UpAxis {
        match self {
            Self::Sdf(_) => UpAxis::Y,
            _ => UpAxis::Z,
        }
    }

    pub fn modes(&self) -> &'static [Mode] {
        match self {
            Self::Image(_) => &[Mode::Colour],
            Self::Nerf(_) => &[Mode::Colour, Mode::Depth, Mode::Opacity, Mode::Error],
            Self::Sdf(_) => &[Mode::Colour, Mode::Depth, Mode::Normals],
        }
    }

    pub fn to_snapshot(&self) -> Snapshot {
        match self {
            Self::Image(m) => m.to_snapshot(None),
            Self::Nerf(m) => m.to_snapshot(None),
            Self::Sdf(m) => m.to_snapshot(None),
        }
    }

    /// Marching-cubes mesh of the model (SDF zero level set, NeRF density 2.5).
    pub fn export_mesh(&self, path: &Path, res: usize) -> Result<usize> {
        let mesh = match self {
            Self::Sdf(m) => m.extract_mesh(res, true)?,
            Self::Nerf(m) => ngp_core::nerf::export::extract_mesh(m, res, 2.5)?,
            Self::Image(_) => bail!("an image model has no surface to export"),
        };
        mesh.save(path).with_context(|| format!("{}: cannot write mesh", path.display()))?;
        Ok(mesh.triangles.len())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Colour,
    Depth,
    Normals,
    Opacity,
    /// |render - ground truth| on a training view.
    Error,
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Colour => "colour",
            Mode::Depth => "depth",
            Mode::Normals => "normals",
            Mode::Opacity => "opacity",
            Mode::Error => "error vs training image",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "colour" | "color" => Mode::Colour,
            "depth" => Mode::Depth,
            "normals" => Mode::Normals,
            "opacity" => Mode::Opacity,
            "error" => Mode::Error,
            _ => return None,
        })
    }
}

/// A scene's training cameras and images (for frustums, snapping, error view).
#[derive(Debug, Default)]
pub struct TrainingViews {
    pub frames: Vec<Frame>,
    pub images: Vec<Rgba8>,
}

/// What to render.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewSpec {
    pub camera: OrbitCamera,
    /// Exactly this training camera (after "snap"), until the camera moves.
    pub training_view: Option<usize>,
    pub mode: Mode,
}

/// An RGBA8 image ready for a texture.
#[derive(Clone, Debug)]
pub struct Rendered {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
    /// The model's step.
    pub step: u32,
    /// E.g. the PSNR against the training image.
    pub note: Option<String>,
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// A perceptual-ish ramp for scalar fields (dark blue -> cyan -> yellow -> red).
pub fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[0.05, 0.03, 0.25], [0.1, 0.45, 0.85], [0.3, 0.85, 0.6], [0.98, 0.85, 0.2], [0.85, 0.1, 0.1]];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    [0, 1, 2].map(|k| to_u8(STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f))
}

/// Depth as a ramp (near = warm) over the finite, covered pixels.
fn depth_rgba(depth: &[f32], covered: impl Fn(usize) -> bool) -> Vec<u8> {
    let ok = |i: usize| depth[i].is_finite() && covered(i);
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for i in 0..depth.len() {
        if ok(i) {
            lo = lo.min(depth[i]);
            hi = hi.max(depth[i]);
        }
    }
    let span = (hi - lo).max(1e-6);
    (0..depth.len())
        .flat_map(|i| {
            let [r, g, b] = if ok(i) { ramp(1.0 - (depth[i] - lo) / span) } else { [0, 0, 0] };
            [r, g, b, 255]
        })
        .collect()
}

fn srgb_rgba(rgb: &[f32]) -> Vec<u8> {
    rgb.chunks_exact(3).flat_map(|c| [to_u8(c[0]), to_u8(c[1]), to_u8(c[2]), 255]).collect()
}

fn linear_rgba(rgb: &[f32]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .flat_map(|c| [to_u8(linear_to_srgb(c[0])), to_u8(linear_to_srgb(c[1])), to_u8(linear_to_srgb(c[2])), 255])
        .collect()
}

/// Size of a render of aspect `aspect` (w/h) that fits in `max_w x max_h`.
pub fn fit(aspect: f32, max_w: u32, max_h: u32) -> (u32, u32) {
    let (mw, mh) = (max_w.max(1) as f32, max_h.max(1) as f32);
    let (w, h) = if mw / mh > aspect { (mh * aspect, mh) } else { (mw, mw / aspect) };
    ((w.round() as u32).max(1), (h.round() as u32).max(1))
}

/// Renders `spec` at (at most) `width x height` on the CPU.
pub fn render(model: &ViewModel, spec: &ViewSpec, width: u32, height: u32, views: &TrainingViews) -> Rendered {
    let step = model.step();
    match model {
        ViewModel::Image(m) => {
            let (w, h) = fit(m.width as f32 / m.height as f32, width, height);
            let img = m.render(w, h);
            Rendered { width: w, height: h, rgba: linear_rgba(&img.data), step, note: None }
        }
        ViewModel::Nerf(m) => {
            let exact = spec.training_view.and_then(|i| views.frames.get(i).map(|f| (i, f)));
            let (frame, k) = match exact {
                Some((_, f)) => {
                    let k0 = f.intrinsics;
                    let (w, h) = fit(k0.width as f32 / k0.height as f32, width, height);
                    (f.clone(), k0.resized(w, h))
                }
                None => spec.camera.nerf_view(width, height),
            };
            let bg = m.eval_background();
            let v = m.render_view_with(&frame, &k, bg, 0.01);
            let (w, h) = (v.width, v.height);
            let (rgba, note) = match spec.mode {
                Mode::Depth => (depth_rgba(&v.depth, |i| v.opacity[i] > 0.5), None),
                Mode::Opacity => (v.opacity.iter().flat_map(|&o| [to_u8(o), to_u8(o), to_u8(o), 255]).collect(), None),
                Mode::Error => match exact.and_then(|(i, _)| views.images.get(i)) {
                    Some(gt) => {
                        let gt = resample(gt, w, h, bg);
                        let psnr = ngp_core::metrics::psnr(&v.rgb, &gt);
                        let rgba = v
                            .rgb
                            .chunks_exact(3)
                            .zip(gt.chunks_exact(3))
                            .flat_map(|(a, b)| {
                                let e = (0..3).map(|k| (a[k] - b[k]).abs()).sum::<f32>() / 3.0;
                                let [r, g, b] = ramp(e * 4.0);
                                [r, g, b, 255]
                            })
                            .collect();
                        (rgba, Some(format!("PSNR {psnr:.2} dB against training view {}", exact.unwrap().0)))
                    }
                    None => (srgb_rgba(&v.rgb), Some("error view: snap to a training camera first".into())),
                },
                _ => (srgb_rgba(&v.rgb), None),
            };
            Rendered { width: w, height: h, rgba, step, note }
        }
        ViewModel::Sdf(m) => {
            let v = ngp_core::sdf::render::render(m, &spec.camera.sdf_camera(), width, height);
            let rgba = match spec.mode {
                Mode::Normals => linear_rgba(&v.normals.data),
                Mode::Depth => depth_rgba(&v.depth, |_| true),
                _ => linear_rgba(&v.shaded.data),
            };
            Rendered { width, height, rgba, step, note: None }
        }
    }
}

/// A training image, nearest-sampled to `w x h`, composited on `bg`, as sRGB in [0,1].
fn resample(img: &Rgba8, w: u32, h: u32, bg: [f32; 3]) -> Vec<f32> {
    let mut out = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        let sy = ((y as f32 + 0.5) * img.height as f32 / h as f32) as u32;
        for x in 0..w {
            let sx = ((x as f32 + 0.5) * img.width as f32 / w as f32) as u32;
            let p = img.pixel(sx.min(img.width - 1), sy.min(img.height - 1));
            out.extend((0..3).map(|k| p[k] * p[3] + bg[k] * (1.0 - p[3])));
        }
    }
    out
}

/// Writes RGBA8 pixels as a PNG (via a temporary file, then renamed).
pub fn save_png(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<()> {
    let tmp = ngp_core::image_io::temp_path(path);
    let res =
        image::save_buffer_with_format(&tmp, rgba, width, height, image::ColorType::Rgba8, image::ImageFormat::Png);
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        bail!("{}: cannot write PNG: {e}", path.display());
    }
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write PNG", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_keeps_aspect_within_bounds() {
        assert_eq!(fit(1.0, 200, 100), (100, 100));
        assert_eq!(fit(2.0, 100, 100), (100, 50));
        let (w, h) = fit(16.0 / 9.0, 640, 640);
        assert!(w <= 640 && h <= 640 && (w as f32 / h as f32 - 16.0 / 9.0).abs() < 0.02);
    }

    #[test]
    fn ramp_ends_and_monotone_red() {
        assert_eq!(ramp(-1.0), ramp(0.0));
        assert_eq!(ramp(2.0), ramp(1.0));
        assert_ne!(ramp(0.0), ramp(1.0));
    }

    #[test]
    fn depth_maps_near_warm_and_masks_uncovered() {
        let d = [1.0, 2.0, f32::INFINITY, 1.5];
        let px = depth_rgba(&d, |i| i != 3);
        assert_eq!(&px[8..11], &[0, 0, 0]);
        assert_eq!(&px[12..15], &[0, 0, 0]);
        assert_eq!(&px[0..3], &ramp(1.0));
        assert_eq!(&px[4..7], &ramp(0.0));
    }

    #[test]
    fn resample_composites_on_background() {
        let img = Rgba8 { width: 1, height: 1, data: vec![255, 0, 0, 0] };
        assert_eq!(resample(&img, 2, 1, [0.0, 1.0, 0.0]), vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
    }
}
