//! The SDF primitive: a 3D hash grid and an MLP learn a mesh's signed
//! distance in the unit cube, from samples as instant-ngp draws them (4/8
//! on the surface, 3/8 near it, 1/8 uniform in the mesh's bounds) plus the
//! seed's Eikonal term. [`render`] sphere-traces views, [`eval`] measures
//! IoU, Chamfer distance and normal consistency, and [`SdfModel::extract_mesh`]
//! runs marching cubes on the zero level set.
//!
//! The Eikonal gradient uses a finite-difference gradient: grad f(x) is
//! estimated from four evaluations at the vertices of a tetrahedron around x,
//! `g = sum_k e_k f(x + h e_k) / (4h)` with `e_k` in {(1,-1,-1), (-1,-1,1),
//! (-1,1,-1), (1,1,1)}, exact for linear f. The penalty
//! `lambda * (|g| - 1)^2` is then an ordinary function of four field outputs,
//! and its gradient flows back through the usual backward pass.

pub mod eval;
pub mod render;

use std::path::Path;

use glam::Vec3;
use rayon::prelude::*;

use crate::adam::{Adam, ParamGroup};
use crate::config::SdfConfig;
use crate::error::{NgpError, Result};
use crate::field::{ImageField, ImageScratch};
use crate::field_block::{fill_levels, step_by_level};
use crate::grid::GridScratch;
use crate::mesh::bvh::Bvh;
use crate::mesh::mcubes::{self, GridSpec};
use crate::mesh::{Aabb, Mesh, SurfaceSampler, UnitTransform};
use crate::parallel::{CHUNK, Workers};
use crate::progress::{Budget, Progress};
use crate::rng::Pcg32;
use crate::snapshot::{Snapshot, SnapshotHeader};
use crate::train::{ImmediateStats, StepReport};

/// The tetrahedron of the finite-difference gradient.
pub const TETRA: [Vec3; 4] =
    [Vec3::new(1.0, -1.0, -1.0), Vec3::new(-1.0, -1.0, 1.0), Vec3::new(-1.0, 1.0, -1.0), Vec3::new(1.0, 1.0, 1.0)];
/// Step of the Eikonal gradient: 8 cells of the finest default level, so
/// the term constrains the field's gradient at the scale of the surface,
/// not the hash tables' cell-to-cell noise (a step of half a cell trained
/// markedly worse on a test sphere).
pub const EIKONAL_H: f32 = 1.0 / 256.0;
/// Step of the normals used for shading and exported meshes (two cells of the finest level).
pub const NORMAL_H: f32 = 1.0 / 1024.0;

/// Where an SDF's distances come from for mesh export: the model on the
/// CPU, or a copy of it on a device.
pub trait DistanceField: Sync {
    /// `out[i]` = the signed distance at unit-cube point `pts[i]`, for a
    /// batch of any size.
    fn distances(&self, pts: &[Vec3], out: &mut [f32]) -> Result<()>;
}

impl DistanceField for SdfModel {
    fn distances(&self, pts: &[Vec3], out: &mut [f32]) -> Result<()> {
        SdfModel::distances(self, pts, out);
        Ok(())
    }
}

/// Unit normals at unit-cube points from `field`'s finite-difference
/// gradient (the tetrahedron of [`TETRA`], step [`NORMAL_H`]).
pub fn normals_on(field: &dyn DistanceField, pts: &[Vec3]) -> Result<Vec<Vec3>> {
    let probe: Vec<Vec3> = pts.par_iter().flat_map_iter(|&p| TETRA.map(|e| p + e * NORMAL_H)).collect();
    let mut d = vec![0f32; probe.len()];
    field.distances(&probe, &mut d)?;
    Ok(d.chunks_exact(4).map(tetra_normal).collect())
}

/// The unit normal of the tetrahedral differences `f` (+y where they vanish).
pub(crate) fn tetra_normal(f: &[f32]) -> Vec3 {
    (0..4).fold(Vec3::ZERO, |g, k| g + TETRA[k] * f[k]).normalize_or(Vec3::Y)
}

/// A trained (or training) SDF: what a snapshot holds.
#[derive(Clone, Debug)]
pub struct SdfModel {
    /// The configuration it was built from.
    pub config: SdfConfig,
    /// The 3D grid + MLP, with one output: the signed distance (negative
    /// inside), in unit-cube units.
    pub field: ImageField,
    /// The field's parameters (`field.n_params`).
    pub params: Vec<f32>,
    /// Maps the source mesh into the unit cube the field lives in.
    pub transform: UnitTransform,
    /// The mesh's bounds (grown by 0.5%) in the unit cube: where samples were drawn.
    pub region: Aabb,
    /// Training steps taken.
    pub step: u32,
}

