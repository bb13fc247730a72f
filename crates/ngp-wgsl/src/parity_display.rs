//! Parity of the display kernels (display.wgsl, blit.wgsl) against the CPU:
//! a NeRF view rendered into a display image on the device matches the
//! CPU's interactive render marching cell by cell, as the GPU does
//! (`NerfModel::render` with `RenderQuality::InteractiveCells`), packed as
//! ngp-viewer's CPU path packs it, in colour, depth and opacity; and the
//! blit draws an image's pixels into a render target unchanged (a plain
//! and an sRGB target).

use ngp_core::image_io::{depth_rgba, to_u8};
use ngp_core::nerf::camera::ray;
use ngp_core::nerf::model::NerfModel;
use ngp_core::nerf::render::{RenderOut, RenderQuality};
use ngp_core::nerf::scene::{Frame, Intrinsics};

use crate::context::{GpuContext, test_context};
use crate::display::{DisplayMode, GpuBlit, GpuDisplay, GpuImage, IMAGE_HEADER};
use crate::nerf_train::GpuNerfModel;
use crate::parity_nerf::{model, scene};

/// The CPU's interactive render of every pixel centre, packed per mode.
fn cpu_display(m: &NerfModel, fr: &Frame, k: &Intrinsics, bg: [f32; 3], cone: f32, mode: DisplayMode) -> Vec<u8> {
    let (w, h) = (k.width, k.height);
    let rays: Vec<_> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| ray(fr, k, x as f32 + 0.5, y as f32 + 0.5))
        .collect();
    let n = rays.len();
    let (mut c, mut d, mut o) = (vec![0f32; n * 3], vec![0f32; n], vec![0f32; n]);
    m.render(
        &rays,
        bg,
        0.01,
        RenderQuality::InteractiveCells { cone_angle: cone },
        RenderOut::of(&mut c, &mut d, &mut o),
    );
    if mode == DisplayMode::Depth {
        return depth_rgba(&d, |i| o[i] > 0.5);
    }
    (0..n)
        .flat_map(|i| {
            let [r, g, b] = match mode {
                DisplayMode::Opacity => [to_u8(o[i]); 3],
                _ => [to_u8(c[i * 3]), to_u8(c[i * 3 + 1]), to_u8(c[i * 3 + 2])],
            };
            [r, g, b, 255]
        })
        .collect()
}

/// Poisons an image's header and pixels (so nothing stale can pass).
fn poison(ctx: &GpuContext, img: &GpuImage, pixels: usize) {
    ctx.write(&img.buffer, &vec![0xdead_beefu32; IMAGE_HEADER + pixels]);
}

/// Pixels whose channels differ by more than `tol` levels.
fn differing(a: &[u8], b: &[u8], tol: u8) -> usize {
    a.chunks_exact(4)
        .zip(b.chunks_exact(4))
        .filter(|(p, q)| p.iter().zip(*q).any(|(x, y)| x.abs_diff(*y) > tol))
        .count()
}

#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn display_image_matches_the_cpu_render() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let test = scene("test");
    let m = model(&sc, 1.0, 256);
    let mut g = GpuNerfModel::new(&ctx, &m).unwrap();
    let mut display = GpuDisplay::new(&ctx).unwrap();
    let fr = &test.frames[0];
    let k = fr.intrinsics.resized(90, 70);
    let n = (k.width * k.height) as usize;
    let cone = 1.0 / k.fx.max(k.fy);
    let mut img = GpuImage::new(&ctx, 16).unwrap();
    for mode in [DisplayMode::Colour, DisplayMode::Depth, DisplayMode::Opacity] {
        img.reserve(&ctx, n).unwrap();
        poison(&ctx, &img, n);
        let samples = g.render_display(&mut display, &mut img, fr, &k, [1.0; 3], 0.01, cone, mode).unwrap();
        let (w, h, gpu) = img.read(&ctx).unwrap();
        assert_eq!((w, h), (k.width, k.height));
        let cpu = cpu_display(&m, fr, &k, [1.0; 3], cone, mode);
        let off = differing(&gpu, &cpu, 2);
        let distinct: std::collections::HashSet<&[u8]> = cpu.chunks_exact(4).collect();
        eprintln!(
            "display {mode:?}: {off} of {n} pixels off by > 2 levels, {samples} samples, {} colours",
            distinct.len()
        );
        let want = if mode == DisplayMode::Colour { 100 } else { 3 };
        assert!(samples > 0 && distinct.len() >= want, "{mode:?}: the view should see the occupied ball");
        assert!(off * 200 <= n, "{mode:?}: {off} of {n} pixels differ");
    }
    // A smaller image into the same buffer: the header follows.
    let k2 = fr.intrinsics.resized(30, 20);
    g.render_display(&mut display, &mut img, fr, &k2, [1.0; 3], 0.01, cone, DisplayMode::Colour).unwrap();
    assert_eq!(img.read(&ctx).unwrap().0, 30);
}

