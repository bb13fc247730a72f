//! NeRF scenes: NeRF-synthetic (`transforms_{train,val,test}.json`,
//! `camera_angle_x`, RGBA PNG, paths without extension) and instant-ngp /
//! nerfstudio `transforms.json` (`fl_x fl_y cx cy w h`, `camera_angle_x/y`,
//! OpenCV distortion `k1 k2 p1 p2`, `aabb_scale`, `scale`, `offset`,
//! per-frame intrinsics overriding the global ones).
//!
//! Poses are camera-to-world, OpenGL convention (the camera looks down -Z,
//! +Y up). Positions are mapped into the unit cube as instant-ngp does:
//! `p' = p * scale + offset` (defaults 0.33 and (0.5, 0.5, 0.5)).
//! Images are decoded in parallel and held as 8-bit RGBA.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::Value;

use crate::error::{NgpError, Result};

/// How a lens maps normalised pinhole coordinates to the image: the
/// distortion model the coefficients `k1..k4`, `p1`, `p2` belong to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LensModel {
    /// OpenCV radial-tangential (COLMAP SIMPLE_RADIAL, RADIAL, OPENCV;
    /// nerfstudio OPENCV): radial `1 + k1 r^2 + k2 r^4 + k3 r^6 + k4 r^8`,
    /// tangential `p1`, `p2`. All zero: a pinhole.
    #[default]
    RadialTangential,
    /// OpenCV equidistant fisheye (COLMAP and nerfstudio OPENCV_FISHEYE):
    /// `theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`
    /// with `theta` the angle from the optical axis; `p1`, `p2` unused.
    Fisheye,
}

/// Pinhole intrinsics with OpenCV radial-tangential or fisheye distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels (0 until known, for NeRF-synthetic cameras; see
    /// [`fill_size`](Self::fill_size)).
    pub width: u32,
    /// Image height in pixels (0 until known, as `width`).
    pub height: u32,
    /// Horizontal focal length, pixels.
    pub fx: f32,
    /// Vertical focal length, pixels.
    pub fy: f32,
    /// Principal point x, pixels from the left edge (default: the centre).
    pub cx: f32,
    /// Principal point y, pixels from the top edge (default: the centre).
    pub cy: f32,
    /// OpenCV radial distortion coefficient of r^2 (0: none).
    pub k1: f32,
    /// OpenCV radial distortion coefficient of r^4 (0: none).
    pub k2: f32,
    /// OpenCV tangential distortion coefficient p1 (0: none).
    pub p1: f32,
    /// OpenCV tangential distortion coefficient p2 (0: none).
    pub p2: f32,
    /// Radial coefficient of r^6 (theta^6 for the fisheye; 0: none).
    pub k3: f32,
    /// Radial coefficient of r^8 (theta^8 for the fisheye; 0: none).
    pub k4: f32,
    /// Which distortion model the coefficients belong to.
    pub lens: LensModel,
}

impl Intrinsics {
    /// A centred pinhole with square pixels of focal length `f` (pixels), no distortion.
    pub fn pinhole(width: u32, height: u32, f: f32) -> Self {
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f32 / 2.0,
            cy: height as f32 / 2.0,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
            k4: 0.0,
            lens: LensModel::RadialTangential,
        }
    }

    /// Whether rays need undistorting: a non-zero coefficient, or a fisheye
    /// (whose equidistant projection differs from a pinhole's even with
    /// every coefficient zero).
    pub fn has_distortion(&self) -> bool {
        self.lens == LensModel::Fisheye
            || self.k1 != 0.0
            || self.k2 != 0.0
            || self.p1 != 0.0
            || self.p2 != 0.0
            || self.k3 != 0.0
            || self.k4 != 0.0
    }

    /// NeRF-synthetic intrinsics hold the focal length per unit width until
    /// the image size is known (from the image): fill it in.
    pub fn fill_size(&mut self, width: u32, height: u32) {
        let f = self.fx * width as f32;
        *self = Self { width, height, fx: f, fy: f, cx: width as f32 / 2.0, cy: height as f32 / 2.0, ..*self };
    }

    /// Scaled to another image size (for rendering at another resolution).
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let (sx, sy) = (width as f32 / self.width as f32, height as f32 / self.height as f32);
        Self { width, height, fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy, ..*self }
    }
}

/// One view: camera-to-world (3x4, rows; already in the unit-cube frame).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The frame's `file_path` as the transforms file gives it.
    pub name: String,
    /// Camera-to-world rotation and translation, rows of `[R | t]`; `t` is
    /// already scaled and offset into the unit-cube frame.
    pub c2w: [[f32; 4]; 3],
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
}

/// An 8-bit RGBA image.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgba8 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 4` bytes, row-major, top row first, RGBA (sRGB colour,
    /// straight alpha).
    pub data: Vec<u8>,
}

impl Rgba8 {
    /// Pixel `(x, y)` as RGBA in [0, 1] (still sRGB-encoded).
    #[inline]
    pub fn pixel(&self, x: u32, y: u32) -> [f32; 4] {
        let i = (y as usize * self.width as usize + x as usize) * 4;
        let d = &self.data[i..i + 4];
        [d[0] as f32 / 255.0, d[1] as f32 / 255.0, d[2] as f32 / 255.0, d[3] as f32 / 255.0]
    }
}

/// Which loader a scene came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SceneFormat {
    /// NeRF-synthetic (Blender): transforms_{train,val,test}.json.
    Synthetic,
    /// instant-ngp transforms.json.
    InstantNgp,
    /// nerfstudio's transforms.json (one of [`MARKER_KEYS`](super::nerfstudio::MARKER_KEYS)):
    /// fisheye and `k3 k4` cameras, masks, depth maps, a hold-out split.
    Nerfstudio,
    /// A COLMAP model (`sparse/0/` or `sparse/`, binary or text) and its
    /// `images/` folder; see [`colmap`](super::colmap).
    Colmap,
}

impl SceneFormat {
    /// How `ngp` names the layout when it prints what it read.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Synthetic => "NeRF-synthetic transforms_{train,test}.json",
            Self::InstantNgp => "instant-ngp transforms.json",
            Self::Nerfstudio => "nerfstudio transforms.json",
            Self::Colmap => "COLMAP model",
        }
    }

    /// Whether splits come from the hold-out rule ([`holds_out`]) rather
    /// than from split files (NeRF-synthetic) or not at all (instant-ngp:
    /// every split is every frame).
    pub fn has_hold_out(self) -> bool {
        matches!(self, Self::Nerfstudio | Self::Colmap)
    }

    /// Whether the scene's cube must hold its cameras (real captures:
    /// COLMAP and nerfstudio folders, whose backgrounds the cameras see
    /// around them; NeRF-synthetic and instant-ngp files keep the
    /// `aabb_scale` they give).
    pub fn bound_holds_cameras(self) -> bool {
        self.has_hold_out()
    }
}