impl SdfModel {
    /// A fresh model (parameters from `seed`) for `config`, of a mesh mapped by
    /// `transform` whose samples lie in `region`. Fails if the configuration is
    /// invalid.
    pub fn new(config: SdfConfig, transform: UnitTransform, region: Aabb, seed: u64) -> Result<Self> {
        config.validate()?;
        let field = ImageField::with_dims(&config.encoding, &config.network, 1, 3);
        let params = field.init_params(seed);
        Ok(Self { config, field, params, transform, region, step: 0 })
    }

    /// Signed distances at unit-cube points (in parallel).
    pub fn distances(&self, pts: &[Vec3], out: &mut [f32]) {
        assert_eq!(pts.len(), out.len());
        out.par_chunks_mut(1024).zip(pts.par_chunks(1024)).for_each_init(
            || (ImageScratch { grid: GridScratch::no_grad(), ..Default::default() }, Vec::new()),
            |(s, pos), (o, p)| self.distances_with(p, o, s, pos),
        );
    }

    /// Signed distances at unit-cube points, returned.
    pub fn distances_at(&self, pts: &[Vec3]) -> Vec<f32> {
        let mut out = vec![0f32; pts.len()];
        self.distances(pts, &mut out);
        out
    }

    /// Signed distances on the calling thread, reusing `s` and `pos`.
    pub fn distances_with(&self, pts: &[Vec3], out: &mut [f32], s: &mut ImageScratch, pos: &mut Vec<f32>) {
        for (o, p) in out.chunks_mut(CHUNK).zip(pts.chunks(CHUNK)) {
            pos.clear();
            pos.extend(p.iter().flat_map(|q| q.to_array()));
            self.field.forward(&self.params, pos, p.len(), s);
            o.copy_from_slice(s.mlp.output());
        }
    }

    /// Unit normals (the normalised finite-difference gradient) at unit-cube
    /// points, on the calling thread (see [`normals_on`] for a batch).
    pub fn normals_with(&self, pts: &[Vec3], s: &mut ImageScratch, pos: &mut Vec<f32>) -> Vec<Vec3> {
        let probe: Vec<Vec3> = pts.iter().flat_map(|&p| TETRA.map(|e| p + e * NORMAL_H)).collect();
        let mut d = vec![0f32; probe.len()];
        self.distances_with(&probe, &mut d, s, pos);
        d.chunks_exact(4).map(tetra_normal).collect()
    }

    /// Marching cubes of the zero level set over the sample region (where
    /// the field was trained; outside it counts as outside) at `res` cells
    /// along its longest side, with normals from the field's gradient, in
    /// the source mesh's coordinates (`in_source`) or the unit cube.
    pub fn extract_mesh(&self, res: usize, in_source: bool) -> Result<Mesh> {
        self.extract_mesh_on(self, res, in_source)
    }

