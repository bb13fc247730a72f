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
}

/// One proposal network on the device: its fused field kernels,
/// parameters (laid out as the CPU's `ProposalNet::params`), Adam state and
/// gradient.
pub struct GpuProposalNet {
    /// The density field's kernels.
    pub field: GpuField,
    /// The parameters.
    pub params: wgpu::Buffer,
    /// Adam's first moment.
    pub m: wgpu::Buffer,
    /// Adam's second moment.
    pub v: wgpu::Buffer,
    /// The gradient the backward accumulates (Adam clears it).
    pub grad: wgpu::Buffer,
    /// Parameters of the network.
    pub n_params: usize,
    adam: GpuAdam,
}

impl GpuProposalNet {
    /// Uploads `net` (its Adam state when `adam` fits it).
    fn new(ctx: &GpuContext, net: &ProposalNet, adam: Option<&Adam>) -> Result<Self> {
        let f = &net.field;
        let shape = FieldShape::new(&f.grid, &f.mlp, f.mlp_offset)?;
        let n = net.params.len();
        let (m, v) = match adam {
            Some(a) if a.m.len() == n && a.v.len() == n => {
                (ctx.upload("proposal adam m", &a.m)?, ctx.upload("proposal adam v", &a.v)?)
            }
            _ => (ctx.zeros("proposal adam m", n)?, ctx.zeros("proposal adam v", n)?),
        };
        Ok(Self {
            field: GpuField::new(ctx, shape, Storage::F32, Scatter::Auto)?,
            params: ctx.upload("proposal parameters", &net.params)?,
            m,
            v,
            grad: ctx.zeros("proposal gradient", n)?,
            n_params: n,
            adam: GpuAdam::new(ctx, n, &net.groups())?,
        })
    }
}

/// A bound kernel of the proposal step and its launch's items per ray
/// (1: per ray; the level's samples: per sample).
struct Step {
    bound: Bound,
    per_ray: usize,
}

/// The proposal sampler of a training batch: the networks, each level's
/// buffers, and the step's kernels bound once (sampling before the march's
/// count, the loss and the networks' backward after compositing, Adam).
pub struct GpuProposal {
    /// The sampler's settings.
    pub config: ProposalConfig,
    /// The networks, one per level.
    pub nets: Vec<GpuProposalNet>,
    /// Each level's buffers.
    pub levels: Vec<LevelBuffers>,
    params: Vec<Uniform<ProposalParams>>,
    mlp: Vec<Uniform<MlpParams>>,
    sampling: Vec<Step>,
    losses: Vec<Step>,
    adam: Vec<Bound>,
}

impl GpuProposal {
    /// Uploads the proposal networks `nets` (with their Adam states when
    /// given) of the sampler `config` and binds the step's kernels to `b`
    /// (the batch's ray buffers, their fine edges sized for N1max) and
    /// `field_out` (the main field's outputs). `u`: the batch's march
    /// uniforms.
    pub fn new(
        ctx: &GpuContext,
        config: ProposalConfig,
        nets: &[ProposalNet],
        adams: &[Adam],
        u: &MarchUniforms,
        b: &RayBuffers,
        field_out: &wgpu::Buffer,
    ) -> Result<Self> {
        let counts = level_samples(&config);
        if counts.len() != nets.len() {
            return Err(GpuError::Unsupported(format!(
                "{} proposal networks for {} proposal levels",
                nets.len(),
                counts.len()
            )));
        }
        let nets =
            nets.iter().enumerate().map(|(i, n)| GpuProposalNet::new(ctx, n, adams.get(i))).collect::<Result<_>>()?;
        let levels = counts.iter().map(|&n| LevelBuffers::new(ctx, b.max_rays, n)).collect::<Result<Vec<_>>>()?;
        let params = (0..counts.len()).map(|_| Uniform::new(ctx, "proposal params", &Default::default())).collect();
        let mlp = (0..counts.len()).map(|_| Uniform::new(ctx, "proposal mlp params", &Default::default())).collect();
        let mut p =
            Self { config, nets, levels, params, mlp, sampling: Vec::new(), losses: Vec::new(), adam: Vec::new() };
        let k = Kernels::new(ctx)?;
        p.sampling = p.bind_sampling(ctx, &k, u, b)?;
        p.losses = p.bind_losses(ctx, &k, u, b, field_out)?;
        p.adam = p.nets.iter().map(|n| n.adam.bind(ctx, n.adam_buffers())).collect::<Result<_>>()?;
        Ok(p)
    }

