#![warn(missing_docs)]

//! # ngp-core
//!
//! Instant neural graphics primitives on the CPU: the multiresolution hash
//! encoding, tiny MLPs, spherical harmonics, Adam, losses, the fields built
//! from them, and the trainers. This crate is also the numerical oracle of
//! the GPU backend (`ngp-wgsl`).
//!
//! Fitting an image:
//!
//! ```
//! use ngp_core::config::ImageConfig;
//! use ngp_core::image_io::LinearImage;
//! use ngp_core::image_trainer::ImageTrainer;
//! use ngp_core::progress::Budget;
//!
//! let target = LinearImage::load("../../assets/pattern.png".as_ref())?;
//! let config = ImageConfig { batch_size: 4096, ..Default::default() };
//! let mut trainer = ImageTrainer::new(config, target, 1337)?;
//! trainer.train(Budget::steps(20), 10, &mut |p, _| {
//!     println!("step {} loss {:.5} PSNR {:.2} dB", p.step, p.loss, p.psnr);
//! })?; // a NaN or infinite loss is an error (`train::Diverged`), not a result
//! let dir = std::env::temp_dir();
//! trainer.model.render(64, 64).save(&dir.join("ngp-doc.png"))?;
//! trainer.model.to_snapshot(Some(&trainer.adam)).save(&dir.join("ngp-doc.ngp"))?;
//! # Ok::<(), ngp_core::NgpError>(())
//! ```

pub mod adam;
pub mod bench;
pub mod config;
pub mod error;
pub mod field;
pub mod field_block;
pub mod field_single;
pub mod grid;
pub mod image_io;
pub mod image_trainer;
pub mod mem;
pub mod mesh;
pub mod metrics;
pub mod mlp;
#[cfg(target_arch = "x86_64")]
pub(crate) mod mlp_amx;
pub mod nerf;
pub(crate) mod parallel;
pub mod prelude;
pub mod progress;
pub mod progressive;
pub mod rng;
pub mod sdf;
pub mod sh;
pub mod snapshot;
pub mod synth;
pub mod train;

pub use error::{NgpError, Result};

/// Whether `NGP_NO_SIMD=1` in the environment turns the hand-written SIMD
/// kernels off (the MLP forward, the hash-grid gather, Adam) for their
/// portable paths: CI runs the core tests so too, so that every path runs
/// somewhere whichever CPU the CI machine has. Read once.
pub fn simd_disabled() -> bool {
    static OFF: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *OFF.get_or_init(|| std::env::var_os("NGP_NO_SIMD").is_some_and(|v| v == "1"))
}

#[cfg(test)]
pub(crate) mod testutil {
    /// A 4-level grid small enough for finite-difference checks.
    pub fn small_grid() -> crate::config::HashGridConfig {
        crate::config::HashGridConfig {
            n_levels: 4,
            n_features_per_level: 2,
            log2_hashmap_size: 10,
            base_resolution: 4,
            per_level_scale: 2.0,
            hashed: true,
            lattice: crate::config::Lattice::Cubic,
        }
    }

    /// Central finite differences of `loss` at `params` for each index in
    /// `idx`, compared with `grad`. A ReLU kink within the step shows as two
    /// step sizes disagreeing; such indices are skipped, but at most 10% of
    /// them. Returns the indices checked.
    pub fn fd_check(
        loss: impl Fn(&[f32]) -> f64,
        params: &[f32],
        grad: &[f32],
        idx: &[usize],
        h: f32,
        tol: f64,
    ) -> Vec<usize> {
        let fd = |i: usize, h: f32| {
            let mut p = params.to_vec();
            p[i] += h;
            let up = loss(&p);
            p[i] -= 2.0 * h;
            (up - loss(&p)) / (2.0 * h as f64)
        };
        let mut checked = Vec::new();
        for &i in idx {
            let (a, b) = (fd(i, h), fd(i, h * 0.25));
            if (a - b).abs() > tol * (1.0 + a.abs()) {
                continue; // a kink between the two steps
            }
            let g = grad[i] as f64;
            assert!((a - g).abs() < tol * (1.0 + a.abs()), "parameter {i}: finite difference {a} vs gradient {g}");
            checked.push(i);
        }
        assert!(checked.len() * 10 >= idx.len() * 9, "too many kinks: {} of {}", idx.len() - checked.len(), idx.len());
        checked
    }
}
