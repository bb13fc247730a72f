//! CPU-GPU parity tests: every kernel against ngp-core on fresh random
//! inputs, with output buffers poisoned (NaN) first and accumulators
//! pre-filled with random values. Tolerances (stated per test):
//! f32 kernels agree with the CPU within float rounding of differently
//! ordered sums; 16-bit storage within f16 rounding (relative 2^-11 per
//! stored value).
//!
//! Every test runs on whatever adapter `test_context` finds (lavapipe in
//! CI) and skips with a message without one, unless NGP_REQUIRE_GPU=1.

use ngp_core::config::{Activation, HashGridConfig, Lattice, MlpConfig};
use ngp_core::grid::{GridGeometry, GridScratch};
use ngp_core::mlp::{Mlp, MlpScratch};
use ngp_core::rng::Pcg32;

use crate::context::{GpuContext, test_context};
use crate::encoding::{EncodeBackward, EncodeForward, GpuEncoding};
use crate::error::GpuError;
use crate::mlp::{FieldBackward, FieldForward, FieldShape, GpuField, Points};
use crate::shaders::{self, Scatter, Storage};

pub(crate) fn grid_cfg(levels: u32, log2_t: u32, n_min: u32, b: f32, f: u32) -> HashGridConfig {
    HashGridConfig {
        n_levels: levels,
        n_features_per_level: f,
        log2_hashmap_size: log2_t,
        base_resolution: n_min,
        per_level_scale: b,
        hashed: true,
        lattice: Lattice::Cubic,
    }
}

/// Random points in [0,1]^dims with the corners of the cube among them.
pub(crate) fn points(rng: &mut Pcg32, n: usize, dims: usize) -> Vec<f32> {
    let mut p: Vec<f32> = (0..n * dims).map(|_| rng.next_f32()).collect();
    for d in 0..dims {
        p[d] = 0.0;
        p[dims + d] = 1.0;
    }
    p
}

pub(crate) fn submit(ctx: &GpuContext, f: impl FnOnce(&mut wgpu::CommandEncoder)) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    f(&mut enc);
    ctx.submit([enc.finish()]);
}

/// Asserts |gpu - cpu| <= atol + rtol |cpu| element-wise (NaN fails).
#[track_caller]
pub(crate) fn assert_close(what: &str, gpu: &[f32], cpu: &[f32], atol: f32, rtol: f32) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    let mut worst = (0.0f32, 0usize);
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        let err = (g - c).abs();
        assert!(err <= atol + rtol * c.abs(), "{what}[{i}]: GPU {g} vs CPU {c} (tolerance {atol} + {rtol} x |CPU|)");
        if err > worst.0 {
            worst = (err, i);
        }
    }
    eprintln!("{what}: {} values, worst |diff| {:.3e} at {}", gpu.len(), worst.0, worst.1);
}

fn f16_round(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect()
}

pub(crate) fn f16_copy(ctx: &GpuContext, src: &wgpu::Buffer, n: usize) -> wgpu::Buffer {
    let conv = crate::sample::GpuToF16::new(ctx).unwrap();
    let dst = crate::sample::GpuToF16::alloc(ctx, n).unwrap();
    submit(ctx, |e| conv.convert(ctx, e, src, &dst, n).unwrap());
    dst
}

pub(crate) fn storages(ctx: &GpuContext) -> Vec<Storage> {
    if ctx.features.f16 {
        vec![Storage::F32, Storage::F16]
    } else {
        eprintln!("adapter without SHADER_F16: 16-bit storage not tested");
        vec![Storage::F32]
    }
}

pub(crate) fn scatters(ctx: &GpuContext) -> Vec<Scatter> {
    if ctx.features.float_atomics {
        vec![Scatter::FloatAtomic, Scatter::CompareExchange]
    } else {
        eprintln!("adapter without SHADER_FLOAT32_ATOMIC: only the compare-exchange scatter tested");
        vec![Scatter::CompareExchange]
    }
}

#[test]
fn context_reports_itself_and_refuses_oversized_bindings() {
    let Some(ctx) = test_context() else { return };
    eprintln!("adapter: {}", ctx.describe());
    let limit = ctx.binding_limit();
    assert!(ctx.check_binding("x", limit).is_ok());
    let e = ctx.check_binding("the hash table", limit + 4).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("max_storage_buffer_binding_size") && msg.contains(&limit.to_string()), "{msg}");
    assert!(msg.contains("the hash table"), "{msg}");
    // A grid far above the limit is refused when its kernels are built, before any allocation.
    let huge = GridGeometry::new(&grid_cfg(32, 22, 16, 2.0, 8), 3);
    assert!(huge.n_params as u64 * 4 > limit);
    match GpuEncoding::new(&ctx, &huge, Storage::F32, Scatter::Auto) {
        Err(GpuError::BufferTooLarge { bytes, limit: l, .. }) => assert!(bytes > l),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a {} byte table was accepted", huge.n_params * 4),
    }
    // Asking for a feature the adapter lacks is an error naming it.
    if !ctx.features.float_atomics {
        let g = GridGeometry::new(&grid_cfg(2, 8, 4, 2.0, 2), 2);
        let e = GpuEncoding::new(&ctx, &g, Storage::F32, Scatter::FloatAtomic).err().unwrap();
        assert!(e.to_string().contains("SHADER_FLOAT32_ATOMIC"), "{e}");
    }
}

#[test]
fn readback_of_poisoned_buffer_is_nan() {
    let Some(ctx) = test_context() else { return };
    let b = ctx.poisoned("p", 5).unwrap();
    let v: Vec<f32> = ctx.read("p", &b, 5).unwrap();
    assert!(v.iter().all(|x| x.is_nan()));
    let u = ctx.upload("u", &[1.5f32, -2.0, 3.25]).unwrap();
    assert_eq!(ctx.read::<f32>("u", &u, 3).unwrap(), vec![1.5, -2.0, 3.25]);
}

/// The grid configurations of the encoding tests: both lattices.
fn lattices(cfgs: [(usize, HashGridConfig); 3]) -> Vec<(usize, HashGridConfig)> {
    let simplex = |(d, c): &(usize, HashGridConfig)| (*d, HashGridConfig { lattice: Lattice::Simplex, ..c.clone() });
    cfgs.iter().cloned().chain(cfgs.iter().map(simplex)).collect()
}

