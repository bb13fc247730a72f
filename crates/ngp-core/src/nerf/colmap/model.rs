//! COLMAP's reconstruction, as its files hold it: cameras (models and
//! parameters), registered images (world-to-camera poses) and 3D points.

use crate::nerf::scene::{Intrinsics, LensModel};

/// The camera models ngp reads. The others COLMAP knows are refused by name
/// ([`UNSUPPORTED_MODELS`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    /// `f, cx, cy`.
    SimplePinhole,
    /// `fx, fy, cx, cy`.
    Pinhole,
    /// `f, cx, cy, k`.
    SimpleRadial,
    /// `f, cx, cy, k1, k2`.
    Radial,
    /// `fx, fy, cx, cy, k1, k2, p1, p2`.
    Opencv,
    /// `fx, fy, cx, cy, k1, k2, k3, k4` (equidistant fisheye).
    OpencvFisheye,
}

/// The camera models COLMAP has that ngp does not undistort: (id, name,
/// parameter count).
pub const UNSUPPORTED_MODELS: [(i32, &str, usize); 5] = [
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
];

/// The supported models, in COLMAP's id order (id = index).
const MODELS: [CameraModel; 6] = [
    CameraModel::SimplePinhole,
    CameraModel::Pinhole,
    CameraModel::SimpleRadial,
    CameraModel::Radial,
    CameraModel::Opencv,
    CameraModel::OpencvFisheye,
];

/// The largest image side a camera may have, in pixels.
pub const MAX_SIDE: u64 = 65536;

impl CameraModel {
    /// COLMAP's model id.
    pub fn id(self) -> i32 {
        MODELS.iter().position(|m| *m == self).expect("listed") as i32
    }

    /// COLMAP's model name.
    pub fn name(self) -> &'static str {
        match self {
            Self::SimplePinhole => "SIMPLE_PINHOLE",
            Self::Pinhole => "PINHOLE",
            Self::SimpleRadial => "SIMPLE_RADIAL",
            Self::Radial => "RADIAL",
            Self::Opencv => "OPENCV",
            Self::OpencvFisheye => "OPENCV_FISHEYE",
        }
    }

    /// How many parameters the model has.
    pub fn n_params(self) -> usize {
        match self {
            Self::SimplePinhole => 3,
            Self::Pinhole | Self::SimpleRadial => 4,
            Self::Radial => 5,
            Self::Opencv | Self::OpencvFisheye => 8,
        }
    }

    /// The model with COLMAP id `id`; an error naming an unsupported one.
    pub fn from_id(id: i32) -> Result<Self, String> {
        if let Some(m) = usize::try_from(id).ok().and_then(|i| MODELS.get(i)) {
            return Ok(*m);
        }
        match UNSUPPORTED_MODELS.iter().find(|u| u.0 == id) {
            Some((_, name, _)) => Err(unsupported(name)),
            None => Err(format!("unknown camera model id {id} (COLMAP's are 0..=10)")),
        }
    }

    /// The model COLMAP names `name`; an error naming an unsupported one.
    pub fn from_name(name: &str) -> Result<Self, String> {
        if let Some(m) = MODELS.iter().find(|m| m.name() == name) {
            return Ok(*m);
        }
        match UNSUPPORTED_MODELS.iter().find(|u| u.1 == name) {
            Some(_) => Err(unsupported(name)),
            None => Err(format!("unknown camera model {name:?}")),
        }
    }
}

fn unsupported(name: &str) -> String {
    format!(
        "camera model {name} is not supported (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE); \
         undistort the images with `colmap image_undistorter` first"
    )
}

/// One COLMAP camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// COLMAP's camera id.
    pub id: i32,
    /// Its model.
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// The model's parameters, in COLMAP's order.
    pub params: Vec<f64>,
}

impl Camera {
    /// The camera as ngp's intrinsics; an error for a size out of
    /// 1..=65536, a parameter that is not finite, or a focal length that is
    /// not positive.
    pub fn intrinsics(&self) -> Result<Intrinsics, String> {
        if !(1..=MAX_SIDE).contains(&self.width) || !(1..=MAX_SIDE).contains(&self.height) {
            return Err(format!("size {}x{} is out of 1..={MAX_SIDE} pixels a side", self.width, self.height));
        }
        if self.params.len() != self.model.n_params() {
            return Err(format!(
                "{} needs {} parameters, got {}",
                self.model.name(),
                self.model.n_params(),
                self.params.len()
            ));
        }
        if let Some(x) = self.params.iter().find(|x| !(x.is_finite() && (**x as f32).is_finite())) {
            return Err(format!("parameter {x} is not a finite number"));
        }
        let p: Vec<f32> = self.params.iter().map(|&x| x as f32).collect();
        let mut k = Intrinsics::pinhole(self.width as u32, self.height as u32, p[0]);
        use CameraModel::*;
        match self.model {
            SimplePinhole | SimpleRadial | Radial => (k.cx, k.cy) = (p[1], p[2]),
            Pinhole | Opencv | OpencvFisheye => (k.fy, k.cx, k.cy) = (p[1], p[2], p[3]),
        }
        match self.model {
            SimplePinhole | Pinhole => {}
            SimpleRadial => k.k1 = p[3],
            Radial => (k.k1, k.k2) = (p[3], p[4]),
            Opencv => (k.k1, k.k2, k.p1, k.p2) = (p[4], p[5], p[6], p[7]),
            OpencvFisheye => (k.k1, k.k2, k.k3, k.k4, k.lens) = (p[4], p[5], p[6], p[7], LensModel::Fisheye),
        }
        if !(k.fx > 0.0 && k.fy > 0.0) {
            return Err(format!("focal lengths must be positive, got {}, {}", k.fx, k.fy));
        }
        Ok(k)
    }

