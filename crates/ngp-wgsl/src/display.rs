//! Display images on the device, for a viewer that shares this device with
//! its UI (ngp-viewer's GPU path: nothing is copied back to the CPU).
//!
//! - [`GpuImage`]: a storage buffer holding `width, height`, then
//!   `width x height` packed RGBA8 pixels (sRGB values), row after row;
//! - [`GpuDisplay`]: display.wgsl, turning a render's per-ray outputs into
//!   such an image (`scatter` and `advance` after each render batch,
//!   `colorize` once);
//!   [`crate::nerf_train::GpuNerfModel::render_display`] drives it;
//! - [`GpuBlit`]: blit.wgsl, a render pipeline drawing an image over the
//!   current viewport with bilinear filtering (what an `egui_wgpu` paint
//!   callback records into egui's render pass).

use bytemuck::{Pod, Zeroable};

use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::shaders::{self, Bound, Kernel, Launch, Storage};

/// Mirror of WGSL `DisplayParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct DisplayParams {
    /// Rays in this batch at most (`scatter`, `advance`) or pixels of the image (`colorize`).
    pub n: u32,
    /// The pixel at the start of the per-pixel working buffer (`scatter`).
    pub first: u32,
    /// Width of the finished image in pixels, written to its header (`colorize`).
    pub width: u32,
    /// Height of the finished image in pixels, written to its header (`colorize`).
    pub height: u32,
    /// What `colorize` shows: 0 colour, 1 depth, 2 opacity ([`DisplayMode`]).
    pub mode: u32,
    /// Depth is divided by this on `scatter` (the scene's scale, so pixels hold depth in world units).
    pub depth_scale: f32,
    /// Padding to 32 bytes; always 0.
    pub _pad0: u32,
    /// Padding to 32 bytes; always 0.
    pub _pad1: u32,
}

/// What a display image shows of a NeRF render.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisplayMode {
    /// The rendered colour (the model's sRGB output).
    Colour,
    /// Depth as a ramp over the opaque pixels' range (near = warm).
    Depth,
    /// Accumulated opacity as grey.
    Opacity,
}

impl DisplayMode {
    fn code(self) -> u32 {
        match self {
            DisplayMode::Colour => 0,
            DisplayMode::Depth => 1,
            DisplayMode::Opacity => 2,
        }
    }
}

/// Header words before the pixels of a [`GpuImage`].
pub const IMAGE_HEADER: usize = 2;

/// A display image on the device. The buffer only grows; `width` and
/// `height` are those of the last image written (also in its header).
pub struct GpuImage {
    /// The image's u32 words: width and height ([`IMAGE_HEADER`] words), then `width x height` packed RGBA8
    /// pixels (red in the low byte), row after row.
    pub buffer: wgpu::Buffer,
    capacity: usize,
    /// Width in pixels of the last image written (0 before any).
    pub width: u32,
    /// Height in pixels of the last image written (0 before any).
    pub height: u32,
}

impl GpuImage {
    /// An empty image (a zero header: [`GpuBlit`] draws dark grey) with room for `pixels`.
    pub fn new(ctx: &GpuContext, pixels: usize) -> Result<Self> {
        let buffer = ctx.zeros("display image", IMAGE_HEADER + pixels.max(1))?;
        Ok(Self { buffer, capacity: pixels.max(1), width: 0, height: 0 })
    }

    /// Grows the buffer to hold `pixels` (a new, empty buffer: true when it was replaced).
    pub fn reserve(&mut self, ctx: &GpuContext, pixels: usize) -> Result<bool> {
        if pixels <= self.capacity {
            return Ok(false);
        }
        *self = Self::new(ctx, pixels)?;
        Ok(true)
    }

    /// Reads the image back: `(width, height, RGBA8 bytes)` (for tests and screenshots).
    pub fn read(&self, ctx: &GpuContext) -> Result<(u32, u32, Vec<u8>)> {
        let head: Vec<u32> = ctx.read("display image header", &self.buffer, IMAGE_HEADER)?;
        let (w, h) = (head[0], head[1]);
        let words: Vec<u32> = ctx.read("display image", &self.buffer, IMAGE_HEADER + (w * h) as usize)?;
        let rgba = words[IMAGE_HEADER..].iter().flat_map(|p| p.to_le_bytes()).collect();
        Ok((w, h, rgba))
    }
}

/// display.wgsl's two kernels and their per-pixel working buffers.
pub struct GpuDisplay {
    scatter: Kernel,
    advance: Kernel,
    colorize: Kernel,
    /// 5 floats per pixel: r, g, b, opacity, depth.
    pixels: Option<wgpu::Buffer>,
    pixel_capacity: usize,
    range: wgpu::Buffer,
}

/// The composed WGSL of display.wgsl (with the march counters' `MarchInfo` from info.wgsl): entry points
/// `scatter`, `advance` and `colorize`.
pub fn display_source() -> String {
    shaders::compose(&shaders::header(Storage::F32, &[]), &[shaders::COMMON, shaders::INFO, shaders::DISPLAY])
}

/// The WGSL of blit.wgsl (entry points `vs` and `fs`) with `SRGB_TARGET` 1 when the render target encodes sRGB
/// itself (the fragment shader then returns linear values), 0 when the shader must encode.
pub fn blit_source(srgb_target: bool) -> String {
    shaders::compose(&shaders::header(Storage::F32, &[("SRGB_TARGET", srgb_target as u32)]), &[shaders::BLIT])
}

/// Floats per pixel of the working buffer.
pub const PIXEL_FLOATS: usize = 5;

