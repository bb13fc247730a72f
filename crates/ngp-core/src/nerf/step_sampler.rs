//! The sampler of a NeRF training step as one component: which samples
//! each ray of the batch trains on. Its rules are stated once for both
//! backends ([`StepRules`]: the wave table, the density pass, empty-block
//! jumps, the early stop's transmittance, the uniform count, the proposal
//! sampler's N1 at the step); the CPU runs them here ([`StepSampler`]), the
//! GPU in the sampler kernels `ngp_wgsl::nerf_step` binds from the same
//! rules. Parity tests check the device's samples against
//! [`StepSampler::sample`] itself ([`kept_samples`]).

use super::camera::Ray;
use super::model::NerfModel;
use super::occupancy::{MAX_SAMPLES_PER_RAY, MarchAccel, Marcher, TRAIN_WAVES};
use super::sampler::{Sampler, Stage1, sample_rays};
use crate::field::NerfScratch;
use crate::rng::Pcg32;

/// What decides a training step's samples, the same on both backends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRules {
    /// The occupancy sampler: rays march the grid in waves of these
    /// samples (the last repeated), each wave's density pass deciding
    /// where each ray turns opaque; empty blocks of the grid's pyramid
    /// jumped. `None`: every sample is placed up front and kept.
    pub waves: Option<&'static [usize]>,
    /// The transmittance below which a ray stops and its later samples
    /// are dropped (0: every sample kept).
    pub min_t: f32,
    /// The uniform sampler's samples per ray.
    pub uniform: Option<u32>,
    /// The proposal sampler's fine samples per ray at the step (N1's schedule).
    pub fine: Option<usize>,
}

impl StepRules {
    /// The rules of `sampler` at training step `step`.
    pub fn of(sampler: &Sampler, step: u32) -> Self {
        Self {
            waves: sampler.marches_grid().then_some(&TRAIN_WAVES[..]),
            min_t: sampler.training_min_t(),
            uniform: match sampler {
                Sampler::Uniform { n } => Some(*n),
                _ => None,
            },
            fine: match sampler {
                Sampler::Proposal(pc) => Some(pc.n1(step)),
                _ => None,
            },
        }
    }

    /// Whether a density pass runs over the marched samples before the field's.
    pub fn density_pass(&self) -> bool {
        self.waves.is_some()
    }
}

/// One task's samples: every marched sample `(t, dt)` with its field
/// position, and the kept ones ray after ray.
#[derive(Default)]
pub(crate) struct Samples {
    /// Every sample marched (wave order with the occupancy sampler).
    pub marched: Vec<(f32, f32)>,
    /// Field-space positions of `marched`, 3 each.
    pub pos: Vec<f32>,
    /// The density pass's encodings of `marched`, when the network reuses them.
    pub enc_all: Vec<f32>,
    /// Indices into `marched` of the kept samples, ray after ray, each in march order.
    pub keep: Vec<usize>,
    /// Ray `r`'s kept samples are `keep[kept_off[r]..kept_off[r + 1]]` (`rays + 1` entries).
    pub kept_off: Vec<usize>,
    // Marching in waves: each ray's march, its transmittance, the alive
    // rays, each sample's ray, whether it is kept, each ray's next slot.
    marchers: Vec<Option<Marcher>>,
    trans: Vec<f32>,
    alive: Vec<usize>,
    owner: Vec<u32>,
    kept: Vec<bool>,
    next: Vec<usize>,
    jitters: Vec<f32>,
    offsets: Vec<usize>,
    /// The density pass's scratch.
    pub dens: NerfScratch,
    /// The proposal stages' state (kept for the proposal loss).
    pub stage1: Stage1,
}

/// The CPU's sampler of one training step: its rules and the occupancy
/// grid's block pyramid (built once a step).
pub struct StepSampler {
    /// The step's rules.
    pub rules: StepRules,
    accel: Option<MarchAccel>,
}

