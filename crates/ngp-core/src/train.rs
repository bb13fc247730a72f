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
//!
//! Divergence is caught here too, for every trainer: a step whose loss is
//! NaN or infinite ends training with [`Diverged`]. Backends whose step
//! knows its loss at once (the CPU's) are checked every step; the others
//! have their statistics requested every [`DIVERGENCE_CHECK_EVERY`] steps
//! between reports further apart than that (without a progress report),
//! and are checked when they arrive: at most about twice that many steps
//! pass between two checks.

use std::time::Instant;

use crate::progress::{Budget, Progress};

/// With a time budget, the loop synchronises the device every this many steps.
pub const SYNC_EVERY: u32 = 4;

/// Backends with late statistics have them requested at least every this
/// many steps, so a diverged run stops within a few steps of it.
pub const DIVERGENCE_CHECK_EVERY: u32 = 8;

/// Training stopped because a step's loss was not a finite number (the
/// parameters have blown up; a lower learning rate usually cures it).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("training diverged at step {step}: the loss is {loss} (try a lower learning rate, e.g. --lr {suggest:.0e})")]
pub struct Diverged {
    /// The step whose loss was not finite.
    pub step: u32,
    /// That loss (NaN or infinite).
    pub loss: f64,
    /// A learning rate a tenth of the one in use when it diverged.
    pub suggest: f64,
}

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
    /// Why a step failed (divergence, a device error).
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
    /// The loss of a step just run, where the step knows it at once (the
    /// CPU's); `None` where it arrives with the statistics.
    fn step_loss(_step: &Self::Step) -> Option<f64> {
        None
    }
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
    /// Evaluations a report needs beyond the step's statistics (the SDF's
    /// IoU), not counted as training time; as [`TrainBackend::evaluate`].
    fn evaluate_report(&mut self, _report: &mut StepReport<Self::Extra>, _finished: bool) {}
}

impl<T: ImmediateStats> TrainBackend for T {
    type Error = Diverged;
    type Extra = T::Extra;
    type Step = StepReport<T::Extra>;
    type Pending = Option<StepReport<T::Extra>>;

    fn begin(&mut self) -> Result<u64, Self::Error> {
        Ok(self.samples_so_far())
    }

    fn submit_step(&mut self) -> Result<Self::Step, Self::Error> {
        Ok(self.run_step())
    }