/// Encoding forward, f32: atol 1e-5 (sums of 3 to 8 products of values in
/// [-1, 1]); 16-bit storage: against the CPU on f16-rounded tables the
/// same, against the f32 tables atol 2e-3. Cubic and simplex lattices.
#[test]
fn encoding_forward_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    for (dims, cfg) in
        lattices([(2, grid_cfg(8, 12, 8, 1.7, 2)), (3, grid_cfg(6, 14, 4, 1.9, 2)), (3, grid_cfg(3, 10, 3, 2.5, 4))])
    {
        let geom = GridGeometry::new(&cfg, dims);
        assert!(geom.levels.iter().any(|l| l.hashed) && geom.levels.iter().any(|l| !l.hashed));
        let mut rng = Pcg32::new(dims as u64 * 31 + cfg.n_levels as u64, 5);
        let params: Vec<f32> = (0..geom.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let n = 1000;
        let pos = points(&mut rng, n, dims);
        let no = geom.n_output_dims();
        let ld = no + 3; // a strided output
        for st in storages(&ctx) {
            let gpu = GpuEncoding::new(&ctx, &geom, st, Scatter::Auto).unwrap();
            let table32 = ctx.upload("params", &params).unwrap();
            let table = if st == Storage::F16 { f16_copy(&ctx, &table32, params.len()) } else { table32 };
            let pb = ctx.upload("pos", &pos).unwrap();
            let out = ctx.poisoned("enc", n * ld).unwrap();
            submit(&ctx, |e| {
                gpu.forward(&ctx, e, EncodeForward { table: &table, positions: &pb, out: &out }, n, ld).unwrap()
            });
            let g: Vec<f32> = ctx.read("enc", &out, n * ld).unwrap();
            let p_cpu = if st == Storage::F16 { f16_round(&params) } else { params.clone() };
            let mut c = vec![f32::NAN; n * ld];
            geom.forward(&p_cpu, &pos, n, &mut c, ld, &mut GridScratch::default());
            let pick = |v: &[f32]| (0..n).flat_map(|i| v[i * ld..i * ld + no].to_vec()).collect::<Vec<f32>>();
            let what = format!("encoding {dims}D F={} {:?} {st:?}", geom.features, geom.lattice);
            assert_close(&what, &pick(&g), &pick(&c), 1e-5, 1e-5);
            if st == Storage::F16 {
                let mut c32 = vec![0f32; n * ld];
                geom.forward(&params, &pos, n, &mut c32, ld, &mut GridScratch::default());
                assert_close("encoding f16 vs f32 tables", &pick(&g), &pick(&c32), 2e-3, 0.0);
            }
            // The padding columns were never written.
            assert!((0..n).all(|i| g[i * ld + no..(i + 1) * ld].iter().all(|x| x.is_nan())));
        }
    }
}

/// Encoding backward into a gradient pre-filled with random values, each
/// scatter mode: atol 1e-5 + rtol 1e-5 (atomic sums in another order).
/// Cubic and simplex lattices.
#[test]
fn encoding_backward_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    for (dims, cfg) in
        lattices([(2, grid_cfg(8, 10, 8, 1.7, 2)), (3, grid_cfg(6, 12, 4, 1.9, 2)), (3, grid_cfg(2, 8, 3, 2.0, 4))])
    {
        let geom = GridGeometry::new(&cfg, dims);
        let mut rng = Pcg32::new(100 + dims as u64, 6);
        let n = 777;
        let pos = points(&mut rng, n, dims);
        let no = geom.n_output_dims();
        let d: Vec<f32> = (0..n * no).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let g0: Vec<f32> = (0..geom.n_params).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let mut cpu = g0.clone();
        let mut s = GridScratch::default();
        let mut tmp = vec![0f32; n * no];
        geom.forward(&vec![0.0; geom.n_params], &pos, n, &mut tmp, no, &mut s);
        geom.backward(&d, no, &mut cpu, &s);
        for sc in scatters(&ctx) {
            let gpu = GpuEncoding::new(&ctx, &geom, Storage::F32, sc).unwrap();
            let pb = ctx.upload("pos", &pos).unwrap();
            let db = ctx.upload("d_enc", &d).unwrap();
            let grad = ctx.upload("grad", &g0).unwrap();
            submit(&ctx, |e| {
                gpu.backward(&ctx, e, EncodeBackward { positions: &pb, d_enc: &db, grad: &grad }, n, no).unwrap()
            });
            let g: Vec<f32> = ctx.read("grad", &grad, geom.n_params).unwrap();
            let what = format!("encoding backward {dims}D F={} {:?} {sc:?}", geom.features, geom.lattice);
            assert_close(&what, &g, &cpu, 1e-5, 1e-5);
        }
    }
}

/// The CPU oracle of a fused field: grid then MLP.
fn cpu_field(
    shape: &FieldShape,
    params: &[f32],
    pos: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>, GridScratch, MlpScratch) {
    let ne = shape.geom.n_output_dims();
    let mut enc = vec![0f32; n * ne];
    let mut gs = GridScratch::default();
    shape.geom.forward(&params[..shape.mlp_offset], pos, n, &mut enc, ne, &mut gs);
    let mut ms = MlpScratch::default();
    shape.mlp.forward(&params[shape.mlp_offset..], &enc, ne, n, &mut ms);
    (ms.output().to_vec(), enc, gs, ms)
}

fn test_shapes() -> Vec<(&'static str, FieldShape, Vec<f32>)> {
    let mk = |name, dims, g: HashGridConfig, net: MlpConfig, n_out, seed| {
        let geom = GridGeometry::new(&g, dims);
        let mlp = Mlp::new(&net, geom.n_output_dims(), n_out);
        let shape = FieldShape::new(&geom, &mlp, geom.n_params).unwrap();
        let mut rng = Pcg32::new(seed, 1);
        let mut p = vec![0f32; shape.n_params()];
        for x in &mut p[..geom.n_params] {
            *x = rng.uniform(-1.0, 1.0);
        }
        mlp.init_params(&mut p[geom.n_params..], &mut rng);
        (name, shape, p)
    };
    vec![
        ("image 64x2", mk("image 64x2", 2, grid_cfg(8, 12, 8, 1.6, 2), MlpConfig::default(), 3, 1)),
        (
            "density 3D exp",
            mk(
                "density 3D exp",
                3,
                grid_cfg(6, 12, 4, 1.8, 2),
                MlpConfig {
                    n_neurons: 32,
                    n_hidden_layers: 1,
                    output_activation: Activation::Exponential,
                    ..Default::default()
                },
                16,
                2,
            ),
        ),
        (
            "simplex 3D exp",
            mk(
                "simplex 3D exp",
                3,
                HashGridConfig { lattice: Lattice::Simplex, ..grid_cfg(6, 12, 4, 1.8, 2) },
                MlpConfig {
                    n_neurons: 32,
                    n_hidden_layers: 1,
                    output_activation: Activation::Exponential,
                    ..Default::default()
                },
                16,
                4,
            ),
        ),
        (
            "sigmoid, no hidden layer",
            mk(
                "sigmoid, no hidden layer",
                2,
                grid_cfg(4, 10, 4, 2.0, 4),
                MlpConfig {
                    n_neurons: 16,
                    n_hidden_layers: 0,
                    output_activation: Activation::Sigmoid,
                    ..Default::default()
                },
                3,
                3,
            ),
        ),
    ]
    .into_iter()
    .map(|(n, (_, s, p))| (n, s, p))
    .collect()
}

