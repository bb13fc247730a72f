//! A NeRF model: the field and its parameters, the occupancy grid, the
//! scene frame and the proposal networks. Its configuration is
//! [`super::config`], its renderer [`super::render`], its snapshots
//! [`super::snapshot`].

use serde::{Deserialize, Serialize};

pub use super::config::{NerfConfig, NetworkKind};
use super::crop::CropBox;
use super::occupancy::{MarchParams, OccupancyGrid};
pub use super::render::{LOD_MIN_WEIGHT, RenderOut, RenderQuality, RenderedView};
use crate::error::Result;
use crate::field::{NerfField, NerfNetwork};

/// Where the scene sits in the unit-cube frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneFrame {
    /// The scene's `aabb_scale` (1..=128): the side of its cube, centred on
    /// (0.5, 0.5, 0.5).
    pub aabb_scale: f32,
    /// Scale from the transforms' units into the unit-cube frame.
    pub scale: f32,
    /// Offset added after scaling.
    pub offset: [f32; 3],
    /// Images had alpha: evaluation composites on white (NeRF-synthetic).
    pub has_alpha: bool,
    /// The rotation applied before `scale` ([`Scene::rotation`](super::scene::Scene::rotation):
    /// COLMAP's up-alignment; identity for transforms files and in older
    /// snapshots, which did not record it).
    #[serde(default = "identity3")]
    pub rotation: [[f32; 3]; 3],
    /// The scene folder the model was trained on (absolute), when known:
    /// `ngp export --points` takes its training views from it.
    #[serde(default)]
    pub source: Option<std::path::PathBuf>,
}

fn identity3() -> [[f32; 3]; 3] {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

impl Default for SceneFrame {
    /// instant-ngp's default frame (scale 0.33, offset 0.5), no rotation.
    fn default() -> Self {
        Self { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: false, rotation: identity3(), source: None }
    }
}

impl SceneFrame {
    /// The frame a loaded scene sits in.
    pub fn of(scene: &super::scene::Scene) -> Self {
        Self {
            aabb_scale: scene.aabb_scale,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: scene.has_alpha,
            rotation: scene.rotation,
            source: std::fs::canonicalize(&scene.root).ok(),
        }
    }

    /// A unit-cube point in the scene's own coordinates (the transforms'
    /// frame, or the COLMAP model's world): `rotation^T (p - offset) / scale`.
    pub fn to_source(&self, p: [f32; 3]) -> [f32; 3] {
        let q = [0, 1, 2].map(|i| (p[i] - self.offset[i]) / self.scale);
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[0][i] * q[0] + r[1][i] * q[1] + r[2][i] * q[2])
    }

    /// A point of the scene's own coordinates in the unit-cube frame (the
    /// inverse of [`to_source`](Self::to_source)): `rotation q scale + offset`.
    pub fn from_source(&self, q: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| (r[i][0] * q[0] + r[i][1] * q[1] + r[i][2] * q[2]) * self.scale + self.offset[i])
    }

    /// A unit-cube direction in the scene's own coordinates (rotated back; unit length kept).
    pub fn dir_to_source(&self, d: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[0][i] * d[0] + r[1][i] * d[1] + r[2][i] * d[2])
    }
}

/// A NeRF model: the network and its parameters, the occupancy grid, the
/// scene frame and, with the proposal sampler, its networks. What a snapshot
/// holds, and what renders a view.
#[derive(Clone, Debug)]
pub struct NerfModel {
    /// The configuration it was built from.
    pub config: NerfConfig,
    /// The network (split or single).
    pub field: NerfNetwork,
    /// The network's parameters (`field.n_params()`).
    pub params: Vec<f32>,
    /// The occupancy grid (density per cell, cascades over the aabb).
    pub grid: OccupancyGrid,
    /// Where the scene sits in the unit-cube frame.
    pub frame: SceneFrame,
    /// The ray marcher's constants (aabb, step sizes, cone angle) for this frame.
    pub march: MarchParams,
    /// The proposal sampler's networks, one per level (with `Sampler::Proposal`).
    pub proposals: Vec<super::sampler::ProposalNet>,
    /// Training steps taken.
    pub step: u32,
    /// The crop box, in the scene's coordinates ([`set_crop`](Self::set_crop)).
    crop: Option<CropBox>,
}

