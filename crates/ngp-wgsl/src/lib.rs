//! # ngp-wgsl
//!
//! The GPU backend of ngp: WGSL compute kernels on wgpu, each with a typed
//! wrapper and a parity test against the CPU path (`ngp-core`, the oracle).
//!
//! - [`context`]: the device ([`GpuContext`]: adapter choice honouring
//!   `WGPU_BACKEND` and `WGPU_ADAPTER_NAME`, optional features, limits,
//!   buffer helpers); it can wrap a device created elsewhere (a viewer's);
//! - [`shaders`]: the WGSL sources and how they are composed;
//! - [`encoding`]: hash-grid encoding forward and backward;
//! - [`mlp`]: the fully fused field (encoding + MLP) forward and backward;
//! - [`nerf`]: the fused NeRF field (grid, density MLP, SH, colour MLP);
//! - [`adam`]: the optimiser; [`sample`]: batch positions and f16 copies;
//! - [`composite`]: NeRF volume compositing with the loss, forward and backward;
//! - [`occupancy`]: the occupancy grid's update (decay, max, threshold, bitfield);
//! - [`proposal`]: the proposal sampler (networks, inverse-CDF samples, interlevel loss);
//! - [`image`]: the image trainer running entirely on the device;
//! - [`mesh_truth`]: a mesh's BVH and surface sampler on the device, its
//!   distance and winding-number queries; [`sdf_sample`]: SDF training
//!   batches drawn from it; [`sdf`]: the SDF trainer;
//! - [`display`]: display images on the device and their blit, for a viewer sharing the device;
//! - [`mod@bench`]: throughput of the fused field on both backends;
//! - [`bindings`]: kernel bindings checked against the shaders' reflection.

#![warn(missing_docs)]

pub mod adam;
pub mod bench;
pub mod bindings;
pub mod composite;
pub mod context;
pub mod display;
pub mod eikonal;
pub mod encoding;
pub mod error;
pub mod export;
pub mod image;
pub mod march;
pub mod mesh_truth;
pub mod mlp;
pub mod nerf;
pub mod nerf_net;
mod nerf_step;
pub mod nerf_train;
pub mod occupancy;
pub mod profile;
pub mod proposal;
pub mod sample;
pub mod sdf;
pub mod sdf_sample;
pub mod shaders;
pub mod single;

#[cfg(test)]
mod parity;
#[cfg(test)]
mod parity_crop;
#[cfg(test)]
mod parity_display;
#[cfg(test)]
mod parity_mesh;
#[cfg(test)]
mod parity_nerf;
#[cfg(test)]
mod parity_proposal;
#[cfg(test)]
mod parity_rays;
#[cfg(test)]
mod parity_sampler;
#[cfg(test)]
mod parity_single;
#[cfg(test)]
mod parity_waves;

pub use context::{
    AdapterPolicy, Counters, GpuContext, GpuCounts, GpuFeatures, device_descriptor, per_step_counts, pick_adapter,
    quiet_vulkan_layers, require_gpu, test_context,
};
pub use error::{GpuError, Result};