    /// [`SdfModel::extract_mesh`] with the field's distances from `field`
    /// (this model on the CPU, or its copy on a device).
    pub fn extract_mesh_on(&self, field: &dyn DistanceField, res: usize, in_source: bool) -> Result<Mesh> {
        struct F<'a>(&'a dyn DistanceField);
        impl mcubes::Field for F<'_> {
            fn eval(&self, p: &[Vec3], out: &mut [f32]) -> std::result::Result<(), String> {
                self.0.distances(p, out).map_err(|e| e.to_string())
            }
            fn may_cross(&self, b: &Aabb, centre: f32) -> bool {
                // A learned SDF is only roughly 1-Lipschitz: keep a margin
                // of a quarter of the block plus a cell of the finest level.
                centre.abs() <= 1.25 * 0.5 * b.diag().length() + 1.0 / 2048.0
            }
        }
        let mut m = mcubes::extract(GridSpec::cubic(self.region, res), &F(field)).map_err(NgpError::Other)?;
        m.normals = Some(normals_on(field, &m.positions)?);
        if in_source {
            for p in &mut m.positions {
                *p = self.transform.from_unit(*p);
            }
        }
        Ok(m)
    }

    /// A snapshot of kind `"sdf"`: configuration, step, parameters, the mesh
    /// transform and sample region, with Adam's moments when `adam` is given.
    pub fn to_snapshot(&self, adam: Option<&Adam>) -> Snapshot {
        Snapshot {
            header: SnapshotHeader {
                kind: "sdf".into(),
                config: serde_json::to_value(&self.config).expect("config serialises"),
                step: self.step,
                n_params: self.params.len(),
                groups: self.field.groups(),
                has_optimizer: adam.is_some(),
                meta: serde_json::json!({
                    "transform": self.transform,
                    "region": [self.region.min.to_array(), self.region.max.to_array()],
                }),
                aux: Vec::new(),
            },
            params: self.params.clone(),
            adam: adam.map(|a| (a.m.clone(), a.v.clone())),
            aux: Vec::new(),
        }
    }

    /// The model of an `"sdf"` snapshot (Adam's moments, if any, are not read);
    /// `path` names the snapshot in errors. Fails on another kind, an invalid
    /// configuration, transform or region, or a parameter count that does not
    /// match the configuration.
    pub fn from_snapshot(s: &Snapshot, path: &Path) -> Result<Self> {
        let bad = |reason: String| NgpError::Snapshot { path: path.into(), reason };
        if s.header.kind != "sdf" {
            return Err(bad(format!("holds a {:?} model, not an SDF", s.header.kind)));
        }
        let config: SdfConfig =
            serde_json::from_value(s.header.config.clone()).map_err(|e| bad(format!("bad SDF config: {e}")))?;
        config.validate().map_err(|e| bad(e.to_string()))?;
        let transform: UnitTransform = serde_json::from_value(s.header.meta["transform"].clone())
            .map_err(|e| bad(format!("bad mesh transform: {e}")))?;
        let region: [[f32; 3]; 2] = serde_json::from_value(s.header.meta["region"].clone())
            .map_err(|e| bad(format!("bad sample region: {e}")))?;
        if !(transform.scale.is_finite() && transform.scale > 0.0) {
            return Err(bad("bad mesh transform scale".into()));
        }
        if !transform.center.iter().all(|c| c.is_finite()) {
            return Err(bad(format!("bad mesh transform centre {:?}", transform.center)));
        }
        if !(region.iter().flatten().all(|x| x.is_finite()) && (0..3).all(|k| region[0][k] <= region[1][k])) {
            return Err(bad(format!("bad sample region {region:?}: it must be a finite box, min <= max")));
        }
        let field = ImageField::with_dims(&config.encoding, &config.network, 1, 3);
        if field.n_params != s.params.len() {
            return Err(bad(format!(
                "{} parameters stored, the configuration needs {}",
                s.params.len(),
                field.n_params
            )));
        }
        let mut params = crate::mem::zeroed_f32(s.params.len());
        params.copy_from_slice(&s.params);
        let region = Aabb { min: region[0].into(), max: region[1].into() };
        Ok(Self { config, field, params, transform, region, step: s.header.step })
    }
}

/// The ground truth of a mesh in the unit cube: its BVH (distances and
/// winding numbers) and a surface sampler.
#[derive(Clone, Debug)]
pub struct MeshTruth {
    /// The mesh, mapped into the unit cube.
    pub mesh: Mesh,
    /// Distance and winding-number queries of `mesh`.
    pub bvh: Bvh,
    /// Area-uniform samples of `mesh`'s surface.
    pub sampler: SurfaceSampler,
    /// The map from the source mesh into the unit cube.
    pub transform: UnitTransform,
    /// Where training samples are drawn: `mesh`'s bounds grown by 0.5% of their
    /// diagonal, within the unit cube.
    pub region: Aabb,
}

impl MeshTruth {
    /// Normalises `source` into the unit cube (instant-ngp's rule) and builds the queries.
    pub fn new(source: &Mesh) -> Self {
        let transform = source.unit_transform();
        Self::with_transform(source, transform)
    }

    /// As `new` with a given transform (that of a snapshot being evaluated).
    pub fn with_transform(source: &Mesh, transform: UnitTransform) -> Self {
        let mesh = source.transformed(&transform);
        let region = mesh.sample_region();
        Self { bvh: Bvh::new(&mesh), sampler: SurfaceSampler::new(&mesh), mesh, transform, region }
    }

    /// Signed distance (negative inside by winding number) of a point whose
    /// distance to the surface is at most `bound`.
    pub fn signed_distance(&self, p: Vec3, bound: f32) -> f32 {
        self.bvh.signed_distance_within(p, bound)
    }