impl NerfModel {
    /// A fresh model (parameters from `seed`, every occupancy cell occupied)
    /// for `config` in `frame`. Fails if the configuration is invalid or its
    /// parameters would not fit in memory (checked before allocating them).
    pub fn new(config: NerfConfig, frame: SceneFrame, seed: u64) -> Result<Self> {
        config.validate()?;
        let field = match config.network {
            NetworkKind::Split => NerfNetwork::Split(NerfField::with_networks(
                &config.encoding,
                &config.density_network,
                &config.rgb_network,
                4,
            )),
            NetworkKind::Single => NerfNetwork::Single(crate::field_single::SingleNerfField::new(&config.encoding)),
        };
        // Refused before the parameters are allocated (a configuration may ask for gigabytes).
        let n = field.n_params();
        crate::mem::check_fits(&format!("a NeRF model of {n} parameters"), n as u64 * 4)
            .map_err(crate::NgpError::InvalidConfig)?;
        let params = field.init_params(seed);
        let grid = OccupancyGrid::new(frame.aabb_scale);
        let march = MarchParams::new(frame.aabb_scale, grid.cascades);
        let proposals = match config.sampler {
            super::sampler::Sampler::Proposal(pc) => {
                let levels = 1 + (pc.n0b > 0) as usize;
                (0..levels).map(|l| super::sampler::ProposalNet::new(seed, l)).collect()
            }
            _ => Vec::new(),
        };
        Ok(Self { config, field, params, grid, frame, march, proposals, step: 0, crop: None })
    }

    /// The crop box outside which the model is empty, in the scene's
    /// coordinates ([`super::crop`]).
    pub fn crop(&self) -> Option<CropBox> {
        self.crop
    }

    /// Crops the model to `crop` (in the scene's coordinates; `None`
    /// removes it): rays are clipped to it in rendering, evaluation, point
    /// export and training, and mesh export zeroes the density outside.
    /// Fails on a box that is not finite or has `min >= max` on an axis.
    /// (The map into the box is taken from `frame` now: set the crop again
    /// after changing the frame.)
    pub fn set_crop(&mut self, crop: Option<CropBox>) -> Result<()> {
        if let Some(c) = &crop {
            c.validate()?;
        }
        self.march.crop = crop.map(|c| c.to_map(&self.frame));
        self.crop = crop;
        Ok(())
    }

    /// Whether the unit-cube point `p` lies in the crop box (true without one).
    #[inline]
    pub fn in_crop(&self, p: [f32; 3]) -> bool {
        self.march.crop.is_none_or(|c| c.contains(p))
    }

    /// Unit-cube frame position -> field input in [0, 1]^3 over the aabb.
    #[inline]
    pub fn to_field(&self, p: [f32; 3]) -> [f32; 3] {
        if self.config.contract {
            // x in [-1, 1]^3 over the unit cube; outside, contracted into [-2, 2]^3.
            let x = [(p[0] - 0.5) * 2.0, (p[1] - 0.5) * 2.0, (p[2] - 0.5) * 2.0];
            let m = x[0].abs().max(x[1].abs()).max(x[2].abs());
            let f = if m <= 1.0 { 1.0 } else { (2.0 - 1.0 / m) / m };
            return x.map(|v| (v * f + 2.0) * 0.25);
        }
        let (lo, s) = (self.march.aabb_lo, 1.0 / (self.march.aabb_hi - self.march.aabb_lo));
        [(p[0] - lo) * s, (p[1] - lo) * s, (p[2] - lo) * s]
    }

    /// Background colour of evaluation renders.
    pub fn eval_background(&self) -> [f32; 3] {
        if self.frame.has_alpha { [1.0; 3] } else { [0.0; 3] }
    }

