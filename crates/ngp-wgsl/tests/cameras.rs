//! The GPU kernels take OpenCV `k1 k2 p1 p2` cameras only: every other
//! lens is refused where cameras are packed, with one message naming the
//! frame and `--device cpu` (no GPU needed to check it).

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
fn fisheye_and_k3_k4_cameras_are_refused_by_the_gpu() {
    let k = Intrinsics { k1: 0.1, p2: 0.01, ..Intrinsics::pinhole(8, 6, 5.0) };
    assert_eq!(pack_frames(&[frame(k)], &[(0, 0)]).unwrap().len(), FRAME_FLOATS);
    for bad in
        [Intrinsics { lens: LensModel::Fisheye, ..k }, Intrinsics { k3: 0.02, ..k }, Intrinsics { k4: -0.01, ..k }]
    {
        let e = pack_frames(&[frame(k), frame(bad)], &[(0, 0), (0, 48)]).unwrap_err().to_string();
        assert!(
            e.contains("frame images/a.png") && e.contains("k1 k2 p1 p2 only") && e.contains("--device cpu"),
            "{e}"
        );
    }
}
