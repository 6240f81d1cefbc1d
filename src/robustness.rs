//! How the controllers hold up when the drone is not the model they plan with: the grid of plant
//! perturbations (`mppi-racing robustness`), one at a time at each level plus a combined
//! "realistic" plant, and its report — per perturbation, level and controller: finished,
//! crashed and missed runs, the time ratio, the waypoint distance and the tracking RMSE — as a
//! Markdown table, a CSV file and a figure (finish rate and time ratio against the level, one line
//! per controller). Crashes are scored apart from errors, as Sun et al. (T-RO 2022) score them.

use std::fmt::Write as _;

use plotters::prelude::*;
use serde::Serialize;

use crate::sim::RunReport;
use crate::stats::{Spread, mean};

/// The controllers compared: (solver, objective), as `fly --solver`, `--objective` name them.
pub const CONTROLLERS: [(&str, &str); 5] = [
    ("mppi", "gate"),
    ("mppi", "tracking"),
    ("mppi", "contouring"),
    ("ocp", "tracking"),
    ("ocp", "contouring"),
];

/// One cell of the grid: a perturbation at one level, as the `fly` plant flags that make it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Level {
    /// The perturbation (`mass`, `thrust`, …, `realistic`, `none`).
    pub perturbation: &'static str,
    /// Its level, as the table shows it (`+20 %`, `30 ms`).
    pub label: String,
    /// Its level as a number, for the figure's x axis.
    pub value: f64,
    /// The `fly` flags that set it.
    pub flags: Vec<String>,
}

fn level(perturbation: &'static str, label: String, value: f64, flags: &[String]) -> Level {
    Level {
        perturbation,
        label,
        value,
        flags: flags.to_vec(),
    }
}

/// The default grid: the unperturbed plant, then each perturbation alone at the levels of Sun et
/// al.'s study (mass and thrust ±10 / 20 / 30 %, drag ×1 / 1.5 / 2, gusts of 0.2 / 0.4 / 0.6 g,
/// torques of 0.01–0.03 N·m, latencies of 10 / 30 / 50 ms) and of real racing hardware (a weak
/// motor, a 10–50 ms motor lag, command delays, sensor noise), then the realistic plant: +10 %
/// mass, −10 % thrust, 30 ms motor lag, drag ×1, 20 ms latency and small noise.
#[must_use]
pub fn default_grid() -> Vec<Level> {
    let percent = |v: f64| format!("{v:+} %");
    let ms = |v: f64| format!("{v} ms");
    let times = |v: f64| format!("×{v}");
    // (perturbation, its flag, its levels, the label of a level, the flag's value at a level)
    let one_knob: [(
        &'static str,
        &str,
        &[f64],
        &dyn Fn(f64) -> String,
        &dyn Fn(f64) -> String,
    ); 10] = [
        (
            "mass",
            "mass-scale",
            &[-30.0, -20.0, -10.0, 10.0, 20.0, 30.0],
            &percent,
            &|v| format!("{}", 1.0 + v / 100.0),
        ),
        (
            "thrust",
            "thrust-scale",
            &[-30.0, -20.0, -10.0, 10.0, 20.0, 30.0],
            &percent,
            &|v| format!("{}", 1.0 + v / 100.0),
        ),
        (
            "weak rotor",
            "rotor-scale",
            &[-10.0, -20.0, -30.0],
            &percent,
            &|v| format!("1,1,{},1", 1.0 + v / 100.0),
        ),
        (
            "motor lag",
            "motor-lag-ms",
            &[10.0, 30.0, 50.0],
            &ms,
            &|v| format!("{v}"),
        ),
        ("drag", "drag-scale", &[1.0, 1.5, 2.0], &times, &|v| {
            format!("{v}")
        }),
        (
            "gusts",
            "gust-g",
            &[0.2, 0.4, 0.6],
            &|v| format!("{v} g"),
            &|v| format!("{v}"),
        ),
        (
            "torque",
            "torque-nm",
            &[0.01, 0.02, 0.03],
            &|v| format!("{v} N·m"),
            &|v| format!("{v},0,0"),
        ),
        ("latency", "latency-ms", &[10.0, 30.0, 50.0], &ms, &|v| {
            format!("{v}")
        }),
        (
            "command delay",
            "command-delay-ms",
            &[20.0, 40.0],
            &ms,
            &|v| format!("{v}"),
        ),
        ("noise", "", &[1.0, 2.0], &times, &|v| format!("{v}")),
    ];
    let mut grid = vec![level("none", "–".into(), 0.0, &[])];
    for (perturbation, flag, levels, label, value) in one_knob {
        for &v in levels {
            let flags = if perturbation == "noise" {
                noise(v)
            } else {
                vec![format!("--{flag}"), value(v)]
            };
            grid.push(level(perturbation, label(v), v, &flags));
        }
    }
    grid.push(level("realistic", "combined".into(), 1.0, &realistic()));
    grid
}

