//! The image trainer on the GPU: a training step runs entirely on the
//! device (one submission: sample positions, fused forward + image loss +
//! backward, Adam), with no readback except the per-workgroup loss sums,
//! read only when progress is reported. Same model, flat parameters,
//! configuration, loss, optimiser and schedule as
//! `ngp_core::image_trainer::ImageTrainer`, so snapshots move between the
//! two; the batch positions come from the GPU sampler (sample.wgsl) rather
//! than the CPU's PCG32 streams.

use ngp_core::adam::{Adam, ParamGroup};
use ngp_core::config::ImageConfig;
use ngp_core::field::ImageField;
use ngp_core::image_io::{LinearImage, mse_to_psnr};
use ngp_core::image_trainer::ImageModel;
use ngp_core::progress::{Budget, Progress};
use ngp_core::train::{StepReport, TrainBackend};

use crate::adam::{AdamBuffers, GpuAdam, GpuEma};
use crate::context::{GpuContext, PendingRead};
use crate::error::{GpuError, Result};
use crate::mlp::{FieldForward, FieldShape, GpuField, MlpParams, Points};
use crate::sample::{GpuSampler, GpuToF16, SampleParams};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage, Uniform};

/// The device-side state of an image model and its training.
pub struct GpuImageTrainer {
    /// The device the trainer's buffers and kernels live on.
    pub ctx: GpuContext,
    /// The training configuration (encoding, network, loss, optimiser, batch size).
    pub config: ImageConfig,
    /// The model's layout on the host: hash grid, MLP and where each lies in the flat parameters.
    pub field: ImageField,
    /// Size of the target image.
    pub width: u32,
    /// Height of the target image in pixels (`width` is its width).
    pub height: u32,
    /// Steps taken.
    pub step: u32,
    /// Storage of the forward (render) pass: f16 copies of the parameters
    /// are refreshed before rendering when F16.
    pub render_storage: Storage,
    seed: u32,
    groups: Vec<ParamGroup>,
    shape: FieldShape,
    fwd: GpuField,
    adam: GpuAdam,
    /// The EMA of the weights, recorded after Adam, when the optimiser keeps one.
    ema: Option<GpuEma>,
    /// The step's (seed, step) for the sampler, rewritten per step.
    sample_u: Uniform<SampleParams>,
    /// The step bound once: the batch's positions, the fused forward +
    /// loss + backward, Adam.
    steps: Vec<Bound>,
    to_f16: Option<GpuToF16>,
    /// The flat parameters, one f32 each (`field.n_params`): hash tables, then the MLP at `field.mlp_offset`.
    pub params: wgpu::Buffer,
    /// Adam's first moment, one f32 per parameter.
    pub m: wgpu::Buffer,
    /// Adam's second moment, one f32 per parameter.
    pub v: wgpu::Buffer,
    /// The gradient the backward pass accumulates, one f32 per parameter (Adam zeroes it after its update).
    pub grad: wgpu::Buffer,
    /// `batch x 2` positions of the last step.
    pub positions: wgpu::Buffer,
    params16: Option<wgpu::Buffer>,
    /// The target image (linear RGB, f32), as the batch reads it.
    target: wgpu::Buffer,
    partials: wgpu::Buffer,
    n_partials: usize,
    /// Samples (pixel positions) trained so far.
    samples_trained: u64,
}

impl GpuImageTrainer {
    /// A fresh model (initialised as the CPU trainer's for the same seed).
    pub fn new(
        ctx: &GpuContext,
        config: ImageConfig,
        target: &LinearImage,
        seed: u64,
        storage: Storage,
    ) -> Result<Self> {
        config.validate()?;
        let field = ImageField::new(&config.encoding, &config.network, 3);
        let params = field.init_params(seed);
        Self::with_state(ctx, config, field, target, &params, None, 0, seed, storage)
    }

    /// Resumes from a model (a snapshot of either backend), with its Adam
    /// state when given.
    pub fn from_model(
        ctx: &GpuContext,
        model: &ImageModel,
        adam: Option<&Adam>,
        target: &LinearImage,
        seed: u64,
        storage: Storage,
    ) -> Result<Self> {
        let field = ImageField::new(&model.config.encoding, &model.config.network, 3);
        Self::with_state(ctx, model.config.clone(), field, target, &model.params, adam, model.step, seed, storage)
    }

