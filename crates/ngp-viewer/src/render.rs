//! Turns a model + a view into display pixels by calling the core's
//! renderers (CPU path). Only colour mapping of the outputs lives here.
//! A NeRF view is rendered progressively ([`Chain`]): passes at strides
//! 4, 2, 1 (ngp::core::progressive), each a complete image of the one model
//! version the chain started with, done in tiles of rays so the render
//! thread can give the machine back between them.
//!
//! The GPU path ([`crate::gpu`], the render thread in [`crate::session`])
//! renders a NeRF into a display image on eframe's device instead and
//! draws it with an `egui_wgpu` paint callback; [`nerf_camera`] is the
//! camera both paths render.

use ngp::core::nerf::render::{RenderOut, RenderQuality};
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use ngp::core::image_io::{depth_rgba, linear_to_srgb, ramp, to_u8};
use ngp::core::image_trainer::ImageModel;
use ngp::core::nerf::camera::{Ray, ray};
use ngp::core::nerf::model::NerfModel;
use ngp::core::nerf::sampler::Sampler;
use ngp::core::nerf::scene::{Frame, Intrinsics, Rgba8};
use ngp::core::progressive::{Pass, gather, new_pixels, passes};
use ngp::core::sdf::SdfModel;
use ngp::core::snapshot::Snapshot;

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

    /// Occupancy-grid updates the model has had (NeRF; None for others):
    /// what a chain's cost hangs on early in training.
    pub fn grid_updates(&self) -> Option<u32> {
        match self {
            Self::Nerf(m) => Some(m.grid.updates),
            _ => None,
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
            Self::Nerf(_) => &[Mode::Colour, Mode::Depth, Mode::Opacity, Mode::Occupancy, Mode::Error],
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

    /// Marching-cubes mesh of the model (SDF zero level set, NeRF density
    /// 2.5 within its crop box), in the scene's coordinates (as `ngp export`).
    pub fn export_mesh(&self, path: &Path, res: usize) -> Result<usize> {
        use ngp::core::nerf::export::{DEFAULT_THRESHOLD, extract_mesh, mesh_to_source};
        let mesh = match self {
            Self::Sdf(m) => m.extract_mesh(res, true)?,
            Self::Nerf(m) => {
                let mut mesh = extract_mesh(m, res, DEFAULT_THRESHOLD)?;
                mesh_to_source(&mut mesh, &m.frame);
                mesh
            }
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
    /// NeRF: the occupancy grid's occupied cells (or, with the proposal
    /// sampler, the proposal network's density).
    Occupancy,
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Colour => "colour",
            Mode::Depth => "depth",
            Mode::Normals => "normals",
            Mode::Opacity => "opacity",
            Mode::Error => "error vs training image",
            Mode::Occupancy => "occupancy grid / proposal density",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "colour" | "color" => Mode::Colour,
            "depth" => Mode::Depth,
            "normals" => Mode::Normals,
            "opacity" => Mode::Opacity,
            "error" => Mode::Error,
            "occupancy" | "proposal" => Mode::Occupancy,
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

/// Rays per tile at least / at most (a tile is one turn of the render thread).
pub const MIN_TILE: usize = 256;
pub const MAX_TILE: usize = 1 << 14;

/// What a NeRF chain accumulates per target pixel.
enum NerfBuffers {
    /// Colour, depth, opacity.
    Field { rgb: Vec<f32>, depth: Vec<f32>, opacity: Vec<f32> },
    /// Distance to the first occupied cell (infinite: none) and the face axis.
    Grid { depth: Vec<f32>, face: Vec<u8> },
    /// The proposal density's opacity and depth.
    Proposal { opacity: Vec<f32>, depth: Vec<f32> },
    /// The model has neither an occupancy grid nor a proposal network in use.
    NoSampler,
}

/// The NeRF camera of `spec` at (at most) `width x height`: exactly the
/// training camera after a snap (its aspect kept), else the orbit camera.
pub fn nerf_camera(spec: &ViewSpec, views: &TrainingViews, width: u32, height: u32) -> (Frame, Intrinsics) {
    match spec.training_view.and_then(|i| views.frames.get(i)) {
        Some(f) => {
            let k0 = f.intrinsics;
            let (w, h) = fit(k0.width as f32 / k0.height as f32, width, height);
            (f.clone(), k0.resized(w, h))
        }
        None => spec.camera.nerf_view(width, height),
    }
}

/// A progressive render of one view of one model version.
pub struct Chain {
    pub model: Arc<ViewModel>,
    pub spec: ViewSpec,
    /// The full size this chain refines to.
    pub width: u32,
    pub height: u32,
    pub passes: Vec<Pass>,
    /// The pass in progress (== passes.len(): finished).
    pub pass: usize,
    /// The current pass's pixels still to render.
    todo: Vec<(u32, u32)>,
    nerf: Option<(Frame, Intrinsics, NerfBuffers)>,
    /// Samples evaluated so far.
    pub samples: u64,
}

impl Chain {
    /// A chain for `spec` at (at most) `width x height`, coarsest pass at
    /// least `coarsest` pixels on its longest side (NeRF; other models
    /// render each pass whole).
    pub fn new(
        model: Arc<ViewModel>,
        spec: ViewSpec,
        width: u32,
        height: u32,
        coarsest: u32,
        views: &TrainingViews,
    ) -> Self {
        let (mut width, mut height) = (width.max(1), height.max(1));
        let mut nerf = None;
        match &*model {
            ViewModel::Nerf(m) => {
                let (frame, k) = nerf_camera(&spec, views, width, height);
                (width, height) = (k.width, k.height);
                let n = (width * height) as usize;
                let bufs = match (spec.mode, m.config.sampler) {
                    (Mode::Occupancy, Sampler::Occupancy) => {
                        NerfBuffers::Grid { depth: vec![f32::INFINITY; n], face: vec![3; n] }
                    }
                    (Mode::Occupancy, Sampler::Proposal(_)) => {
                        NerfBuffers::Proposal { opacity: vec![0.0; n], depth: vec![0.0; n] }
                    }
                    (Mode::Occupancy, _) => NerfBuffers::NoSampler,
                    _ => NerfBuffers::Field { rgb: vec![0.0; n * 3], depth: vec![0.0; n], opacity: vec![0.0; n] },
                };
                nerf = Some((frame, k, bufs));
            }
            ViewModel::Image(m) => (width, height) = fit(m.width as f32 / m.height as f32, width, height),
            ViewModel::Sdf(_) => {}
        }
        let passes = passes(width, height, coarsest);
        let todo = new_pixels(width, height, passes[0].stride, true);
        Self { model, spec, width, height, passes, pass: 0, todo, nerf, samples: 0 }
    }

    pub fn finished(&self) -> bool {
        self.pass >= self.passes.len()
    }

    /// Rays left in the current pass.
    pub fn pending(&self) -> usize {
        self.todo.len()
    }

    /// Rays left in the whole chain (NeRF; passes rendered whole count 1).
    pub fn remaining(&self) -> usize {
        if self.nerf.is_none() {
            return self.passes.len().saturating_sub(self.pass);
        }
        let count = |p: &Pass| (p.width * p.height) as usize;
        let later: usize =
            (self.pass + 1..self.passes.len()).map(|i| count(&self.passes[i]) - count(&self.passes[i - 1])).sum();
        self.todo.len() + later
    }

    /// Rays of the first pass (NeRF; 1 for a pass rendered whole).
    pub fn passes_first_len(&self) -> usize {
        if self.nerf.is_some() { (self.passes[0].width * self.passes[0].height) as usize } else { 1 }
    }

    /// Renders up to `max_rays` more pixels of the current pass (a whole
    /// pass for image and SDF models); returns the pass's image when the
    /// pass completes.
    pub fn work(&mut self, max_rays: usize, views: &TrainingViews) -> Option<(Rendered, Pass)> {
        if self.finished() {
            return None;
        }
        let p = self.passes[self.pass];
        let step = self.model.step();
        let image = match (&*self.model, &mut self.nerf) {
            (ViewModel::Nerf(m), Some((frame, k, bufs))) => {
                let n = self.todo.len().min(max_rays.max(1));
                let px: Vec<(u32, u32)> = self.todo.drain(..n).collect();
                let rays: Vec<Ray> = px.iter().map(|&(x, y)| ray(frame, k, x as f32 + 0.5, y as f32 + 0.5)).collect();
                let w = self.width as usize;
                let at = |(x, y): (u32, u32)| y as usize * w + x as usize;
                match bufs {
                    NerfBuffers::Field { rgb, depth, opacity } => {
                        let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
                        // Rays stop at transmittance 0.01 (instant-ngp's interactive
                        // default) and step at least a pixel's footprint.
                        let cone = 1.0 / k.fx.max(k.fy).max(1e-3);
                        let bg = m.eval_background();
                        self.samples += m.render(
                            &rays,
                            bg,
                            0.01,
                            RenderQuality::Interactive { cone_angle: cone },
                            RenderOut::of(&mut c, &mut d, &mut o),
                        );
                        for (j, &q) in px.iter().enumerate() {
                            let i = at(q);
                            rgb[i * 3..i * 3 + 3].copy_from_slice(&c[j * 3..j * 3 + 3]);
                            depth[i] = d[j];
                            opacity[i] = o[j];
                        }
                    }
                    NerfBuffers::Grid { depth, face } => {
                        for (&q, hit) in px.iter().zip(m.trace_occupancy(&rays)) {
                            if let Some((t, a)) = hit {
                                depth[at(q)] = t;
                                face[at(q)] = a;
                            }
                        }
                    }
                    NerfBuffers::Proposal { opacity, depth } => {
                        for (&q, (o, d)) in px.iter().zip(m.proposal_density(&rays).unwrap_or_default()) {
                            opacity[at(q)] = o;
                            depth[at(q)] = d;
                        }
                    }
                    NerfBuffers::NoSampler => {}
                }
                if !self.todo.is_empty() {
                    return None;
                }
                nerf_image(m, &self.spec, frame, self.width, self.height, p.stride, bufs, views, step)
            }
            (ViewModel::Image(m), _) => {
                let img = m.render(p.width, p.height);
                Rendered { width: p.width, height: p.height, rgba: linear_rgba(&img.data), step, note: None }
            }
            (ViewModel::Sdf(m), _) => {
                let v = ngp::core::sdf::render::render(m, &self.spec.camera.sdf_camera(), p.width, p.height);
                let rgba = match self.spec.mode {
                    Mode::Normals => linear_rgba(&v.normals.data),
                    Mode::Depth => depth_rgba(&v.depth, |_| true),
                    _ => linear_rgba(&v.shaded.data),
                };
                Rendered { width: p.width, height: p.height, rgba, step, note: None }
            }
            (ViewModel::Nerf(_), None) => unreachable!("a NeRF chain has its camera"),
        };
        self.pass += 1;
        if let Some(next) = self.passes.get(self.pass) {
            self.todo = if self.nerf.is_some() {
                new_pixels(self.width, self.height, next.stride, false)
            } else {
                vec![(0, 0)]
            };
        }
        Some((image, p))
    }
}

/// The display pixels of a NeRF chain's pass `stride`.
#[allow(clippy::too_many_arguments)]
fn nerf_image(
    m: &NerfModel,
    spec: &ViewSpec,
    frame: &Frame,
    width: u32,
    height: u32,
    stride: u32,
    bufs: &NerfBuffers,
    views: &TrainingViews,
    step: u32,
) -> Rendered {
    let (w, h) = (width.div_ceil(stride), height.div_ceil(stride));
    let g = |b: &[f32], c: usize| gather(b, width, height, stride, c);
    let bg = m.eval_background();
    let (rgba, note) = match bufs {
        NerfBuffers::Field { rgb, depth, opacity } => {
            let (rgb, depth, opacity) = (g(rgb, 3), g(depth, 1), g(opacity, 1));
            match spec.mode {
                Mode::Depth => (depth_rgba(&depth, |i| opacity[i] > 0.5), None),
                Mode::Opacity => (opacity.iter().flat_map(|&o| [to_u8(o), to_u8(o), to_u8(o), 255]).collect(), None),
                Mode::Error => {
                    let exact = spec.training_view.filter(|&i| views.frames.get(i).is_some_and(|f| f.c2w == frame.c2w));
                    match exact.and_then(|i| views.images.get(i).map(|gt| (i, gt))) {
                        Some((i, gt)) => {
                            let gt = resample(gt, width, height, stride, bg);
                            let psnr = ngp::core::metrics::psnr(&rgb, &gt);
                            let rgba = rgb
                                .chunks_exact(3)
                                .zip(gt.chunks_exact(3))
                                .flat_map(|(a, b)| {
                                    let e = (0..3).map(|k| (a[k] - b[k]).abs()).sum::<f32>() / 3.0;
                                    let [r, g, b] = ramp(e * 4.0);
                                    [r, g, b, 255]
                                })
                                .collect();
                            (rgba, Some(format!("PSNR {psnr:.2} dB against training view {i}")))
                        }
                        None => (srgb_rgba(&rgb), Some("error view: snap to a training camera first".into())),
                    }
                }
                _ => (srgb_rgba(&rgb), None),
            }
        }
        NerfBuffers::Grid { depth, face } => {
            let (depth, face) = (g(depth, 1), gather(face, width, height, stride, 1));
            let occ = m.grid.occupancy() * 100.0;
            (occupancy_rgba(&depth, &face), Some(format!("occupancy grid: {occ:.1}% of cells occupied")))
        }
        NerfBuffers::Proposal { opacity, depth } => {
            let (opacity, depth) = (g(opacity, 1), g(depth, 1));
            let px = depth_rgba(&depth, |i| opacity[i] > 0.01);
            let rgba = px
                .chunks_exact(4)
                .zip(&opacity)
                .flat_map(|(c, &o)| [0, 1, 2].map(|k| to_u8(c[k] as f32 / 255.0 * o)).into_iter().chain([255]))
                .collect();
            (rgba, Some("proposal network density (opacity x depth)".into()))
        }
        NerfBuffers::NoSampler => (
            [20u8, 20, 20, 255].repeat((w * h) as usize),
            Some("no occupancy grid or proposal network: this model samples uniformly".into()),
        ),
    };
    Rendered { width: w, height: h, rgba, step, note }
}

/// Occupied cells as lit faces: the depth ramp, shaded by which face the ray entered.
fn occupancy_rgba(depth: &[f32], face: &[u8]) -> Vec<u8> {
    let px = depth_rgba(depth, |i| face[i] < 3);
    px.chunks_exact(4)
        .zip(face)
        .flat_map(|(c, &a)| {
            let shade = [1.0, 0.78, 0.56].get(a as usize).copied().unwrap_or(0.0);
            [0, 1, 2].map(|k| to_u8(c[k] as f32 / 255.0 * shade)).into_iter().chain([255])
        })
        .collect()
}

/// Renders `spec` at (at most) `width x height` on the CPU, in one go.
pub fn render(model: Arc<ViewModel>, spec: &ViewSpec, width: u32, height: u32, views: &TrainingViews) -> Rendered {
    let mut c = Chain::new(model, *spec, width, height, u32::MAX, views);
    loop {
        if let Some((img, _)) = c.work(usize::MAX, views) {
            return img;
        }
    }
}

/// A training image, nearest-sampled at the pixels of pass `stride` of a
/// `w x h` target, composited on `bg`, as sRGB in [0,1].
fn resample(img: &Rgba8, w: u32, h: u32, stride: u32, bg: [f32; 3]) -> Vec<f32> {
    let mut out = Vec::new();
    for y in (0..h).step_by(stride as usize) {
        let sy = ((y as f32 + 0.5) * img.height as f32 / h as f32) as u32;
        for x in (0..w).step_by(stride as usize) {
            let sx = ((x as f32 + 0.5) * img.width as f32 / w as f32) as u32;
            let p = img.pixel(sx.min(img.width - 1), sy.min(img.height - 1));
            out.extend((0..3).map(|k| p[k] * p[3] + bg[k] * (1.0 - p[3])));
        }
    }
    out
}

/// Writes RGBA8 pixels as a PNG (via a temporary file, then renamed).
pub fn save_png(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<()> {
    let tmp = ngp::core::image_io::temp_path(path);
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
        assert_eq!(resample(&img, 2, 1, 1, [0.0, 1.0, 0.0]), vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
    }
}
