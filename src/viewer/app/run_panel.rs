//! The panel's top: the race's line, Play / Step / Reset, the control period, the Record toggle,
//! then every section below in order (the settings file and the disturbances among them), and
//! what the flying controller reports.

use std::sync::Arc;

use eframe::egui;

use super::RaceApp;
use crate::viewer::editor::EditorAction;

impl RaceApp {
    pub(super) fn panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("mppi-racing");
        ui.label(format!(
            "{} · lap {} · t = {:.2} s · {}/{} gates",
            self.track.name,
            self.sim.lap() + 1,
            self.sim.time_s(),
            self.sim.progress().gates_passed,
            self.sim.progress().gates_total
        ));
        ui.horizontal(|ui| {
            if ui
                .button(if self.playing { "Pause" } else { "Play" })
                .clicked()
            {
                self.playing = !self.playing;
            }
            if ui.button("Step").clicked() {
                self.step();
            }
            if ui.button("Reset").clicked()
                && let Err(e) = self.reset()
            {
                self.refused = Some(e.to_string());
            }
        });
        ui.add(egui::Slider::new(&mut self.steps_per_frame, 1..=10).text("control steps / frame"));
        let mut period_ms = self.sim.control_period_s() * 1e3;
        if ui
            .add(
                egui::Slider::new(&mut period_ms, 1.0..=50.0)
                    .step_by(1.0)
                    .text("control period (ms)"),
            )
            .changed()
        {
            self.refused = self.sim.set_control_period(period_ms * 1e-3).err();
        }
        ui.horizontal(|ui| {
            let label = if self.recording.is_some() {
                "Stop recording"
            } else {
                "Record"
            };
            if ui.button(label).clicked() {
                self.toggle_recording();
            }
            ui.add_enabled(
                self.recording.is_none(),
                egui::TextEdit::singleline(&mut self.record_to)
                    .hint_text("file.rrd, or empty: the Rerun viewer"),
            );
        });
        ui.separator();
        self.objective_panel(ui);
        ui.separator();
        self.mppi_panel(ui);
        ui.add(egui::Slider::new(&mut self.fan_stride, 1..=64).text("draw every n-th sample"));
        ui.checkbox(&mut self.follow, "camera follows the drone");
        ui.separator();
        self.status(ui);
        ui.separator();
        let title = if self.settings_unsaved() {
            "Settings file · unsaved"
        } else {
            "Settings file"
        };
        egui::CollapsingHeader::new(title)
            .id_salt("settings file")
            .show(ui, |ui| self.settings_panel(ui));
        ui.separator();
        egui::CollapsingHeader::new("Disturbances").show(ui, |ui| self.disturbances_panel(ui));
        ui.separator();
        egui::CollapsingHeader::new("Track editor")
            .open(std::mem::take(&mut self.open_editor).then_some(true))
            .show(ui, |ui| {
                match self.editor.ui(ui, &self.quad, self.reference.as_ref()) {
                    EditorAction::None => {}
                    EditorAction::Fly => self.fly_edited_track(),
                    EditorAction::Reference(trajectory) => {
                        self.reference = Some(Arc::new(*trajectory));
                        self.reference_file = None; // the replan is not on disk
                        self.fly_edited_track();
                        if self.reference.is_none() {
                            self.editor.message = Some(
                                "the track changed during the replan: its reference does not fly \
                             the edit; replan again"
                                    .to_owned(),
                            );
                        }
                    }
                }
            });
        ui.separator();
        self.lap_timer(ui);
        if let Some(report) = &self.report {
            ui.separator();
            ui.monospace(report.summary());
        }
    }

    /// What the flying controller reports: solver, where it runs, step and frame time, and its
    /// solver's own figures (the QP's status, or MPPI's cost and effective sample size).
    fn status(&self, ui: &mut egui::Ui) {
        let active = self.active();
        let d = active.diagnostics();
        ui.label(format!(
            "{} on {} ({})",
            active.solver(),
            active.backend(),
            active.adapter()
        ));
        ui.label(format!(
            "{} step {:.2} ms · frame {:.1} ms",
            active.solver(),
            d.solve_s * 1e3,
            self.frame_ms
        ));
        match d.solver_status {
            Some(status) => ui.label(format!(
                "QP {status} in {} iterations · cost {:.2}",
                d.solver_iterations, d.min_cost
            )),
            None => ui.label(format!(
                "min cost {:.2} · effective samples {:.1}",
                d.min_cost, d.effective_samples
            )),
        };
    }
}
