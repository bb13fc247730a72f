//! Snapshot format v1 (see docs/FORMATS.md): a versioned, self-describing,
//! checksummed file holding a model's configuration, its flat parameters,
//! the optimiser state and the step.
//!
//! ```text
//! magic        8 bytes   "NGPSNAP\0"
//! version      u32 LE    1
//! header_len   u32 LE    length of the JSON header in bytes
//! header       JSON      {"kind", "config", "step", "n_params", "groups", "has_optimizer", "meta"}
//! params       f32 LE x n_params
//! adam_m       f32 LE x n_params   (if has_optimizer)
//! adam_v       f32 LE x n_params   (if has_optimizer)
//! aux arrays   f32 LE, as listed in the header's "aux" [(name, len)]
//! crc32        u32 LE    CRC-32 (IEEE) of every byte before it
//! ```

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::adam::ParamGroup;
use crate::error::{NgpError, Result};
use crate::image_io::{finish_write, temp_path};

/// The first 8 bytes of every snapshot file.
pub const MAGIC: &[u8; 8] = b"NGPSNAP\0";
/// The format version this crate writes and reads.
pub const VERSION: u32 = 1;

/// The JSON header of a snapshot: what the arrays after it are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotHeader {
    /// The model kind: `"image"`, `"nerf"` or `"sdf"`.
    pub kind: String,
    /// The model's configuration (the kind's config struct as JSON).
    pub config: serde_json::Value,
    /// Training steps the model had taken.
    pub step: u32,
    /// Length of the parameter array (and of each Adam moment).
    pub n_params: usize,
    /// Named parameter ranges (grid, networks).
    pub groups: Vec<ParamGroup>,
    /// Whether Adam's two moments follow the parameters.
    pub has_optimizer: bool,
    /// Kind-specific facts (e.g. the trained image's size).
    #[serde(default)]
    pub meta: serde_json::Value,
    /// Auxiliary f32 arrays after the optimiser state: (name, length).
    #[serde(default)]
    pub aux: Vec<(String, usize)>,
}

