use super::normalize::{Mat3, c2w_opengl, w2c_opencv};
use super::write::{Encoding, write_model};
use super::*;
use crate::nerf::scene::{LensModel, holds_out};

const W: u32 = 8;
const H: u32 = 6;

/// Known cameras: `n` on a tilted ring around (1, -2, 0.5), looking at it,
/// world up -y (as COLMAP's often is), in OpenGL camera-to-world.
fn known_poses(n: usize) -> Vec<(Mat3, [f64; 3])> {
    let centre = [1.0, -2.0, 0.5];
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            let back = [a.cos() * 0.9, -0.43589, a.sin() * 0.9];
            let world_up = [0.0, -1.0, 0.0];
            let cross = |u: [f64; 3], v: [f64; 3]| {
                [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
            };
            let right = cross(world_up, back);
            let rn = (right[0] * right[0] + right[1] * right[1] + right[2] * right[2]).sqrt();
            let right = right.map(|x| x / rn);
            let up = cross(back, right);
            let rot = [0, 1, 2].map(|r| [right[r], up[r], back[r]]);
            (rot, [0, 1, 2].map(|k| centre[k] + 3.0 * back[k]))
        })
        .collect()
}

fn cameras() -> Vec<Camera> {
    let cam =
        |id, model, params: &[f64]| Camera { id, model, width: W as u64, height: H as u64, params: params.to_vec() };
    vec![
        cam(1, CameraModel::Opencv, &[7.0, 7.5, 4.1, 2.9, 0.05, -0.02, 0.001, -0.002]),
        cam(2, CameraModel::OpencvFisheye, &[6.0, 6.2, 4.0, 3.0, 0.03, -0.01, 0.002, -0.001]),
        cam(3, CameraModel::SimpleRadial, &[6.5, 4.0, 3.0, 0.04]),
        cam(4, CameraModel::SimplePinhole, &[6.5, 4.0, 3.0]),
    ]
}

fn known_model(n: usize) -> Model {
    let images = known_poses(n)
        .iter()
        .enumerate()
        .map(|(i, (rot, c))| {
            let (r, t) = w2c_opencv(rot, *c);
            // Ids out of name order: the loader sorts by name.
            Image {
                id: (n - i) as i32 * 3,
                qvec: model::rotation_to_quat(&r),
                tvec: t,
                camera_id: (i % 4) as i32 + 1,
                name: format!("im_{i:02}.png"),
            }
        })
        .collect();
    let points = (0..27)
        .map(|i| Point {
            id: i + 1,
            xyz: [1.0 + (i % 3) as f64 - 1.0, -2.0 + (i / 3 % 3) as f64 - 1.0, 0.5 + (i / 9) as f64 - 1.0],
            error: 0.25 * i as f64,
            image_ids: vec![3, 6],
        })
        .collect();
    Model { cameras: cameras(), images, points }
}

fn write_scene(dir: &Path, model: &Model, enc: Encoding) {
    write_model(&dir.join("sparse/0"), model, enc).unwrap();
    std::fs::create_dir_all(dir.join("images")).unwrap();
    for im in &model.images {
        image::RgbImage::from_pixel(W, H, image::Rgb([10, 200, 30])).save(dir.join("images").join(&im.name)).unwrap();
    }
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() < 1e-5, "{what}: {a} vs {b}");
}

#[test]
fn binary_and_text_models_load_the_known_cameras() {
    let n = 9;
    for enc in [Encoding::Binary, Encoding::Text] {
        let d = tempfile::tempdir().unwrap();
        write_scene(d.path(), &known_model(n), enc);
        assert_eq!(crate::nerf::scene::detect(d.path()).unwrap(), SceneFormat::Colmap);
        let s = Scene::open(d.path(), "all", &LoadOptions::default()).unwrap();
        assert_eq!((s.frames.len(), s.images.len(), s.format), (n, n, SceneFormat::Colmap));
        // The loader's similarity: p' = rotation * p * scale + offset.
        let rot = s.rotation.map(|r| r.map(f64::from));
        for (i, (want_r, want_c)) in known_poses(n).iter().enumerate() {
            let f = &s.frames[i];
            assert_eq!(f.name, format!("im_{i:02}.png"), "name order");
            for r in 0..3 {
                let c = (0..3).map(|k| rot[r][k] * want_c[k]).sum::<f64>() * s.scale as f64 + s.offset[r] as f64;
                close(f.c2w[r][3] as f64, c, "centre");
                for col in 0..3 {
                    let m = (0..3).map(|k| rot[r][k] * want_r[k][col]).sum::<f64>();
                    close(f.c2w[r][col] as f64, m, "rotation");
                }
            }
            let cam = &cameras()[i % 4];
            let k = f.intrinsics;
            assert_eq!((k.width, k.height), (W, H));
            close(k.fx as f64, cam.params[0], "fx");
            close(k.cx as f64, cam.params[if cam.model.n_params() == 8 { 2 } else { 1 }], "cx");
            assert_eq!(k.lens == LensModel::Fisheye, cam.model == CameraModel::OpencvFisheye);
        }
        // The up direction: the cameras' mean up (world -y) becomes +z.
        close((0..3).map(|k| rot[2][k] * [0.0, -1.0, 0.0][k]).sum(), 1.0, "up");
    }
}

