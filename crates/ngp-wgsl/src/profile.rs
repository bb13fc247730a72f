//! Per-kernel GPU time: timestamp queries around each dispatch of the
//! bound steps ([`crate::shaders::record`]) while a profile is open, where
//! the adapter offers TIMESTAMP_QUERY. Each dispatch is then recorded in a
//! pass of its own with a timestamp at its start and end; the times are
//! summed by kernel name. A profile changes how work is recorded (one pass
//! a dispatch), not what it computes.

use std::sync::{Arc, Mutex};

use crate::context::GpuContext;
use crate::error::{GpuError, Result};

/// The most dispatches one profile times (two queries each; wgpu's query
/// sets hold at most 4096). Dispatches past it run untimed.
pub const MAX_TIMED: u32 = 2048;

/// An open profile: the query set and the kernel of each timed dispatch.
#[derive(Debug)]
pub struct ProfileLog {
    set: wgpu::QuerySet,
    names: Vec<Arc<str>>,
}

impl ProfileLog {
    /// The timestamp writes of the next dispatch of `name`, while there is room.
    pub(crate) fn next(&mut self, name: &Arc<str>) -> Option<wgpu::ComputePassTimestampWrites<'_>> {
        let i = self.names.len() as u32;
        if i >= MAX_TIMED {
            return None;
        }
        self.names.push(name.clone());
        Some(wgpu::ComputePassTimestampWrites {
            query_set: &self.set,
            beginning_of_pass_write_index: Some(2 * i),
            end_of_pass_write_index: Some(2 * i + 1),
        })
    }
}

/// The profile slot of a context's counters (`None`: not profiling).
pub(crate) type ProfileSlot = Mutex<Option<ProfileLog>>;

/// Each kernel's GPU time per step, from the dispatches a profile timed.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct KernelTimes {
    /// (kernel, milliseconds per step, share of the timed total), longest first.
    pub kernels: Vec<KernelTime>,
    /// Milliseconds per step of all timed dispatches.
    pub total_ms: f64,
    /// Dispatches timed (at most [`MAX_TIMED`]; later ones ran untimed).
    pub dispatches: usize,
    /// A software adapter's times: not a speed figure.
    pub software: bool,
}

/// One kernel's share of a profile.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct KernelTime {
    /// The kernel's name (its pipeline's label).
    pub name: String,
    /// Milliseconds per step.
    pub ms: f64,
    /// Its share of the timed total, in [0, 1].
    pub share: f64,
}

impl KernelTimes {
    /// The table a bench prints, one kernel a line (the label says when the
    /// adapter is a software one).
    pub fn table(&self) -> String {
        let mut out = String::from("per kernel (GPU time per step");
        out.push_str(if self.software { "; software adapter, not a speed figure):\n" } else { "):\n" });
        for k in &self.kernels {
            out.push_str(&format!("  {:<28} {:>9.3} ms  {:>5.1}%\n", k.name, k.ms, 100.0 * k.share));
        }
        out.push_str(&format!("  {:<28} {:>9.3} ms  ({} dispatches timed)", "total", self.total_ms, self.dispatches));
        out
    }
}

impl GpuContext {
    /// Whether the device times dispatches (TIMESTAMP_QUERY).
    pub fn has_timestamps(&self) -> bool {
        self.device.features().contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Runs `steps` calls of `step` with every bound dispatch timed and
    /// returns each kernel's time per step; `None` where the adapter has no
    /// timestamp queries. Waits for the device before and after.
    pub fn profile_kernels<E: From<GpuError>>(
        &self,
        steps: u32,
        mut step: impl FnMut() -> std::result::Result<(), E>,
    ) -> std::result::Result<Option<KernelTimes>, E> {
        if !self.has_timestamps() {
            return Ok(None);
        }
        self.wait()?;
        let set = self.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("kernel timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count: 2 * MAX_TIMED,
        });
        *self.counters.profile.lock().expect("profile slot") = Some(ProfileLog { set, names: Vec::new() });
        let run = (0..steps).try_for_each(|_| step());
        let log = self.counters.profile.lock().expect("profile slot").take();
        run?;
        let Some(log) = log else { return Ok(None) };
        Ok(Some(self.read_profile(&log, steps)?))
    }