/// What ngp reports about an adapter.
#[derive(Clone, Debug, PartialEq)]
pub struct AdapterSummary {
    /// The adapter's name as the driver reports it (e.g. "NVIDIA H100", "llvmpipe (LLVM 17.0.6, 256 bits)").
    pub name: String,
    /// The wgpu backend it runs on, as `Debug` prints it ("Vulkan", "Metal", "Dx12", "Gl").
    pub backend: String,
    /// The device type, as `Debug` prints [`wgpu::DeviceType`] ("DiscreteGpu", "IntegratedGpu", "Cpu", ...).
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

/// Every module the wrappers compose, for representative shapes (the image
/// field, a NeRF density field, a network without hidden layers), each
/// storage type and scatter mode: what the validation test checks.
pub fn all_sources() -> Vec<(String, String)> {
    use ngp_core::config::{Activation, HashGridConfig, ImageConfig, MlpConfig};
    use shaders::{Scatter, Storage};
    let mut v = Vec::new();
    for st in [Storage::F32, Storage::F16] {
        v.push((format!("encode_fwd {st:?}"), encoding::forward_source(st)));
    }
    for sc in [Scatter::FloatAtomic, Scatter::CompareExchange] {
        v.push((format!("encode_bwd {sc:?}"), encoding::backward_source(sc)));
    }
    let img = ImageConfig::default();
    let image = ngp_core::field::ImageField::new(&img.encoding, &img.network, 3);
    let nerf = ngp_core::field::NerfField::new(&HashGridConfig::nerf(1.0));
    let flat = ngp_core::field::ImageField::new(
        &img.encoding,
        &MlpConfig { n_hidden_layers: 0, output_activation: Activation::Sigmoid, ..Default::default() },
        3,
    );
    let shapes = [
        ("image", mlp::FieldShape::new(&image.grid, &image.mlp, image.mlp_offset).expect("image shape")),
        ("nerf density", mlp::FieldShape::new(&nerf.grid, &nerf.density, nerf.density_offset).expect("nerf shape")),
        ("no hidden layer", mlp::FieldShape::new(&flat.grid, &flat.mlp, flat.mlp_offset).expect("flat shape")),
    ];
    for (name, s) in &shapes {
        for st in [Storage::F32, Storage::F16] {
            v.push((format!("mlp_fwd {name} {st:?}"), s.forward_source(st)));
        }
        for sc in [Scatter::FloatAtomic, Scatter::CompareExchange] {
            v.push((format!("mlp_bwd {name} {sc:?}"), s.backward_source(sc, shaders::DOUT_BUFFER, 64)));
            v.push((format!("mlp_bwd+image loss {name} {sc:?}"), s.backward_source(sc, shaders::LOSS_IMAGE, 32)));
        }
    }
    let sdf_cfg = ngp_core::config::SdfConfig::default();
    let sdf = ngp_core::field::ImageField::with_dims(&sdf_cfg.encoding, &sdf_cfg.network, 1, 3);
    let sdf_shape = mlp::FieldShape::new(&sdf.grid, &sdf.mlp, sdf.mlp_offset).expect("sdf shape");
    for sc in [Scatter::FloatAtomic, Scatter::CompareExchange] {
        v.push((format!("mlp_bwd+sdf loss {sc:?}"), sdf_shape.backward_source(sc, shaders::LOSS_SDF, 32)));
    }
    v.push(("adam".into(), adam::source()));
    v.push(("ema".into(), adam::ema_source()));
    v.push(("eikonal".into(), eikonal::source()));
    v.push(("bvh query".into(), mesh_truth::query_source()));
    v.push(("sdf sample".into(), sdf_sample::source()));
    v.push(("sample".into(), sample::sample_source()));
    v.push(("to_f16".into(), sample::to_f16_source()));
    v.push(("composite".into(), composite::source()));
    let ns = nerf::NerfShape::new(&nerf).expect("nerf field shape");
    for st in [Storage::F32, Storage::F16] {
        v.push((format!("nerf_fwd {st:?}"), ns.forward_source(st)));
    }
    for sc in [Scatter::FloatAtomic, Scatter::CompareExchange] {
        v.push((format!("nerf_bwd {sc:?}"), ns.backward_source(sc, 64)));
    }
    let single = ngp_core::field_single::SingleNerfField::new(&HashGridConfig::nerf(1.0));
    let ss = single::SingleShape::new(&single).expect("single network shape");
    for st in [Storage::F32, Storage::F16] {
        v.push((format!("single_fwd {st:?}"), ss.forward_source(st)));
    }
    for sc in [Scatter::FloatAtomic, Scatter::CompareExchange] {
        v.push((format!("single_bwd {sc:?}"), ss.backward_source(sc, 32)));
    }
    v.push(("occupancy".into(), occupancy::source()));
    v.push(("march".into(), march::source()));
    v.push(("proposal".into(), proposal::source()));
    v.push(("display".into(), display::display_source()));
    for srgb in [false, true] {
        v.push((format!("blit srgb target {srgb}"), display::blit_source(srgb)));
    }
    v
}

/// A Rust struct's size and `(field, offset)` list.
pub type RustLayout = (usize, Vec<(&'static str, usize)>);

/// The Rust mirrors of the WGSL uniform and storage structs: `(WGSL name,
/// (Rust size, [(field, offset)]))`, checked against naga's layout.
pub fn uniform_mirrors() -> Vec<(&'static str, RustLayout)> {
    vec![
        (
            "EncodeParams",
            rust_layout!(encoding::EncodeParams { n, dims, n_levels, features, ld_out, _pad0, _pad1, _pad2 }),
        ),
        ("Level", rust_layout!(encoding::Level { scale, resolution, entries, offset, hashed, simplex })),
        (
            "MlpParams",
            rust_layout!(mlp::MlpParams { n, pos_mode, width, height, mlp_offset, loss, loss_delta, inv_count }),
        ),
        ("AdamParams", rust_layout!(adam::AdamParams { n, n_groups, lr_net, lr_grid, beta1, beta2, epsilon, l2_reg })),
        ("Group", rust_layout!(adam::Group { start, end, is_grid, _pad })),
        ("EmaParams", rust_layout!(adam::EmaParams { n, a, b, _pad })),
        ("EikonalParams", rust_layout!(eikonal::EikonalParams { n, scale, inv_4h, to_loss })),
        ("BvhNode", rust_layout!(mesh_truth::BvhNode { lo, start, hi, count, dipole, radius, centre, _pad })),
        ("QueryParams", rust_layout!(mesh_truth::QueryParams { n, _pad0, _pad1, _pad2 })),
        (
            "SdfSampleParams",
            rust_layout!(sdf_sample::SdfSampleParams { n, seed, step, probes, region_lo, n_tris, region_size, _pad }),
        ),
        ("ProposalParams", rust_layout!(proposal::ProposalParams { n, n_prev, n1, level, mix, scale, _pad0, _pad1 })),
        ("SampleParams", rust_layout!(sample::SampleParams { n_values, seed, step, _pad })),
        ("ConvertParams", rust_layout!(sample::ConvertParams { n, _pad0, _pad1, _pad2 })),
        ("AccelParams", rust_layout!(occupancy::AccelParams { level, cascades, _pad0, _pad1 })),
        (
            "OccParams",
            rust_layout!(occupancy::OccParams {
                n_cells,
                n_samples,
                cells_per_cascade,
                n_partials,
                decay,
                min_step,
                sigma_stride,
                sigma_offset,
                log_density,
                _pad0,
                _pad1,
                _pad2
            }),
        ),
        (
            "MarchParams",
            rust_layout!(march::MarchParams {
                n_rays,
                seed,
                step,
                n_frames,
                capacity,
                cascades,
                max_samples,
                mode,
                aabb_lo,
                aabb_hi,
                cone_angle,
                max_step,
                min_step,
                has_alpha,
                uniform_n,
                bwd_wg,
                bg_r,
                bg_g,
                bg_b,
                jitter,
                min_t,
                dens_stride,
                contract,
                proposal_n,
                wave,
                waves,
                n_waves,
                blocks,
                crop
            }),
        ),
        (
            "CellParams",
            rust_layout!(march::CellParams {
                n_per_cascade,
                n_uniform,
                cascades,
                all_cells,
                seed,
                update,
                aabb_lo,
                aabb_hi,
                first,
                count,
                _pad1,
                _pad2
            }),
        ),
        (
            "MarchInfo",
            rust_layout!(march::MarchInfo {
                fwd_x,
                fwd_y,
                fwd_z,
                _pad0,
                bwd_x,
                bwd_y,
                bwd_z,
                _pad1,
                kept,
                marched,
                kept_rays,
                base,
                kept_lo,
                kept_hi,
                marched_lo,
                marched_hi
            }),
        ),
        (
            "DisplayParams",
            rust_layout!(display::DisplayParams { n, first, width, height, mode, depth_scale, _pad0, _pad1 }),
        ),
        (
            "CompositeParams",
            rust_layout!(composite::CompositeParams {
                n_rays,
                loss,
                loss_delta,
                inv_count,
                min_transmittance,
                backward,
                wave,
                distortion
            }),
        ),
    ]
}

#[cfg(test)]
mod tests {
    #[test]
    fn adapter_listing_does_not_panic() {
        // Without a GPU the list may be empty; with NGP_REQUIRE_GPU=1 there must be one.
        let list = super::adapters();
        if super::require_gpu() {
            assert!(!list.is_empty(), "NGP_REQUIRE_GPU=1 but wgpu found no adapter");
        } else if list.is_empty() {
            eprintln!("skipping: no GPU adapter found");
        }
        for a in &list {
            assert!(!a.name.is_empty());
        }
    }
}
