//! The SDF trainer on the GPU: a step runs entirely on the device, in one
//! submission: each step's samples (instant-ngp's surface, near and uniform
//! mix, with BVH distances and winding-number signs, [`crate::sdf_sample`]
//! on the mesh uploaded once by [`crate::mesh_truth`]), the fused forward +
//! loss + backward, and Adam. The host writes only the sampler's and Adam's
//! uniforms. Same model, flat parameters, configuration and snapshots as
//! `ngp_core::sdf::SdfTrainer`, whose samples come from the same
//! distribution (not the same random stream). With `eikonal_weight > 0`
//! the Eikonal term runs on the device too ([`crate::eikonal`]): the
//! sampler writes the four probes of each uniform sample.

use ngp_core::adam::{Adam, ParamGroup};
use ngp_core::config::SdfConfig;
use ngp_core::mesh::Mesh;
use ngp_core::progress::{Budget, Progress};
use ngp_core::sdf::eval::IouProbe;
use ngp_core::sdf::{MeshTruth, SdfModel};
use ngp_core::train::{StepReport, TrainBackend};

use crate::adam::{AdamBuffers, GpuAdam, GpuEma};
use crate::context::GpuContext;
use crate::eikonal::GpuEikonal;
use crate::error::{GpuError, Result};
use crate::image::{LossRead, learning_rate};
use crate::mesh_truth::GpuMeshTruth;
use crate::mlp::{FieldForward, FieldShape, GpuField, MlpParams, Points};
use crate::sdf_sample::{BatchBuffers, GpuSdfSampler};
use crate::shaders::{self, Bound, Kernel, Launch, Scatter, Storage};
use ngp_core::sdf::eikonal_points;

/// The device-side state of an SDF model and its training, with the mesh's ground truth on the device (where
/// batches are drawn) and on the host (for evaluation).
pub struct GpuSdfTrainer {
    /// The device the trainer's buffers and kernels live on.
    pub ctx: GpuContext,
    /// The model as on the CPU; its `params` are refreshed by [`Self::to_model`].
    pub model: SdfModel,
    /// The mesh in the unit cube with its BVH and surface sampler (the IoU's ground truth).
    pub truth: MeshTruth,
    /// The same BVH and sampler on the device.
    pub mesh: GpuMeshTruth,
    sampler: GpuSdfSampler,
    groups: Vec<ParamGroup>,
    adam: GpuAdam,
    /// The step bound once: the batch, the Eikonal term, the fused forward + loss + backward, then Adam.
    steps: Vec<Bound>,
    /// The flat parameters on the device, one f32 each (grid, then the MLP at `model.field.mlp_offset`).
    pub params: wgpu::Buffer,
    m: wgpu::Buffer,
    v: wgpu::Buffer,
    positions: wgpu::Buffer,
    targets: wgpu::Buffer,
    partials: wgpu::Buffer,
    n_partials: usize,
    /// The Eikonal term's kernels and buffers (with `eikonal_weight > 0`).
    eikonal: Option<GpuEikonal>,
    /// The EMA of the weights, updated after each Adam step (with `ema_decay > 0`, as the CPU trainer's).
    ema: Option<GpuEma>,
    /// Samples trained so far.
    samples_trained: u64,
    /// The report's IoU pass (made at the first report).
    report_iou: Option<IouPass>,
}

/// The report's IoU on the device ([`IouProbe::report`], as the CPU
/// trainer's): the model's distances at the probe's points by the fused
/// forward, read back, against the mesh's side of each.
struct IouPass {
    probe: IouProbe,
    field: GpuField,
    positions: wgpu::Buffer,
    out: wgpu::Buffer,
}

impl IouPass {
    fn new(ctx: &GpuContext, model: &SdfModel, truth: &MeshTruth) -> Result<Self> {
        let probe = IouProbe::report(truth);
        let f = &model.field;
        let shape = FieldShape::new(&f.grid, &f.mlp, f.mlp_offset)?;
        let pos: Vec<f32> = probe.points.iter().flat_map(|p| p.to_array()).collect();
        Ok(Self {
            field: GpuField::new(ctx, shape, Storage::F32, Scatter::Auto)?,
            positions: ctx.upload("IoU points", &pos)?,
            out: ctx.zeros("IoU distances", probe.points.len())?,
            probe,
        })
    }

