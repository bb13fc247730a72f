//! Volume rendering of one ray's samples: alpha compositing forward
//! (colour, opacity, expected depth) and backward (dL/dc_i, dL/dsigma_i).
//!
//! `alpha_i = 1 - exp(-sigma_i dt_i)`, `T_i = prod_{j<i} (1 - alpha_j)`,
//! `w_i = T_i alpha_i`, `C = sum_i w_i c_i + T_n bg`.
//! `dC/dc_i = w_i`,
//! `dC/dsigma_i = dt_i (T_{i+1} c_i - (C - sum_{k<=i} w_k c_k))`.

/// The result of compositing one ray.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Composited {
    /// Composited colour `C`, background included (linear RGB).
    pub rgb: [f32; 3],
    /// 1 - final transmittance.
    pub opacity: f32,
    /// Expected depth sum w_i t_i (along the unit direction).
    pub depth: f32,
    /// Samples used before the transmittance fell below the threshold.
    pub used: usize,
}

/// Number of leading samples used before transmittance drops below `min_t`.
pub fn used_samples(sigma: &[f32], dt: &[f32], min_t: f32) -> usize {
    let mut t = 1.0f32;
    for i in 0..sigma.len() {
        t *= (-sigma[i] * dt[i]).exp();
        if t < min_t {
            return i + 1;
        }
    }
    sigma.len()
}

/// Forward over samples `i` (rgb `3 i..`, sigma, dt, t); stops early when
/// transmittance falls below `min_t`.
pub fn composite(rgb: &[f32], sigma: &[f32], dt: &[f32], ts: &[f32], bg: [f32; 3], min_t: f32) -> Composited {
    let mut c = [0f32; 3];
    let (mut trans, mut depth) = (1.0f32, 0.0f32);
    let mut used = 0;
    for i in 0..sigma.len() {
        let a = 1.0 - (-sigma[i] * dt[i]).exp();
        let w = trans * a;
        for k in 0..3 {
            c[k] += w * rgb[i * 3 + k];
        }
        depth += w * ts[i];
        trans *= 1.0 - a;
        used = i + 1;
        if trans < min_t {
            break;
        }
    }
    for k in 0..3 {
        c[k] += trans * bg[k];
    }
    Composited { rgb: c, opacity: 1.0 - trans, depth, used }
}

/// Backward of [`composite`] (over its `used` samples) for dL/dC = `d_c`:
/// writes dL/drgb (`3 i..`) and dL/dsigma per sample.
pub fn composite_backward(
    rgb: &[f32],
    sigma: &[f32],
    dt: &[f32],
    out: &Composited,
    d_c: [f32; 3],
    d_rgb: &mut [f32],
    d_sigma: &mut [f32],
) {
    let mut trans = 1.0f32;
    let mut acc = [0f32; 3];
    for i in 0..out.used {
        let a = 1.0 - (-sigma[i] * dt[i]).exp();
        let w = trans * a;
        let t_next = trans * (1.0 - a);
        let mut ds = 0.0;
        for k in 0..3 {
            acc[k] += w * rgb[i * 3 + k];
            d_rgb[i * 3 + k] = w * d_c[k];
            ds += d_c[k] * (t_next * rgb[i * 3 + k] - (out.rgb[k] - acc[k]));
        }
        d_sigma[i] = dt[i] * ds;
        trans = t_next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    #[test]
    fn compositing_backward_matches_finite_differences() {
        let mut rng = Pcg32::new(8, 8);
        for &min_t in &[0.0f32, 0.2] {
            let n = 24;
            let rgb: Vec<f32> = (0..n * 3).map(|_| rng.next_f32()).collect();
            let sigma: Vec<f32> = (0..n).map(|_| rng.uniform(0.0, 30.0)).collect();
            let dt: Vec<f32> = (0..n).map(|_| rng.uniform(0.005, 0.02)).collect();
            let ts: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
            let bg = [0.3, 0.6, 0.9];
            let dl = [0.7f32, -1.1, 0.4];
            let loss = |rgb: &[f32], sigma: &[f32]| -> f64 {
                let c = composite(rgb, sigma, &dt, &ts, bg, min_t);
                (0..3).map(|k| (c.rgb[k] * dl[k]) as f64).sum()
            };
            let out = composite(&rgb, &sigma, &dt, &ts, bg, min_t);
            let (mut d_rgb, mut d_sigma) = (vec![0f32; n * 3], vec![0f32; n]);
            composite_backward(&rgb, &sigma, &dt, &out, dl, &mut d_rgb, &mut d_sigma);
            let h = 1e-3f32;
            for i in 0..out.used {
                let mut s = sigma.clone();
                s[i] += h;
                let up = loss(&rgb, &s);
                s[i] -= 2.0 * h;
                let fd = (up - loss(&rgb, &s)) / (2.0 * h as f64);
                assert!((fd - d_sigma[i] as f64).abs() < 1e-3 * (1.0 + fd.abs()), "sigma {i}: {fd} vs {}", d_sigma[i]);
                for k in 0..3 {
                    let mut c = rgb.clone();
                    c[i * 3 + k] += h;
                    let up = loss(&c, &sigma);
                    c[i * 3 + k] -= 2.0 * h;
                    let fd = (up - loss(&c, &sigma)) / (2.0 * h as f64);
                    assert!((fd - d_rgb[i * 3 + k] as f64).abs() < 1e-3, "rgb {i}.{k}: {fd} vs {}", d_rgb[i * 3 + k]);
                }
            }
            if min_t > 0.0 {
                assert!(out.used < n, "early stop expected");
            }
        }
    }

    #[test]
    fn opaque_sample_hides_the_background() {
        let c = composite(&[1.0, 0.0, 0.0], &[1e4], &[0.01], &[2.0], [0.0, 1.0, 0.0], 1e-4);
        assert!((c.rgb[0] - 1.0).abs() < 1e-5 && c.rgb[1] < 1e-5);
        assert!((c.depth - 2.0).abs() < 1e-4 && c.opacity > 0.9999);
        let e = composite(&[], &[], &[], &[], [0.2, 0.4, 0.6], 1e-4);
        assert_eq!(e.rgb, [0.2, 0.4, 0.6]);
        assert_eq!(used_samples(&[0.0, 1e4, 1.0], &[0.01; 3], 1e-4), 2);
    }
}