#[test]
fn the_hold_out_rule_splits_every_eighth_image() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), &known_model(17), Encoding::Binary);
    let load = |split| Scene::open(d.path(), split, &LoadOptions::default());
    let test = load("test").unwrap();
    let names: Vec<&str> = test.frames.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["im_00.png", "im_08.png", "im_16.png"]);
    assert_eq!(load("train").unwrap().frames.len(), 14);
    assert!(load("bogus").unwrap_err().to_string().contains("unknown split \"bogus\""));
    assert!(holds_out("train", 3).unwrap() && !holds_out("train", 8).unwrap());
}

#[test]
fn downscaled_folders_scale_the_intrinsics() {
    let d = tempfile::tempdir().unwrap();
    let model = known_model(4);
    write_scene(d.path(), &model, Encoding::Binary);
    std::fs::create_dir_all(d.path().join("images_2")).unwrap();
    for im in &model.images {
        image::RgbImage::new(W / 2, H / 2).save(d.path().join("images_2").join(&im.name)).unwrap();
    }
    let s = Scene::open(d.path(), "all", &LoadOptions { downscale: 2, ..Default::default() }).unwrap();
    let k = s.frames[0].intrinsics;
    assert_eq!((k.width, k.height), (W / 2, H / 2));
    close(k.fx as f64, 3.5, "fx halved");
    let e = Scene::open(d.path(), "all", &LoadOptions { downscale: 4, ..Default::default() }).unwrap_err().to_string();
    assert!(e.contains("images_4") && e.contains("missing image"), "{e}");
}

fn load_err(dir: &Path) -> String {
    Scene::open(dir, "all", &LoadOptions::default()).map(|_| ()).unwrap_err().to_string()
}

#[test]
fn bad_models_are_one_clear_error() {
    let d = tempfile::tempdir().unwrap();
    let good = known_model(4);
    let with = |f: &dyn Fn(&mut Model)| {
        let mut m = good.clone();
        f(&mut m);
        write_scene(d.path(), &m, Encoding::Binary);
        load_err(d.path())
    };
    type Edit = Box<dyn Fn(&mut Model)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|m| m.points.clear()), "points3D.bin: the model has no 3D points"),
        (
            Box::new(|m| m.cameras[0].params[0] = 0.0),
            "cameras.bin: camera 1 (record 0): focal lengths must be positive",
        ),
        (Box::new(|m| m.cameras[1].params[2] = f64::NAN), "camera 2 (record 1): parameter NaN is not a finite number"),
        (Box::new(|m| m.images[1].name = m.images[0].name.clone()), "appears twice"),
        (Box::new(|m| m.images[2].camera_id = 99), "images.bin: image 6 (im_02.png): camera 99 is not in"),
        (Box::new(|m| m.images[0].qvec = [0.0; 4]), "image 12 (im_00.png): has no pose"),
        (
            Box::new(|m| m.points[3].image_ids = vec![5]),
            "points3D.bin: point 4: its track names image 5, which is not in the model",
        ),
        (Box::new(|m| m.images[3].name = "../x.png".into()), "must be a relative path"),
    ];
    for (f, want) in cases {
        let e = with(&*f);
        assert!(e.contains(want), "want {want:?}, got {e}");
    }
    // A missing image: the transforms loader's error, and its --skip-missing-images.
    write_scene(d.path(), &good, Encoding::Binary);
    std::fs::remove_file(d.path().join("images/im_01.png")).unwrap();
    let e = load_err(d.path());
    assert!(e.contains("images.bin: frame 1 (im_01.png)") && e.contains("missing image"), "{e}");
    let s = Scene::open(d.path(), "all", &LoadOptions { skip_missing_images: true, ..Default::default() }).unwrap();
    assert_eq!(s.frames.len(), 3);
}

