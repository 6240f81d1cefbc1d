//! The 3D scene — floor grid, gates (the target highlighted), drone, flown trail, predicted path
//! and the fan of sampled trajectories — rendered with depth on the shared wgpu device.
//!
//! The fan is drawn from the GPU backend's own path and cost buffers (`shaders/scene.wgsl`
//! pulls the vertices from them), so the sampled trajectories never travel through the CPU.
//! Everything else is a few thousand line vertices built on the CPU per frame. The renderer
//! draws into any colour view, which is how the viewer's panel and `gui --screenshot` share it.

mod lines;

pub use lines::{LineVertex, SceneLines};

use std::path::Path;
use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec2, Vec3};
use wgpu::util::DeviceExt;

use crate::gpu::{FanSource, GpuContext, GpuError};
use crate::track::Track;

/// Colour format of offscreen targets (PNG-ready bytes).
pub const OFFSCREEN_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Background: a dark blue-grey, so faint fan lines stay visible.
const BACKGROUND: wgpu::Color = wgpu::Color {
    r: 0.015,
    g: 0.018,
    b: 0.025,
    a: 1.0,
};

/// An orbit camera around `target` (world z up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// The point looked at.
    pub target: Vec3,
    /// Distance from the target, m.
    pub distance: f32,
    /// Azimuth of the eye around the target, rad (0: on +x).
    pub yaw: f32,
    /// Elevation of the eye above the target, rad.
    pub pitch: f32,
    /// Vertical field of view, rad.
    pub fov_y: f32,
}

impl Camera {
    /// A view from above and to the side that frames every gate and the start of `track`.
    #[must_use]
    pub fn framing(track: &Track) -> Self {
        let points: Vec<Vec3> = track
            .gates
            .iter()
            .map(|g| Vec3::from(g.position.map(|c| c as f32)))
            .chain(std::iter::once(Vec3::from(
                track.start.position.map(|c| c as f32),
            )))
            .collect();
        let (lo, hi) = points.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        let fov_y = 45f32.to_radians();
        let radius = 0.5 * (hi - lo).length() + 2.0;
        Self {
            target: 0.5 * (lo + hi),
            distance: 1.15 * radius / (0.5 * fov_y).tan(),
            yaw: -2.2,
            pitch: 0.65,
            fov_y,
        }
    }

    /// The eye position.
    #[must_use]
    pub fn eye(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        self.target + self.distance * Vec3::new(cp * cy, cp * sy, sp)
    }

    /// Distance of the far clipping plane from the eye, m.
    #[must_use]
    pub fn far(&self) -> f32 {
        20.0 * self.distance + 100.0
    }

    /// World to clip space for a viewport of `aspect` = width / height (wgpu's 0..1 depth).
    #[must_use]
    pub fn view_proj(&self, aspect: f32) -> Mat4 {
        let near = (0.01 * self.distance).max(0.05);
        Mat4::perspective_rh(self.fov_y, aspect, near, self.far())
            * Mat4::look_at_rh(self.eye(), self.target, Vec3::Z)
    }

    /// Where `point` is drawn in a viewport of `size` pixels, pixels from its top-left corner;
    /// `None` behind the eye.
    #[must_use]
    pub fn project(&self, size: Vec2, point: Vec3) -> Option<Vec2> {
        let clip = self.view_proj(size.x / size.y.max(1.0)) * point.extend(1.0);
        (clip.w > 0.0).then(|| {
            let ndc = clip.truncate() / clip.w;
            Vec2::new((ndc.x + 1.0) * 0.5 * size.x, (1.0 - ndc.y) * 0.5 * size.y)
        })
    }

