//! The image primitive: fits a 2D hash grid + MLP to an image by sampling
//! random continuous pixel positions with a bilinear lookup of the target
//! (linear colour), and renders the learned image at any resolution.

use std::path::Path;

use crate::adam::{Adam, ParamGroup};
use crate::config::ImageConfig;
use crate::error::{NgpError, Result};
use crate::field::{ImageField, ImageScratch};
use crate::field_block::{chunks, step_by_level};
use crate::image_io::{LinearImage, linear_to_srgb, mse_to_psnr, psnr};
use crate::parallel::{CHUNK, SyncSlice, Workers};
use crate::progress::{Budget, Progress};
use crate::rng::Pcg32;
use crate::snapshot::{Snapshot, SnapshotHeader};
use crate::train::{ImmediateStats, StepReport};

/// A trained (or training) image model: what a snapshot holds.
#[derive(Clone, Debug)]
pub struct ImageModel {
    /// The configuration it was built from.
    pub config: ImageConfig,
    /// The 2D grid + MLP, with 3 outputs (linear RGB).
    pub field: ImageField,
    /// The field's parameters (`field.n_params`, laid out as docs/FORMATS.md says).
    pub params: Vec<f32>,
    /// Width of the image it was trained on (the default render size).
    pub width: u32,
    /// Height of the image it was trained on.
    pub height: u32,
    /// Training steps taken.
    pub step: u32,
}

/// One worker's scratch and batch.
#[derive(Default)]
pub(crate) struct ImageWork {
    s: ImageScratch,
    pos: Vec<f32>,
    mse: f64,
}

/// Fits an [`ImageModel`] to a target image on the CPU (see the crate's
/// example).
pub struct ImageTrainer {
    /// The model being trained.
    pub model: ImageModel,
    /// The image it is fitted to (linear RGB).
    pub target: LinearImage,
    /// Adam's state (pass it to [`ImageModel::to_snapshot`] to keep it).
    pub adam: Adam,
    groups: Vec<ParamGroup>,
    workers: Workers<ImageWork>,
    seed: u64,
    /// Samples (pixel positions) trained so far.
    samples_trained: u64,
}

impl ImageModel {
    /// Evaluates the field at the centres of a `width x height` pixel grid.
    pub fn render(&self, width: u32, height: u32) -> LinearImage {
        let n = width as usize * height as usize;
        let mut data = vec![0f32; n * 3];
        let out = SyncSlice::new(&mut data);
        let mut workers: Workers<ImageWork> = Workers::new(0);
        let (w, h) = (width as f32, height as f32);
        for w in &mut workers.workers {
            w.scratch.s.grid = crate::grid::GridScratch::no_grad();
        }
        workers.run(n, CHUNK, |wk, start, len| {
            let wk = &mut wk.scratch;
            wk.pos.clear();
            for i in start..start + len {
                let (x, y) = (i % width as usize, i / width as usize);
                wk.pos.push((x as f32 + 0.5) / w);
                wk.pos.push((y as f32 + 0.5) / h);
            }
            self.field.forward(&self.params, &wk.pos, len, &mut wk.s);
            // SAFETY: workers write disjoint pixel ranges.
            unsafe { out.range(start * 3, len * 3) }.copy_from_slice(wk.s.mlp.output());
        });
        LinearImage { width, height, data }
    }

    /// A snapshot of kind `"image"`: configuration, step, parameters and image
    /// size, with Adam's moments when `adam` is given.
    pub fn to_snapshot(&self, adam: Option<&Adam>) -> Snapshot {
        Snapshot {
            header: SnapshotHeader {
                kind: "image".into(),
                config: serde_json::to_value(&self.config).expect("config serialises"),
                step: self.step,
                n_params: self.params.len(),
                groups: self.field.groups(),
                has_optimizer: adam.is_some(),
                meta: serde_json::json!({"width": self.width, "height": self.height}),
                aux: Vec::new(),
            },
            params: self.params.clone(),
            adam: adam.map(|a| (a.m.clone(), a.v.clone())),
            aux: Vec::new(),
        }
    }

