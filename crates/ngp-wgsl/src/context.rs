//! The GPU device: adapter choice (honouring `WGPU_BACKEND` and
//! `WGPU_ADAPTER_NAME`), the optional features ngp uses, the limits its
//! buffers are checked against, and buffer helpers (upload, poisoned
//! allocation, readback).

use crate::AdapterSummary;
use crate::error::{GpuError, Result};

/// Which adapters [`GpuContext::new`] may pick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterPolicy {
    /// Hardware adapters only (discrete, integrated, virtual).
    HardwareOnly,
    /// Software adapters such as lavapipe too (after any hardware one).
    AllowSoftware,
}

impl AdapterPolicy {
    /// `AllowSoftware` when `NGP_REQUIRE_GPU=1` (CI on lavapipe), else `HardwareOnly`.
    pub fn from_env() -> Self {
        if require_gpu() { Self::AllowSoftware } else { Self::HardwareOnly }
    }
}

/// Whether `NGP_REQUIRE_GPU=1` is set: GPU tests must then fail instead of skipping.
pub fn require_gpu() -> bool {
    std::env::var("NGP_REQUIRE_GPU").as_deref() == Ok("1")
}

/// The optional features ngp turned on for the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuFeatures {
    /// `atomicAdd` on `atomic<f32>` in storage buffers (SHADER_FLOAT32_ATOMIC).
    pub float_atomics: bool,
    /// `f16` in shaders (SHADER_F16): 16-bit storage of hash features and weights.
    pub f16: bool,
    /// Subgroup operations (SUBGROUP).
    pub subgroup: bool,
}

impl GpuFeatures {
    fn of(f: wgpu::Features) -> Self {
        Self {
            float_atomics: f.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC),
            f16: f.contains(wgpu::Features::SHADER_F16),
            subgroup: f.contains(wgpu::Features::SUBGROUP),
        }
    }

    fn wanted() -> wgpu::Features {
        wgpu::Features::SHADER_FLOAT32_ATOMIC
            | wgpu::Features::SHADER_F16
            | wgpu::Features::SUBGROUP
            | wgpu::Features::TIMESTAMP_QUERY
    }
}

/// A wgpu device and queue with what ngp knows about them. The device and
/// queue are public (and cheap to clone) so a viewer can share them; ngp's
/// own work goes through the context's methods, which count it
/// ([`GpuContext::counts`]).
#[derive(Clone, Debug)]
pub struct GpuContext {
    /// The adapter the device was created on.
    pub adapter: wgpu::Adapter,
    /// The device (shared with a viewer that created it).
    pub device: wgpu::Device,
    /// The device's queue.
    pub queue: wgpu::Queue,
    /// What ngp reports about the adapter.
    pub info: AdapterSummary,
    /// The optional features turned on.
    pub features: GpuFeatures,
    /// The device's limits.
    pub limits: wgpu::Limits,
    /// What ngp has asked of the device so far (shared by the context's clones).
    pub counters: std::sync::Arc<Counters>,
}

/// Running counts of the work ngp asks of a device, kept by the context
/// where the work is asked for: each submission, each dispatch recorded,
/// each buffer and bind group created, each byte read back to the host and
/// each wait that blocks the host until the device is done. A trainer's
/// per-step figures are differences of [`GpuContext::counts`].
#[derive(Debug, Default)]
pub struct Counters {
    submits: AtomicU64,
    dispatches: AtomicU64,
    buffers_created: AtomicU64,
    bind_groups_created: AtomicU64,
    bytes_read_back: AtomicU64,
    blocking_waits: AtomicU64,
    lagged_waits: AtomicU64,
    /// The open kernel profile, if any ([`GpuContext::profile_kernels`]).
    pub(crate) profile: crate::profile::ProfileSlot,
}

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

impl Counters {
    /// Counts `n` dispatches recorded.
    pub fn dispatched(&self, n: u64) {
        self.dispatches.fetch_add(n, Relaxed);
    }

    /// Counts one bind group created.
    pub fn bind_group_created(&self) {
        self.bind_groups_created.fetch_add(1, Relaxed);
    }

    fn buffer_created(&self) {
        self.buffers_created.fetch_add(1, Relaxed);
    }