#[test]
fn unsupported_camera_models_are_named() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), &known_model(4), Encoding::Text);
    let cams = d.path().join("sparse/0/cameras.txt");
    std::fs::write(&cams, "# c\n1 FOV 8 6 5 5 4 3 0.1\n").unwrap();
    let e = load_err(d.path());
    assert!(e.contains("cameras.txt: line 2: camera 1: camera model FOV is not supported"), "{e}");
    // Binary: model id 10.
    write_scene(d.path(), &known_model(4), Encoding::Binary);
    let f = d.path().join("sparse/0/cameras.bin");
    let mut b = std::fs::read(&f).unwrap();
    b[12..16].copy_from_slice(&10i32.to_le_bytes());
    std::fs::write(&f, &b).unwrap();
    let e = load_err(d.path());
    assert!(e.contains("cameras.bin: camera 1 (record 0): camera model THIN_PRISM_FISHEYE is not supported"), "{e}");
    b[12..16].copy_from_slice(&77i32.to_le_bytes());
    std::fs::write(&f, &b).unwrap();
    assert!(load_err(d.path()).contains("unknown camera model id 77"));
}

/// Every truncation and a sweep of corrupted bytes of each binary file:
/// an error naming the file, never a panic or a huge allocation.
#[test]
fn truncated_and_corrupted_binary_files_are_refused() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), &known_model(4), Encoding::Binary);
    let m = d.path().join("sparse/0");
    type Reader = fn(&[u8], &Path) -> Result<usize>;
    let readers: [(&str, Reader); 3] = [
        ("cameras.bin", |b, p| read::cameras_bin(b, p).map(|v| v.len())),
        ("images.bin", |b, p| read::images_bin(b, p).map(|v| v.len())),
        ("points3D.bin", |b, p| read::points_bin(b, p).map(|v| v.len())),
    ];
    for (name, read) in readers {
        let path = m.join(name);
        let bytes = std::fs::read(&path).unwrap();
        assert!(read(&bytes, &path).is_ok());
        for cut in 0..bytes.len() {
            let e = read(&bytes[..cut], &path).unwrap_err().to_string();
            assert!(e.contains(name), "{name} cut at {cut}: {e}");
        }
        for at in 0..bytes.len() {
            for v in [0xff, 0x7f, 0x00] {
                let mut b = bytes.clone();
                b[at] = v;
                let _ = read(&b, &path);
            }
        }
        // A hostile count: refused before allocating.
        let mut b = bytes.clone();
        b[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(read(&b, &path).unwrap_err().to_string().contains("do not fit"), "{name}");
    }
    // Trailing bytes are an error too.
    let path = m.join("cameras.bin");
    let mut b = std::fs::read(&path).unwrap();
    b.push(0);
    assert!(read::cameras_bin(&b, &path).unwrap_err().to_string().contains("1 trailing bytes"));
}

#[test]
fn a_scene_converts_to_a_model_and_back() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), &known_model(6), Encoding::Binary);
    let s = Scene::open(d.path(), "all", &LoadOptions::default()).unwrap();
    let model = model_of_scene(&s, &[[0.5, 0.5, 0.5]]).unwrap();
    for (a, b) in model.images.iter().zip(known_model(6).images.iter()) {
        let (ra, ca) = c2w_opengl(&model::quat_to_rotation(a.qvec).unwrap(), a.tvec);
        let (rb, cb) = c2w_opengl(&model::quat_to_rotation(b.qvec).unwrap(), b.tvec);
        for i in 0..3 {
            close(ca[i], cb[i], "centre");
            (0..3).for_each(|j| close(ra[i][j], rb[i][j], "rotation"));
        }
    }
    assert_eq!(model.cameras.len(), 4, "one camera per distinct intrinsics");
}

/// The known model's points hug its focus (a cube of 1 holds them) but its
/// cameras, 4 x 0.33 from it, need a cube of 4: the loader takes 4 and says
/// why; `--aabb-scale` overrides both.
#[test]
fn the_bound_holds_the_cameras_when_the_points_hug_the_object() {
    let d = tempfile::tempdir().unwrap();
    write_scene(d.path(), &known_model(9), Encoding::Binary);
    let s = Scene::open(d.path(), "all", &LoadOptions::default()).unwrap();
    assert_eq!(s.aabb_bound, Some(crate::nerf::scene::AabbBound { given: 1.0, cameras: 4.0 }));
    assert_eq!(s.aabb_scale, 4.0);
    let half = 0.5 * s.aabb_scale;
    assert!(s.frames.iter().all(|f| (0..3).all(|i| (f.c2w[i][3] - 0.5).abs() <= half)), "every camera inside");
    let o = LoadOptions { aabb_scale: Some(2.0), ..Default::default() };
    let s = Scene::open(d.path(), "all", &o).unwrap();
    assert_eq!((s.aabb_scale, s.aabb_bound), (2.0, None));
}
