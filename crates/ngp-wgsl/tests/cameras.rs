//! Every lens the CPU's cameras take goes to the GPU kernels: a packed
//! frame carries k1 k2 p1 p2, k3 k4 and the lens model (no GPU needed to
//! check the packing; the device's rays are checked against the CPU's in
//! `parity_rays`).

use ngp_core::nerf::scene::{Frame, Intrinsics, LensModel};
use ngp_wgsl::march::{FRAME_FLOATS, pack_frames};

fn frame(k: Intrinsics) -> Frame {
    Frame {
        name: "images/a.png".into(),
        c2w: [[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.5], [0.0, 0.0, 1.0, 2.0]],
        intrinsics: k,
    }
}

#[test]
fn fisheye_and_k3_k4_cameras_are_packed_for_the_gpu() {
    let k = Intrinsics { k1: 0.1, p2: 0.01, ..Intrinsics::pinhole(8, 6, 5.0) };
    let fish = Intrinsics { k3: 0.02, k4: -0.01, lens: LensModel::Fisheye, ..k };
    let v = pack_frames(&[frame(k), frame(fish)], &[(0, 0), (0, 48)]);
    assert_eq!(v.len(), 2 * FRAME_FLOATS);
    let (a, b) = (&v[..FRAME_FLOATS], &v[FRAME_FLOATS..]);
    assert_eq!((a[16], a[19]), (0.1, 0.01), "k1, p2");
    assert_eq!((a[28], a[29], a[30].to_bits()), (0.0, 0.0, 0), "radial-tangential, no k3 k4");
    assert_eq!((b[28], b[29], b[30].to_bits()), (0.02, -0.01, 1), "fisheye with k3 k4");
    assert_eq!(b[23].to_bits(), 48, "the image's first pixel");
}