    /// The counts so far.
    pub fn snapshot(&self) -> GpuCounts {
        GpuCounts {
            submits: self.submits.load(Relaxed),
            dispatches: self.dispatches.load(Relaxed),
            buffers_created: self.buffers_created.load(Relaxed),
            bind_groups_created: self.bind_groups_created.load(Relaxed),
            bytes_read_back: self.bytes_read_back.load(Relaxed),
            blocking_waits: self.blocking_waits.load(Relaxed),
            lagged_waits: self.lagged_waits.load(Relaxed),
        }
    }
}

/// A step's counts by name, each a mean per step ([`GpuCounts::per`]).
pub type PerStepCounts = [(&'static str, f64); 7];

/// A reading of a context's [`Counters`] (or the difference of two).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuCounts {
    /// Command buffers submitted to the queue (one per `submit` call).
    pub submits: u64,
    /// Compute dispatches recorded (direct and indirect).
    pub dispatches: u64,
    /// Buffers created (storage, uniform, readback staging).
    pub buffers_created: u64,
    /// Bind groups created.
    pub bind_groups_created: u64,
    /// Bytes copied back to the host.
    pub bytes_read_back: u64,
    /// Waits that blocked the host until the device finished its work.
    pub blocking_waits: u64,
    /// Waits for an earlier submission while later ones stay queued
    /// ([`PendingRead::wait_for`]: a trainer taking the counters of the
    /// step two back, so the host stays at most that far ahead of the
    /// device); the device never runs dry for them.
    pub lagged_waits: u64,
}

impl GpuCounts {
    /// The counts between `earlier` and `self`.
    pub fn since(&self, earlier: &GpuCounts) -> GpuCounts {
        GpuCounts {
            submits: self.submits - earlier.submits,
            dispatches: self.dispatches - earlier.dispatches,
            buffers_created: self.buffers_created - earlier.buffers_created,
            bind_groups_created: self.bind_groups_created - earlier.bind_groups_created,
            bytes_read_back: self.bytes_read_back - earlier.bytes_read_back,
            blocking_waits: self.blocking_waits - earlier.blocking_waits,
            lagged_waits: self.lagged_waits - earlier.lagged_waits,
        }
    }

    /// Each count divided by `steps`, in the order of the fields: submits,
    /// dispatches, buffers created, bind groups created, bytes read back,
    /// blocking and lagged waits (for a bench's `per_step`).
    pub fn per(&self, steps: u64) -> PerStepCounts {
        let n = steps.max(1) as f64;
        [
            ("submits", self.submits as f64 / n),
            ("dispatches", self.dispatches as f64 / n),
            ("buffers_created", self.buffers_created as f64 / n),
            ("bind_groups_created", self.bind_groups_created as f64 / n),
            ("bytes_read_back", self.bytes_read_back as f64 / n),
            ("blocking_waits", self.blocking_waits as f64 / n),
            ("lagged_waits", self.lagged_waits as f64 / n),
        ]
    }
}

fn summary(a: &wgpu::Adapter) -> AdapterSummary {
    let info = a.get_info();
    AdapterSummary {
        is_software: info.device_type == wgpu::DeviceType::Cpu,
        name: info.name,
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
    }
}

/// The best adapter `policy` allows among `all` (those wgpu sees, after
/// `WGPU_BACKEND`), keeping those whose name contains `WGPU_ADAPTER_NAME`
/// (case-insensitive): discrete, then integrated, virtual, other, CPU.
/// The error lists what was seen and why none was taken.
pub fn pick_adapter(all: Vec<wgpu::Adapter>, policy: AdapterPolicy) -> Result<wgpu::Adapter> {
    let wanted = std::env::var("WGPU_ADAPTER_NAME").ok().map(|s| s.to_lowercase());
    let seen: Vec<String> = all.iter().map(|a| summary(a).name).collect();
    let mut candidates: Vec<wgpu::Adapter> = all
        .into_iter()
        .filter(|a| wanted.as_ref().is_none_or(|w| a.get_info().name.to_lowercase().contains(w)))
        .filter(|a| policy == AdapterPolicy::AllowSoftware || a.get_info().device_type != wgpu::DeviceType::Cpu)
        .collect();
    candidates.sort_by_key(|a| rank(a.get_info().device_type));
    if let Some(adapter) = candidates.into_iter().next() {
        return Ok(adapter);
    }
    let mut why = if seen.is_empty() {
        "wgpu found no adapter (WGPU_BACKEND may exclude them)".to_string()
    } else {
        format!("wgpu sees {seen:?}")
    };
    if let Some(w) = &wanted {
        why += &format!(", none matching WGPU_ADAPTER_NAME={w:?}");
    }
    if policy == AdapterPolicy::HardwareOnly {
        why += ", and software adapters are only used when asked for (--device gpu) or with NGP_REQUIRE_GPU=1";
    }
    Err(GpuError::NoAdapter(why))
}

/// The device ngp asks `adapter` for: every optional feature ngp uses that
/// the adapter offers, and the adapter's own limits (a viewer creating the
/// device it shares with ngp asks for the same).
pub fn device_descriptor(adapter: &wgpu::Adapter) -> wgpu::DeviceDescriptor<'static> {
    wgpu::DeviceDescriptor {
        label: Some("ngp"),
        required_features: adapter.features() & GpuFeatures::wanted(),
        required_limits: adapter.limits(),
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    }
}