    /// Per level: its samples, the network's forward, its weights (and the
    /// fine edges at the last level).
    fn bind_sampling(&self, ctx: &GpuContext, k: &Kernels, u: &MarchUniforms, b: &RayBuffers) -> Result<Vec<Step>> {
        let (cap, mut steps) = (b.max_rays, Vec::new());
        let none = ctx.zeros("no previous proposal level", 1)?;
        for (li, lv) in self.levels.iter().enumerate() {
            let (prev_s, prev_w) = match li.checked_sub(1).map(|p| &self.levels[p]) {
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
            let net = &self.nets[li];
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

    /// Per level: the interlevel loss and its gradient, then the network's
    /// backward into its gradient.
    fn bind_losses(
        &self,
        ctx: &GpuContext,
        k: &Kernels,
        u: &MarchUniforms,
        b: &RayBuffers,
        field_out: &wgpu::Buffer,
    ) -> Result<Vec<Step>> {
        let (cap, mut steps) = (b.max_rays, Vec::new());
        for (li, lv) in self.levels.iter().enumerate() {
            let e = [
                ("prm", u.buffer()),
                ("pp", self.params[li].buffer()),
                ("offsets_c", &b.offsets_c),
                ("dtt_c", &b.dtt_c),
                ("field_out", field_out),
                ("lv_t", &lv.t),
                ("lv_w", &lv.w),
                ("lv_dsig", &lv.d_sigma),
                ("lv_loss", &lv.loss),
            ];
            steps.push(Step { bound: k.loss.bound(ctx, &e, shaders::Launch::Items(cap as u64))?, per_ray: 1 });
            let net = &self.nets[li];
            let bb = FieldBackward { params: &net.params, positions: &lv.pos, d_out: &lv.d_sigma, grad: &net.grad };
            let bound = net.field.bind_backward_items(ctx, bb, &self.mlp[li], cap * lv.n)?;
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
        let last = self.levels.len() - 1;
        for (li, lv) in self.levels.iter().enumerate() {
            let p = ProposalParams {
                n: lv.n as u32,
                n_prev: if li == 0 { 0 } else { self.levels[li - 1].n as u32 },
                n1: if li == last { n1 } else { 0 },
                level: li as u32,
                mix: self.config.uniform_mix,
                scale: self.config.loss_weight / n_rays.max(1) as f32,
                _pad0: 0,
                _pad1: 0,
            };
            self.params[li].set(ctx, &p);
            self.mlp[li].set(ctx, &self.nets[li].field.params(n_rays * lv.n));
        }
        for s in self.sampling.iter_mut().chain(&mut self.losses) {
            shaders::resize_items(std::slice::from_mut(&mut s.bound), (n_rays * s.per_ray) as u64);
        }
    }

    /// The sampling kernels, to record after ray generation and before the march's count.
    pub fn sampling(&self) -> impl Iterator<Item = &Bound> {
        self.sampling.iter().map(|s| &s.bound)
    }

    /// The loss and backward kernels, to record after compositing.
    pub fn losses(&self) -> impl Iterator<Item = &Bound> {
        self.losses.iter().map(|s| &s.bound)
    }

    /// Sets the networks' Adam for the update after `steps` of their own
    /// (the configuration without EMA, as the CPU trainer's).
    pub fn set_adam(&self, ctx: &GpuContext, cfg: &AdamConfig, steps: u32) {
        let cfg = AdamConfig { ema_decay: 0.0, ..cfg.clone() };
        for n in &self.nets {
            n.adam.set_step(ctx, &cfg, steps);
        }
    }

    /// The networks' Adam updates, to record after [`GpuProposal::set_adam`].
    pub fn adam(&self) -> &[Bound] {
        &self.adam
    }

    /// Reads the networks' parameters back into `nets` (of the same shapes).
    pub fn read_into(&self, ctx: &GpuContext, nets: &mut [ProposalNet]) -> Result<()> {
        for (g, n) in self.nets.iter().zip(nets) {
            n.params = ctx.read("proposal parameters", &g.params, g.n_params)?;
        }
        Ok(())
    }

    /// Device bytes held by the networks' state and the levels' buffers.
    pub fn bytes(&self) -> u64 {
        let nets: u64 = self.nets.iter().map(|n| 4 * n.n_params as u64 * 4).sum();
        let lv = |l: &LevelBuffers| [&l.s, &l.t, &l.pos, &l.sigma, &l.w, &l.d_sigma, &l.loss].map(|b| b.size());
        nets + self.levels.iter().flat_map(lv).sum::<u64>()
    }
}

impl GpuProposalNet {
    fn adam_buffers(&self) -> AdamBuffers<'_> {
        AdamBuffers { params: &self.params, m: &self.m, v: &self.v, grad: &self.grad }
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
