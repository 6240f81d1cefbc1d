//! The lap timer: lap times and gate splits of the race so far, and the gap to the reference.

use eframe::egui;

use super::RaceApp;
use crate::sim;

impl RaceApp {
    /// Lap times and gate splits of the race so far, and how far behind the reference each lap's
    /// last pass is when the race has one.
    pub(super) fn lap_timer(&self, ui: &mut egui::Ui) {
        let gates = self.track.gates.len();
        let passes = self.sim.passes();
        let gap = |pass: usize| {
            self.reference_passes
                .get(pass)
                .map(|r| format!("{:+.2}", passes[pass].time_s - r.time_s))
        };
        egui::Grid::new("lap timer").striped(true).show(ui, |ui| {
            ui.label("lap");
            ui.label("time (s)");
            ui.label("gate splits (s)");
            if !self.reference_passes.is_empty() {
                ui.label("gap (s)").on_hover_text(
                    "how far behind the reference the lap's last gate pass is (negative: ahead)",
                );
            }
            ui.end_row();
            let mut lap_start = 0.0;
            let mut rows: Vec<&[sim::GatePass]> = passes.chunks(gates).collect();
            // A lap just begun has no pass yet but is timed already.
            if passes.len().is_multiple_of(gates) && !self.sim.over() {
                rows.push(&[]);
            }
            for (lap, chunk) in rows.into_iter().enumerate() {
                let mut previous = lap_start;
                let splits: Vec<String> = chunk
                    .iter()
                    .map(|p| {
                        let split = p.time_s - previous;
                        previous = p.time_s;
                        format!("{split:.2}")
                    })
                    .collect();
                ui.label(format!("{}", lap + 1));
                if chunk.len() == gates {
                    ui.label(format!("{:.2}", previous - lap_start));
                    lap_start = previous;
                } else {
                    ui.label(format!("{:.2}…", self.sim.time_s() - lap_start));
                }
                ui.label(splits.join(" "));
                if !self.reference_passes.is_empty() {
                    let last = chunk.last().map(|_| lap * gates + chunk.len() - 1);
                    ui.label(last.and_then(gap).unwrap_or_default());
                }
                ui.end_row();
            }
        });
    }
}
