//! Mesh readers: Wavefront OBJ (written here: positions, optional vertex
//! colours, polygons fanned into triangles) and glTF 2.0 / GLB (every
//! triangle primitive of every node in the default scene, with the node's
//! world transform).

use std::path::Path;

use glam::{Mat4, Vec3};

use super::Mesh;
use crate::error::{NgpError, Result};

impl Mesh {
    /// Loads an `.obj`, `.gltf` or `.glb` file and checks it (see [`Mesh::validate`]).
    pub fn load(path: &Path) -> Result<Mesh> {
        let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
        let mesh = match ext.as_deref() {
            Some("obj") => read_obj(path)?,
            Some("gltf" | "glb") => read_gltf(path)?,
            _ => return Err(NgpError::UnknownExtension { path: path.into(), expected: ".obj, .gltf or .glb" }),
        };
        mesh.validate().map_err(|reason| NgpError::Mesh { path: path.into(), reason })?;
        Ok(mesh)
    }

    /// Parses the bytes of a Wavefront OBJ file (invalid UTF-8 is replaced)
    /// and checks the mesh, as [`Mesh::load`] does for an `.obj` file.
    pub fn from_obj_bytes(bytes: &[u8]) -> std::result::Result<Mesh, String> {
        let mesh = parse_obj(&String::from_utf8_lossy(bytes))?;
        mesh.validate()?;
        Ok(mesh)
    }

    /// Parses the bytes of a glTF 2.0 JSON or GLB file and checks the mesh,
    /// as [`Mesh::load`] does for a `.gltf` / `.glb` file. Buffers must be
    /// embedded (the GLB `BIN` chunk or `data:` URIs): with no folder to
    /// resolve them in, references to other files are errors.
    pub fn from_gltf_bytes(bytes: &[u8]) -> std::result::Result<Mesh, String> {
        let mesh = parse_gltf(bytes, None)?;
        mesh.validate()?;
        Ok(mesh)
    }

    /// Checks that there are triangles, every vertex is finite, every index
    /// is in range and the mesh has a non-zero extent.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.triangles.is_empty() {
            return Err("no triangles".into());
        }
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(format!("vertex {} is not finite ({})", i + 1, self.positions[i]));
        }
        let n = self.positions.len() as u32;
        if let Some((t, v)) =
            self.triangles.iter().enumerate().find_map(|(t, tri)| tri.iter().find(|&&v| v >= n).map(|&v| (t, v)))
        {
            return Err(format!("triangle {} uses vertex {} of {}", t + 1, v + 1, n));
        }
        if self.bounds().diag().max_element() <= 0.0 {
            return Err("all vertices are at one point".into());
        }
        Ok(())
    }
}

fn read_obj(path: &Path) -> Result<Mesh> {
    let text = std::fs::read(path).map_err(|e| NgpError::io(path, e))?;
    let text = String::from_utf8_lossy(&text);
    parse_obj(&text).map_err(|reason| NgpError::Mesh { path: path.into(), reason })
}