    /// The model of an `"image"` snapshot (Adam's moments, if any, are not
    /// read); `path` names the snapshot in errors. Fails on another kind, an
    /// invalid configuration, a parameter count that does not match it, or a
    /// missing image size.
    pub fn from_snapshot(s: &Snapshot, path: &Path) -> Result<Self> {
        let bad = |reason: String| NgpError::Snapshot { path: path.into(), reason };
        if s.header.kind != "image" {
            return Err(bad(format!("holds a {:?} model, not an image", s.header.kind)));
        }
        let config: ImageConfig =
            serde_json::from_value(s.header.config.clone()).map_err(|e| bad(format!("bad image config: {e}")))?;
        config.validate().map_err(|e| bad(e.to_string()))?;
        let field = ImageField::new(&config.encoding, &config.network, 3);
        if field.n_params != s.params.len() {
            return Err(bad(format!(
                "{} parameters stored, the configuration needs {}",
                s.params.len(),
                field.n_params
            )));
        }
        let dim = |k: &str| s.header.meta.get(k).and_then(|v| v.as_u64()).filter(|&v| v > 0 && v <= 1 << 16);
        let (Some(width), Some(height)) = (dim("width"), dim("height")) else {
            return Err(bad("missing or invalid image size in the header".into()));
        };
        let mut params = crate::mem::zeroed_f32(s.params.len());
        params.copy_from_slice(&s.params);
        Ok(Self { config, field, params, width: width as u32, height: height as u32, step: s.header.step })
    }
}

impl ImageTrainer {
    /// A trainer of a fresh model (parameters from `seed`) for `config` on
    /// `target`. Fails if the configuration is invalid or training would not
    /// fit in memory. The same seed and thread count train the same model.
    pub fn new(config: ImageConfig, target: LinearImage, seed: u64) -> Result<Self> {
        config.validate()?;
        let field = ImageField::new(&config.encoding, &config.network, 3);
        crate::mem::check_training(field.n_params)?;
        let params = field.init_params(seed);
        let groups = field.groups();
        let adam = Adam::new(field.n_params);
        let workers = Workers::new(field.n_params);
        let model = ImageModel { width: target.width, height: target.height, config, field, params, step: 0 };
        Ok(Self { model, target, adam, groups, workers, seed, samples_trained: 0 })
    }

    /// One training step over `batch_size` random pixel positions; returns
    /// (loss, mse) averaged over the batch's values.
    pub fn step(&mut self) -> (f64, f64) {
        let batch = self.model.config.batch_size as usize;
        let loss_fn = self.model.config.loss;
        let step_seed = self.seed ^ ((self.model.step as u64) << 20);
        let inv = 1.0 / (batch * 3) as f32;
        let (field, params, target) = (&self.model.field, &self.model.params, &self.target);
        // Level-major blocks, the MLP's backward per worker, then the
        // grid's by level inside Adam's step (crate::field_block): the same
        // samples and gradients as chunk by chunk.
        self.workers.run(batch, batch, |w, start, n| {
            let wk = &mut w.scratch;
            wk.pos.clear();
            for (a, m) in chunks(n) {
                // One random stream per chunk: the same samples whatever the thread count.
                let mut rng = Pcg32::new(step_seed, (start + a) as u64);
                wk.pos.extend((0..m * 2).map(|_| rng.next_f32()));
            }
            let (mut loss, mut mse) = (0f64, 0f64);
            let pos = &wk.pos;
            field.train_mlps(params, pos, n, &mut w.grad, &mut wk.s, |a, out, d_out| {
                for i in 0..out.len() / 3 {
                    let t = target.bilinear(pos[(a + i) * 2], pos[(a + i) * 2 + 1]);
                    for c in 0..3 {
                        let x = out[i * 3 + c];
                        let (l, g) = loss_fn.eval(x, t[c]);
                        loss += l as f64;
                        mse += ((x - t[c]) * (x - t[c])) as f64;
                        d_out[i * 3 + c] = g * inv;
                    }
                }
            });
            w.loss += loss;
            wk.mse += mse;
        });
        let loss = self.workers.take_loss() / (batch * 3) as f64;
        let mse = self.workers.workers.iter_mut().map(|w| std::mem::take(&mut w.scratch.mse)).sum::<f64>()
            / (batch * 3) as f64;
        let (mut grads, scratch) = self.workers.grads_and_scratch();
        let parts: Vec<(&[f32], &[f32])> = scratch.iter().map(|w| (&w.pos[..], &w.s.d_enc[..])).collect();
        let ImageModel { field, params, config, .. } = &mut self.model;
        step_by_level(&mut self.adam, &config.optimizer, &self.groups, params, &mut grads, &field.grid, &parts);
        self.model.step += 1;
        self.samples_trained += batch as u64;
        (loss, mse)
    }