/// The sensor noise at `k` times (0.02 m, 0.05 m/s, 0.01 rad, 0.05 rad/s).
fn noise(k: f64) -> Vec<String> {
    [
        ("noise-position-m", 0.02),
        ("noise-velocity-m-s", 0.05),
        ("noise-attitude-rad", 0.01),
        ("noise-body-rate-rad-s", 0.05),
    ]
    .iter()
    .flat_map(|(flag, sigma)| [format!("--{flag}"), format!("{}", sigma * k)])
    .collect()
}

/// The realistic plant's flags: +10 % mass, −10 % thrust, 30 ms motor lag, drag ×1, 20 ms
/// latency, small sensor noise.
#[must_use]
pub fn realistic() -> Vec<String> {
    [
        ("mass-scale", "1.1"),
        ("thrust-scale", "0.9"),
        ("motor-lag-ms", "30"),
        ("drag-scale", "1"),
        ("latency-ms", "20"),
        ("noise-position-m", "0.01"),
        ("noise-velocity-m-s", "0.02"),
        ("noise-attitude-rad", "0.005"),
        ("noise-body-rate-rad-s", "0.02"),
    ]
    .iter()
    .flat_map(|(k, v)| [format!("--{k}"), (*v).to_owned()])
    .collect()
}

/// One run of the grid.
#[derive(Clone, Debug, Serialize)]
pub struct RobustnessRun {
    /// Its cell.
    pub level: Level,
    /// `mppi-racing fly …`, the command that reproduces it.
    pub command: String,
    /// What it measured.
    pub report: RunReport,
}

/// One row: a controller at one level of a perturbation, over the tracks and seeds.
#[derive(Clone, Debug, Serialize)]
pub struct RobustnessRow {
    /// The perturbation.
    pub perturbation: &'static str,
    /// Its level.
    pub level: String,
    /// Its level as a number.
    pub value: f64,
    /// `solver objective`, e.g. `mppi gate`.
    pub controller: String,
    /// Runs flown.
    pub runs: usize,
    /// Runs that passed every gate.
    pub finished: usize,
    /// Runs that crashed (the ground, a gate's frame).
    pub crashed: usize,
    /// Misses over all runs.
    pub gates_missed: usize,
    /// Runs that ended otherwise: out of time, a failed controller, a diverged state.
    pub errors: usize,
    /// Time ratio over the finished runs.
    pub time_ratio: Option<Spread>,
    /// Mean waypoint distance over the runs, m.
    pub waypoint_dist_mean_m: Option<f64>,
    /// Tracking RMSE over the finished runs, m (tracking only).
    pub tracking_rmse_m: Option<Spread>,
}

/// The rows of `runs`, in the grid's order and then the controllers'.
#[must_use]
pub fn summarise(runs: &[RobustnessRun]) -> Vec<RobustnessRow> {
    let mut cells: Vec<(&Level, String)> = Vec::new();
    for run in runs {
        let controller = format!("{} {}", run.report.solver, run.report.objective);
        if !cells
            .iter()
            .any(|(l, c)| *l == &run.level && *c == controller)
        {
            cells.push((&run.level, controller));
        }
    }
    cells
        .into_iter()
        .map(|(level, controller)| {
            let reports: Vec<&RunReport> = runs
                .iter()
                .filter(|r| {
                    &r.level == level
                        && format!("{} {}", r.report.solver, r.report.objective) == controller
                })
                .map(|r| &r.report)
                .collect();
            let finished: Vec<&&RunReport> = reports.iter().filter(|r| r.finished).collect();
            RobustnessRow {
                perturbation: level.perturbation,
                level: level.label.clone(),
                value: level.value,
                controller,
                runs: reports.len(),
                finished: finished.len(),
                crashed: reports.iter().filter(|r| r.crashed).count(),
                gates_missed: reports.iter().map(|r| r.gates_missed).sum(),
                errors: reports.iter().filter(|r| !r.finished && !r.crashed).count(),
                time_ratio: Spread::of(finished.iter().filter_map(|r| r.time_ratio)),
                waypoint_dist_mean_m: mean(reports.iter().filter_map(|r| r.waypoint_dist_mean_m)),
                tracking_rmse_m: Spread::of(finished.iter().filter_map(|r| r.tracking_rmse_m)),
            }
        })
        .collect()
}