/// Preference order of device types (lower is better).
fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Turns off Mesa's implicit Vulkan layer `VK_LAYER_MESA_device_select`
/// (sets `NODEVICE_SELECT=1` unless the environment already says): on a
/// machine without a display it prints `error: XDG_RUNTIME_DIR is invalid
/// or not set in the environment.` each time an instance is created, and
/// ngp ranks the adapters itself, so the layer's ordering is not needed.
///
/// # Safety
/// Sets an environment variable: call it at start-up, before any other
/// thread exists (as `ngp` and `ngp-viewer` do first thing in `main`).
pub unsafe fn quiet_vulkan_layers() {
    if std::env::var_os("NODEVICE_SELECT").is_none() {
        // SAFETY: the caller guarantees no other thread reads the environment now.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

impl GpuContext {
    /// Picks the best adapter allowed by `policy` among those wgpu sees
    /// (filtered by `WGPU_BACKEND` and `WGPU_ADAPTER_NAME`) and creates a
    /// device with every optional feature ngp uses that the adapter offers,
    /// and the adapter's own limits.
    pub fn new(policy: AdapterPolicy) -> Result<Self> {
        let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let all = pollster::block_on(instance.enumerate_adapters(backends));
        Self::from_adapter(pick_adapter(all, policy)?)
    }

    /// Creates the device on a chosen adapter.
    pub fn from_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let (device, queue) = pollster::block_on(adapter.request_device(&device_descriptor(&adapter)))
            .map_err(|source| GpuError::RequestDevice { adapter: adapter.get_info().name, source })?;
        let ctx = Self::from_device(adapter, device, queue);
        tracing::info!("GPU adapter: {} ({}, {})", ctx.info.name, ctx.info.backend, ctx.info.device_type);
        Ok(ctx)
    }

    /// Wraps a device created elsewhere (a viewer's), so both share it. The
    /// kernels use whichever optional features that device has on.
    pub fn from_device(adapter: wgpu::Adapter, device: wgpu::Device, queue: wgpu::Queue) -> Self {
        let features = GpuFeatures::of(device.features());
        let limits = device.limits();
        Self { info: summary(&adapter), adapter, device, queue, features, limits, counters: Default::default() }
    }

    /// The work asked of the device so far (see [`Counters`]).
    pub fn counts(&self) -> GpuCounts {
        self.counters.snapshot()
    }

    /// Submits command buffers (counted: one submission per call).
    pub fn submit<I: IntoIterator<Item = wgpu::CommandBuffer>>(&self, commands: I) -> wgpu::SubmissionIndex {
        self.counters.submits.fetch_add(1, Relaxed);
        self.queue.submit(commands)
    }

    /// Creates a buffer (counted).
    pub fn create_buffer(&self, desc: &wgpu::BufferDescriptor) -> wgpu::Buffer {
        self.counters.buffer_created();
        self.device.create_buffer(desc)
    }

    /// Creates a bind group (counted).
    pub fn create_bind_group(&self, desc: &wgpu::BindGroupDescriptor) -> wgpu::BindGroup {
        self.counters.bind_group_created();
        self.device.create_bind_group(desc)
    }

    /// One line naming the adapter and the features in use.
    pub fn describe(&self) -> String {
        let f = self.features;
        format!(
            "{} ({}, {}{}; float atomics {}, f16 {}, subgroups {}; max storage binding {} MiB)",
            self.info.name,
            self.info.backend,
            self.info.device_type,
            if self.info.is_software { ", software" } else { "" },
            if f.float_atomics { "yes" } else { "no" },
            if f.f16 { "yes" } else { "no" },
            if f.subgroup { "yes" } else { "no" },
            self.limits.max_storage_buffer_binding_size >> 20
        )
    }

    /// Refuses a storage binding of `bytes` above the adapter's limit.
    pub fn check_binding(&self, what: &str, bytes: u64) -> Result<()> {
        let limit = self.binding_limit();
        if bytes > limit {
            return Err(GpuError::BufferTooLarge { what: what.into(), bytes, limit });
        }
        Ok(())
    }

    /// The most bytes one storage binding may hold.
    pub fn binding_limit(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// Refuses a kernel whose workgroup memory exceeds the adapter's limit.
    pub fn check_workgroup_memory(&self, kernel: &str, bytes: u64) -> Result<()> {
        let limit = self.limits.max_compute_workgroup_storage_size as u64;
        if bytes > limit {
            return Err(GpuError::WorkgroupMemory { kernel: kernel.into(), bytes, limit });
        }
        Ok(())
    }

    fn usage() -> wgpu::BufferUsages {
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST
    }

    /// A storage buffer holding `data` (an empty slice gets one element, as
    /// wgpu forbids empty bindings).
    pub fn upload<T: bytemuck::Pod>(&self, what: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let size = (bytes.len() as u64).max(4).next_multiple_of(4);
        self.check_binding(what, size)?;
        let buf = self.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage: Self::usage(),
            mapped_at_creation: true,
        });
        let mut padded = bytes.to_vec();
        padded.resize(size as usize, 0);
        buf.slice(..).get_mapped_range_mut().expect("mapped at creation").copy_from_slice(&padded);
        buf.unmap();
        Ok(buf)
    }

    /// A storage buffer of `n` 32-bit words, each set to `word` (NaN bits
    /// for poisoned outputs, 0 for accumulators).
    pub fn filled(&self, what: &str, n: usize, word: u32) -> Result<wgpu::Buffer> {
        self.upload(what, &vec![word; n.max(1)])
    }

    /// A storage buffer of `n` f32 set to NaN, so a value the kernel forgot
    /// to write shows.
    pub fn poisoned(&self, what: &str, n: usize) -> Result<wgpu::Buffer> {
        self.filled(what, n, f32::NAN.to_bits())
    }

    /// A storage buffer of `n` zeros.
    pub fn zeros(&self, what: &str, n: usize) -> Result<wgpu::Buffer> {
        self.filled(what, n, 0)
    }

    /// A uniform buffer holding `value`.
    pub fn uniform<T: bytemuck::Pod>(&self, what: &str, value: &T) -> wgpu::Buffer {
        let bytes = bytemuck::bytes_of(value);
        let size = (bytes.len() as u64).next_multiple_of(16);
        let buf = self.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: true,
        });
        let mut padded = bytes.to_vec();
        padded.resize(size as usize, 0);
        buf.slice(..).get_mapped_range_mut().expect("mapped at creation").copy_from_slice(&padded);
        buf.unmap();
        buf
    }

    /// Reads `n` elements of `T` from the start of `buf` (blocking).
    pub fn read<T: bytemuck::Pod>(&self, what: &str, buf: &wgpu::Buffer, n: usize) -> Result<Vec<T>> {
        let bytes = (n * std::mem::size_of::<T>()) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.staging(what, bytes as usize);
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buf, 0, &staging, 0, staging.size());
        self.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        let fail = |message: String| GpuError::Readback { what: what.into(), message };
        self.counters.blocking_waits.fetch_add(1, Relaxed);
        self.counters.bytes_read_back.fetch_add(bytes, Relaxed);
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| fail(e.to_string()))?;
        rx.recv().map_err(|e| fail(e.to_string()))?.map_err(|e| fail(e.to_string()))?;
        let view = staging.get_mapped_range(..).map_err(|e| fail(e.to_string()))?;
        let out = bytemuck::cast_slice::<u8, T>(&view[..bytes as usize]).to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }

    /// Starts reading the first `n` elements of `buf` without waiting: the
    /// copy is submitted now (after all work submitted so far) and mapped
    /// when the device gets there; see [`PendingRead`].
    pub fn read_async<T: bytemuck::Pod>(&self, what: &str, buf: &wgpu::Buffer, n: usize) -> PendingRead {
        self.read_async_parts::<T>(what, &[(buf, n)])
    }

    /// As [`GpuContext::read_async`] for the first `n` elements of each of
    /// several buffers, one after another in one read.
    pub fn read_async_parts<T: bytemuck::Pod>(&self, what: &str, parts: &[(&wgpu::Buffer, usize)]) -> PendingRead {
        let size = std::mem::size_of::<T>();
        let total: usize = parts.iter().map(|&(_, n)| n).sum();
        let staging = self.staging(what, total * size);
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut at = 0u64;
        for &(b, n) in parts {
            enc.copy_buffer_to_buffer(b, 0, &staging, at, (n * size) as u64);
            at += (n * size) as u64;
        }
        self.submit([enc.finish()]);
        self.map_read::<T>(what, &staging, total)
    }

    /// A buffer the host can map to read `bytes` bytes that work copies
    /// into (see [`GpuContext::map_read`]); kept and reused, a step's
    /// readback creates nothing.
    pub fn staging(&self, what: &str, bytes: usize) -> wgpu::Buffer {
        self.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size: (bytes as u64).max(4).next_multiple_of(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Starts mapping the first `n` elements of `staging` (from
    /// [`GpuContext::staging`]) once the work submitted so far is done,
    /// without waiting. Nothing may copy into `staging` until the read is
    /// taken (which unmaps it).
    pub fn map_read<T: bytemuck::Pod>(&self, what: &str, staging: &wgpu::Buffer, n: usize) -> PendingRead {
        let state = std::sync::Arc::new(std::sync::Mutex::new(None));
        let s2 = state.clone();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            *s2.lock().expect("readback state") = Some(r.map_err(|e| e.to_string()));
        });
        let bytes = n * std::mem::size_of::<T>();
        PendingRead { what: what.into(), staging: staging.clone(), bytes, state, counters: self.counters.clone() }
    }

    /// Writes `data` at the start of `buf`.
    pub fn write<T: bytemuck::Pod>(&self, buf: &wgpu::Buffer, data: &[T]) {
        self.queue.write_buffer(buf, 0, bytemuck::cast_slice(data));
    }

    /// Waits for all submitted work (a blocking wait, counted).
    pub fn wait(&self) -> Result<()> {
        self.counters.blocking_waits.fetch_add(1, Relaxed);
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Readback { what: "device".into(), message: e.to_string() })
    }
}

