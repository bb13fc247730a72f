//! The types an embedder needs most, in one import:
//! `use ngp_core::prelude::*;`.
//!
//! Each primitive follows the same path. Build a configuration (its
//! `Default` holds instant-ngp's numbers: [`ImageConfig`], [`SdfConfig`],
//! or [`NerfConfig::for_aabb_scale`] with the scene's `aabb_scale`, each
//! made of a [`HashGridConfig`], [`MlpConfig`]s, an [`AdamConfig`] and a
//! [`Loss`]), or read a preset with `from_file`. Load the training data: a
//! [`LinearImage`], a [`Mesh`], or a [`Scene`] (a NeRF scene folder). Make
//! a trainer: [`ImageTrainer::new`], [`SdfTrainer::new`], or, for a NeRF,
//! [`NerfModel::new`] in the scene's [`SceneFrame`] and then
//! [`NerfTrainer::new`]. Call its `train` with a [`Budget`] (steps and/or
//! seconds) and a callback that receives a [`Progress`] every few steps; a
//! NaN or infinite loss ends training with [`Diverged`], which converts
//! into [`NgpError`] so that `?` works in a function returning [`Result`].
//! Finally, `trainer.model.to_snapshot(Some(&trainer.adam))` gives a
//! [`Snapshot`] to `save`; [`Snapshot::load`] and the model's
//! `from_snapshot` ([`ImageModel`], [`SdfModel`], [`NerfModel`]) bring it
//! back, to render ([`ImageModel::render`], [`NerfModel::render_view`],
//! giving a [`RenderedView`]) or to extract a mesh.
//!
//! For instance, training a NeRF for a minute and saving it:
//!
//! ```no_run
//! use ngp_core::prelude::*;
//!
//! fn fit(dir: &std::path::Path) -> Result<()> {
//!     let scene = Scene::load(dir, "train")?;
//!     let config = NerfConfig::for_aabb_scale(scene.aabb_scale);
//!     let model = NerfModel::new(config, SceneFrame::of(&scene), 1337)?;
//!     let mut trainer = NerfTrainer::new(model, scene, 1337)?;
//!     trainer.train(Budget::seconds(60.0), 100, &mut |p, _, _| {
//!         println!("step {} loss {:.5} PSNR {:.2} dB", p.step, p.loss, p.psnr);
//!     })?;
//!     trainer.model.to_snapshot(Some(&trainer.adam)).save(&dir.join("nerf.ngp"))
//! }
//! ```
//!
//! [`Adam`] is a trainer's optimiser state: its moments go into the
//! snapshot when it is passed to `to_snapshot`.

pub use crate::adam::Adam;
pub use crate::config::{AdamConfig, HashGridConfig, ImageConfig, Loss, MlpConfig, SdfConfig};
pub use crate::error::{NgpError, Result};
pub use crate::image_io::LinearImage;
pub use crate::image_trainer::{ImageModel, ImageTrainer};
pub use crate::mesh::Mesh;
pub use crate::nerf::model::{NerfConfig, NerfModel, RenderedView, SceneFrame};
pub use crate::nerf::scene::Scene;
pub use crate::nerf::trainer::NerfTrainer;
pub use crate::progress::{Budget, Progress};
pub use crate::sdf::{SdfModel, SdfTrainer};
pub use crate::snapshot::Snapshot;
pub use crate::train::Diverged;
