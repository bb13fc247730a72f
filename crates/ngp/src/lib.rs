//! Instant neural graphics primitives in Rust: multiresolution hash
//! encodings with tiny MLPs that learn images, signed distance fields and
//! neural radiance fields.
//!
//! This crate is the library's front door. [`Trainer`] trains any primitive
//! (an image, an SDF of a mesh, a NeRF of a scene) on either backend (the
//! CPU path of [`ngp_core`], or the WGSL kernels of [`ngp_wgsl`] on any
//! Vulkan, Metal or DX12 GPU) behind one interface: step, train with
//! progress reports, snapshot, and the GPU's work per step. `ngp train`,
//! `ngp bench` and embedders use it; a feature one backend lacks is refused
//! when the trainer is made, with one message. [`capture`] turns photos or
//! a video into a scene folder by running COLMAP, and checks a capture.
//!
//! ```no_run
//! use ngp::{Backend, Trainer};
//! use ngp::core::config::SdfConfig;
//! use ngp::core::mesh::Mesh;
//! use ngp::core::progress::Budget;
//!
//! let mesh = Mesh::load(std::path::Path::new("bunny.obj"))?;
//! let mut t = Trainer::sdf(SdfConfig::default(), &mesh, 1337, &Backend::Cpu)?;
//! t.set_evaluations(250, None)?;
//! t.train(Budget::steps(1000), 100, &mut |e, _| match e {
//!     ngp::Event::Step(p, _batch) => println!("step {} loss {:.5} IoU {:?}", p.step, p.loss, p.iou),
//!     ngp::Event::Evaluated(ev) => println!("{ev}"),
//!     ngp::Event::Warning(w) => eprintln!("warning: {w}"),
//!     _ => {}
//! })?;
//! t.snapshot()?.save(std::path::Path::new("bunny.ngp"))?;
//! # Ok::<(), ngp::Error>(())
//! ```

#![warn(missing_docs)]

pub mod backend;
pub mod capture;
pub mod evaluate;
pub mod report;
pub mod trainer;
pub mod video;

pub use backend::{Device, NerfRenderer, SdfRenderer};
pub use evaluate::{Evaluation, NerfEvalViews};
/// The CPU path, the numerical oracle (models, trainers, scenes, meshes, snapshots).
pub use ngp_core as core;
/// The GPU path: WGSL compute kernels on wgpu.
pub use ngp_wgsl as gpu;
pub use report::{BatchStats, Event, ReportFn, StopReason};
pub use trainer::{Backend, Error, Primitive, Trainer};