    fn step_loss(step: &Self::Step) -> Option<f64> {
        Some(step.loss)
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

    fn evaluate(&mut self, report: &mut StepReport<T::Extra>, finished: bool) -> Result<(), Self::Error> {
        self.evaluate_report(report, finished);
        Ok(())
    }
}

/// Callbacks get each report, the backend's extra data of it, and the trainer.
pub type ProgressFn<'a, B> = dyn FnMut(&Progress, &<B as TrainBackend>::Extra, &mut B) + 'a;

/// A report (or a divergence check) waiting for its statistics.
struct Request<P> {
    pending: P,
    step: u32,
    finished: bool,
    learning_rate: f64,
    /// A progress report; `false` for a divergence check alone.
    report: bool,
}

/// `Err(Diverged)` unless `loss` is finite.
fn check_loss(step: u32, loss: f64, learning_rate: f64) -> Result<(), Diverged> {
    if loss.is_finite() { Ok(()) } else { Err(Diverged { step, loss, suggest: learning_rate / 10.0 }) }
}

/// Trains until the budget runs out (the budget counts the steps of this
/// call), reporting every `report_every` steps (of the trainer's step
/// counter) and at the end; the last report has `finished: true`. Time
/// spent in `on_progress` and in [`TrainBackend::evaluate`] is not counted
/// as training time, neither against the budget nor in samples/s. A step
/// whose loss is not finite ends it with [`Diverged`] (no report of it);
/// `budget.stop` set ends it early with a `finished` report.
pub fn train<B: TrainBackend>(
    b: &mut B,
    budget: Budget,
    report_every: u32,
    on_progress: &mut ProgressFn<'_, B>,
) -> Result<(), B::Error>
where
    B::Error: From<Diverged>,
{
    let every = report_every.max(1);
    let first = b.steps_taken();
    // Training time so far (`t` times the current stretch), and the sample
    // counter and training time at the last report.
    let mut trained = 0.0f64;
    let mut last = (b.begin()?, 0.0f64);
    let mut t = Instant::now();
    let mut pending: Option<Request<B::Pending>> = None;
    let mut emit = |b: &mut B,
                    r: Request<B::Pending>,
                    mut s: StepReport<B::Extra>,
                    trained: &mut f64,
                    t: &mut Instant|
     -> Result<(), B::Error> {
        check_loss(r.step, s.loss, r.learning_rate)?;
        if !r.report {
            return Ok(());
        }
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
        if let Some(loss) = B::step_loss(&step) {
            check_loss(b.steps_taken(), loss, b.learning_rate())?;
        }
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
        let report = b.steps_taken().is_multiple_of(every) || done;
        // Late statistics are checked at least every DIVERGENCE_CHECK_EVERY
        // steps: between reports further apart than that.
        let taken = b.steps_taken();
        let check = B::step_loss(&step).is_none()
            && taken.is_multiple_of(DIVERGENCE_CHECK_EVERY)
            && every - taken % every > DIVERGENCE_CHECK_EVERY;
        if report || (check && pending.is_none()) {
            if let Some(mut r) = pending.take() {
                let s = wait(b, &mut r.pending)?;
                emit(b, r, s, &mut trained, &mut t)?;
            }
            let learning_rate = b.learning_rate();
            let p = b.request_stats(step)?;
            let mut r = Request { pending: p, step: b.steps_taken(), finished: done, learning_rate, report };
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
        /// From this step on, the loss is NaN.
        nan_from: Option<u32>,
    }

    struct FakePending {
        step: u32,
        samples: u64,
        polls_left: u32,
        answered: bool,
    }

    impl TrainBackend for Fake {
        type Error = Diverged;
        type Extra = u32;
        type Step = ();
        type Pending = FakePending;
        fn begin(&mut self) -> Result<u64, Diverged> {
            self.begun += 1;
            Ok(self.samples)
        }
        fn submit_step(&mut self) -> Result<(), Diverged> {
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
        fn sync(&mut self) -> Result<(), Diverged> {
            self.syncs += 1;
            Ok(())
        }
        fn request_stats(&mut self, _: ()) -> Result<FakePending, Diverged> {
            self.requests.push(self.step);
            Ok(FakePending { step: self.step, samples: self.samples, polls_left: self.lag, answered: false })
        }
        fn poll_stats(&mut self, p: &mut FakePending, wait: bool) -> Result<Option<StepReport<u32>>, Diverged> {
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
            let loss = if self.nan_from.is_some_and(|n| p.step >= n) { f64::NAN } else { s };
            Ok(Some(StepReport { loss, psnr: -s, samples: p.samples, iou: Some(s), extra: p.step }))
        }
        fn evaluate(&mut self, r: &mut StepReport<u32>, finished: bool) -> Result<(), Diverged> {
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
        let r = run(&mut b, Budget::steps(20), 5);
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
        let r = run(&mut b, Budget::steps(40), 10);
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
        let r = run(&mut b, Budget::steps(9), 2);
        let rep: Vec<(u32, u32)> = r.iter().map(|(p, _, at)| (p.step, *at)).collect();
        assert_eq!(rep, vec![(2, 4), (4, 6), (6, 8), (8, 9), (9, 9)]);
        assert_eq!(b.waits, 5);
    }

    /// Every assertion is an inequality that load can only make looser
    /// (steps and callbacks take at least their sleeps, never less), so a
    /// busy machine cannot fail it.
    #[test]
    fn time_budget_syncs_and_excludes_the_callback() {
        for lag in [0, 1] {
            let mut b = Fake { step_ms: 2, samples_per_step: 1000, lag, ..Default::default() };
            let t = Instant::now();
            // Per report: (trained seconds, wall seconds, callback seconds before it).
            let mut seen = Vec::new();
            let mut in_callbacks = 0.0;
            let mut reports = Vec::new();
            train(&mut b, Budget::seconds(0.1), 5, &mut |p, _, _| {
                seen.push((p.elapsed_s, t.elapsed().as_secs_f64(), in_callbacks));
                let c = Instant::now();
                // Slow callbacks do not eat the training budget.
                std::thread::sleep(Duration::from_millis(30));
                in_callbacks += c.elapsed().as_secs_f64();
                reports.push(p.clone());
            })
            .unwrap();
            let last = reports.last().unwrap();
            assert!(last.finished && last.step == b.step && reports.iter().filter(|p| p.finished).count() == 1);
            // The budget is honoured: training stops once 0.1 s are trained, not before.
            assert!(last.elapsed_s >= 0.1, "trained {} s", last.elapsed_s);
            // Steps of at least 2 ms: at most 50 fit the budget (one more may start).
            assert!((1..=51).contains(&b.step), "{} steps", b.step);
            // Time in callbacks is never counted as training: by each report
            // the wall clock is ahead of the trained time by at least it.
            for (trained, wall, callbacks) in &seen {
                assert!(
                    wall - trained >= callbacks - 1e-9,
                    "trained {trained} s of {wall} s, {callbacks} s in callbacks"
                );
            }
            assert!(reports.len() >= 2 || b.step < 5, "{} reports in {} steps", reports.len(), b.step);
            // Synchronised every 4 steps, and at the end.
            assert!(b.syncs >= b.step / SYNC_EVERY, "{} syncs in {} steps", b.syncs, b.step);
            for p in &reports {
                assert!(p.samples_per_sec > 0.0 && p.samples_per_sec.is_finite(), "{} samples/s", p.samples_per_sec);
                // Immediate statistics: 1000 samples per step of at least 2 ms,
                // never above 5e5 samples/s. (Late ones shift the window by a step.)
                assert!(lag > 0 || p.samples_per_sec <= 5e5, "{} samples/s", p.samples_per_sec);
            }
        }
    }

    /// A CPU-like backend: statistics with every step, loss NaN from `nan_from`.
    struct Immediate {
        step: u32,
        nan_from: u32,
    }

    impl ImmediateStats for Immediate {
        type Extra = ();
        fn samples_so_far(&self) -> u64 {
            self.step as u64
        }
        fn run_step(&mut self) -> StepReport<()> {
            self.step += 1;
            let loss = if self.step >= self.nan_from { f64::INFINITY } else { 1.0 };
            StepReport { loss, psnr: 20.0, samples: self.step as u64, iou: None, extra: () }
        }
        fn steps_so_far(&self) -> u32 {
            self.step
        }
        fn current_learning_rate(&self) -> f64 {
            0.5
        }
    }

    #[test]
    fn a_non_finite_loss_stops_training_within_a_few_steps() {
        // Immediate statistics: the step itself, between reports.
        let mut b = Immediate { step: 0, nan_from: 7 };
        let mut reports = Vec::new();
        let e = train(&mut b, Budget::steps(1000), 100, &mut |p, _, _| reports.push(p.step)).unwrap_err();
        assert_eq!(e, Diverged { step: 7, loss: f64::INFINITY, suggest: 0.05 });
        assert!(reports.is_empty() && b.step == 7);
        assert!(
            e.to_string().contains("diverged at step 7: the loss is inf (try a lower learning rate, e.g. --lr 5e-2)")
        );

        // Late statistics, reports far apart: checked every DIVERGENCE_CHECK_EVERY steps.
        for (lag, every) in [(0, u32::MAX), (3, u32::MAX), (2, 50), (1, 5)] {
            let mut b = Fake { lag, nan_from: Some(21), ..Default::default() };
            let mut reported = Vec::new();
            let e = train(&mut b, Budget::steps(1000), every, &mut |p, _, _| reported.push(p.step)).unwrap_err();
            assert!(e.loss.is_nan() && e.step >= 21, "{e:?}");
            assert!(b.step < 21 + 2 * DIVERGENCE_CHECK_EVERY + lag, "lag {lag}, every {every}: stopped at {}", b.step);
            assert!(reported.iter().all(|&s| s < 21), "a NaN was reported: {reported:?}");
            if every > 2 * DIVERGENCE_CHECK_EVERY {
                assert!(b.requests.iter().all(|s| s % DIVERGENCE_CHECK_EVERY == 0), "{:?}", b.requests);
            }
        }
    }

    #[test]
    fn a_stop_flag_ends_training_with_a_finished_report() {
        static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
        let mut b = Fake { samples_per_step: 10, ..Default::default() };
        let budget = Budget { stop: Some(&STOP), ..Budget::steps(1000) };
        let mut steps = Vec::new();
        train(&mut b, budget, 10, &mut |p, _, _| {
            steps.push((p.step, p.finished));
            if p.step == 20 {
                STOP.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .unwrap();
        assert_eq!(steps, vec![(10, false), (20, false), (21, true)]);
        assert!(budget.stopped());
    }
}