/// Fused forward, f32: atol 1e-4 + rtol 1e-4 (sums of up to 64 products in
/// another order); 16-bit storage, against the f32 CPU: atol 5e-3 + rtol 5e-3.
#[test]
fn fused_forward_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    for (name, shape, params) in test_shapes() {
        let mut rng = Pcg32::new(9, 9);
        let n = 1000; // not a multiple of the workgroup
        let pos = points(&mut rng, n, shape.geom.dims);
        let (cpu, ..) = cpu_field(&shape, &params, &pos, n);
        for st in storages(&ctx) {
            let gpu = GpuField::new(&ctx, shape.clone(), st, Scatter::Auto).unwrap();
            let p32 = ctx.upload("params", &params).unwrap();
            let pb = if st == Storage::F16 { f16_copy(&ctx, &p32, params.len()) } else { p32 };
            let posb = ctx.upload("pos", &pos).unwrap();
            let no = shape.mlp.n_out;
            let out = ctx.poisoned("out", n * no + 7).unwrap();
            submit(&ctx, |e| {
                gpu.forward(&ctx, e, FieldForward { params: &pb, positions: &posb, out: &out }, Points::Buffer(n))
                    .unwrap()
            });
            let g: Vec<f32> = ctx.read("out", &out, n * no + 7).unwrap();
            let tol = if st == Storage::F16 { 5e-3 } else { 1e-4 };
            assert_close(&format!("fused forward {name} {st:?}"), &g[..n * no], &cpu, tol, tol);
            assert!(g[n * no..].iter().all(|x| x.is_nan()), "wrote past the end");
        }
    }
}