/// A readback in flight (from [`GpuContext::read_async`]).
pub struct PendingRead {
    what: String,
    staging: wgpu::Buffer,
    bytes: usize,
    state: std::sync::Arc<std::sync::Mutex<Option<std::result::Result<(), String>>>>,
    counters: std::sync::Arc<Counters>,
}

impl PendingRead {
    fn take<T: bytemuck::Pod>(&self) -> Result<Option<Vec<T>>> {
        let fail = |message: String| GpuError::Readback { what: self.what.clone(), message };
        match self.state.lock().expect("readback state").take() {
            None => Ok(None),
            Some(Err(e)) => Err(fail(e)),
            Some(Ok(())) => {
                let view = self.staging.get_mapped_range(..).map_err(|e| fail(e.to_string()))?;
                let out = bytemuck::cast_slice::<u8, T>(&view[..self.bytes]).to_vec();
                drop(view);
                self.staging.unmap();
                self.counters.bytes_read_back.fetch_add(self.bytes as u64, Relaxed);
                Ok(Some(out))
            }
        }
    }

    /// The data if the device has got there (checks without blocking).
    pub fn try_read<T: bytemuck::Pod>(&self, ctx: &GpuContext) -> Result<Option<Vec<T>>> {
        let _ = ctx.device.poll(wgpu::PollType::Poll);
        self.take()
    }