    /// Resolves and reads a closed profile's timestamps: each kernel's time per step.
    fn read_profile(&self, log: &ProfileLog, steps: u32) -> Result<KernelTimes> {
        let n = log.names.len();
        let mut ticks = Vec::new();
        if n > 0 {
            let bytes = (2 * n * 8) as u64;
            let resolve = self.create_buffer(&wgpu::BufferDescriptor {
                label: Some("kernel timestamps"),
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let mut enc = self.device.create_command_encoder(&Default::default());
            enc.resolve_query_set(&log.set, 0..2 * n as u32, &resolve, 0);
            self.submit([enc.finish()]);
            ticks = self.read::<u64>("kernel timestamps", &resolve, 2 * n)?;
        }
        let ns = self.queue.get_timestamp_period() as f64;
        Ok(times(&log.names, &ticks, ns, steps, self.info.is_software))
    }
}

/// Each kernel's time per step from the `ticks` (start and end of each
/// dispatch of `names`), `ns` nanoseconds a tick.
fn times(names: &[Arc<str>], ticks: &[u64], ns: f64, steps: u32, software: bool) -> KernelTimes {
    let mut by: Vec<(String, f64)> = Vec::new();
    for (name, t) in names.iter().zip(ticks.chunks_exact(2)) {
        let ms = t[1].saturating_sub(t[0]) as f64 * ns / 1e6 / steps.max(1) as f64;
        match by.iter_mut().find(|(n, _)| n.as_str() == &**name) {
            Some(e) => e.1 += ms,
            None => by.push((name.to_string(), ms)),
        }
    }
    let total: f64 = by.iter().map(|(_, ms)| ms).sum();
    by.sort_by(|a, b| b.1.total_cmp(&a.1));
    let kernels = by
        .into_iter()
        .map(|(name, ms)| KernelTime { name, ms, share: if total > 0.0 { ms / total } else { 0.0 } })
        .collect();
    KernelTimes { kernels, total_ms: total, dispatches: names.len(), software }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_are_summed_by_kernel_and_shared() {
        let names: Vec<Arc<str>> = ["a", "b", "a"].into_iter().map(Arc::from).collect();
        // 1 ns a tick, 2 steps: a takes 3 + 1 ms, b 4 ms over the steps.
        let ticks = [0, 3_000_000, 3_000_000, 7_000_000, 7_000_000, 8_000_000];
        let t = times(&names, &ticks, 1.0, 2, true);
        assert_eq!(t.kernels.len(), 2);
        assert_eq!((t.kernels[0].ms, t.kernels[1].ms), (2.0, 2.0));
        assert_eq!(t.total_ms, 4.0);
        assert!((t.kernels.iter().map(|k| k.share).sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(t.table().contains("software adapter, not a speed figure"));
    }

    /// On a device with timestamps (lavapipe has them), a few image steps
    /// are timed kernel by kernel; the counted work per step is unchanged.
    #[test]
    fn image_steps_are_timed_by_kernel() {
        let Some(ctx) = crate::context::test_context() else { return };
        if !ctx.has_timestamps() {
            eprintln!("no timestamp queries on {}", ctx.info.name);
            return;
        }
        let target = ngp_core::image_io::LinearImage {
            width: 32,
            height: 32,
            data: (0..32 * 32 * 3).map(|i| (i % 5) as f32 / 5.0).collect(),
        };
        let cfg = ngp_core::config::ImageConfig { batch_size: 1024, ..Default::default() };
        let mut t = crate::image::GpuImageTrainer::new(&ctx, cfg, &target, 1, crate::shaders::Storage::F32).unwrap();
        t.step().unwrap();
        let before = ctx.counts();
        let p = ctx.profile_kernels(3, || t.step()).unwrap().expect("timestamps");
        let c = ctx.counts().since(&before);
        eprintln!("{}", p.table());
        // The steps' own submissions, then the profile's resolve and readback.
        assert_eq!(c.submits, 3 + 2, "{c:?}");
        assert_eq!(p.dispatches as u64, c.dispatches, "every dispatch timed");
        assert!(p.kernels.iter().any(|k| k.name.contains("adam")), "{p:?}");
        assert!(p.total_ms > 0.0 && p.kernels.iter().all(|k| k.ms >= 0.0), "{p:?}");
        // Closed: later steps are not timed.
        assert!(ctx.counters.profile.lock().unwrap().is_none());
    }
}
