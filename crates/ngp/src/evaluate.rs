//! Evaluations during training ([`crate::Trainer::set_evaluations`]):
//! every primitive measured by one definition on either backend, each an
//! [`crate::Event::Evaluated`]. An image: the PSNR of the whole image
//! (linear, against the target). An SDF: the IoU at [`EVAL_IOU_POINTS`]
//! points of the mesh's bounds (`sdf::eval::IouProbe`, the final report's
//! count). A NeRF: the mean PSNR and SSIM of held-out views
//! ([`NerfEvalViews`]) rendered at evaluation quality, on the background
//! its test views are scored on (white for images with alpha).

use std::time::Instant;

use ngp_core::image_io::psnr;
use ngp_core::image_trainer::ImageTrainer;
use ngp_core::metrics::ssim;
use ngp_core::nerf::model::RenderedView;
use ngp_core::nerf::occupancy::MIN_TRANSMITTANCE;
use ngp_core::nerf::scene::{Intrinsics, Scene};
use ngp_core::nerf::schedule::target_on_background;
use ngp_core::nerf::trainer::NerfTrainer;
use ngp_core::sdf::SdfTrainer;
use ngp_core::sdf::eval::iou;
use ngp_wgsl::image::GpuImageTrainer;
use ngp_wgsl::nerf_train::GpuNerfTrainer;
use ngp_wgsl::sdf::GpuSdfTrainer;

use crate::trainer::Result;

/// Points of an SDF evaluation's IoU (`sdf::eval::iou`; `ngp train`'s final one too).
pub const EVAL_IOU_POINTS: usize = 1 << 18;

/// The seed of an SDF evaluation's IoU points.
pub const EVAL_IOU_SEED: u64 = 1;

/// One evaluation of a model during training.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Evaluation {
    /// The step evaluated.
    pub step: u32,
    /// Image: the whole image's PSNR (linear); NeRF: the views' mean PSNR (dB).
    pub psnr: Option<f64>,
    /// NeRF: the views' mean SSIM.
    pub ssim: Option<f64>,
    /// SDF: the IoU at [`EVAL_IOU_POINTS`] points.
    pub iou: Option<f64>,
    /// NeRF: the views scored (0 for images and SDFs).
    pub views: usize,
    /// The views' downscale (1: full size; 0 for images and SDFs).
    pub downscale: u32,
    /// Seconds the evaluation took (not training time).
    pub seconds: f64,
}

/// The held-out views a NeRF is evaluated on: the first `views` frames of
/// `scene`, rendered at `1 / downscale` of their size and scored against
/// their images averaged over the same pixel blocks.
#[derive(Clone, Debug)]
pub struct NerfEvalViews {
    /// The views (a test split, or any scene of the same capture).
    pub scene: Scene,
    /// How many of its frames, from the first.
    pub views: usize,
    /// The downscale of each render (1: full size).
    pub downscale: u32,
}

impl NerfEvalViews {
    /// The first `views` frames of `scene` (only their images copied), at `1 / downscale`.
    pub fn first(scene: &Scene, views: usize, downscale: u32) -> Self {
        let n = views.min(scene.frames.len());
        let scene = Scene {
            frames: scene.frames[..n].to_vec(),
            images: scene.images[..n].to_vec(),
            depth_paths: scene.depth_paths.iter().take(n).cloned().collect(),
            mask_paths: scene.mask_paths.iter().take(n).cloned().collect(),
            masks: scene.masks.iter().take(n).cloned().collect(),
            root: scene.root.clone(),
            ..*scene
        };
        Self { scene, views: n, downscale: downscale.max(1) }
    }
}

/// What [`crate::Trainer::set_evaluations`] asked for.
#[derive(Debug)]
pub(crate) struct Evaluations {
    /// Evaluated at the first report at or past each multiple of it.
    pub every: u32,
    /// The next multiple due.
    pub next: u32,
    /// A NeRF's views (required for NeRFs).
    pub nerf: Option<NerfEvalViews>,
}

