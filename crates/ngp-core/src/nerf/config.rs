//! The NeRF primitive's configuration: instant-ngp's defaults, tcnn-style
//! presets, and every range check of its options (the CLI parses flags
//! and leaves the ranges to [`NerfConfig::validate`]).

use serde::{Deserialize, Serialize};

use crate::config::{Activation, AdamConfig, HashGridConfig, Loss, MlpConfig};
use crate::error::{NgpError, Result};

/// The NeRF grid's default levels x features per level: instant-ngp's
/// configs/nerf/base.json at commit 3612ea5 (6 x 8), whose corners' features
/// share a cache line. On a 2-core AVX2 CPU it beat the paper's 16 x 2 on
/// lego: 28.99 against 28.34 dB after 3 minutes, 32.03 against 31.92 dB
/// after 10 (docs/BENCHMARKS.md, "Fewer, wider grid levels").
pub const DEFAULT_GRID: (u32, u32) = (6, 8);

/// Configuration of the NeRF primitive (instant-ngp's defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NerfConfig {
    /// The 3D hash grid (default: [`DEFAULT_GRID`] levels x features,
    /// T = 2^19, N_min = 16, N_max = 2048 x aabb_scale; instant-ngp's paper
    /// grid of 16 x 2 is [`HashGridConfig::nerf`], `--grid 16x2`).
    pub encoding: HashGridConfig,
    /// The density MLP (default 64 wide, 1 hidden layer); a preset's `network`.
    pub density_network: MlpConfig,
    /// The colour MLP (default 64 wide, 2 hidden layers, sigmoid output).
    pub rgb_network: MlpConfig,
    /// Adam's settings (default [`AdamConfig::default`]: learning rate 1e-2).
    pub optimizer: AdamConfig,
    /// Loss on each colour channel of a ray (default Huber, delta 0.1).
    pub loss: Loss,
    /// Compacted samples per training step; the ray batch adapts to it.
    pub target_samples: u32,
    /// instant-ngp's split networks, or the seed's single network.
    #[serde(default)]
    pub network: NetworkKind,
    /// Where rays are sampled: the occupancy grid (instant-ngp), uniform,
    /// or seed 001's proposal network.
    #[serde(default)]
    pub sampler: super::sampler::Sampler,
    /// A fixed number of rays per step instead of a batch adapted to
    /// `target_samples` (seed 001's protocol uses 8192).
    #[serde(default)]
    pub rays_per_step: Option<u32>,
    /// Weight of mip-NeRF 360's distortion loss on the main field's
    /// weights (0: off; mip-NeRF 360 uses 0.01).
    #[serde(default)]
    pub distortion_weight: f32,
    /// Unbounded scenes: mip-NeRF 360's contraction (L-infinity norm) of
    /// the frame around the unit cube, `x -> (2 - 1/|x|) x/|x|` outside
    /// it, so the whole space maps into the field's cube; rays are sampled
    /// from 0.02 to 1000 linearly in disparity. Needs the uniform or
    /// proposal sampler.
    #[serde(default)]
    pub contract: bool,
}

/// Which NeRF network a model uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum NetworkKind {
    /// Density MLP (-> log-density + 15 features) and colour MLP with SH(dir).
    #[default]
    Split,
    /// The seed's single network: 4 x 64 with a skip of f(x) into layer 4,
    /// softplus density and sigmoid colour heads, no view direction.
    Single,
}

