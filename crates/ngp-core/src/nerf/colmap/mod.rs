//! COLMAP scene folders: `DIR/sparse/0/` (or `DIR/sparse/`) holding
//! `cameras`, `images` and `points3D` in COLMAP's binary (`.bin`) or text
//! (`.txt`) format, and the photos in `DIR/images/` (`images_2/`,
//! `images_4/`, `images_8/` for [`LoadOptions::downscale`]).
//!
//! Images are taken in name order; poses become camera-to-world in OpenGL
//! axes and the world is normalised as [`normalize`] says. Camera models:
//! SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE
//! (others refused by name).

pub mod model;
pub mod normalize;
pub mod read;
pub mod write;

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

pub use model::{Camera, CameraModel, Image, Model, Point};

use crate::error::{NgpError, Result};
use crate::nerf::scene::{Frame, Intrinsics, LoadOptions, Scene, SceneFormat};

/// Where a model may sit in a scene folder, in the order looked for.
pub const MODEL_DIRS: [&str; 2] = ["sparse/0", "sparse"];
/// The model's three files, without extension.
pub const MODEL_FILES: [&str; 3] = ["cameras", "images", "points3D"];

/// The folder holding the scene's COLMAP model (`sparse/0/` or
/// `sparse/`), if it has one: an `images.bin` or `images.txt` there.
pub fn model_dir(dir: &Path) -> Option<PathBuf> {
    MODEL_DIRS.iter().map(|d| dir.join(d)).find(|d| ["images.bin", "images.txt"].iter().any(|f| d.join(f).is_file()))
}

/// Whether the model folder holds the binary files (else the text ones).
fn is_binary(model: &Path) -> bool {
    model.join("images.bin").is_file()
}

/// The file of the model's `stem` (cameras, images, points3D).
pub fn model_file(model: &Path, stem: &str) -> PathBuf {
    model.join(format!("{stem}.{}", if is_binary(model) { "bin" } else { "txt" }))
}

/// Reads the model in folder `model` (binary when `images.bin` is there,
/// else text). A missing file or an empty `points3D` is an error naming it.
pub fn read_model(model: &Path) -> Result<Model> {
    let [c, i, p] = MODEL_FILES.map(|s| model_file(model, s));
    let bytes = |f: &Path| std::fs::read(f).map_err(|e| NgpError::io(f, e));
    let text = |f: &Path| std::fs::read_to_string(f).map_err(|e| NgpError::io(f, e));
    let m = if is_binary(model) {
        Model {
            cameras: read::cameras_bin(&bytes(&c)?, &c)?,
            images: read::images_bin(&bytes(&i)?, &i)?,
            points: read::points_bin(&bytes(&p)?, &p)?,
        }
    } else {
        Model {
            cameras: read::cameras_txt(&text(&c)?, &c)?,
            images: read::images_txt(&text(&i)?, &i)?,
            points: read::points_txt(&text(&p)?, &p)?,
        }
    };
    let err = |f: &Path, m: &str| Err(NgpError::Config { path: f.into(), reason: m.into() });
    if m.cameras.is_empty() {
        return err(&c, "the model has no cameras");
    }
    if m.images.is_empty() {
        return err(&i, "the model has no registered images");
    }
    if m.points.is_empty() {
        return err(&p, "the model has no 3D points (the scene's bound comes from them)");
    }
    Ok(m)
}

/// The images folder of a downscale (`images`, `images_2`, ...).
pub fn images_folder(downscale: u32) -> String {
    if downscale <= 1 { "images".into() } else { format!("images_{downscale}") }
}

