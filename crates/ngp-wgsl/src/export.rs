//! Mesh export on the device: the fields that marching cubes samples (an
//! SDF's distances, a NeRF's density and vertex colours) evaluated by the
//! GPU's fused forward kernels in tiles of [`TILE`] points; the CPU
//! (`ngp_core::mesh::mcubes`) culls blocks, extracts and welds the
//! triangles. The meshes match the CPU's within the forward passes' f32
//! rounding (`export_parity` tests).

use std::sync::Mutex;

use glam::Vec3;
use ngp_core::NgpError;
use ngp_core::nerf::export::NerfPointField;
use ngp_core::nerf::model::NerfModel;
use ngp_core::sdf::{DistanceField, SdfModel};

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::mlp::{FieldForward, FieldShape, GpuField, Points};
use crate::nerf::{NerfForward, OUT_FLOATS};
use crate::nerf_net::GpuNerfNet;
use crate::nerf_train::gpu_field;
use crate::shaders::{Scatter, Storage};

/// Points per dispatch and read-back (16 MiB of NeRF outputs).
pub const TILE: usize = 1 << 20;

/// A tile's device buffers, made for the first batch and kept.
struct Tile {
    positions: wgpu::Buffer,
    dirs: wgpu::Buffer,
    out: wgpu::Buffer,
}

/// The tiles of one evaluator: their size and buffers (one tile at a time).
struct Tiles {
    points: usize,
    out_floats: usize,
    buffers: Mutex<Option<Tile>>,
}

impl Tiles {
    fn new(out_floats: usize) -> Self {
        Self { points: TILE, out_floats, buffers: Mutex::new(None) }
    }

    /// Runs `run` on each tile of `n` points (its first point, its length)
    /// with the tile buffers (made on first use; the outputs poisoned).
    fn run(
        &self,
        ctx: &GpuContext,
        n: usize,
        mut run: impl FnMut(&Tile, usize, usize) -> Result<()>,
    ) -> ngp_core::Result<()> {
        let mut guard = self.buffers.lock().unwrap_or_else(|e| e.into_inner());
        if guard.is_none() {
            let t = Tile {
                positions: ctx.zeros("export positions", self.points * 3).map_err(to_core)?,
                dirs: ctx.zeros("export directions", self.points * 3).map_err(to_core)?,
                out: ctx.poisoned("export outputs", self.points * self.out_floats).map_err(to_core)?,
            };
            *guard = Some(t);
        }
        let t = guard.as_ref().expect("made above");
        for start in (0..n).step_by(self.points) {
            run(t, start, (n - start).min(self.points)).map_err(to_core)?;
        }
        Ok(())
    }
}

fn to_core(e: GpuError) -> NgpError {
    NgpError::Other(format!("mesh export on the GPU: {e}"))
}

/// An SDF model's distances on the device.
pub struct GpuSdfField {
    ctx: GpuContext,
    field: GpuField,
    params: wgpu::Buffer,
    tiles: Tiles,
}

impl GpuSdfField {
    /// Uploads `model`'s parameters and compiles its forward (f32).
    pub fn new(ctx: &GpuContext, model: &SdfModel) -> Result<Self> {
        let f = &model.field;
        let shape = FieldShape::new(&f.grid, &f.mlp, f.mlp_offset)?;
        Ok(Self {
            ctx: ctx.clone(),
            field: GpuField::new(ctx, shape, Storage::F32, Scatter::Auto)?,
            params: ctx.upload("SDF parameters", &model.params)?,
            tiles: Tiles::new(1),
        })
    }

    /// Tiles of `points` instead of [`TILE`] (tests of the tiling).
    pub fn with_tile(mut self, points: usize) -> Self {
        self.tiles.points = points.max(1);
        self
    }
}