/// Fused backward (dL/d output given), each scatter mode, into a gradient
/// pre-filled with random values: per part (grid, MLP), atol 1e-4 x the
/// part's largest |gradient| + rtol 1e-4.
#[test]
fn fused_backward_matches_cpu() {
    let Some(ctx) = test_context() else { return };
    for (name, shape, params) in test_shapes() {
        let mut rng = Pcg32::new(12, 3);
        let n = 700;
        let no = shape.mlp.n_out;
        let pos = points(&mut rng, n, shape.geom.dims);
        let d_out: Vec<f32> = (0..n * no).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let g0: Vec<f32> = (0..shape.n_params()).map(|_| rng.uniform(-0.01, 0.01)).collect();
        let (_, enc, gs, mut ms) = cpu_field(&shape, &params, &pos, n);
        let ne = shape.geom.n_output_dims();
        let mut cpu = g0.clone();
        let mut d_enc = vec![0f32; n * ne];
        let (cg, cm) = cpu.split_at_mut(shape.mlp_offset);
        shape.mlp.backward(&params[shape.mlp_offset..], &enc, ne, &d_out, cm, Some(&mut d_enc), &mut ms);
        shape.geom.backward(&d_enc, ne, cg, &gs);
        for sc in scatters(&ctx) {
            let gpu = GpuField::new(&ctx, shape.clone(), Storage::F32, sc).unwrap();
            let pb = ctx.upload("params", &params).unwrap();
            let posb = ctx.upload("pos", &pos).unwrap();
            let db = ctx.upload("d_out", &d_out).unwrap();
            let grad = ctx.upload("grad", &g0).unwrap();
            submit(&ctx, |e| {
                gpu.backward(&ctx, e, FieldBackward { params: &pb, positions: &posb, d_out: &db, grad: &grad }, n)
                    .unwrap()
            });
            let g: Vec<f32> = ctx.read("grad", &grad, shape.n_params()).unwrap();
            for (part, r) in [("grid", 0..shape.mlp_offset), ("mlp", shape.mlp_offset..shape.n_params())] {
                let scale = cpu[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
                assert!(scale > 0.0);
                assert_close(
                    &format!("fused backward {name} {sc:?} {part}"),
                    &g[r.clone()],
                    &cpu[r],
                    1e-4 * scale,
                    1e-4,
                );
            }
        }
    }
}

/// Adam, against ngp_core::adam::Adam::step on random state: a grid group
/// (sparse, with exact zeros in its gradient) and an MLP group (L2), in a
/// decayed step: rtol 1e-5 + atol 1e-7.
#[test]
fn adam_matches_cpu() {
    use ngp_core::adam::{Adam, ParamGroup};
    use ngp_core::config::AdamConfig;
    let Some(ctx) = test_context() else { return };
    let n = 70_001;
    let split = 50_000;
    let groups = vec![
        ParamGroup { name: "grid".into(), start: 0, end: split, is_grid: true },
        ParamGroup { name: "mlp".into(), start: split, end: n - 1, is_grid: false },
    ];
    let cfg = AdamConfig {
        learning_rate: 3e-3,
        grid_learning_rate: 2e-2,
        l2_reg: 1e-2,
        decay_start: 2,
        decay_interval: 3,
        decay_base: 0.5,
        ..Default::default()
    };
    let mut rng = Pcg32::new(77, 7);
    let params: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let m: Vec<f32> = (0..n).map(|_| rng.uniform(-0.1, 0.1)).collect();
    let v: Vec<f32> = (0..n).map(|_| rng.uniform(0.0, 0.01)).collect();
    let grad: Vec<f32> = (0..n).map(|i| if i % 3 == 0 { 0.0 } else { rng.uniform(-1.0, 1.0) }).collect();
    let step = 7;
    let mut adam = Adam { m: m.clone(), v: v.clone(), step, ema: Vec::new() };
    let mut cp = params.clone();
    let mut cg = grad.clone();
    adam.step(&cfg, &groups, &mut cp, &mut [&mut cg]);
    let gpu = crate::adam::GpuAdam::new(&ctx, n, &groups).unwrap();
    let (pb, mb, vb, gb) = (
        ctx.upload("p", &params).unwrap(),
        ctx.upload("m", &m).unwrap(),
        ctx.upload("v", &v).unwrap(),
        ctx.upload("g", &grad).unwrap(),
    );
    submit(&ctx, |e| {
        gpu.step(&ctx, e, &cfg, step, crate::adam::AdamBuffers { params: &pb, m: &mb, v: &vb, grad: &gb }).unwrap()
    });
    let rd = |b| ctx.read::<f32>("adam", b, n).unwrap();
    assert_close("adam params", &rd(&pb), &cp, 1e-7, 1e-5);
    assert_close("adam m", &rd(&mb), &adam.m, 1e-7, 1e-5);
    assert_close("adam v", &rd(&vb), &adam.v, 1e-9, 1e-5);
    assert_eq!(rd(&gb), cg, "gradient cleared as on the CPU (sparse grid entries stay 0)");
    // The parameter outside every group is untouched.
    assert_eq!(rd(&pb)[n - 1], params[n - 1]);
}

/// The EMA of the weights (ema.wgsl after adam.wgsl), against
/// ngp_core::adam::Adam::step with `ema_decay` over three steps from a
/// random state (the EMA not a copy of the weights, the grid sparse):
/// rtol 1e-5 + atol 1e-7. The groups cover every parameter, as the
/// trainers' do (the kernel blends all of them; the CPU's EMA, fused into
/// Adam's blocks, those of the groups).
#[test]
fn ema_matches_cpu() {
    use ngp_core::adam::{Adam, ParamGroup};
    use ngp_core::config::AdamConfig;
    let Some(ctx) = test_context() else { return };
    let (n, split) = (30_001, 20_000);
    let groups = vec![
        ParamGroup { name: "grid".into(), start: 0, end: split, is_grid: true },
        ParamGroup { name: "mlp".into(), start: split, end: n, is_grid: false },
    ];
    let cfg = AdamConfig { learning_rate: 3e-3, grid_learning_rate: 2e-2, ema_decay: 0.95, ..Default::default() };
    let mut rng = Pcg32::new(78, 8);
    let mut uniform = |n: usize, lo: f32, hi: f32| (0..n).map(|_| rng.uniform(lo, hi)).collect::<Vec<f32>>();
    let (params, m, v, ema) =
        (uniform(n, -1.0, 1.0), uniform(n, -0.1, 0.1), uniform(n, 0.0, 0.01), uniform(n, -1.0, 1.0));
    let grads: Vec<Vec<f32>> = (0..3)
        .map(|_| uniform(n, -1.0, 1.0).into_iter().enumerate().map(|(i, g)| if i % 3 == 0 { 0.0 } else { g }).collect())
        .collect();
    let step = 4;
    let mut adam = Adam { m: m.clone(), v: v.clone(), step, ema: ema.clone() };
    let mut cp = params.clone();
    for g in &grads {
        adam.step(&cfg, &groups, &mut cp, &mut [&mut g.clone()]);
    }
    let gpu = crate::adam::GpuAdam::new(&ctx, n, &groups).unwrap();
    let (pb, mb, vb) = (ctx.upload("p", &params).unwrap(), ctx.upload("m", &m).unwrap(), ctx.upload("v", &v).unwrap());
    let gema = crate::adam::GpuEma::new(&ctx, n, &pb).unwrap();
    ctx.queue.write_buffer(&gema.ema, 0, bytemuck::cast_slice(&ema));
    for (k, g) in grads.iter().enumerate() {
        let gb = ctx.upload("g", g).unwrap();
        let t = step + k as u32;
        submit(&ctx, |e| {
            gpu.step(&ctx, e, &cfg, t, crate::adam::AdamBuffers { params: &pb, m: &mb, v: &vb, grad: &gb }).unwrap();
            gema.set_step(&ctx, cfg.ema_decay, t + 1);
            crate::shaders::record(e, [gema.bound()]);
        });
    }
    let rd = |b| ctx.read::<f32>("ema", b, n).unwrap();
    assert_close("params", &rd(&pb), &cp, 1e-7, 1e-5);
    assert_close("ema", &rd(&gema.ema), &adam.ema, 1e-7, 1e-5);
    assert!(rd(&gema.ema).iter().zip(&cp).any(|(e, p)| (e - p).abs() > 1e-3), "the EMA lags the weights");
}

#[test]
fn sampler_matches_its_rust_mirror() {
    let Some(ctx) = test_context() else { return };
    let s = crate::sample::GpuSampler::new(&ctx).unwrap();
    let n = 100_003;
    let b = ctx.poisoned("values", n).unwrap();
    submit(&ctx, |e| s.fill(&ctx, e, &b, n, 1337, 42).unwrap());
    let g: Vec<f32> = ctx.read("values", &b, n).unwrap();
    for (k, x) in g.iter().enumerate() {
        assert_eq!(*x, crate::sample::uniform(1337, 42, k as u32));
        assert!((0.0..1.0).contains(x));
    }
    let mean = g.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
    assert!((mean - 0.5).abs() < 0.01, "{mean}");
    assert_ne!(crate::sample::uniform(1337, 43, 0), g[0]);
}

/// f16 copy: within one f16 rounding step (relative 2^-11, or 2^-24 for subnormals).
#[test]
fn f16_copy_rounds_each_value() {
    let Some(ctx) = test_context() else { return };
    if !ctx.features.f16 {
        eprintln!("adapter without SHADER_F16: skipping the f16 copy test");
        return;
    }
    let mut rng = Pcg32::new(5, 5);
    let n = 4097;
    let v: Vec<f32> = (0..n).map(|i| rng.uniform(-2.0, 2.0) * if i % 7 == 0 { 1e-4 } else { 1.0 }).collect();
    let src = ctx.upload("src", &v).unwrap();
    let dst = f16_copy(&ctx, &src, n);
    let h: Vec<u16> = ctx.read("f16", &dst, n).unwrap();
    for (x, b) in v.iter().zip(&h) {
        let y = half::f16::from_bits(*b).to_f32();
        assert!((x - y).abs() <= x.abs() * 4.9e-4 + 6e-8, "{x} -> {y}");
    }
}

fn pattern(w: u32, h: u32) -> ngp_core::image_io::LinearImage {
    let mut data = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            data.extend_from_slice(&[u, v, ((u * 12.0).sin() * (v * 9.0).cos()) * 0.5 + 0.5]);
        }
    }
    ngp_core::image_io::LinearImage { width: w, height: h, data }
}

