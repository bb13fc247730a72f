//! The CPU backend's parallel driver: a batch is split into one contiguous
//! range per worker thread; each worker walks its range in chunks with its
//! own scratch and its own gradient buffer (no locks, no atomics), and the
//! optimiser sums the buffers. For a given thread count the result is
//! deterministic.

use rayon::prelude::*;

/// Samples per chunk: each MLP layer is a `CHUNK x width` matrix product and
/// the chunk's activations stay in cache.
pub const CHUNK: usize = 256;

/// One worker's state.
pub struct Worker<S> {
    /// This worker's gradient buffer, one value per parameter.
    pub grad: Vec<f32>,
    /// This worker's scratch, reused from chunk to chunk.
    pub scratch: S,
    /// Loss summed by this worker in the current step.
    pub loss: f64,
}

/// The workers of a trainer, one per rayon thread.
pub struct Workers<S> {
    /// One worker per rayon thread.
    pub workers: Vec<Worker<S>>,
}

impl<S: Default + Send> Workers<S> {
    /// One worker per rayon thread, each with a zeroed gradient of `n_params`
    /// values and default scratch.
    pub fn new(n_params: usize) -> Self {
        let n = rayon::current_num_threads().max(1);
        Self {
            workers: (0..n)
                .map(|_| Worker { grad: crate::mem::zeroed_f32(n_params), scratch: S::default(), loss: 0.0 })
                .collect(),
        }
    }

    /// Runs `f(worker, start, len)` over `[0, n)` in chunks of at most `chunk`.
    pub fn run(&mut self, n: usize, chunk: usize, f: impl Fn(&mut Worker<S>, usize, usize) + Sync) {
        let nw = self.workers.len();
        self.workers.par_iter_mut().enumerate().for_each(|(wi, w)| {
            let (start, len) = worker_range(wi, nw, n);
            let end = start + len;
            let mut s = start;
            while s < end {
                let len = chunk.min(end - s);
                f(w, s, len);
                s += len;
            }
        });
    }

    /// The sample range `[start, start + len)` each worker is given by
    /// [`run`](Self::run) over `[0, n)`, in worker order.
    pub fn ranges(&self, n: usize) -> Vec<(usize, usize)> {
        let nw = self.workers.len();
        (0..nw).map(|wi| worker_range(wi, nw, n)).collect()
    }

    /// The workers' gradient buffers and, beside them, their scratch (for
    /// [`crate::adam::Adam::step_filling`], whose fill reads the scratch).
    pub fn grads_and_scratch(&mut self) -> (Vec<&mut [f32]>, Vec<&S>) {
        self.workers.iter_mut().map(|w| (w.grad.as_mut_slice(), &w.scratch)).unzip()
    }

    /// Sum of the workers' losses; resets them.
    pub fn take_loss(&mut self) -> f64 {
        self.workers.iter_mut().map(|w| std::mem::take(&mut w.loss)).sum()
    }
}

/// Worker `wi` of `nw`'s contiguous part of `[0, n)`: (start, len).
fn worker_range(wi: usize, nw: usize, n: usize) -> (usize, usize) {
    let per = n.div_ceil(nw);
    let start = (wi * per).min(n);
    (start, ((wi + 1) * per).min(n) - start)
}

/// A shared output slice that workers fill at disjoint ranges: its start
/// and length. Crate-internal; see [`SyncSlice::range`] for the contract.
#[derive(Clone, Copy)]
pub struct SyncSlice(pub *mut f32, pub usize);
// SAFETY: only handed out through `range`, whose callers promise disjointness.
unsafe impl Send for SyncSlice {}
unsafe impl Sync for SyncSlice {}

impl SyncSlice {
    /// The slice `v`; it must outlive every range handed out.
    pub fn new(v: &mut [f32]) -> Self {
        Self(v.as_mut_ptr(), v.len())
    }

    /// # Safety
    /// No two live ranges may overlap, and the slice must outlive them.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn range(&self, start: usize, len: usize) -> &mut [f32] {
        assert!(start + len <= self.1);
        // SAFETY: in bounds (asserted); exclusivity is the caller's promise.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(start), len) }
    }
}