    fn with_state(
        ctx: &GpuContext,
        config: ImageConfig,
        field: ImageField,
        target: &LinearImage,
        params: &[f32],
        adam: Option<&Adam>,
        step: u32,
        seed: u64,
        render_storage: Storage,
    ) -> Result<Self> {
        render_storage.check(ctx, "image render")?;
        let n = field.n_params;
        if params.len() != n {
            return Err(GpuError::Unsupported(format!("{} parameters given, the model needs {n}", params.len())));
        }
        let shape = FieldShape::new(&field.grid, &field.mlp, field.mlp_offset)?;
        let fwd = GpuField::new(ctx, shape.clone(), render_storage, Scatter::Auto)?;
        let scatter = Scatter::Auto.resolve(ctx, "image train")?;
        let wg = shape.backward_wg(ctx)?;
        let train = Kernel::new(ctx, "image train", &shape.backward_source(scatter, shaders::LOSS_IMAGE, wg), wg)?;
        let batch = config.batch_size as usize;
        let groups = field.groups();
        let (m, v) = match adam {
            Some(a) if a.m.len() == n && a.v.len() == n => (ctx.upload("adam m", &a.m)?, ctx.upload("adam v", &a.v)?),
            _ => (ctx.zeros("adam m", n)?, ctx.zeros("adam v", n)?),
        };
        let params_b = ctx.upload("params", params)?;
        let grad = ctx.zeros("gradient", n)?;
        let positions = ctx.zeros("positions", batch * 2)?;
        ctx.check_binding("the target image", target.data.len() as u64 * 4)?;
        let target_b = ctx.upload("target image", &target.data)?;
        let n_partials = train.workgroups(batch as u64) as usize;
        let partials = ctx.zeros("loss partials", n_partials * 2)?;
        let (loss, delta) = shaders::loss_code(config.loss);
        let u = ctx.uniform(
            "image train params",
            &MlpParams {
                n: batch as u32,
                pos_mode: 0,
                width: target.width,
                height: target.height,
                mlp_offset: field.mlp_offset as u32,
                loss,
                loss_delta: delta,
                inv_count: 1.0 / (batch * 3) as f32,
            },
        );
        let g0 = [(0, &u), (1, &fwd.levels), (2, &params_b), (3, &positions), (4, &target_b), (5, &partials)];
        let seed = (seed ^ (seed >> 32)) as u32;
        let sample_u =
            Uniform::new(ctx, "sample params", &SampleParams { n_values: (batch * 2) as u32, seed, step, _pad: 0 });
        let adam = GpuAdam::new(ctx, n, &groups)?;
        let steps = vec![
            GpuSampler::new(ctx)?.bind(ctx, &sample_u, &positions, batch * 2)?,
            train.bound_groups(ctx, &[&g0, &[(0, &grad)]], Launch::Threads(batch as u64))?,
            adam.bind(ctx, AdamBuffers { params: &params_b, m: &m, v: &v, grad: &grad })?,
        ];
        let ema = (config.optimizer.ema_decay > 0.0).then(|| GpuEma::new(ctx, n, &params_b)).transpose()?;
        let (to_f16, params16) = if render_storage == Storage::F16 {
            (Some(GpuToF16::new(ctx)?), Some(GpuToF16::alloc(ctx, n)?))
        } else {
            (None, None)
        };
        Ok(Self {
            ctx: ctx.clone(),
            adam,
            ema,
            sample_u,
            steps,
            config,
            field,
            width: target.width,
            height: target.height,
            step,
            render_storage,
            seed,
            groups,
            shape,
            fwd,
            to_f16,
            params: params_b,
            m,
            v,
            grad,
            positions,
            params16,
            target: target_b,
            partials,
            n_partials,
            samples_trained: 0,
        })
    }