impl GpuDisplay {
    /// Compiles display.wgsl's three entry points and allocates the depth range (2 u32 words); the per-pixel
    /// working buffer waits for [`GpuDisplay::begin`]. Fails when the module does not validate.
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let src = display_source();
        Ok(Self {
            scatter: Kernel::with_entry(ctx, "display scatter", &src, "scatter", 64)?,
            advance: Kernel::with_entry(ctx, "display advance", &src, "advance", 1)?,
            colorize: Kernel::with_entry(ctx, "display colorize", &src, "colorize", 64)?,
            pixels: None,
            pixel_capacity: 0,
            range: ctx.zeros("display depth range", 2)?,
        })
    }

    /// Starts an image of `n_pixels`: grows the working buffer, resets the depth range.
    pub fn begin(&mut self, ctx: &GpuContext, n_pixels: usize) -> Result<()> {
        ctx.check_binding("display pixels", (n_pixels * PIXEL_FLOATS * 4) as u64)?;
        if self.pixels.is_none() || n_pixels > self.pixel_capacity {
            self.pixels = Some(ctx.zeros("display pixels", n_pixels.max(1) * PIXEL_FLOATS)?);
            self.pixel_capacity = n_pixels.max(1);
        }
        ctx.write(&self.range, &[f32::INFINITY.to_bits(), 0u32]);
        Ok(())
    }

    /// The most pixels an image may have on `ctx` (its working buffer is one binding).
    pub fn max_pixels(ctx: &GpuContext) -> usize {
        (ctx.binding_limit() / (PIXEL_FLOATS as u64 * 4)) as usize
    }

    fn pixels(&self) -> &wgpu::Buffer {
        self.pixels.as_ref().expect("GpuDisplay::begin was called")
    }

    /// Placing a batch's kept rays (`ray_out`, kept count in the march
    /// counters `info`; `n`: the batch's rays at most) at their pixels in
    /// the image begun (from the render cursor's first pixel, less `base`:
    /// the pixel at the buffer's start), then moving the cursor on.
    pub fn bind_scatter(
        &self,
        ctx: &GpuContext,
        ray_out: &wgpu::Buffer,
        info: &wgpu::Buffer,
        cursor: &wgpu::Buffer,
        base: usize,
        n: usize,
        depth_scale: f32,
    ) -> Result<Vec<Bound>> {
        let p = DisplayParams { n: n as u32, first: base as u32, depth_scale, ..Default::default() };
        let u = ctx.uniform("display params", &p);
        let entries = [
            ("prm", &u),
            ("ray_out", ray_out),
            ("info", info),
            ("pixels", self.pixels()),
            ("range", &self.range),
            ("cursor", cursor),
        ];
        let scatter = self.scatter.bound(ctx, &entries, Launch::Threads(n as u64))?;
        let advance =
            self.advance.bound(ctx, &[("prm", &u), ("info", info), ("cursor", cursor)], Launch::Threads(1))?;
        Ok(vec![scatter, advance])
    }

    /// Reads the first `n` pixels of the image begun: r, g, b, opacity and
    /// depth each (a render read back whole).
    pub fn read_pixels(&self, ctx: &GpuContext, n: usize) -> Result<Vec<f32>> {
        ctx.read("display pixels", self.pixels(), n * PIXEL_FLOATS)
    }

    /// Records writing the finished image (`width x height`, in `mode`) into `image`.
    pub fn colorize(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        image: &mut GpuImage,
        width: u32,
        height: u32,
        mode: DisplayMode,
    ) -> Result<()> {
        let n = width as usize * height as usize;
        if n > image.capacity {
            return Err(GpuError::Unsupported(format!(
                "display image holds {} pixels, needs {n} (GpuImage::reserve first)",
                image.capacity
            )));
        }
        let p = DisplayParams { n: n as u32, width, height, mode: mode.code(), depth_scale: 1.0, ..Default::default() };
        let u = ctx.uniform("display params", &p);
        let g = self.colorize.bind(
            ctx,
            0,
            &[("prm", &u), ("pixels", self.pixels()), ("range", &self.range), ("image", &image.buffer)],
        )?;
        self.colorize.dispatch(enc, &[&g], n as u64);
        image.width = width;
        image.height = height;
        Ok(())
    }
}

/// blit.wgsl as a render pipeline for one colour target format (one
/// sample, no depth attachment: egui's render pass as eframe sets it up
/// without multisampling or a depth buffer).
pub struct GpuBlit {
    pipeline: wgpu::RenderPipeline,
}

impl GpuBlit {
    /// Validates blit.wgsl with naga and builds its render pipeline for the colour target format `target` (an
    /// sRGB format gets linear values, others sRGB-encoded ones); fails when the module does not validate.
    pub fn new(ctx: &GpuContext, target: wgpu::TextureFormat) -> Result<Self> {
        let src = blit_source(target.is_srgb());
        shaders::validate("blit", &src, naga::valid::Capabilities::default())?;
        let device = &ctx.device;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("ngp blit"),
            source: wgpu::ShaderSource::Wgsl(src.into()),
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("ngp blit"),
            layout: None,
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: target,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        Ok(Self { pipeline })
    }

    /// The bind group drawing `image` (make a new one when the image's buffer is replaced).
    pub fn bind(&self, ctx: &GpuContext, image: &wgpu::Buffer) -> wgpu::BindGroup {
        ctx.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("ngp blit"),
            layout: &self.pipeline.get_bind_group_layout(0),
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: image.as_entire_binding() }],
        })
    }

    /// Records drawing the image of `group` over the pass's current viewport.
    pub fn draw(&self, pass: &mut wgpu::RenderPass<'_>, group: &wgpu::BindGroup) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, group, &[]);
        pass.draw(0..3, 0..1);
    }
}
