//! The objective section of the panel: the solver and objective menus and the running objective's
//! weights; a change rebuilds the controller mid-race when the pointer is released.

use eframe::egui;

use super::RaceApp;
use crate::controller::SolverKind;
use crate::objective::ObjectiveKind;
use crate::ocp;

impl RaceApp {
    /// The objective menu and its weights; a change rebuilds the controller mid-race.
    pub(super) fn objective_panel(&mut self, ui: &mut egui::Ui) {
        let (mut solver, mut kind, mut p) = self
            .pending_objective
            .clone()
            .unwrap_or_else(|| (self.solver(), self.objective, self.objective_params.clone()));
        let was = solver;
        egui::ComboBox::from_label("solver")
            .selected_text(match solver {
                SolverKind::Mppi => "MPPI (sampling)",
                SolverKind::Ocp => "OCP (SQP-RTI, CPU)",
            })
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut solver, SolverKind::Mppi, "MPPI (sampling)");
                ui.selectable_value(&mut solver, SolverKind::Ocp, "OCP (SQP-RTI, CPU)");
            });
        if solver != was {
            // Each solver starts from its own defaults of the weights in which they differ.
            ocp::set_solver_weights(&mut p, solver);
        }
        egui::ComboBox::from_label("objective")
            .selected_text(kind.name())
            .show_ui(ui, |ui| {
                for k in ObjectiveKind::ALL {
                    let enabled = !k.needs_reference() || self.reference.is_some();
                    ui.add_enabled_ui(enabled, |ui| ui.selectable_value(&mut kind, k, k.name()));
                }
            });
        match kind {
            ObjectiveKind::Gate => {
                ui.add(egui::Slider::new(&mut p.gate.q_near, 0.0..=200.0).text("Q_near"));
                ui.add(
                    egui::Slider::new(&mut p.gate.near_threshold_m, 0.1..=5.0)
                        .text("Q_near threshold (m)"),
                );
                ui.add(
                    egui::Slider::new(&mut p.gate.time_weight, 0.0..=100.0)
                        .text("time-to-go (per s)"),
                )
                .on_hover_text(
                    "Charges the horizon's last state the time a point mass needs from it to \
                     its target gate (0: off)",
                );
            }
            ObjectiveKind::Tracking => {
                ui.add(
                    egui::Slider::new(&mut p.tracking.position, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("Q position"),
                );
                ui.add(
                    egui::Slider::new(&mut p.tracking.velocity, 0.0..=100.0)
                        .logarithmic(true)
                        .text("Q velocity"),
                );
                ui.add(
                    egui::Slider::new(&mut p.tracking.attitude, 0.0..=500.0)
                        .logarithmic(true)
                        .text("Q attitude"),
                );
            }
            ObjectiveKind::Contouring => {
                ui.add(
                    egui::Slider::new(&mut p.contouring.progress, 0.0..=50.0).text("μ progress"),
                );
                ui.add(
                    egui::Slider::new(&mut p.contouring.contour, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("q_c contour"),
                );
                ui.add(
                    egui::Slider::new(&mut p.contouring.lag, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("q_l lag"),
                );
            }
        }
        self.pending_objective =
            (solver != self.solver() || kind != self.objective || p != self.objective_params)
                .then_some((solver, kind, p));
        if ui.input(|i| !i.pointer.any_down())
            && let Some((solver, kind, p)) = self.pending_objective.take()
        {
            self.apply_objective(solver, kind, p);
        }
        if let Some(reason) = &self.objective_refused {
            ui.colored_label(egui::Color32::LIGHT_RED, format!("refused: {reason}"));
        }
    }
}