    /// The COLMAP camera of ngp intrinsics: OPENCV_FISHEYE for a fisheye,
    /// else OPENCV (`k3 k4` must be 0: COLMAP's OPENCV has no more terms).
    pub fn from_intrinsics(id: i32, k: &Intrinsics) -> Result<Self, String> {
        let (model, d) = match k.lens {
            LensModel::Fisheye => (CameraModel::OpencvFisheye, [k.k1, k.k2, k.k3, k.k4]),
            LensModel::RadialTangential if k.k3 == 0.0 && k.k4 == 0.0 => {
                (CameraModel::Opencv, [k.k1, k.k2, k.p1, k.p2])
            }
            LensModel::RadialTangential => return Err("COLMAP's OPENCV model has no k3, k4 terms".into()),
        };
        let params = [k.fx, k.fy, k.cx, k.cy].into_iter().chain(d).map(|x| x as f64).collect();
        Ok(Self { id, model, width: k.width as u64, height: k.height as u64, params })
    }
}

/// One registered image: its world-to-camera pose (OpenCV axes: x right,
/// y down, z forward) and its camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// COLMAP's image id.
    pub id: i32,
    /// World-to-camera rotation as a quaternion `qw qx qy qz`.
    pub qvec: [f64; 4],
    /// World-to-camera translation.
    pub tvec: [f64; 3],
    /// Its camera's id.
    pub camera_id: i32,
    /// The file name, relative to the images folder.
    pub name: String,
}

/// One 3D point (what ngp uses of it: its id, position, reprojection error
/// and track's images).
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// COLMAP's point id.
    pub id: u64,
    /// World position.
    pub xyz: [f64; 3],
    /// COLMAP's mean reprojection error of the point over its track, in
    /// pixels (0 where a writer had none, as `ngp convert`'s lattice).
    pub error: f64,
    /// The ids of the images that see it (its track), repeats allowed.
    pub image_ids: Vec<i32>,
}

/// A COLMAP model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Model {
    /// The cameras, in file order.
    pub cameras: Vec<Camera>,
    /// The registered images, in file order.
    pub images: Vec<Image>,
    /// The 3D points, in file order.
    pub points: Vec<Point>,
}

/// The rotation matrix of a unit quaternion `qw qx qy qz` (COLMAP's
/// `qvec2rotmat`); the quaternion is normalised first. An error for a zero
/// or non-finite one.
pub fn quat_to_rotation(q: [f64; 4]) -> Result<[[f64; 3]; 3], String> {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !(n.is_finite() && n > 1e-12) {
        return Err(format!("quaternion {q:?} is not a rotation (zero or not finite)"));
    }
    let [w, x, y, z] = q.map(|c| c / n);
    Ok([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])
}

/// The unit quaternion `qw qx qy qz` (qw >= 0) of a rotation matrix.
pub fn rotation_to_quat(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    };
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|c| sign * c / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_ids_names_and_refusals() {
        for m in MODELS {
            assert_eq!(CameraModel::from_id(m.id()), Ok(m));
            assert_eq!(CameraModel::from_name(m.name()), Ok(m));
        }
        assert!(CameraModel::from_id(7).unwrap_err().contains("camera model FOV is not supported"));
        assert!(CameraModel::from_name("THIN_PRISM_FISHEYE").unwrap_err().contains("THIN_PRISM_FISHEYE is not"));
        assert!(CameraModel::from_id(42).unwrap_err().contains("unknown camera model id 42"));
        let c = Camera { id: 1, model: CameraModel::Pinhole, width: 4, height: 3, params: vec![0.0, 2.0, 2.0, 1.5] };
        assert!(c.intrinsics().unwrap_err().contains("focal lengths must be positive"));
        let c = Camera { params: vec![f64::NAN, 2.0, 2.0, 1.5], ..c };
        assert!(c.intrinsics().unwrap_err().contains("NaN is not a finite number"));
    }

    #[test]
    fn quaternions_round_trip() {
        for q in [[1.0, 0.0, 0.0, 0.0], [0.1, 0.7, -0.3, 0.2], [0.0, 0.0, 1.0, 0.0], [0.02, -0.9, 0.1, 0.4]] {
            let r = quat_to_rotation(q).unwrap();
            let q2 = rotation_to_quat(&r);
            let r2 = quat_to_rotation(q2).unwrap();
            for i in 0..3 {
                for j in 0..3 {
                    assert!((r[i][j] - r2[i][j]).abs() < 1e-12);
                }
            }
        }
        assert!(quat_to_rotation([0.0; 4]).is_err());
    }
}
