//! Mesh writers: glTF 2.0 (`.gltf` with the buffer embedded as a data URI,
//! or binary `.glb`), binary PLY and OBJ. Files are written to a temporary
//! name and renamed, so a failed write leaves nothing behind.

use std::io::Write;
use std::path::Path;

use super::Mesh;
use crate::error::{NgpError, Result};
use crate::image_io::{finish_write, temp_path};

impl Mesh {
    /// Writes by extension: `.glb`, `.gltf`, `.ply` or `.obj`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
        let bytes = match ext.as_deref() {
            Some("glb") => self.to_glb(),
            Some("gltf") => self.to_gltf(),
            Some("ply") => self.to_ply(),
            Some("obj") => self.to_obj(),
            _ => {
                return Err(NgpError::UnknownExtension { path: path.into(), expected: ".glb, .gltf, .ply or .obj" });
            }
        };
        let tmp = temp_path(path);
        let res = std::fs::File::create(&tmp)
            .and_then(|mut f| f.write_all(&bytes).and_then(|_| f.sync_all()))
            .map_err(|e| NgpError::io(path, e));
        finish_write(res, &tmp, path)
    }

    /// The binary buffer of the glTF forms and its JSON description.
    fn gltf_parts(&self, uri: Option<String>, bin_len: usize) -> serde_json::Value {
        use serde_json::json;
        let n = self.positions.len();
        let mut views = Vec::new();
        let mut accessors = Vec::new();
        let mut attributes = serde_json::Map::new();
        let mut offset = 0usize;
        let mut add = |name: Option<&str>, bytes: usize, acc: serde_json::Value, target: u32| {
            views.push(json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes, "target": target}));
            let mut acc = acc;
            acc["bufferView"] = json!(views.len() - 1);
            accessors.push(acc);
            if let Some(name) = name {
                attributes.insert(name.into(), json!(accessors.len() - 1));
            }
            offset += bytes;
        };
        let b = self.bounds();
        add(
            Some("POSITION"),
            n * 12,
            json!({"componentType": 5126, "count": n, "type": "VEC3",
                   "min": [b.min.x, b.min.y, b.min.z], "max": [b.max.x, b.max.y, b.max.z]}),
            34962,
        );
        if self.normals.is_some() {
            add(Some("NORMAL"), n * 12, json!({"componentType": 5126, "count": n, "type": "VEC3"}), 34962);
        }
        if self.colors.is_some() {
            add(Some("COLOR_0"), n * 12, json!({"componentType": 5126, "count": n, "type": "VEC3"}), 34962);
        }
        add(
            None,
            self.triangles.len() * 12,
            json!({"componentType": 5125, "count": self.triangles.len() * 3, "type": "SCALAR"}),
            34963,
        );
        let indices = accessors.len() - 1;
        let mut buffer = json!({"byteLength": bin_len});
        if let Some(uri) = uri {
            buffer["uri"] = json!(uri);
        }
        json!({
            "asset": {"version": "2.0", "generator": concat!("ngp ", env!("CARGO_PKG_VERSION"))},
            "scene": 0,
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "mode": 4}]}],
            "buffers": [buffer],
            "bufferViews": views,
            "accessors": accessors,
        })
    }

    fn gltf_bin(&self) -> Vec<u8> {
        let mut bin = Vec::new();
        let v3 = |bin: &mut Vec<u8>, v: &[f32; 3]| v.iter().for_each(|x| bin.extend_from_slice(&x.to_le_bytes()));
        self.positions.iter().for_each(|p| v3(&mut bin, &p.to_array()));
        if let Some(n) = &self.normals {
            n.iter().for_each(|p| v3(&mut bin, &p.to_array()));
        }
        if let Some(c) = &self.colors {
            c.iter().for_each(|p| v3(&mut bin, p));
        }
        self.triangles.iter().flatten().for_each(|i| bin.extend_from_slice(&i.to_le_bytes()));
        bin
    }

    /// The mesh as a self-contained glTF 2.0 JSON file (the buffer embedded as
    /// a base64 data URI), with normals and colours when present.
    pub fn to_gltf(&self) -> Vec<u8> {
        let bin = self.gltf_bin();
        let uri = format!("data:application/octet-stream;base64,{}", base64(&bin));
        serde_json::to_vec_pretty(&self.gltf_parts(Some(uri), bin.len())).expect("JSON serialises")
    }

    /// The mesh as a binary glTF 2.0 (`.glb`) file, with normals and colours
    /// when present.
    pub fn to_glb(&self) -> Vec<u8> {
        let mut bin = self.gltf_bin();
        let mut json = serde_json::to_vec(&self.gltf_parts(None, bin.len())).expect("JSON serialises");
        while !json.len().is_multiple_of(4) {
            json.push(b' ');
        }
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let total = 12 + 8 + json.len() + 8 + bin.len();
        let mut out = Vec::with_capacity(total);
        for w in [0x4654_6C67u32, 2, total as u32, json.len() as u32, 0x4E4F_534A] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out.extend_from_slice(&json);
        for w in [bin.len() as u32, 0x004E_4942] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out.extend_from_slice(&bin);
        out
    }

    /// Binary little-endian PLY with normals and 8-bit sRGB colours when present.
    pub fn to_ply(&self) -> Vec<u8> {
        let mut h = format!(
            "ply\nformat binary_little_endian 1.0\ncomment ngp {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
            env!("CARGO_PKG_VERSION"),
            self.positions.len()
        );
        if self.normals.is_some() {
            h += "property float nx\nproperty float ny\nproperty float nz\n";
        }
        if self.colors.is_some() {
            h += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
        }
        h += &format!("element face {}\nproperty list uchar uint vertex_indices\nend_header\n", self.triangles.len());
        let mut out = h.into_bytes();
        for (i, p) in self.positions.iter().enumerate() {
            p.to_array().iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            if let Some(n) = &self.normals {
                n[i].to_array().iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
            }
            if let Some(c) = &self.colors {
                // 8-bit vertex colours are read as sRGB (MeshLab, Blender, CloudCompare).
                out.extend(
                    c[i].iter().map(|&x| (crate::image_io::linear_to_srgb(x.clamp(0.0, 1.0)) * 255.0).round() as u8),
                );
            }
        }
        for t in &self.triangles {
            out.push(3);
            t.iter().for_each(|i| out.extend_from_slice(&i.to_le_bytes()));
        }
        out
    }

    /// The mesh as a Wavefront OBJ file: vertex colours (as extra `v` values)
    /// and normals (`vn`) when present.
    pub fn to_obj(&self) -> Vec<u8> {
        use std::fmt::Write;
        let mut s = format!("# ngp {}\n", env!("CARGO_PKG_VERSION"));
        for (i, p) in self.positions.iter().enumerate() {
            let _ = write!(s, "v {} {} {}", p.x, p.y, p.z);
            if let Some(c) = &self.colors {
                let _ = write!(s, " {} {} {}", c[i][0], c[i][1], c[i][2]);
            }
            s.push('\n');
        }
        if let Some(n) = &self.normals {
            for v in n {
                let _ = writeln!(s, "vn {} {} {}", v.x, v.y, v.z);
            }
        }
        let with_n = self.normals.is_some();
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| i + 1);
            let _ = if with_n { writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}") } else { writeln!(s, "f {a} {b} {c}") };
        }
        s.into_bytes()
    }
}

