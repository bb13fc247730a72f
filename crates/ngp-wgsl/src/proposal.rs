//! The proposal sampler on the device (seed 001's row A; proposal.wgsl):
//! each proposal network (a small hash grid and one hidden layer to a
//! density, `ngp_core::nerf::sampler::ProposalNet`) on the fused field
//! kernels, its level's samples and weights, the fine samples' edges by
//! inverse-CDF sampling (march.wgsl's `fill` then places the fine samples),
//! the interlevel loss against the main field's weights, back through the
//! network, and the networks' Adam (no EMA, as the CPU trainer). N1 of a
//! step comes from `ProposalConfig::n1`, passed to the kernels as a uniform.

use bytemuck::{Pod, Zeroable};
use ngp_core::adam::Adam;
use ngp_core::config::AdamConfig;
use ngp_core::nerf::sampler::{ProposalConfig, ProposalNet};

use crate::adam::{AdamBuffers, GpuAdam};
use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::march::{MarchUniforms, RayBuffers};
use crate::mlp::{FieldBackward, FieldForward, FieldShape, GpuField, MlpParams};
use crate::shaders::{self, Bound, Kernel, Scatter, Storage, Uniform};

/// Mirror of WGSL `ProposalParams` (proposal.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct ProposalParams {
    /// Samples of this level per ray.
    pub n: u32,
    /// Samples of the previous level per ray (0: the first level, stratified).
    pub n_prev: u32,
    /// Fine samples per ray drawn from this level (the last level: the step's N1; 0 otherwise).
    pub n1: u32,
    /// The level's index (the key of its random values).
    pub level: u32,
    /// Weight of the uniform PDF in the inverse-CDF mixture.
    pub mix: f32,
    /// The interlevel loss's weight per ray (`loss_weight / rays`).
    pub scale: f32,
    /// Padding to 32 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 32 bytes; always 0.
    pub _pad1: u32,
}

/// The composed WGSL of the proposal kernels (march.wgsl's module, then
/// proposal.wgsl): entry points `prop_samples`, `prop_weights`, `prop_loss`.
pub fn source() -> String {
    shaders::compose(
        &shaders::header(Storage::F32, &[]),
        &[
            &shaders::nerf_constants(),
            shaders::COMMON,
            shaders::CELLS,
            shaders::INFO,
            shaders::SCAN,
            shaders::MARCH,
            shaders::PROPOSAL,
        ],
    )
}