impl NerfConfig {
    /// Defaults for a scene with `aabb_scale` (N_max = 2048 * aabb_scale).
    pub fn for_aabb_scale(aabb_scale: f32) -> Self {
        Self {
            encoding: HashGridConfig::nerf(aabb_scale).with_levels(DEFAULT_GRID.0, DEFAULT_GRID.1),
            density_network: MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() },
            rgb_network: MlpConfig {
                n_neurons: 64,
                n_hidden_layers: 2,
                output_activation: Activation::Sigmoid,
                ..Default::default()
            },
            optimizer: AdamConfig::default(),
            loss: Loss::Huber { delta: 0.1 },
            // instant-ngp uses 2^18; on a 2-core CPU 2^16 reaches a higher
            // PSNR in the same time (lego, 3 min: 28.02 vs 27.19 dB).
            target_samples: 1 << 16,
            network: NetworkKind::Split,
            sampler: super::sampler::Sampler::Occupancy,
            rays_per_step: None,
            distortion_weight: 0.0,
            contract: false,
        }
    }

    /// Applies a tiny-cuda-nn / instant-ngp style preset: `encoding`,
    /// `network` (density), `rgb_network`, `optimizer`, `loss`, and ours:
    /// `target_samples`.
    pub fn apply_json(&mut self, v: &serde_json::Value) -> std::result::Result<(), String> {
        use crate::config::{apply_encoding_json, apply_loss_json, apply_network_json, apply_optimizer_json};
        let obj = v.as_object().ok_or("the preset must be a JSON object")?;
        for k in obj.keys() {
            if !["encoding", "network", "rgb_network", "optimizer", "loss", "target_samples", "dir_encoding"]
                .contains(&k.as_str())
            {
                return Err(format!(
                    "unknown key `{k}` (expected one of: encoding, network, rgb_network, optimizer, loss, target_samples)"
                ));
            }
        }
        if let Some(e) = v.get("encoding") {
            apply_encoding_json(&mut self.encoding, e)?;
        }
        if let Some(n) = v.get("network") {
            apply_network_json(&mut self.density_network, n, "network")?;
        }
        if let Some(n) = v.get("rgb_network") {
            apply_network_json(&mut self.rgb_network, n, "rgb_network")?;
        }
        if let Some(o) = v.get("optimizer") {
            apply_optimizer_json(&mut self.optimizer, o)?;
        }
        if let Some(l) = v.get("loss") {
            apply_loss_json(&mut self.loss, l)?;
        }
        if let Some(t) = v.get("target_samples") {
            self.target_samples =
                t.as_u64().filter(|&x| x <= u32::MAX as u64).ok_or("`target_samples` must be an integer")? as u32;
        }
        Ok(())
    }

    /// Checks the grid (including its size), both networks, that
    /// `target_samples` is in 1024..=4194304, that `contract` is not asked
    /// of the occupancy sampler, and the ranges of the sampler's sample
    /// counts, `rays_per_step` and `distortion_weight`
    /// ([`NerfConfig::check_ranges`]).
    pub fn validate(&self) -> Result<()> {
        self.check_ranges().map_err(NgpError::InvalidConfig)?;
        self.encoding.validate()?;
        self.encoding.check_size(3)?;
        if self.contract && self.sampler == super::sampler::Sampler::Occupancy {
            return Err(NgpError::InvalidConfig(
                "scene contraction needs the uniform or proposal sampler (the occupancy grid covers the aabb only)"
                    .into(),
            ));
        }
        self.density_network.validate()?;
        self.rgb_network.validate()?;
        if !(1024..=(1 << 22)).contains(&self.target_samples) {
            return Err(NgpError::InvalidConfig(format!(
                "target_samples must be in 1024..=4194304, got {}",
                self.target_samples
            )));
        }
        Ok(())
    }

    /// The ranges of the sampler's sample counts (uniform 1..=1024 a ray;
    /// proposal N0 in 2..=512, 1 <= N1MIN <= N1MAX <= 512, a second level
    /// of at most 1024), of `rays_per_step` (1..=2^20) and of
    /// `distortion_weight` (finite, >= 0), each error naming its CLI flag.
    pub fn check_ranges(&self) -> std::result::Result<(), String> {
        use super::sampler::Sampler;
        match self.sampler {
            Sampler::Uniform { n } if !(1..=1024).contains(&n) => {
                return Err(format!("uniform samples per ray (--samples) must be in 1..=1024, got {n}"));
            }
            Sampler::Proposal(pc) => {
                let (n0, lo, hi) = (pc.n0, pc.n1_min, pc.n1_max);
                if !(2..=512).contains(&n0) || !(1..=512).contains(&lo) || hi < lo || hi > 512 {
                    return Err(format!(
                        "proposal samples (--samples) must be 2..=512 (N0) and 1 <= N1MIN <= N1MAX <= 512, \
                         got {n0},{lo},{hi}"
                    ));
                }
                if pc.n0b > 1024 {
                    return Err(format!("--proposal-b must be at most 1024, got {}", pc.n0b));
                }
            }
            _ => {}
        }
        if let Some(r) = self.rays_per_step
            && !(1..=(1 << 20)).contains(&r)
        {
            return Err(format!("--rays-per-step must be in 1..=1048576, got {r}"));
        }
        let w = self.distortion_weight;
        if !(w.is_finite() && w >= 0.0) {
            return Err(format!("--distortion must be >= 0, got {w}"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::sampler::{ProposalConfig, Sampler};

    /// The options' ranges are refused by the configuration itself, each
    /// naming its flag, so the CLI and embedders get the same errors.
    #[test]
    fn out_of_range_options_are_refused_naming_their_flag() {
        let ok = NerfConfig::for_aabb_scale(1.0);
        assert!(ok.validate().is_ok());
        let prop = |n0, n1_min, n1_max, n0b| {
            Sampler::Proposal(ProposalConfig { n0, n1_min, n1_max, n0b, ..Default::default() })
        };
        let cases = [
            (NerfConfig { sampler: Sampler::Uniform { n: 0 }, ..ok.clone() }, "--samples"),
            (NerfConfig { sampler: Sampler::Uniform { n: 1025 }, ..ok.clone() }, "--samples"),
            (NerfConfig { sampler: prop(1, 4, 4, 0), ..ok.clone() }, "--samples"),
            (NerfConfig { sampler: prop(32, 8, 4, 0), ..ok.clone() }, "--samples"),
            (NerfConfig { sampler: prop(32, 4, 4, 2000), ..ok.clone() }, "--proposal-b"),
            (NerfConfig { rays_per_step: Some(0), ..ok.clone() }, "--rays-per-step"),
            (NerfConfig { rays_per_step: Some((1 << 20) + 1), ..ok.clone() }, "--rays-per-step"),
            (NerfConfig { distortion_weight: -0.1, ..ok.clone() }, "--distortion"),
            (NerfConfig { distortion_weight: f32::NAN, ..ok.clone() }, "--distortion"),
        ];
        for (cfg, flag) in cases {
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(flag), "{e:?} should name {flag}");
        }
        assert!(NerfConfig { sampler: prop(32, 16, 32, 64), ..ok }.validate().is_ok());
    }
}