/// Standard base64 with padding.
fn base64(data: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let v = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(v >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes;
    use glam::Vec3;

    #[test]
    fn base64_matches_known_encodings() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn every_format_round_trips_through_the_readers() {
        let mut m = shapes::sphere(Vec3::new(0.5, 0.5, 0.5), 0.3, 8, 12);
        m.normals = Some(m.vertex_normals());
        m.colors = Some(m.positions.iter().map(|p| [p.x, p.y, p.z]).collect());
        let dir = tempfile::tempdir().unwrap();
        for ext in ["glb", "gltf", "obj"] {
            let p = dir.path().join(format!("m.{ext}"));
            m.save(&p).unwrap();
            let back = Mesh::load(&p).unwrap();
            assert_eq!(back.triangles.len(), m.triangles.len(), "{ext}");
            let mut got = back.triangles.clone();
            let mut want = m.triangles.clone();
            if ext != "obj" {
                // The glTF reader keeps the order; compare exactly.
                assert_eq!(got, want);
            }
            got.sort();
            want.sort();
            assert_eq!(got, want, "{ext}");
            for (a, b) in back.positions.iter().zip(&m.positions) {
                assert!((*a - *b).length() < 1e-5, "{ext}");
            }
            assert!(back.colors.is_some(), "{ext} lost the colours");
        }
        // The glTF JSON is valid for other tools: the gltf crate's validation
        // accepts it and the position bounds are right.
        let g = gltf::Gltf::from_slice(&m.to_glb()).unwrap();
        let acc = g.accessors().next().unwrap();
        assert_eq!(acc.count(), m.positions.len());
        let b = m.bounds();
        assert_eq!(acc.max().unwrap(), serde_json::json!([b.max.x, b.max.y, b.max.z]));
        let ply = m.to_ply();
        let header_end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        assert_eq!(ply.len() - header_end, m.positions.len() * (12 + 12 + 3) + m.triangles.len() * 13);
        // The first vertex's colour, linear, written as 8-bit sRGB.
        let c0 = m.colors.as_ref().unwrap()[0][0];
        let want = (crate::image_io::linear_to_srgb(c0) * 255.0).round() as u8;
        assert_eq!(ply[header_end + 24], want, "linear {c0}");
        assert_ne!(want, (c0 * 255.0).round() as u8);
        assert!(!dir.path().read_dir().unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")));
    }
}
