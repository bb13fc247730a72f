//! The one training loop. Every trainer (image, SDF, NeRF; CPU and GPU)
//! implements [`TrainBackend`] for its step, and [`train`] runs it: the
//! budget in steps or seconds, the report cadence, the samples/s window,
//! the time accounting (evaluations and the callback excluded) and the
//! final report with `finished: true` are written here once.
//!
//! A backend's statistics may arrive late: a report step *requests* them
//! ([`TrainBackend::request_stats`]) and the loop polls the request without
//! blocking at each following step, emitting the [`Progress`] when they
//! arrive. It only waits for them when the next report is due before they
//! came, and at the end. The CPU backends answer at once, and their
//! reports are emitted at the step they report. A report's samples/s is
//! the samples trained between its step and the previous report's over the
//! training time between their emissions (for late statistics, when they
//! arrived). The device is
//! synchronised ([`TrainBackend::sync`]; a no-op on the CPU) at the end and,
//! with a time budget, every [`SYNC_EVERY`] steps, to measure training time.

use std::time::Instant;

use crate::progress::{Budget, Progress};

/// With a time budget, the loop synchronises the device every this many steps.
pub const SYNC_EVERY: u32 = 4;

/// A step's statistics, once they are available.
#[derive(Clone, Debug, PartialEq)]
pub struct StepReport<X> {
    /// Training loss of the step (mean over the batch).
    pub loss: f64,
    /// PSNR of the step's batch (NaN where the primitive has none).
    pub psnr: f64,
    /// Samples trained so far, up to and including this step: a running
    /// counter whose differences give the throughput.
    pub samples: u64,
    /// SDF: an estimate of the intersection over union of inside/outside.
    pub iou: Option<f64>,
    /// The primitive's own per-report data (NeRF: the step's rays and samples).
    pub extra: X,
}

/// A trainer's step, as the shared loop drives it.
pub trait TrainBackend {
    type Error;
    /// What a report carries besides [`Progress`].
    type Extra;
    /// What a submitted step leaves for [`Self::request_stats`] (the CPU's
    /// statistics, computed by the step; nothing on the GPU).
    type Step;
    /// A request for a step's statistics (possibly in flight).
    type Pending;

