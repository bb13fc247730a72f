//! NeRF models in snapshots (kind `"nerf"`): what is stored and the
//! checks on loading.

use std::path::Path;

use super::config::{NerfConfig, NetworkKind};
use super::crop::CropBox;
use super::model::{NerfModel, SceneFrame};
use crate::error::{NgpError, Result};
use crate::field::NerfField;
use crate::snapshot::{Snapshot, SnapshotHeader};

/// The snapshot name of proposal level `l`'s parameters.
fn proposal_name(l: usize) -> String {
    if l == 0 { "proposal".into() } else { format!("proposal{l}") }
}

/// The header's key of the crop box (in `meta`; absent or null: none).
const CROP_KEY: &str = "crop";

/// Sets the crop box a NeRF snapshot is saved with (e.g. a trainer's
/// snapshot cropped to the viewer's box); no-op for other kinds.
pub fn set_snapshot_crop(s: &mut Snapshot, crop: Option<CropBox>) {
    if s.header.kind == "nerf"
        && let Some(meta) = s.header.meta.as_object_mut()
    {
        meta.insert(CROP_KEY.into(), serde_json::to_value(crop).expect("a crop box serialises"));
    }
}

impl NerfModel {
    /// A snapshot of kind `"nerf"`: configuration, step, scene frame, network
    /// parameters, occupancy grid and proposal networks, with Adam's moments
    /// when `adam` is given.
    pub fn to_snapshot(&self, adam: Option<&crate::adam::Adam>) -> Snapshot {
        Snapshot {
            header: SnapshotHeader {
                kind: "nerf".into(),
                config: serde_json::to_value(&self.config).expect("config serialises"),
                step: self.step,
                n_params: self.params.len(),
                groups: self.field.groups(),
                has_optimizer: adam.is_some(),
                meta: serde_json::json!({
                    "scene": self.frame,
                    "cascades": self.grid.cascades,
                    "grid_updates": self.grid.updates,
                    CROP_KEY: self.crop(),
                }),
                aux: std::iter::once(("occupancy".to_string(), self.grid.density.len()))
                    .chain(self.proposals.iter().enumerate().map(|(i, p)| (proposal_name(i), p.params.len())))
                    .collect(),
            },
            params: self.params.clone(),
            adam: adam.map(|a| (a.m.clone(), a.v.clone())),
            aux: std::iter::once(self.grid.density.clone())
                .chain(self.proposals.iter().map(|p| p.params.clone()))
                .collect(),
        }
    }

    /// The model of a `"nerf"` snapshot (Adam's moments, if any, are not
    /// read); `path` names the snapshot in errors. Fails on another kind, an
    /// invalid configuration or scene frame, or stored arrays whose sizes do
    /// not match the configuration.
    pub fn from_snapshot(s: &Snapshot, path: &Path) -> Result<Self> {
        let bad = |reason: String| NgpError::Snapshot { path: path.into(), reason };
        if s.header.kind != "nerf" {
            return Err(bad(format!("holds a {:?} model, not a NeRF", s.header.kind)));
        }
        let config: NerfConfig =
            serde_json::from_value(s.header.config.clone()).map_err(|e| bad(format!("bad NeRF config: {e}")))?;
        let frame: SceneFrame = serde_json::from_value(s.header.meta.get("scene").cloned().unwrap_or_default())
            .map_err(|e| bad(format!("bad scene frame: {e}")))?;
        let f = &frame;
        if !(f.aabb_scale.is_finite() && (1.0..=128.0).contains(&f.aabb_scale)) {
            return Err(bad(format!("bad scene frame: aabb_scale must be in 1..=128, got {}", f.aabb_scale)));
        }
        if !(f.scale.is_finite() && f.offset.iter().all(|o| o.is_finite())) {
            return Err(bad(format!("bad scene frame: scale {} and offset {:?} must be finite", f.scale, f.offset)));
        }
        // The parameter count before `new` allocates and initialises them:
        // a header's configuration may ask for gigabytes.
        config.validate().map_err(|e| bad(e.to_string()))?;
        let needed = match config.network {
            NetworkKind::Split => {
                NerfField::with_networks(&config.encoding, &config.density_network, &config.rgb_network, 4).n_params
            }
            NetworkKind::Single => crate::field_single::SingleNerfField::new(&config.encoding).n_params,
        };
        if needed != s.params.len() {
            return Err(bad(format!("{} parameters stored, the configuration needs {needed}", s.params.len())));
        }
        let mut m = Self::new(config, frame, 0).map_err(|e| bad(e.to_string()))?;
        debug_assert_eq!(m.params.len(), needed, "the field of `new`");
        m.params.copy_from_slice(&s.params);
        let occ = s.aux.first().ok_or_else(|| bad("no occupancy grid stored".into()))?;
        if occ.len() != m.grid.density.len() {
            return Err(bad(format!("occupancy grid of {} cells, expected {}", occ.len(), m.grid.density.len())));
        }
        m.grid.density.copy_from_slice(occ);
        for (l, prop) in m.proposals.iter_mut().enumerate() {
            let name = proposal_name(l);
            let i = s.header.aux.iter().position(|(n, _)| *n == name);
            let stored = i.and_then(|i| s.aux.get(i)).ok_or_else(|| bad(format!("no {name} network stored")))?;
            if stored.len() != prop.params.len() {
                return Err(bad(format!(
                    "{name} network of {} parameters, expected {}",
                    stored.len(),
                    prop.params.len()
                )));
            }
            prop.params.copy_from_slice(stored);
        }
        m.grid.updates = s.header.meta.get("grid_updates").and_then(|v| v.as_u64()).unwrap_or(16) as u32;
        m.grid.rebuild_bits();
        m.step = s.header.step;
        // Older snapshots have no crop box (null or absent: none).
        let crop: Option<CropBox> = serde_json::from_value(s.header.meta.get(CROP_KEY).cloned().unwrap_or_default())
            .map_err(|e| bad(format!("bad crop box: {e}")))?;
        m.set_crop(crop).map_err(|e| bad(format!("bad crop box: {e}")))?;
        Ok(m)
    }
}