/// Value `k` of proposal level `level`'s random values at (seed, step), as
/// proposal.wgsl's `prop_key` and `random_value` compute it: the first
/// level's stratified jitter of sample j of ray r is `k = r n + j`; a later
/// level's inverse-CDF offset of ray r is `k = r`, and the fine edges' is
/// at level `levels` (one past the last).
pub fn random(seed: u32, step: u32, level: u32, k: u32) -> f32 {
    use crate::sample::pcg_hash;
    let key = pcg_hash(seed ^ pcg_hash(step.wrapping_add(0x9e37_79b9)));
    let key = pcg_hash(key ^ 0x3c6e_f372u32.wrapping_add(level));
    (pcg_hash(k ^ key) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// The samples per ray of each proposal level (`n0`, then `n0b` when set).
pub fn level_samples(pc: &ProposalConfig) -> Vec<usize> {
    [pc.n0, pc.n0b].iter().filter(|&&n| n > 0).map(|&n| n as usize).collect()
}

/// One proposal level's per-ray buffers (`n` samples per ray, rays of a
/// training batch one after another).
pub struct LevelBuffers {
    /// Samples per ray.
    pub n: usize,
    /// `n + 1` edges per ray in the normalised ray coordinate s.
    pub s: wgpu::Buffer,
    /// The same edges as distances along the ray.
    pub t: wgpu::Buffer,
    /// 3 floats per sample: field positions.
    pub pos: wgpu::Buffer,
    /// The network's density per sample.
    pub sigma: wgpu::Buffer,
    /// The weights per sample.
    pub w: wgpu::Buffer,
    /// dL/d density per sample (the network's dL/d output).
    pub d_sigma: wgpu::Buffer,
    /// Per ray: its interlevel loss (scaled).
    pub loss: wgpu::Buffer,
}

impl LevelBuffers {
    fn new(ctx: &GpuContext, max_rays: usize, n: usize) -> Result<Self> {
        let k = max_rays * n;
        Ok(Self {
            n,
            s: ctx.zeros("proposal edges (s)", max_rays * (n + 1))?,
            t: ctx.zeros("proposal edges (t)", max_rays * (n + 1))?,
            pos: ctx.zeros("proposal positions", k * 3)?,
            sigma: ctx.zeros("proposal densities", k)?,
            w: ctx.zeros("proposal weights", k)?,
            d_sigma: ctx.zeros("proposal density gradients", k)?,
            loss: ctx.zeros("proposal losses", max_rays)?,
        })
    }

    /// Device bytes of the buffers.
    fn bytes(&self) -> u64 {
        [&self.s, &self.t, &self.pos, &self.sigma, &self.w, &self.d_sigma, &self.loss].map(|b| b.size()).iter().sum()
    }
}

/// One proposal network on the device: its fused field kernels and
/// parameters (laid out as the CPU's `ProposalNet::params`).
pub struct GpuProposalNet {
    /// The density field's kernels.
    pub field: GpuField,
    /// The parameters.
    pub params: wgpu::Buffer,
    /// Parameters of the network.
    pub n_params: usize,
}

/// A model's proposal networks on the device and the proposal kernels:
/// what sampling needs, in training and in renders.
pub struct GpuProposalNets {
    /// The sampler's settings.
    pub config: ProposalConfig,
    /// The networks, one per level.
    pub nets: Vec<GpuProposalNet>,
    kernels: Kernels,
}

impl GpuProposalNets {
    /// Uploads the proposal networks `nets` of the sampler `config` (one per level).
    pub fn new(ctx: &GpuContext, config: ProposalConfig, nets: &[ProposalNet]) -> Result<Self> {
        let counts = level_samples(&config);
        if counts.len() != nets.len() {
            return Err(GpuError::Unsupported(format!(
                "{} proposal networks for {} proposal levels",
                nets.len(),
                counts.len()
            )));
        }
        let up = |net: &ProposalNet| -> Result<GpuProposalNet> {
            let f = &net.field;
            let shape = FieldShape::new(&f.grid, &f.mlp, f.mlp_offset)?;
            Ok(GpuProposalNet {
                field: GpuField::new(ctx, shape, Storage::F32, Scatter::Auto)?,
                params: ctx.upload("proposal parameters", &net.params)?,
                n_params: net.params.len(),
            })
        };
        Ok(Self { config, nets: nets.iter().map(up).collect::<Result<_>>()?, kernels: Kernels::new(ctx)? })
    }

    /// Each level's buffers for batches of at most `max_rays` rays.
    pub fn level_buffers(&self, ctx: &GpuContext, max_rays: usize) -> Result<Vec<LevelBuffers>> {
        level_samples(&self.config).into_iter().map(|n| LevelBuffers::new(ctx, max_rays, n)).collect()
    }

    /// The most rays a batch's level buffers may hold on `ctx` (the
    /// positions of the widest level in one binding).
    pub fn max_rays(&self, ctx: &GpuContext) -> usize {
        let widest = level_samples(&self.config).into_iter().max().unwrap_or(1);
        (ctx.binding_limit() / (widest as u64 * 3 * 4)) as usize
    }

    /// Binds the levels' sampling to `levels` (from
    /// [`GpuProposalNets::level_buffers`]) and the batch's ray buffers `b`
    /// (their fine edges sized for N1max), with march uniforms `u`.
    pub fn bind_sampling(
        &self,
        ctx: &GpuContext,
        levels: &[LevelBuffers],
        u: &MarchUniforms,
        b: &RayBuffers,
    ) -> Result<ProposalSampling> {
        let n = levels.len();
        let mut s = ProposalSampling {
            config: self.config,
            n: levels.iter().map(|l| l.n).collect(),
            mlp_offsets: self.nets.iter().map(|net| net.field.params(0)).collect(),
            params: (0..n).map(|_| Uniform::new(ctx, "proposal params", &Default::default())).collect(),
            mlp: (0..n).map(|_| Uniform::new(ctx, "proposal mlp params", &Default::default())).collect(),
            steps: Vec::new(),
        };
        s.steps = s.bind(ctx, self, levels, u, b)?;
        Ok(s)
    }

    /// Reads the networks' parameters back into `nets` (of the same shapes).
    pub fn read_into(&self, ctx: &GpuContext, nets: &mut [ProposalNet]) -> Result<()> {
        for (g, n) in self.nets.iter().zip(nets) {
            n.params = ctx.read("proposal parameters", &g.params, g.n_params)?;
        }
        Ok(())
    }

    /// Whether `other` holds networks of the same shapes.
    pub fn same_shape(&self, other: &Self) -> bool {
        self.nets.len() == other.nets.len() && self.nets.iter().zip(&other.nets).all(|(a, b)| a.n_params == b.n_params)
    }

    /// Records copying `src`'s parameters (of the same shapes) into these networks'.
    pub fn record_copy(&self, enc: &mut wgpu::CommandEncoder, src: &Self) {
        for (d, s) in self.nets.iter().zip(&src.nets) {
            enc.copy_buffer_to_buffer(&s.params, 0, &d.params, 0, s.params.size());
        }
    }

    /// Device bytes of the networks' parameters.
    pub fn bytes(&self) -> u64 {
        self.nets.iter().map(|n| n.params.size()).sum()
    }
}

/// A bound kernel of the proposal step and its launch's items per ray
/// (1: per ray; the level's samples: per sample).
struct Step {
    bound: Bound,
    per_ray: usize,
}

/// The proposal levels' sampling bound to a batch's ray buffers: per
/// level its samples, the network's forward, its weights (and the fine
/// edges at the last level); recorded after ray generation and before the
/// march's count (training batches and render batches alike).
pub struct ProposalSampling {
    config: ProposalConfig,
    /// Samples per ray of each level.
    n: Vec<usize>,
    /// Each network's MLP uniform without its item count.
    mlp_offsets: Vec<MlpParams>,
    params: Vec<Uniform<ProposalParams>>,
    mlp: Vec<Uniform<MlpParams>>,
    steps: Vec<Step>,
}

impl ProposalSampling {
    fn bind(
        &self,
        ctx: &GpuContext,
        nets: &GpuProposalNets,
        levels: &[LevelBuffers],
        u: &MarchUniforms,
        b: &RayBuffers,
    ) -> Result<Vec<Step>> {
        let (cap, mut steps, k) = (b.max_rays, Vec::new(), &nets.kernels);
        let none = ctx.zeros("no previous proposal level", 1)?;
        for (li, lv) in levels.iter().enumerate() {
            let (prev_s, prev_w) = match li.checked_sub(1).map(|p| &levels[p]) {
                Some(p) => (&p.s, &p.w),
                None => (&none, &none),
            };
            let (prm, pp) = (u.buffer(), self.params[li].buffer());
            let e = [
                ("prm", prm),
                ("pp", pp),
                ("ray_geo", &b.ray_geo),
                ("prev_s", prev_s),
                ("prev_w", prev_w),
                ("lv_s", &lv.s),
                ("lv_t", &lv.t),
                ("lv_pos", &lv.pos),
                ("lv_w", &lv.w),
                ("fine", &b.fine),
            ];
            steps.push(Step { bound: k.samples.bound(ctx, &e, shaders::Launch::Items(cap as u64))?, per_ray: 1 });
            let net = &nets.nets[li];
            let fb = FieldForward { params: &net.params, positions: &lv.pos, out: &lv.sigma };
            steps.push(Step { bound: net.field.bind_forward(ctx, fb, &self.mlp[li], cap * lv.n)?, per_ray: lv.n });
            let e = [
                ("prm", prm),
                ("pp", pp),
                ("prev_s", prev_s),
                ("prev_w", prev_w),
                ("lv_s", &lv.s),
                ("lv_t", &lv.t),
                ("lv_sigma", &lv.sigma),
                ("lv_w", &lv.w),
                ("fine", &b.fine),
            ];
            steps.push(Step { bound: k.weights.bound(ctx, &e, shaders::Launch::Items(cap as u64))?, per_ray: 1 });
        }
        Ok(steps)
    }

    /// Sets the uniforms of a batch of `n_rays` rays with `n1` fine samples
    /// per ray (a training step's from `ProposalConfig::n1`; the march's
    /// `proposal_n`) and resizes the launches.
    pub fn set_batch(&mut self, ctx: &GpuContext, n_rays: usize, n1: u32) {
        let last = self.n.len() - 1;
        for (li, &n) in self.n.iter().enumerate() {
            let p = ProposalParams {
                n: n as u32,
                n_prev: if li == 0 { 0 } else { self.n[li - 1] as u32 },
                n1: if li == last { n1 } else { 0 },
                level: li as u32,
                mix: self.config.uniform_mix,
                scale: self.config.loss_weight / n_rays.max(1) as f32,
                _pad0: 0,
                _pad1: 0,
            };
            self.params[li].set(ctx, &p);
            self.mlp[li].set(ctx, &MlpParams { n: (n_rays * n) as u32, ..self.mlp_offsets[li] });
        }
        for s in &mut self.steps {
            shaders::resize_items(std::slice::from_mut(&mut s.bound), (n_rays * s.per_ray) as u64);
        }
    }

    /// The sampling kernels, in order.
    pub fn steps(&self) -> impl Iterator<Item = &Bound> {
        self.steps.iter().map(|s| &s.bound)
    }
}

/// One proposal network's training state: Adam's moments, the gradient
/// the backward accumulates (Adam clears it) and the Adam kernel.
pub struct ProposalState {
    /// Adam's first moment.
    pub m: wgpu::Buffer,
    /// Adam's second moment.
    pub v: wgpu::Buffer,
    /// The gradient.
    pub grad: wgpu::Buffer,
    adam: GpuAdam,
}

impl ProposalState {
    /// Zero moments (or `adam`'s when it fits the network) and gradient for `net` (the CPU's `net`).
    fn new(ctx: &GpuContext, net: &ProposalNet, adam: Option<&Adam>) -> Result<Self> {
        let n = net.params.len();
        let (m, v) = match adam {
            Some(a) if a.m.len() == n && a.v.len() == n => {
                (ctx.upload("proposal adam m", &a.m)?, ctx.upload("proposal adam v", &a.v)?)
            }
            _ => (ctx.zeros("proposal adam m", n)?, ctx.zeros("proposal adam v", n)?),
        };
        Ok(Self { m, v, grad: ctx.zeros("proposal gradient", n)?, adam: GpuAdam::new(ctx, n, &net.groups())? })
    }
}

/// The proposal sampler of a training batch: each level's buffers, the
/// sampling ([`ProposalSampling`]), the interlevel losses and the networks'
/// backward after compositing, and the networks' Adam, bound once to the
/// model's networks ([`GpuProposalNets`]) and the batch's buffers.
pub struct GpuProposal {
    /// Each level's buffers.
    pub levels: Vec<LevelBuffers>,
    /// The networks' training states, one per level.
    pub states: Vec<ProposalState>,
    sampling: ProposalSampling,
    losses: Vec<Step>,
    adam: Vec<Bound>,
}

impl GpuProposal {
    /// Binds the training of `nets` (the CPU's networks `cpu`, with their
    /// Adam states `adams` when given) to `b` (the batch's ray buffers,
    /// their fine edges sized for N1max) and `field_out` (the main field's
    /// outputs). `u`: the batch's march uniforms.
    pub fn new(
        ctx: &GpuContext,
        nets: &GpuProposalNets,
        cpu: &[ProposalNet],
        adams: &[Adam],
        u: &MarchUniforms,
        b: &RayBuffers,
        field_out: &wgpu::Buffer,
    ) -> Result<Self> {
        let states =
            cpu.iter().enumerate().map(|(i, n)| ProposalState::new(ctx, n, adams.get(i))).collect::<Result<_>>()?;
        let levels = nets.level_buffers(ctx, b.max_rays)?;
        let sampling = nets.bind_sampling(ctx, &levels, u, b)?;
        let mut p = Self { levels, states, sampling, losses: Vec::new(), adam: Vec::new() };
        p.losses = p.bind_losses(ctx, nets, u, b, field_out)?;
        p.adam = nets
            .nets
            .iter()
            .zip(&p.states)
            .map(|(n, s)| s.adam.bind(ctx, AdamBuffers { params: &n.params, m: &s.m, v: &s.v, grad: &s.grad }))
            .collect::<Result<_>>()?;
        Ok(p)
    }

    /// Per level: the interlevel loss and its gradient, then the network's
    /// backward into its gradient.
    fn bind_losses(
        &self,
        ctx: &GpuContext,
        nets: &GpuProposalNets,
        u: &MarchUniforms,
        b: &RayBuffers,
        field_out: &wgpu::Buffer,
    ) -> Result<Vec<Step>> {
        let (cap, mut steps) = (b.max_rays, Vec::new());
        for (li, lv) in self.levels.iter().enumerate() {
            let e = [
                ("prm", u.buffer()),
                ("pp", self.sampling.params[li].buffer()),
                ("offsets_c", &b.offsets_c),
                ("dtt_c", &b.dtt_c),
                ("field_out", field_out),
                ("lv_t", &lv.t),
                ("lv_w", &lv.w),
                ("lv_dsig", &lv.d_sigma),
                ("lv_loss", &lv.loss),
            ];
            let bound = nets.kernels.loss.bound(ctx, &e, shaders::Launch::Items(cap as u64))?;
            steps.push(Step { bound, per_ray: 1 });
            let net = &nets.nets[li];
            let grad = &self.states[li].grad;
            let bb = FieldBackward { params: &net.params, positions: &lv.pos, d_out: &lv.d_sigma, grad };
            let bound = net.field.bind_backward_items(ctx, bb, &self.sampling.mlp[li], cap * lv.n)?;
            steps.push(Step { bound, per_ray: lv.n });
        }
        Ok(steps)
    }

    /// The largest N1 of the schedule (the fine edges' room: N1 + 1 per ray).
    pub fn max_n1(config: &ProposalConfig) -> usize {
        config.n1_min.max(config.n1_max) as usize
    }

    /// Sets the uniforms of a batch of `n_rays` rays with `n1` fine samples
    /// per ray (the step's, from `ProposalConfig::n1`; the march's
    /// `proposal_n`) and resizes the launches.
    pub fn set_batch(&mut self, ctx: &GpuContext, n_rays: usize, n1: u32) {
        self.sampling.set_batch(ctx, n_rays, n1);
        for s in &mut self.losses {
            shaders::resize_items(std::slice::from_mut(&mut s.bound), (n_rays * s.per_ray) as u64);
        }
    }

    /// The sampling kernels, to record after ray generation and before the march's count.
    pub fn sampling(&self) -> impl Iterator<Item = &Bound> {
        self.sampling.steps()
    }

    /// The loss and backward kernels, to record after compositing.
    pub fn losses(&self) -> impl Iterator<Item = &Bound> {
        self.losses.iter().map(|s| &s.bound)
    }

    /// Sets the networks' Adam for the update after `steps` of their own
    /// (`sampler::proposal_optimizer` of the model's, as the CPU trainer's).
    pub fn set_adam(&self, ctx: &GpuContext, cfg: &AdamConfig, steps: u32) {
        let cfg = ngp_core::nerf::sampler::proposal_optimizer(cfg);
        for s in &self.states {
            s.adam.set_step(ctx, &cfg, steps);
        }
    }

    /// The networks' Adam updates, to record after [`GpuProposal::set_adam`].
    pub fn adam(&self) -> &[Bound] {
        &self.adam
    }

    /// Device bytes held by the networks' training state and the levels' buffers.
    pub fn bytes(&self) -> u64 {
        let st: u64 = self.states.iter().map(|s| s.m.size() + s.v.size() + s.grad.size()).sum();
        st + self.levels.iter().map(LevelBuffers::bytes).sum::<u64>()
    }
}

/// The three entry points of proposal.wgsl.
struct Kernels {
    samples: Kernel,
    weights: Kernel,
    loss: Kernel,
}

impl Kernels {
    fn new(ctx: &GpuContext) -> Result<Self> {
        let src = source();
        let k = |entry: &str| Kernel::with_entry(ctx, &format!("proposal {entry}"), &src, entry, 64);
        Ok(Self { samples: k("prop_samples")?, weights: k("prop_weights")?, loss: k("prop_loss")? })
    }
}