    /// One training sample of `kind` and its signed distance.
    fn training_sample(&self, kind: Kind, region: &Aabb, rng: &mut Pcg32) -> (Vec3, f32) {
        match kind {
            Kind::Surface => (self.sampler.sample(rng).0, 0.0),
            Kind::Near => {
                let s = near_scale();
                let mut logistic = || {
                    let u = rng.next_f32().clamp(LOGISTIC_CLAMP, 1.0 - LOGISTIC_CLAMP);
                    s * (u / (1.0 - u)).ln()
                };
                let off = Vec3::new(logistic(), logistic(), logistic());
                let p = self.sampler.sample(rng).0 + off;
                (p, self.signed_distance(p, near_bound(off.length())))
            }
            Kind::Uniform => {
                let u = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
                let p = region.min + u * region.diag();
                (p, self.signed_distance(p, f32::INFINITY))
            }
        }
    }

    /// A batch of instant-ngp's training samples (4/8 surface, 3/8 near,
    /// 1/8 uniform in `region`) for step `step`: positions (`batch x 3`)
    /// and signed distances, the same whatever the thread count: the CPU's
    /// whole batch at once (the GPU draws its own, from the same
    /// distribution, `ngp_wgsl::sdf_sample`; its `sdf_step_cpu` example
    /// times this as the host work the GPU step no longer does).
    pub fn sample_batch(&self, region: &Aabb, batch: usize, seed: u64, step: u32) -> (Vec<f32>, Vec<f32>) {
        let step_seed = seed ^ ((step as u64) << 20);
        let mut pos = vec![0f32; batch * 3];
        let mut target = vec![0f32; batch];
        pos.par_chunks_mut(CHUNK * 3).zip(target.par_chunks_mut(CHUNK)).enumerate().for_each(|(c, (p, t))| {
            let mut rng = Pcg32::new(step_seed, (c * CHUNK) as u64);
            for (k, tk) in t.iter_mut().enumerate() {
                let (q, d) = self.training_sample(kind(c * CHUNK + k), region, &mut rng);
                p[k * 3..k * 3 + 3].copy_from_slice(&q.to_array());
                *tk = d;
            }
        });
        (pos, target)
    }
}

/// The Eikonal penalty `(|g| - 1)^2` of one point from the field `f` at
/// its four probes (`g` the tetrahedral difference, step [`EIKONAL_H`]);
/// writes `dL/df_k` of `scale` times it into `d_f` and returns the penalty
/// (unscaled). The CPU trainer's rule, mirrored by the GPU's eikonal.wgsl.
pub fn eikonal_penalty(f: &[f32], scale: f32, d_f: &mut [f32]) -> f32 {
    let g = (0..4).fold(Vec3::ZERO, |g, k| g + TETRA[k] * f[k]) / (4.0 * EIKONAL_H);
    let len = g.length().max(1e-12);
    let dg = g * (scale * 2.0 * (len - 1.0) / len);
    for k in 0..4 {
        d_f[k] = dg.dot(TETRA[k]) / (4.0 * EIKONAL_H);
    }
    (len - 1.0) * (len - 1.0)
}

/// Points of the Eikonal term in a batch of `batch` samples: its uniform
/// samples (index 7 of every 8).
pub fn eikonal_points(batch: usize) -> usize {
    batch / KIND_PERIOD
}

/// The Eikonal term's probes of a batch's positions (`n x 3`, laid out as
/// [`MeshTruth::sample_batch`] draws them): the four tetrahedron points
/// `p + EIKONAL_H e_k` of each uniform sample, `4 x 3` floats per sample,
/// in order (the points the CPU trainer's term uses).
pub fn eikonal_probes(pos: &[f32]) -> Vec<f32> {
    let uniform = pos.chunks_exact(3).enumerate().filter(|(i, _)| kind(*i) == Kind::Uniform);
    uniform.flat_map(|(_, p)| eikonal_probe(Vec3::new(p[0], p[1], p[2])).map(|q| q.to_array())).flatten().collect()
}

/// The Eikonal term's four probes of one point: `p + EIKONAL_H e_k`.
pub fn eikonal_probe(p: Vec3) -> [Vec3; 4] {
    TETRA.map(|e| p + e * EIKONAL_H)
}