impl DistanceField for GpuSdfField {
    fn distances(&self, pts: &[Vec3], out: &mut [f32]) -> ngp_core::Result<()> {
        let ctx = &self.ctx;
        self.tiles.run(ctx, pts.len(), |t, start, n| {
            let pos: Vec<f32> = pts[start..start + n].iter().flat_map(|p| p.to_array()).collect();
            ctx.write(&t.positions, &pos);
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            let b = FieldForward { params: &self.params, positions: &t.positions, out: &t.out };
            self.field.forward(ctx, &mut enc, b, Points::Buffer(n))?;
            ctx.submit([enc.finish()]);
            out[start..start + n].copy_from_slice(&ctx.read::<f32>("SDF distances", &t.out, n)?);
            Ok(())
        })
    }
}

/// A NeRF model's density and colour on the device.
pub struct GpuNerfPoints {
    ctx: GpuContext,
    field: GpuNerfNet,
    params: wgpu::Buffer,
    tiles: Tiles,
}

impl GpuNerfPoints {
    /// Uploads `model`'s parameters and compiles its forward (f32, either
    /// network); fails for what the GPU NeRF path does not run.
    pub fn new(ctx: &GpuContext, model: &NerfModel) -> Result<Self> {
        Ok(Self {
            ctx: ctx.clone(),
            field: GpuNerfNet::new(ctx, gpu_field(model)?, Storage::F32, Scatter::Auto)?,
            params: ctx.upload("NeRF parameters", &model.params)?,
            tiles: Tiles::new(OUT_FLOATS),
        })
    }

    /// Tiles of `points` instead of [`TILE`] (tests of the tiling).
    pub fn with_tile(mut self, points: usize) -> Self {
        self.tiles.points = points.max(1);
        self
    }

    /// The forward's `OUT_FLOATS` per point for the tile's `n` points, from
    /// field positions and directions (`+z` where `dirs` is `None`).
    fn forward(&self, t: &Tile, pos: &[f32], dirs: Option<&[f32]>, n: usize) -> Result<Vec<f32>> {
        let ctx = &self.ctx;
        ctx.write(&t.positions, pos);
        match dirs {
            Some(d) => ctx.write(&t.dirs, d),
            None => ctx.write(&t.dirs, &[0.0f32, 0.0, 1.0].repeat(n)),
        }
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let b = NerfForward { params: &self.params, positions: &t.positions, dirs: &t.dirs, out: &t.out };
        self.field.forward(ctx, &mut enc, b, n)?;
        ctx.submit([enc.finish()]);
        ctx.read::<f32>("NeRF field outputs", &t.out, n * OUT_FLOATS)
    }
}

impl NerfPointField for GpuNerfPoints {
    fn densities(&self, pos: &[f32], out: &mut [f32]) -> ngp_core::Result<()> {
        self.tiles.run(&self.ctx, out.len(), |t, start, n| {
            let o = self.forward(t, &pos[3 * start..3 * (start + n)], None, n)?;
            for (d, s) in out[start..start + n].iter_mut().zip(o.chunks_exact(OUT_FLOATS)) {
                *d = s[3];
            }
            Ok(())
        })
    }

