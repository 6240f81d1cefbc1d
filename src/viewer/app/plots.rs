//! The live plots under the viewport: speed, thrusts, solver step time and the optimiser's
//! figures over the last [`PLOT_STEPS`] control steps.

use std::collections::VecDeque;

use eframe::egui;

use super::RaceApp;

/// Control steps kept in the live plots (10 s at 50 Hz).
const PLOT_STEPS: usize = 500;

/// The live plots' series, the last [`PLOT_STEPS`] control steps.
#[derive(Default)]
pub(super) struct Plots {
    /// Per series name, its (time, value) points.
    series: Vec<(&'static str, VecDeque<[f64; 2]>)>,
}

impl Plots {
    pub(super) fn push(&mut self, name: &'static str, t: f64, value: f64) {
        let index = self
            .series
            .iter()
            .position(|(n, _)| *n == name)
            .unwrap_or_else(|| {
                self.series.push((name, VecDeque::new()));
                self.series.len() - 1
            });
        let points = &mut self.series[index].1;
        if points.len() == PLOT_STEPS {
            points.pop_front();
        }
        points.push_back([t, value]);
    }

    /// One plot of the named series.
    fn show(&self, ui: &mut egui::Ui, id: &str, names: &[&str], height: f32) {
        egui_plot::Plot::new(id)
            .height(height)
            .legend(egui_plot::Legend::default())
            .allow_scroll(false)
            .show(ui, |plot| {
                for (name, points) in self.series.iter().filter(|(n, _)| names.contains(n)) {
                    let points: Vec<[f64; 2]> = points.iter().copied().collect();
                    plot.line(egui_plot::Line::new(*name, points));
                }
            });
    }
}

impl RaceApp {
    pub(super) fn plots_ui(&self, ui: &mut egui::Ui) {
        ui.columns(4, |columns| {
            let height = 150.0;
            self.plots.show(
                &mut columns[0],
                "speed",
                &["speed (m/s)", "measured speed (m/s)"],
                height,
            );
            self.plots.show(
                &mut columns[1],
                "thrust",
                &["total thrust (N)", "T1", "T2", "T3", "T4"],
                height,
            );
            self.plots
                .show(&mut columns[2], "solve", &["solver step (ms)"], height);
            self.plots.show(
                &mut columns[3],
                "optimizer",
                &["min cost", "effective samples"],
                height,
            );
        });
    }
}
