//! Early warnings from a NeRF's training progress that name the flag that
//! fixes them. [`BoundCheck`]: most of each training image unexplained
//! after the first few hundred steps, the mark of a scene cube that misses
//! what the cameras see (a real capture whose cube holds only the object:
//! rays leave it, or miss it, before they reach the background).

/// The steps whose batch PSNR [`BoundCheck`] averages.
pub const WINDOW: std::ops::Range<u32> = 200..400;
/// Below this mean training PSNR (dB) over [`WINDOW`] most of the image is
/// unexplained. (A healthy NeRF is well above it by then: the bundled scene
/// at about 20 dB, fox at about 18; fox in a cube of 1 stays near 8.)
pub const MIN_PSNR: f64 = 12.0;

/// Watches a NeRF's training PSNR for a scene cube that misses the scene.
#[derive(Clone, Debug)]
pub struct BoundCheck {
    aabb_scale: f32,
    sum: f64,
    n: u32,
    done: bool,
}

impl BoundCheck {
    /// A check for a scene of `aabb_scale`.
    pub fn new(aabb_scale: f32) -> Self {
        Self { aabb_scale, sum: 0.0, n: 0, done: false }
    }

    /// Takes a report of step `step` with batch PSNR `psnr`; once, at the
    /// first report past [`WINDOW`], returns the warning when the window's
    /// mean is below [`MIN_PSNR`].
    pub fn observe(&mut self, step: u32, psnr: f64) -> Option<String> {
        if self.done {
            return None;
        }
        if WINDOW.contains(&step) && psnr.is_finite() {
            self.sum += psnr;
            self.n += 1;
        }
        if step < WINDOW.end || self.n == 0 {
            return None;
        }
        self.done = true;
        let mean = self.sum / self.n as f64;
        let bigger = (self.aabb_scale * 4.0).min(128.0);
        (mean < MIN_PSNR).then(|| {
            format!(
                "training PSNR {mean:.1} dB over steps {}..{}: most of each image is unexplained. If the scene reaches \
                 beyond its cube (aabb_scale {}), the background is cut off: train with --aabb-scale {bigger}",
                WINDOW.start, WINDOW.end, self.aabb_scale
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_warns_once_past_the_window_and_only_when_the_psnr_stays_low() {
        let mut low = BoundCheck::new(1.0);
        assert_eq!(low.observe(100, 5.0), None);
        for s in WINDOW {
            assert_eq!(low.observe(s, 8.0), None);
        }
        let w = low.observe(WINDOW.end, 8.0).expect("a warning");
        assert!(w.contains("8.0 dB") && w.contains("--aabb-scale 4"), "{w}");
        assert_eq!(low.observe(WINDOW.end + 1, 8.0), None, "once");
        let mut fine = BoundCheck::new(4.0);
        for s in 0..=WINDOW.end {
            assert_eq!(fine.observe(s, 20.0), None);
        }
        // Reports that skip the window (a run reporting every 500 steps) say nothing.
        let mut sparse = BoundCheck::new(1.0);
        assert_eq!(sparse.observe(500, 5.0), None);
    }
}
