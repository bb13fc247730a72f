//! Writes COLMAP models, binary or text (for `ngp convert --to colmap` and
//! the tests). Images are written without 2D points and points with empty
//! tracks: what ngp reads of a model, not a full reconstruction. Each file
//! is written to a temporary name beside it and renamed into place.

use std::fmt::Write as _;
use std::path::Path;

use super::model::Model;
use crate::error::{NgpError, Result};

/// Which of COLMAP's two encodings to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// `cameras.bin`, `images.bin`, `points3D.bin`.
    Binary,
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
}

/// Writes `model` into the folder `dir` (created) in `encoding`.
pub fn write_model(dir: &Path, model: &Model, encoding: Encoding) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| NgpError::io(dir, e))?;
    let files = match encoding {
        Encoding::Binary => [
            ("cameras.bin", cameras_bin(model)),
            ("images.bin", images_bin(model)),
            ("points3D.bin", points_bin(model)),
        ],
        Encoding::Text => [
            ("cameras.txt", cameras_txt(model).into_bytes()),
            ("images.txt", images_txt(model).into_bytes()),
            ("points3D.txt", points_txt(model).into_bytes()),
        ],
    };
    for (name, bytes) in files {
        write_atomic(&dir.join(name), &bytes)?;
    }
    Ok(())
}

/// Writes `bytes` to `.NAME.tmp` beside `path`, then renames it to `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, bytes).map_err(|e| NgpError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        NgpError::io(path, e)
    })
}

fn cameras_bin(m: &Model) -> Vec<u8> {
    let mut b = (m.cameras.len() as u64).to_le_bytes().to_vec();
    for c in &m.cameras {
        b.extend(c.id.to_le_bytes());
        b.extend(c.model.id().to_le_bytes());
        b.extend(c.width.to_le_bytes());
        b.extend(c.height.to_le_bytes());
        c.params.iter().for_each(|p| b.extend(p.to_le_bytes()));
    }
    b
}

fn images_bin(m: &Model) -> Vec<u8> {
    let mut b = (m.images.len() as u64).to_le_bytes().to_vec();
    for im in &m.images {
        b.extend(im.id.to_le_bytes());
        im.qvec.iter().chain(&im.tvec).for_each(|x| b.extend(x.to_le_bytes()));
        b.extend(im.camera_id.to_le_bytes());
        b.extend(im.name.as_bytes());
        b.push(0);
        b.extend(0u64.to_le_bytes());
    }
    b
}

fn points_bin(m: &Model) -> Vec<u8> {
    let mut b = (m.points.len() as u64).to_le_bytes().to_vec();
    for p in &m.points {
        b.extend(p.id.to_le_bytes());
        p.xyz.iter().for_each(|x| b.extend(x.to_le_bytes()));
        b.extend([128u8; 3]);
        b.extend(p.error.to_le_bytes());
        b.extend((p.image_ids.len() as u64).to_le_bytes());
        for id in &p.image_ids {
            b.extend(id.to_le_bytes());
            b.extend(0i32.to_le_bytes());
        }
    }
    b
}

fn cameras_txt(m: &Model) -> String {
    let mut s = format!("# Camera list with one line of data per camera:\n# Number of cameras: {}\n", m.cameras.len());
    for c in &m.cameras {
        let _ = write!(s, "{} {} {} {}", c.id, c.model.name(), c.width, c.height);
        c.params.iter().for_each(|p| {
            let _ = write!(s, " {p:?}");
        });
        s.push('\n');
    }
    s
}

fn images_txt(m: &Model) -> String {
    let mut s = format!("# Image list with two lines of data per image:\n# Number of images: {}\n", m.images.len());
    for im in &m.images {
        let [qw, qx, qy, qz] = im.qvec;
        let [tx, ty, tz] = im.tvec;
        let _ =
            writeln!(s, "{} {qw:?} {qx:?} {qy:?} {qz:?} {tx:?} {ty:?} {tz:?} {} {}\n", im.id, im.camera_id, im.name);
    }
    s
}

fn points_txt(m: &Model) -> String {
    let mut s = format!("# 3D point list with one line of data per point:\n# Number of points: {}\n", m.points.len());
    for p in &m.points {
        let [x, y, z] = p.xyz;
        let _ = write!(s, "{} {x:?} {y:?} {z:?} 128 128 128 {:?}", p.id, p.error);
        p.image_ids.iter().for_each(|id| {
            let _ = write!(s, " {id} 0");
        });
        s.push('\n');
    }
    s
}
