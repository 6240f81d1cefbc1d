//! The whole window rendered headless (`gui --screenshot --window`): egui's output drawn by
//! `egui_wgpu::Renderer` into an offscreen target on the shared device, frame after frame.

use std::sync::Arc;
use std::time::Instant;

use eframe::egui;
use eframe::egui_wgpu;

use super::RaceApp;
use crate::gpu::GpuContext;
use crate::render::{OFFSCREEN_FORMAT, Offscreen};
use crate::track::Track;
use crate::viewer::{RaceSetup, ViewerError};

/// Renders `frames` frames of the whole window (panel, plots, viewport with the fan) headless at
/// `size` on the shared device and writes the last one to `path` as a PNG: `gui --screenshot
/// --window`. Returns the mean wall time per frame, ms: building and submitting it (one frame's
/// GPU work overlaps the next one's building).
///
/// # Errors
/// No GPU adapter, the renderer or the readback failed, or the file cannot be written.
pub fn window_screenshot(
    track: &Track,
    setup: RaceSetup,
    frames: usize,
    size: (u32, u32),
    path: &std::path::Path,
) -> Result<f64, ViewerError> {
    let ctx = GpuContext::new()?;
    let mut app = RaceApp::new(Arc::clone(&ctx), track, setup)?;
    // What eframe would hold: the egui renderer on our device, drawing into an offscreen target.
    let render_state = egui_wgpu::RenderState {
        adapter: ctx.adapter.clone(),
        available_adapters: Vec::new(),
        instance: ctx.instance.clone(),
        device: ctx.device.clone(),
        queue: ctx.queue.clone(),
        target_format: OFFSCREEN_FORMAT,
        renderer: Arc::new(egui::mutex::RwLock::new(egui_wgpu::Renderer::new(
            &ctx.device,
            OFFSCREEN_FORMAT,
            egui_wgpu::RendererOptions::default(),
        ))),
    };
    let target = Offscreen::new(&ctx, size.0, size.1);
    let egui_ctx = egui::Context::default();
    let started = Instant::now();
    for _ in 0..frames.max(1) {
        render_frame(&mut app, &egui_ctx, &render_state, &target, size);
    }
    let frame_ms = started.elapsed().as_secs_f64() * 1e3 / frames.max(1) as f64;
    let readback = ctx
        .device
        .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
            label: Some("window screenshot readback"),
        });
    let pixels = target.read(&ctx, readback)?;
    crate::render::write_png(path, size, &pixels).map_err(|source| ViewerError::Write {
        path: path.display().to_string(),
        source,
    })?;
    Ok(frame_ms)
}

/// One frame of the window, `app`'s, laid out by `egui_ctx` at `size` and drawn by
/// `render_state`'s egui renderer into `target`: what eframe does for a frame on screen.
fn render_frame(
    app: &mut RaceApp,
    egui_ctx: &egui::Context,
    render_state: &egui_wgpu::RenderState,
    target: &Offscreen,
    size: (u32, u32),
) {
    let screen = egui_wgpu::ScreenDescriptor {
        size_in_pixels: [size.0, size.1],
        pixels_per_point: 1.0,
    };
    let input = egui::RawInput {
        screen_rect: Some(egui::Rect::from_min_size(
            egui::Pos2::ZERO,
            egui::vec2(size.0 as f32, size.1 as f32),
        )),
        ..Default::default()
    };
    let output = egui_ctx.run_ui(input, |ui| app.frame_ui(ui, Some(render_state)));
    let primitives = egui_ctx.tessellate(output.shapes, output.pixels_per_point);
    let mut renderer = render_state.renderer.write();
    for (id, deltas) in &output.textures_delta.set {
        for delta in deltas {
            renderer.update_texture(&render_state.device, &render_state.queue, *id, delta);
        }
    }
    let mut frame_encoder =
        render_state
            .device
            .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
                label: Some("window screenshot"),
            });
    let callbacks = renderer.update_buffers(
        &render_state.device,
        &render_state.queue,
        &mut frame_encoder,
        &primitives,
        &screen,
    );
    {
        let mut pass = frame_encoder
            .begin_render_pass(&eframe::wgpu::RenderPassDescriptor {
                label: Some("egui"),
                color_attachments: &[Some(eframe::wgpu::RenderPassColorAttachment {
                    view: target.view(),
                    resolve_target: None,
                    depth_slice: None,
                    ops: eframe::wgpu::Operations {
                        load: eframe::wgpu::LoadOp::Clear(eframe::wgpu::Color::BLACK),
                        store: eframe::wgpu::StoreOp::Store,
                    },
                })],
                ..Default::default()
            })
            .forget_lifetime();
        renderer.render(&mut pass, &primitives, &screen);
    }
    for id in &output.textures_delta.free {
        renderer.free_texture(id);
    }
    render_state
        .queue
        .submit(callbacks.into_iter().chain([frame_encoder.finish()]));
}