/// Parses OBJ text: `v x y z [r g b]` and `f a b c ...` with `i`, `i/t`,
/// `i//n` or `i/t/n` references (1-based, negative = relative). Other
/// statements (normals, texture coordinates, groups, materials) are ignored.
pub(crate) fn parse_obj(text: &str) -> std::result::Result<Mesh, String> {
    let mut m = Mesh::default();
    let mut colors: Vec<[f32; 3]> = Vec::new();
    let mut face = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        let mut it = line.split_whitespace();
        let at = || format!("line {}", ln + 1);
        match it.next() {
            Some("v") => {
                let vals: Vec<f32> = it
                    .map(|t| t.parse::<f32>().map_err(|_| format!("{}: bad number {t:?}", at())))
                    .collect::<std::result::Result<_, _>>()?;
                if vals.len() < 3 {
                    return Err(format!("{}: a vertex needs 3 coordinates", at()));
                }
                m.positions.push(Vec3::new(vals[0], vals[1], vals[2]));
                if vals.len() >= 6 {
                    colors.push([vals[3], vals[4], vals[5]]);
                }
            }
            Some("f") => {
                face.clear();
                for t in it {
                    let r = t.split('/').next().unwrap_or("");
                    let i: i64 = r.parse().map_err(|_| format!("{}: bad vertex reference {t:?}", at()))?;
                    let n = m.positions.len() as i64;
                    let idx = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || idx < 0 || idx >= n {
                        return Err(format!("{}: vertex reference {i} is out of range (1..={n})", at()));
                    }
                    face.push(idx as u32);
                }
                if face.len() < 3 {
                    return Err(format!("{}: a face needs at least 3 vertices", at()));
                }
                for k in 1..face.len() - 1 {
                    m.triangles.push([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if !colors.is_empty() && colors.len() == m.positions.len() {
        m.colors = Some(colors);
    }
    Ok(m)
}

fn read_gltf(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| NgpError::io(path, e))?;
    parse_gltf(&bytes, path.parent()).map_err(|reason| NgpError::Mesh { path: path.into(), reason })
}

/// Parses glTF JSON or GLB bytes; external buffers are resolved in `base`
/// (none: they are errors).
fn parse_gltf(bytes: &[u8], base: Option<&Path>) -> std::result::Result<Mesh, String> {
    // What the gltf crate relies on before its validation has checked it
    // (it panics otherwise): a GLB's length covers its header, and each
    // POSITION attribute names an accessor that exists.
    if let Some(len) = bytes.strip_prefix(b"glTF").and_then(|b| b.get(4..8))
        && let len = u32::from_le_bytes(len.try_into().unwrap())
        && len < 12
    {
        return Err(format!("GLB header: a total length of {len} bytes is shorter than the 12-byte header"));
    }
    let gltf::Gltf { document, blob } = gltf::Gltf::from_slice_without_validation(bytes).map_err(|e| e.to_string())?;
    let json = document.into_json();
    let positions = gltf::json::validation::Checked::Valid(gltf::Semantic::Positions);
    for (i, mesh) in json.meshes.iter().enumerate() {
        for (j, prim) in mesh.primitives.iter().enumerate() {
            if let Some(a) = prim.attributes.get(&positions)
                && a.value() >= json.accessors.len()
            {
                return Err(format!(
                    "mesh {i}, primitive {j}: POSITION is accessor {}, but there are {}",
                    a.value(),
                    json.accessors.len()
                ));
            }
        }
    }
    let document = gltf::Document::from_json(json).map_err(|e| e.to_string())?;
    // The gltf crate unwraps the percent-decoding of a relative buffer uri as UTF-8.
    for b in document.buffers() {
        if let gltf::buffer::Source::Uri(uri) = b.source()
            && !uri.contains(':')
            && std::str::from_utf8(&percent_decode(uri)).is_err()
        {
            return Err(format!("buffer {}: its uri {uri:?} is not UTF-8 once percent-decoded", b.index()));
        }
    }
    let buffers = gltf::import_buffers(&document, base, blob).map_err(|e| format!("buffers: {e}"))?;
    let mut m = Mesh::default();
    let mut colors = Vec::new();
    let mut all_coloured = true;
    let scene = document.default_scene().or_else(|| document.scenes().next());
    let Some(scene) = scene else {
        return Err("no scene".into());
    };
    let mut stack: Vec<(gltf::Node, Mat4)> = scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
    // glTF nodes form trees: a node reached twice (a cycle, or two parents)
    // would be walked forever or blow up.
    let mut seen = vec![false; document.nodes().len()];
    while let Some((node, parent)) = stack.pop() {
        if std::mem::replace(&mut seen[node.index()], true) {
            return Err(format!(
                "node {} is reached twice (a cycle or two parents): glTF nodes must form trees",
                node.index()
            ));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(mesh) = node.mesh() else { continue };
        for prim in mesh.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                continue;
            }
            // The reader assumes what validation does not check (it panics
            // or misreads otherwise): check each accessor it will read.
            use gltf::accessor::{DataType as D, Dimensions as N};
            let pos = prim.get(&gltf::Semantic::Positions);
            if let Some(a) = &pos {
                check_accessor(a, &buffers, "POSITION", a.data_type() == D::F32 && a.dimensions() == N::Vec3)?;
            }
            if let Some(a) = prim.get(&gltf::Semantic::Colors(0)) {
                let ok =
                    matches!(a.data_type(), D::U8 | D::U16 | D::F32) && matches!(a.dimensions(), N::Vec3 | N::Vec4);
                check_accessor(&a, &buffers, "COLOR_0", ok)?;
            }
            if let Some(a) = prim.indices() {
                let ok = matches!(a.data_type(), D::U8 | D::U16 | D::U32) && a.dimensions() == N::Scalar;
                check_accessor(&a, &buffers, "indices", ok)?;
            }
            if let Some(a) = &pos
                && m.positions.len() + a.count() > u32::MAX as usize
            {
                return Err(format!("more than {} vertices", u32::MAX));
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let Some(pos) = reader.read_positions() else {
                return Err(format!("mesh {:?} has a primitive without positions", mesh.name().unwrap_or("")));
            };
            let base = m.positions.len() as u32;
            let start = m.positions.len();
            m.positions.extend(pos.map(|p| world.transform_point3(Vec3::from(p))));
            let n = (m.positions.len() - start) as u32;
            match reader.read_colors(0) {
                Some(c) => colors.extend(c.into_rgb_f32()),
                None => all_coloured = false,
            }
            let idx: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..n).collect(),
            };
            if !idx.len().is_multiple_of(3) {
                return Err(format!("{} indices is not a multiple of 3", idx.len()));
            }
            if let Some(&i) = idx.iter().find(|&&i| i >= n) {
                return Err(format!("index {i} is out of range for a primitive of {n} vertices"));
            }
            m.triangles.extend(idx.chunks_exact(3).map(|t| [base + t[0], base + t[1], base + t[2]]));
        }
    }
    if all_coloured && colors.len() == m.positions.len() && !colors.is_empty() {
        m.colors = Some(colors);
    }
    Ok(m)
}

/// `s` with its `%XX` escapes decoded, as the gltf crate decodes a relative uri.
fn percent_decode(s: &str) -> Vec<u8> {
    let (b, mut out, mut i) = (s.as_bytes(), Vec::with_capacity(s.len()), 0);
    let hex = |i: usize| b.get(i).and_then(|&c| (c as char).to_digit(16));
    while i < b.len() {
        if b[i] == b'%'
            && let (Some(hi), Some(lo)) = (hex(i + 1), hex(i + 2))
        {
            out.push((hi * 16 + lo) as u8);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    out
}

/// Checks that accessor `a` (`what` of a primitive, of a type the reader
/// takes when `type_ok`) lies whole in its buffer view and the view in its
/// buffer. Sparse accessors (and so accessors without a view) are refused.
fn check_accessor(
    a: &gltf::Accessor,
    buffers: &[gltf::buffer::Data],
    what: &str,
    type_ok: bool,
) -> std::result::Result<(), String> {
    let name = format!("accessor {} ({what})", a.index());
    if !type_ok {
        return Err(format!("{name} has an unsupported type ({:?} {:?})", a.dimensions(), a.data_type()));
    }
    if a.sparse().is_some() {
        return Err(format!("{name} is sparse, which is not supported"));
    }
    let Some(view) = a.view() else {
        return Err(format!("{name} has no bufferView"));
    };
    let have = buffers.get(view.buffer().index()).map_or(0, |d| d.len());
    if view.offset().checked_add(view.length()).is_none_or(|end| end > have) {
        return Err(format!(
            "buffer view {} ({} bytes from byte {}) runs past its buffer of {have} bytes",
            view.index(),
            view.length(),
            view.offset()
        ));
    }
    let (size, count) = (a.size(), a.count());
    let stride = view.stride().unwrap_or(size);
    if count == 0 {
        return Err(format!("{name} has a count of 0"));
    }
    if stride < size {
        return Err(format!("{name}: byteStride {stride} is less than its element size {size}"));
    }
    let end = stride.checked_mul(count - 1).and_then(|x| x.checked_add(a.offset())).and_then(|x| x.checked_add(size));
    if end.is_none_or(|end| end > view.length()) {
        return Err(format!(
            "{name}: {count} elements from byte {} run past its buffer view of {} bytes",
            a.offset(),
            view.length()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obj_polygons_are_fanned_and_relative_indices_resolve() {
        let m = parse_obj("# quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nf -4 -3 -2\n")
            .unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 2]]);
        assert!(m.validate().is_ok());
    }

    #[test]
    fn bad_obj_files_are_named_errors() {
        let cases = [
            ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "out of range"),
            ("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "not finite"),
            ("v 0 0 x\n", "bad number"),
            ("v 0 0 0\n", "no triangles"),
            ("v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3"),
        ];
        let dir = tempfile::tempdir().unwrap();
        for (i, (text, want)) in cases.iter().enumerate() {
            let p = dir.path().join(format!("bad{i}.obj"));
            std::fs::write(&p, text).unwrap();
            let e = Mesh::load(&p).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains(&format!("bad{i}.obj")), "{e}");
        }
        let e = Mesh::load(&dir.path().join("x.stl")).unwrap_err().to_string();
        assert!(e.contains("unsupported file type"), "{e}");
    }

    #[test]
    fn gltf_fuzz_regressions_are_named_errors() {
        // fuzz/regressions/gltf: each looped forever (a node cycle), asked
        // for 12 GB (a sparse accessor of 10^9 zeros) or panicked in the
        // gltf crate (its validation, GLB header, and reader: overflows,
        // out-of-bounds indexing, unreachable!, debug assertions).
        let cases = [
            ("position-accessor-missing.glb", "mesh 0, primitive 0: POSITION is accessor 0, but there are 0"),
            ("glb-length-underflow.glb", "GLB header: a total length of 0 bytes is shorter"),
            ("buffer-uri-percent-utf8.gltf", "buffer 0: its uri \"dataƧppli%%"),
            ("cycle.gltf", "node 0 is reached twice"),
            ("accessor-offset.gltf", "accessor 0 (POSITION): 4 elements from byte 18446744073709551600 run past"),
            ("colour-scalar.gltf", "accessor 2 (COLOR_0) has an unsupported type"),
            ("count0.gltf", "accessor 0 (POSITION) has a count of 0"),
            ("huge-count.gltf", "run past its buffer view of 48 bytes"),
            ("indices-float.gltf", "accessor 3 (indices) has an unsupported type"),
            ("position-u8.gltf", "accessor 0 (POSITION) has an unsupported type"),
            ("sparse-huge.gltf", "accessor 0 (POSITION) is sparse"),
            ("stride4.gltf", "byteStride 4 is less than its element size 12"),
            ("view-offset.gltf", "buffer view 0 (48 bytes from byte 18446744073709551615) runs past its buffer"),
        ];
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/gltf");
        for (name, want) in cases {
            let bytes = std::fs::read(dir.join(name)).unwrap();
            let e = Mesh::from_gltf_bytes(&bytes).unwrap_err();
            assert!(e.contains(want), "{name}: {e}");
        }
        // A node with two parents is refused too (the hierarchy must be a tree).
        let mut doc: serde_json::Value =
            serde_json::from_slice(&crate::mesh::shapes::cuboid(Vec3::ZERO, Vec3::ONE).to_gltf()).unwrap();
        doc["nodes"] = serde_json::json!([{"children": [2]}, {"children": [2]}, {"mesh": 0}]);
        doc["scenes"] = serde_json::json!([{"nodes": [0, 1]}]);
        let e = Mesh::from_gltf_bytes(&serde_json::to_vec(&doc).unwrap()).unwrap_err();
        assert!(e.contains("node 2 is reached twice"), "{e}");
        assert_eq!(percent_decode("a%41%4%%2fb%"), b"aA%4%/b%");
    }

    #[test]
    fn gltf_nodes_apply_their_world_transforms_and_missing_buffers_are_errors() {
        let m = crate::mesh::shapes::cuboid(Vec3::ZERO, Vec3::ONE);
        let mut doc: serde_json::Value = serde_json::from_slice(&m.to_gltf()).unwrap();
        // Node 0 is translated and has a scaled child holding the same mesh.
        doc["nodes"] = serde_json::json!([
            {"mesh": 0, "translation": [10.0, 0.0, 0.0], "children": [1]},
            {"mesh": 0, "scale": [2.0, 2.0, 2.0]}
        ]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("two.gltf");
        std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
        let got = Mesh::load(&p).unwrap();
        assert_eq!(got.triangles.len(), 2 * m.triangles.len());
        let b = got.bounds();
        // Parent: [10, 11] in x; child: translation then scale, [10, 12].
        assert_eq!((b.min.x, b.max.x, b.max.y), (10.0, 12.0, 2.0));
        doc["buffers"][0]["uri"] = serde_json::json!("missing.bin");
        std::fs::write(&p, serde_json::to_vec(&doc).unwrap()).unwrap();
        let e = Mesh::load(&p).unwrap_err().to_string();
        assert!(e.contains("two.gltf") && e.contains("buffers"), "{e}");
    }
}