    /// The IoU of the parameters in `params` (waits for the device).
    fn measure(&self, ctx: &GpuContext, params: &wgpu::Buffer) -> Result<f64> {
        let n = self.probe.points.len();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let b = FieldForward { params, positions: &self.positions, out: &self.out };
        self.field.forward(ctx, &mut enc, b, Points::Buffer(n))?;
        ctx.submit([enc.finish()]);
        Ok(self.probe.iou(&ctx.read::<f32>("IoU distances", &self.out, n)?))
    }
}

impl GpuSdfTrainer {
    /// A fresh model of `mesh` (initialised as the CPU trainer's for the same seed) with zero Adam state. Fails
    /// with an invalid configuration, an unsupported field shape, or a kernel the device cannot build.
    pub fn new(ctx: &GpuContext, config: SdfConfig, mesh: &Mesh, seed: u64) -> Result<Self> {
        let truth = MeshTruth::new(mesh);
        let model = SdfModel::new(config, truth.transform, truth.region, seed)?;
        let field = &model.field;
        let n = field.n_params;
        let shape = FieldShape::new(&field.grid, &field.mlp, field.mlp_offset)?;
        let scatter = Scatter::Auto.resolve(ctx, "sdf train")?;
        let wg = shape.backward_wg(ctx)?;
        let train = Kernel::new(ctx, "sdf train", &shape.backward_source(scatter, shaders::LOSS_SDF, wg), wg)?;
        let batch = model.config.batch_size as usize;
        let groups = field.groups();
        let params = ctx.upload("params", &model.params)?;
        let (m, v, grad) = (ctx.zeros("adam m", n)?, ctx.zeros("adam v", n)?, ctx.zeros("gradient", n)?);
        let positions = ctx.zeros("positions", batch * 3)?;
        let targets = ctx.zeros("target distances", batch)?;
        let n_partials = train.workgroups(batch as u64) as usize;
        let partials = ctx.zeros("loss partials", n_partials * 2)?;
        let (loss, delta) = shaders::loss_code(model.config.loss);
        let levels = ctx.upload("grid levels", &crate::encoding::level_table(&shape.geom)?)?;
        let u = ctx.uniform(
            "sdf train params",
            &MlpParams {
                n: batch as u32,
                pos_mode: 0,
                width: 0,
                height: 0,
                mlp_offset: field.mlp_offset as u32,
                loss,
                loss_delta: delta,
                inv_count: 1.0 / batch as f32,
            },
        );
        let g0 = [(0, &u), (1, &levels), (2, &params), (3, &positions), (4, &targets), (5, &partials)];
        let adam = GpuAdam::new(ctx, n, &groups)?;
        let lambda = model.config.eikonal_weight;
        let eikonal = (lambda > 0.0 && eikonal_points(batch) > 0)
            .then(|| GpuEikonal::new(ctx, &shape, (&params, &grad), (eikonal_points(batch), lambda, batch)))
            .transpose()?;
        let (eikonal, eikonal_steps) = eikonal.map_or((None, Vec::new()), |(e, s)| (Some(e), s));
        let mesh = GpuMeshTruth::new(ctx, &truth)?;
        let out =
            BatchBuffers { positions: &positions, targets: &targets, probes: eikonal.as_ref().map(|e| &e.probes) };
        let (sampler, sample) = GpuSdfSampler::new(ctx, &mesh, (&model.region, batch, seed), out)?;
        let mut steps = vec![sample];
        steps.extend(eikonal_steps);
        steps.push(train.bound_groups(ctx, &[&g0, &[(0, &grad)]], Launch::Threads(batch as u64))?);
        steps.push(adam.bind(ctx, AdamBuffers { params: &params, m: &m, v: &v, grad: &grad })?);
        let ema = (model.config.optimizer.ema_decay > 0.0).then(|| GpuEma::new(ctx, n, &params)).transpose()?;
        Ok(Self {
            ctx: ctx.clone(),
            adam,
            steps,
            model,
            truth,
            mesh,
            sampler,
            groups,
            params,
            m,
            v,
            positions,
            targets,
            partials,
            n_partials,
            eikonal,
            ema,
            samples_trained: 0,
            report_iou: None,
        })
    }

    /// The parameter groups (as the CPU trainer's).
    pub fn groups(&self) -> &[ParamGroup] {
        &self.groups
    }

    /// Records and submits the step ([`Self::record_step`], then the submission).
    pub fn step(&mut self) -> Result<()> {
        let commands = self.record_step();
        self.ctx.submit([commands]);
        Ok(())
    }

