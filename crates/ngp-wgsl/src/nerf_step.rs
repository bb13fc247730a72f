//! A NeRF training step bound once: every kernel of the step (the grid
//! update's batches, marching, the density pass, compaction, the field
//! forward, compositing with the loss, the field backward, Adam) is bound
//! to the trainer's buffers when the trainer is made. A step then rewrites
//! the few uniforms that change (the batch's rays, seed and step; the
//! grid update's cells; Adam's learning rates) through the queue, resizes
//! the per-ray launches and records: no buffer, bind group or uniform is
//! created per step (see [`crate::GpuCounts`]).

use ngp_core::adam::Adam;
use ngp_core::config::Loss;
use ngp_core::nerf::occupancy::{MIN_TRANSMITTANCE, UpdateCounts};
use ngp_core::nerf::sampler::Sampler;
use ngp_core::nerf::step::{RayOps, train_rays};
use ngp_core::nerf::step_sampler::StepRules;

use crate::adam::{AdamBuffers, GpuAdam};
use crate::composite::{CompositeBuffers, CompositeParams, GpuComposite};
use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::march::{BWD_ARGS, CellParams, FWD_ARGS, ImageChunks, MarchParams, MarchUniforms, RayBuffers, WaveUniforms};
use crate::mlp::{FieldForward, MlpParams};
use crate::nerf::{NerfBackward, NerfForward};
use crate::nerf_train::GpuNerfModel;
use crate::occupancy::OccParams;
use crate::proposal::GpuProposal;
use crate::shaders::{self, Bound, Uniform};

/// The trainer's buffers a step is bound to.
pub(crate) struct StepBuffers<'a> {
    /// The training cameras (`pack_frames`).
    pub frames: &'a wgpu::Buffer,
    pub images: &'a ImageChunks,
    pub rays: &'a RayBuffers,
    /// The field's outputs on the compacted samples.
    pub field_out: &'a wgpu::Buffer,
    pub ray_out: &'a wgpu::Buffer,
    /// The loss sums per compositing workgroup.
    pub partials: &'a wgpu::Buffer,
    /// The grid update's cells (one per point of a batch).
    pub cells: &'a wgpu::Buffer,
    /// Parameters, Adam's moments and the gradient.
    pub adam: AdamBuffers<'a>,
    /// The proposal networks' Adam states (a snapshot's; empty: fresh).
    pub proposal_adam: &'a [Adam],
}

/// The kernels of each ray op ([`RayOps`]), bound once.
struct OpKernels {
    /// Ray generation.
    draw: Vec<Bound>,
    /// The step's sampler on the device (from `StepRules`, as the CPU's
    /// `StepSampler`): the occupancy sampler's waves (count / scan / fill,
    /// the density pass and the early stop per wave, then the kept samples
    /// gathered ray after ray), or the uniform and proposal samplers' every
    /// sample placed (count / scan / fill) and kept (compaction).
    sample: Vec<Bound>,
    /// The field forward on the kept samples and compositing with the loss.
    forward_loss: Vec<Bound>,
    /// The field's backward.
    backward: Vec<Bound>,
}

/// The ray ops of one batch, recorded in order into one list of dispatches.
struct Recorded<'a> {
    k: &'a StepKernels,
    steps: Vec<&'a Bound>,
}

impl RayOps for Recorded<'_> {
    type Error = std::convert::Infallible;

    fn draw_rays(&mut self) -> std::result::Result<(), Self::Error> {
        self.steps.extend(&self.k.ops.draw);
        Ok(())
    }

    /// The proposal levels and the fine edges first (with the proposal sampler).
    fn sample_rays(&mut self) -> std::result::Result<(), Self::Error> {
        self.steps.extend(self.k.proposal.iter().flat_map(|p| p.sampling()));
        self.steps.extend(&self.k.ops.sample);
        Ok(())
    }

    fn forward_loss(&mut self) -> std::result::Result<(), Self::Error> {
        self.steps.extend(&self.k.ops.forward_loss);
        Ok(())
    }

    /// The proposal sampler's interlevel loss and its networks' backward last.
    fn backward(&mut self) -> std::result::Result<(), Self::Error> {
        self.steps.extend(&self.k.ops.backward);
        self.steps.extend(self.k.proposal.iter().flat_map(|p| p.losses()));
        Ok(())
    }
}

/// One batch of an occupancy-grid update: its points (cells), their
/// density and the max-take into the grid, with their uniforms.
struct GridBatch {
    cells: Uniform<CellParams>,
    mlp: Uniform<MlpParams>,
    occ: Uniform<OccParams>,
    steps: Vec<Bound>,
}