/// Draws `img` into a `w x h` target of `format` and reads the target back (RGBA8).
fn blit_to_texture(ctx: &GpuContext, img: &GpuImage, format: wgpu::TextureFormat, w: u32, h: u32) -> Vec<u8> {
    let blit = GpuBlit::new(ctx, format).unwrap();
    let tex = ctx.device.create_texture(&wgpu::TextureDescriptor {
        label: Some("blit target"),
        size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let view = tex.create_view(&Default::default());
    let group = blit.bind(ctx, &img.buffer);
    let row = (w * 4).next_multiple_of(256);
    let out = ctx.zeros("blit readback", (row * h / 4) as usize).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("blit test"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::RED), store: wgpu::StoreOp::Store },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        blit.draw(&mut pass, &group);
    }
    enc.copy_texture_to_buffer(
        tex.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &out,
            layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(h) },
        },
        wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
    );
    ctx.submit([enc.finish()]);
    let words: Vec<u32> = ctx.read("blit readback", &out, (row * h / 4) as usize).unwrap();
    let bytes: Vec<u8> = words.iter().flat_map(|p| p.to_le_bytes()).collect();
    (0..h as usize).flat_map(|y| bytes[y * row as usize..y * row as usize + w as usize * 4].to_vec()).collect()
}

#[test]
fn blit_draws_the_image_unchanged() {
    let Some(ctx) = test_context() else { return };
    let (w, h) = (37u32, 23u32);
    let mut rng = ngp_core::rng::Pcg32::new(3, 4);
    let px: Vec<u32> = (0..w * h).map(|_| rng.next_u32() | 0xff00_0000).collect();
    let img = GpuImage::new(&ctx, px.len()).unwrap();
    let mut words = vec![w, h];
    words.extend(&px);
    ctx.write(&img.buffer, &words);
    let want: Vec<u8> = px.iter().flat_map(|p| p.to_le_bytes()).collect();
    for format in [wgpu::TextureFormat::Rgba8Unorm, wgpu::TextureFormat::Rgba8UnormSrgb] {
        let got = blit_to_texture(&ctx, &img, format, w, h);
        let off = differing(&got, &want, 1);
        eprintln!("blit {format:?}: {off} of {} pixels off by > 1 level", w * h);
        assert_eq!(off, 0, "{format:?}");
    }
    // An empty image draws dark grey, not garbage.
    let empty = GpuImage::new(&ctx, 4).unwrap();
    let got = blit_to_texture(&ctx, &empty, wgpu::TextureFormat::Rgba8Unorm, 8, 8);
    assert!(got.chunks_exact(4).all(|p| p[0] == p[1] && p[0] < 40 && p[3] == 255), "{:?}", &got[..8]);
}

/// A render copy follows its trainer by device-to-device copies
/// (`GpuNerfModel::copy_from`, what the viewer's GPU path publishes): after
/// training steps it renders exactly what the trainer renders, and no
/// longer what the untrained model did.
#[test]
#[ignore = "slow (second tier): cargo test --release --workspace -- --ignored"]
fn a_render_copy_follows_its_trainer() {
    let Some(ctx) = test_context() else { return };
    let sc = scene("train");
    let test = scene("test");
    let m = model(&sc, 1.0, 256);
    let mut t = crate::nerf_train::GpuNerfTrainer::new(&ctx, &m, None, &sc, 3).unwrap();
    let mut copy = GpuNerfModel::new(&ctx, &m).unwrap();
    let fr = &test.frames[0];
    let k = fr.intrinsics.resized(40, 40);
    let before = copy.render_view(fr, &k, [1.0; 3], 0.01).unwrap();
    for _ in 0..3 {
        t.step().unwrap();
    }
    copy.copy_from(&t.gpu, t.step).unwrap();
    let want = t.render_view(fr, &k, [1.0; 3], 0.01).unwrap();
    let got = copy.render_view(fr, &k, [1.0; 3], 0.01).unwrap();
    assert_eq!(copy.model.step, 3);
    assert_eq!(got.rgb, want.rgb, "the copy renders what the trainer renders");
    let moved = got.rgb.iter().zip(&before.rgb).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(moved > 1e-3, "training moved nothing the copy shows ({moved})");
    // A model of another shape is refused.
    let other = NerfModel::new(ngp_core::nerf::model::NerfConfig::for_aabb_scale(1.0), m.frame, 0).unwrap();
    let mut o = GpuNerfModel::new(&ctx, &other).unwrap();
    assert!(o.copy_from(&t.gpu, 3).is_err());
}