    fn colours(&self, pos: &[f32], dirs: &[f32], out: &mut [f32]) -> ngp_core::Result<()> {
        self.tiles.run(&self.ctx, out.len() / 3, |t, start, n| {
            let range = 3 * start..3 * (start + n);
            let o = self.forward(t, &pos[range.clone()], Some(&dirs[range.clone()]), n)?;
            for (d, s) in out[range].chunks_exact_mut(3).zip(o.chunks_exact(OUT_FLOATS)) {
                d.copy_from_slice(&s[..3]);
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::context::test_context;
    use crate::parity_nerf::{model, scene};
    use crate::sdf::GpuSdfTrainer;
    use ngp_core::config::{AdamConfig, HashGridConfig, Loss, MlpConfig, SdfConfig};
    use ngp_core::mesh::Mesh;
    use ngp_core::progress::Budget;
    use ngp_core::rng::Pcg32;

    /// For each vertex of `a`, the index of the nearest vertex of `b` and
    /// its distance (searched in buckets of side `h`, neighbours included).
    fn nearest(a: &Mesh, b: &Mesh, h: f32) -> Vec<(usize, f32)> {
        let key = |p: Vec3| (p / h).floor().as_ivec3();
        let mut buckets = std::collections::HashMap::<glam::IVec3, Vec<usize>>::new();
        for (i, &p) in b.positions.iter().enumerate() {
            buckets.entry(key(p)).or_default().push(i);
        }
        let around = |k: glam::IVec3| (0..27).map(move |o| k + glam::IVec3::new(o % 3 - 1, (o / 3) % 3 - 1, o / 9 - 1));
        a.positions
            .iter()
            .map(|&p| {
                around(key(p))
                    .filter_map(|k| buckets.get(&k))
                    .flatten()
                    .map(|&j| (j, (b.positions[j] - p).length()))
                    .min_by(|x, y| x.1.total_cmp(&y.1))
                    .unwrap_or((usize::MAX, f32::INFINITY))
            })
            .collect()
    }

    /// The device's mesh against the CPU's: triangle counts within 0.5%
    /// (+2), and 99.5% of the vertices (each way) within 1e-3 cells of one
    /// of the other mesh with a normal within 1 degree; returns the matches
    /// of `gpu`'s vertices. A sign that differs at a grid vertex (a value
    /// within f32 rounding of zero) moves a few vertices, nothing more.
    fn assert_meshes_match(gpu: &Mesh, cpu: &Mesh, cell: f32) -> Vec<(usize, f32)> {
        let (tg, tc) = (gpu.triangles.len(), cpu.triangles.len());
        assert!(tc > 200, "the CPU's mesh has only {tc} triangles");
        assert!(tg.abs_diff(tc) <= 2 + tc / 200, "{tg} triangles on the GPU, {tc} on the CPU");
        let (ng, nc) = (gpu.normals.as_ref().unwrap(), cpu.normals.as_ref().unwrap());
        let close = |m: &[(usize, f32)], na: &[Vec3], nb: &[Vec3]| {
            let ok = m
                .iter()
                .zip(na)
                .filter(|((j, d), n)| *d <= 1e-3 * cell && n.dot(nb[*j]) >= 1f32.to_radians().cos())
                .count();
            ok as f64 / m.len() as f64
        };
        let g2c = nearest(gpu, cpu, cell);
        let c2g = nearest(cpu, gpu, cell);
        let (a, b) = (close(&g2c, ng, nc), close(&c2g, nc, ng));
        eprintln!("{tg} vs {tc} triangles; vertices matched: {a:.4} of the GPU's, {b:.4} of the CPU's");
        assert!(a >= 0.995 && b >= 0.995, "matched {a} of the GPU's vertices, {b} of the CPU's");
        g2c
    }

    /// An SDF trained briefly on the device: its distances on random points
    /// (1e-5 of the range), and its mesh at 40^3 in tiles of 1000 points,
    /// against the CPU's from the same parameters.
    #[test]
    fn sdf_mesh_export_on_the_device_matches_the_cpu() {
        let Some(ctx) = test_context() else { return };
        let knot = Mesh::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/knot.obj")).unwrap();
        let cfg = SdfConfig {
            encoding: HashGridConfig::with_max_resolution(8, 2, 14, 8, 256.0),
            network: MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() },
            batch_size: 1024,
            loss: Loss::L2,
            optimizer: AdamConfig { learning_rate: 1e-2, grid_learning_rate: 1e-2, ..Default::default() },
            ..Default::default()
        };
        let mut g = GpuSdfTrainer::new(&ctx, cfg, &knot, 5).unwrap();
        g.train(Budget::steps(40), 40, &mut |_, _| ()).unwrap();
        let model = g.to_model().unwrap();
        let gpu = GpuSdfField::new(&ctx, &model).unwrap().with_tile(1000);
        let mut rng = Pcg32::new(4, 4);
        let pts: Vec<Vec3> = (0..2500).map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32())).collect();
        let (mut a, mut b) = (vec![f32::NAN; pts.len()], vec![0f32; pts.len()]);
        gpu.distances(&pts, &mut a).unwrap();
        model.distances(&pts, &mut b);
        let range = b.iter().fold(0f32, |m, x| m.max(x.abs()));
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() <= 1e-5 * range, "point {i}: {x} on the GPU, {y} on the CPU");
        }
        let res = 40;
        let cpu = model.extract_mesh(res, false).unwrap();
        let dev = model.extract_mesh_on(&gpu, res, false).unwrap();
        assert_meshes_match(&dev, &cpu, model.region.diag().max_element() / res as f32);
        // A sphere-traced view on the device (the CPU's tracer over the
        // device's distances) against the CPU's: the same hits, depths and shading.
        use ngp_core::sdf::render::{orbit, render, render_on};
        let cam = orbit(4, 1.6, 20.0, 40.0)[1];
        let (dv, cv) = (render_on(&gpu, &model.region, &cam, 64, 48).unwrap(), render(&model, &cam, 64, 48));
        assert!(cv.hits > 300, "{} hits", cv.hits);
        let same = dv.depth.iter().zip(&cv.depth).filter(|(a, b)| a.is_finite() == b.is_finite()).count();
        assert!(same + 3 >= cv.depth.len(), "hits {} on the GPU, {} on the CPU", dv.hits, cv.hits);
        let both = dv.depth.iter().zip(&cv.depth).filter(|(a, b)| a.is_finite() && b.is_finite());
        let far = both.clone().filter(|(a, b)| (*a - *b).abs() > 1e-3).count();
        assert!(far * 100 <= cv.hits, "{far} of {} depths differ by more than 1e-3", cv.hits);
        let shade = dv.shaded.data.iter().zip(&cv.shaded.data).filter(|(a, b)| (*a - *b).abs() > 1e-2).count();
        assert!(shade <= 9 + cv.shaded.data.len() / 100, "{shade} shaded values differ by more than 0.01");
    }

    /// A NeRF field with random grid features: the surface at its 70th
    /// density percentile at 24^3 (occupancy-culled) in tiles of 4096 points, its normals and vertex
    /// colours, against the CPU's; with the split networks, then the single network.
    #[test]
    fn nerf_mesh_export_on_the_device_matches_the_cpu() {
        let Some(ctx) = test_context() else { return };
        let m = model(&scene("train"), 1.0, 256);
        nerf_export_matches(&ctx, &m);
        // The single network: the same extraction from its forward (its colours without the direction).
        let sc = scene("train");
        let single = crate::parity_nerf::model_with(
            &sc,
            1.0,
            256,
            ngp_core::config::Lattice::Cubic,
            ngp_core::nerf::model::NetworkKind::Single,
        );
        nerf_export_matches(&ctx, &single);
    }

    fn nerf_export_matches(ctx: &GpuContext, m: &NerfModel) {
        let gpu = GpuNerfPoints::new(ctx, m).unwrap().with_tile(4096);
        // The threshold: the 70th percentile of the random field's density.
        let mut rng = Pcg32::new(5, 5);
        let pos: Vec<f32> = (0..3 * 4096).map(|_| rng.next_f32()).collect();
        let mut sigma = vec![0f32; 4096];
        m.densities(&pos, &mut sigma).unwrap();
        sigma.sort_by(f32::total_cmp);
        let threshold = sigma[sigma.len() * 7 / 10];
        let res = 24;
        let cpu = ngp_core::nerf::export::extract_mesh(m, res, threshold).unwrap();
        let dev = ngp_core::nerf::export::extract_mesh_on(m, &gpu, res, threshold).unwrap();
        let cell = (m.march.aabb_hi - m.march.aabb_lo) / res as f32;
        let matched = assert_meshes_match(&dev, &cpu, cell);
        let (cg, cc) = (dev.colors.as_ref().unwrap(), cpu.colors.as_ref().unwrap());
        let off = matched
            .iter()
            .zip(cg)
            .filter(|((j, d), c)| *d <= 1e-3 * cell && (0..3).any(|k| (c[k] - cc[*j][k]).abs() > 1e-4))
            .count();
        eprintln!("{:?}: {} vertices, {off} colours off by > 1e-4", m.config.network, cg.len());
        assert!(off * 200 <= cg.len(), "{off} of {} vertex colours differ by > 1e-4", cg.len());
    }
}