    /// The data of a read started before `submission` was submitted:
    /// taken when it has arrived, else waited for until the device has
    /// finished `submission` (not the work submitted after it; counted
    /// as a lagged wait).
    pub fn wait_for<T: bytemuck::Pod>(&self, ctx: &GpuContext, submission: wgpu::SubmissionIndex) -> Result<Vec<T>> {
        if let Some(v) = self.try_read(ctx)? {
            return Ok(v);
        }
        ctx.counters.lagged_waits.fetch_add(1, Relaxed);
        let wait = wgpu::PollType::Wait { submission_index: Some(submission), timeout: None };
        ctx.device.poll(wait).map_err(|e| GpuError::Readback { what: self.what.clone(), message: e.to_string() })?;
        match self.take()? {
            Some(v) => Ok(v),
            None => self.wait(ctx),
        }
    }

    /// Waits for the data.
    pub fn wait<T: bytemuck::Pod>(&self, ctx: &GpuContext) -> Result<Vec<T>> {
        loop {
            ctx.wait()?;
            if let Some(v) = self.take()? {
                return Ok(v);
            }
        }
    }
}

/// The work of `steps` calls of `step` (a trainer's step: recorded and
/// submitted), per call: the difference of the context's counts around
/// them, divided by `steps`. Waiting for the device afterwards is not
/// part of it.
pub fn per_step_counts<E>(
    ctx: &GpuContext,
    steps: u32,
    mut step: impl FnMut() -> std::result::Result<(), E>,
) -> std::result::Result<PerStepCounts, E> {
    let before = ctx.counts();
    for _ in 0..steps {
        step()?;
    }
    Ok(ctx.counts().since(&before).per(steps as u64))
}

