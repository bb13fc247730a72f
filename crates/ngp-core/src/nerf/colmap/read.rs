//! COLMAP's model files, binary (`.bin`, little-endian) and text (`.txt`),
//! read as COLMAP's `read_write_model.py` does. Every count is checked
//! against the bytes left before anything is allocated, and every error
//! names the file and the record.

use std::path::Path;

use super::model::{Camera, CameraModel, Image, Point};
use crate::error::{NgpError, Result};

/// Bytes of a camera record before its parameters: id, model, width, height.
const CAMERA_HEAD: usize = 4 + 4 + 8 + 8;
/// Bytes of an image record before its name: id, qvec, tvec, camera id.
const IMAGE_HEAD: usize = 4 + 8 * 4 + 8 * 3 + 4;
/// Bytes of one 2D point of an image: x, y, point3D id.
const POINT2D: usize = 8 + 8 + 8;
/// Bytes of a 3D point record before its track: id, xyz, rgb, error, track length.
const POINT3D_HEAD: usize = 8 + 8 * 3 + 3 + 8 + 8;
/// Bytes of one track element: image id, point2D index.
const TRACK_ELEM: usize = 4 + 4;
/// The longest image name read (bytes).
const MAX_NAME: usize = 4096;

/// A little-endian cursor over a file's bytes that names the file in its errors.
struct Bin<'a> {
    data: &'a [u8],
    pos: usize,
    file: &'a Path,
}

impl<'a> Bin<'a> {
    fn err(&self, what: &str, reason: String) -> NgpError {
        NgpError::Config { path: self.file.into(), reason: format!("{what}: {reason}") }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        if self.data.len() - self.pos < n {
            return Err(self.err(
                what,
                format!("truncated: needs {n} more bytes at offset {}, the file has {}", self.pos, self.data.len()),
            ));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u64(&mut self, what: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }

    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }

    fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }

    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N]> {
        let mut v = [0.0; N];
        for x in &mut v {
            *x = self.f64(what)?;
        }
        Ok(v)
    }

    /// A count of records of at least `min_bytes` each, refused when the
    /// file is too short to hold them.
    fn count(&mut self, min_bytes: usize, what: &str) -> Result<usize> {
        let n = self.u64(what)?;
        let left = (self.data.len() - self.pos) as u64;
        if n.checked_mul(min_bytes as u64).is_none_or(|b| b > left) {
            return Err(self.err(
                what,
                format!("{n} records of at least {min_bytes} bytes do not fit in the {left} bytes left (truncated?)"),
            ));
        }
        Ok(n as usize)
    }

    fn skip(&mut self, n: usize, size: usize, what: &str) -> Result<()> {
        let bytes = n.checked_mul(size).ok_or_else(|| self.err(what, "count overflows".into()))?;
        self.take(bytes, what).map(|_| ())
    }

    fn name(&mut self, what: &str) -> Result<String> {
        let rest = &self.data[self.pos..];
        let end =
            rest.iter().take(MAX_NAME + 1).position(|&b| b == 0).ok_or_else(|| {
                self.err(what, format!("no NUL-terminated name within {MAX_NAME} bytes (truncated?)"))
            })?;
        let s = std::str::from_utf8(&rest[..end]).map_err(|_| self.err(what, "the name is not UTF-8".into()))?;
        self.pos += end + 1;
        Ok(s.to_string())
    }

    fn finish(&self) -> Result<()> {
        match self.data.len() - self.pos {
            0 => Ok(()),
            n => Err(self.err("end of file", format!("{n} trailing bytes after the last record"))),
        }
    }
}

/// Reads `cameras.bin`.
pub fn cameras_bin(data: &[u8], file: &Path) -> Result<Vec<Camera>> {
    let mut b = Bin { data, pos: 0, file };
    let n = b.count(CAMERA_HEAD, "camera count")?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let what = format!("camera record {i}");
        let id = b.i32(&what)?;
        let what = format!("camera {id} (record {i})");
        let model = CameraModel::from_id(b.i32(&what)?).map_err(|m| b.err(&what, m))?;
        let (width, height) = (b.u64(&what)?, b.u64(&what)?);
        let params = (0..model.n_params()).map(|_| b.f64(&what)).collect::<Result<Vec<_>>>()?;
        out.push(Camera { id, model, width, height, params });
    }
    b.finish()?;
    Ok(out)
}

/// Reads `images.bin` (the 2D points are checked for length and skipped).
pub fn images_bin(data: &[u8], file: &Path) -> Result<Vec<Image>> {
    let mut b = Bin { data, pos: 0, file };
    let n = b.count(IMAGE_HEAD + 1 + 8, "image count")?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let what = format!("image record {i}");
        let id = b.i32(&what)?;
        let what = format!("image {id} (record {i})");
        let qvec = b.f64s::<4>(&what)?;
        let tvec = b.f64s::<3>(&what)?;
        let camera_id = b.i32(&what)?;
        let name = b.name(&what)?;
        let what = format!("image {id} ({name})");
        let n2d = b.count(POINT2D, &what)?;
        b.skip(n2d, POINT2D, &what)?;
        out.push(Image { id, qvec, tvec, camera_id, name });
    }
    b.finish()?;
    Ok(out)
}

