//! The view `ngp train` renders when it finishes, bounded in time: a
//! young model of a real capture marches hundreds of samples a ray, and
//! its full-size view took longer than the training itself (over 10
//! minutes for a 1080 x 1920 fox view after 300 steps on 2 cores). A
//! probe at 1/[`MAX_DOWNSCALE`] of the size (1/64 of the rays) estimates
//! the full view's time; when that exceeds the budget ([`CLOSING_SHARE`]
//! of the training time for `ngp train`, never under [`MIN_VIEW_SECONDS`];
//! for `ngp eval`, the training time shared by the views), the view is rendered at the smallest
//! integer downscale that fits, scored against the ground truth averaged
//! over the same pixel blocks, and the output says so.

use std::time::Instant;

use anyhow::Result;
use ngp::Trainer;
use ngp::core::metrics::psnr;
use ngp::core::nerf::model::RenderedView;
use ngp::core::nerf::scene::{Intrinsics, Scene};

/// A closing view never waits for less than this, however short the training.
pub const MIN_VIEW_SECONDS: f64 = 10.0;

/// The coarsest downscale (the probe's).
pub const MAX_DOWNSCALE: u32 = 8;

/// The share of the training time `ngp train`'s closing view may take (the
/// CPU-speed issue's target: under 10%).
pub const CLOSING_SHARE: f64 = 0.1;

/// The fewest pixels a probe has: a smaller one's time is mostly fixed
/// costs (on a GPU, the dispatches), which scaled up by the area would
/// overestimate the view. A view this small or smaller is not probed.
pub const MIN_PROBE_PIXELS: u32 = 64 * 64;

/// How large a bounded view is rendered, picked by a probe.
#[derive(Clone, Copy, Debug)]
pub struct ViewBound {
    /// The downscale (1: full size).
    pub scale: u32,
    /// The full view's estimated render time when downscaled.
    pub full_estimate_s: Option<f64>,
    /// The time the view was allowed (the probe's included).
    pub budget_s: f64,
}

impl ViewBound {
    /// Renders the probe of `k` (at [`probe_scale`]) with `render`,
    /// estimates the full view's time from it and picks the downscale whose
    /// render fits what is left of `budget_s`.
    /// Returns the probe's render too when it is the view (the downscale is
    /// the probe's; a view too small to probe is rendered whole).
    pub fn probe(
        k: &Intrinsics,
        budget_s: f64,
        render: &mut impl FnMut(&Intrinsics) -> Result<RenderedView>,
    ) -> Result<(Self, Option<RenderedView>)> {
        let ps = probe_scale(k);
        let t0 = Instant::now();
        let probe = render(&scaled(k, ps))?;
        let bound = if ps == 1 { Self::full() } else { Self::of_probe(k, ps, t0.elapsed().as_secs_f64(), budget_s) };
        Ok((bound, (bound.scale == ps).then_some(probe)))
    }

    /// The bound of a view of `k` whose probe at 1/`ps` of its size took
    /// `probe_s`, within `budget_s` (the probe's time counted in it).
    pub fn of_probe(k: &Intrinsics, ps: u32, probe_s: f64, budget_s: f64) -> Self {
        let p = scaled(k, ps);
        let full = probe_s * (k.width as f64 * k.height as f64) / (p.width as f64 * p.height as f64);
        let scale = downscale(full, budget_s - probe_s);
        Self { scale, full_estimate_s: (scale > 1).then_some(full), budget_s }
    }

    /// Full size, no probe (`ngp eval --full-size`, or nothing to bound by).
    pub fn full() -> Self {
        Self { scale: 1, full_estimate_s: None, budget_s: f64::INFINITY }
    }

    /// `gt` (`k`'s size, RGB) averaged over this bound's pixel blocks: the
    /// ground truth of a view rendered at [`scaled`]`(k, scale)`.
    pub fn ground_truth(&self, gt: &[f32], k: &Intrinsics) -> Vec<f32> {
        let s = scaled(k, self.scale);
        block_mean(gt, k.width, k.height, s.width, s.height, self.scale)
    }

    /// How the view's size reads in the output: `800x800`, or
    /// `135x240, 1/8 of 1080x1920: the full view would take about 640 s, over its 17 s`.
    pub fn size_note(&self, k: &Intrinsics) -> String {
        let s = scaled(k, self.scale);
        match self.full_estimate_s {
            None => format!("{}x{}", s.width, s.height),
            Some(e) => format!(
                "{}x{}, 1/{} of {}x{}: the full view would take about {e:.0} s, over its {}",
                s.width,
                s.height,
                self.scale,
                k.width,
                k.height,
                seconds(self.budget_s)
            ),
        }
    }
}

/// `ngp eval`'s budget for a whole evaluation: the snapshot's training
/// time (at least [`MIN_VIEW_SECONDS`]), shared by the views. The views are
/// downscaled to their share of it; when even those do not fit (a view at
/// 1/[`MAX_DOWNSCALE`] still over its share), the evaluation stops before
/// the view that would pass it.
pub struct EvalBudget {
    /// Seconds the whole evaluation may take (the probe's included).
    pub total_s: f64,
    t0: Instant,
}

impl EvalBudget {
    /// A budget of `train_s` (at least [`MIN_VIEW_SECONDS`]), starting now.
    pub fn start(train_s: f64) -> Self {
        Self { total_s: train_s.max(MIN_VIEW_SECONDS), t0: Instant::now() }
    }

