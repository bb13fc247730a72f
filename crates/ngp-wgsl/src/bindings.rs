//! Kernel bindings checked against the shader: each entry point's
//! bindings come from naga's reflection of its module (group, binding,
//! variable name, address space, the least size its type needs), and a
//! bind group is built only from buffers that match them. A binding is
//! named by the shader's variable name (`("ray_geo", &b.ray_geo)`) or by
//! its number; a name or number the entry point does not use, a binding
//! given twice or left out, a uniform given a buffer without uniform usage
//! (or a storage binding one without storage usage), and a buffer smaller
//! than its type are errors naming the kernel and the variable, returned
//! when the bind group is built (never a wgpu validation panic).

use crate::error::{GpuError, Result};

/// One binding an entry point uses, as the shader declares it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BindingInfo {
    /// Its bind group.
    pub group: u32,
    /// Its binding number in the group.
    pub binding: u32,
    /// The shader's variable name.
    pub name: String,
    /// A uniform (else a storage buffer).
    pub uniform: bool,
    /// Whether a storage binding is read-only.
    pub read_only: bool,
    /// The least buffer size its type needs, in bytes (a runtime-sized
    /// array counts one element).
    pub min_size: u64,
}

/// The bindings the entry point `entry` of `module` uses (`info`: the
/// module's validation), ordered by group and binding.
pub fn reflect(module: &naga::Module, info: &naga::valid::ModuleInfo, entry: &str) -> Option<Vec<BindingInfo>> {
    let index = module.entry_points.iter().position(|e| e.name == entry)?;
    let uses = info.get_entry_point(index);
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).ok()?;
    let mut out: Vec<BindingInfo> = module
        .global_variables
        .iter()
        .filter(|(h, _)| !uses[*h].is_empty())
        .filter_map(|(_, g)| {
            let rb = g.binding.as_ref()?;
            let (uniform, read_only) = match g.space {
                naga::AddressSpace::Uniform => (true, true),
                naga::AddressSpace::Storage { access } => (false, !access.contains(naga::StorageAccess::STORE)),
                _ => return None,
            };
            Some(BindingInfo {
                group: rb.group,
                binding: rb.binding,
                name: g.name.clone().unwrap_or_default(),
                uniform,
                read_only,
                min_size: layouter[g.ty].size as u64,
            })
        })
        .collect();
    out.sort_by_key(|b| (b.group, b.binding));
    Some(out)
}

/// How a bind-group entry names its binding: the shader's variable name
/// or the binding number.
pub trait Slot: Copy + std::fmt::Debug {
    /// The binding of `group` this names, among `layout`.
    fn find<'a>(&self, layout: &'a [BindingInfo], group: u32) -> Option<&'a BindingInfo>;
}

impl Slot for u32 {
    fn find<'a>(&self, layout: &'a [BindingInfo], group: u32) -> Option<&'a BindingInfo> {
        layout.iter().find(|b| b.group == group && b.binding == *self)
    }
}

impl Slot for &str {
    fn find<'a>(&self, layout: &'a [BindingInfo], group: u32) -> Option<&'a BindingInfo> {
        layout.iter().find(|b| b.group == group && b.name == *self)
    }
}