/// The instant-ngp sample kinds, in a pattern of [`KIND_PERIOD`] batch
/// indices: [`SURFACE_KINDS`] surface samples, then [`NEAR_KINDS`] near
/// ones, then one uniform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    /// A point on the surface, drawn by area; its target is 0.
    Surface,
    /// A surface point plus a logistic offset ([`near_scale`]).
    Near,
    /// A point uniform in the sample region (where the Eikonal term probes).
    Uniform,
}

/// Batch indices of one pattern of kinds.
pub const KIND_PERIOD: usize = 8;
/// Surface samples at the start of each pattern.
pub const SURFACE_KINDS: usize = 4;
/// Near samples after them (the last index of the pattern is uniform).
pub const NEAR_KINDS: usize = 3;

/// Which of the instant-ngp sample kinds batch index `i` is.
pub fn kind(i: usize) -> Kind {
    match i % KIND_PERIOD {
        r if r < SURFACE_KINDS => Kind::Surface,
        r if r < SURFACE_KINDS + NEAR_KINDS => Kind::Near,
        _ => Kind::Uniform,
    }
}

/// Standard deviation of the near-surface offsets: instant-ngp's
/// `bounding_radius / 1024` with the bounding radius of the unit cube.
pub const NEAR_STDDEV: f32 = 0.866_025_4 / 1024.0;

/// The logistic distribution's scale of each near-surface offset's
/// coordinates: `NEAR_STDDEV * sqrt(3) / pi`, so their stddev is `NEAR_STDDEV`.
pub fn near_scale() -> f32 {
    NEAR_STDDEV * 3f32.sqrt() / std::f32::consts::PI
}

/// A near sample's uniform draw is clamped to `[c, 1 - c]` before the
/// logistic's inverse CDF, so offsets stay finite.
pub const LOGISTIC_CLAMP: f32 = 1e-7;
/// Relative slack of a near sample's search bound over its offset's length.
pub const NEAR_BOUND_SCALE: f32 = 1.0001;
/// Absolute slack of a near sample's search bound.
pub const NEAR_BOUND_EPS: f32 = 1e-7;

/// The distance within which a near sample, offset by `offset_len` from a
/// surface point, has its closest point: the bound of its signed-distance
/// query (the GPU's sampler uses the same).
pub fn near_bound(offset_len: f32) -> f32 {
    offset_len * NEAR_BOUND_SCALE + NEAR_BOUND_EPS
}

/// One worker's scratch and loss and IoU sums.
#[derive(Default)]
pub(crate) struct SdfWork {
    s: ImageScratch,
    pos: Vec<f32>,
    target: Vec<f32>,
    /// Points of the chunk's Eikonal term.
    eik: Vec<Vec3>,
    /// The positions of every chunk this worker trained this step (the
    /// samples, then their Eikonal probes) and their dL/d encoding, in
    /// order: the grid's backward by level reads them
    /// ([`crate::field_block::step_by_level`]).
    pos_all: Vec<f32>,
    d_enc_all: Vec<f32>,
    /// Inside-both and inside-either counts of the uniform samples.
    inter: u64,
    union: u64,
    data_loss: f64,
}

/// Fits an [`SdfModel`] to a mesh's signed distance on the CPU.
pub struct SdfTrainer {
    /// The model being trained.
    pub model: SdfModel,
    /// The mesh it is fitted to, in the unit cube.
    pub truth: MeshTruth,
    /// Adam's state (pass it to [`SdfModel::to_snapshot`] to keep it).
    pub adam: Adam,
    groups: Vec<ParamGroup>,
    workers: Workers<SdfWork>,
    seed: u64,
    /// The points of a report's IoU (made at the first report).
    report_iou: Option<eval::IouProbe>,
    /// Samples trained so far.
    samples_trained: u64,
}

/// What one step reports.
#[derive(Clone, Copy, Debug)]
pub struct SdfStepStats {
    /// Total loss (data + Eikonal).
    pub loss: f64,
    /// The data term alone (mean over the batch).
    pub data_loss: f64,
    /// IoU of this step's uniform samples.
    pub iou: f64,
}