    /// The model to evaluate, render and snapshot: with the EMA of the
    /// weights when the optimiser keeps one ([`crate::config::AdamConfig::ema_decay`]),
    /// else the model as trained.
    pub fn eval_model(&self) -> std::borrow::Cow<'_, ImageModel> {
        self.adam.with_ema(&self.model, self.model.params.len(), |m, e| m.params.copy_from_slice(e))
    }

    /// PSNR of the model to evaluate ([`ImageTrainer::eval_model`]) rendered
    /// at the target's resolution against the target (linear colour,
    /// clamped to [0, 1], peak 1).
    pub fn full_psnr(&self) -> f64 {
        self.full_psnr_both().0
    }

    /// (linear PSNR, sRGB PSNR) of the full image: the second compares the
    /// 8-bit-display encodings (values clamped to [0, 1], then sRGB-encoded).
    pub fn full_psnr_both(&self) -> (f64, f64) {
        let img = self.eval_model().render(self.target.width, self.target.height);
        let srgb = |v: &[f32]| v.iter().map(|&c| linear_to_srgb(c)).collect::<Vec<f32>>();
        (psnr(&img.data, &self.target.data), psnr(&srgb(&img.data), &srgb(&self.target.data)))
    }

    /// Trains until the budget runs out, reporting progress every
    /// `report_every` steps (and at the end), through the shared loop
    /// ([`crate::train::train`]). Time spent in `on_progress` is not
    /// counted against the budget.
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

impl ImmediateStats for ImageTrainer {
    type Extra = ();

    fn samples_so_far(&self) -> u64 {
        self.samples_trained
    }

    fn run_step(&mut self) -> StepReport<()> {
        let (loss, mse) = self.step();
        StepReport { loss, psnr: mse_to_psnr(mse), samples: self.samples_trained, iou: None, extra: () }
    }

    fn steps_so_far(&self) -> u32 {
        self.model.step
    }

    fn current_learning_rate(&self) -> f64 {
        self.adam.learning_rates(&self.model.config.optimizer).1 as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HashGridConfig;

    fn pattern(w: u32, h: u32) -> LinearImage {
        let mut data = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
                data.extend_from_slice(&[u, v, ((u * 12.0).sin() * (v * 9.0).cos()) * 0.5 + 0.5]);
            }
        }
        LinearImage { width: w, height: h, data }
    }

    #[test]
    fn fitting_an_image_raises_psnr_and_snapshots_round_trip() {
        let cfg = ImageConfig {
            encoding: HashGridConfig { n_levels: 8, log2_hashmap_size: 14, ..ImageConfig::default().encoding },
            batch_size: 4096,
            ..Default::default()
        };
        let mut t = ImageTrainer::new(cfg, pattern(64, 48), 5).unwrap();
        let before = t.full_psnr();
        let mut last = None;
        t.train(Budget::steps(150), 50, &mut |p, _| last = Some(p.clone())).unwrap();
        let after = t.full_psnr();
        assert!(after > before + 10.0 && after > 30.0, "PSNR {before} -> {after}");
        let last = last.unwrap();
        assert!(last.finished && last.step == 150);

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("img.ngp");
        t.model.to_snapshot(Some(&t.adam)).save(&path).unwrap();
        let back = ImageModel::from_snapshot(&Snapshot::load(&path).unwrap(), &path).unwrap();
        assert_eq!(back.params, t.model.params);
        assert_eq!((back.width, back.height, back.step), (64, 48, 150));
        // Rendering at another resolution works.
        let big = back.render(128, 96);
        assert_eq!(big.data.len(), 128 * 96 * 3);
    }

    /// With `ema_decay`, training goes on with the raw weights while
    /// evaluation, rendering and snapshots use their EMA.
    #[test]
    fn evaluation_uses_the_ema_of_the_weights() {
        let mut cfg = ImageConfig {
            encoding: HashGridConfig { n_levels: 4, log2_hashmap_size: 12, ..ImageConfig::default().encoding },
            batch_size: 1024,
            ..Default::default()
        };
        cfg.optimizer.ema_decay = 0.9;
        let mut t = ImageTrainer::new(cfg, pattern(16, 16), 3).unwrap();
        assert!(matches!(t.eval_model(), std::borrow::Cow::Borrowed(_)), "no EMA before the first step");
        for _ in 0..5 {
            t.step();
        }
        let ema = t.adam.ema_weights().unwrap().to_vec();
        assert_ne!(ema, t.model.params, "the EMA lags the raw weights");
        let e = t.eval_model();
        assert_eq!(e.params, ema);
        assert_eq!(t.full_psnr_both().0, crate::image_io::psnr(&e.render(16, 16).data, &t.target.data));
        assert_ne!(e.render(16, 16).data, t.model.render(16, 16).data);
        assert_eq!(e.to_snapshot(Some(&t.adam)).params, ema);
    }

    #[test]
    fn training_is_deterministic_for_a_seed() {
        let cfg = ImageConfig {
            encoding: HashGridConfig { n_levels: 4, log2_hashmap_size: 12, ..ImageConfig::default().encoding },
            batch_size: 1024,
            ..Default::default()
        };
        let run = |seed| {
            let mut t = ImageTrainer::new(cfg.clone(), pattern(16, 16), seed).unwrap();
            for _ in 0..5 {
                t.step();
            }
            t.model.params
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }
}