/// How a real capture's `aabb_scale` was chosen: the larger of the two.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AabbBound {
    /// The layout's own: a COLMAP model's sparse points (the smallest power
    /// of two holding 95% of them), a nerfstudio file's (1 when absent).
    pub given: f32,
    /// The smallest power of two whose cube holds every camera centre.
    pub cameras: f32,
}

/// The smallest power of two (1..=128) whose cube, centred on (0.5, 0.5,
/// 0.5), holds every camera centre of `frames` (unit-cube frame).
pub fn camera_bound(frames: &[Frame]) -> f32 {
    let extent = frames
        .iter()
        .map(|f| (0..3).map(|i| (f.c2w[i][3] - 0.5).abs()).fold(0.0f32, f32::max))
        .filter(|e| e.is_finite())
        .fold(0.0f32, f32::max);
    aabb_scale_holding(2.0 * extent as f64)
}

/// The smallest `aabb_scale` (a power of two in 1..=128) whose cube has a side of at least `side`.
pub fn aabb_scale_holding(side: f64) -> f32 {
    2f32.powi(side.max(1.0).log2().ceil() as i32).min(128.0)
}

/// The hold-out rule of the layouts without split files (nerfstudio,
/// COLMAP), as nerfstudio and mip-NeRF 360 do: of the frames in order
/// (COLMAP: by image name) whose images exist, every
/// [`HOLD_OUT_EVERY`]-th one (indices 0, 8, 16, ...) is the test split,
/// the rest the train split; `all` is every frame.
pub const HOLD_OUT_EVERY: usize = 8;

/// Whether frame `i` (of the frames in order) is in `split` under the
/// hold-out rule; an error for a split other than train, test, val, all
/// (`val` is `test`, as those datasets have no third split).
pub fn holds_out(split: &str, i: usize) -> std::result::Result<bool, String> {
    let test = i.is_multiple_of(HOLD_OUT_EVERY);
    match split {
        "all" => Ok(true),
        "train" => Ok(!test),
        "test" | "val" => Ok(test),
        o => Err(format!("unknown split {o:?} (train, test, val, all)")),
    }
}

/// How a scene folder is read, beyond what its files say.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadOptions {
    /// Drop frames whose image is missing (logged) instead of failing.
    pub skip_missing_images: bool,
    /// Read the images from `images_N/` (COLMAP, nerfstudio), N = this;
    /// 1: `images/`. The intrinsics follow the images' size.
    pub downscale: u32,
    /// Overrides the layout's `aabb_scale` (rounded to a power of two).
    pub aabb_scale: Option<f32>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { skip_missing_images: false, downscale: 1, aabb_scale: None }
    }
}

/// The downscales `--downscale` accepts (COLMAP's and nerfstudio's
/// `images_N` folders).
pub const DOWNSCALES: [u32; 4] = [1, 2, 4, 8];

/// Checks an `aabb_scale` (1..=128) and rounds it to a power of two as
/// instant-ngp does.
pub fn round_aabb_scale(aabb_scale: f32) -> std::result::Result<f32, String> {
    if !(aabb_scale.is_finite() && (1.0..=128.0).contains(&aabb_scale)) {
        return Err(format!("aabb_scale must be in 1..=128, got {aabb_scale}"));
    }
    Ok(2f32.powi(aabb_scale.log2().round() as i32))
}

/// A loaded NeRF scene (one split): cameras in the unit-cube frame and their
/// images.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The folder of the transforms file; image paths are relative to it.
    pub root: PathBuf,
    /// Which layout it was loaded from.
    pub format: SceneFormat,
    /// The views, in file order.
    pub frames: Vec<Frame>,
    /// One image per frame (empty when only the cameras were loaded).
    pub images: Vec<Rgba8>,
    /// Whether any image has a non-opaque alpha channel.
    pub has_alpha: bool,
    /// instant-ngp's `aabb_scale`: the side of the scene's bounding cube, in
    /// unit cubes, centred on (0.5, 0.5, 0.5); a power of two in 1..=128
    /// (default 1).
    pub aabb_scale: f32,
    /// Scale from the transforms' units into the unit-cube frame (default 0.33).
    pub scale: f32,
    /// Offset added after scaling (default (0.5, 0.5, 0.5)).
    pub offset: [f32; 3],
    /// Per frame: the ground-truth depth map named by its `depth_path` key
    /// (an EXR of distances along each pixel's ray in the transforms'
    /// units, 0 where there is no surface), if any.
    pub depth_paths: Vec<Option<PathBuf>>,
    /// nerfstudio's depth maps (`depth_file_path`) hold z-depth in these
    /// units (`depth_unit_scale_factor`); `None`: ours (`depth_path`),
    /// distance along the ray.
    pub depth_unit_scale: Option<f32>,
    /// Per frame: the mask named by its `mask_path` (nerfstudio), if any.
    pub mask_paths: Vec<Option<PathBuf>>,
    /// Per frame: the pixels training draws (row-major indices), where the
    /// frame's mask excludes some; `None`: every pixel. Filled with the
    /// images.
    pub masks: Vec<Option<Vec<u32>>>,
    /// nerfstudio's `applied_transform` (already part of its poses; kept
    /// for reference), if the file has one.
    pub applied_transform: Option<[[f32; 4]; 3]>,
    /// The rotation applied to the source's world frame before `scale` and
    /// `offset`: identity for transforms files; COLMAP: the one that turns
    /// the cameras' mean up direction to +z. A source point `p` lands at
    /// `rotation * p * scale + offset` in the unit-cube frame.
    pub rotation: [[f32; 3]; 3],
    /// Real captures: what the layout and the cameras each asked of
    /// `aabb_scale` (`None`: the layout's own, or `--aabb-scale`).
    pub aabb_bound: Option<AabbBound>,
}

