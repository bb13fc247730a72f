//! Neural radiance fields on the CPU: scenes, rays, the occupancy grid,
//! compositing, the trainer, rendering and evaluation.

pub mod camera;
pub mod camera_path;
pub mod colmap;
pub mod composite;
pub mod config;
pub mod crop;
pub mod export;
pub mod health;
pub mod keyframes;
pub mod model;
pub mod nerfstudio;
pub mod occupancy;
pub mod ops;
pub mod points;
pub mod render;
pub mod sampler;
pub mod scene;
pub mod schedule;
pub mod snapshot;
pub mod step;
pub mod step_sampler;
pub mod trainer;
