//! The training/render time split. Training and rendering take turns on
//! the whole machine, never both at once (so their thread pools never
//! fight over the cores, and a render is not slowed by a training step
//! running beside it): the training thread holds a [`Lease`] for each
//! step, the render thread for each tile of a pass. When both are waiting
//! the turn goes to whichever is furthest below its share; when only one
//! is waiting it runs (time nobody else wanted is not counted).

use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Party {
    Train,
    Render,
}

impl Party {
    fn index(self) -> usize {
        match self {
            Party::Train => 0,
            Party::Render => 1,
        }
    }
}

/// The bookkeeping, without threads.
#[derive(Clone, Debug)]
pub struct TimeSplit {
    /// Training's share of contended time, in [0, 1].
    share: f64,
    /// `train * (1 - share) - render * share` over contended seconds:
    /// positive when training has had more than its share.
    balance: f64,
}

impl TimeSplit {
    /// How much credit (seconds) either side can bank: after a long turn
    /// the other catches up for at most this long, no more.
    pub const WINDOW: f64 = 1.0;

    pub fn new(train_share: f64) -> Self {
        Self { share: train_share.clamp(0.0, 1.0), balance: 0.0 }
    }

    pub fn share(&self) -> f64 {
        self.share
    }

    pub fn set_share(&mut self, train_share: f64) {
        self.share = train_share.clamp(0.0, 1.0);
    }

    /// Who runs next, given who is waiting.
    pub fn next(&self, train_waiting: bool, render_waiting: bool) -> Option<Party> {
        match (train_waiting, render_waiting) {
            (false, false) => None,
            (true, false) => Some(Party::Train),
            (false, true) => Some(Party::Render),
            (true, true) => {
                // Ties go to whichever has the larger share.
                let train = self.balance < 0.0 || (self.balance == 0.0 && self.share >= 0.5);
                Some(if train { Party::Train } else { Party::Render })
            }
        }
    }

    /// Counts `seconds` of `who`'s turn while the other was waiting.
    pub fn charge(&mut self, who: Party, seconds: f64) {
        let d = match who {
            Party::Train => seconds * (1.0 - self.share),
            Party::Render => -seconds * self.share,
        };
        self.balance = (self.balance + d).clamp(-Self::WINDOW, Self::WINDOW);
    }
}

struct State {
    split: TimeSplit,
    holder: Option<Party>,
    /// Since when each party has been waiting.
    waiting: [Option<Instant>; 2],
    /// When the holder's turn started.
    since: Instant,
    /// Seconds each party has held the machine, in all.
    busy: [f64; 2],
    /// Seconds of the current turn the other party spent waiting and then
    /// gave up on (timed out), so far.
    contended: f64,
    /// Who last ended a turn, and when.
    released: Option<(Party, Instant)>,
}

/// The turn-taking between the training and render threads.
pub struct Arbiter {
    state: Mutex<State>,
    cv: Condvar,
}

/// A turn on the machine; ends when dropped.
pub struct Lease<'a> {
    arbiter: &'a Arbiter,
    party: Party,
}

impl Arbiter {
    pub fn new(train_share: f64) -> Self {
        Self {
            state: Mutex::new(State {
                split: TimeSplit::new(train_share),
                holder: None,
                waiting: [None, None],
                since: Instant::now(),
                busy: [0.0; 2],
                contended: 0.0,
                released: None,
            }),
            cv: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sets training's share (never blocks for long: no lock is held
    /// while anyone works).
    pub fn set_share(&self, train_share: f64) {
        self.lock().split.set_share(train_share);
        self.cv.notify_all();
    }

    pub fn share(&self) -> f64 {
        self.lock().split.share()
    }

    /// Seconds training and rendering have held the machine, in all.
    pub fn busy(&self) -> [f64; 2] {
        let s = self.lock();
        let mut b = s.busy;
        // The turn under way counts so far (a long turn is not 0% until it ends).
        if let Some(h) = s.holder {
            b[h.index()] += s.since.elapsed().as_secs_f64();
        }
        b
    }

    /// Waits at most `timeout` for a turn (so callers can check for stop).
    pub fn acquire(&self, party: Party, timeout: Duration) -> Option<Lease<'_>> {
        let deadline = Instant::now() + timeout;
        let mut s = self.lock();
        let i = party.index();
        if s.waiting[i].is_none() {
            s.waiting[i] = Some(Instant::now());
        }
        loop {
            // A party that just ended its turn and is due another gets a
            // moment to ask for it (it does a little work between turns),
            // or the turns would simply alternate.
            let grace = match s.released {
                Some((p, at)) if p != party && s.split.next(true, true) == Some(p) => GRACE.checked_sub(at.elapsed()),
                _ => None,
            };
            if s.holder.is_none()
                && grace.is_none()
                && s.split.next(s.waiting[0].is_some(), s.waiting[1].is_some()) == Some(party)
            {
                s.waiting[i] = None;
                s.holder = Some(party);
                s.since = Instant::now();
                s.contended = 0.0;
                return Some(Lease { arbiter: self, party });
            }
            let now = Instant::now();
            if now >= deadline {
                // The wait during the other's turn still counts against it.
                if let (Some(w), Some(_)) = (s.waiting[i], s.holder) {
                    s.contended += now.saturating_duration_since(w.max(s.since)).as_secs_f64();
                }
                s.waiting[i] = None;
                drop(s);
                // The other party may be next now that this one stopped waiting.
                self.cv.notify_all();
                return None;
            }
            let wait = grace.map_or(deadline - now, |g| g.min(deadline - now));
            s = self.cv.wait_timeout(s, wait).unwrap_or_else(|e| e.into_inner()).0;
        }
    }
}

impl Drop for Lease<'_> {
    fn drop(&mut self) {
        let mut s = self.arbiter.lock();
        let (me, other) = (self.party.index(), 1 - self.party.index());
        s.busy[me] += s.since.elapsed().as_secs_f64();
        // Only the part of the turn the other party spent waiting counts.
        let mut secs = s.contended;
        if let Some(w) = s.waiting[other] {
            secs += Instant::now().saturating_duration_since(w.max(s.since)).as_secs_f64();
        }
        let party = self.party;
        s.split.charge(party, secs);
        s.holder = None;
        s.released = Some((party, Instant::now()));
        drop(s);
        self.arbiter.cv.notify_all();
    }
}