/// The 3x3 identity.
pub const IDENTITY3: [[f32; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl Scene {
    /// The ground-truth depth of frame `i` (row-major, one value per
    /// pixel), if the frame names one. Errors name the file.
    pub fn load_depth(&self, i: usize) -> Result<Option<Vec<f32>>> {
        let Some(p) = self.depth_paths.get(i).cloned().flatten() else {
            return Ok(None);
        };
        let k = self.frames[i].intrinsics;
        let (w, h, mut d) = match self.depth_unit_scale {
            None => {
                let img = crate::image_io::LinearImage::load(&p)?;
                (img.width, img.height, img.data.chunks_exact(3).map(|c| c[0]).collect())
            }
            Some(s) => super::nerfstudio::load_z_depth(&p, s)?,
        };
        if (w, h) != (k.width, k.height) {
            return Err(NgpError::Config {
                path: p,
                reason: format!("depth map is {w}x{h} but the frame is {}x{}", k.width, k.height),
            });
        }
        if self.depth_unit_scale.is_some() {
            z_depth_to_ray_distance(&k, &mut d);
        }
        Ok(Some(d))
    }

    /// Keeps the frames (and their images, depth maps and masks, where
    /// loaded) whose entry of `keep` is true; `paths` alike.
    pub fn retain_frames(&mut self, paths: &mut Vec<PathBuf>, keep: &[bool]) {
        fn retain<T>(v: &mut Vec<T>, keep: &[bool]) {
            if v.len() == keep.len() {
                let mut it = keep.iter();
                v.retain(|_| *it.next().unwrap());
            }
        }
        retain(&mut self.frames, keep);
        retain(&mut self.images, keep);
        retain(&mut self.depth_paths, keep);
        retain(&mut self.mask_paths, keep);
        retain(&mut self.masks, keep);
        retain(paths, keep);
    }
}

/// z-depth (along the camera's axis) to distance along each pixel-centre
/// ray, in place.
fn z_depth_to_ray_distance(k: &Intrinsics, d: &mut [f32]) {
    for (i, z) in d.iter_mut().enumerate() {
        let (px, py) = ((i as u32 % k.width) as f32 + 0.5, (i as u32 / k.width) as f32 + 0.5);
        let (mut x, mut y) = ((px - k.cx) / k.fx, (py - k.cy) / k.fy);
        if k.has_distortion() {
            (x, y) = super::camera::undistort(k, x, y);
        }
        *z *= (x * x + y * y + 1.0).sqrt();
    }
}

/// How a scene folder is laid out, detected from its files, in this order:
/// `transforms_train.json` (NeRF-synthetic); `transforms.json`, read as
/// nerfstudio's when it has one of its [`MARKER_KEYS`](super::nerfstudio::MARKER_KEYS),
/// else instant-ngp's; a COLMAP model in `sparse/0/` or `sparse/`.
pub fn detect(dir: &Path) -> Result<SceneFormat> {
    let t = dir.join("transforms.json");
    if dir.join("transforms_train.json").exists() {
        Ok(SceneFormat::Synthetic)
    } else if t.exists() {
        // A file that does not parse is the loader's to report.
        let v = std::fs::read_to_string(&t).ok().and_then(|s| serde_json::from_str::<Value>(&s).ok());
        Ok(if v.is_some_and(|v| super::nerfstudio::is_nerfstudio(&v)) {
            SceneFormat::Nerfstudio
        } else {
            SceneFormat::InstantNgp
        })
    } else if super::colmap::model_dir(dir).is_some() {
        Ok(SceneFormat::Colmap)
    } else if let n @ 1.. = count_photos(dir) {
        Err(NgpError::Other(format!(
            "{}: {n} photos but no camera poses; make a scene of them first with `ngp process {} --out SCENE` \
             (runs COLMAP), then `ngp train SCENE`",
            dir.display(),
            dir.display()
        )))
    } else {
        Err(NgpError::Other(format!(
            "{}: not a scene folder (no transforms.json, transforms_train.json, or COLMAP model in sparse/0/ or sparse/)",
            dir.display()
        )))
    }
}

/// File name extensions read as photos (lower case).
pub const PHOTO_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// Whether `path` names a photo by its extension ([`PHOTO_EXTENSIONS`], any case).
pub fn is_photo(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| PHOTO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The photos directly in `dir` (none when it cannot be read).
fn count_photos(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |rd| rd.filter_map(|e| e.ok()).filter(|e| is_photo(&e.path())).count())
}

fn num(v: &Value, key: &str) -> Option<f32> {
    v.get(key).and_then(Value::as_f64).map(|x| x as f32)
}

struct Ctx<'a> {
    file: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, msg: String) -> NgpError {
        NgpError::Config { path: self.file.into(), reason: msg }
    }
}

/// The file that lists a split's frames: NeRF-synthetic
/// `transforms_{split}.json`; `transforms.json` for instant-ngp and
/// nerfstudio scenes; a COLMAP model's `images.bin` (or `.txt`).
pub fn transforms_path(dir: &Path, format: SceneFormat, split: &str) -> PathBuf {
    match format {
        SceneFormat::Synthetic => dir.join(format!("transforms_{split}.json")),
        SceneFormat::InstantNgp | SceneFormat::Nerfstudio => dir.join("transforms.json"),
        SceneFormat::Colmap => super::colmap::model_file(
            &super::colmap::model_dir(dir).unwrap_or_else(|| dir.join(super::colmap::MODEL_DIRS[0])),
            "images",
        ),
    }
}

impl Scene {
    /// Loads split `split` ("train", "val", "test") of the scene in `dir`.
    pub fn load(dir: &Path, split: &str) -> Result<Self> {
        Self::load_with(dir, split, false)
    }

    /// As [`Scene::load`]; `skip_missing` as in [`Scene::load_file_with`].
    pub fn load_with(dir: &Path, split: &str, skip_missing: bool) -> Result<Self> {
        Self::open(dir, split, &LoadOptions { skip_missing_images: skip_missing, ..Default::default() })
    }