    /// All the host does for a step, short of submitting it: writes the
    /// sampler's step and Adam's learning rates (queue writes) and records
    /// the step's commands, which the caller must submit before recording
    /// the next (the batch is drawn on the device). Counts the step as taken.
    pub fn record_step(&mut self) -> wgpu::CommandBuffer {
        self.sampler.set_step(&self.ctx, self.model.step);
        self.adam.set_step(&self.ctx, &self.model.config.optimizer, self.model.step);
        if let Some(e) = &self.ema {
            e.set_step(&self.ctx, self.model.config.optimizer.ema_decay, self.model.step + 1);
        }
        let mut enc =
            self.ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sdf step") });
        shaders::record(&mut enc, &self.steps);
        if let Some(e) = &self.ema {
            shaders::record(&mut enc, [e.bound()]);
        }
        self.model.step += 1;
        self.samples_trained += self.model.config.batch_size as u64;
        enc.finish()
    }

    /// The last step's batch as the device drew it: positions (`batch x
    /// 3`), targets, and the Eikonal probes (empty without the term); waits
    /// for the step.
    pub fn read_batch(&self) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
        let batch = self.model.config.batch_size as usize;
        let pos = self.ctx.read("positions", &self.positions, batch * 3)?;
        let tgt = self.ctx.read("target distances", &self.targets, batch)?;
        let probes = match &self.eikonal {
            Some(e) => self.ctx.read("eikonal probes", &e.probes, eikonal_points(batch) * 12)?,
            None => Vec::new(),
        };
        Ok((pos, tgt, probes))
    }

    /// (loss, mean squared distance error) of the last step (waits for
    /// it); the loss includes the Eikonal term's when there is one.
    pub fn last_stats(&self) -> Result<(f64, f64)> {
        let (l, m, _) = self.loss_read().poll(&self.ctx, true)?.expect("a waited read");
        let n = self.model.config.batch_size as f64;
        Ok((l / n, m / n))
    }

    /// Starts reading the step's loss partials and, with the Eikonal term,
    /// its partials (their sums add up: the loss includes the term, as the CPU trainer's).
    fn loss_read(&self) -> LossRead {
        let mut parts = vec![(&self.partials, self.n_partials)];
        parts.extend(self.eikonal.as_ref().map(|e| (&e.partials, e.n_partials)));
        LossRead::start_all(&self.ctx, &parts, self.samples_trained)
    }

    /// Trains until the budget runs out; progress every `report_every` steps
    /// and at the end, through the shared loop ([`ngp_core::train::train`]):
    /// a report's loss is read asynchronously, as the image trainer's. Each
    /// report's IoU is the CPU trainer's ([`IouProbe::report`]: 2^14 fixed
    /// points of the mesh's bounds), the distances computed on the device
    /// and read back (an evaluation, not counted as training time).
    pub fn train(
        &mut self,
        budget: Budget,
        report_every: u32,
        on_progress: &mut dyn FnMut(&Progress, &mut Self),
    ) -> Result<()> {
        ngp_core::train::train(self, budget, report_every, &mut |p, _, t| on_progress(p, t))
    }

    /// The model as the CPU holds it (reads the parameters back).
    pub fn to_model(&self) -> Result<SdfModel> {
        let mut m = self.model.clone();
        m.params = self.ctx.read("params", &self.params, self.model.field.n_params)?;
        Ok(m)
    }

    /// The model to evaluate (reads the parameters back): with
    /// `ema_decay > 0` the EMA of the weights (as the CPU trainer's
    /// `eval_model`), else [`Self::to_model`]'s.
    pub fn eval_model(&self) -> Result<SdfModel> {
        let Some(e) = &self.ema else { return self.to_model() };
        let mut m = self.model.clone();
        m.params = self.ctx.read("params (EMA)", &e.ema, self.model.field.n_params)?;
        Ok(m)
    }

    /// The optimiser state as the CPU holds it.
    pub fn to_adam(&self) -> Result<Adam> {
        let n = self.model.field.n_params;
        Ok(Adam {
            m: self.ctx.read("adam m", &self.m, n)?,
            v: self.ctx.read("adam v", &self.v, n)?,
            step: self.model.step,
            ema: Vec::new(),
        })
    }
}