    /// Each of `views` views' share of the budget.
    pub fn per_view(&self, views: usize) -> f64 {
        self.total_s / views.max(1) as f64
    }

    /// Whether one more view taking about `view_s` seconds fits what is left.
    pub fn fits(&self, view_s: f64) -> bool {
        self.t0.elapsed().as_secs_f64() + view_s <= self.total_s
    }
}

/// Seconds as the notes write them: `17 s`, `0.4 s` under ten.
fn seconds(s: f64) -> String {
    if s < 10.0 { format!("{s:.1} s") } else { format!("{s:.0} s") }
}

/// The probe's downscale for a view of `k`: the coarsest, up to
/// [`MAX_DOWNSCALE`], that leaves the probe [`MIN_PROBE_PIXELS`]; 1 (no
/// probe, the view itself) for a small view.
pub fn probe_scale(k: &Intrinsics) -> u32 {
    let pixels = |s: u32| k.width.div_ceil(s) as u64 * k.height.div_ceil(s) as u64;
    (2..=MAX_DOWNSCALE).rev().find(|&s| pixels(s) >= MIN_PROBE_PIXELS as u64).unwrap_or(1)
}

pub use ngp::evaluate::{block_mean, ground_truth, scaled};

/// The closing view of frame 0 of `scene`.
pub struct ClosingView {
    /// The render (at `1 / bound.scale` of the frame's size).
    pub view: RenderedView,
    /// Its PSNR against the ground truth (block-averaged when downscaled).
    pub psnr: f64,
    /// The size it was rendered at.
    pub bound: ViewBound,
    /// Seconds spent rendering (the probe included).
    pub render_s: f64,
}

impl ClosingView {
    /// Renders frame 0 of `scene` on `bg` within about `max(CLOSING_SHARE *
    /// train_s, MIN_VIEW_SECONDS)` seconds.
    pub fn render(t: &mut Trainer, scene: &Scene, bg: [f32; 3], train_s: f64) -> Result<Self> {
        let f = &scene.frames[0];
        let k = f.intrinsics;
        let t0 = Instant::now();
        let mut render = |k: &Intrinsics| Ok(t.nerf_render(f, k, bg)?);
        let budget_s = (CLOSING_SHARE * train_s).max(MIN_VIEW_SECONDS);
        let (bound, probe) = ViewBound::probe(&k, budget_s, &mut render)?;
        let view = match probe {
            Some(v) => v,
            None => render(&scaled(&k, bound.scale))?,
        };
        let gt = bound.ground_truth(&crate::closing_view::ground_truth(scene, 0, bg), &k);
        let psnr = psnr(&view.rgb, &gt);
        Ok(Self { view, psnr, bound, render_s: t0.elapsed().as_secs_f64() })
    }
}

/// The downscale whose render (`full_s` / scale^2) fits in `budget_s`,
/// 1 when the full view does, at most [`MAX_DOWNSCALE`].
pub fn downscale(full_s: f64, budget_s: f64) -> u32 {
    (1..MAX_DOWNSCALE).find(|&s| full_s / (s * s) as f64 <= budget_s).unwrap_or(MAX_DOWNSCALE)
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
        assert_eq!(downscale(600.0, -1.0), MAX_DOWNSCALE);
    }

    #[test]
    fn a_probe_picks_the_size_and_the_note_says_why() {
        let k = Intrinsics::pinhole(1920, 1080, 1000.0);
        // 240 x 135 probe in 0.25 s: 16 s the full view; a budget of 60 s fits it.
        assert_eq!(probe_scale(&k), MAX_DOWNSCALE);
        let b = ViewBound::of_probe(&k, MAX_DOWNSCALE, 0.25, 60.0);
        assert_eq!((b.scale, b.full_estimate_s), (1, None));
        assert_eq!(b.size_note(&k), "1920x1080");
        // 10 s less the 0.5 s probe: 32 s at full size, 8 s at 1/2.
        let b = ViewBound::of_probe(&k, MAX_DOWNSCALE, 0.5, 10.0);
        assert_eq!(b.scale, 2);
        assert!(b.size_note(&k).starts_with("960x540, 1/2 of 1920x1080: the full view would take about 32 s"));
        let gt: Vec<f32> = (0..1920 * 1080 * 3).map(|i| (i % 7) as f32).collect();
        assert_eq!(b.ground_truth(&gt, &k).len(), 960 * 540 * 3);
        assert_eq!(ViewBound::full().ground_truth(&gt, &k), gt);
        // Small views: probes of at least 64 x 64 pixels, none for a view of 4096 pixels or fewer.
        assert_eq!(probe_scale(&Intrinsics::pinhole(800, 800, 1000.0)), 8);
        assert_eq!(probe_scale(&Intrinsics::pinhole(256, 256, 300.0)), 4);
        assert_eq!(probe_scale(&Intrinsics::pinhole(100, 100, 100.0)), 1);
        assert_eq!(probe_scale(&Intrinsics::pinhole(32, 32, 40.0)), 1);
    }

    #[test]
    fn an_evaluation_shares_the_training_time_among_its_views() {
        let b = EvalBudget::start(60.0);
        assert_eq!(b.per_view(4), 15.0);
        assert_eq!(b.per_view(0), 60.0);
        assert!(b.fits(50.0) && !b.fits(61.0));
        // However short the training, the evaluation may take the floor.
        let b = EvalBudget::start(2.0);
        assert_eq!(b.total_s, MIN_VIEW_SECONDS);
        assert!(b.fits(9.0) && !b.fits(10.5));
    }
}
