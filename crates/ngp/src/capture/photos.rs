//! Photos in: the folder's photos listed, each decoded (an unreadable one
//! is an error naming it), downscaled to `--max-size` if larger, written to
//! the scene's images folder and measured.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use image::imageops::FilterType;
use ngp_core::nerf::scene::is_photo;

use super::quality::{self, Quality};
use super::{CaptureError, Event, Stage};

/// Fewer photos than this cannot make a reconstruction worth training.
pub const MIN_PHOTOS: usize = 3;
/// JPEG quality of the photos and frames ngp writes.
pub const JPEG_QUALITY: u8 = 95;

/// One image of the capture as written to the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Photo {
    /// File name in the images folder.
    pub name: String,
    /// Sharpness and exposure.
    pub quality: Quality,
    /// Frames of a video: the frame's index in the video.
    pub source_frame: Option<u64>,
    /// Width and height as written.
    pub size: (u32, u32),
}

/// The photos directly in `dir`, in name order: at least [`MIN_PHOTOS`].
pub fn list(dir: &Path) -> Result<Vec<PathBuf>, CaptureError> {
    let input = |reason: String| CaptureError::Input { path: dir.to_path_buf(), reason };
    let rd = std::fs::read_dir(dir).map_err(|e| input(format!("cannot read the folder: {e}")))?;
    let mut paths: Vec<PathBuf> =
        rd.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file() && is_photo(p)).collect();
    paths.sort();
    match paths.len() {
        0 => Err(input("no photos (.jpg, .jpeg, .png) in the folder".into())),
        n if n < MIN_PHOTOS => Err(input(format!("{n} photo(s): a reconstruction needs at least {MIN_PHOTOS}"))),
        _ => Ok(paths),
    }
}

/// `(w, h)` scaled so that its longer side is at most `max`.
pub fn fit_size(w: u32, h: u32, max: Option<u32>) -> (u32, u32) {
    match max {
        Some(m) if w.max(h) > m => {
            let s = m as f64 / w.max(h) as f64;
            (((w as f64 * s).round() as u32).max(1), ((h as f64 * s).round() as u32).max(1))
        }
        _ => (w, h),
    }
}

/// Decodes `path` as 8-bit RGB.
pub fn decode(path: &Path) -> Result<image::RgbImage, CaptureError> {
    let img = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| CaptureError::Unreadable { path: path.to_path_buf(), reason: e.to_string() })?
        .decode()
        .map_err(|e| CaptureError::Unreadable { path: path.to_path_buf(), reason: e.to_string() })?;
    Ok(img.to_rgb8())
}

/// Writes `img` to `path` (JPEG at [`JPEG_QUALITY`] for .jpg/.jpeg, else by extension).
pub fn save(img: &image::RgbImage, path: &Path) -> Result<(), CaptureError> {
    let io = |e: String| CaptureError::Io { path: path.to_path_buf(), reason: e };
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if ext == "jpg" || ext == "jpeg" {
        let f = std::fs::File::create(path).map_err(|e| io(e.to_string()))?;
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(f), JPEG_QUALITY);
        enc.encode_image(img).map_err(|e| io(e.to_string()))
    } else {
        img.save(path).map_err(|e| io(e.to_string()))
    }
}

/// Copies `paths` into `images` (downscaled to `max_size` where larger,
/// else byte for byte), measuring each.
pub fn import(
    paths: &[PathBuf],
    images: &Path,
    max_size: Option<u32>,
    stop: Option<&AtomicBool>,
    on: &mut dyn FnMut(Event),
) -> Result<Vec<Photo>, CaptureError> {
    let mut out = Vec::with_capacity(paths.len());
    for (i, p) in paths.iter().enumerate() {
        if stop.is_some_and(|s| s.load(Ordering::SeqCst)) {
            return Err(CaptureError::Interrupted);
        }
        on(Event::Progress { stage: Stage::Photos, done: i as u64, total: paths.len() as u64 });
        let rgb = decode(p)?;
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let dst = images.join(&name);
        let (w, h) = fit_size(rgb.width(), rgb.height(), max_size);
        let rgb = if (w, h) == rgb.dimensions() {
            std::fs::copy(p, &dst).map_err(|e| CaptureError::Io { path: dst.clone(), reason: e.to_string() })?;
            rgb
        } else {
            let small = image::imageops::resize(&rgb, w, h, FilterType::Lanczos3);
            save(&small, &dst)?;
            small
        };
        out.push(Photo { name, quality: quality::of_image(&rgb), source_frame: None, size: (w, h) });
    }
    on(Event::Progress { stage: Stage::Photos, done: paths.len() as u64, total: paths.len() as u64 });
    Ok(out)
}

/// Measures the photos already in `images`, in name order.
pub fn measure_folder(images: &Path) -> Result<Vec<Photo>, CaptureError> {
    let paths = list(images)?;
    paths
        .iter()
        .map(|p| {
            let rgb = decode(p)?;
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            Ok(Photo { name, quality: quality::of_image(&rgb), source_frame: None, size: rgb.dimensions() })
        })
        .collect()
}

/// Writes `images_F/` for each power of two F in 2..=`downscale`: each
/// image at its size over F (rounded), as COLMAP and nerfstudio do.
pub fn write_downscales(
    root: &Path,
    photos: &[Photo],
    downscale: u32,
    on: &mut dyn FnMut(Event),
) -> Result<(), CaptureError> {
    let factors: Vec<u32> = [2, 4, 8].into_iter().filter(|&f| f <= downscale).collect();
    let total = (factors.len() * photos.len()) as u64;
    let mut done = 0;
    for f in factors {
        let dir = root.join(format!("images_{f}"));
        std::fs::create_dir_all(&dir).map_err(|e| CaptureError::Io { path: dir.clone(), reason: e.to_string() })?;
        for p in photos {
            on(Event::Progress { stage: Stage::Downscale, done, total });
            let rgb = decode(&root.join("images").join(&p.name))?;
            let (w, h) = (rgb.width(), rgb.height());
            let size = |x: u32| ((x as f64 / f as f64).round() as u32).max(1);
            save(&image::imageops::resize(&rgb, size(w), size(h), FilterType::Triangle), &dir.join(&p.name))?;
            done += 1;
        }
    }
    on(Event::Progress { stage: Stage::Downscale, done, total });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_fit_the_longer_side() {
        assert_eq!(fit_size(1080, 1920, Some(540)), (304, 540));
        assert_eq!(fit_size(1920, 1080, Some(960)), (960, 540));
        assert_eq!(fit_size(300, 200, Some(540)), (300, 200));
        assert_eq!(fit_size(300, 200, None), (300, 200));
    }

    #[test]
    fn folders_without_enough_photos_are_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let e = list(d.path()).unwrap_err().to_string();
        assert!(e.contains("no photos") && e.contains(&d.path().display().to_string()), "{e}");
        std::fs::write(d.path().join("a.jpg"), b"x").unwrap();
        std::fs::write(d.path().join("notes.txt"), b"x").unwrap();
        let e = list(d.path()).unwrap_err().to_string();
        assert!(e.contains("1 photo(s)"), "{e}");
        let e = decode(&d.path().join("a.jpg")).unwrap_err().to_string();
        assert!(e.contains("a.jpg"), "{e}");
    }
}
