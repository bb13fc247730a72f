//! Reading and writing images: PNG and JPEG (sRGB, converted to linear) and
//! OpenEXR (linear float). Writes go to a temporary file that is renamed into
//! place, so a failed write leaves nothing half-written.

use std::path::{Path, PathBuf};

use crate::error::{NgpError, Result};

/// A linear-colour RGB image, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` linear RGB values.
    pub data: Vec<f32>,
}

/// The sRGB transfer function's inverse: an encoded value in [0, 1] to
/// linear light.
#[inline]
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// A display byte: clamped to [0, 1], scaled, rounded half up.
pub fn to_u8(v: f32) -> u8 {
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

/// Depth as RGBA8: the [`ramp`] (near = warm) over the range of the
/// finite, covered pixels; black elsewhere.
pub fn depth_rgba(depth: &[f32], covered: impl Fn(usize) -> bool) -> Vec<u8> {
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

/// The sRGB transfer function: linear light, clamped to [0, 1], to an
/// encoded value in [0, 1].
#[inline]
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 { c * 12.92 } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 }
}

/// Image file kinds ngp reads and writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageKind {
    /// PNG (sRGB; written with 8 bits per channel).
    Png,
    /// JPEG (sRGB; read only).
    Jpeg,
    /// OpenEXR (linear float).
    Exr,
}

impl ImageKind {
    /// The kind named by `path`'s extension (`png`, `jpg`/`jpeg`, `exr`, in any
    /// case); `None` for another extension or none.
    pub fn of(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "png" => Self::Png,
            "jpg" | "jpeg" => Self::Jpeg,
            "exr" => Self::Exr,
            _ => return None,
        })
    }
}

impl LinearImage {
    /// Loads PNG, JPEG (sRGB -> linear) or EXR (linear). Alpha is dropped.
    pub fn load(path: &Path) -> Result<Self> {
        let kind = ImageKind::of(path)
            .ok_or_else(|| NgpError::UnknownExtension { path: path.into(), expected: ".png, .jpg, .jpeg or .exr" })?;
        if !path.exists() {
            return Err(NgpError::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")));
        }
        let bad = |reason: String| NgpError::Image { path: path.into(), reason };
        let img = match kind {
            ImageKind::Exr => {
                let image = exr::prelude::read_first_rgba_layer_from_file(
                    path,
                    |res, _| (res.width(), res.height(), vec![0f32; res.width() * res.height() * 3]),
                    |(w, _, px): &mut (usize, usize, Vec<f32>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                        let i = (pos.y() * *w + pos.x()) * 3;
                        px[i] = r;
                        px[i + 1] = g;
                        px[i + 2] = b;
                    },
                )
                .map_err(|e| bad(e.to_string()))?;
                let (w, h, data) = image.layer_data.channel_data.pixels;
                Self { width: w as u32, height: h as u32, data }
            }
            ImageKind::Png | ImageKind::Jpeg => {
                let dynimg = image::ImageReader::open(path)
                    .map_err(|e| NgpError::io(path, e))?
                    .with_guessed_format()
                    .map_err(|e| NgpError::io(path, e))?
                    .decode()
                    .map_err(|e| bad(e.to_string()))?;
                let rgb = dynimg.to_rgb32f();
                let (w, h) = rgb.dimensions();
                let data = rgb.into_raw().into_iter().map(srgb_to_linear).collect();
                Self { width: w, height: h, data }
            }
        };
        if img.width == 0 || img.height == 0 {
            return Err(bad(format!("the image is empty ({}x{})", img.width, img.height)));
        }
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(bad("the image holds NaN or infinite values".into()));
        }
        Ok(img)
    }

