//! What a photo alone says about its use for reconstruction: sharpness
//! (the variance of the Laplacian, as OpenCV users measure blur) and
//! exposure (mean brightness and clipped pixels).

use serde::Serialize;

/// Luma below this (0..1) counts as clipped black.
pub const DARK: f32 = 2.0 / 255.0;
/// Luma above this (0..1) counts as clipped white.
pub const BRIGHT: f32 = 253.0 / 255.0;

/// A photo's sharpness and exposure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Quality {
    /// Variance of the 4-neighbour Laplacian of the luma in 0..255 units
    /// (OpenCV's `Laplacian(gray).var()`): higher is sharper; it scales with
    /// the image's content and size, so compare photos of one capture.
    pub blur_score: f32,
    /// Mean luma, 0 (black) to 1 (white).
    pub brightness: f32,
    /// Fraction of pixels clipped to black ([`DARK`]) or white ([`BRIGHT`]).
    pub clipped: f32,
}

/// Rec. 601 luma of 8-bit sRGB, 0..1.
fn luma(p: [u8; 3]) -> f32 {
    (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0
}

/// The luma plane (0..1) of an 8-bit RGB image, row-major.
pub fn luma_plane(rgb: &image::RgbImage) -> Vec<f32> {
    rgb.pixels().map(|p| luma(p.0)).collect()
}

/// Sharpness and exposure of a luma plane of `width` x `height` (0..1).
pub fn measure(gray: &[f32], width: usize, height: usize) -> Quality {
    debug_assert_eq!(gray.len(), width * height);
    let n = gray.len().max(1) as f32;
    let brightness = gray.iter().sum::<f32>() / n;
    let clipped = gray.iter().filter(|&&g| !(DARK..=BRIGHT).contains(&g)).count() as f32 / n;
    Quality { blur_score: laplacian_variance(gray, width, height), brightness, clipped }
}

/// The variance of the 4-neighbour Laplacian over the interior pixels, in
/// 0..255 units (0 for an image under 3 pixels on a side).
pub fn laplacian_variance(gray: &[f32], width: usize, height: usize) -> f32 {
    if width < 3 || height < 3 {
        return 0.0;
    }
    let (mut sum, mut sq) = (0f64, 0f64);
    for y in 1..height - 1 {
        let row = &gray[y * width..(y + 1) * width];
        let (up, down) = (&gray[(y - 1) * width..y * width], &gray[(y + 1) * width..(y + 2) * width]);
        for x in 1..width - 1 {
            let l = 255.0 * (up[x] + down[x] + row[x - 1] + row[x + 1] - 4.0 * row[x]) as f64;
            sum += l;
            sq += l * l;
        }
    }
    let n = ((width - 2) * (height - 2)) as f64;
    let mean = sum / n;
    (sq / n - mean * mean).max(0.0) as f32
}

/// Sharpness and exposure of an RGB image.
pub fn of_image(rgb: &image::RgbImage) -> Quality {
    measure(&luma_plane(rgb), rgb.width() as usize, rgb.height() as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(w: usize, h: usize, cell: usize) -> Vec<f32> {
        (0..w * h).map(|i| if (i % w / cell + i / w / cell).is_multiple_of(2) { 0.2 } else { 0.8 }).collect()
    }

    fn box_blur(g: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
        let at =
            |x: isize, y: isize| g[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize];
        let mut out = vec![0.0; w * h];
        let ri = r as isize;
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut s = 0.0;
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        s += at(x + dx, y + dy);
                    }
                }
                out[y as usize * w + x as usize] = s / ((2 * r + 1) * (2 * r + 1)) as f32;
            }
        }
        out
    }

    #[test]
    fn blur_lowers_the_score_and_a_flat_image_scores_zero() {
        let (w, h) = (64, 48);
        let sharp = checker(w, h, 4);
        let blurred = box_blur(&sharp, w, h, 2);
        let (s, b) = (laplacian_variance(&sharp, w, h), laplacian_variance(&blurred, w, h));
        assert!(s > 10.0 * b, "sharp {s} vs blurred {b}");
        assert_eq!(laplacian_variance(&vec![0.5; w * h], w, h), 0.0);
        assert_eq!(laplacian_variance(&[0.1, 0.9], 2, 1), 0.0);
    }

    #[test]
    fn exposure_counts_clipped_pixels() {
        let g: Vec<f32> = (0..100)
            .map(|i| {
                if i < 30 {
                    0.0
                } else if i < 40 {
                    1.0
                } else {
                    0.5
                }
            })
            .collect();
        let q = measure(&g, 10, 10);
        assert!((q.clipped - 0.4).abs() < 1e-6, "{q:?}");
        assert!((q.brightness - (10.0 + 30.0) / 100.0).abs() < 1e-6, "{q:?}");
    }
}
