//! The 3D viewport: the scene rendered offscreen on the shared device and shown as an egui image,
//! and the camera driven by the pointer.

use eframe::egui;
use eframe::egui_wgpu;

use super::RaceApp;
use crate::controller::Controller;
use crate::model::P;
use crate::render::Offscreen;
use crate::viewer::scene_lines;

impl RaceApp {
    /// The viewport's pointer: the gates first ([`RaceApp::gate_input`]); other drags orbit,
    /// right-, middle- or shift-drag pans, scroll zooms; the follow camera keeps the drone at the
    /// centre.
    fn camera_input(&mut self, ui: &egui::Ui, response: &egui::Response) {
        if self.gate_input(ui, response) {
            return;
        }
        if self.follow {
            let x = self.sim.state();
            self.camera.target = glam::Vec3::new(x[P] as f32, x[P + 1] as f32, x[P + 2] as f32);
        }
        let drag = response.drag_delta();
        let panning = response.dragged_by(egui::PointerButton::Secondary)
            || response.dragged_by(egui::PointerButton::Middle)
            || ui.input(|i| i.modifiers.shift);
        if panning {
            // Pan: move the target in the ground plane, along the view's right and forward
            // directions, by the drag scaled with the distance (a pixel is about the same
            // ground distance at any zoom).
            self.follow = false;
            let scale = 0.0015 * self.camera.distance;
            let (sin, cos) = self.camera.yaw.sin_cos();
            let right = glam::Vec3::new(-sin, cos, 0.0);
            let forward = glam::Vec3::new(-cos, -sin, 0.0);
            self.camera.target += scale * (-drag.x * right + drag.y * forward);
        } else {
            self.camera.yaw -= 0.01 * drag.x;
            self.camera.pitch = (self.camera.pitch + 0.01 * drag.y).clamp(0.05, 1.5);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            self.camera.distance = (self.camera.distance * (-0.002 * scroll).exp()).max(1.0);
        }
    }

    pub(super) fn viewport(
        &mut self,
        ui: &mut egui::Ui,
        render_state: Option<&egui_wgpu::RenderState>,
    ) {
        let size = ui.available_size();
        let response = ui.allocate_rect(
            egui::Rect::from_min_size(ui.cursor().min, size),
            egui::Sense::click_and_drag(),
        );
        self.viewport_rect = response.rect;
        self.camera_input(ui, &response);
        let Some(render_state) = render_state else {
            return;
        };
        let ppp = ui.ctx().pixels_per_point();
        let pixels = (
            ((size.x * ppp) as u32).max(16),
            ((size.y * ppp) as u32).max(16),
        );
        if self.target.as_ref().is_none_or(|(t, _)| t.size() != pixels) {
            let offscreen = Offscreen::new(&self.ctx, pixels.0, pixels.1);
            let mut egui_renderer = render_state.renderer.write();
            let id = match self.target.take() {
                Some((_, id)) => {
                    egui_renderer.update_egui_texture_from_wgpu_texture(
                        &self.ctx.device,
                        offscreen.view(),
                        eframe::wgpu::FilterMode::Linear,
                        id,
                    );
                    id
                }
                None => egui_renderer.register_native_texture(
                    &self.ctx.device,
                    offscreen.view(),
                    eframe::wgpu::FilterMode::Linear,
                ),
            };
            self.target = Some((offscreen, id));
        }
        let Some((offscreen, id)) = &self.target else {
            return;
        };
        // While the editor holds a valid change, its gates are drawn: the edit is seen at once.
        let preview;
        let frames = if self.editor.track != self.track && self.editor.problem().is_none() {
            preview = self.editor.track.frames();
            &preview
        } else {
            &self.frames
        };
        let mut lines = scene_lines(
            frames,
            &self.quad,
            self.sim.state(),
            self.active().diagnostics(),
            &self.trail,
            &self.reference_points,
        );
        // The wind and gusts on the drone: an arrow of 1 m per 0.5 g of force.
        let force = self.sim.external_force();
        if force.length() > 1e-9 {
            let at = crate::model::position_of(self.sim.state());
            let weight = self.quad.mass_kg * crate::model::GRAVITY;
            lines.wind_arrow(at, at + force / weight * 2.0);
        }
        // The fan is MPPI's sampled trajectories; the OCP samples none.
        let fan = if self.ocp.is_some() {
            None
        } else {
            self.mppi.fan().map(|f| (f, self.fan_stride))
        };
        let mut encoder =
            self.ctx
                .device
                .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
                    label: Some("viewport"),
                });
        self.renderer.draw(
            &mut encoder,
            offscreen.view(),
            offscreen.size(),
            &self.camera,
            &lines,
            fan,
        );
        self.ctx.queue.submit([encoder.finish()]);
        ui.put(
            response.rect,
            egui::Image::new(egui::load::SizedTexture::new(*id, size)),
        );
    }
}