    /// The parameter groups (as the CPU trainer's).
    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Records and submits one training step; nothing is read back, and
    /// nothing is created (the step was bound once).
    pub fn step(&mut self) -> Result<()> {
        let ctx = &self.ctx;
        let batch = self.config.batch_size as usize;
        let sp = SampleParams { n_values: (batch * 2) as u32, seed: self.seed, step: self.step, _pad: 0 };
        self.sample_u.set(ctx, &sp);
        self.adam.set_step(ctx, &self.config.optimizer, self.step);
        if let Some(e) = &self.ema {
            e.set_step(ctx, self.config.optimizer.ema_decay, self.step + 1);
        }
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("image step") });
        shaders::record(&mut enc, self.steps.iter().chain(self.ema.as_ref().map(GpuEma::bound)));
        ctx.submit([enc.finish()]);
        self.step += 1;
        self.samples_trained += batch as u64;
        Ok(())
    }

    /// (loss, mse) of the last step, averaged over the batch's values
    /// (waits for the step and reads the per-workgroup sums).
    pub fn last_stats(&self) -> Result<(f64, f64)> {
        let p: Vec<f32> = self.ctx.read("loss partials", &self.partials, self.n_partials * 2)?;
        let count = (self.config.batch_size * 3) as f64;
        let (l, m) = crate::context::sum_pairs(&p);
        Ok((l / count, m / count))
    }

    /// Trains until the budget runs out, reporting every `report_every`
    /// steps and at the end, through the shared loop
    /// ([`ngp_core::train::train`]). The device is never waited for per
    /// step: a report step starts an asynchronous read of its loss sums,
    /// and its progress is emitted once they arrive (a few steps later, or
    /// at the end). With a time budget the device is synchronised every 4
    /// steps to measure training time. Time spent in `on_progress` is not counted.
    pub fn train(
        &mut self,
        budget: Budget,
        report_every: u32,
        on_progress: &mut dyn FnMut(&Progress, &mut Self),
    ) -> Result<()> {
        ngp_core::train::train(self, budget, report_every, &mut |p, _, t| on_progress(p, t))
    }

    /// The weights to evaluate: the EMA when the optimiser keeps one, else
    /// the trained parameters.
    pub fn eval_params(&self) -> &wgpu::Buffer {
        self.ema.as_ref().map_or(&self.params, |e| &e.ema)
    }

    /// Renders the field (with [`GpuImageTrainer::eval_params`]) at the
    /// pixel centres of a `width x height` grid.
    pub fn render(&self, width: u32, height: u32) -> Result<LinearImage> {
        let ctx = &self.ctx;
        let n = width as usize * height as usize;
        let out = ctx.poisoned("render", n * 3)?;
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let params = match (&self.to_f16, &self.params16) {
            (Some(c), Some(p16)) => {
                c.convert(ctx, &mut enc, self.eval_params(), p16, self.field.n_params)?;
                p16
            }
            _ => self.eval_params(),
        };
        let b = FieldForward { params, positions: &self.positions, out: &out };
        self.fwd.forward(ctx, &mut enc, b, Points::Pixels { width, height })?;
        ctx.submit([enc.finish()]);
        Ok(LinearImage { width, height, data: ctx.read("render", &out, n * 3)? })
    }

    /// PSNR of the field (with [`GpuImageTrainer::eval_params`]) rendered
    /// at the target's resolution against the target (linear colour,
    /// clamped to [0, 1], peak 1), as the CPU trainer's `full_psnr` (reads
    /// both back).
    pub fn full_psnr(&self) -> Result<f64> {
        let img = self.render(self.width, self.height)?;
        let target = self.ctx.read::<f32>("target image", &self.target, img.data.len())?;
        Ok(ngp_core::image_io::psnr(&img.data, &target))
    }

    /// The model as the CPU holds it (reads the trained parameters back).
    pub fn to_model(&self) -> Result<ImageModel> {
        self.model_of(&self.params)
    }

    /// The model to evaluate, render and snapshot, as the CPU holds it: with
    /// the EMA of the weights when the optimiser keeps one (read back).
    pub fn to_eval_model(&self) -> Result<ImageModel> {
        self.model_of(self.eval_params())
    }

    fn model_of(&self, params: &wgpu::Buffer) -> Result<ImageModel> {
        Ok(ImageModel {
            config: self.config.clone(),
            field: self.field.clone(),
            params: self.ctx.read("params", params, self.field.n_params)?,
            width: self.width,
            height: self.height,
            step: self.step,
        })
    }

    /// The optimiser state as the CPU holds it.
    pub fn to_adam(&self) -> Result<Adam> {
        let n = self.field.n_params;
        let (m, v) = (self.ctx.read("adam m", &self.m, n)?, self.ctx.read("adam v", &self.v, n)?);
        Ok(Adam { m, v, step: self.step, ema: Vec::new() })
    }

    /// The fused field kernels' shape.
    pub fn shape(&self) -> &FieldShape {
        &self.shape
    }
}