impl TrainBackend for GpuSdfTrainer {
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
        self.model.step
    }

    fn learning_rate(&self) -> f64 {
        learning_rate(&self.model.config.optimizer, self.model.step)
    }

    fn sync(&mut self) -> Result<()> {
        self.ctx.wait()
    }

    fn request_stats(&mut self, _: ()) -> Result<LossRead> {
        Ok(self.loss_read())
    }

    fn poll_stats(&mut self, pending: &mut LossRead, wait: bool) -> Result<Option<StepReport<()>>> {
        let n = self.model.config.batch_size as f64;
        Ok(pending.poll(&self.ctx, wait)?.map(|(l, _, samples)| StepReport {
            loss: l / n,
            psnr: f64::NAN,
            samples,
            iou: None,
            extra: (),
        }))
    }

    /// The report's IoU ([`IouProbe::report`]) of the weights to evaluate
    /// (the EMA when kept), every report.
    fn evaluate(&mut self, report: &mut StepReport<()>, _finished: bool) -> Result<()> {
        if self.report_iou.is_none() {
            self.report_iou = Some(IouPass::new(&self.ctx, &self.model, &self.truth)?);
        }
        let params = self.ema.as_ref().map_or(&self.params, |e| &e.ema);
        let pass = self.report_iou.as_ref().expect("made above");
        report.iou = Some(pass.measure(&self.ctx, params)?);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ngp_core::config::{HashGridConfig, Loss, MlpConfig};
    use ngp_core::field::ImageScratch;

    fn knot() -> Mesh {
        Mesh::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/knot.obj")).unwrap()
    }

    fn small(loss: Loss) -> SdfConfig {
        SdfConfig {
            encoding: HashGridConfig::with_max_resolution(8, 2, 14, 8, 256.0),
            network: MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() },
            batch_size: 1024,
            loss,
            ..Default::default()
        }
    }

    /// The first moment's absolute error after one step, whatever the loss:
    /// about 4e-8 on the knot (seeds 3 to 5, with the CPU's samples or the
    /// device's), which is more than 3e-3 of the largest value for a pure
    /// L2 loss, whose initial gradient is small (8e-6 to 2e-5).
    const M_FLOOR: f32 = 1e-7;

    /// One GPU step against a CPU oracle on the samples the device drew
    /// (read back): the loss (1e-4 relative) and Adam's first moment after
    /// one step, which is (1 - beta1) times the gradient: within 1e-3
    /// relative plus 3e-3 of the largest plus [`M_FLOOR`] (an initial L2
    /// gradient sums many cancelling f32 terms, in another order on the
    /// device). The device's Eikonal probes are the CPU's rule on its
    /// positions (1e-6).
    #[test]
    fn one_sdf_step_matches_the_cpu_on_its_samples() {
        let Some(ctx) = crate::context::test_context() else { return };
        let with_eikonal = SdfConfig { eikonal_weight: 0.5, ..small(Loss::L2) };
        for cfg in [small(Loss::Mape), small(Loss::L2), with_eikonal] {
            let loss = cfg.loss;
            let mut g = GpuSdfTrainer::new(&ctx, cfg.clone(), &knot(), 3).unwrap();
            let p0 = g.model.params.clone();
            g.step().unwrap();
            let (pos, tgt, device_probes) = g.read_batch().unwrap();
            let n = tgt.len();
            let field = &g.model.field;
            let mut s = ImageScratch::default();
            // The data samples, then the Eikonal term's probes (as the CPU trainer lays them out).
            let probes = ngp_core::sdf::eikonal_probes(&pos);
            if cfg.eikonal_weight > 0.0 {
                assert_eq!(device_probes.len(), probes.len());
                let worst = device_probes.iter().zip(&probes).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                assert!(worst <= 1e-6, "probes differ by {worst}");
            }
            let all: Vec<f32> = pos.iter().chain(&probes).copied().collect();
            let total = all.len() / 3;
            field.forward(&p0, &all, total, &mut s);
            let out = s.mlp.output().to_vec();
            let mut cpu_loss = 0f64;
            s.d_out = vec![0.0; total];
            for i in 0..n {
                let (l, d) = cfg.loss.eval(out[i], tgt[i]);
                cpu_loss += l as f64;
                s.d_out[i] = d / n as f32;
            }
            let n_eik = probes.len() / 12;
            let scale = cfg.eikonal_weight / n_eik.max(1) as f32;
            for j in 0..n_eik {
                let (f, d) = (&out[n + 4 * j..n + 4 * j + 4], &mut s.d_out[n + 4 * j..n + 4 * j + 4]);
                cpu_loss += (scale * ngp_core::sdf::eikonal_penalty(f, scale, d) * n as f32) as f64;
            }
            let mut grad = vec![0f32; field.n_params];
            field.backward(&p0, &mut grad, &mut s);
            let (gpu_loss, _) = g.last_stats().unwrap();
            let cpu_loss = cpu_loss / n as f64;
            assert!((gpu_loss - cpu_loss).abs() <= 1e-4 * cpu_loss.abs(), "{loss:?}: loss {gpu_loss} vs {cpu_loss}");
            let m = g.to_adam().unwrap().m;
            let want: Vec<f32> = grad.iter().map(|x| (1.0 - cfg.optimizer.beta1) * x).collect();
            let max = want.iter().fold(0f32, |a, b| a.max(b.abs()));
            assert!(max > 0.0);
            for (i, (a, b)) in m.iter().zip(&want).enumerate() {
                assert!(
                    (a - b).abs() <= 3e-3 * max + 1e-3 * b.abs() + M_FLOOR,
                    "{loss:?}: parameter {i}: m {a} vs {b} (largest {max})"
                );
            }
        }
    }

    #[test]
    fn gpu_sdf_training_learns_the_knot_and_its_snapshot_loads_on_the_cpu() {
        let Some(ctx) = crate::context::test_context() else { return };
        let cfg = SdfConfig {
            optimizer: ngp_core::config::AdamConfig {
                learning_rate: 1e-2,
                grid_learning_rate: 1e-2,
                ..Default::default()
            },
            loss: Loss::L2,
            ..small(Loss::L2)
        };
        let mut g = GpuSdfTrainer::new(&ctx, cfg.clone(), &knot(), 5).unwrap();
        let mut last = None;
        g.train(Budget::steps(56), 28, &mut |p, _| last = Some(p.clone())).unwrap();
        let last = last.unwrap();
        assert!(last.finished && last.step == 56);
        // The report's IoU is the CPU trainer's definition, measured on the device.
        let cpu = IouProbe::report(&g.truth).measure(&g.eval_model().unwrap()).unwrap();
        let got = last.iou.unwrap();
        assert!((got - cpu).abs() <= 1e-3, "the report's IoU {got} vs the CPU's measure {cpu}");
        // The reported loss is the last step's, the Eikonal term's included when set.
        for eikonal in [0.0, 0.5] {
            let mut e =
                GpuSdfTrainer::new(&ctx, SdfConfig { eikonal_weight: eikonal, ..cfg.clone() }, &knot(), 5).unwrap();
            let mut reported = None;
            e.train(Budget::steps(3), 3, &mut |p, _| reported = Some(p.loss)).unwrap();
            let (want, _) = e.last_stats().unwrap();
            let got = reported.unwrap();
            assert!((got - want).abs() <= 1e-6 * want, "Eikonal {eikonal}: reported loss {got} vs the step's {want}");
        }
        // The step was bound once: nothing created per step, nothing waited for.
        let c = crate::context::assert_steps_create_nothing(&ctx, 4, || g.step());
        // The batch, the fused step, Adam.
        assert_eq!(c.dispatches, 12, "{c:?}");
        let model = g.to_model().unwrap();
        let iou = ngp_core::sdf::eval::iou(&model, &g.truth, 1 << 15, 9);
        assert!(iou > 0.8, "IoU {iou} after 60 GPU steps");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.ngp");
        model.to_snapshot(Some(&g.to_adam().unwrap())).save(&p).unwrap();
        let back = SdfModel::from_snapshot(&ngp_core::snapshot::Snapshot::load(&p).unwrap(), &p).unwrap();
        assert_eq!(back.params, model.params);
    }

    /// `--ema` on the device: after each step the EMA follows the
    /// parameters as ngp_core::adam's rule (`ema_coefficients`) says, and
    /// the model to evaluate is the EMA (the CPU trainer's `eval_model`).
    #[test]
    fn the_ema_of_the_weights_follows_each_step() {
        let Some(ctx) = crate::context::test_context() else { return };
        let mut cfg = small(Loss::L2);
        cfg.optimizer.ema_decay = 0.9;
        let mut g = GpuSdfTrainer::new(&ctx, cfg, &knot(), 5).unwrap();
        let mut want = g.to_model().unwrap().params;
        for t in 1..=3u32 {
            g.step().unwrap();
            let p = g.to_model().unwrap().params;
            let (a, b) = ngp_core::adam::ema_coefficients(0.9, t);
            want.iter_mut().zip(&p).for_each(|(e, x)| *e = a * *e + b * x);
        }
        let got = g.eval_model().unwrap().params;
        let worst = got.iter().zip(&want).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-6, "EMA off by {worst}");
        assert_ne!(got, g.to_model().unwrap().params, "the EMA is not the weights");
    }
}
