//! Meshes from NeRF snapshots: marching cubes of the density at a
//! threshold (instant-ngp's default 2.5) over the scene's aabb, skipping
//! blocks whose occupancy cells are all empty, with outward normals from
//! the density gradient and vertex colours from the field seen along the
//! inward normal.

use glam::Vec3;
use rayon::prelude::*;

use super::model::NerfModel;
use super::occupancy::{cascade_of, cell_of, cell_size};
use crate::field::NerfScratch;
use crate::mesh::mcubes::{self, GridSpec};
use crate::mesh::{Aabb, Mesh};
use crate::sdf::TETRA;

/// instant-ngp's marching-cubes density threshold.
pub const DEFAULT_THRESHOLD: f32 = 2.5;

/// Where a NeRF's field is evaluated for mesh export: the model on the CPU,
/// or a copy of it on a device. Positions are field inputs (`n x 3` in
/// [0, 1]^3, [`NerfModel::to_field`]); batches have any size.
pub trait NerfPointField: Sync {
    /// `out[i]` = the density (sigma) at position `i`.
    fn densities(&self, pos: &[f32], out: &mut [f32]) -> crate::Result<()>;
    /// `out[3i..3i+3]` = the colour (as trained: sRGB-encoded) at position
    /// `i` seen along the unit direction `dirs[3i..3i+3]`.
    fn colours(&self, pos: &[f32], dirs: &[f32], out: &mut [f32]) -> crate::Result<()>;
}

/// Points per rayon task of the CPU field.
const CPU_CHUNK: usize = 256;

impl NerfPointField for NerfModel {
    fn densities(&self, pos: &[f32], out: &mut [f32]) -> crate::Result<()> {
        out.par_chunks_mut(CPU_CHUNK).zip(pos.par_chunks(3 * CPU_CHUNK)).for_each_init(
            NerfScratch::no_grad,
            |s, (o, p)| {
                self.field.forward_density(&self.params, p, o.len(), s);
                o.copy_from_slice(&s.sigma[..o.len()]);
            },
        );
        Ok(())
    }

    fn colours(&self, pos: &[f32], dirs: &[f32], out: &mut [f32]) -> crate::Result<()> {
        let chunks = pos.par_chunks(3 * CPU_CHUNK).zip(dirs.par_chunks(3 * CPU_CHUNK));
        out.par_chunks_mut(3 * CPU_CHUNK).zip(chunks).for_each_init(NerfScratch::no_grad, |s, (o, (p, d))| {
            self.field.forward(&self.params, p, d, o.len() / 3, s);
            o.copy_from_slice(&s.rgb()[..o.len()]);
        });
        Ok(())
    }
}

/// `threshold - density` at frame positions, culled by the occupancy grid.
struct Density<'a> {
    model: &'a NerfModel,
    field: &'a dyn NerfPointField,
    threshold: f32,
    /// [`mesh_bounds`] when the model has a crop box: blocks outside it are skipped.
    crop_bounds: Option<Aabb>,
}

impl Density<'_> {
    /// threshold - density at frame positions.
    /// Outside the crop box the density is 0.
    fn eval_at(&self, pts: &[Vec3], out: &mut [f32]) -> crate::Result<()> {
        let pos: Vec<f32> = pts.par_iter().flat_map_iter(|q| self.model.to_field(q.to_array())).collect();
        self.field.densities(&pos, out)?;
        let m = self.model;
        out.par_iter_mut()
            .zip(pts)
            .for_each(|(o, q)| *o = self.threshold - if m.in_crop(q.to_array()) { *o } else { 0.0 });
        Ok(())
    }
}

