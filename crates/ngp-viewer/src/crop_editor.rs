//! The crop box editor (NeRF models): a box in the scene's coordinates,
//! edited live with a slider per face and drawn over the view; the view
//! renders the model cropped to it and "Save snapshot" saves it
//! ([`crate::session::Shared::set_crop`]). Training is not cropped.

use egui::{Color32, Pos2, Rect, Stroke};
use glam::Vec3;
use ngp::core::nerf::crop::CropBox;
use ngp::core::nerf::model::SceneFrame;

use crate::camera::OrbitCamera;

/// The colour of the box's edges over the view.
pub const BOX_COLOUR: Color32 = Color32::from_rgb(255, 220, 60);

/// The narrowest box the sliders allow, as a fraction of the scene's box.
const MIN_WIDTH: f32 = 1e-3;

/// The editor's state.
#[derive(Clone, Debug, Default)]
pub struct CropEditor {
    /// The box is applied (else the view is uncropped).
    pub enabled: bool,
    /// The box being edited, in the scene's coordinates.
    pub bounds: Option<CropBox>,
    /// The scene's cube in its coordinates: the sliders' range and "Reset".
    scene: Option<CropBox>,
}

impl CropEditor {
    /// Whether the editor has been started on a model.
    pub fn started(&self) -> bool {
        self.scene.is_some()
    }

    /// Starts on a model in `frame` cropped to `crop` (the snapshot's box or `--crop`).
    pub fn start(&mut self, crop: Option<CropBox>, frame: &SceneFrame) {
        let scene = CropBox::of_scene(frame);
        // The sliders' range holds both the scene's cube and the given box.
        let range = crop.map_or(scene, |c| CropBox {
            min: [0, 1, 2].map(|a| scene.min[a].min(c.min[a])),
            max: [0, 1, 2].map(|a| scene.max[a].max(c.max[a])),
        });
        self.scene = Some(range);
        self.enabled = crop.is_some();
        self.bounds = Some(crop.unwrap_or(scene));
    }

    /// The crop the view should have now.
    pub fn crop(&self) -> Option<CropBox> {
        self.bounds.filter(|_| self.enabled)
    }

    /// The panel: the on/off box, a slider per face, "Reset". Returns the
    /// new crop when it changed.
    pub fn ui(&mut self, ui: &mut egui::Ui) -> Option<Option<CropBox>> {
        let (Some(range), Some(b)) = (self.scene, self.bounds.as_mut()) else { return None };
        let before = (self.enabled, *b);
        ui.checkbox(&mut self.enabled, "crop the view (saved with the snapshot)");
        ui.add_enabled_ui(self.enabled, |ui| {
            for (a, axis) in ["x", "y", "z"].iter().enumerate() {
                let (lo, hi) = (range.min[a], range.max[a]);
                let gap = (hi - lo) * MIN_WIDTH;
                ui.add(egui::Slider::new(&mut b.min[a], lo..=hi - gap).text(format!("{axis} min")));
                b.max[a] = b.max[a].max(b.min[a] + gap);
                ui.add(egui::Slider::new(&mut b.max[a], lo + gap..=hi).text(format!("{axis} max")));
                b.min[a] = b.min[a].min(b.max[a] - gap);
            }
            if ui.button("Reset to the scene's box").clicked() {
                *b = range;
            }
            ui.label(format!("--crop {b}"));
        });
        ((self.enabled, *b) != before).then(|| self.crop())
    }

    /// The box's edges over the view (image rectangle `img_rect`), in
    /// `frame`'s unit cube as the camera sees it; nothing when off.
    pub fn draw(&self, painter: &egui::Painter, camera: &OrbitCamera, frame: &SceneFrame, img_rect: Rect) {
        let Some(b) = self.crop() else { return };
        let corners = b.corners().map(|q| Vec3::from(frame.from_source(q)));
        let (w, h) = (img_rect.width(), img_rect.height());
        let o = img_rect.min.to_vec2();
        let stroke = Stroke::new(2.0, BOX_COLOUR);
        for (i, j) in box_edges() {
            if let Some([p, q]) = camera.project_segment(corners[i], corners[j], w, h) {
                painter.line_segment([Pos2::new(p[0], p[1]) + o, Pos2::new(q[0], q[1]) + o], stroke);
            }
        }
    }
}

/// The 12 edges of a box as pairs of [`CropBox::corners`] indices (corners
/// that differ on one axis).
fn box_edges() -> impl Iterator<Item = (usize, usize)> {
    (0..8).flat_map(|c| (0..3).filter(move |a| c >> a & 1 == 0).map(move |a| (c, c | 1 << a)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_has_twelve_edges_each_along_one_axis() {
        let e: Vec<_> = box_edges().collect();
        assert_eq!(e.len(), 12);
        assert!(e.iter().all(|(i, j)| (i ^ j).count_ones() == 1));
    }

    #[test]
    fn the_editor_starts_from_the_snapshot_box_and_reports_changes() {
        let frame = SceneFrame::default();
        let mut ed = CropEditor::default();
        ed.start(None, &frame);
        assert_eq!(ed.crop(), None);
        let b = CropBox::new([-0.5; 3], [0.5; 3]).unwrap();
        ed.start(Some(b), &frame);
        assert!(ed.enabled);
        assert_eq!(ed.crop(), Some(b));
    }
}