/// Renders an image model (a snapshot of either backend) on the GPU at the
/// pixel centres of a `width x height` grid.
pub fn render_model(
    ctx: &GpuContext,
    model: &ImageModel,
    width: u32,
    height: u32,
    storage: Storage,
) -> Result<LinearImage> {
    let shape = FieldShape::new(&model.field.grid, &model.field.mlp, model.field.mlp_offset)?;
    let field = GpuField::new(ctx, shape, storage, Scatter::Auto)?;
    let n = width as usize * height as usize;
    let params32 = ctx.upload("params", &model.params)?;
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let params = if storage == Storage::F16 {
        let c = GpuToF16::new(ctx)?;
        let p16 = GpuToF16::alloc(ctx, model.params.len())?;
        c.convert(ctx, &mut enc, &params32, &p16, model.params.len())?;
        p16
    } else {
        params32
    };
    let out = ctx.poisoned("render", n * 3)?;
    let unused = ctx.zeros("positions (unused for pixel grids)", 4)?;
    field.forward(
        ctx,
        &mut enc,
        FieldForward { params: &params, positions: &unused, out: &out },
        Points::Pixels { width, height },
    )?;
    ctx.submit([enc.finish()]);
    Ok(LinearImage { width, height, data: ctx.read("render", &out, n * 3)? })
}

/// A step's loss sums in flight, with the sample counter at that step.
pub struct LossRead {
    read: PendingRead,
    samples: u64,
}

impl LossRead {
    /// The (loss, squared error) sums once they have arrived (or, with
    /// `wait`, waiting for them).
    pub(crate) fn poll(&self, ctx: &GpuContext, wait: bool) -> Result<Option<(f64, f64, u64)>> {
        let p = if wait { Some(self.read.wait::<f32>(ctx)?) } else { self.read.try_read::<f32>(ctx)? };
        Ok(p.map(|p| {
            let (l, m) = crate::context::sum_pairs(&p);
            (l, m, self.samples)
        }))
    }

    pub(crate) fn start(ctx: &GpuContext, partials: &wgpu::Buffer, n_partials: usize, samples: u64) -> Self {
        Self::start_all(ctx, &[(partials, n_partials)], samples)
    }

    /// Starts reading several buffers of (loss, squared error) pairs (the
    /// first `n` pairs of each) into one staging buffer: their sums add up.
    pub(crate) fn start_all(ctx: &GpuContext, parts: &[(&wgpu::Buffer, usize)], samples: u64) -> Self {
        let pairs: Vec<_> = parts.iter().map(|&(b, n)| (b, n * 2)).collect();
        Self { read: ctx.read_async_parts::<f32>("loss partials", &pairs), samples }
    }
}

/// The learning rate of the hash tables after `step` steps.
pub(crate) fn learning_rate(config: &ngp_core::config::AdamConfig, step: u32) -> f64 {
    Adam { step, ..Default::default() }.learning_rates(config).1 as f64
}

impl TrainBackend for GpuImageTrainer {
    type Error = GpuError;
    type Extra = ();
    type Step = ();
    type Pending = LossRead;

    fn begin(&mut self) -> Result<u64> {
        Ok(self.samples_trained)
    }

    fn submit_step(&mut self) -> Result<()> {
        self.step()
    }

    fn steps_taken(&self) -> u32 {
        self.step
    }

    fn learning_rate(&self) -> f64 {
        learning_rate(&self.config.optimizer, self.step)
    }

    fn sync(&mut self) -> Result<()> {
        self.ctx.wait()
    }

    fn request_stats(&mut self, _: ()) -> Result<LossRead> {
        Ok(LossRead::start(&self.ctx, &self.partials, self.n_partials, self.samples_trained))
    }

    fn poll_stats(&mut self, pending: &mut LossRead, wait: bool) -> Result<Option<StepReport<()>>> {
        let count = (self.config.batch_size * 3) as f64;
        Ok(pending.poll(&self.ctx, wait)?.map(|(l, m, samples)| StepReport {
            loss: l / count,
            psnr: mse_to_psnr(m / count),
            samples,
            iou: None,
            extra: (),
        }))
    }
}
