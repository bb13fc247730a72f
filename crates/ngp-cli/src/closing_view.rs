//! The view `ngp train` renders when it finishes, bounded in time: a
//! young model of a real capture marches hundreds of samples a ray, and
//! its full-size view took longer than the training itself (over 10
//! minutes for a 1080 x 1920 fox view after 300 steps on 2 cores). A
//! probe at a quarter of the size (1/16 of the rays) estimates the full
//! view's time; when that exceeds the training time (or
//! [`MIN_VIEW_SECONDS`]), the view is rendered at the largest integer
//! downscale that fits (at most [`MAX_DOWNSCALE`]), scored against the
//! ground truth averaged over the same pixel blocks, and the output says so.

use std::time::Instant;

use anyhow::Result;
use ngp::Trainer;
use ngp_core::metrics::psnr;
use ngp_core::nerf::model::RenderedView;
use ngp_core::nerf::scene::Scene;

/// A closing view never waits for less than this, however short the training.
pub const MIN_VIEW_SECONDS: f64 = 10.0;

/// The coarsest downscale (the probe's).
pub const MAX_DOWNSCALE: u32 = 4;

/// The closing view of frame 0 of `scene`.
pub struct ClosingView {
    /// The render (at `1 / scale` of the frame's size).
    pub view: RenderedView,
    /// Its PSNR against the ground truth (block-averaged when downscaled).
    pub psnr: f64,
    /// The downscale (1: full size).
    pub scale: u32,
    /// The full view's estimated render time when downscaled.
    pub full_estimate_s: Option<f64>,
    /// Seconds spent rendering (the probe included).
    pub render_s: f64,
}

impl ClosingView {
    /// Renders frame 0 of `scene` on `bg` within about `max(train_s,
    /// MIN_VIEW_SECONDS)` seconds.
    pub fn render(t: &mut Trainer, scene: &Scene, bg: [f32; 3], train_s: f64) -> Result<Self> {
        let f = &scene.frames[0];
        let k = f.intrinsics;
        let t0 = Instant::now();
        let (pw, ph) = (k.width.div_ceil(MAX_DOWNSCALE), k.height.div_ceil(MAX_DOWNSCALE));
        let probe = t.nerf_render(f, &k.resized(pw, ph), bg)?;
        let full = t0.elapsed().as_secs_f64() * (k.width as f64 * k.height as f64) / (pw as f64 * ph as f64);
        let scale = downscale(full, train_s.max(MIN_VIEW_SECONDS));
        let view = match scale {
            1 => t.nerf_render(f, &k, bg)?,
            MAX_DOWNSCALE => probe,
            s => t.nerf_render(f, &k.resized(k.width.div_ceil(s), k.height.div_ceil(s)), bg)?,
        };
        let gt = crate::nerf::ground_truth(scene, 0, bg);
        let gt = block_mean(&gt, k.width, k.height, view.width, view.height, scale);
        let psnr = psnr(&view.rgb, &gt);
        let render_s = t0.elapsed().as_secs_f64();
        Ok(Self { view, psnr, scale, full_estimate_s: (scale > 1).then_some(full), render_s })
    }

    /// How the view's size reads in the output: `800x800`, or
    /// `270x480, 1/4 of 1080x1920: the full view would take about 640 s`.
    pub fn size_note(&self, full: (u32, u32)) -> String {
        let (w, h) = (self.view.width, self.view.height);
        match self.full_estimate_s {
            None => format!("{w}x{h}"),
            Some(e) => format!(
                "{w}x{h}, 1/{} of {}x{}: the full view would take about {e:.0} s, longer than the training",
                self.scale, full.0, full.1
            ),
        }
    }
}

/// The downscale whose render (`full_s` / scale^2) fits in `budget_s`,
/// 1 when the full view does, at most [`MAX_DOWNSCALE`].
pub fn downscale(full_s: f64, budget_s: f64) -> u32 {
    (1..MAX_DOWNSCALE).find(|&s| full_s / (s * s) as f64 <= budget_s).unwrap_or(MAX_DOWNSCALE)
}

/// `rgb` (`w x h x 3`) averaged over `scale x scale` blocks into `ow x oh`
/// (blocks at the right and bottom edges clipped to the image).
pub fn block_mean(rgb: &[f32], w: u32, h: u32, ow: u32, oh: u32, scale: u32) -> Vec<f32> {
    if scale == 1 {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_view_shrinks_only_past_the_budget() {
        assert_eq!(downscale(5.0, 10.0), 1);
        assert_eq!(downscale(10.0, 10.0), 1);
        assert_eq!(downscale(30.0, 10.0), 2);
        assert_eq!(downscale(80.0, 10.0), 3);
        assert_eq!(downscale(600.0, 10.0), MAX_DOWNSCALE);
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