    /// The ray under `pointer`, pixels from the top-left corner of a viewport of `size` pixels:
    /// its start on the near plane and its unit direction (the inverse of
    /// [`Camera::view_proj`]).
    #[must_use]
    pub fn ray(&self, size: Vec2, pointer: Vec2) -> (Vec3, Vec3) {
        let inverse = self.view_proj(size.x / size.y.max(1.0)).inverse();
        let ndc = Vec2::new(
            2.0 * pointer.x / size.x - 1.0,
            1.0 - 2.0 * pointer.y / size.y,
        );
        let near = inverse.project_point3(ndc.extend(0.0));
        let far = inverse.project_point3(ndc.extend(1.0));
        (near, (far - near).normalize_or_zero())
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FanUniform {
    horizon: u32,
    stride: u32,
    inv_lambda: f32,
    _pad: f32,
}

/// Draws scenes into colour views of one format.
pub struct SceneRenderer {
    ctx: Arc<GpuContext>,
    line_pipeline: wgpu::RenderPipeline,
    fan_pipeline: wgpu::RenderPipeline,
    fan_layout: wgpu::BindGroupLayout,
    camera: wgpu::Buffer,
    camera_group: wgpu::BindGroup,
    fan_uniform: wgpu::Buffer,
    /// Depth target, re-created when the viewport size changes.
    depth: Option<((u32, u32), wgpu::TextureView)>,
}

impl SceneRenderer {
    /// A renderer for colour targets of `format` on `ctx`'s device.
    ///
    /// # Errors
    /// [`GpuError::Shader`] if the scene shader fails to build.
    pub fn new(ctx: Arc<GpuContext>, format: wgpu::TextureFormat) -> Result<Self, GpuError> {
        let device = &ctx.device;
        let uniform_entry = |binding, visibility| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let storage_entry = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let camera_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene camera"),
            entries: &[uniform_entry(0, wgpu::ShaderStages::VERTEX)],
        });
        let fan_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene fan"),
            entries: &[
                uniform_entry(0, wgpu::ShaderStages::VERTEX),
                storage_entry(1),
                storage_entry(2),
                storage_entry(3),
            ],
        });
        let camera = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene camera"),
            contents: bytemuck::bytes_of(&Mat4::IDENTITY.to_cols_array()),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let camera_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene camera"),
            layout: &camera_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: camera.as_entire_binding(),
            }],
        });
        let fan_uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene fan"),
            contents: bytemuck::bytes_of(&FanUniform::zeroed()),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let (line_pipeline, fan_pipeline) =
            build_pipelines(&ctx, format, &camera_layout, &fan_layout)?;
        Ok(Self {
            ctx,
            line_pipeline,
            fan_pipeline,
            fan_layout,
            camera,
            camera_group,
            fan_uniform,
            depth: None,
        })
    }

    fn depth_view(&mut self, size: (u32, u32)) -> wgpu::TextureView {
        if let Some((s, view)) = &self.depth
            && *s == size
        {
            return view.clone();
        }
        let texture = self.ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("scene depth"),
            size: wgpu::Extent3d {
                width: size.0,
                height: size.1,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        self.depth = Some((size, view.clone()));
        view
    }

    /// Records the scene into `target` (of `size` pixels): `lines`, then every `fan_stride`-th
    /// sampled trajectory of `fan` if given.
    pub fn draw(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        size: (u32, u32),
        camera: &Camera,
        lines: &SceneLines,
        fan: Option<(FanSource<'_>, u32)>,
    ) {
        let aspect = size.0 as f32 / size.1.max(1) as f32;
        let queue = &self.ctx.queue;
        queue.write_buffer(
            &self.camera,
            0,
            bytemuck::bytes_of(&camera.view_proj(aspect).to_cols_array()),
        );
        let vertices = (!lines.vertices().is_empty()).then(|| {
            self.ctx
                .device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("scene lines"),
                    contents: bytemuck::cast_slice(lines.vertices()),
                    usage: wgpu::BufferUsages::VERTEX,
                })
        });
        let fan_group = fan.map(|(source, stride)| {
            let stride = stride.max(1);
            queue.write_buffer(
                &self.fan_uniform,
                0,
                bytemuck::bytes_of(&FanUniform {
                    horizon: source.horizon,
                    stride,
                    inv_lambda: 1.0 / source.lambda,
                    _pad: 0.0,
                }),
            );
            let group = self
                .ctx
                .device
                .create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("scene fan"),
                    layout: &self.fan_layout,
                    entries: &[
                        self.fan_uniform.as_entire_binding(),
                        source.paths.as_entire_binding(),
                        source.costs.as_entire_binding(),
                        source.min_cost.as_entire_binding(),
                    ]
                    .into_iter()
                    .enumerate()
                    .map(|(i, resource)| wgpu::BindGroupEntry {
                        binding: i as u32,
                        resource,
                    })
                    .collect::<Vec<_>>(),
                });
            (group, source.samples.div_ceil(stride), 2 * source.horizon)
        });
        let depth = self.depth_view(size);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("scene"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(BACKGROUND),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.camera_group, &[]);
        if let Some(vertices) = &vertices {
            pass.set_pipeline(&self.line_pipeline);
            pass.set_vertex_buffer(0, vertices.slice(..));
            pass.draw(0..lines.vertices().len() as u32, 0..1);
        }
        if let Some((group, instances, vertex_count)) = &fan_group {
            pass.set_pipeline(&self.fan_pipeline);
            pass.set_bind_group(1, group, &[]);
            pass.draw(0..*vertex_count, 0..*instances);
        }
    }
}