    /// Called once before the first step of a [`train`] call: resets
    /// per-call report state, and returns the running sample counter
    /// (may wait for the device).
    fn begin(&mut self) -> Result<u64, Self::Error>;
    /// Runs (CPU) or submits (GPU) one step.
    fn submit_step(&mut self) -> Result<Self::Step, Self::Error>;
    /// Steps taken so far (those submitted included).
    fn steps_taken(&self) -> u32;
    /// The current learning rate of the hash tables (after the steps taken).
    fn learning_rate(&self) -> f64;
    /// Waits for all submitted work (a no-op on the CPU).
    fn sync(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
    /// Asks for the statistics of the step just submitted.
    fn request_stats(&mut self, step: Self::Step) -> Result<Self::Pending, Self::Error>;
    /// The requested statistics if they have arrived, or, with `wait`,
    /// once they have. Not called again on a request that answered.
    fn poll_stats(
        &mut self,
        pending: &mut Self::Pending,
        wait: bool,
    ) -> Result<Option<StepReport<Self::Extra>>, Self::Error>;
    /// Evaluations a report needs beyond the step's statistics (GPU SDF:
    /// the IoU from the parameters), not counted as training time.
    fn evaluate(&mut self, _report: &mut StepReport<Self::Extra>, _finished: bool) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A backend whose step computes its own statistics (the CPU trainers):
/// implementing this gives [`TrainBackend`], its statistics answered at
/// once and reported at their own step.
pub trait ImmediateStats {
    /// What a report carries besides [`Progress`].
    type Extra;
    /// The running sample counter.
    fn samples_so_far(&self) -> u64;
    /// Runs one step and returns its statistics.
    fn run_step(&mut self) -> StepReport<Self::Extra>;
    /// Steps taken so far.
    fn steps_so_far(&self) -> u32;
    /// The current learning rate of the hash tables.
    fn current_learning_rate(&self) -> f64;
}

impl<T: ImmediateStats> TrainBackend for T {
    type Error = std::convert::Infallible;
    type Extra = T::Extra;
    type Step = StepReport<T::Extra>;
    type Pending = Option<StepReport<T::Extra>>;

    fn begin(&mut self) -> Result<u64, Self::Error> {
        Ok(self.samples_so_far())
    }

    fn submit_step(&mut self) -> Result<Self::Step, Self::Error> {
        Ok(self.run_step())
    }

    fn steps_taken(&self) -> u32 {
        self.steps_so_far()
    }

    fn learning_rate(&self) -> f64 {
        self.current_learning_rate()
    }

    fn request_stats(&mut self, step: Self::Step) -> Result<Self::Pending, Self::Error> {
        Ok(Some(step))
    }

    fn poll_stats(&mut self, pending: &mut Self::Pending, _wait: bool) -> Result<Option<Self::Step>, Self::Error> {
        Ok(pending.take())
    }
}

/// Callbacks get each report, the backend's extra data of it, and the trainer.
pub type ProgressFn<'a, B> = dyn FnMut(&Progress, &<B as TrainBackend>::Extra, &mut B) + 'a;

/// A report waiting for its statistics.
struct Request<P> {
    pending: P,
    step: u32,
    finished: bool,
    learning_rate: f64,
}

/// Trains until the budget runs out (the budget counts the steps of this
/// call), reporting every `report_every` steps (of the trainer's step
/// counter) and at the end; the last report has `finished: true`. Time
/// spent in `on_progress` and in [`TrainBackend::evaluate`] is not counted
/// as training time, neither against the budget nor in samples/s.
pub fn train<B: TrainBackend>(
    b: &mut B,
    budget: Budget,
    report_every: u32,
    on_progress: &mut ProgressFn<'_, B>,
) -> Result<(), B::Error> {
    let every = report_every.max(1);
    let first = b.steps_taken();
    // Training time so far (`t` times the current stretch), and the sample
    // counter and training time at the last report.
    let mut trained = 0.0f64;
    let mut last = (b.begin()?, 0.0f64);
    let mut t = Instant::now();
    let mut pending: Option<Request<B::Pending>> = None;
    let mut emit =
        |b: &mut B, r: Request<B::Pending>, mut s: StepReport<B::Extra>, trained: &mut f64, t: &mut Instant| {
            *trained += t.elapsed().as_secs_f64();
            b.evaluate(&mut s, r.finished)?;
            let dt = (*trained - last.1).max(1e-9);
            let p = Progress {
                step: r.step,
                loss: s.loss,
                psnr: s.psnr,
                samples_per_sec: s.samples.saturating_sub(last.0) as f64 / dt,
                elapsed_s: *trained,
                learning_rate: r.learning_rate,
                finished: r.finished,
                iou: s.iou,
            };
            last = (s.samples, *trained);
            on_progress(&p, &s.extra, b);
            *t = Instant::now();
            Ok(())
        };
    loop {
        let step = b.submit_step()?;
        let steps = b.steps_taken() - first;
        let mut done = budget.done(steps, trained + t.elapsed().as_secs_f64());
        // With a time budget, time must be measured: wait for the device now and then.
        if done || (budget.seconds.is_some() && b.steps_taken().is_multiple_of(SYNC_EVERY)) {
            b.sync()?;
            trained += t.elapsed().as_secs_f64();
            t = Instant::now();
            done = budget.done(steps, trained);
        }
        if let Some(mut r) = pending.take() {
            match b.poll_stats(&mut r.pending, false)? {
                Some(s) => emit(b, r, s, &mut trained, &mut t)?,
                None => pending = Some(r),
            }
        }
        if b.steps_taken().is_multiple_of(every) || done {
            if let Some(mut r) = pending.take() {
                let s = wait(b, &mut r.pending)?;
                emit(b, r, s, &mut trained, &mut t)?;
            }
            let learning_rate = b.learning_rate();
            let p = b.request_stats(step)?;
            let mut r = Request { pending: p, step: b.steps_taken(), finished: done, learning_rate };
            // Statistics that are there at once (the CPU's) are reported at
            // once, with the trainer still at the reported step.
            match b.poll_stats(&mut r.pending, false)? {
                Some(s) => emit(b, r, s, &mut trained, &mut t)?,
                None => pending = Some(r),
            }
        }
        if done {
            if let Some(mut r) = pending.take() {
                let s = wait(b, &mut r.pending)?;
                emit(b, r, s, &mut trained, &mut t)?;
            }
            return Ok(());
        }
    }
}

fn wait<B: TrainBackend>(b: &mut B, p: &mut B::Pending) -> Result<StepReport<B::Extra>, B::Error> {
    loop {
        if let Some(s) = b.poll_stats(p, true)? {
            return Ok(s);
        }
    }
}

/// Runs [`train`] on a backend that cannot fail.
pub fn train_infallible<B: TrainBackend<Error = std::convert::Infallible>>(
    b: &mut B,
    budget: Budget,
    report_every: u32,
    on_progress: &mut ProgressFn<'_, B>,
) {
    match train(b, budget, report_every, on_progress) {
        Ok(()) => {}
        Err(e) => match e {},
    }
}

/// An exponential moving average of a per-step quantity: the first value
/// as it is, then 0.9 of the old plus 0.1 of the new (`old == 0` is "none yet").
pub fn running_mean(old: f64, new: f64) -> f64 {
    if old == 0.0 { new } else { 0.9 * old + 0.1 * new }
}

/// NeRF batch sizing, shared by both backends: the rays of the next step,
/// about `target_samples` samples at `samples_per_ray` (a running mean of
/// the samples each ray used), at most `fit` (what the sample capacity
/// allows; infinite on the CPU), clamped to [256, `max_rays`] and rounded
/// up to a multiple of `multiple` (the backend's rays per task or
/// workgroup), never above `max_rays`.
pub fn nerf_rays(target_samples: u64, samples_per_ray: f64, fit: f64, max_rays: usize, multiple: usize) -> usize {
    let r = (target_samples as f64 / samples_per_ray).min(fit) as usize;
    (r.clamp(256, max_rays).div_ceil(multiple) * multiple).min(max_rays)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// A backend whose steps take `step_ms`, whose statistics arrive
    /// `lag` polls after they are requested, and whose loss is the step.
    #[derive(Default)]
    struct Fake {
        step: u32,
        step_ms: u64,
        lag: u32,
        samples_per_step: u64,
        samples: u64,
        syncs: u32,
        waits: u32,
        requests: Vec<u32>,
        evaluations: u32,
        begun: u32,
    }

    struct FakePending {
        step: u32,
        samples: u64,
        polls_left: u32,
        answered: bool,
    }

    impl TrainBackend for Fake {
        type Error = String;
        type Extra = u32;
        type Step = ();
        type Pending = FakePending;
        fn begin(&mut self) -> Result<u64, String> {
            self.begun += 1;
            Ok(self.samples)
        }
        fn submit_step(&mut self) -> Result<(), String> {
            std::thread::sleep(Duration::from_millis(self.step_ms));
            self.step += 1;
            self.samples += self.samples_per_step;
            Ok(())
        }
        fn steps_taken(&self) -> u32 {
            self.step
        }
        fn learning_rate(&self) -> f64 {
            1.0 / self.step as f64
        }
        fn sync(&mut self) -> Result<(), String> {
            self.syncs += 1;
            Ok(())
        }
        fn request_stats(&mut self, _: ()) -> Result<FakePending, String> {
            self.requests.push(self.step);
            Ok(FakePending { step: self.step, samples: self.samples, polls_left: self.lag, answered: false })
        }
        fn poll_stats(&mut self, p: &mut FakePending, wait: bool) -> Result<Option<StepReport<u32>>, String> {
            assert!(!p.answered, "polled a request that had answered");
            if wait {
                self.waits += 1;
                p.polls_left = 0;
            }
            if p.polls_left > 0 {
                p.polls_left -= 1;
                return Ok(None);
            }
            p.answered = true;
            let s = p.step as f64;
            Ok(Some(StepReport { loss: s, psnr: -s, samples: p.samples, iou: Some(s), extra: p.step }))
        }
        fn evaluate(&mut self, r: &mut StepReport<u32>, finished: bool) -> Result<(), String> {
            self.evaluations += 1;
            if finished {
                r.iou = Some(1.0);
            }
            Ok(())
        }
    }

    fn run(b: &mut Fake, budget: Budget, every: u32) -> Vec<(Progress, u32, u32)> {
        let mut out = Vec::new();
        train(b, budget, every, &mut |p, x, b| out.push((p.clone(), *x, b.step))).unwrap();
        out
    }

    #[test]
    fn step_budget_cadence_and_finished_report() {
        // Immediate statistics (the CPU's), resuming at step 3.
        let mut b = Fake { step: 3, samples_per_step: 10, samples: 30, ..Default::default() };
        let r = run(&mut b, Budget { steps: Some(20), seconds: None }, 5);
        assert_eq!(b.step, 23);
        let steps: Vec<u32> = r.iter().map(|(p, _, _)| p.step).collect();
        assert_eq!(steps, vec![5, 10, 15, 20, 23]);
        // Each report is emitted as soon as its step ran, with that step's statistics.
        for (p, x, at) in &r {
            assert_eq!((p.loss, p.psnr, *x, *at), (p.step as f64, -(p.step as f64), p.step, p.step));
            assert_eq!(p.learning_rate, 1.0 / p.step as f64);
            assert!(p.samples_per_sec > 0.0 && p.samples_per_sec.is_finite());
        }
        assert_eq!(r.iter().map(|(p, _, _)| p.finished).collect::<Vec<_>>(), vec![false, false, false, false, true]);
        assert_eq!(r[4].0.iou, Some(1.0));
        assert_eq!(r[3].0.iou, Some(20.0));
        assert_eq!((b.syncs, b.begun, b.evaluations), (1, 1, 5));
        let e: Vec<f64> = r.iter().map(|(p, _, _)| p.elapsed_s).collect();
        assert!(e.windows(2).all(|w| w[0] <= w[1]), "{e:?}");
    }

    #[test]
    fn late_statistics_are_polled_not_waited_for() {
        let mut b = Fake { lag: 3, samples_per_step: 100, ..Default::default() };
        let r = run(&mut b, Budget { steps: Some(40), seconds: None }, 10);
        assert_eq!(b.requests, vec![10, 20, 30, 40]);
        let rep: Vec<(u32, u32)> = r.iter().map(|(p, _, at)| (p.step, *at)).collect();
        // Each request answers "not yet" 3 times (at its own step and the
        // next two), then arrives; the last is waited for.
        assert_eq!(rep, vec![(10, 13), (20, 23), (30, 33), (40, 40)]);
        for (p, x, _) in &r {
            assert_eq!((p.loss, *x), (p.step as f64, p.step));
        }
        assert_eq!(b.waits, 1, "only the last report is waited for");
        assert!(r.last().unwrap().0.finished && r.iter().filter(|(p, _, _)| p.finished).count() == 1);

        // Statistics slower than the cadence: the next report waits for them.
        let mut b = Fake { lag: 100, ..Default::default() };
        let r = run(&mut b, Budget { steps: Some(9), seconds: None }, 2);
        let rep: Vec<(u32, u32)> = r.iter().map(|(p, _, at)| (p.step, *at)).collect();
        assert_eq!(rep, vec![(2, 4), (4, 6), (6, 8), (8, 9), (9, 9)]);
        assert_eq!(b.waits, 5);
    }

    #[test]
    fn time_budget_syncs_and_excludes_the_callback() {
        for lag in [0, 1] {
            let mut b = Fake { step_ms: 2, samples_per_step: 1000, lag, ..Default::default() };
            let t = Instant::now();
            let mut reports = Vec::new();
            train(&mut b, Budget { steps: None, seconds: Some(0.1) }, 5, &mut |p, _, _| {
                // Slow callbacks do not eat the training budget.
                std::thread::sleep(Duration::from_millis(30));
                reports.push(p.clone());
            })
            .unwrap();
            let wall = t.elapsed().as_secs_f64();
            let last = reports.last().unwrap();
            assert!(last.finished && last.step == b.step);
            assert!(last.elapsed_s >= 0.1 && last.elapsed_s < 0.1 + 0.05, "trained {} s", last.elapsed_s);
            // At most 50 steps of 2 ms (fewer when sleeps overrun on a busy machine).
            assert!((10..=51).contains(&b.step), "{} steps", b.step);
            let callbacks = 0.03 * reports.len() as f64;
            assert!(wall >= last.elapsed_s + callbacks, "wall {wall} vs trained {}", last.elapsed_s);
            // Synchronised every 4 steps, and at the end.
            assert!(b.syncs >= b.step / SYNC_EVERY, "{} syncs in {} steps", b.syncs, b.step);
            if lag == 0 {
                // Throughput: 1000 samples per step of at least 2 ms, callbacks excluded.
                for p in &reports {
                    assert!(p.samples_per_sec > 5e4 && p.samples_per_sec <= 5e5, "{} samples/s", p.samples_per_sec);
                }
            }
        }
    }

    #[test]
    fn nerf_ray_batches() {
        assert_eq!(nerf_rays(1 << 16, 64.0, f64::INFINITY, 1 << 20, 32), 1024);
        assert_eq!(nerf_rays(1 << 16, 1000.0, f64::INFINITY, 1 << 20, 32), 256);
        assert_eq!(nerf_rays(1 << 16, 100.0, f64::INFINITY, 1 << 20, 32), 672);
        assert_eq!(nerf_rays(1 << 16, 1.0, 5000.0, 1 << 20, 64), 5056);
        assert_eq!(nerf_rays(1 << 30, 1.0, f64::INFINITY, 1000, 64), 1000);
        assert_eq!(running_mean(0.0, 5.0), 5.0);
        assert_eq!(running_mean(10.0, 20.0), 11.0);
    }
}