/// Checks the model's cross-references; each camera's intrinsics by id.
fn check_model(model: &Model, dir: &Path) -> Result<HashMap<i32, Intrinsics>> {
    let [c, i, p] = MODEL_FILES.map(|s| model_file(dir, s));
    let err = |f: &Path, m: String| NgpError::Config { path: f.into(), reason: m };
    let mut cams = HashMap::new();
    for (rec, cam) in model.cameras.iter().enumerate() {
        let k = cam.intrinsics().map_err(|m| err(&c, format!("camera {} (record {rec}): {m}", cam.id)))?;
        if cams.insert(cam.id, k).is_some() {
            return Err(err(&c, format!("camera id {} appears twice (record {rec})", cam.id)));
        }
    }
    let (mut ids, mut names) = (HashSet::new(), HashSet::new());
    for im in &model.images {
        let what = format!("image {} ({})", im.id, im.name);
        if !ids.insert(im.id) {
            return Err(err(&i, format!("{what}: image id {} appears twice", im.id)));
        }
        if !names.insert(im.name.as_str()) {
            return Err(err(&i, format!("{what}: the name {:?} appears twice", im.name)));
        }
        if im.name.is_empty() || Path::new(&im.name).is_absolute() || im.name.split(['/', '\\']).any(|c| c == "..") {
            return Err(err(&i, format!("{what}: the name must be a relative path inside the images folder")));
        }
        if !cams.contains_key(&im.camera_id) {
            return Err(err(&i, format!("{what}: camera {} is not in {}", im.camera_id, c.display())));
        }
        if let Some(x) = im.tvec.iter().find(|x| !x.is_finite()) {
            return Err(err(&i, format!("{what}: has no pose (translation {x})")));
        }
        model::quat_to_rotation(im.qvec).map_err(|m| err(&i, format!("{what}: has no pose: {m}")))?;
    }
    for pt in &model.points {
        if let Some(x) = pt.xyz.iter().find(|x| !x.is_finite()) {
            return Err(err(&p, format!("point {}: coordinate {x} is not finite", pt.id)));
        }
        if let Some(id) = pt.image_ids.iter().find(|id| !ids.contains(id)) {
            return Err(err(&p, format!("point {}: its track names image {id}, which is not in the model", pt.id)));
        }
    }
    Ok(cams)
}

/// The cameras of the COLMAP scene folder `dir` (images in name order,
/// normalised), without images, and each frame's image path.
pub fn load_cameras(dir: &Path, opts: &LoadOptions) -> Result<(Scene, Vec<PathBuf>)> {
    let mdir = model_dir(dir)
        .ok_or_else(|| NgpError::Other(format!("{}: no COLMAP model in sparse/0/ or sparse/", dir.display())))?;
    let model = read_model(&mdir)?;
    let cams = check_model(&model, &mdir)?;
    let mut images: Vec<&Image> = model.images.iter().collect();
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let poses: Vec<(normalize::Mat3, [f64; 3])> = images
        .iter()
        .map(|im| normalize::c2w_opengl(&model::quat_to_rotation(im.qvec).expect("checked"), im.tvec))
        .collect();
    let points: Vec<[f64; 3]> = model.points.iter().map(|p| p.xyz).collect();
    let n = normalize::normalize(&poses, &points);
    let folder = dir.join(images_folder(opts.downscale));
    warn_unregistered(&folder, &images);
    let frames = images
        .iter()
        .zip(&poses)
        .map(|(im, (rot, c))| {
            let r = normalize::matmul(&n.rotation, rot);
            let c = [0, 1, 2].map(|i| (0..3).map(|k| n.rotation[i][k] * c[k]).sum::<f64>() * n.scale + n.offset[i]);
            let c2w = [0, 1, 2].map(|i| [r[i][0] as f32, r[i][1] as f32, r[i][2] as f32, c[i] as f32]);
            Frame { name: im.name.clone(), c2w, intrinsics: cams[&im.camera_id] }
        })
        .collect::<Vec<_>>();
    let paths = images.iter().map(|im| folder.join(&im.name)).collect();
    let len = frames.len();
    let scene = Scene {
        root: dir.to_path_buf(),
        format: SceneFormat::Colmap,
        frames,
        images: Vec::new(),
        has_alpha: false,
        aabb_scale: n.aabb_scale,
        scale: n.scale as f32,
        offset: n.offset.map(|x| x as f32),
        depth_paths: vec![None; len],
        depth_unit_scale: None,
        mask_paths: vec![None; len],
        masks: Vec::new(),
        applied_transform: None,
        rotation: n.rotation.map(|r| r.map(|x| x as f32)),
        aabb_bound: None,
    };
    Ok((scene, paths))
}