fn spread(s: Option<Spread>, decimals: usize) -> String {
    s.map_or_else(
        || "–".to_owned(),
        |s| {
            format!(
                "{:.d$} ({:.d$}–{:.d$})",
                s.median,
                s.min,
                s.max,
                d = decimals
            )
        },
    )
}

/// The rows as a Markdown table.
#[must_use]
pub fn markdown(rows: &[RobustnessRow]) -> String {
    let mut md = String::from(
        "| perturbation | level | controller | finished | crashed | missed | errors | time ratio | waypoint mean (m) | tracking RMSE (m) |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {}/{} | {} | {} | {} | {} | {} | {} |",
            r.perturbation,
            r.level,
            r.controller,
            r.finished,
            r.runs,
            r.crashed,
            r.gates_missed,
            r.errors,
            spread(r.time_ratio, 3),
            r.waypoint_dist_mean_m
                .map_or_else(|| "–".to_owned(), |w| format!("{w:.3}")),
            spread(r.tracking_rmse_m, 3),
        );
    }
    md
}

/// The rows as CSV, one column per number.
#[must_use]
pub fn csv(rows: &[RobustnessRow]) -> String {
    let mut csv = String::from(
        "perturbation,level,value,controller,runs,finished,crashed,gates_missed,errors,\
         time_ratio_min,time_ratio_median,time_ratio_max,waypoint_dist_mean_m,\
         tracking_rmse_median_m\n",
    );
    let opt = |v: Option<f64>| v.map(|v| format!("{v}")).unwrap_or_default();
    for r in rows {
        let _ = writeln!(
            csv,
            "{},\"{}\",{},{},{},{},{},{},{},{},{},{},{},{}",
            r.perturbation,
            r.level,
            r.value,
            r.controller,
            r.runs,
            r.finished,
            r.crashed,
            r.gates_missed,
            r.errors,
            opt(r.time_ratio.map(|s| s.min)),
            opt(r.time_ratio.map(|s| s.median)),
            opt(r.time_ratio.map(|s| s.max)),
            opt(r.waypoint_dist_mean_m),
            opt(r.tracking_rmse_m.map(|s| s.median)),
        );
    }
    csv
}