impl Evaluations {
    /// Evaluations every `every` steps (> 0).
    pub fn new(every: u32, nerf: Option<NerfEvalViews>) -> Self {
        Self { every, next: every, nerf }
    }

    /// Whether the reported step `step` is evaluated: the first report at
    /// or past the next multiple of `every` (reports on the GPU come every
    /// 10 steps at least). Marks it done.
    pub fn due(&mut self, step: u32) -> bool {
        let due = step >= self.next;
        if due {
            self.next = (step / self.every + 1) * self.every;
        }
        due
    }
}

/// The trainer being evaluated, on its backend.
pub(crate) enum Evaluee<'a> {
    ImageCpu(&'a ImageTrainer),
    ImageGpu(&'a GpuImageTrainer),
    SdfCpu(&'a SdfTrainer),
    SdfGpu(&'a GpuSdfTrainer),
    NerfCpu(&'a NerfTrainer),
    NerfGpu(&'a mut GpuNerfTrainer),
}

impl std::fmt::Display for Evaluation {
    /// `evaluation at step 500: PSNR 24.31 dB, SSIM 0.8712 (2 views at 1/2), 3.1 s`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "evaluation at step {}:", self.step)?;
        if let Some(p) = self.psnr {
            write!(f, " PSNR {p:.2} dB")?;
        }
        if let Some(s) = self.ssim {
            write!(f, ", SSIM {s:.4}")?;
        }
        if let Some(i) = self.iou {
            write!(f, " IoU {i:.4} on {EVAL_IOU_POINTS} points")?;
        }
        if self.views > 0 {
            let size = if self.downscale > 1 { format!(" at 1/{}", self.downscale) } else { String::new() };
            write!(f, " ({} view{}{size})", self.views, if self.views == 1 { "" } else { "s" })?;
        }
        write!(f, ", {:.1} s", self.seconds)
    }
}

/// Evaluates `e` at `step` (`views`: a NeRF's).
pub(crate) fn evaluate(e: Evaluee, step: u32, views: Option<&NerfEvalViews>) -> Result<Evaluation> {
    let t0 = Instant::now();
    let mut ev = Evaluation { step, ..Default::default() };
    match e {
        Evaluee::ImageCpu(t) => ev.psnr = Some(t.full_psnr()),
        Evaluee::ImageGpu(t) => ev.psnr = Some(t.full_psnr()?),
        Evaluee::SdfCpu(t) => ev.iou = Some(iou(&t.eval_model(), &t.truth, EVAL_IOU_POINTS, EVAL_IOU_SEED)),
        Evaluee::SdfGpu(t) => ev.iou = Some(iou(&t.eval_model()?, &t.truth, EVAL_IOU_POINTS, EVAL_IOU_SEED)),
        Evaluee::NerfCpu(t) => {
            let model = t.eval_model();
            score_nerf(&mut ev, views, model.frame.has_alpha, &mut |f, k, bg| {
                Ok(model.render_view_with(f, k, bg, MIN_TRANSMITTANCE))
            })?
        }
        Evaluee::NerfGpu(t) => {
            let alpha = t.gpu.model.frame.has_alpha;
            score_nerf(&mut ev, views, alpha, &mut |f, k, bg| Ok(t.render_view(f, k, bg, MIN_TRANSMITTANCE)?))?
        }
    }
    ev.seconds = t0.elapsed().as_secs_f64();
    Ok(ev)
}

/// A NeRF renderer of a frame at given intrinsics on a background.
type RenderFn<'a> = dyn FnMut(&ngp_core::nerf::scene::Frame, &Intrinsics, [f32; 3]) -> Result<RenderedView> + 'a;

/// Scores the views with `render`: their mean PSNR and SSIM into `ev`.
fn score_nerf(ev: &mut Evaluation, views: Option<&NerfEvalViews>, alpha: bool, render: &mut RenderFn) -> Result<()> {
    let Some(v) = views else {
        return Err(crate::Error::Unsupported("a NeRF's evaluations need its held-out views".into()));
    };
    let bg = if alpha { [1.0; 3] } else { [0.0; 3] };
    let n = v.views.min(v.scene.frames.len());
    let scale = v.downscale.max(1);
    let (mut p, mut s) = (0f64, 0f64);
    for i in 0..n {
        let (k, sk) = (v.scene.frames[i].intrinsics, scaled(&v.scene.frames[i].intrinsics, scale));
        let view = render(&v.scene.frames[i], &sk, bg)?;
        let gt = block_mean(&ground_truth(&v.scene, i, bg), k.width, k.height, sk.width, sk.height, scale);
        p += psnr(&view.rgb, &gt);
        s += ssim(&view.rgb, &gt, view.width as usize, view.height as usize, 3);
    }
    let m = n.max(1) as f64;
    (ev.psnr, ev.ssim, ev.views, ev.downscale) = (Some(p / m), Some(s / m), n, scale);
    Ok(())
}

/// `k` at `1 / scale` of its size (rounded up).
pub fn scaled(k: &Intrinsics, scale: u32) -> Intrinsics {
    if scale <= 1 { *k } else { k.resized(k.width.div_ceil(scale), k.height.div_ceil(scale)) }
}

/// `rgb` (`w x h x 3`) averaged over `scale x scale` blocks into `ow x oh`
/// (blocks at the right and bottom edges clipped to the image): the ground
/// truth of a view rendered at [`scaled`] size.
pub fn block_mean(rgb: &[f32], w: u32, h: u32, ow: u32, oh: u32, scale: u32) -> Vec<f32> {
    if scale <= 1 {
        return rgb.to_vec();
    }
    let mut out = vec![0f32; (ow * oh * 3) as usize];
    for oy in 0..oh {
        for ox in 0..ow {
            let (mut sum, mut n) = ([0f32; 3], 0f32);
            for y in oy * scale..((oy + 1) * scale).min(h) {
                for x in ox * scale..((ox + 1) * scale).min(w) {
                    let i = ((y * w + x) * 3) as usize;
                    for c in 0..3 {
                        sum[c] += rgb[i + c];
                    }
                    n += 1.0;
                }
            }
            let o = ((oy * ow + ox) * 3) as usize;
            for c in 0..3 {
                out[o + c] = sum[c] / n.max(1.0);
            }
        }
    }
    out
}

/// Ground truth of frame `i` as sRGB in [0,1], composited on `bg`.
pub fn ground_truth(scene: &Scene, i: usize, bg: [f32; 3]) -> Vec<f32> {
    scene.images[i]
        .data
        .chunks_exact(4)
        .flat_map(|p| target_on_background([p[0], p[1], p[2], p[3]].map(|c| c as f32 / 255.0), bg))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluations_come_at_the_first_report_past_each_multiple() {
        let mut e = Evaluations::new(25, None);
        let due: Vec<u32> = (1..=12).map(|r| r * 10).filter(|&s| e.due(s)).collect();
        assert_eq!(due, [30, 50, 80, 100]);
        let mut e = Evaluations::new(10, None);
        assert_eq!((1..=30).filter(|&s| e.due(s)).collect::<Vec<_>>(), [10, 20, 30]);
    }

    #[test]
    fn blocks_average_their_pixels_edges_clipped() {
        // 3 x 2 pixels, grey levels 0..6, into 2 x 1 blocks of 2 x 2.
        let rgb: Vec<f32> = (0..6).flat_map(|v| [v as f32; 3]).collect();
        let out = block_mean(&rgb, 3, 2, 2, 1, 2);
        assert_eq!(out, vec![2.0, 2.0, 2.0, 3.5, 3.5, 3.5]);
        assert_eq!(block_mean(&rgb, 3, 2, 3, 2, 1), rgb);
    }
}