/// Reads `points3D.bin`.
pub fn points_bin(data: &[u8], file: &Path) -> Result<Vec<Point>> {
    let mut b = Bin { data, pos: 0, file };
    let n = b.count(POINT3D_HEAD, "point count")?;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let what = format!("point record {i}");
        let id = b.u64(&what)?;
        let what = format!("point {id} (record {i})");
        let xyz = b.f64s::<3>(&what)?;
        b.take(3, &what)?;
        let error = b.f64(&what)?;
        let len = b.count(TRACK_ELEM, &what)?;
        let mut image_ids = Vec::with_capacity(len);
        for _ in 0..len {
            image_ids.push(b.i32(&what)?);
            b.i32(&what)?;
        }
        out.push(Point { id, xyz, error, image_ids });
    }
    b.finish()?;
    Ok(out)
}

/// The non-comment lines of a text model file, with their line numbers
/// (1-based); blank lines are kept (images.txt's empty point lists).
fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.starts_with('#'))
}

fn text_err(file: &Path, line: usize, reason: String) -> NgpError {
    NgpError::Config { path: file.into(), reason: format!("line {line}: {reason}") }
}

fn parse<T: std::str::FromStr>(s: &str, what: &str) -> std::result::Result<T, String> {
    s.parse().map_err(|_| format!("{what} {s:?} is not a number"))
}

/// Reads `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`.
pub fn cameras_txt(text: &str, file: &Path) -> Result<Vec<Camera>> {
    let mut out = Vec::new();
    for (ln, l) in lines(text).filter(|(_, l)| !l.is_empty()) {
        let e: Vec<&str> = l.split_whitespace().collect();
        let cam = || -> std::result::Result<Camera, String> {
            if e.len() < 4 {
                return Err("a camera needs CAMERA_ID MODEL WIDTH HEIGHT PARAMS...".into());
            }
            let id = parse(e[0], "camera id")?;
            let model = CameraModel::from_name(e[1]).map_err(|m| format!("camera {id}: {m}"))?;
            let params = e[4..].iter().map(|p| parse(p, "parameter")).collect::<std::result::Result<Vec<f64>, _>>()?;
            if params.len() != model.n_params() {
                return Err(format!(
                    "camera {id}: {} needs {} parameters, got {}",
                    e[1],
                    model.n_params(),
                    params.len()
                ));
            }
            Ok(Camera { id, model, width: parse(e[2], "width")?, height: parse(e[3], "height")?, params })
        };
        out.push(cam().map_err(|m| text_err(file, ln, m))?);
    }
    Ok(out)
}

/// Reads `images.txt`: per image a line `IMAGE_ID QW QX QY QZ TX TY TZ
/// CAMERA_ID NAME`, then a line of 2D points (`X Y POINT3D_ID` triples, may
/// be empty).
pub fn images_txt(text: &str, file: &Path) -> Result<Vec<Image>> {
    let mut out = Vec::new();
    let mut it = lines(text);
    while let Some((ln, l)) = it.next() {
        if l.is_empty() {
            continue;
        }
        let e: Vec<&str> = l.split_whitespace().collect();
        let img = || -> std::result::Result<Image, String> {
            if e.len() < 10 {
                return Err("an image needs IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME".into());
            }
            let f = |i: usize| parse::<f64>(e[i], "pose value");
            Ok(Image {
                id: parse(e[0], "image id")?,
                qvec: [f(1)?, f(2)?, f(3)?, f(4)?],
                tvec: [f(5)?, f(6)?, f(7)?],
                camera_id: parse(e[8], "camera id")?,
                name: e[9..].join(" "),
            })
        };
        let img = img().map_err(|m| text_err(file, ln, m))?;
        if let Some((ln2, pts)) = it.next()
            && !pts.split_whitespace().count().is_multiple_of(3)
        {
            let m = format!("image {} ({}): the 2D points are not X Y POINT3D_ID triples", img.id, img.name);
            return Err(text_err(file, ln2, m));
        }
        out.push(img);
    }
    Ok(out)
}

/// Reads `points3D.txt`: `POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...`.
pub fn points_txt(text: &str, file: &Path) -> Result<Vec<Point>> {
    let mut out = Vec::new();
    for (ln, l) in lines(text).filter(|(_, l)| !l.is_empty()) {
        let e: Vec<&str> = l.split_whitespace().collect();
        let pt = || -> std::result::Result<Point, String> {
            if e.len() < 8 || !(e.len() - 8).is_multiple_of(2) {
                return Err("a point needs POINT3D_ID X Y Z R G B ERROR and (IMAGE_ID POINT2D_IDX) pairs".into());
            }
            let id = parse(e[0], "point id")?;
            let f = |i: usize| parse::<f64>(e[i], "coordinate").map_err(|m| format!("point {id}: {m}"));
            let image_ids =
                e[8..].iter().step_by(2).map(|s| parse(s, "image id")).collect::<std::result::Result<_, _>>()?;
            let error = parse::<f64>(e[7], "reprojection error").map_err(|m| format!("point {id}: {m}"))?;
            Ok(Point { id, xyz: [f(1)?, f(2)?, f(3)?], error, image_ids })
        };
        out.push(pt().map_err(|m| text_err(file, ln, m))?);
    }
    Ok(out)
}