/// A model saved to (or read from) a snapshot file: header and arrays.
/// Models convert with their `to_snapshot` and `from_snapshot`.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// What the model is and how its arrays are laid out.
    pub header: SnapshotHeader,
    /// The flat parameter vector (`header.n_params` values).
    pub params: Vec<f32>,
    /// Adam's first and second moments, if saved.
    pub adam: Option<(Vec<f32>, Vec<f32>)>,
    /// Auxiliary arrays (e.g. a NeRF's occupancy grid), as named in the header.
    pub aux: Vec<Vec<f32>>,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Snapshot {
    /// The seconds of training the header's meta records (`train_seconds`,
    /// written by `ngp train`), if any.
    pub fn train_seconds(&self) -> Option<f64> {
        self.header.meta.get("train_seconds").and_then(|v| v.as_f64()).filter(|s| s.is_finite() && *s >= 0.0)
    }

    /// This snapshot with `secs` of training recorded in its meta.
    pub fn with_train_seconds(mut self, secs: f64) -> Self {
        if let Some(m) = self.header.meta.as_object_mut() {
            m.insert("train_seconds".into(), serde_json::json!(secs));
        }
        self
    }

    /// Writes atomically: to a temporary file beside `path`, then renamed.
    /// A model whose parameters or optimiser state hold a NaN or an
    /// infinity (a diverged run) is refused, and `path` is left as it was.
    pub fn save(&self, path: &Path) -> Result<()> {
        if let Some(bad) = self.non_finite() {
            return Err(NgpError::Snapshot { path: path.into(), reason: format!("refusing to write it: {bad}") });
        }
        let n = self.header.n_params;
        assert_eq!(self.params.len(), n);
        assert_eq!(self.header.has_optimizer, self.adam.is_some());
        let header = serde_json::to_vec(&self.header).expect("header serialises");
        let mut buf = Vec::with_capacity(16 + header.len() + n * 12 + 4);
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&VERSION.to_le_bytes());
        buf.extend_from_slice(&(header.len() as u32).to_le_bytes());
        buf.extend_from_slice(&header);
        buf.extend_from_slice(&f32_bytes(&self.params));
        if let Some((m, v)) = &self.adam {
            buf.extend_from_slice(&f32_bytes(m));
            buf.extend_from_slice(&f32_bytes(v));
        }
        assert_eq!(self.aux.len(), self.header.aux.len());
        for (a, (_, len)) in self.aux.iter().zip(&self.header.aux) {
            assert_eq!(a.len(), *len);
            buf.extend_from_slice(&f32_bytes(a));
        }
        let crc = crc32fast::hash(&buf);
        buf.extend_from_slice(&crc.to_le_bytes());
        let tmp = temp_path(path);
        let res = std::fs::File::create(&tmp)
            .and_then(|mut f| {
                f.write_all(&buf)?;
                f.sync_all()
            })
            .map_err(|e| NgpError::io(path, e));
        finish_write(res, &tmp, path)
    }

    /// Reads and checks a snapshot file (signature, version, sizes, CRC);
    /// errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| NgpError::io(path, e))?;
        Self::from_bytes(&bytes).map_err(|reason| NgpError::Snapshot { path: path.into(), reason })
    }

    /// Parses a snapshot from the bytes of a file, checking the signature,
    /// version, header, array sizes and CRC; the error says what was wrong.
    pub fn from_bytes(b: &[u8]) -> std::result::Result<Self, String> {
        if b.len() < 8 || &b[..8] != MAGIC {
            return Err("the file does not start with the ngp snapshot signature".into());
        }
        if b.len() < 16 {
            return Err(format!("truncated: {} bytes, shorter than the fixed header", b.len()));
        }
        let version = u32::from_le_bytes(b[8..12].try_into().unwrap());
        if version > VERSION {
            return Err(format!(
                "format version {version} was written by a newer ngp; this build reads version {VERSION}"
            ));
        }
        if version == 0 {
            return Err("format version 0 is not valid".into());
        }
        let hlen = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        if b.len() < 16 + hlen + 4 {
            return Err(format!("truncated: header of {hlen} bytes announced, the file holds {} bytes", b.len()));
        }
        let header: SnapshotHeader =
            serde_json::from_slice(&b[16..16 + hlen]).map_err(|e| format!("malformed header: {e}"))?;
        let n = header.n_params;
        let arrays = if header.has_optimizer { 3 } else { 1 };
        let aux_len = header.aux.iter().try_fold(0usize, |acc, (_, l)| acc.checked_add(*l));
        let expect = 16usize
            .checked_add(hlen)
            .and_then(|x| n.checked_mul(4 * arrays).and_then(|y| x.checked_add(y)))
            .and_then(|x| aux_len?.checked_mul(4).and_then(|y| x.checked_add(y)))
            .and_then(|x| x.checked_add(4))
            .ok_or("header announces an impossible size")?;
        if b.len() != expect {
            return Err(format!(
                "{}: expected {expect} bytes for {n} parameters, the file holds {}",
                if b.len() < expect { "truncated" } else { "trailing data" },
                b.len()
            ));
        }
        let body = &b[..expect - 4];
        let stored = u32::from_le_bytes(b[expect - 4..].try_into().unwrap());
        if crc32fast::hash(body) != stored {
            return Err("checksum mismatch: the file is corrupted".into());
        }
        let read = |k: usize| -> Vec<f32> {
            let s = 16 + hlen + k * n * 4;
            b[s..s + n * 4].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
        };
        let params = read(0);
        let adam = header.has_optimizer.then(|| (read(1), read(2)));
        let mut at = 16 + hlen + arrays * n * 4;
        let mut aux = Vec::with_capacity(header.aux.len());
        for (_, len) in &header.aux {
            aux.push(b[at..at + len * 4].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect());
            at += len * 4;
        }
        for g in &header.groups {
            if g.start > g.end || g.end > n {
                return Err(format!("parameter group {:?} lies outside the {n} parameters", g.name));
            }
        }
        let snap = Self { header, params, adam, aux };
        match snap.non_finite() {
            Some(bad) => Err(bad),
            None => Ok(snap),
        }
    }

    /// Where the parameters or the optimiser state first hold a value that
    /// is not a finite number, if they do.
    pub fn non_finite(&self) -> Option<String> {
        let adam = self.adam.iter().flat_map(|(m, v)| [("Adam moment", m), ("Adam second moment", v)]);
        for (what, v) in std::iter::once(("parameter", &self.params)).chain(adam) {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                let count = v.iter().filter(|x| !x.is_finite()).count();
                return Some(format!("{what} {i} is {} ({count} of {} are not finite numbers)", v[i], v.len()));
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Snapshot {
        Snapshot {
            header: SnapshotHeader {
                kind: "image".into(),
                config: serde_json::json!({"a": 1}),
                step: 42,
                n_params: 5,
                groups: vec![ParamGroup { name: "grid".into(), start: 0, end: 5, is_grid: true }],
                has_optimizer: true,
                meta: serde_json::json!({"width": 3}),
                aux: vec![("grid".into(), 2)],
            },
            params: vec![1.0, -2.0, 3.5, 0.0, 1e-9],
            adam: Some((vec![0.1; 5], vec![0.2; 5])),
            aux: vec![vec![7.0, 8.0]],
        }
    }

    #[test]
    fn non_finite_models_are_neither_written_nor_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.ngp");
        let good = sample();
        good.save(&p).unwrap();
        let before = std::fs::read(&p).unwrap();
        for (array, i) in [(0, 2), (1, 0), (2, 4)] {
            let mut bad = sample();
            let v = match array {
                0 => &mut bad.params,
                1 => &mut bad.adam.as_mut().unwrap().0,
                _ => &mut bad.adam.as_mut().unwrap().1,
            };
            v[i] = if array == 1 { f32::INFINITY } else { f32::NAN };
            let e = bad.save(&p).unwrap_err().to_string();
            assert!(e.contains("s.ngp") && e.contains("refusing") && e.contains(&format!(" {i} is ")), "{e}");
            // The good snapshot is still there, unchanged, and no temporary is left.
            assert_eq!(std::fs::read(&p).unwrap(), before);
            assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
            // A file holding such values (written by hand) is refused on reading.
            let mut bytes = before.clone();
            let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
            let at = 16 + hlen + (array * 5 + i) * 4;
            bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            let body = bytes.len() - 4;
            let crc = crc32fast::hash(&bytes[..body]);
            bytes[body..].copy_from_slice(&crc.to_le_bytes());
            let e = Snapshot::from_bytes(&bytes).unwrap_err();
            assert!(e.contains("not finite"), "{e}");
        }
    }

    #[test]
    fn round_trip_and_every_kind_of_damage() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.ngp");
        let s = sample();
        s.save(&p).unwrap();
        assert_eq!(Snapshot::load(&p).unwrap(), s);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary left");
        let bytes = std::fs::read(&p).unwrap();

        // Truncated anywhere: a clear error, never a panic.
        for cut in [0, 4, 10, 15, 20, bytes.len() / 2, bytes.len() - 1] {
            let e = Snapshot::from_bytes(&bytes[..cut]).unwrap_err();
            assert!(e.contains("truncated") || e.contains("signature") || e.contains("malformed"), "{cut}: {e}");
        }
        // A flipped bit in the parameters.
        let mut bad = bytes.clone();
        let k = bad.len() - 10;
        bad[k] ^= 0x10;
        assert!(Snapshot::from_bytes(&bad).unwrap_err().contains("checksum"));
        // A future version.
        let mut fut = bytes.clone();
        fut[8..12].copy_from_slice(&2u32.to_le_bytes());
        assert!(Snapshot::from_bytes(&fut).unwrap_err().contains("newer ngp"));
        // Not a snapshot at all.
        assert!(Snapshot::from_bytes(b"hello world, this is text").unwrap_err().contains("signature"));
        // The error names the file.
        std::fs::write(&p, &bytes[..30]).unwrap();
        let e = Snapshot::load(&p).unwrap_err().to_string();
        assert!(e.contains("s.ngp") && e.contains("not a valid ngp snapshot"), "{e}");
    }
}