    /// Loads split `split` of the scene folder `dir`, whatever its layout
    /// ([`detect`]): NeRF-synthetic's split files, instant-ngp's
    /// transforms.json (every split is every frame), nerfstudio's
    /// transforms.json or a COLMAP model (the [`holds_out`] rule).
    pub fn open(dir: &Path, split: &str, opts: &LoadOptions) -> Result<Self> {
        let format = detect(dir)?;
        if !DOWNSCALES.contains(&opts.downscale) {
            return Err(NgpError::Other(format!("--downscale must be one of 1, 2, 4, 8, got {}", opts.downscale)));
        }
        if opts.downscale > 1 && !format.has_hold_out() {
            return Err(NgpError::Other(format!(
                "{}: --downscale needs a COLMAP or nerfstudio folder (with images_N/), this is {}",
                dir.display(),
                format.describe()
            )));
        }
        let file = transforms_path(dir, format, split);
        let (mut scene, mut paths) = match format {
            SceneFormat::Colmap => super::colmap::load_cameras(dir, opts)?,
            _ => Self::load_cameras(&file, format)?,
        };
        if format == SceneFormat::Nerfstudio && opts.downscale > 1 {
            super::colmap::downscaled_paths(&scene.root, &mut paths, &mut scene.mask_paths, opts.downscale);
        }
        if let Some(a) = opts.aabb_scale {
            scene.aabb_scale = round_aabb_scale(a).map_err(|m| NgpError::Other(format!("--aabb-scale: {m}")))?;
        } else if format.bound_holds_cameras() {
            let b = AabbBound { given: scene.aabb_scale, cameras: camera_bound(&scene.frames) };
            scene.aabb_scale = b.given.max(b.cameras);
            scene.aabb_bound = Some(b);
        }
        if opts.skip_missing_images {
            skip_missing_frames(&mut scene, &mut paths, &file)?;
        }
        if format.has_hold_out() {
            let keep = (0..paths.len()).map(|i| holds_out(split, i)).collect::<std::result::Result<Vec<_>, _>>();
            let keep = keep.map_err(|m| NgpError::Config { path: file.clone(), reason: m })?;
            scene.retain_frames(&mut paths, &keep);
            if paths.is_empty() {
                return Err(NgpError::Config { path: file, reason: format!("the {split} split has no frames") });
            }
        }
        scene.decode_images(&file, &paths, opts.downscale > 1)?;
        Ok(scene)
    }

    /// Loads a transforms file (images relative to its folder).
    pub fn load_file(file: &Path, format: SceneFormat) -> Result<Self> {
        Self::load_file_with(file, format, false)
    }

    /// As [`Scene::load_file`]; with `skip_missing`, frames whose image file
    /// does not exist are dropped (their count is logged) instead of being
    /// an error. (The fox scene's transforms.json lists 67 frames for its
    /// 50 photos.)
    pub fn load_file_with(file: &Path, format: SceneFormat, skip_missing: bool) -> Result<Self> {
        if format == SceneFormat::Colmap {
            // `file` is the model's images file: DIR/sparse[/0]/images.bin.
            let model = file.parent().unwrap_or(Path::new("."));
            let up = |p: &Path| p.parent().map(Path::to_path_buf).unwrap_or_default();
            let dir = if model.file_name().is_some_and(|n| n == "sparse") { up(model) } else { up(&up(model)) };
            return Self::open(&dir, "all", &LoadOptions { skip_missing_images: skip_missing, ..Default::default() });
        }
        let (mut scene, mut paths) = Self::load_cameras(file, format)?;
        if skip_missing {
            skip_missing_frames(&mut scene, &mut paths, file)?;
        }
        scene.decode_images(file, &paths, false)?;
        Ok(scene)
    }

    /// Decodes the frames' images (and masks) from `paths`: refused before
    /// decoding when they would not fit in memory; each must have its
    /// frame's size, or with `rescale` (downscaled folders) about its
    /// frame's size over a whole factor, the intrinsics then following it.
    fn decode_images(&mut self, file: &Path, paths: &[PathBuf], rescale: bool) -> Result<()> {
        let scene = self;
        let pixels: u64 = scene
            .frames
            .iter()
            .zip(paths)
            .map(|(f, p)| match f.intrinsics.width {
                0 => image::image_dimensions(p).map_or(0, |(w, h)| w as u64 * h as u64),
                _ if rescale => image::image_dimensions(p).map_or(0, |(w, h)| w as u64 * h as u64),
                w => w as u64 * f.intrinsics.height as u64,
            })
            .sum();
        crate::mem::check_fits(&format!("decoding the {} images (RGBA, 8 bits)", paths.len()), pixels * 4)
            .map_err(|reason| NgpError::Config { path: file.into(), reason })?;
        let decoded: Vec<Result<Rgba8>> = paths.par_iter().map(|p| load_rgba(p)).collect();
        let mut images = Vec::with_capacity(decoded.len());
        for (i, d) in decoded.into_iter().enumerate() {
            let img = d.map_err(|e| NgpError::Config {
                path: file.into(),
                reason: format!("frame {i} ({}): {e}", scene.frames[i].name),
            })?;
            let name = scene.frames[i].name.clone();
            let intr = &mut scene.frames[i].intrinsics;
            if rescale && intr.width != 0 {
                super::colmap::rescale_to(intr, img.width, img.height)
                    .map_err(|m| NgpError::Config { path: paths[i].clone(), reason: m })?;
            }
            if intr.width == 0 {
                intr.fill_size(img.width, img.height);
            } else if intr.width != img.width || intr.height != img.height {
                return Err(NgpError::Config {
                    path: paths[i].clone(),
                    reason: format!(
                        "image is {}x{} but {} says frame {i} ({}) is {}x{}",
                        img.width,
                        img.height,
                        file.display(),
                        name,
                        intr.width,
                        intr.height
                    ),
                });
            }
            images.push(img);
        }
        scene.has_alpha = images.iter().any(|im| im.data.chunks_exact(4).any(|p| p[3] < 255));
        scene.images = images;
        scene.masks = scene
            .mask_paths
            .par_iter()
            .zip(&scene.images)
            .map(|(m, im)| m.as_ref().map_or(Ok(None), |m| super::nerfstudio::load_mask(m, im.width, im.height)))
            .collect::<Result<Vec<_>>>()?;
        Ok(())
    }

