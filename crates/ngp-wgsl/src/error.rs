//! Errors of the GPU backend: each names the adapter limit or feature at fault.

/// What can go wrong on the GPU path.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter passed the selection (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, the software policy); the string says
    /// which adapters were seen and why none was taken.
    #[error("no usable GPU adapter: {0}")]
    NoAdapter(String),
    /// The chosen adapter refused the device ngp asked for (its features and limits).
    #[error("adapter {adapter:?} refused to create a device: {source}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// wgpu's reason for the refusal.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// A buffer needs a larger storage binding than the adapter allows.
    #[error(
        "{what} needs {bytes} bytes in one storage binding, above the adapter's \
         max_storage_buffer_binding_size of {limit} bytes"
    )]
    BufferTooLarge {
        /// The buffer at fault (e.g. "training image 3").
        what: String,
        /// The size the binding would need, in bytes.
        bytes: u64,
        /// The adapter's `max_storage_buffer_binding_size`, in bytes.
        limit: u64,
    },
    /// A kernel declares more workgroup memory than the adapter allows.
    #[error(
        "kernel {kernel} needs {bytes} bytes of workgroup memory, above the adapter's \
         max_compute_workgroup_storage_size of {limit} bytes"
    )]
    WorkgroupMemory {
        /// The kernel at fault.
        kernel: String,
        /// The workgroup memory the kernel declares, in bytes.
        bytes: u64,
        /// The adapter's `max_compute_workgroup_storage_size`, in bytes.
        limit: u64,
    },
    /// A kernel was asked for in a mode whose wgpu feature the device lacks (`SHADER_F16` for f16 storage,
    /// `SHADER_FLOAT32_ATOMIC` for float-atomic scatter).
    #[error("kernel {kernel} needs the adapter feature {feature}, which {adapter:?} does not offer")]
    MissingFeature {
        /// The kernel that needs the feature.
        kernel: String,
        /// The wgpu feature's name, e.g. `"SHADER_F16"`.
        feature: &'static str,
        /// The adapter's name.
        adapter: String,
    },
    /// A composed WGSL module failed naga's parse or validation, disagrees with its wrapper (workgroup size,
    /// missing entry point) or its bindings do not match the shader's reflection.
    #[error("shader {name} does not compile: {message}")]
    Shader {
        /// The kernel or module name.
        name: String,
        /// naga's diagnostic, rendered against the source, or what disagreed.
        message: String,
    },
    /// A configuration, shape or buffer size the GPU kernels do not handle (the string says which); the CPU path
    /// may still run it.
    #[error("unsupported on the GPU path: {0}")]
    Unsupported(String),
    /// Mapping a buffer for reading, or waiting on the device, failed.
    #[error("reading back {what} from the GPU failed: {message}")]
    Readback {
        /// The buffer being read back (or `"device"` for a failed poll).
        what: String,
        /// wgpu's error, as text.
        message: String,
    },
    /// An error from `ngp-core` (e.g. an invalid configuration).
    #[error(transparent)]
    Core(#[from] ngp_core::NgpError),
    /// Training stopped because a step's loss was not finite.
    #[error(transparent)]
    Diverged(#[from] ngp_core::train::Diverged),
}

/// The GPU backend's result, failing with [`GpuError`] by default.
pub type Result<T, E = GpuError> = std::result::Result<T, E>;