fn small_image_config(loss: ngp_core::config::Loss) -> ngp_core::config::ImageConfig {
    let d = ngp_core::config::ImageConfig::default();
    ngp_core::config::ImageConfig {
        encoding: HashGridConfig { n_levels: 8, log2_hashmap_size: 12, ..d.encoding },
        batch_size: 3000,
        loss,
        ..d
    }
}

/// One full image-training step on the device against the CPU oracle on
/// the same batch (the GPU sampler's positions, read back): the step's loss
/// and MSE within rtol 1e-4; Adam's moments (linear in the gradient) within
/// 1e-4 x the largest + rtol 1e-3; the parameters within 1e-6 wherever the
/// gradient is not tiny (|g| > 1e-3 x the part's largest: Adam's first step
/// moves by lr x sign(g), so a tiny gradient's sign is rounding), and every
/// parameter by at most 2 lr. Sparse grid entries stay exactly untouched.
#[test]
fn one_image_training_step_matches_cpu() {
    use ngp_core::config::Loss;
    use ngp_core::field::ImageScratch;
    let Some(ctx) = test_context() else { return };
    for loss in [Loss::L2, Loss::Huber { delta: 0.1 }, Loss::Mape] {
        let cfg = small_image_config(loss);
        let target = pattern(37, 23);
        let mut gpu = crate::image::GpuImageTrainer::new(&ctx, cfg.clone(), &target, 11, Storage::F32).unwrap();
        let field = gpu.field.clone();
        let p0 = field.init_params(11);
        assert_eq!(gpu.to_model().unwrap().params, p0, "the GPU trainer starts from the CPU's initialisation");
        gpu.step().unwrap();
        let n = cfg.batch_size as usize;
        let pos: Vec<f32> = ctx.read("positions", &gpu.positions, n * 2).unwrap();
        let (g_loss, g_mse) = gpu.last_stats().unwrap();
        // CPU oracle on the same positions.
        let mut s = ImageScratch::default();
        field.forward(&p0, &pos, n, &mut s);
        let inv = 1.0 / (n * 3) as f32;
        let (mut c_loss, mut c_mse) = (0f64, 0f64);
        s.d_out.resize(n * 3, 0.0);
        for i in 0..n {
            let t = target.bilinear(pos[i * 2], pos[i * 2 + 1]);
            for c in 0..3 {
                let x = s.mlp.output()[i * 3 + c];
                let (l, g) = cfg.loss.eval(x, t[c]);
                c_loss += l as f64;
                c_mse += ((x - t[c]) * (x - t[c])) as f64;
                s.d_out[i * 3 + c] = g * inv;
            }
        }
        let (c_loss, c_mse) = (c_loss / (n * 3) as f64, c_mse / (n * 3) as f64);
        assert!((g_loss - c_loss).abs() <= 1e-4 * c_loss, "loss {g_loss} vs {c_loss}");
        assert!((g_mse - c_mse).abs() <= 1e-4 * c_mse, "mse {g_mse} vs {c_mse}");
        let mut grad = vec![0f32; field.n_params];
        field.backward(&p0, &mut grad, &mut s);
        let mut adam = Adam::new(field.n_params);
        let mut cp = p0.clone();
        adam.step(&cfg.optimizer, &field.groups(), &mut cp, &mut [&mut grad.clone()]);
        let gp = gpu.to_model().unwrap().params;
        let ga = gpu.to_adam().unwrap();
        let lr = cfg.optimizer.learning_rate.max(cfg.optimizer.grid_learning_rate);
        for (part, r) in [("grid", 0..field.mlp_offset), ("mlp", field.mlp_offset..field.n_params)] {
            let gmax = grad[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
            let mmax = adam.m[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
            assert_close(&format!("step m {loss:?} {part}"), &ga.m[r.clone()], &adam.m[r.clone()], 1e-4 * mmax, 1e-3);
            let vmax = adam.v[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
            assert_close(&format!("step v {loss:?} {part}"), &ga.v[r.clone()], &adam.v[r.clone()], 1e-4 * vmax, 2e-3);
            let mut moved = 0;
            for i in r {
                assert!((gp[i] - cp[i]).abs() <= 2.0 * lr + 1e-6, "param {i}: {} vs {}", gp[i], cp[i]);
                if grad[i].abs() > 1e-3 * gmax {
                    assert!(
                        (gp[i] - cp[i]).abs() <= 1e-6,
                        "{part} param {i} (grad {}): {} vs {}",
                        grad[i],
                        gp[i],
                        cp[i]
                    );
                    moved += 1;
                }
                if grad[i] == 0.0 && part == "grid" {
                    assert_eq!(gp[i], p0[i], "untouched grid entry {i} moved");
                    assert_eq!(ga.m[i], 0.0);
                }
            }
            assert!(moved > 100, "{part}: only {moved} parameters compared");
        }
    }
}

/// Training on the device raises the PSNR as the CPU trainer does, the
/// GPU render matches the CPU render of the same parameters (f32: atol
/// 1e-4; 16-bit storage: atol 5e-3), and snapshots move both ways.
#[test]
fn image_training_on_the_device_and_snapshots_move_between_backends() {
    use ngp_core::image_io::psnr;
    use ngp_core::image_trainer::ImageModel;
    use ngp_core::progress::Budget;
    use ngp_core::snapshot::Snapshot;
    let Some(ctx) = test_context() else { return };
    // A small network keeps this quick on software adapters.
    let cfg = ngp_core::config::ImageConfig {
        batch_size: 2048,
        network: MlpConfig { n_neurons: 32, n_hidden_layers: 1, ..Default::default() },
        ..small_image_config(ngp_core::config::Loss::L2)
    };
    let target = pattern(64, 48);
    let mut gpu = crate::image::GpuImageTrainer::new(&ctx, cfg.clone(), &target, 5, Storage::F32).unwrap();
    let before = psnr(&gpu.render(64, 48).unwrap().data, &target.data);
    let mut reports = Vec::new();
    gpu.train(Budget::steps(150), 50, &mut |p, _| reports.push(p.clone())).unwrap();
    let img = gpu.render(64, 48).unwrap();
    let after = psnr(&img.data, &target.data);
    assert!(after > before + 10.0 && after > 27.0, "PSNR {before} -> {after}");
    assert_eq!(reports.iter().map(|p| p.step).collect::<Vec<_>>(), vec![50, 100, 150]);
    assert!(reports[2].finished && reports[2].psnr > reports[0].psnr && reports[2].loss.is_finite());
    // GPU -> snapshot -> CPU renders the same image.
    let dir = tempfile_dir();
    let path = dir.join("gpu.ngp");
    // The weights it renders with: the EMA of the weights (the image default).
    let model = gpu.to_eval_model().unwrap();
    model.to_snapshot(Some(&gpu.to_adam().unwrap())).save(&path).unwrap();
    let back = ImageModel::from_snapshot(&Snapshot::load(&path).unwrap(), &path).unwrap();
    let cpu_img = back.render(80, 50);
    assert_close("GPU-trained model: GPU vs CPU render", &gpu.render(80, 50).unwrap().data, &cpu_img.data, 1e-4, 0.0);
    // The step was bound once: nothing created per step, nothing waited for.
    let c = crate::context::assert_steps_create_nothing(&ctx, 4, || gpu.step());
    assert_eq!(c.dispatches, 4 * 4, "the step's three kernels and the EMA's: {c:?}");
    // CPU -> snapshot -> GPU, with 16-bit storage where available.
    let mut cpu = ngp_core::image_trainer::ImageTrainer::new(cfg.clone(), target.clone(), 3).unwrap();
    cpu.train(Budget::steps(30), 1000, &mut |_, _| {}).unwrap();
    let path = dir.join("cpu.ngp");
    cpu.model.to_snapshot(Some(&cpu.adam)).save(&path).unwrap();
    let snap = Snapshot::load(&path).unwrap();
    let m = ImageModel::from_snapshot(&snap, &path).unwrap();
    let cpu_render = m.render(64, 48);
    for st in storages(&ctx) {
        let (m_, v_) = snap.adam.clone().unwrap();
        let adam = Adam { m: m_, v: v_, step: m.step, ema: Vec::new() };
        let g = crate::image::GpuImageTrainer::from_model(&ctx, &m, Some(&adam), &target, 3, st).unwrap();
        let tol = if st == Storage::F16 { 5e-3 } else { 1e-4 };
        assert_close(
            &format!("CPU-trained model: GPU {st:?} vs CPU render"),
            &g.render(64, 48).unwrap().data,
            &cpu_render.data,
            tol,
            0.0,
        );
        assert_eq!(g.to_adam().unwrap().m, cpu.adam.m);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ngp-wgsl-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

use ngp_core::adam::Adam;

/// NeRF compositing with the loss, forward and backward, against
/// ngp_core::nerf::composite and the trainer's loss on random rays of 0 to
/// 40 samples, with and without early stopping: the samples used exactly;
/// colour, opacity and depth atol 1e-5 + rtol 1e-5; gradients atol 1e-6 x
/// the largest + rtol 1e-4; loss sums rtol 1e-5. Output buffers poisoned.
#[test]
fn compositing_matches_cpu() {
    use crate::composite::*;
    use ngp_core::config::Loss;
    use ngp_core::nerf::composite::{composite, composite_backward};
    let Some(ctx) = test_context() else { return };
    let gpu = GpuComposite::new(&ctx).unwrap();
    let mut rng = Pcg32::new(21, 4);
    for (loss, min_t) in [(Loss::L2, 1e-4f32), (Loss::Huber { delta: 0.1 }, 0.2), (Loss::L1, 0.0)] {
        let n_rays = 333;
        let mut offsets = vec![0u32];
        let (mut samples, mut rays) = (Vec::new(), Vec::new());
        for r in 0..n_rays {
            let k = if r % 11 == 0 { 0 } else { rng.below(41) };
            for j in 0..k {
                let (c0, c1, c2) = (rng.next_f32(), rng.next_f32(), rng.next_f32());
                samples.extend_from_slice(&[
                    c0,
                    c1,
                    c2,
                    rng.uniform(0.0, 30.0),
                    rng.uniform(0.005, 0.02),
                    j as f32 * 0.01,
                ]);
            }
            offsets.push(offsets[r] + k);
            rays.extend((0..6).map(|_| rng.next_f32()));
        }
        let ns = *offsets.last().unwrap() as usize;
        // CPU oracle.
        let (mut c_d, mut c_out, mut c_loss, mut c_mse) = (vec![0f32; ns * 4], Vec::new(), 0f64, 0f64);
        let inv = 1.0 / (3 * n_rays) as f32;
        for r in 0..n_rays {
            let (a, b) = (offsets[r] as usize, offsets[r + 1] as usize);
            let col = |k: usize| (a..b).map(|i| samples[i * 6 + k]).collect::<Vec<f32>>();
            let rgb: Vec<f32> = (a..b).flat_map(|i| samples[i * 6..i * 6 + 3].to_vec()).collect();
            let (sigma, dt, ts) = (col(3), col(4), col(5));
            let bg = [rays[r * 6], rays[r * 6 + 1], rays[r * 6 + 2]];
            let out = composite(&rgb, &sigma, &dt, &ts, bg, min_t);
            let mut dc = [0f32; 3];
            for k in 0..3 {
                let t = rays[r * 6 + 3 + k];
                let (l, g) = loss.eval(out.rgb[k], t);
                c_loss += l as f64;
                c_mse += ((out.rgb[k] - t) * (out.rgb[k] - t)) as f64;
                dc[k] = g * inv;
            }
            let (mut d_rgb, mut d_sigma) = (vec![0f32; (b - a) * 3], vec![0f32; b - a]);
            composite_backward(&rgb, &sigma, &dt, &out, dc, &mut d_rgb, &mut d_sigma);
            for i in 0..b - a {
                c_d[(a + i) * 4..(a + i) * 4 + 3].copy_from_slice(&d_rgb[i * 3..i * 3 + 3]);
                c_d[(a + i) * 4 + 3] = d_sigma[i];
            }
            c_out.extend_from_slice(&[out.rgb[0], out.rgb[1], out.rgb[2], out.opacity, out.depth, out.used as f32]);
        }
        let np = gpu.n_partials(n_rays);
        let field_out: Vec<f32> = samples.chunks(6).flat_map(|c| c[..4].to_vec()).collect();
        let dtt: Vec<f32> = samples.chunks(6).flat_map(|c| c[4..].to_vec()).collect();
        let tb = ctx.upload("dtt", &dtt).unwrap();
        let (sb, ob, rb) = (
            ctx.upload("samples", &field_out).unwrap(),
            ctx.upload("offsets", &offsets).unwrap(),
            ctx.upload("rays", &rays).unwrap(),
        );
        let (db, outb, pb) = (
            ctx.poisoned("d", ns * 4).unwrap(),
            ctx.poisoned("out", n_rays * 6).unwrap(),
            ctx.poisoned("partials", np * crate::composite::PARTIAL_FLOATS).unwrap(),
        );
        let bufs = || CompositeBuffers {
            samples: &sb,
            dtt: &tb,
            offsets: &ob,
            rays: &rb,
            d_samples: &db,
            ray_out: &outb,
            partials: &pb,
        };
        // Forward only: the gradients stay untouched (poisoned).
        submit(&ctx, |e| shaders::record(e, &[gpu.bind(&ctx, bufs(), n_rays, ns, loss, min_t, false).unwrap()]));
        let fwd_only: Vec<f32> = ctx.read("out", &outb, n_rays * 6).unwrap();
        assert!(ctx.read::<f32>("d", &db, ns * 4).unwrap().iter().all(|v| v.is_nan()), "forward-only wrote gradients");
        submit(&ctx, |e| shaders::record(e, &[gpu.bind(&ctx, bufs(), n_rays, ns, loss, min_t, true).unwrap()]));
        let g_out: Vec<f32> = ctx.read("out", &outb, n_rays * 6).unwrap();
        let g_d: Vec<f32> = ctx.read("d", &db, ns * 4).unwrap();
        let part: Vec<f32> = ctx.read("partials", &pb, np * crate::composite::PARTIAL_FLOATS).unwrap();
        let used = |v: &[f32]| v.chunks(6).map(|c| c[5]).collect::<Vec<f32>>();
        assert_eq!(used(&g_out), used(&c_out), "{loss:?}: samples used per ray");
        if min_t >= 0.2 {
            assert!(
                used(&c_out).iter().zip(offsets.windows(2)).any(|(u, o)| (*u as u32) < o[1] - o[0]),
                "no early stop"
            );
        }
        assert_close(&format!("composite {loss:?} ray outputs"), &g_out, &c_out, 1e-5, 1e-5);
        assert_eq!(fwd_only, g_out, "forward-only and training passes differ");
        let dmax = c_d.iter().fold(0f32, |a, b| a.max(b.abs()));
        assert_close(&format!("composite {loss:?} gradients"), &g_d, &c_d, 1e-6 * dmax, 1e-4);
        let [gl, gm, _] = crate::composite::sum_partials(&part);
        assert!(
            (gl - c_loss).abs() <= 1e-5 * c_loss && (gm - c_mse).abs() <= 1e-5 * c_mse,
            "{gl} vs {c_loss}, {gm} vs {c_mse}"
        );
    }
}

/// The occupancy update against OccupancyGrid::apply on random densities
/// and a warm-up update's cells (with repeats): densities bit-exact (the
/// same f32 multiply and max), the threshold rtol 1e-5 (f32 tree sum vs
/// f64 sum), the bits exact except for cells within 1e-5 x threshold of it.
#[test]
fn occupancy_update_matches_cpu() {
    use ngp_core::nerf::occupancy::{CELLS, OccupancyGrid};
    let Some(ctx) = test_context() else { return };
    let mut grid = OccupancyGrid::new(2.0);
    assert_eq!(grid.cascades, 2);
    let mut rng = Pcg32::new(4, 4);
    for d in grid.density.iter_mut() {
        *d = if rng.below(4) == 0 { 0.0 } else { rng.uniform(0.0, 0.03) };
    }
    grid.rebuild_bits();
    grid.updates = 3;
    let cells = grid.update_cells(&mut rng);
    let sigma: Vec<f32> = cells.iter().map(|_| if rng.below(5) == 0 { 0.0 } else { rng.uniform(0.0, 20.0) }).collect();
    let flat: Vec<u32> = cells.iter().map(|&(k, i)| (k * CELLS + i) as u32).collect();
    let gpu = crate::occupancy::GpuOccupancy::new(&ctx, &grid).unwrap();
    let (cb, sb) = (ctx.upload("cells", &flat).unwrap(), ctx.upload("sigma", &sigma).unwrap());
    // Poison the bits so every word must be rewritten.
    ctx.write(&gpu.bits, &vec![0xdead_beefu32; grid.bits.len() * 2]);
    submit(&ctx, |e| gpu.apply(&ctx, e, &cb, &sb, flat.len()).unwrap());
    let mut cpu = grid.clone();
    cpu.apply(&cells, &sigma);
    let mut g = grid.clone();
    gpu.read_into(&ctx, &mut g).unwrap();
    assert!(g.density == cpu.density, "densities differ");
    let mean = cpu.density[..CELLS].iter().map(|&d| d as f64).sum::<f64>() / CELLS as f64;
    let thr = 0.01f64.min(mean) as f32;
    let gthr = gpu.threshold(&ctx).unwrap();
    assert!((gthr - thr).abs() <= 1e-5 * thr, "threshold {gthr} vs {thr}");
    let mut differ = 0;
    for i in 0..grid.cascades * CELLS {
        let (a, b) = (g.bits[i >> 6] >> (i & 63) & 1, cpu.bits[i >> 6] >> (i & 63) & 1);
        if a != b {
            assert!((cpu.density[i] - thr).abs() <= 1e-5 * thr, "cell {i}: density {} threshold {thr}", cpu.density[i]);
            differ += 1;
        }
    }
    assert!(differ < 10, "{differ} bits differ");
    let occ = cpu.occupancy();
    assert!(occ > 0.05 && occ < 0.95, "occupancy {occ}: the threshold should split the cells");
}

fn small_nerf() -> (ngp_core::field::NerfField, Vec<f32>, Vec<f32>, Vec<f32>) {
    let f = ngp_core::field::NerfField::with_networks(
        &grid_cfg(6, 12, 4, 1.8, 2),
        &MlpConfig { n_neurons: 64, n_hidden_layers: 1, ..Default::default() },
        &MlpConfig { n_neurons: 64, n_hidden_layers: 2, ..Default::default() },
        4,
    );
    let mut params = f.init_params(3);
    let mut rng = Pcg32::new(31, 2);
    for p in &mut params[..f.density_offset] {
        *p = rng.uniform(-1.0, 1.0);
    }
    let n = 900;
    let pos = points(&mut rng, n, 3);
    let dirs: Vec<f32> = (0..n)
        .flat_map(|_| {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
            [v[0] / r, v[1] / r, v[2] / r]
        })
        .collect();
    (f, params, pos, dirs)
}

/// Fused NeRF field forward (grid, density MLP, SH4, colour MLP) against
/// NerfField::forward: RGB and sigma atol 1e-4 + rtol 1e-4 (f32); with
/// 16-bit storage atol 5e-3 + rtol 5e-3.
#[test]
fn nerf_field_forward_matches_cpu() {
    use crate::nerf::{GpuNerfField, NerfForward};
    let Some(ctx) = test_context() else { return };
    let (f, params, pos, dirs) = small_nerf();
    let n = pos.len() / 3;
    let mut s = ngp_core::field::NerfScratch::default();
    f.forward(&params, &pos, &dirs, n, &mut s);
    let cpu: Vec<f32> =
        (0..n).flat_map(|i| [s.rgb()[i * 3], s.rgb()[i * 3 + 1], s.rgb()[i * 3 + 2], s.sigma[i]]).collect();
    for st in storages(&ctx) {
        let gpu = GpuNerfField::new(&ctx, &f, st, Scatter::Auto).unwrap();
        let p32 = ctx.upload("params", &params).unwrap();
        let pb = if st == Storage::F16 { f16_copy(&ctx, &p32, params.len()) } else { p32 };
        let (posb, db) = (ctx.upload("pos", &pos).unwrap(), ctx.upload("dirs", &dirs).unwrap());
        let out = ctx.poisoned("out", n * 4).unwrap();
        submit(&ctx, |e| {
            gpu.forward(&ctx, e, NerfForward { params: &pb, positions: &posb, dirs: &db, out: &out }, n).unwrap()
        });
        let g: Vec<f32> = ctx.read("out", &out, n * 4).unwrap();
        let tol = if st == Storage::F16 { 5e-3 } else { 1e-4 };
        assert_close(&format!("nerf forward {st:?}"), &g, &cpu, tol, tol);
    }
}

/// Fused NeRF field backward with dL/d(rgb, sigma) given, each scatter
/// mode, into a pre-filled gradient: per part (grid, density MLP, colour
/// MLP) atol 1e-4 x the part's largest |gradient| + rtol 1e-4.
#[test]
fn nerf_field_backward_matches_cpu() {
    use crate::nerf::{GpuNerfField, NerfBackward};
    let Some(ctx) = test_context() else { return };
    let (f, params, pos, dirs) = small_nerf();
    let n = pos.len() / 3;
    let mut rng = Pcg32::new(8, 8);
    let d_out: Vec<f32> = (0..n * 4).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let g0: Vec<f32> = (0..f.n_params).map(|_| rng.uniform(-0.01, 0.01)).collect();
    let mut s = ngp_core::field::NerfScratch::default();
    f.forward(&params, &pos, &dirs, n, &mut s);
    s.d_rgb = (0..n).flat_map(|i| d_out[i * 4..i * 4 + 3].to_vec()).collect();
    s.d_sigma = (0..n).map(|i| d_out[i * 4 + 3]).collect();
    let mut cpu = g0.clone();
    f.backward(&params, &mut cpu, &mut s);
    for sc in scatters(&ctx) {
        let gpu = GpuNerfField::new(&ctx, &f, Storage::F32, sc).unwrap();
        let pb = ctx.upload("params", &params).unwrap();
        let (posb, db) = (ctx.upload("pos", &pos).unwrap(), ctx.upload("dirs", &dirs).unwrap());
        let (dob, grad) = (ctx.upload("d_out", &d_out).unwrap(), ctx.upload("grad", &g0).unwrap());
        let b = NerfBackward { params: &pb, positions: &posb, dirs: &db, d_out: &dob, grad: &grad };
        submit(&ctx, |e| gpu.backward(&ctx, e, b, n).unwrap());
        let g: Vec<f32> = ctx.read("grad", &grad, f.n_params).unwrap();
        for (part, r) in [
            ("grid", 0..f.density_offset),
            ("density", f.density_offset..f.colour_offset),
            ("colour", f.colour_offset..f.n_params),
        ] {
            let scale = cpu[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs()));
            assert_close(&format!("nerf backward {sc:?} {part}"), &g[r.clone()], &cpu[r], 1e-4 * scale, 1e-4);
        }
    }
}

/// A device created elsewhere (a viewer's) runs the kernels once wrapped.
#[test]
fn a_shared_device_runs_the_kernels() {
    let Some(ctx) = test_context() else { return };
    let (device, queue) = pollster::block_on(ctx.adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("viewer"),
        required_features: wgpu::Features::empty(),
        required_limits: ctx.adapter.limits(),
        ..Default::default()
    }))
    .unwrap();
    let shared = GpuContext::from_device(ctx.adapter.clone(), device, queue);
    assert!(!shared.features.float_atomics && !shared.features.f16, "the viewer's device has no optional features");
    let geom = GridGeometry::new(&grid_cfg(4, 10, 4, 2.0, 2), 2);
    let e = GpuEncoding::new(&shared, &geom, Storage::F32, Scatter::FloatAtomic).err().expect("no float atomics");
    assert!(e.to_string().contains("SHADER_FLOAT32_ATOMIC"), "{e}");
    let gpu = GpuEncoding::new(&shared, &geom, Storage::F32, Scatter::Auto).unwrap();
    assert_eq!(gpu.scatter, Scatter::CompareExchange);
    let mut rng = Pcg32::new(1, 2);
    let n = 50;
    let pos = points(&mut rng, n, 2);
    let d: Vec<f32> = (0..n * 8).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let mut cpu = vec![0f32; geom.n_params];
    let mut s = GridScratch::default();
    geom.forward(&vec![0.0; geom.n_params], &pos, n, &mut vec![0f32; n * 8], 8, &mut s);
    geom.backward(&d, 8, &mut cpu, &s);
    let (pb, db, grad) = (
        shared.upload("pos", &pos).unwrap(),
        shared.upload("d", &d).unwrap(),
        shared.zeros("grad", geom.n_params).unwrap(),
    );
    submit(&shared, |e| {
        gpu.backward(&shared, e, EncodeBackward { positions: &pb, d_enc: &db, grad: &grad }, n, 8).unwrap()
    });
    let g: Vec<f32> = shared.read("grad", &grad, geom.n_params).unwrap();
    assert_close("shared device, compare-exchange scatter", &g, &cpu, 1e-5, 1e-5);
}
