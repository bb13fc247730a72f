//! Writes the seed corpora under fuzz/corpus/ (small valid inputs of each
//! parser). Run from the repository root:
//! `cargo +nightly run --manifest-path fuzz/Cargo.toml --example gen_seeds`.

use std::path::Path;

use glam::Vec3;
use ngp_core::config::{HashGridConfig, ImageConfig, MlpConfig, SdfConfig};
use ngp_core::field::ImageField;
use ngp_core::image_trainer::ImageModel;
use ngp_core::mesh::{Aabb, Mesh, UnitTransform};
use ngp_core::nerf::model::{NerfConfig, NerfModel, SceneFrame};
use ngp_core::sdf::SdfModel;

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new("fuzz/corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    assert!(bytes.len() < 20_000, "{target}/{name}: {} bytes", bytes.len());
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn prefixed(mode: u8, b: &[u8]) -> Vec<u8> {
    let mut v = vec![mode];
    v.extend_from_slice(b);
    v
}

fn tiny_grid() -> HashGridConfig {
    HashGridConfig {
        n_levels: 2,
        n_features_per_level: 2,
        log2_hashmap_size: 4,
        base_resolution: 2,
        per_level_scale: 2.0,
        hashed: true,
    }
}

fn tiny_net() -> MlpConfig {
    MlpConfig { n_neurons: 16, n_hidden_layers: 1, ..Default::default() }
}

fn snapshots() {
    // Image: a whole file (with Adam state), as is and with the checksum fixed up.
    let config = ImageConfig { encoding: tiny_grid(), network: tiny_net(), batch_size: 256, ..Default::default() };
    let field = ImageField::new(&config.encoding, &config.network, 3);
    let params = field.init_params(1);
    let model = ImageModel { config, field, params, width: 8, height: 6, step: 3 };
    let adam = ngp_core::adam::Adam::new(model.params.len());
    let tmp = std::env::temp_dir().join("ngp-gen-seeds.ngp");
    model.to_snapshot(Some(&adam)).save(&tmp).unwrap();
    let file = std::fs::read(&tmp).unwrap();
    let parsed = ngp_core::snapshot::Snapshot::from_bytes(&file).unwrap();
    ImageModel::from_snapshot(&parsed, &tmp).unwrap();
    write("snapshot", "image-raw", &prefixed(0, &file));
    model.to_snapshot(None).save(&tmp).unwrap();
    let file = std::fs::read(&tmp).unwrap();
    write("snapshot", "image-fixcrc", &prefixed(1, &file));
    write("snapshot", "image-header", &prefixed(2, &serde_json::to_vec(&model.to_snapshot(None).header).unwrap()));

    // SDF: a whole file and its header.
    let config = SdfConfig { encoding: tiny_grid(), network: tiny_net(), batch_size: 256, ..Default::default() };
    let transform = UnitTransform { center: [0.1, 0.2, 0.3], scale: 2.0 };
    let region = Aabb { min: Vec3::splat(0.1), max: Vec3::splat(0.9) };
    let sdf = SdfModel::new(config, transform, region, 2).unwrap();
    sdf.to_snapshot(None).save(&tmp).unwrap();
    let file = std::fs::read(&tmp).unwrap();
    SdfModel::from_snapshot(&ngp_core::snapshot::Snapshot::from_bytes(&file).unwrap(), &tmp).unwrap();
    write("snapshot", "sdf-raw", &prefixed(0, &file));
    write("snapshot", "sdf-header", &prefixed(2, &serde_json::to_vec(&sdf.to_snapshot(None).header).unwrap()));

    // NeRF: the occupancy grid alone is 8 MB, so headers only (the harness lays out the arrays).
    let frame = SceneFrame { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: true };
    let mut config = NerfConfig::for_aabb_scale(1.0);
    config.encoding = tiny_grid();
    config.density_network = tiny_net();
    config.rgb_network = MlpConfig { output_activation: ngp_core::config::Activation::Sigmoid, ..tiny_net() };
    let nerf = NerfModel::new(config.clone(), frame.clone(), 3).unwrap();
    write("snapshot", "nerf-header", &prefixed(2, &serde_json::to_vec(&nerf.to_snapshot(None).header).unwrap()));
    let proposal = ngp_core::nerf::sampler::Sampler::Proposal(Default::default());
    let nerf = NerfModel::new(NerfConfig { sampler: proposal, contract: true, ..config }, frame, 3).unwrap();
    write(
        "snapshot",
        "nerf-proposal-header",
        &prefixed(2, &serde_json::to_vec(&nerf.to_snapshot(None).header).unwrap()),
    );
    std::fs::remove_file(&tmp).unwrap();
}

fn tetra(colours: bool, normals: bool) -> Mesh {
    let positions = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
    let mut m = Mesh { positions, triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], ..Default::default() };
    if colours {
        m.colors = Some(vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.5]]);
    }
    if normals {
        m.normals = Some(m.vertex_normals());
    }
    m
}

fn write_mesh(name: &str, bytes: &[u8]) {
    let target = if name.ends_with(".obj") { "obj" } else { "gltf" };
    let m = if target == "obj" { Mesh::from_obj_bytes(bytes) } else { Mesh::from_gltf_bytes(bytes) };
    m.unwrap_or_else(|e| panic!("{name}: {e}"));
    write(target, name, bytes);
}

fn meshes() {
    write_mesh("tetra.obj", &tetra(false, false).to_obj());
    write_mesh("tetra-colours.obj", &tetra(true, true).to_obj());
    write_mesh(
        "quad-refs.obj",
        b"# a quad with every kind of reference\nmtllib x.mtl\no quad\nv 0 0 0\nv 1 0 0\nv 1 1 0 0.5 0.5 0.5\n\
          v 0 1 0\nvt 0 0\nvn 0 0 1\ng g1\nusemtl m\ns off\nf 1/1/1 2/1/1 3//1 4\nf -4 -3 -2\nf 1/1 3/1 4/1\n",
    );
    write_mesh("tetra.gltf", &tetra(true, true).to_gltf());
    write_mesh("tetra.glb", &tetra(false, false).to_glb());
    write_mesh("tetra-colours.glb", &tetra(true, false).to_glb());
    // A node hierarchy: a translated parent and a scaled child sharing the mesh.
    let mut doc: serde_json::Value = serde_json::from_slice(&tetra(false, false).to_gltf()).unwrap();
    doc["nodes"] = serde_json::json!([
        {"mesh": 0, "translation": [10.0, 0.0, 0.0], "children": [1]},
        {"mesh": 0, "scale": [2.0, 2.0, 2.0], "rotation": [0.0, 0.0, 0.7071068, 0.7071068]},
        {"mesh": 0, "matrix": [1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 5, 0, 1]}
    ]);
    doc["scenes"] = serde_json::json!([{"nodes": [0, 2]}]);
    write_mesh("hierarchy.gltf", &serde_json::to_vec(&doc).unwrap());
}

fn main() {
    snapshots();
    meshes();
    println!("seeds written under fuzz/corpus/");
}
