//! Snapshot reader: `Snapshot::from_bytes`, and on success the model
//! constructors that read a snapshot (`ImageModel`, `SdfModel` and
//! `NerfModel::from_snapshot`).
//!
//! The first byte picks how the rest is used, so that the checksum does not
//! stop the fuzzer at the door:
//! - 0: the rest is the file, as is;
//! - 1: the rest is the file, with its trailing CRC-32 recomputed;
//! - 2: the rest is the JSON header; the harness lays out a file with that
//!   header, zero arrays of the sizes it announces and a right checksum.
#![no_main]

use std::borrow::Cow;
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use ngp_core::image_trainer::ImageModel;
use ngp_core::nerf::model::NerfModel;
use ngp_core::sdf::SdfModel;
use ngp_core::snapshot::{MAGIC, Snapshot, VERSION};

/// At most this many f32 in a body laid out by the harness (mode 2).
const MAX_FLOATS: usize = 1 << 25;

fn fix_crc(b: &[u8]) -> Vec<u8> {
    let mut b = b.to_vec();
    if b.len() >= 20 {
        let n = b.len() - 4;
        let crc = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
    }
    b
}

fn from_header(h: &[u8]) -> Option<Vec<u8>> {
    let v: serde_json::Value = serde_json::from_slice(h).ok()?;
    let n = v.get("n_params")?.as_u64()? as usize;
    let arrays = if v.get("has_optimizer").and_then(|x| x.as_bool()).unwrap_or(false) { 3 } else { 1 };
    let mut floats = n.checked_mul(arrays)?;
    if let Some(aux) = v.get("aux").and_then(|a| a.as_array()) {
        for a in aux {
            floats = floats.checked_add(a.get(1).and_then(|l| l.as_u64()).unwrap_or(0) as usize)?;
        }
    }
    if floats > MAX_FLOATS || h.len() > u32::MAX as usize {
        return None;
    }
    let mut b = Vec::with_capacity(16 + h.len() + floats * 4 + 4);
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.extend_from_slice(&(h.len() as u32).to_le_bytes());
    b.extend_from_slice(h);
    b.resize(b.len() + floats * 4, 0);
    let crc = crc32fast::hash(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    Some(b)
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let bytes: Cow<[u8]> = match mode % 3 {
        0 => Cow::Borrowed(rest),
        1 => Cow::Owned(fix_crc(rest)),
        _ => match from_header(rest) {
            Some(b) => Cow::Owned(b),
            None => return,
        },
    };
    let Ok(s) = Snapshot::from_bytes(&bytes) else { return };
    let path = Path::new("fuzz.ngp");
    let _ = ImageModel::from_snapshot(&s, path);
    let _ = SdfModel::from_snapshot(&s, path);
    let _ = NerfModel::from_snapshot(&s, path);
});
