//! # ngp-wgsl
//!
//! The GPU backend of ngp: WGSL compute kernels on wgpu. This first version
//! holds device discovery (honouring `WGPU_BACKEND` and `WGPU_ADAPTER_NAME`);
//! the kernels arrive with the GPU issue.

/// What ngp reports about an adapter.
#[derive(Clone, Debug, PartialEq)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    /// CPU (software) adapters such as lavapipe.
    pub is_software: bool,
}

/// The adapters wgpu can see, filtered by `WGPU_BACKEND` (through wgpu) and
/// by `WGPU_ADAPTER_NAME` (a case-insensitive substring of the name).
pub fn adapters() -> Vec<AdapterSummary> {
    let desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    let backends = desc.backends;
    let instance = wgpu::Instance::new(desc);
    let wanted = std::env::var("WGPU_ADAPTER_NAME").ok().map(|s| s.to_lowercase());
    pollster::block_on(instance.enumerate_adapters(backends))
        .into_iter()
        .map(|a| {
            let info = a.get_info();
            AdapterSummary {
                is_software: info.device_type == wgpu::DeviceType::Cpu,
                name: info.name,
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
            }
        })
        .filter(|a| wanted.as_ref().is_none_or(|w| a.name.to_lowercase().contains(w)))
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn adapter_listing_does_not_panic() {
        // Without a GPU the list may be empty; with NGP_REQUIRE_GPU=1 there must be one.
        let list = super::adapters();
        if std::env::var("NGP_REQUIRE_GPU").as_deref() == Ok("1") {
            assert!(!list.is_empty(), "NGP_REQUIRE_GPU=1 but wgpu found no adapter");
        } else if list.is_empty() {
            eprintln!("skipping: no GPU adapter found");
        }
        for a in &list {
            assert!(!a.name.is_empty());
        }
    }
}