    /// Parses the cameras of a transforms file; returns the scene without
    /// images and the image paths.
    pub fn load_cameras(file: &Path, format: SceneFormat) -> Result<(Self, Vec<PathBuf>)> {
        let ctx = Ctx { file };
        let text = std::fs::read_to_string(file).map_err(|e| NgpError::io(file, e))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| ctx.err(format!("malformed JSON: {e}")))?;
        let root = file.parent().unwrap_or(Path::new(".")).to_path_buf();
        let aabb_scale = round_aabb_scale(num(&v, "aabb_scale").unwrap_or(1.0)).map_err(|m| ctx.err(m))?;
        let applied_transform = super::nerfstudio::applied_transform(&v).map_err(|m| ctx.err(m))?;
        let depth_unit_scale = depth_unit_scale(&v).map_err(|m| ctx.err(m))?;
        let scale = num(&v, "scale").unwrap_or(0.33);
        if !(scale.is_finite() && scale > 0.0) {
            return Err(ctx.err(format!("`scale` must be a positive number, got {scale}")));
        }
        let offset = match v.get("offset") {
            None => [0.5; 3],
            Some(o) => {
                let a = o
                    .as_array()
                    .filter(|a| a.len() == 3)
                    .ok_or_else(|| ctx.err("`offset` must be [x, y, z]".into()))?;
                let f = |i: usize| {
                    a[i].as_f64()
                        .map(|x| x as f32)
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| ctx.err("`offset` must hold finite numbers".into()))
                };
                [f(0)?, f(1)?, f(2)?]
            }
        };
        let frames_v = v.get("frames").and_then(Value::as_array).ok_or_else(|| ctx.err("no `frames` array".into()))?;
        if frames_v.is_empty() {
            return Err(ctx.err("`frames` is empty".into()));
        }
        let mut frames = Vec::with_capacity(frames_v.len());
        let mut paths = Vec::with_capacity(frames_v.len());
        let mut depth_paths = Vec::with_capacity(frames_v.len());
        let mut mask_paths = Vec::with_capacity(frames_v.len());
        for (i, f) in frames_v.iter().enumerate() {
            let fp = f
                .get("file_path")
                .and_then(Value::as_str)
                .ok_or_else(|| ctx.err(format!("frame {i} has no `file_path`")))?;
            let name = fp.to_string();
            let rel = |k: &str| match f.get(k) {
                None => Ok(None),
                Some(p) => p
                    .as_str()
                    .map(|p| Some(root.join(p)))
                    .ok_or_else(|| ctx.err(format!("frame {i} ({name}): `{k}` must be a path, got {p}"))),
            };
            let depth = if depth_unit_scale.is_some() { rel("depth_file_path")? } else { rel("depth_path")? };
            depth_paths.push(depth);
            mask_paths.push(rel("mask_path")?);
            let mut p = root.join(fp);
            if p.extension().is_none() || format == SceneFormat::Synthetic && !p.exists() {
                let png = p.with_extension("png");
                if png.exists() || p.extension().is_none() {
                    p = png;
                }
            }
            paths.push(p);
            let m = f
                .get("transform_matrix")
                .and_then(Value::as_array)
                .ok_or_else(|| ctx.err(format!("frame {i} ({name}) has no `transform_matrix`")))?;
            let mut c2w = [[0f32; 4]; 3];
            if m.len() < 3 {
                return Err(ctx.err(format!("frame {i} ({name}): `transform_matrix` must be 4x4")));
            }
            for r in 0..3 {
                let row = m[r]
                    .as_array()
                    .filter(|row| row.len() == 4)
                    .ok_or_else(|| ctx.err(format!("frame {i} ({name}): `transform_matrix` must be 4x4")))?;
                for c in 0..4 {
                    let x = row[c]
                        .as_f64()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| ctx.err(format!("frame {i} ({name}): `transform_matrix` holds a non-number")))?;
                    c2w[r][c] = x as f32;
                }
            }
            check_rigid(&c2w, m.get(3)).map_err(|m| ctx.err(format!("frame {i} ({name}): `transform_matrix` {m}")))?;
            for r in 0..3 {
                c2w[r][3] = c2w[r][3] * scale + offset[r];
            }
            let intrinsics = intrinsics_of(&v, f, format).map_err(|m| ctx.err(format!("frame {i} ({name}): {m}")))?;
            frames.push(Frame { name, c2w, intrinsics });
        }
        let scene = Self {
            root,
            format,
            frames,
            images: Vec::new(),
            has_alpha: false,
            aabb_scale,
            scale,
            offset,
            depth_paths,
            depth_unit_scale,
            mask_paths,
            masks: Vec::new(),
            applied_transform,
            rotation: IDENTITY3,
            aabb_bound: None,
        };
        Ok((scene, paths))
    }
}

/// Drops the frames whose image file does not exist (logged); an error
/// naming `file` when none is left.
fn skip_missing_frames(scene: &mut Scene, paths: &mut Vec<PathBuf>, file: &Path) -> Result<()> {
    let before = paths.len();
    let keep: Vec<bool> = paths.iter().map(|p| p.exists()).collect();
    scene.retain_frames(paths, &keep);
    if paths.is_empty() {
        return Err(NgpError::Config { path: file.into(), reason: "no frame has an existing image".into() });
    }
    if paths.len() < before {
        tracing::warn!(
            "{}: skipped {} of {before} frames whose images are missing",
            file.display(),
            before - paths.len()
        );
    }
    Ok(())
}

/// How far a camera-to-world rotation may be from orthonormal (the largest
/// entry of R^T R - I): 1% scale or about half a degree of shear. Real
/// scenes sit far inside it (lego and fox: below 2e-6).
pub const RIGID_TOLERANCE: f32 = 1e-2;

/// Refuses a camera-to-world matrix that is not a rotation and a translation:
/// singular, scaled, sheared, mirrored, or with a last row (`last`, when the
/// file has one) other than [0, 0, 0, 1].
pub(crate) fn check_rigid(c2w: &[[f32; 4]; 3], last: Option<&Value>) -> std::result::Result<(), String> {
    let col = |j: usize| [c2w[0][j] as f64, c2w[1][j] as f64, c2w[2][j] as f64];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (x, y, z) = (col(0), col(1), col(2));
    let cross = [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]];
    let det = dot(cross, z);
    if det.abs() < 1e-6 {
        return Err(format!("is singular (its rotation part has determinant {det:.3e})"));
    }
    let tol = RIGID_TOLERANCE as f64;
    for (j, c) in [x, y, z].into_iter().enumerate() {
        let n = dot(c, c);
        if (n - 1.0).abs() > tol {
            return Err(format!("is not rigid: it scales axis {j} by {:.4} (a camera pose has scale 1)", n.sqrt()));
        }
    }
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        let c = dot(col(a), col(b));
        if c.abs() > tol {
            return Err(format!("is not rigid: axes {a} and {b} are sheared (cosine {c:.4}, expected 0)"));
        }
    }
    if det < 0.0 {
        return Err("is a reflection (determinant -1), not a camera pose".into());
    }
    if let Some(row) = last {
        let ok = row.as_array().filter(|r| r.len() == 4).is_some_and(|r| {
            r.iter().zip([0.0, 0.0, 0.0, 1.0]).all(|(v, want)| v.as_f64().is_some_and(|v| (v - want).abs() <= 1e-4))
        });
        if !ok {
            return Err("has a last row other than [0, 0, 0, 1]".into());
        }
    }
    Ok(())
}