impl mcubes::Field for Density<'_> {
    fn eval(&self, p: &[Vec3], out: &mut [f32]) -> Result<(), String> {
        self.eval_at(p, out).map_err(|e| e.to_string())
    }

    fn may_cross(&self, b: &Aabb, _: f32) -> bool {
        if self.crop_bounds.is_some_and(|c| !overlaps(b, &c)) {
            return false;
        }
        let g = &self.model.grid;
        let k = cascade_of(b.center().to_array(), g.cascades);
        let step = cell_size(k);
        let n = ((b.diag().max_element() / step).ceil() as usize).max(1);
        for z in 0..=n {
            for y in 0..=n {
                for x in 0..=n {
                    let p = b.min + b.diag() * (Vec3::new(x as f32, y as f32, z as f32) / n as f32);
                    let k = cascade_of(p.to_array(), g.cascades);
                    if g.occupied(k, cell_of(p.to_array(), k)) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Outward directions at frame positions: minus the density's gradient
/// (density falls outwards), by tetrahedral differences at 1/2048 of the
/// aabb, normalised; zero where the gradient vanishes.
pub fn density_normals(model: &NerfModel, field: &dyn NerfPointField, positions: &[Vec3]) -> crate::Result<Vec<Vec3>> {
    let h = (model.march.aabb_hi - model.march.aabb_lo) / 2048.0;
    let probe: Vec<f32> = positions
        .par_iter()
        .flat_map_iter(|&q| TETRA.iter().flat_map(move |e| model.to_field((q + *e * h).to_array())))
        .collect();
    let mut d = vec![0f32; probe.len() / 3];
    field.densities(&probe, &mut d)?;
    Ok(d.chunks_exact(4)
        .map(|v| -(0..4).fold(Vec3::ZERO, |g, k| g + TETRA[k] * v[k]))
        .map(|g| g.normalize_or_zero())
        .collect())
}

/// Maps a mesh extracted in the unit-cube frame into the scene's own
/// coordinates (positions and normals; [`SceneFrame::to_source`]).
pub fn mesh_to_source(m: &mut Mesh, frame: &super::model::SceneFrame) {
    m.positions.iter_mut().for_each(|p| *p = frame.to_source(p.to_array()).into());
    m.normals.iter_mut().flatten().for_each(|n| *n = frame.dir_to_source(n.to_array()).into());
}

/// Whether two boxes share a point.
fn overlaps(a: &Aabb, b: &Aabb) -> bool {
    a.min.cmple(b.max).all() && b.min.cmple(a.max).all()
}

/// Where marching cubes runs: the scene's cube or, with a crop box, the
/// part of it holding the box (a unit-cube box around the rotated crop box,
/// grown by a cell's worth so that the surface closes at its faces).
pub fn mesh_bounds(model: &NerfModel) -> Aabb {
    let (lo, hi) = (model.march.aabb_lo, model.march.aabb_hi);
    let cube = Aabb { min: Vec3::splat(lo), max: Vec3::splat(hi) };
    let Some(crop) = model.crop() else { return cube };
    let mut b = Aabb::EMPTY;
    for q in crop.corners() {
        b.grow(Vec3::from(model.frame.from_source(q)));
    }
    let b = b.inflate(b.diag().max_element() / 256.0).intersect(&cube);
    if b.diag().min_element() > 0.0 { b } else { cube }
}

/// The `density = threshold` surface at `res` cells along the longest side
/// of [`mesh_bounds`] (the aabb, or the crop box), in the snapshot's
/// (normalised) scene frame; outside the crop box the density is 0.
pub fn extract_mesh(model: &NerfModel, res: usize, threshold: f32) -> crate::Result<Mesh> {
    extract_mesh_on(model, model, res, threshold)
}

/// [`extract_mesh`] with the field evaluated by `field` (`model` on the
/// CPU, or its copy on a device); `model` gives the frame and the occupancy
/// grid that culls empty blocks.
pub fn extract_mesh_on(
    model: &NerfModel,
    field: &dyn NerfPointField,
    res: usize,
    threshold: f32,
) -> crate::Result<Mesh> {
    let bounds = mesh_bounds(model);
    let f = Density { model, field, threshold, crop_bounds: model.crop().map(|_| bounds) };
    let mut m = mcubes::extract(GridSpec::cubic(bounds, res), &f).map_err(crate::NgpError::Other)?;
    let normals: Vec<Vec3> =
        density_normals(model, field, &m.positions)?.into_iter().map(|n| n.normalize_or(Vec3::Z)).collect();
    // Colours seen from outside, along the inward normal.
    let pos: Vec<f32> = m.positions.par_iter().flat_map_iter(|q| model.to_field(q.to_array())).collect();
    let dirs: Vec<f32> = normals.iter().flat_map(|n| (-*n).to_array()).collect();
    let mut rgb = vec![0f32; pos.len()];
    field.colours(&pos, &dirs, &mut rgb)?;
    m.normals = Some(normals);
    // The field's colours are sRGB-encoded (training is in sRGB); meshes carry linear colour.
    m.colors = Some(rgb.chunks_exact(3).map(|c| [c[0], c[1], c[2]].map(crate::image_io::srgb_to_linear)).collect());
    Ok(m)
}
