//! glTF 2.0 JSON / GLB reader: `Mesh::from_gltf_bytes` (what `Mesh::load`
//! runs on a `.gltf` / `.glb` file, with the mesh checks; buffers must be
//! embedded).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ngp_core::mesh::Mesh;

fuzz_target!(|data: &[u8]| {
    let _ = Mesh::from_gltf_bytes(data);
});
