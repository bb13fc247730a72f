//! Image quality metrics: PSNR and SSIM (Gaussian window 11, sigma 1.5,
//! K1 0.01, K2 0.03, over the valid region, mean over channels), on
//! values in [0, 1].

pub use crate::image_io::psnr;

/// SSIM of two `w x h` images with `c` interleaved channels.
pub fn ssim(a: &[f32], b: &[f32], w: usize, h: usize, c: usize) -> f64 {
    assert_eq!(a.len(), w * h * c);
    assert_eq!(b.len(), w * h * c);
    const R: usize = 5;
    if w <= 2 * R || h <= 2 * R {
        return f64::NAN;
    }
    let g: Vec<f64> = {
        let v: Vec<f64> = (0..=2 * R).map(|i| (-((i as f64 - R as f64).powi(2)) / (2.0 * 1.5 * 1.5)).exp()).collect();
        let s: f64 = v.iter().sum();
        v.into_iter().map(|x| x / s).collect()
    };
    let (c1, c2) = (0.01f64 * 0.01, 0.03f64 * 0.03);
    let (ow, oh) = (w - 2 * R, h - 2 * R);
    let mut total = 0.0;
    for ch in 0..c {
        // Separable filtering of x, y, x^2, y^2, xy: rows, then columns.
        let get = |img: &[f32], x: usize, y: usize| img[(y * w + x) * c + ch].clamp(0.0, 1.0) as f64;
        let mut rows = vec![[0f64; 5]; ow * h];
        for y in 0..h {
            for x in 0..ow {
                let mut acc = [0f64; 5];
                for k in 0..=2 * R {
                    let (p, q) = (get(a, x + k, y), get(b, x + k, y));
                    let wk = g[k];
                    acc[0] += wk * p;
                    acc[1] += wk * q;
                    acc[2] += wk * p * p;
                    acc[3] += wk * q * q;
                    acc[4] += wk * p * q;
                }
                rows[y * ow + x] = acc;
            }
        }
        let mut sum = 0.0;
        for y in 0..oh {
            for x in 0..ow {
                let mut m = [0f64; 5];
                for k in 0..=2 * R {
                    let r = &rows[(y + k) * ow + x];
                    for j in 0..5 {
                        m[j] += g[k] * r[j];
                    }
                }
                let (mx, my) = (m[0], m[1]);
                let (vx, vy, cxy) = (m[2] - mx * mx, m[3] - my * my, m[4] - mx * my);
                sum += ((2.0 * mx * my + c1) * (2.0 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
        }
        total += sum / (ow * oh) as f64;
    }
    total / c as f64
}

/// RMSE of `pred` against `gt` over the pixels where `gt` has a surface
/// (finite and positive); NaN when there are none.
pub fn depth_rmse(pred: &[f32], gt: &[f32]) -> f64 {
    let (mut se, mut n) = (0f64, 0usize);
    for (&p, &g) in pred.iter().zip(gt) {
        if g.is_finite() && g > 0.0 {
            se += ((p - g) as f64).powi(2);
            n += 1;
        }
    }
    if n == 0 { f64::NAN } else { (se / n as f64).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_rmse_counts_only_pixels_with_a_surface() {
        let gt = [1.0, 2.0, 0.0, f32::INFINITY];
        let pred = [1.5, 2.5, 9.0, 9.0];
        assert!((depth_rmse(&pred, &gt) - 0.5).abs() < 1e-12);
        assert!(depth_rmse(&pred, &[0.0; 4]).is_nan());
    }

    #[test]
    fn ssim_is_one_for_equal_images_and_drops_with_noise() {
        let (w, h) = (32, 24);
        let a: Vec<f32> = (0..w * h * 3).map(|i| ((i * 7919) % 101) as f32 / 100.0).collect();
        assert!((ssim(&a, &a, w, h, 3) - 1.0).abs() < 1e-9);
        let b: Vec<f32> = a.iter().enumerate().map(|(i, v)| v + if i % 2 == 0 { 0.1 } else { -0.1 }).collect();
        let s = ssim(&a, &b, w, h, 3);
        assert!(s < 0.95 && s > 0.0, "{s}");
        // A constant offset lowers luminance similarity only a little.
        let c: Vec<f32> = a.iter().map(|v| v * 0.5 + 0.25).collect();
        assert!(ssim(&a, &c, w, h, 3) < 1.0);
    }
}
