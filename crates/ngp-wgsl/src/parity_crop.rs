//! The crop box on the device: renders of cropped models (a rotated
//! scene frame, so the box is rotated in the marching frame) with each
//! sampler against the CPU's. (The uniform sampler's training batch with a
//! crop box is in parity_sampler.)

use ngp_core::nerf::crop::CropBox;
use ngp_core::nerf::model::NerfModel;
use ngp_core::nerf::sampler::Sampler;

use crate::context::test_context;
use crate::nerf_train::GpuNerfModel;
use crate::parity_nerf::{assert_renders_close, model, scene};
use crate::parity_proposal::proposal_model;

/// A box in the scene's coordinates around the centre of the cube,
/// 0.3 of the cube to each side but cut 0.05 past the centre on x: it
/// holds part of the models' occupied ball.
pub(crate) fn part_of_scene(m: &NerfModel) -> CropBox {
    let c = m.frame.to_source([0.5; 3]);
    let h = 0.3 / m.frame.scale;
    let mut max = c.map(|v| v + h);
    max[0] = c[0] + 0.05 / m.frame.scale;
    CropBox::new(c.map(|v| v - h), max).unwrap()
}

/// The frame rotated by 30 degrees about z (as COLMAP's up-alignment
/// would), then cropped to [`part_of_scene`].
fn cropped(mut m: NerfModel) -> NerfModel {
    let (c, s) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
    m.frame.rotation = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let b = part_of_scene(&m);
    m.set_crop(Some(b)).unwrap();
    m
}

/// A cropped model's render (60 x 50) on the device against the CPU's, for
/// the occupancy, uniform and proposal samplers; the crop takes something
/// away (opacity falls somewhere by more than 0.2) and adds nothing.
#[test]
fn cropped_renders_match_the_cpu_for_every_sampler() {
    let Some(ctx) = test_context() else { return };
    let fr = &scene("test").frames[0];
    let k = fr.intrinsics.resized(60, 50);
    let mut uniform = model(&scene("train"), 1.0, 256);
    uniform.config.sampler = Sampler::Uniform { n: 32 };
    for (name, m) in [
        ("occupancy", model(&scene("train"), 1.0, 256)),
        ("uniform", uniform),
        ("proposal", proposal_model(2, 8, false)),
    ] {
        let whole = m.render_view(fr, &k, [1.0; 3]);
        let m = cropped(m);
        let cpu = m.render_view(fr, &k, [1.0; 3]);
        let gpu = GpuNerfModel::new(&ctx, &m).unwrap().render_eval(fr, &k, [1.0; 3]).unwrap();
        assert_renders_close(&format!("{name}, cropped"), &gpu, &cpu);
        let cut = whole.opacity.iter().zip(&cpu.opacity).filter(|(w, c)| *w - *c > 0.2).count();
        let added = whole.opacity.iter().zip(&cpu.opacity).filter(|(w, c)| *c - *w > 1e-3).count();
        assert!(cut > 50, "{name}: the crop took {cut} pixels away");
        assert_eq!(added, 0, "{name}: the crop added opacity to {added} pixels");
        assert!(cpu.opacity.iter().any(|&o| o > 0.1), "{name}: the cropped view should see some of the field");
    }
}
