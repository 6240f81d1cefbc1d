//! The Disturbances section of the panel: the plant's perturbations as sliders, applied at the
//! next control step (the controllers are not told), and a Push of chosen size — so a person can
//! poke the drone and watch the fan of samples recover.

use eframe::egui;
use glam::DVec3;

use super::RaceApp;
use crate::model::V;

impl RaceApp {
    /// The plant's sliders and the Push button.
    pub(super) fn disturbances_panel(&mut self, ui: &mut egui::Ui) {
        let mut plant = self.sim.plant().clone();
        ui.label("The plant, not told to the controllers (applied at the next step)");
        ui.add(egui::Slider::new(&mut plant.mass_scale, 0.5..=1.5).text("mass ×"));
        ui.add(egui::Slider::new(&mut plant.thrust_scale, 0.5..=1.5).text("thrust ×"));
        ui.add(egui::Slider::new(&mut plant.rotor_scale[2], 0.3..=1.0).text("rotor 3 thrust ×"));
        ui.add(egui::Slider::new(&mut plant.motor_lag_ms, 0.0..=60.0).text("motor lag (ms)"));
        ui.add(egui::Slider::new(&mut plant.drag_scale, 0.0..=3.0).text("drag × D"));
        ui.add(egui::Slider::new(&mut plant.wind_g[0], -1.0..=1.0).text("wind x (g)"));
        ui.add(egui::Slider::new(&mut plant.wind_g[1], -1.0..=1.0).text("wind y (g)"));
        ui.add(egui::Slider::new(&mut plant.gust_g, 0.0..=1.0).text("gusts (g)"));
        ui.add(egui::Slider::new(&mut plant.torque_nm[0], -0.05..=0.05).text("torque x (N·m)"));
        ui.add(
            egui::Slider::new(&mut plant.latency_ms, 0.0..=60.0)
                .step_by(1.0)
                .text("latency (ms)"),
        );
        ui.add(
            egui::Slider::new(&mut plant.command_delay_ms, 0.0..=40.0)
                .step_by(1.0)
                .text("command delay (ms)"),
        );
        ui.add(
            egui::Slider::new(&mut plant.noise_position_m, 0.0..=0.1).text("position noise (m)"),
        );
        ui.add(
            egui::Slider::new(&mut plant.noise_velocity_m_s, 0.0..=0.3)
                .text("velocity noise (m/s)"),
        );
        if plant != *self.sim.plant() {
            self.refused = self.sim.set_plant(plant).err();
        }
        ui.horizontal(|ui| {
            ui.add(egui::Slider::new(&mut self.push_m_s, 0.5..=10.0).text("push (m/s)"));
            if ui.button("Push").clicked() {
                self.push();
            }
        });
        if ui.button("No disturbance").clicked() {
            self.refused = self
                .sim
                .set_plant(crate::sim::Plant {
                    seed: self.sim.plant().seed,
                    ..crate::sim::Plant::default()
                })
                .err();
        }
    }

    /// Pushes the drone: its velocity changes by the push's size, sideways to its flight (or
    /// along x when hovering), the direction turning a quarter round with each push.
    pub fn push(&mut self) {
        let x = self.sim.state();
        let v = DVec3::new(x[V], x[V + 1], 0.0);
        let ahead = if v.length() > 0.1 {
            v.normalize_or(DVec3::X)
        } else {
            DVec3::X
        };
        let angle = std::f64::consts::FRAC_PI_2 * f64::from(self.pushes % 4 + 1);
        let (s, c) = angle.sin_cos();
        let dir = DVec3::new(c * ahead.x - s * ahead.y, s * ahead.x + c * ahead.y, 0.0);
        self.sim.push(dir * self.push_m_s);
        self.pushes += 1;
    }
}