impl SdfTrainer {
    /// The model to evaluate, render and snapshot: with the EMA of the
    /// weights when the optimiser keeps one
    /// ([`crate::config::AdamConfig::ema_decay`]), else the model as trained.
    pub fn eval_model(&self) -> std::borrow::Cow<'_, SdfModel> {
        self.adam.with_ema(&self.model, self.model.params.len(), |m, e| m.params.copy_from_slice(e))
    }

    /// `source` is the mesh in its own coordinates.
    pub fn new(config: SdfConfig, source: &Mesh, seed: u64) -> Result<Self> {
        config.validate()?;
        crate::mem::check_training(ImageField::with_dims(&config.encoding, &config.network, 1, 3).n_params)?;
        let truth = MeshTruth::new(source);
        let model = SdfModel::new(config, truth.transform, truth.region, seed)?;
        let groups = model.field.groups();
        let adam = Adam::new(model.field.n_params);
        let workers = Workers::new(model.field.n_params);
        Ok(Self { model, truth, adam, groups, workers, seed, report_iou: None, samples_trained: 0 })
    }

    /// One training step; the gradient is left in the workers' buffers
    /// when `apply` is false (for tests), else Adam is applied.
    fn step_inner(&mut self, apply: bool) -> SdfStepStats {
        let batch = self.model.config.batch_size as usize;
        let (loss_fn, lambda) = (self.model.config.loss, self.model.config.eikonal_weight);
        let n_eik = if lambda > 0.0 { eikonal_points(batch) } else { 0 };
        let step_seed = self.seed ^ ((self.model.step as u64) << 20);
        let (field, params, truth) = (&self.model.field, &self.model.params, &self.truth);
        let region = self.model.region;
        let (inv_b, inv_e) = (1.0 / batch as f32, if n_eik > 0 { 1.0 / n_eik as f32 } else { 0.0 });
        self.workers.run(batch, CHUNK, |w, start, n| {
            let mut rng = Pcg32::new(step_seed, start as u64);
            let wk = &mut w.scratch;
            wk.pos.clear();
            wk.target.clear();
            let mut eik = std::mem::take(&mut wk.eik);
            eik.clear();
            for i in start..start + n {
                let (p, t) = truth.training_sample(kind(i), &region, &mut rng);
                if lambda > 0.0 && kind(i) == Kind::Uniform {
                    eik.push(p);
                }
                wk.pos.extend_from_slice(&p.to_array());
                wk.target.push(t);
            }
            for &p in &eik {
                for q in eikonal_probe(p) {
                    wk.pos.extend_from_slice(&q.to_array());
                }
            }
            let total = n + 4 * eik.len();
            wk.s.grid.no_grad = true;
            field.forward(params, &wk.pos, total, &mut wk.s);
            let out = wk.s.mlp.output();
            wk.s.d_out.clear();
            wk.s.d_out.resize(total, 0.0);
            let (mut data, mut eikl) = (0f64, 0f64);
            for i in 0..n {
                let (l, g) = loss_fn.eval(out[i], wk.target[i]);
                data += l as f64;
                wk.s.d_out[i] = g * inv_b;
                if kind(start + i) == Kind::Uniform {
                    let (a, b) = (out[i] < 0.0, wk.target[i] < 0.0);
                    wk.inter += (a && b) as u64;
                    wk.union += (a || b) as u64;
                }
            }
            for j in 0..eik.len() {
                let (f, d) = (&out[n + 4 * j..n + 4 * j + 4], &mut wk.s.d_out[n + 4 * j..n + 4 * j + 4]);
                eikl += eikonal_penalty(f, lambda * inv_e, d) as f64;
            }
            wk.data_loss += data;
            w.loss += data * inv_b as f64 + eikl * (lambda * inv_e) as f64;
            field.backward_mlp(params, &mut w.grad, &mut wk.s);
            wk.pos_all.extend_from_slice(&wk.pos);
            wk.d_enc_all.extend_from_slice(&wk.s.d_enc);
            wk.eik = eik;
        });
        let loss = self.workers.take_loss();
        let (mut inter, mut union, mut data) = (0u64, 0u64, 0f64);
        for w in &mut self.workers.workers {
            inter += std::mem::take(&mut w.scratch.inter);
            union += std::mem::take(&mut w.scratch.union);
            data += std::mem::take(&mut w.scratch.data_loss);
        }
        let grid = &self.model.field.grid;
        let (mut grads, scratch) = self.workers.grads_and_scratch();
        let parts: Vec<(&[f32], &[f32])> = scratch.iter().map(|w| (&w.pos_all[..], &w.d_enc_all[..])).collect();
        if apply {
            let cfg = &self.model.config.optimizer;
            step_by_level(&mut self.adam, cfg, &self.groups, &mut self.model.params, &mut grads, grid, &parts);
            self.model.step += 1;
            self.samples_trained += batch as u64;
        } else {
            // The whole gradient left in the buffers: the grid's in the first.
            fill_levels(grid, &parts, grads[0]);
        }
        for w in &mut self.workers.workers {
            w.scratch.pos_all.clear();
            w.scratch.d_enc_all.clear();
        }
        let iou = if union > 0 { inter as f64 / union as f64 } else { 1.0 };
        SdfStepStats { loss, data_loss: data / batch as f64, iou }
    }

    /// One training step of `batch_size` samples.
    pub fn step(&mut self) -> SdfStepStats {
        self.step_inner(true)
    }

    /// The IoU a training report carries ([`eval::IouProbe::report`], the
    /// GPU trainer's too): the model to evaluate at the report's fixed
    /// points.
    pub fn report_iou(&mut self) -> f64 {
        let probe = self.report_iou.get_or_insert_with(|| eval::IouProbe::report(&self.truth));
        let model = self.adam.with_ema(&self.model, self.model.params.len(), |m, e| m.params.copy_from_slice(e));
        probe.iou(&model.distances_at(&probe.points))
    }

    /// Trains until the budget runs out, reporting every `report_every`
    /// steps and at the end (with the report's IoU, [`SdfTrainer::report_iou`]), through the shared
    /// loop ([`crate::train::train`]); time in `on_progress` is not counted.
    /// A step whose loss is not finite ends training with
    /// [`crate::train::Diverged`].
    pub fn train(
        &mut self,
        budget: Budget,
        report_every: u32,
        on_progress: &mut dyn FnMut(&Progress, &mut Self),
    ) -> Result<(), crate::train::Diverged> {
        crate::train::train(self, budget, report_every, &mut |p, _, t| on_progress(p, t))
    }
}