impl StepSampler {
    /// The sampler of `model` at training step `step`. (~0.06 ms a cascade
    /// to build the pyramid, against a step's ~100 ms: rebuilt every step
    /// rather than kept in step with the grid's updates.)
    pub fn new(model: &NerfModel, step: u32) -> Self {
        let rules = StepRules::of(&model.config.sampler, step);
        Self { accel: rules.waves.map(|_| MarchAccel::new(&model.grid)), rules }
    }

    /// Samples `rays` (each ray's start jitter drawn from `rng`, in ray
    /// order): fills `s`; returns the samples marched.
    pub(crate) fn sample(&self, model: &NerfModel, rays: &[Ray], rng: &mut Pcg32, s: &mut Samples) -> usize {
        // The proposal stages read N1 of the model's step (`sample_rays`), the rule stated here.
        debug_assert_eq!(self.rules, StepRules::of(&model.config.sampler, model.step), "the model's step");
        s.marched.clear();
        s.enc_all.clear();
        s.keep.clear();
        s.kept_off.clear();
        let m = match self.rules.waves {
            Some(waves) => {
                let mut jitters = std::mem::take(&mut s.jitters);
                jitters.clear();
                jitters.extend(rays.iter().map(|_| rng.next_f32()));
                let m = self.march_in_waves(model, waves, rays, &jitters, s);
                s.jitters = jitters;
                m
            }
            None => place_all(model, rays, rng, s),
        };
        s.kept_off.push(s.keep.len());
        m
    }

    /// The occupancy sampler's march of `rays` from start offsets `jitters`
    /// in waves, as the interactive render marches: each alive ray a few
    /// more samples ([`Marcher::more`], empty blocks jumped), their density,
    /// and each ray stops once its transmittance falls below `min_t`. The
    /// same samples and kept samples (bit for bit) as marching each ray whole
    /// and running the density over all of it, but no density for the
    /// samples past the stop. Returns the samples marched.
    fn march_in_waves(
        &self,
        model: &NerfModel,
        waves: &[usize],
        rays: &[Ray],
        jitters: &[f32],
        s: &mut Samples,
    ) -> usize {
        let len = rays.len();
        let min_t = self.rules.min_t;
        s.marched.clear();
        s.enc_all.clear();
        s.pos.clear();
        s.owner.clear();
        s.kept.clear();
        s.marchers.clear();
        for (r, &jitter) in rays.iter().zip(jitters) {
            s.marchers.push(Marcher::new(&model.march, r.origin, r.dir, jitter, MAX_SAMPLES_PER_RAY));
        }
        s.trans.clear();
        s.trans.resize(len, 1.0);
        // The density pass keeps no corners (the grid's backward recomputes
        // them) and its encodings are kept for the kept samples' forward.
        s.dens.grid.no_grad = true;
        s.alive.clear();
        s.alive.extend((0..len).filter(|&i| s.marchers[i].is_some()));
        let mut round = 0;
        while !s.alive.is_empty() {
            let wave = waves[round.min(waves.len() - 1)];
            round += 1;
            let start = s.marched.len();
            for &ri in &s.alive {
                let s0 = s.marched.len();
                let m = s.marchers[ri].as_mut().expect("an alive ray's march goes on");
                if !m.more(&model.grid, self.accel.as_ref(), &model.march, wave, &mut s.marched) {
                    s.marchers[ri] = None;
                }
                for &(t, _) in &s.marched[s0..] {
                    s.pos.extend_from_slice(&model.to_field(rays[ri].at(t)));
                    s.owner.push(ri as u32);
                }
            }
            let n = s.marched.len() - start;
            if n > 0 {
                model.field.forward_density(&model.params, &s.pos[start * 3..], n, &mut s.dens);
                if let Some(enc) = model.field.density_encoding(&s.dens) {
                    s.enc_all.extend_from_slice(&enc[..n * model.field.grid().n_output_dims()]);
                }
            }
            for j in 0..n {
                let ri = s.owner[start + j] as usize;
                // Kept while the ray has not turned opaque.
                let keep = s.trans[ri] >= min_t;
                if keep {
                    s.trans[ri] *= (-s.dens.sigma[j] * s.marched[start + j].1).exp();
                }
                s.kept.push(keep);
            }
            let (trans, marchers) = (&s.trans, &s.marchers);
            s.alive.retain(|&ri| trans[ri] >= min_t && marchers[ri].is_some());
        }
        gather_by_ray(s, len);
        s.marched.len()
    }
}

