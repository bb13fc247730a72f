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

struct Density<'a> {
    model: &'a NerfModel,
    threshold: f32,
}

impl Density<'_> {
    /// threshold - density at frame positions.
    fn eval_with(&self, pts: &[Vec3], out: &mut [f32], s: &mut NerfScratch, pos: &mut Vec<f32>) {
        for (o, p) in out.chunks_mut(256).zip(pts.chunks(256)) {
            pos.clear();
            pos.extend(p.iter().flat_map(|q| self.model.to_field(q.to_array())));
            self.model.field.forward_density(&self.model.params, pos, p.len(), s);
            for (o, &sigma) in o.iter_mut().zip(&s.sigma) {
                *o = self.threshold - sigma;
            }
        }
    }
}

impl mcubes::Field for Density<'_> {
    fn eval(&self, p: &[Vec3], out: &mut [f32]) {
        self.eval_with(p, out, &mut NerfScratch::no_grad(), &mut Vec::new());
    }

    fn may_cross(&self, b: &Aabb, _: f32) -> bool {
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

/// The `density = threshold` surface at `res` cells per side of the aabb,
/// in the snapshot's (normalised) scene frame.
pub fn extract_mesh(model: &NerfModel, res: usize, threshold: f32) -> crate::Result<Mesh> {
    let f = Density { model, threshold };
    let (lo, hi) = (model.march.aabb_lo, model.march.aabb_hi);
    let bounds = Aabb { min: Vec3::splat(lo), max: Vec3::splat(hi) };
    let mut m = mcubes::extract(GridSpec::cubic(bounds, res), &f).map_err(crate::NgpError::Other)?;
    let h = (hi - lo) / 2048.0;
    let attrs: Vec<(Vec3, [f32; 3])> = m
        .positions
        .par_chunks(1024)
        .map_init(
            || (NerfScratch::no_grad(), Vec::new()),
            |(s, pos), p| {
                let probe: Vec<Vec3> = p.iter().flat_map(|&q| TETRA.map(|e| q + e * h)).collect();
                let mut d = vec![0f32; probe.len()];
                f.eval_with(&probe, &mut d, s, pos);
                let normals: Vec<Vec3> = d
                    .chunks_exact(4)
                    .map(|v| (0..4).fold(Vec3::ZERO, |g, k| g + TETRA[k] * v[k]).normalize_or(Vec3::Z))
                    .collect();
                let mut rgb = Vec::with_capacity(p.len());
                for (pc, nc) in p.chunks(256).zip(normals.chunks(256)) {
                    pos.clear();
                    pos.extend(pc.iter().flat_map(|q| model.to_field(q.to_array())));
                    let dirs: Vec<f32> = nc.iter().flat_map(|n| (-*n).to_array()).collect();
                    model.field.forward(&model.params, pos, &dirs, pc.len(), s);
                    rgb.extend(s.rgb().chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
                }
                normals.into_iter().zip(rgb).collect::<Vec<_>>()
            },
        )
        .flatten()
        .collect();
    m.normals = Some(attrs.iter().map(|a| a.0).collect());
    // The field's colours are sRGB-encoded (training is in sRGB); meshes carry linear colour.
    m.colors = Some(attrs.iter().map(|a| a.1.map(crate::image_io::srgb_to_linear)).collect());
    Ok(m)
}