/// The units of the file's depth maps: nerfstudio's `depth_file_path`
/// frames hold z-depth times `depth_unit_scale_factor` (default 1e-3);
/// ours (`depth_path`) distances along the ray (`None`). A file with both
/// keys is refused.
fn depth_unit_scale(v: &Value) -> std::result::Result<Option<f32>, String> {
    let frames = v.get("frames").and_then(Value::as_array).map(Vec::as_slice).unwrap_or_default();
    let has = |k: &str| frames.iter().any(|f| f.get(k).is_some());
    match (has("depth_path"), has("depth_file_path")) {
        (true, true) => Err("frames give both `depth_path` and `depth_file_path`: use one".into()),
        (_, false) => Ok(None),
        (false, true) => match v.get("depth_unit_scale_factor") {
            None => Ok(Some(super::nerfstudio::DEFAULT_DEPTH_UNIT_SCALE)),
            Some(x) => x
                .as_f64()
                .map(|x| x as f32)
                .filter(|x| x.is_finite() && *x > 0.0)
                .map(Some)
                .ok_or_else(|| format!("`depth_unit_scale_factor` must be a positive number, got {x}")),
        },
    }
}

/// A field of view in radians: in (0, pi).
fn field_of_view(v: f32, key: &str) -> std::result::Result<f32, String> {
    if v > 0.0 && v < std::f32::consts::PI {
        Ok(v)
    } else {
        Err(format!("`{key}` must be a field of view in (0, pi) radians, got {v}"))
    }
}

/// Intrinsics of a frame: its own keys first, then the file's.
fn intrinsics_of(g: &Value, f: &Value, format: SceneFormat) -> std::result::Result<Intrinsics, String> {
    let raw = |k: &str| f.get(k).or_else(|| g.get(k));
    for k in
        ["w", "h", "fl_x", "fl_y", "cx", "cy", "camera_angle_x", "camera_angle_y", "k1", "k2", "k3", "k4", "p1", "p2"]
    {
        if let Some(v) = raw(k)
            && !v.is_null()
            && !v.as_f64().is_some_and(|x| (x as f32).is_finite())
        {
            return Err(format!("`{k}` is not a finite number ({v})"));
        }
    }
    let get = |k: &str| num(f, k).or_else(|| num(g, k));
    for k in ["w", "h"] {
        if let Some(v) = get(k)
            && !((1.0..=65536.0).contains(&v) && v.fract() == 0.0)
        {
            return Err(format!("`{k}` must be a whole number of pixels in 1..=65536, got {v}"));
        }
    }
    let ax = get("camera_angle_x").map(|a| field_of_view(a, "camera_angle_x")).transpose()?;
    let ay = get("camera_angle_y").map(|a| field_of_view(a, "camera_angle_y")).transpose()?;
    let w = get("w").unwrap_or(0.0);
    let h = get("h").unwrap_or(0.0);
    let (k1, k2, p1, p2) =
        (get("k1").unwrap_or(0.0), get("k2").unwrap_or(0.0), get("p1").unwrap_or(0.0), get("p2").unwrap_or(0.0));
    let (k3, k4) = (get("k3").unwrap_or(0.0), get("k4").unwrap_or(0.0));
    let lens = super::nerfstudio::lens_model(raw("camera_model"))?;
    if w <= 0.0 || h <= 0.0 {
        // NeRF-synthetic: size from the image; store fx per unit width for now.
        let ax = ax.ok_or("no `camera_angle_x` and no `fl_x`/`w`/`h`")?;
        if format == SceneFormat::InstantNgp && get("fl_x").is_some() {
            return Err("`fl_x` given without `w` and `h`".into());
        }
        let fx_per_w = 0.5 / (0.5 * ax).tan();
        return Ok(Intrinsics {
            width: 0,
            height: 0,
            fx: fx_per_w,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
            k1,
            k2,
            p1,
            p2,
            k3,
            k4,
            lens,
        });
    }
    let fx = match (get("fl_x"), ax) {
        (Some(fx), _) => fx,
        (None, Some(ax)) => 0.5 * w / (0.5 * ax).tan(),
        _ => return Err("no `fl_x` or `camera_angle_x`".into()),
    };
    let fy = match (get("fl_y"), ay) {
        (Some(fy), _) => fy,
        (None, Some(ay)) => 0.5 * h / (0.5 * ay).tan(),
        _ => fx,
    };
    if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite()) {
        return Err(format!("focal lengths must be positive, got {fx}, {fy}"));
    }
    Ok(Intrinsics {
        width: w as u32,
        height: h as u32,
        fx,
        fy,
        cx: get("cx").unwrap_or(w / 2.0),
        cy: get("cy").unwrap_or(h / 2.0),
        k1,
        k2,
        p1,
        p2,
        k3,
        k4,
        lens,
    })
}

impl Scene {
    /// Cameras only (no image decoding): sizes that only the images know
    /// are read from the image headers.
    pub fn load_cameras_only(file: &Path, format: SceneFormat) -> Result<Self> {
        let (mut scene, paths) = Self::load_cameras(file, format)?;
        for (f, p) in scene.frames.iter_mut().zip(&paths) {
            if f.intrinsics.width == 0 {
                let (w, h) = image::image_dimensions(p)
                    .map_err(|e| NgpError::Image { path: p.clone(), reason: e.to_string() })?;
                f.intrinsics.fill_size(w, h);
            }
        }
        Ok(scene)
    }
}

/// Opens and decodes an image file of any format the `image` crate reads
/// (guessed from its bytes); errors name the file.
pub(crate) fn decode_image(path: &Path) -> Result<image::DynamicImage> {
    image::ImageReader::open(path)
        .map_err(|e| NgpError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| NgpError::io(path, e))?
        .decode()
        .map_err(|e| NgpError::Image { path: path.into(), reason: e.to_string() })
}