/// The kept samples of a wave march ray after ray (a stable counting sort
/// by ray): fills `keep` and `kept_off` (without its last entry).
fn gather_by_ray(s: &mut Samples, len: usize) {
    s.kept_off.resize(len + 1, 0);
    s.kept_off.fill(0);
    for (j, &k) in s.kept.iter().enumerate() {
        if k {
            s.kept_off[s.owner[j] as usize + 1] += 1;
        }
    }
    for ri in 0..len {
        s.kept_off[ri + 1] += s.kept_off[ri];
    }
    s.keep.resize(s.kept_off[len], 0);
    // Each ray's next slot in `keep`.
    s.next.clear();
    s.next.extend_from_slice(&s.kept_off[..len]);
    for (j, &k) in s.kept.iter().enumerate() {
        if k {
            let at = &mut s.next[s.owner[j] as usize];
            s.keep[*at] = j;
            *at += 1;
        }
    }
    s.kept_off.pop();
}

/// The uniform and proposal samplers: every sample placed up front
/// ([`sample_rays`]) and kept. Returns the samples marched.
fn place_all(model: &NerfModel, rays: &[Ray], rng: &mut Pcg32, s: &mut Samples) -> usize {
    sample_rays(model, rays, Some(rng), &mut s.marched, &mut s.offsets, &mut s.stage1);
    s.pos.clear();
    for (ri, r) in rays.iter().enumerate() {
        for &(t, _) in &s.marched[s.offsets[ri]..s.offsets[ri + 1]] {
            s.pos.extend_from_slice(&model.to_field(r.at(t)));
        }
    }
    let m = s.marched.len();
    s.keep.extend(0..m);
    s.kept_off.extend_from_slice(&s.offsets);
    s.kept_off.pop();
    m
}