impl ImmediateStats for SdfTrainer {
    type Extra = ();

    fn samples_so_far(&self) -> u64 {
        self.samples_trained
    }

    fn run_step(&mut self) -> StepReport<()> {
        let st = self.step();
        StepReport { loss: st.loss, psnr: f64::NAN, samples: self.samples_trained, iou: None, extra: () }
    }

    fn evaluate_report(&mut self, report: &mut StepReport<()>, _finished: bool) {
        report.iou = Some(self.report_iou());
    }

    fn steps_so_far(&self) -> u32 {
        self.model.step
    }

    fn current_learning_rate(&self) -> f64 {
        self.adam.learning_rates(&self.model.config.optimizer).1 as f64
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::MlpConfig;
    use crate::mesh::shapes;
    use crate::testutil::{fd_check, small_grid};

    pub fn small_config() -> SdfConfig {
        SdfConfig {
            encoding: crate::config::HashGridConfig { log2_hashmap_size: 14, n_levels: 8, ..small_grid() },
            network: MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() },
            batch_size: 2048,
            ..Default::default()
        }
    }

    #[test]
    fn fuzz_regression_snapshots_with_a_bad_frame_are_refused() {
        let net = MlpConfig { n_neurons: 16, n_hidden_layers: 1, ..Default::default() };
        let config = SdfConfig { encoding: small_grid(), network: net, ..Default::default() };
        let (transform, region) =
            (UnitTransform { center: [0.0; 3], scale: 1.0 }, Aabb { min: Vec3::ZERO, max: Vec3::ONE });
        let good = SdfModel::new(config, transform, region, 1).unwrap().to_snapshot(None);
        let p = Path::new("s.ngp");
        SdfModel::from_snapshot(&good, p).unwrap();
        // 1e39 reads as an infinite f32.
        let cases = [
            ("transform", serde_json::json!({"center": [1e39, 0.0, 0.0], "scale": 1.0}), "bad mesh transform centre"),
            ("region", serde_json::json!([[0.0, 0.0, 0.0], [1e39, 1.0, 1.0]]), "bad sample region"),
            ("region", serde_json::json!([[0.0, 0.0, 0.0], [-1.0, 1.0, 1.0]]), "min <= max"),
        ];
        for (key, value, want) in cases {
            let mut s = good.clone();
            s.header.meta[key] = value;
            let e = SdfModel::from_snapshot(&s, p).unwrap_err().to_string();
            assert!(e.contains("s.ngp") && e.contains(want), "{key}: {e}");
        }
    }