/// Decodes an image file into 8-bit RGBA (alpha 255 when absent).
pub fn load_rgba(path: &Path) -> Result<Rgba8> {
    if !path.exists() {
        return Err(NgpError::Image { path: path.into(), reason: "missing image (no such file)".into() });
    }
    let img = decode_image(path)?.to_rgba8();
    let (width, height) = img.dimensions();
    if width == 0 || height == 0 {
        return Err(NgpError::Image { path: path.into(), reason: "the image is empty".into() });
    }
    Ok(Rgba8 { width, height, data: img.into_raw() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_png(path: &Path, w: u32, h: u32) {
        image::RgbaImage::from_pixel(w, h, image::Rgba([10, 20, 30, 128])).save(path).unwrap();
    }

    #[test]
    fn instant_ngp_transforms_with_per_frame_intrinsics() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("images")).unwrap();
        write_png(&d.path().join("images/a.png"), 8, 6);
        write_png(&d.path().join("images/b.png"), 4, 3);
        let j = r#"{"fl_x": 10, "fl_y": 11, "cx": 4.5, "cy": 3.5, "w": 8, "h": 6, "k1": 0.1, "p2": 0.01,
            "aabb_scale": 5, "scale": 0.5, "offset": [1, 2, 3],
            "frames": [
              {"file_path": "images/a.png", "transform_matrix": [[1,0,0,2],[0,1,0,4],[0,0,1,6],[0,0,0,1]]},
              {"file_path": "images/b.png", "w": 4, "h": 3, "fl_x": 5, "cx": 2, "cy": 1.5,
               "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#;
        std::fs::write(d.path().join("transforms.json"), j).unwrap();
        let s = Scene::load(d.path(), "train").unwrap();
        assert_eq!(s.format, SceneFormat::InstantNgp);
        assert_eq!(s.aabb_scale, 4.0, "rounded to a power of two");
        assert_eq!(s.frames[0].c2w[0][3], 2.0 * 0.5 + 1.0);
        assert_eq!(s.frames[0].c2w[2][3], 6.0 * 0.5 + 3.0);
        let k0 = s.frames[0].intrinsics;
        assert_eq!((k0.fx, k0.fy, k0.cx, k0.k1, k0.p2), (10.0, 11.0, 4.5, 0.1, 0.01));
        let k1 = s.frames[1].intrinsics;
        assert_eq!((k1.width, k1.height, k1.fx, k1.fy, k1.cx), (4, 3, 5.0, 11.0, 2.0));
        assert!(s.has_alpha);
        assert_eq!(s.images[1].pixel(0, 0)[3], 128.0 / 255.0);
    }

    #[test]
    fn nerfstudio_transforms_with_fisheye_masks_and_depth() {
        let d = tempfile::tempdir().unwrap();
        for sub in ["images", "masks", "depths"] {
            std::fs::create_dir(d.path().join(sub)).unwrap();
        }
        let names: Vec<String> = (0..9).map(|i| format!("frame_{i:05}.png")).collect();
        for n in &names {
            write_png(&d.path().join("images").join(n), 4, 2);
        }
        // Frame 1's mask keeps pixels (1, 0) and (3, 1) only.
        let mut m = image::GrayImage::new(4, 2);
        m.put_pixel(1, 0, image::Luma([255]));
        m.put_pixel(3, 1, image::Luma([255]));
        m.save(d.path().join("masks/m1.png")).unwrap();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(4, 2, image::Luma([2000u16]))
            .save(d.path().join("depths/d1.png"))
            .unwrap();
        let id = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
        let frames: Vec<String> = names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                let extra =
                    if i == 1 { r#", "mask_path": "masks/m1.png", "depth_file_path": "depths/d1.png""# } else { "" };
                format!(r#"{{"file_path": "images/{n}", "transform_matrix": {id}{extra}}}"#)
            })
            .collect();
        let j = format!(
            r#"{{"camera_model": "OPENCV_FISHEYE", "fl_x": 3, "fl_y": 3, "cx": 2, "cy": 1, "w": 4, "h": 2,
                "k1": 0.01, "k2": 0.002, "k3": 0.001, "k4": 0.0005, "applied_transform": [[1,0,0,0],[0,0,1,0],[0,-1,0,0]],
                "frames": [{}]}}"#,
            frames.join(",")
        );
        std::fs::write(d.path().join("transforms.json"), j).unwrap();
        assert_eq!(detect(d.path()).unwrap(), SceneFormat::Nerfstudio);
        let s = Scene::open(d.path(), "train", &LoadOptions::default()).unwrap();
        // The hold-out rule: frames 0 and 8 are the test split.
        assert_eq!(s.frames.len(), 7);
        assert_eq!(s.frames[0].name, "images/frame_00001.png");
        let k = s.frames[0].intrinsics;
        assert_eq!((k.lens, k.k3, k.k4), (LensModel::Fisheye, 0.001, 0.0005));
        assert_eq!(s.applied_transform.unwrap()[2], [0.0, -1.0, 0.0, 0.0]);
        assert_eq!(s.masks[0], Some(vec![1, 7]));
        assert!(s.masks[1..].iter().all(Option::is_none));
        // Training draws frame 0's rays from its two kept pixels only.
        let mut rng = crate::rng::Pcg32::new(7, 1);
        for _ in 0..200 {
            let (im, x, y, _) = super::super::schedule::training_ray(&s, &mut rng);
            if im == 0 {
                assert!((x, y) == (1, 0) || (x, y) == (3, 1), "drew a masked pixel ({x}, {y})");
            }
        }
        // z-depth 2000 mm = 2 units along the axis; longer along off-axis rays.
        let depth = s.load_depth(0).unwrap().unwrap();
        assert!(depth.iter().all(|&r| r > 2.0 && r < 4.0), "{depth:?}");
        assert_eq!(Scene::open(d.path(), "test", &LoadOptions::default()).unwrap().frames.len(), 2);
        // A bad camera model is named.
        let t = std::fs::read_to_string(d.path().join("transforms.json")).unwrap();
        std::fs::write(d.path().join("transforms.json"), t.replace("OPENCV_FISHEYE", "EQUIRECTANGULAR")).unwrap();
        let e = Scene::open(d.path(), "train", &LoadOptions::default()).unwrap_err().to_string();
        assert!(e.contains("transforms.json: frame 0") && e.contains("\"EQUIRECTANGULAR\" is not supported"), "{e}");
    }

    #[test]
    fn synthetic_scene_focal_from_the_image_width() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir(d.path().join("train")).unwrap();
        write_png(&d.path().join("train/r_0.png"), 16, 16);
        let j = r#"{"camera_angle_x": 0.6911112, "frames": [{"file_path": "./train/r_0",
            "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        std::fs::write(d.path().join("transforms_train.json"), j).unwrap();
        let s = Scene::load(d.path(), "train").unwrap();
        let k = s.frames[0].intrinsics;
        assert_eq!((k.width, k.height), (16, 16));
        assert!((k.fx - 0.5 * 16.0 / (0.5f32 * 0.6911112).tan()).abs() < 1e-4);
        assert!((s.frames[0].c2w[2][3] - (4.0 * 0.33 + 0.5)).abs() < 1e-6);
    }

    #[test]
    fn bad_scenes_name_the_file_and_the_frame() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("transforms.json");
        let m = r#"[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]"#;
        let err = |json: &str| {
            std::fs::write(&t, json).unwrap();
            Scene::load(d.path(), "train").unwrap_err().to_string()
        };
        let e = err("{ not json");
        assert!(e.contains("transforms.json") && e.contains("malformed JSON"), "{e}");
        let e = err(r#"{"fl_x": 5, "w": 4, "h": 4, "frames": [{"file_path": "x.png"}]}"#);
        assert!(e.contains("frame 0 (x.png) has no `transform_matrix`"), "{e}");
        let e = err(&format!(
            r#"{{"fl_x": 5, "w": 4, "h": 4, "frames": [{{"file_path": "gone.png", "transform_matrix": {m}}}]}}"#
        ));
        assert!(e.contains("transforms.json: frame 0 (gone.png)") && e.contains("missing image"), "{e}");
        write_png(&d.path().join("small.png"), 2, 2);
        let e = err(&format!(
            r#"{{"fl_x": 5, "w": 4, "h": 4, "frames": [{{"file_path": "small.png", "transform_matrix": {m}}}]}}"#
        ));
        assert!(e.contains("small.png") && e.contains("is 2x2") && e.contains("frame 0"), "{e}");
        let e = err(
            r#"{"fl_x": 5, "w": 4, "h": 4, "frames": [{"file_path": "small.png", "transform_matrix": [[1,0],[0,1]]}]}"#,
        );
        assert!(e.contains("must be 4x4"), "{e}");
        let e = err(r#"{"frames": []}"#);
        assert!(e.contains("`frames` is empty"), "{e}");
        std::fs::remove_file(&t).unwrap();
        // A folder of bare photos: the command that makes a scene of them.
        let e = Scene::load(d.path(), "train").unwrap_err().to_string();
        assert!(e.contains("1 photos but no camera poses") && e.contains("ngp process"), "{e}");
        std::fs::remove_file(d.path().join("small.png")).unwrap();
        assert!(Scene::load(d.path(), "train").unwrap_err().to_string().contains("not a scene folder"));
    }

    #[test]
    fn insane_cameras_are_refused_with_the_frame_and_file() {
        let d = tempfile::tempdir().unwrap();
        let t = d.path().join("transforms.json");
        let id = "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]";
        let err = |keys: &str, m: &str| {
            let json = format!(
                r#"{{{keys}"frames": [{{"file_path": "a.png", "transform_matrix": {id}}},
                    {{"file_path": "b.png", "transform_matrix": {m}}}]}}"#
            );
            std::fs::write(&t, json).unwrap();
            Scene::load_cameras(&t, SceneFormat::InstantNgp).map(|_| ()).unwrap_err().to_string()
        };
        let c = r#""w": 4, "h": 4, "fl_x": 5, "#;
        // A sane pair of cameras loads: a rotation about z by 90 degrees, translated.
        let rot = "[[0,-1,0,1],[1,0,0,2],[0,0,1,3],[0,0,0,1]]";
        std::fs::write(&t, format!(r#"{{{c}"frames": [{{"file_path": "a.png", "transform_matrix": {rot}}}]}}"#))
            .unwrap();
        assert_eq!(Scene::load_cameras(&t, SceneFormat::InstantNgp).unwrap().0.frames.len(), 1);
        let cases = [
            (r#""camera_angle_x": -1.0, "#, id, "`camera_angle_x` must be a field of view in (0, pi)"),
            (r#""camera_angle_x": 0, "#, id, "`camera_angle_x` must be a field of view"),
            (r#""camera_angle_x": 3.5, "#, id, "`camera_angle_x` must be a field of view"),
            (r#""w": 4, "h": 4, "camera_angle_x": 0.7, "camera_angle_y": -0.2, "#, id, "`camera_angle_y`"),
            (r#""w": 4, "h": 4, "fl_x": -5, "#, id, "focal lengths must be positive"),
            (r#""w": 4, "h": 4, "fl_x": 0, "#, id, "focal lengths must be positive"),
            (r#""w": 4, "h": 4, "fl_x": 1e300, "#, id, "`fl_x` is not a finite number"),
            (r#""w": 4, "h": 4, "fl_x": 5, "cx": 1e39, "#, id, "`cx` is not a finite number"),
            (r#""w": 4, "h": 4, "fl_x": 5, "k1": "a", "#, id, "`k1` is not a finite number"),
            (r#""w": 4.5, "h": 4, "fl_x": 5, "#, id, "`w` must be a whole number"),
            (r#""w": -4, "h": 4, "fl_x": 5, "#, id, "`w` must be a whole number"),
            (c, "[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "scales axis 0 by 2.0000"),
            (c, "[[1,0,0,0],[0,0.5,0,0],[0,0,1,0],[0,0,0,1]]", "scales axis 1"),
            (c, "[[1,0.3,0,0],[0,0.954,0,0],[0,0,1,0],[0,0,0,1]]", "axes 0 and 1 are sheared"),
            (c, "[[1,0,0,0],[0,1,0,0],[0,0,0,0],[0,0,0,1]]", "is singular"),
            (c, "[[1,0,0,0],[0,1,0,0],[0,0,-1,0],[0,0,0,1]]", "is a reflection"),
            (c, "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]", "last row other than [0, 0, 0, 1]"),
        ];
        for (keys, m, want) in cases {
            let e = err(keys, m);
            assert!(e.contains("transforms.json: frame ") && e.contains(want), "{keys} {m}: {e}");
        }
        // Matrix errors name the second frame, the one that is wrong.
        assert!(err(c, "[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]").contains("frame 1 (b.png)"));
        let e = err(r#""scale": 0, "w": 4, "h": 4, "fl_x": 5, "#, id);
        assert!(e.contains("`scale` must be a positive number"), "{e}");
    }
}