    /// Makes `dst` a copy of this model, reusing its parameter and
    /// occupancy buffers where their sizes match (copied on the pool's
    /// threads): for a viewer publishing a model every few steps. A lego
    /// model's `clone()` takes 32-35 ms on one core of a 2-core Xeon (a
    /// fresh 46 MB allocation, page-faulted in); a copy into an existing
    /// one of 10 ms on one core.
    pub fn copy_to(&self, dst: &mut NerfModel) {
        use rayon::prelude::*;
        fn copy(dst: &mut Vec<f32>, src: &[f32]) {
            if dst.len() == src.len() {
                dst.par_chunks_mut(1 << 16).zip(src.par_chunks(1 << 16)).for_each(|(d, s)| d.copy_from_slice(s));
            } else {
                *dst = src.to_vec();
            }
        }
        // Every field named, so that a new one cannot be forgotten here.
        let NerfModel { config, field, params, grid, frame, march, proposals, step, crop } = self;
        let OccupancyGrid { cascades, density, bits, updates } = grid;
        copy(&mut dst.params, params);
        copy(&mut dst.grid.density, density);
        dst.grid.bits.clone_from(bits);
        (dst.grid.cascades, dst.grid.updates) = (*cascades, *updates);
        if dst.proposals.len() == proposals.len() {
            for (d, s) in dst.proposals.iter_mut().zip(proposals) {
                let super::sampler::ProposalNet { field, params } = s;
                d.field = field.clone();
                copy(&mut d.params, params);
            }
        } else {
            dst.proposals = proposals.clone();
        }
        (dst.config, dst.field, dst.frame, dst.march, dst.step, dst.crop) =
            (config.clone(), field.clone(), frame.clone(), *march, *step, *crop);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HashGridConfig;
    use crate::nerf::camera::Ray;
    use crate::nerf::camera::ray;
    use crate::nerf::scene::Frame;
    use crate::snapshot::{Snapshot, SnapshotHeader};
    use std::path::Path;

    fn tiny() -> (NerfModel, Frame) {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = crate::nerf::scene::Scene::load(&dir, "test").unwrap();
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        let mut m = NerfModel::new(NerfConfig::for_aabb_scale(1.0), frame, 7).unwrap();
        // Some empty space, so rays stop at different samples.
        for (i, d) in m.grid.density.iter_mut().enumerate() {
            *d = if (i / 300) % 3 == 0 { 1.0 } else { 0.0 };
        }
        m.grid.rebuild_bits();
        (m, scene.frames[0].clone())
    }

    #[test]
    fn fuzz_regression_a_snapshot_header_cannot_ask_for_gigabytes() {
        // fuzz/regressions/snapshot/nerf-6gib-grid: a header whose
        // configuration needs 1.6e9 parameters, with none stored; `new`
        // allocated and initialised 6 GiB before the count was compared.
        let mut config = NerfConfig::for_aabb_scale(1.0);
        config.encoding = HashGridConfig {
            n_levels: 3,
            n_features_per_level: 8,
            log2_hashmap_size: 26,
            base_resolution: 1024,
            per_level_scale: 1.0,
            hashed: true,
            lattice: crate::config::Lattice::Cubic,
        };
        let frame =
            SceneFrame { aabb_scale: 1.0, scale: 0.33, offset: [0.5; 3], has_alpha: true, ..Default::default() };
        let snap = |config: &NerfConfig, frame: &SceneFrame| Snapshot {
            header: SnapshotHeader {
                kind: "nerf".into(),
                config: serde_json::to_value(config).unwrap(),
                step: 0,
                n_params: 0,
                groups: Vec::new(),
                has_optimizer: false,
                meta: serde_json::json!({ "scene": frame }),
                aux: Vec::new(),
            },
            params: Vec::new(),
            adam: None,
            aux: Vec::new(),
        };
        let p = Path::new("big.ngp");
        let e = NerfModel::from_snapshot(&snap(&config, &frame), p).unwrap_err().to_string();
        assert!(e.contains("big.ngp") && e.contains("0 parameters stored, the configuration needs 16106"), "{e}");
        // A scene frame out of range is named.
        let far = SceneFrame { aabb_scale: 1e9, ..frame };
        let e = NerfModel::from_snapshot(&snap(&NerfConfig::for_aabb_scale(1.0), &far), p).unwrap_err().to_string();
        assert!(e.contains("aabb_scale must be in 1..=128, got 1000000000"), "{e}");
    }

    #[test]
    fn copy_to_makes_an_equal_model_whatever_it_overwrites() {
        let (mut m, _) = tiny();
        m.step = 17;
        m.grid.updates = 3;
        m.params.iter_mut().enumerate().for_each(|(i, p)| *p = i as f32 * 1e-6);
        let same = |a: &NerfModel, b: &NerfModel| {
            assert_eq!(a.params, b.params);
            assert_eq!(
                (&a.grid.density, &a.grid.bits, a.grid.updates),
                (&b.grid.density, &b.grid.bits, b.grid.updates)
            );
            assert_eq!((&a.config, a.step, a.proposals.len()), (&b.config, b.step, b.proposals.len()));
            for (p, q) in a.proposals.iter().zip(&b.proposals) {
                assert_eq!(p.params, q.params);
            }
        };
        // Over a model of the same shape (buffers reused) ...
        let (mut dst, _) = tiny();
        let ptr = dst.params.as_ptr();
        m.copy_to(&mut dst);
        same(&m, &dst);
        assert_eq!(dst.params.as_ptr(), ptr, "the parameter buffer is reused");
        // ... and over one of another shape (the proposal sampler).
        let sampler = crate::nerf::sampler::Sampler::Proposal(Default::default());
        let cfg = NerfConfig { sampler, ..NerfConfig::for_aabb_scale(1.0) };
        let prop = NerfModel::new(cfg, m.frame.clone(), 1).unwrap();
        assert!(!prop.proposals.is_empty());
        let mut other = prop.clone();
        m.copy_to(&mut other);
        same(&m, &other);
        // A proposal model over this one, and over a proposal model.
        let mut back = m.clone();
        prop.copy_to(&mut back);
        same(&prop, &back);
        let mut again = NerfModel::new(prop.config.clone(), m.frame.clone(), 2).unwrap();
        prop.copy_to(&mut again);
        same(&prop, &again);
    }

    #[test]
    fn rendering_does_not_depend_on_threads_or_batching() {
        let (m, f) = tiny();
        let k = f.intrinsics.resized(20, 13);
        let rays: Vec<Ray> = (0..13)
            .flat_map(|y| (0..20).map(move |x| (x, y)))
            .map(|(x, y)| ray(&f, &k, x as f32 + 0.5, y as f32 + 0.5))
            .collect();
        let run = |threads: usize, rays: &[Ray]| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let n = rays.len();
            let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
            let s = pool
                .install(|| m.render(rays, [1.0; 3], 0.01, RenderQuality::Eval, RenderOut::of(&mut c, &mut d, &mut o)));
            (c, d, o, s)
        };
        let a = run(1, &rays);
        let b = run(3, &rays);
        assert_eq!((&a.0, &a.1, &a.2, a.3), (&b.0, &b.1, &b.2, b.3));
        assert!(a.3 > 0 && a.2.iter().any(|&o| o > 0.01), "nothing rendered");
        // The interactive variant without a cone: the same image up to rounding.
        let n = rays.len();
        let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
        m.render(
            &rays,
            [1.0; 3],
            0.01,
            RenderQuality::Interactive { cone_angle: 0.0 },
            RenderOut::of(&mut c, &mut d, &mut o),
        );
        let diff = c.iter().zip(&a.0).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(diff < 1e-3, "lod render differs by {diff}");
        // Each ray alone gives its pixel of the batch.
        for i in [0, 77, 259] {
            let one = run(1, &rays[i..i + 1]);
            assert_eq!((one.0.as_slice(), one.1[0], one.2[0]), (&a.0[i * 3..i * 3 + 3], a.1[i], a.2[i]), "ray {i}");
        }
    }

    #[test]
    fn occupancy_and_proposal_views() {
        let (m, f) = tiny();
        let k = f.intrinsics.resized(16, 16);
        let rays: Vec<Ray> = (0..16).map(|x| ray(&f, &k, x as f32 + 0.5, 8.5)).collect();
        let occ = m.trace_occupancy(&rays);
        assert!(occ.iter().any(|h| h.is_some()));
        assert!(occ.iter().flatten().all(|&(t, a)| t > 0.0 && a < 3));
        // Not the proposal sampler: no proposal view.
        assert!(m.proposal_density(&rays).is_none());
        let cfg = NerfConfig {
            sampler: super::super::sampler::Sampler::Proposal(Default::default()),
            ..NerfConfig::for_aabb_scale(1.0)
        };
        let p = NerfModel::new(cfg, m.frame.clone(), 1).unwrap();
        let v = p.proposal_density(&rays).unwrap();
        assert_eq!(v.len(), rays.len());
        assert!(v.iter().all(|&(o, d)| (0.0..=1.0).contains(&o) && d >= 0.0));
        assert!(v.iter().any(|&(o, _)| o > 0.0));
    }
}