/// The kernels of a training step, bound.
pub(crate) struct StepKernels {
    march: MarchUniforms,
    /// The occupancy sampler's waves.
    waves: WaveUniforms,
    composite: Uniform<CompositeParams>,
    /// The ray ops' kernels ([`RayOps`]), each op's in order.
    ops: OpKernels,
    /// The proposal sampler (its levels recorded first in the sampling op,
    /// its loss and networks' backward last in the backward op).
    pub proposal: Option<GpuProposal>,
    adam: Bound,
    decay: Bound,
    /// The occupied cells' prefix sums (updates that draw among them).
    prefix: Bound,
    /// As many batches as the largest grid update still to come needs.
    batches: Vec<GridBatch>,
    finish: Vec<Bound>,
    /// Points per grid-update batch (the sample capacity).
    batch_points: usize,
    /// Floats per point of the density pass (its log-density first).
    dens_stride: usize,
}

impl StepKernels {
    /// Binds the step of `gpu`'s model to `b`, with `p` as the first
    /// step's march parameters.
    pub fn new(gpu: &GpuNerfModel, adam: &GpuAdam, p: &MarchParams, b: &StepBuffers) -> Result<Self> {
        let ctx = &gpu.ctx;
        let r = b.rays;
        let march = MarchUniforms::new(ctx, p, r);
        let composite =
            Uniform::new(ctx, "composite params", &GpuComposite::params(p.n_rays as usize, Loss::L2, 0.0, true));
        let waves = WaveUniforms::new(ctx, p, r.dens_stride);
        let draw = vec![gpu.march.bind_gen(ctx, &march, b.frames, b.images, r)?];
        let rules = StepRules::of(&gpu.model.config.sampler, gpu.model.step);
        let sample = if rules.density_pass() {
            // The occupancy sampler's rays march in waves, each wave's
            // density pass finding where they turn opaque (as the CPU's).
            let fb = || FieldForward { params: b.adam.params, positions: &r.positions_w, out: &r.dens };
            let density = || gpu.density.bind_forward_indirect(ctx, fb(), r.capacity, &r.info, FWD_ARGS);
            gpu.march.bind_waves(ctx, (&march, &waves), &gpu.occupancy, r, &density)?
        } else {
            // The uniform and proposal samplers keep every sample (`used`
            // with `min_t` 0 stops no ray, whatever the density buffer holds).
            let mut v = gpu.march.bind_count_fill(ctx, &march, &gpu.occupancy, r)?;
            v.extend(gpu.march.bind_compact(ctx, &march, r)?);
            v
        };
        let fb = NerfForward { params: b.adam.params, positions: &r.positions_c, dirs: &r.dirs_c, out: b.field_out };
        let mut forward_loss = vec![gpu.field.bind_forward_indirect(ctx, fb, r.capacity, &r.info_c, FWD_ARGS)?];
        let cb = CompositeBuffers {
            samples: b.field_out,
            dtt: &r.dtt_c,
            offsets: &r.offsets_c,
            rays: &r.rays,
            d_samples: &r.d_samples,
            ray_out: b.ray_out,
            partials: b.partials,
        };
        forward_loss.push(gpu.composite.bind_with(ctx, cb, &composite, r.max_rays, r.capacity, true)?);
        let bb = NerfBackward {
            params: b.adam.params,
            positions: &r.positions_c,
            dirs: &r.dirs_c,
            d_out: &r.d_samples,
            grad: b.adam.grad,
        };
        let backward = vec![gpu.field.bind_backward_indirect(ctx, bb, r.capacity, &r.info_c, BWD_ARGS)?];
        let ops = OpKernels { draw, sample, forward_loss, backward };
        let adam_b = AdamBuffers { params: b.adam.params, m: b.adam.m, v: b.adam.v, grad: b.adam.grad };
        let grid = &gpu.model.grid;
        let u = UpdateCounts::of(grid.updates);
        let per_cascade = u.per_cascade();
        let dens_stride = gpu.density.stride();
        let proposal = match gpu.model.config.sampler {
            Sampler::Proposal(_) => {
                let nets = gpu.proposal.as_ref().ok_or_else(|| GpuError::Unsupported("no proposal networks".into()))?;
                let cpu = &gpu.model.proposals;
                Some(GpuProposal::new(ctx, nets, cpu, b.proposal_adam, &march, r, b.field_out)?)
            }
            _ => None,
        };
        let mut k = Self {
            proposal,
            march,
            waves,
            composite,
            ops,
            adam: adam.bind(ctx, adam_b)?,
            decay: gpu.occupancy.bind_decay(ctx)?,
            prefix: gpu.occupancy.bind_prefix(ctx)?,
            batches: Vec::new(),
            finish: gpu.occupancy.bind_finish(ctx)?,
            batch_points: r.capacity,
            dens_stride,
        };
        for _ in 0..(per_cascade * grid.cascades).div_ceil(r.capacity) {
            k.batches.push(k.bind_grid_batch(gpu, b)?);
        }
        Ok(k)
    }

