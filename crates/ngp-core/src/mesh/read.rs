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
    let bad = |reason: String| NgpError::Mesh { path: path.into(), reason };
    let gltf::Gltf { document, blob } = gltf::Gltf::open(path).map_err(|e| bad(e.to_string()))?;
    let buffers = gltf::import_buffers(&document, path.parent(), blob).map_err(|e| bad(format!("buffers: {e}")))?;
    let mut m = Mesh::default();
    let mut colors = Vec::new();
    let mut all_coloured = true;
    let scene = document.default_scene().or_else(|| document.scenes().next());
    let Some(scene) = scene else {
        return Err(bad("no scene".into()));
    };
    let mut stack: Vec<(gltf::Node, Mat4)> = scene.nodes().map(|n| (n, Mat4::IDENTITY)).collect();
    while let Some((node, parent)) = stack.pop() {
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(mesh) = node.mesh() else { continue };
        for prim in mesh.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                continue;
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let Some(pos) = reader.read_positions() else {
                return Err(bad(format!("mesh {:?} has a primitive without positions", mesh.name().unwrap_or(""))));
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
                return Err(bad(format!("{} indices is not a multiple of 3", idx.len())));
            }
            if let Some(&i) = idx.iter().find(|&&i| i >= n) {
                return Err(bad(format!("index {i} is out of range for a primitive of {n} vertices")));
            }
            m.triangles.extend(idx.chunks_exact(3).map(|t| [base + t[0], base + t[1], base + t[2]]));
        }
    }
    if all_coloured && colors.len() == m.positions.len() && !colors.is_empty() {
        m.colors = Some(colors);
    }
    Ok(m)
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