    #[test]
    fn total_loss_gradient_matches_finite_differences() {
        // Eikonal term included; L2 (smooth) so the check is not dominated by kinks.
        for loss in [crate::config::Loss::L2, crate::config::Loss::Mape] {
            let cfg = SdfConfig {
                encoding: small_grid(),
                network: MlpConfig { n_neurons: 16, n_hidden_layers: 1, ..Default::default() },
                batch_size: 64,
                eikonal_weight: 0.5,
                loss,
                ..Default::default()
            };
            let mesh = shapes::sphere(Vec3::ZERO, 1.0, 12, 24);
            let mut t = SdfTrainer::new(cfg, &mesh, 3).unwrap();
            let mut rng = Pcg32::new(5, 5);
            for p in &mut t.model.params {
                *p = rng.uniform(-0.3, 0.3);
            }
            for w in &mut t.workers.workers {
                w.grad.iter_mut().for_each(|g| *g = 0.0);
            }
            t.step_inner(false);
            let mut grad = vec![0f32; t.model.params.len()];
            for w in &t.workers.workers {
                grad.iter_mut().zip(&w.grad).for_each(|(g, x)| *g += x);
            }
            let params = t.model.params.clone();
            let idx: Vec<usize> = (0..60).map(|_| rng.below(params.len() as u32) as usize).collect();
            let cell = std::cell::RefCell::new(t);
            let checked = fd_check(
                |p| {
                    let mut t = cell.borrow_mut();
                    t.model.params.copy_from_slice(p);
                    let l = t.step_inner(false).loss;
                    for w in &mut t.workers.workers {
                        w.grad.iter_mut().for_each(|g| *g = 0.0);
                    }
                    l
                },
                &params,
                &grad,
                &idx,
                1e-3,
                2e-2,
            );
            assert!(!checked.is_empty());
        }
    }

    #[test]
    fn training_a_sphere_learns_its_distance_and_inside() {
        let mesh = shapes::sphere(Vec3::new(1.0, 2.0, 3.0), 2.0, 24, 48);
        let mut t = SdfTrainer::new(
            SdfConfig {
                optimizer: crate::config::AdamConfig {
                    learning_rate: 1e-2,
                    grid_learning_rate: 1e-2,
                    ..Default::default()
                },
                // L2 at a high rate: this test checks the machinery in few steps.
                loss: crate::config::Loss::L2,
                ..small_config()
            },
            &mesh,
            1,
        )
        .unwrap();
        let first = t.step();
        let mut last = None;
        t.train(Budget::steps(300), 100, &mut |p, _| last = Some(p.clone())).unwrap();
        let last = last.unwrap();
        assert!(last.iou.unwrap() > 0.97, "report IoU {:?}", last.iou);
        let stats = t.step();
        assert!(stats.data_loss < first.data_loss * 0.2, "{} -> {}", first.data_loss, stats.data_loss);
        // Distances at a few points against the analytic sphere (unit cube:
        // centre 0.5, radius 2 / scale).
        let r = 2.0 / t.model.transform.scale;
        let pts: Vec<Vec3> = (0..50)
            .map(|i| Vec3::splat(0.5) + Vec3::new(0.3, 0.1, -0.2).normalize() * (i as f32 / 50.0 * 0.45))
            .collect();
        let mut d = vec![0f32; pts.len()];
        t.model.distances(&pts, &mut d);
        for (p, d) in pts.iter().zip(&d) {
            let want = (*p - Vec3::splat(0.5)).length() - r;
            assert!((d - want).abs() < 0.03, "{p}: {d} vs {want}");
        }
        // Snapshot round trip.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.ngp");
        t.model.to_snapshot(Some(&t.adam)).save(&path).unwrap();
        let back = SdfModel::from_snapshot(&Snapshot::load(&path).unwrap(), &path).unwrap();
        assert_eq!(back.params, t.model.params);
        assert_eq!(back.transform, t.model.transform);
        let m = back.extract_mesh(48, true).unwrap();
        assert_eq!(crate::mesh::mcubes::edge_use_counts(&m).0, 0);
        let off = m.positions.iter().filter(|p| ((**p - Vec3::new(1.0, 2.0, 3.0)).length() - 2.0).abs() > 0.05).count();
        assert!(off * 100 <= m.positions.len() * 3, "{off} of {} vertices are off the sphere", m.positions.len());
        let c = eval::chamfer(&back.extract_mesh(64, false).unwrap(), &t.truth, 1 << 14, 1);
        assert!(c.chamfer < 5e-3 && c.normal_consistency > 0.95, "{c:?}");
    }
}