/// The `(binding number, buffer)` entries of bind group `group` of
/// `kernel` from `entries`, each checked against `layout` (see the module
/// docs); every binding of the group that the entry point uses must be
/// given exactly once.
pub fn resolve<'b, K: Slot>(
    kernel: &str,
    layout: &[BindingInfo],
    group: u32,
    entries: &[(K, &'b wgpu::Buffer)],
) -> Result<Vec<(u32, &'b wgpu::Buffer)>> {
    let err = |message: String| GpuError::Shader { name: kernel.into(), message };
    let mut out: Vec<(u32, &wgpu::Buffer)> = Vec::with_capacity(entries.len());
    for (slot, buf) in entries {
        let b = slot
            .find(layout, group)
            .ok_or_else(|| err(format!("{slot:?} is not a binding of group {group} that the entry point uses")))?;
        if out.iter().any(|(n, _)| *n == b.binding) {
            return Err(err(format!("binding {} ({}) given twice", b.binding, b.name)));
        }
        let usage = if b.uniform { wgpu::BufferUsages::UNIFORM } else { wgpu::BufferUsages::STORAGE };
        if !buf.usage().contains(usage) {
            return Err(err(format!("{} is a {} binding: the buffer lacks {usage:?} usage", b.name, kind(b))));
        }
        if buf.size() < b.min_size {
            return Err(err(format!("{}: a buffer of {} bytes, its type needs {}", b.name, buf.size(), b.min_size)));
        }
        out.push((b.binding, *buf));
    }
    if let Some(missing) = layout.iter().find(|b| b.group == group && !out.iter().any(|(n, _)| *n == b.binding)) {
        return Err(err(format!("binding {} ({}) of group {group} not given", missing.binding, missing.name)));
    }
    Ok(out)
}

fn kind(b: &BindingInfo) -> &'static str {
    match (b.uniform, b.read_only) {
        (true, _) => "uniform",
        (false, true) => "read-only storage",
        (false, false) => "read-write storage",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::context::test_context;
    use crate::shaders::{Kernel, Launch, all_capabilities, validate_with_info};

    const SRC: &str = "
struct P { n: u32, scale: f32, _a: u32, _b: u32 }
struct Info { count: u32, items: array<u32> }
@group(0) @binding(0) var<uniform> prm: P;
@group(0) @binding(2) var<storage, read> xs: array<f32>;
@group(0) @binding(3) var<storage, read_write> info: Info;
@group(0) @binding(4) var<storage, read_write> unused: array<f32>;
@group(1) @binding(0) var<storage, read_write> ys: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x < prm.n { ys[id.x] = xs[id.x] * prm.scale + f32(info.items[0]); info.count = 1u; }
}";

    #[test]
    fn reflection_lists_the_bindings_the_entry_point_uses() {
        let (m, info) = validate_with_info("t", SRC, all_capabilities()).unwrap();
        let b = reflect(&m, &info, "main").unwrap();
        let got: Vec<(u32, u32, &str, bool, bool, u64)> =
            b.iter().map(|b| (b.group, b.binding, b.name.as_str(), b.uniform, b.read_only, b.min_size)).collect();
        assert_eq!(
            got,
            [
                (0, 0, "prm", true, true, 16),
                (0, 2, "xs", false, true, 4),
                (0, 3, "info", false, false, 8),
                (1, 0, "ys", false, false, 4)
            ]
        );
        assert!(reflect(&m, &info, "nope").is_none());
    }

    /// Every way a bind group can disagree with the shader is an error
    /// naming the kernel and the variable, before wgpu sees it.
    #[test]
    fn bind_groups_are_checked_against_the_shader() {
        let Some(ctx) = test_context() else { return };
        let k = Kernel::new(&ctx, "checked", SRC, 64).unwrap();
        let u = ctx.uniform("p", &[1u32, 0, 0, 0]);
        let (xs, info, ys) = (ctx.zeros("xs", 8).unwrap(), ctx.zeros("info", 4).unwrap(), ctx.zeros("ys", 8).unwrap());
        let staging = ctx.staging("s", 64);
        let ok =
            k.bound_groups(&ctx, &[&[("prm", &u), ("xs", &xs), ("info", &info)], &[("ys", &ys)]], Launch::Threads(8));
        assert!(ok.is_ok(), "{:?}", ok.err());
        // By number, as the older call sites do.
        assert!(k.bind(&ctx, 0, &[(0, &u), (2, &xs), (3, &info)]).is_ok());
        let err = |entries: &[(&str, &wgpu::Buffer)]| k.bind(&ctx, 0, entries).unwrap_err().to_string();
        let cases = [
            (err(&[("prm", &u), ("xs", &xs), ("info", &info), ("unused", &ys)]), "\"unused\" is not a binding"),
            (err(&[("prm", &u), ("xs", &xs), ("inf", &info)]), "\"inf\" is not a binding"),
            (err(&[("prm", &u), ("xs", &xs)]), "binding 3 (info) of group 0 not given"),
            (err(&[("prm", &u), ("xs", &xs), ("xs", &xs), ("info", &info)]), "binding 2 (xs) given twice"),
            (err(&[("prm", &xs), ("xs", &xs), ("info", &info)]), "prm is a uniform binding"),
            (err(&[("prm", &u), ("xs", &staging), ("info", &info)]), "xs is a read-only storage binding"),
            (err(&[("prm", &u), ("xs", &xs), ("info", &ctx.zeros("small", 1).unwrap())]), "info: a buffer of 4 bytes"),
        ];
        for (e, want) in cases {
            assert!(e.contains("checked") && e.contains(want), "{e:?} should say {want:?}");
        }
    }
}