/// Logs the images in `folder` that the model has no pose for (COLMAP
/// leaves some unregistered: they are not used).
fn warn_unregistered(folder: &Path, images: &[&Image]) {
    let Ok(rd) = std::fs::read_dir(folder) else { return };
    let known: HashSet<&str> = images.iter().map(|i| i.name.as_str()).collect();
    let extra = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file())
        .filter(|e| !known.contains(e.file_name().to_string_lossy().as_ref()))
        .count();
    if extra > 0 {
        tracing::warn!(
            "{}: {extra} images have no pose in the COLMAP model (unregistered) and are not used",
            folder.display()
        );
    }
}

/// nerfstudio's downscaled folders: a path whose first component under
/// `root` is `images` (masks: `masks`) moves to `images_N` (`masks_N`).
pub fn downscaled_paths(root: &Path, paths: &mut [PathBuf], masks: &mut [Option<PathBuf>], n: u32) {
    let move_to = |p: &mut PathBuf, folder: &str| {
        if let Ok(rel) = p.strip_prefix(root)
            && let Some(first) = rel.components().next()
            && first.as_os_str() == folder
        {
            *p = root.join(format!("{folder}_{n}")).join(rel.strip_prefix(folder).expect("first component"));
        }
    };
    paths.iter_mut().for_each(|p| move_to(p, "images"));
    masks.iter_mut().flatten().for_each(|p| move_to(p, "masks"));
}

/// Rescales full-size intrinsics to a downscaled image of `w x h`: the
/// image must be the full size over one whole factor, to a pixel (as
/// COLMAP's and nerfstudio's downscales round).
pub fn rescale_to(k: &mut Intrinsics, w: u32, h: u32) -> std::result::Result<(), String> {
    let f = (k.width as f32 / w.max(1) as f32).round().max(1.0);
    let fits = |full: u32, small: u32| (full as f32 / f - small as f32).abs() <= 1.0;
    if !(fits(k.width, w) && fits(k.height, h)) {
        return Err(format!(
            "image is {w}x{h}, not the camera's {}x{} downscaled by a whole factor",
            k.width, k.height
        ));
    }
    *k = k.resized(w, h);
    Ok(())
}

/// A COLMAP model of a loaded scene's cameras (in the scene's source frame:
/// its unit-cube poses mapped back through `scale`, `offset` and
/// `rotation`), one camera per distinct intrinsics, and `points` given in
/// the unit-cube frame, mapped back alike.
pub fn model_of_scene(scene: &Scene, points: &[[f32; 3]]) -> std::result::Result<Model, String> {
    let rot: normalize::Mat3 = scene.rotation.map(|r| r.map(f64::from));
    let rt = [0, 1, 2].map(|r| [0, 1, 2].map(|c| rot[c][r]));
    let back = |p: [f32; 3]| {
        let q = [0, 1, 2].map(|i| (p[i] as f64 - scene.offset[i] as f64) / scene.scale as f64);
        [0, 1, 2].map(|i| (0..3).map(|k| rt[i][k] * q[k]).sum::<f64>())
    };
    let mut model = Model::default();
    for (i, f) in scene.frames.iter().enumerate() {
        let id = model.cameras.len() as i32 + 1;
        let cam = Camera::from_intrinsics(id, &f.intrinsics).map_err(|m| format!("frame {i} ({}): {m}", f.name))?;
        let same = |c: &&Camera| Camera { id: c.id, ..cam.clone() } == **c;
        let cam_id = match model.cameras.iter().find(same) {
            Some(c) => c.id,
            None => {
                model.cameras.push(cam);
                id
            }
        };
        let r: normalize::Mat3 = [0, 1, 2].map(|a| [0, 1, 2].map(|b| f.c2w[a][b] as f64));
        let r = normalize::matmul(&rt, &r);
        let c = back([f.c2w[0][3], f.c2w[1][3], f.c2w[2][3]]);
        let (w2c, t) = normalize::w2c_opencv(&r, c);
        let name =
            Path::new(&f.name).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| f.name.clone());
        model.images.push(Image {
            id: i as i32 + 1,
            qvec: model::rotation_to_quat(&w2c),
            tvec: t,
            camera_id: cam_id,
            name,
        });
    }
    model.points = points
        .iter()
        .enumerate()
        .map(|(i, p)| Point { id: i as u64 + 1, xyz: back(*p), error: 0.0, image_ids: Vec::new() })
        .collect();
    Ok(model)
}

#[cfg(test)]
mod tests;
