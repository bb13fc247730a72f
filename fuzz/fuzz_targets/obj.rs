//! Wavefront OBJ reader: `Mesh::from_obj_bytes` (what `Mesh::load` runs on
//! an `.obj` file, with the mesh checks).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ngp_core::mesh::Mesh;

fuzz_target!(|data: &[u8]| {
    let _ = Mesh::from_obj_bytes(data);
});