/// Sums of the (loss, squared error) pairs the loss kernels write per workgroup.
pub fn sum_pairs(partials: &[f32]) -> (f64, f64) {
    partials.chunks(2).fold((0f64, 0f64), |(a, b), c| (a + c[0] as f64, b + c[1] as f64))
}

/// The shared device of a test, held by one test at a time: tests of one
/// process that shared the device's queue at once would wait on each
/// other's submissions (a software adapter runs them on the same cores).
pub struct TestContext {
    ctx: GpuContext,
    _turn: std::sync::MutexGuard<'static, ()>,
}

impl std::ops::Deref for TestContext {
    type Target = GpuContext;
    fn deref(&self) -> &GpuContext {
        &self.ctx
    }
}

/// The context GPU tests run on: any adapter, software included, one test
/// at a time ([`TestContext`]). Returns `None` (after saying so) when there
/// is none, and panics instead when `NGP_REQUIRE_GPU=1`, so CI fails rather
/// than skips.
pub fn test_context() -> Option<TestContext> {
    static CTX: std::sync::OnceLock<Option<GpuContext>> = std::sync::OnceLock::new();
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let ctx = CTX
        .get_or_init(|| match GpuContext::new(AdapterPolicy::AllowSoftware) {
            Ok(c) => Some(c),
            Err(e) => {
                assert!(!require_gpu(), "NGP_REQUIRE_GPU=1 but no GPU context: {e}");
                eprintln!("skipping GPU test: {e}");
                None
            }
        })
        .clone()?;
    // A test that failed while holding its turn poisons the lock; the next one still runs.
    let turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    Some(TestContext { ctx, _turn: turn })
}

/// Asserts that `steps` calls of a trainer's `step` (past its first)
/// create no buffer or bind group, never block the host on the latest
/// work (at most one lagged wait a step: a NeRF trainer taking the
/// counters of the step two back) and submit once each; returns the counts.
#[cfg(test)]
pub(crate) fn assert_steps_create_nothing(
    ctx: &GpuContext,
    steps: u64,
    mut step: impl FnMut() -> Result<()>,
) -> GpuCounts {
    let before = ctx.counts();
    for _ in 0..steps {
        step().unwrap();
    }
    let c = ctx.counts().since(&before);
    eprintln!("{steps} steps: {c:?}");
    assert_eq!((c.buffers_created, c.bind_groups_created, c.blocking_waits), (0, 0, 0), "{c:?}");
    assert_eq!(c.submits, steps, "{c:?}");
    assert!(c.lagged_waits <= steps, "{c:?}");
    c
}