impl Default for Arbiter {
    fn default() -> Self {
        Self::new(DEFAULT_TRAIN_SHARE)
    }
}

/// How long a party that just ended its turn, and is due the next one,
/// has to ask for it before the other may take it.
const GRACE: Duration = Duration::from_millis(10);

/// Training's share by default: half the machine when both want it.
pub const DEFAULT_TRAIN_SHARE: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;

    /// Both always waiting, turns of fixed lengths: training's fraction of the time.
    fn simulate(share: f64, train_turn: f64, render_turn: f64, total: f64) -> f64 {
        let mut s = TimeSplit::new(share);
        let (mut t, mut train) = (0.0, 0.0);
        while t < total {
            let who = s.next(true, true).unwrap();
            let d = if who == Party::Train { train_turn } else { render_turn };
            s.charge(who, d);
            t += d;
            if who == Party::Train {
                train += d;
            }
        }
        train / t
    }

    #[test]
    fn the_share_controls_the_split_both_ways() {
        for share in [0.1, 0.25, 0.5, 0.75, 0.9] {
            for (a, b) in [(0.3, 0.1), (0.1, 0.3), (0.5, 0.05)] {
                let f = simulate(share, a, b, 600.0);
                assert!((f - share).abs() < 0.02, "share {share}, turns {a}/{b}: training got {f}");
            }
        }
        // The ends: all to one side.
        assert_eq!(simulate(1.0, 0.3, 0.1, 60.0), 1.0);
        assert_eq!(simulate(0.0, 0.3, 0.1, 60.0), 0.0);
    }

    #[test]
    fn whoever_waits_alone_runs_and_credit_is_bounded() {
        let mut s = TimeSplit::new(0.5);
        assert_eq!(s.next(false, false), None);
        assert_eq!(s.next(true, false), Some(Party::Train));
        assert_eq!(s.next(false, true), Some(Party::Render));
        // A long contended training turn banks at most WINDOW of credit for rendering.
        s.charge(Party::Train, 100.0);
        assert_eq!(s.next(true, true), Some(Party::Render));
        let mut render = 0.0;
        while s.next(true, true) == Some(Party::Render) {
            s.charge(Party::Render, 0.1);
            render += 0.1;
        }
        assert!(render <= TimeSplit::WINDOW / 0.5 + 0.11, "render caught up for {render} s");
    }

    /// Waits (without a deadline that load could break: 60 s) until `party`
    /// is waiting for a turn.
    fn until_waiting(arb: &Arbiter, party: Party) {
        let start = Instant::now();
        while arb.lock().waiting[party.index()].is_none() {
            assert!(start.elapsed() < Duration::from_secs(60), "{party:?} never asked for a turn");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// The turn-taking, by events rather than durations: a lone party gets
    /// the machine at once, a holder keeps it until it lets go, and the
    /// party below its share gets the next turn even when the other asks
    /// again at once. (How the split follows the share over time is
    /// `TimeSplit`'s, tested above without clocks.)
    #[test]
    fn the_arbiter_alternates_threads_by_share() {
        use std::sync::Arc;
        use std::sync::mpsc::channel;
        let arb = Arc::new(Arbiter::new(0.25));
        let lease = arb.acquire(Party::Train, Duration::ZERO).expect("alone, training runs at once");
        let (got, got_rx) = channel();
        let (release, release_rx) = channel::<()>();
        let render = {
            let arb = arb.clone();
            std::thread::spawn(move || {
                let l = arb.acquire(Party::Render, Duration::from_secs(600));
                got.send(l.is_some()).unwrap();
                release_rx.recv().unwrap();
                drop(l);
            })
        };
        until_waiting(&arb, Party::Render);
        assert!(got_rx.try_recv().is_err(), "rendering ran during training's turn");
        drop(lease);
        // Training asks again at once, but it has had more than its 25%.
        assert!(arb.acquire(Party::Train, Duration::ZERO).is_none(), "training took the turn owed to rendering");
        assert!(got_rx.recv().unwrap(), "rendering never got its turn");
        assert!(arb.acquire(Party::Train, Duration::ZERO).is_none(), "two turns at once");
        release.send(()).unwrap();
        render.join().unwrap();
        // Alone again, training runs (after the grace rendering has to ask for another turn).
        assert!(arb.acquire(Party::Train, Duration::from_secs(600)).is_some(), "training never ran again");

        // Two threads taking 20 turns each: every turn comes, never two at once.
        let busy = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let run = |party: Party| {
            let (arb, busy) = (arb.clone(), busy.clone());
            std::thread::spawn(move || {
                for _ in 0..20 {
                    let l = arb.acquire(party, Duration::from_secs(600)).expect("a turn within 600 s");
                    assert!(!busy.swap(true, std::sync::atomic::Ordering::SeqCst), "two turns at once");
                    std::thread::sleep(Duration::from_millis(1));
                    busy.store(false, std::sync::atomic::Ordering::SeqCst);
                    drop(l);
                }
            })
        };
        let (t, r) = (run(Party::Train), run(Party::Render));
        t.join().unwrap();
        r.join().unwrap();
        assert_eq!(arb.lock().holder, None);
    }
}
