//! # ngp-viewer
//!
//! The interactive egui viewer. This first version shows a trained image
//! snapshot; live training and novel views arrive with the viewer issue.

pub mod camera;

use std::path::Path;

use eframe::egui;
use ngp_core::image_trainer::ImageModel;
use ngp_core::snapshot::Snapshot;

/// Opens a window showing the image rendered from `snapshot`.
pub fn run(snapshot: &Path) -> anyhow::Result<()> {
    let snap = Snapshot::load(snapshot)?;
    let model = ImageModel::from_snapshot(&snap, snapshot)?;
    let img = model.render(model.width, model.height);
    let rgba: Vec<u8> = img
        .data
        .chunks_exact(3)
        .flat_map(|c| {
            let s = |v: f32| (ngp_core::image_io::linear_to_srgb(v) * 255.0 + 0.5) as u8;
            [s(c[0]), s(c[1]), s(c[2]), 255]
        })
        .collect();
    let size = [img.width as usize, img.height as usize];
    let title = format!("ngp: {}", snapshot.display());
    let mut texture: Option<egui::TextureHandle> = None;
    eframe::run_ui_native(&title, eframe::NativeOptions::default(), move |ui, _frame| {
        let tex = texture.get_or_insert_with(|| {
            ui.ctx().load_texture("render", egui::ColorImage::from_rgba_unmultiplied(size, &rgba), Default::default())
        });
        egui::CentralPanel::default().show(ui, |ui| {
            ui.label(format!("{} x {} image model, step {}", size[0], size[1], model.step));
            ui.add(egui::Image::new(&*tex).shrink_to_fit());
        });
    })
    .map_err(|e| anyhow::anyhow!("viewer: {e}"))
}