    /// One grid-update batch of up to `batch_points` points, bound.
    fn bind_grid_batch(&self, gpu: &GpuNerfModel, b: &StepBuffers) -> Result<GridBatch> {
        let ctx = &gpu.ctx;
        let (r, n) = (b.rays, self.batch_points);
        let cells = Uniform::new(ctx, "cell params", &CellParams::default());
        let mlp = Uniform::new(ctx, "density params", &gpu.density.params(n));
        let occ = Uniform::new(ctx, "occupancy params", &gpu.occupancy.take_max_params(n, (self.dens_stride, 0), true));
        let fb = FieldForward { params: b.adam.params, positions: &r.positions, out: &r.dens };
        let steps = vec![
            gpu.march.bind_cells(ctx, &cells, &gpu.occupancy, r, b.cells)?,
            gpu.density.bind_forward(ctx, fb, &mlp, n)?,
            gpu.occupancy.bind_take_max(ctx, &occ, b.cells, &r.dens, n, self.dens_stride)?,
        ];
        Ok(GridBatch { cells, mlp, occ, steps })
    }

    /// Records a grid update of `total` points (`c`: its cell parameters,
    /// `first` and `count` set here per batch): decay, the occupied cells'
    /// prefix sums when it draws among them, the batches, then the
    /// threshold and the bitfield.
    pub fn record_grid_update(
        &mut self,
        gpu: &GpuNerfModel,
        enc: &mut wgpu::CommandEncoder,
        c: &CellParams,
        total: usize,
    ) {
        let ctx = &gpu.ctx;
        let n_batches = total.div_ceil(self.batch_points);
        assert!(n_batches <= self.batches.len(), "a grid update larger than the first one bound");
        for (i, batch) in self.batches[..n_batches].iter_mut().enumerate() {
            let first = i * self.batch_points;
            let n = (total - first).min(self.batch_points);
            batch.cells.set(ctx, &CellParams { first: first as u32, count: n as u32, ..*c });
            batch.mlp.set(ctx, &gpu.density.params(n));
            batch.occ.set(ctx, &gpu.occupancy.take_max_params(n, (self.dens_stride, 0), true));
            shaders::resize_items(&mut batch.steps, n as u64);
        }
        let batches = self.batches[..n_batches].iter().flat_map(|b| &b.steps);
        let prefix = (c.all_cells == 0 && c.n_uniform < c.n_per_cascade).then_some(&self.prefix);
        shaders::record(enc, std::iter::once(&self.decay).chain(prefix).chain(batches).chain(&self.finish));
    }

    /// Records the batch of `p.n_rays` rays with `loss` (and the distortion
    /// loss at weight `lambda`) through the ray ops ([`train_rays`]): rays,
    /// sampling, the field forward with compositing and the loss, and the
    /// backward pass into the gradient, in one compute pass.
    pub fn record_rays(
        &mut self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        p: &MarchParams,
        (loss, lambda): (Loss, f32),
    ) {
        let n = p.n_rays as usize;
        self.march.set(ctx, p);
        self.waves.set(ctx, p, self.dens_stride);
        let distortion = lambda / n.max(1) as f32;
        self.composite
            .set(ctx, &CompositeParams { distortion, ..GpuComposite::params(n, loss, MIN_TRANSMITTANCE, true) });
        let o = &mut self.ops;
        for phase in [&mut o.draw, &mut o.sample, &mut o.forward_loss, &mut o.backward] {
            shaders::resize_items(phase, n as u64);
        }
        if let Some(prop) = &mut self.proposal {
            prop.set_batch(ctx, n, p.proposal_n);
        }
        let mut rec = Recorded { k: self, steps: Vec::new() };
        let Ok(()) = train_rays(&mut rec);
        shaders::record(enc, rec.steps);
    }

    /// Records the Adam update (its uniform set by [`GpuAdam::set_step`]),
    /// and the proposal networks' (set by [`GpuProposal::set_adam`]).
    pub fn record_adam(&self, enc: &mut wgpu::CommandEncoder) {
        let prop = self.proposal.iter().flat_map(|p| p.adam());
        shaders::record(enc, std::iter::once(&self.adam).chain(prop));
    }
}
