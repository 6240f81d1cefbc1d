//! The MPPI section of the panel: the backend menu and λ, σ, M, K, Δt, the iterations, σ's decay
//! and the horizon's stretch, applied at the next control step when valid.

use eframe::egui;

use super::RaceApp;
use crate::mppi::MppiParams;

impl RaceApp {
    /// MPPI's backend and parameters, applied at the next control step when valid (refused with
    /// the reason).
    pub(super) fn mppi_panel(&mut self, ui: &mut egui::Ui) {
        let mut on_cpu = self.on_cpu;
        egui::ComboBox::from_label("MPPI backend")
            .selected_text(if on_cpu {
                "CPU (lanes + rayon)"
            } else {
                "GPU (shared device)"
            })
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut on_cpu, false, "GPU (shared device)");
                ui.selectable_value(&mut on_cpu, true, "CPU (lanes + rayon)");
            });
        if on_cpu != self.on_cpu {
            // Rebuilt on the other backend, warm-started from the running plan (it flies at the
            // next control step, or when the solver menu returns to MPPI).
            self.on_cpu = on_cpu;
            match self.controller(self.objective, &self.objective_params) {
                Ok(mut mppi) => {
                    mppi.continue_plan(&self.mppi);
                    self.edited.sigma = mppi.params().sigma;
                    self.mppi = mppi;
                }
                Err(e) => {
                    self.on_cpu = !on_cpu;
                    self.refused = Some(e.to_string());
                }
            }
        }
        ui.label("MPPI (applied at the next control step)");
        let mut edited = self.edited.clone();
        ui.add(
            egui::Slider::new(&mut edited.lambda, 0.01..=100.0)
                .logarithmic(true)
                .text("λ"),
        );
        ui.add(
            egui::Slider::new(&mut edited.sigma.collective, 0.0..=60.0).text("σ collective (N/s)"),
        );
        ui.add(egui::Slider::new(&mut edited.sigma.roll, 0.0..=15.0).text("σ roll (N/s)"));
        ui.add(egui::Slider::new(&mut edited.sigma.pitch, 0.0..=15.0).text("σ pitch (N/s)"));
        ui.add(egui::Slider::new(&mut edited.sigma.yaw, 0.0..=15.0).text("σ yaw (N/s)"));
        ui.add(
            egui::Slider::new(&mut edited.samples, 256..=32768)
                .logarithmic(true)
                .text("samples M"),
        );
        ui.add(egui::Slider::new(&mut edited.horizon, 5..=60).text("horizon K"));
        ui.add(egui::Slider::new(&mut edited.dt_s, 0.005..=0.1).text("Δt (s)"));
        ui.add(egui::Slider::new(&mut edited.iterations, 1..=8).text("iterations per step"));
        ui.add(egui::Slider::new(&mut edited.sigma_decay, 0.1..=1.0).text("σ decay / iteration"));
        ui.add(
            egui::Slider::new(&mut edited.horizon_per_speed_s, 0.0..=0.1)
                .text("horizon (s per m/s)"),
        );
        if edited != self.edited {
            // The sampling an objective brings when it is switched to (its noise, iterations,
            // annealing and stretch) no longer applies once any of them is moved here.
            let sampling =
                |p: &MppiParams| (p.sigma, p.iterations, p.sigma_decay, p.horizon_per_speed_s);
            self.noise_tuned |= sampling(&edited) != sampling(&self.edited);
            self.edited = edited;
            self.refused = self
                .mppi
                .set_params(self.edited.clone())
                .err()
                .map(|e| e.to_string());
        }
        if let Some(reason) = &self.refused {
            ui.colored_label(egui::Color32::LIGHT_RED, format!("refused: {reason}"));
        }
    }
}