/// The occupancy sampler's training march of `rays` from start offsets
/// `jitters`, as the trainer runs it ([`StepSampler`]'s waves, empty
/// blocks jumped, each ray stopped once opaque): each ray's kept samples
/// (t, dt) in march order, and the samples marched (the density pass's
/// evaluations). The GPU's wave march is tested against it.
pub fn kept_samples(model: &NerfModel, rays: &[Ray], jitters: &[f32]) -> (Vec<Vec<(f32, f32)>>, usize) {
    let sampler = StepSampler::new(model, model.step);
    let waves = sampler.rules.waves.expect("the occupancy sampler");
    let mut s = Samples::default();
    let marched = sampler.march_in_waves(model, waves, rays, jitters, &mut s);
    s.kept_off.push(s.keep.len());
    let kept =
        (0..rays.len()).map(|ri| s.keep[s.kept_off[ri]..s.kept_off[ri + 1]].iter().map(|&j| s.marched[j]).collect());
    (kept.collect(), marched)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::model::{NerfConfig, SceneFrame};
    use crate::nerf::occupancy::MIN_TRANSMITTANCE;
    use crate::nerf::scene::Scene;
    use crate::nerf::schedule::training_ray;

    /// Marching training rays in waves keeps exactly the samples (bit for
    /// bit) that marching each ray whole (cell by cell, and skipping empty
    /// blocks as training does), a density pass over all of it and
    /// `used_samples` keep, from the same random numbers, and marches fewer
    /// once the model has learnt where the surfaces are.
    #[test]
    fn waves_keep_the_samples_of_the_whole_march() {
        use crate::nerf::composite::used_samples;
        use crate::nerf::occupancy::march_blocks;
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scene");
        let scene = Scene::load(&dir, "train").unwrap();
        let frame = SceneFrame {
            aabb_scale: 1.0,
            scale: scene.scale,
            offset: scene.offset,
            has_alpha: true,
            ..Default::default()
        };
        let cfg = NerfConfig { target_samples: 1 << 13, ..NerfConfig::for_aabb_scale(1.0) };
        let mut t = super::super::trainer::NerfTrainer::new(NerfModel::new(cfg, frame, 5).unwrap(), scene, 5).unwrap();
        for _ in 0..200 {
            t.step();
        }
        let model = &t.model;
        let accel = MarchAccel::new(&model.grid);
        let mut rng = Pcg32::new(9, 9);
        let rays: Vec<_> = (0..300).map(|_| training_ray(&t.scene, &mut rng).3).collect();
        for blocks in [None, Some(&accel)] {
            let sampler =
                StepSampler { rules: StepRules::of(&model.config.sampler, model.step), accel: blocks.cloned() };
            // The whole march, the density of every sample, the used prefix.
            let (mut marched, mut offsets, mut st) = (Vec::new(), Vec::new(), Stage1::default());
            let mut ra = Pcg32::new(1, 2);
            if let Some(acc) = blocks {
                for r in &rays {
                    offsets.push(marched.len());
                    let (mp, j) = (&model.march, ra.next_f32());
                    march_blocks(&model.grid, acc, mp, r.origin, r.dir, j, MAX_SAMPLES_PER_RAY, &mut marched);
                }
            } else {
                sample_rays(model, &rays, Some(&mut ra), &mut marched, &mut offsets, &mut st);
            }
            offsets.push(marched.len());
            let mut want: Vec<Vec<(f32, f32)>> = Vec::new();
            let mut s = NerfScratch::default();
            for ri in 0..rays.len() {
                let (a, b) = (offsets[ri], offsets[ri + 1]);
                let pos: Vec<f32> = marched[a..b].iter().flat_map(|&(tt, _)| model.to_field(rays[ri].at(tt))).collect();
                model.field.forward_density(&model.params, &pos, b - a, &mut s);
                let dts: Vec<f32> = marched[a..b].iter().map(|m| m.1).collect();
                let u = used_samples(&s.sigma, &dts, MIN_TRANSMITTANCE);
                want.push(marched[a..a + u].to_vec());
            }
            let mut wk = Samples::default();
            let mut rb = Pcg32::new(1, 2);
            let n = sampler.sample(model, &rays, &mut rb, &mut wk);
            let bits = |v: &[(f32, f32)]| v.iter().map(|(a, b)| (a.to_bits(), b.to_bits())).collect::<Vec<_>>();
            for (ri, w) in want.iter().enumerate() {
                let got: Vec<(f32, f32)> =
                    wk.keep[wk.kept_off[ri]..wk.kept_off[ri + 1]].iter().map(|&j| wk.marched[j]).collect();
                assert_eq!(bits(&got), bits(w), "ray {ri}, blocks {}", blocks.is_some());
                for &j in &wk.keep[wk.kept_off[ri]..wk.kept_off[ri + 1]] {
                    let p = model.to_field(rays[ri].at(wk.marched[j].0));
                    assert_eq!(&wk.pos[j * 3..j * 3 + 3], &p[..], "ray {ri}: position of sample {j}");
                }
            }
            assert_eq!(ra.next_u32(), rb.next_u32(), "the same random numbers drawn");
            let used: usize = want.iter().map(|w| w.len()).sum();
            assert!(used > 0 && n < marched.len(), "waves marched {n} of {} ({used} used)", marched.len());
        }
    }
}