/// The line and fan pipelines of `shaders/scene.wgsl` for colour targets of `format`.
fn build_pipelines(
    ctx: &GpuContext,
    format: wgpu::TextureFormat,
    camera_layout: &wgpu::BindGroupLayout,
    fan_layout: &wgpu::BindGroupLayout,
) -> Result<(wgpu::RenderPipeline, wgpu::RenderPipeline), GpuError> {
    let device = &ctx.device;
    let line_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("scene lines"),
        bind_group_layouts: &[Some(camera_layout)],
        immediate_size: 0,
    });
    let fan_pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("scene fan"),
        bind_group_layouts: &[Some(camera_layout), Some(fan_layout)],
        immediate_size: 0,
    });
    ctx.compile(
        "scene",
        include_str!("../../shaders/scene.wgsl"),
        |module| {
            let pipeline = |label,
                            layout,
                            entry,
                            buffers: &[Option<wgpu::VertexBufferLayout<'_>>],
                            depth_write| {
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(label),
                    layout: Some(layout),
                    vertex: wgpu::VertexState {
                        module,
                        entry_point: Some(entry),
                        compilation_options: wgpu::PipelineCompilationOptions::default(),
                        buffers,
                    },
                    primitive: wgpu::PrimitiveState {
                        topology: wgpu::PrimitiveTopology::LineList,
                        ..Default::default()
                    },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(depth_write),
                        depth_compare: Some(wgpu::CompareFunction::LessEqual),
                        stencil: wgpu::StencilState::default(),
                        bias: wgpu::DepthBiasState::default(),
                    }),
                    multisample: wgpu::MultisampleState::default(),
                    fragment: Some(wgpu::FragmentState {
                        module,
                        entry_point: Some("fs_color"),
                        compilation_options: wgpu::PipelineCompilationOptions::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format,
                            blend: Some(wgpu::BlendState::ALPHA_BLENDING),
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
            };
            (
                pipeline(
                    "scene lines",
                    &line_layout,
                    "vs_line",
                    &[Some(LineVertex::LAYOUT)],
                    true,
                ),
                // The fan is translucent: depth-tested against the scene, not written.
                pipeline("scene fan", &fan_pipeline_layout, "vs_fan", &[], false),
            )
        },
    )
}

/// An offscreen colour target and the buffer its pixels are read back through.
pub struct Offscreen {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    readback: wgpu::Buffer,
    size: (u32, u32),
    padded_row: u32,
}

impl Offscreen {
    /// A `width × height` target of [`OFFSCREEN_FORMAT`].
    #[must_use]
    pub fn new(ctx: &GpuContext, width: u32, height: u32) -> Self {
        let texture = ctx.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: OFFSCREEN_FORMAT,
            // Sampled by egui when shown in the window; copied out for screenshots.
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let padded_row = (4 * width).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("offscreen readback"),
            size: u64::from(padded_row) * u64::from(height),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            texture,
            view,
            readback,
            size: (width, height),
            padded_row,
        }
    }

    /// The view to render into.
    #[must_use]
    pub fn view(&self) -> &wgpu::TextureView {
        &self.view
    }

    /// Its size in pixels.
    #[must_use]
    pub fn size(&self) -> (u32, u32) {
        self.size
    }

    /// Submits `encoder` with a copy of the target and returns the pixels, RGBA row by row.
    ///
    /// # Errors
    /// A GPU fault while waiting or mapping.
    pub fn read(
        &self,
        ctx: &GpuContext,
        mut encoder: wgpu::CommandEncoder,
    ) -> Result<Vec<u8>, GpuError> {
        let (width, height) = self.size;
        encoder.copy_texture_to_buffer(
            self.texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        let submission = ctx.queue.submit([encoder.finish()]);
        let padded = ctx.read(&self.readback, submission)?;
        Ok(padded
            .chunks(self.padded_row as usize)
            .flat_map(|row| &row[..4 * width as usize])
            .copied()
            .collect())
    }
}

/// Writes RGBA `pixels` of `size` to `path` as a PNG, atomically.
///
/// # Errors
/// The file cannot be encoded or written.
pub fn write_png(path: &Path, size: (u32, u32), pixels: &[u8]) -> std::io::Result<()> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, size.0, size.1);
    encoder.set_color(png::ColorType::Rgba);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(pixels))
        .map_err(std::io::Error::other)?;
    crate::fsutil::write_atomic(path, &bytes)
}
