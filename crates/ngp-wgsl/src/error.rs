//! Errors of the GPU backend: each names the adapter limit or feature at fault.

/// What can go wrong on the GPU path.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no usable GPU adapter: {0}")]
    NoAdapter(String),
    #[error("adapter {adapter:?} refused to create a device: {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },
    #[error(
        "{what} needs {bytes} bytes in one storage binding, above the adapter's \
         max_storage_buffer_binding_size of {limit} bytes"
    )]
    BufferTooLarge { what: String, bytes: u64, limit: u64 },
    #[error(
        "kernel {kernel} needs {bytes} bytes of workgroup memory, above the adapter's \
         max_compute_workgroup_storage_size of {limit} bytes"
    )]
    WorkgroupMemory { kernel: String, bytes: u64, limit: u64 },
    #[error("kernel {kernel} needs the adapter feature {feature}, which {adapter:?} does not offer")]
    MissingFeature { kernel: String, feature: &'static str, adapter: String },
    #[error("shader {name} does not compile: {message}")]
    Shader { name: String, message: String },
    #[error("unsupported on the GPU path: {0}")]
    Unsupported(String),
    #[error("reading back {what} from the GPU failed: {message}")]
    Readback { what: String, message: String },
    #[error(transparent)]
    Core(#[from] ngp_core::NgpError),
    #[error(transparent)]
    Diverged(#[from] ngp_core::train::Diverged),
}

pub type Result<T, E = GpuError> = std::result::Result<T, E>;