/// The figure: for each perturbation with levels (not `none` or `realistic`), the finish rate
/// and the median time ratio against the level, one line per controller. Returns PNG bytes.
///
/// # Errors
/// A drawing or encoding failure, as text.
pub fn figure(rows: &[RobustnessRow]) -> Result<Vec<u8>, String> {
    crate::paper::register_font();
    let mut kinds: Vec<&str> = Vec::new();
    for r in rows {
        if !["none", "realistic"].contains(&r.perturbation) && !kinds.contains(&r.perturbation) {
            kinds.push(r.perturbation);
        }
    }
    let (w, h) = (900u32, 260 * kinds.len().max(1) as u32);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        let err = |e: DrawingAreaErrorKind<_>| format!("{e}");
        root.fill(&WHITE).map_err(err)?;
        let panels = root.split_evenly((kinds.len().max(1), 2));
        for (k, kind) in kinds.iter().enumerate() {
            // The unperturbed plant is every perturbation's level 0.
            let nominal = rows
                .iter()
                .filter(|r| r.perturbation == "none")
                .map(|r| RobustnessRow {
                    value: 0.0,
                    ..r.clone()
                });
            let mut of_kind: Vec<RobustnessRow> = rows
                .iter()
                .filter(|r| r.perturbation == *kind)
                .cloned()
                .chain(nominal)
                .collect();
            of_kind.sort_by(|a, b| a.value.total_cmp(&b.value));
            let x_min = of_kind
                .iter()
                .map(|r| r.value)
                .fold(f64::INFINITY, f64::min);
            let x_max = of_kind
                .iter()
                .map(|r| r.value)
                .fold(f64::NEG_INFINITY, f64::max);
            let span = (x_max - x_min).max(1e-9);
            let x_range = (x_min - 0.05 * span)..(x_max + 0.05 * span);
            let ratio_max = of_kind
                .iter()
                .filter_map(|r| r.time_ratio.map(|s| s.median))
                .fold(1.2_f64, f64::max);
            for (col, (caption, y_range)) in [
                (format!("{kind}: finish rate"), 0.0..1.05),
                (format!("{kind}: median time ratio"), 0.9..ratio_max * 1.05),
            ]
            .into_iter()
            .enumerate()
            {
                let mut chart = ChartBuilder::on(&panels[2 * k + col])
                    .caption(caption, ("sans-serif", 16))
                    .margin(8)
                    .x_label_area_size(24)
                    .y_label_area_size(40)
                    .build_cartesian_2d(x_range.clone(), y_range)
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .label_style(("sans-serif", 12))
                    .draw()
                    .map_err(err)?;
                for (c, (solver, objective)) in CONTROLLERS.iter().enumerate() {
                    let name = format!("{solver} {objective}");
                    let colour = Palette99::pick(c).to_rgba();
                    let points: Vec<(f64, f64)> = of_kind
                        .iter()
                        .filter(|r| r.controller == name)
                        .filter_map(|r| {
                            let y = if col == 0 {
                                Some(r.finished as f64 / r.runs.max(1) as f64)
                            } else {
                                r.time_ratio.map(|s| s.median)
                            };
                            y.map(|y| (r.value, y))
                        })
                        .collect();
                    chart
                        .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
                        .map_err(err)?
                        .label(name)
                        .legend(move |(x, y)| {
                            PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2))
                        });
                    chart
                        .draw_series(
                            points
                                .into_iter()
                                .map(|p| Circle::new(p, 3, colour.filled())),
                        )
                        .map_err(err)?;
                }
                if k == 0 && col == 0 {
                    chart
                        .configure_series_labels()
                        .label_font(("sans-serif", 12))
                        .background_style(WHITE.mix(0.8))
                        .border_style(BLACK)
                        .position(SeriesLabelPosition::LowerLeft)
                        .draw()
                        .map_err(err)?;
                }
            }
        }
        root.present().map_err(err)?;
    }
    crate::paper::encode_png(&rgb, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(
        level: &Level,
        objective: &str,
        finished: bool,
        crashed: bool,
        ratio: f64,
    ) -> RobustnessRun {
        RobustnessRun {
            level: level.clone(),
            command: String::new(),
            report: RunReport {
                solver: "mppi".into(),
                objective: objective.into(),
                finished,
                crashed,
                time_ratio: Some(ratio),
                waypoint_dist_mean_m: Some(0.3),
                ..RunReport::default()
            },
        }
    }

    #[test]
    fn the_grid_holds_every_perturbation_and_the_realistic_plant() {
        let grid = default_grid();
        let kinds: Vec<&str> = grid.iter().map(|l| l.perturbation).collect();
        for kind in [
            "none",
            "mass",
            "thrust",
            "weak rotor",
            "motor lag",
            "drag",
            "gusts",
            "torque",
            "latency",
            "command delay",
            "noise",
            "realistic",
        ] {
            assert!(kinds.contains(&kind), "{kind}");
        }
        assert_eq!(kinds.iter().filter(|k| **k == "mass").count(), 6);
        let realistic = grid.last().unwrap();
        assert!(
            realistic
                .flags
                .windows(2)
                .any(|w| w == ["--motor-lag-ms", "30"])
        );
    }

    #[test]
    fn a_row_counts_crashes_apart_from_errors() {
        let grid = default_grid();
        let heavy = &grid[1];
        let runs = [
            run(heavy, "gate", true, false, 1.10),
            run(heavy, "gate", true, false, 1.20),
            run(heavy, "gate", false, true, 9.0),
            run(heavy, "gate", false, false, 9.0),
            run(heavy, "tracking", true, false, 1.0),
        ];
        let rows = summarise(&runs);
        assert_eq!(rows.len(), 2);
        let gate = &rows[0];
        assert_eq!(
            (gate.runs, gate.finished, gate.crashed, gate.errors),
            (4, 2, 1, 1)
        );
        let ratio = gate.time_ratio.unwrap();
        assert!((ratio.median - 1.15).abs() < 1e-12 && (ratio.max - 1.20).abs() < 1e-12);
        assert!(markdown(&rows).contains("| mass | -30 % | mppi gate | 2/4 | 1 | 0 | 1 |"));
        assert_eq!(csv(&rows).lines().count(), 3);
        let png = figure(&rows).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