    /// Bilinear lookup at continuous position (u, v) in [0, 1]^2 (pixel
    /// centres at (i + 0.5) / width), clamped at the borders.
    #[inline]
    pub fn bilinear(&self, u: f32, v: f32) -> [f32; 3] {
        let (w, h) = (self.width as usize, self.height as usize);
        let x = (u * w as f32 - 0.5).clamp(0.0, (w - 1) as f32);
        let y = (v * h as f32 - 0.5).clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (x as usize, y as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let px = |xx: usize, yy: usize| &self.data[(yy * w + xx) * 3..(yy * w + xx) * 3 + 3];
        let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
        let mut o = [0f32; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bot = c[k] + (d[k] - c[k]) * fx;
            o[k] = top + (bot - top) * fy;
        }
        o
    }

    /// Writes PNG (8-bit sRGB) or EXR (32-bit float, linear) by extension.
    pub fn save(&self, path: &Path) -> Result<()> {
        let kind = ImageKind::of(path)
            .filter(|k| *k != ImageKind::Jpeg)
            .ok_or_else(|| NgpError::UnknownExtension { path: path.into(), expected: ".png or .exr" })?;
        let tmp = temp_path(path);
        let res = match kind {
            ImageKind::Png => {
                let bytes: Vec<u8> =
                    self.data.iter().map(|&c| (linear_to_srgb(c) * 255.0 + 0.5).clamp(0.0, 255.0) as u8).collect();
                image::RgbImage::from_raw(self.width, self.height, bytes)
                    .expect("buffer size matches")
                    .save_with_format(&tmp, image::ImageFormat::Png)
                    .map_err(|e| NgpError::Image { path: path.into(), reason: e.to_string() })
            }
            _ => {
                let w = self.width as usize;
                exr::prelude::write_rgb_file(&tmp, w, self.height as usize, |x, y| {
                    let i = (y * w + x) * 3;
                    (self.data[i], self.data[i + 1], self.data[i + 2])
                })
                .map_err(|e| NgpError::Image { path: path.into(), reason: e.to_string() })
            }
        };
        finish_write(res, &tmp, path)
    }
}

/// PSNR (peak 1) between two images of equal size, on values clamped to [0, 1].
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| {
            let d = x.clamp(0.0, 1.0) as f64 - y.clamp(0.0, 1.0) as f64;
            d * d
        })
        .sum::<f64>()
        / a.len().max(1) as f64;
    mse_to_psnr(mse)
}

/// PSNR (peak 1) of a mean squared error, capped at 200 dB for a perfect
/// match. A NaN error stays NaN: it is never shown as a score.
pub fn mse_to_psnr(mse: f64) -> f64 {
    if mse.is_nan() { f64::NAN } else { -10.0 * mse.max(1e-20).log10() }
}

/// `dir/.name.tmp`: where an atomic write goes before its rename.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// Renames `tmp` onto `path` if the write succeeded, else removes `tmp`.
pub(crate) fn finish_write(res: Result<()>, tmp: &Path, path: &Path) -> Result<()> {
    match res {
        Ok(()) => std::fs::rename(tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(tmp);
            NgpError::io(path, e)
        }),
        Err(e) => {
            let _ = std::fs::remove_file(tmp);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_error_is_no_score() {
        assert!(mse_to_psnr(f64::NAN).is_nan());
        assert!(psnr(&[0.5, f32::NAN], &[0.5, 0.5]).is_nan());
        assert!(crate::metrics::ssim(&[f32::NAN; 3 * 16 * 16], &[0.5; 3 * 16 * 16], 16, 16, 3).is_nan());
        assert_eq!(mse_to_psnr(0.0), 200.0);
        assert!((mse_to_psnr(0.01) - 20.0).abs() < 1e-12);
    }

    #[test]
    fn srgb_round_trip() {
        for i in 0..=255 {
            let c = i as f32 / 255.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
    }

    #[test]
    fn png_and_exr_round_trip_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let img = LinearImage { width: 3, height: 2, data: (0..18).map(|i| i as f32 / 17.0).collect() };
        let exr = dir.path().join("a.exr");
        img.save(&exr).unwrap();
        assert_eq!(LinearImage::load(&exr).unwrap(), img);
        let png = dir.path().join("a.png");
        img.save(&png).unwrap();
        let back = LinearImage::load(&png).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        assert!(back.data.iter().zip(&img.data).all(|(a, b)| (a - b).abs() < 0.01));
        // Nothing temporary is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);

        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not a png").unwrap();
        let e = LinearImage::load(&junk).unwrap_err().to_string();
        assert!(e.contains("junk.png") && e.contains("cannot decode"), "{e}");
        let e = LinearImage::load(&dir.path().join("x.tiff")).unwrap_err().to_string();
        assert!(e.contains("unsupported file type"), "{e}");
        let e = LinearImage::load(&dir.path().join("missing.png")).unwrap_err().to_string();
        assert!(e.contains("missing.png") && e.contains("no such file"), "{e}");
    }

    #[test]
    fn bilinear_hits_pixel_centres() {
        let img = LinearImage { width: 2, height: 1, data: vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0] };
        assert_eq!(img.bilinear(0.25, 0.5)[0], 0.0);
        assert_eq!(img.bilinear(0.75, 0.5)[0], 1.0);
        assert!((img.bilinear(0.5, 0.5)[0] - 0.5).abs() < 1e-6);
    }
}
