//! How the controllers hold up when the drone is not the model they plan with: the grid of plant
//! perturbations (`mppi-racing robustness`), one at a time at each level plus a combined
//! "realistic" plant, and its report — per perturbation, level and controller: finished,
//! crashed and missed runs, the time ratio, the waypoint distance and the tracking RMSE — as a
//! Markdown table, a CSV file and a figure (finish rate and time ratio against the level, one line
//! per controller). Crashes are scored apart from errors, as Sun et al. (T-RO 2022) score them.

mod randomized;

use std::fmt::Write as _;

use plotters::prelude::*;
use serde::Serialize;

use crate::sim::RunReport;
use crate::stats::{Spread, mean};

pub use randomized::PlantRanges;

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

impl Level {
    /// Whether runs of `self` and of `other` share a row of the table: the same perturbation at
    /// the same level (every randomized plant of a seed shares one).
    fn same_row(&self, other: &Self) -> bool {
        self.perturbation == other.perturbation && self.label == other.label
    }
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
    let mut grid = vec![level("none", "–".into(), 0.0, &[])];
    for knob in ONE_KNOB {
        for &v in knob.levels {
            let flags = match knob.flag {
                Some(flag) => vec![format!("--{flag}"), (knob.value)(v)],
                None => noise(v),
            };
            grid.push(level(knob.perturbation, (knob.label)(v), v, &flags));
        }
    }
    grid.push(level("realistic", "combined".into(), 1.0, &realistic()));
    grid
}

/// A perturbation that one plant flag sets (the noise sets four).
struct OneKnob {
    perturbation: &'static str,
    /// Its flag (none: the four noise flags).
    flag: Option<&'static str>,
    levels: &'static [f64],
    /// A level as the table labels it.
    label: fn(f64) -> String,
    /// A level as the flag's value.
    value: fn(f64) -> String,
}

fn percent(v: f64) -> String {
    format!("{v:+} %")
}

fn ms(v: f64) -> String {
    format!("{v} ms")
}

fn times(v: f64) -> String {
    format!("×{v}")
}

fn plain(v: f64) -> String {
    format!("{v}")
}

fn scale(v: f64) -> String {
    format!("{}", 1.0 + v / 100.0)
}

const PERCENTS: &[f64] = &[-30.0, -20.0, -10.0, 10.0, 20.0, 30.0];

/// The one-knob perturbations of the grid, in its order.
const ONE_KNOB: [OneKnob; 10] = [
    OneKnob {
        perturbation: "mass",
        flag: Some("mass-scale"),
        levels: PERCENTS,
        label: percent,
        value: scale,
    },
    OneKnob {
        perturbation: "thrust",
        flag: Some("thrust-scale"),
        levels: PERCENTS,
        label: percent,
        value: scale,
    },
    OneKnob {
        perturbation: "weak rotor",
        flag: Some("rotor-scale"),
        levels: &[-10.0, -20.0, -30.0],
        label: percent,
        value: |v| format!("1,1,{},1", 1.0 + v / 100.0),
    },
    OneKnob {
        perturbation: "motor lag",
        flag: Some("motor-lag-ms"),
        levels: &[10.0, 30.0, 50.0],
        label: ms,
        value: plain,
    },
    OneKnob {
        perturbation: "drag",
        flag: Some("drag-scale"),
        levels: &[1.0, 1.5, 2.0],
        label: times,
        value: plain,
    },
    OneKnob {
        perturbation: "gusts",
        flag: Some("gust-g"),
        levels: &[0.2, 0.4, 0.6],
        label: |v| format!("{v} g"),
        value: plain,
    },
    OneKnob {
        perturbation: "torque",
        flag: Some("torque-nm"),
        levels: &[0.01, 0.02, 0.03],
        label: |v| format!("{v} N·m"),
        value: |v| format!("{v},0,0"),
    },
    OneKnob {
        perturbation: "latency",
        flag: Some("latency-ms"),
        levels: &[10.0, 30.0, 50.0],
        label: ms,
        value: plain,
    },
    OneKnob {
        perturbation: "command delay",
        flag: Some("command-delay-ms"),
        levels: &[20.0, 40.0],
        label: ms,
        value: plain,
    },
    OneKnob {
        perturbation: "noise",
        flag: None,
        levels: &[1.0, 2.0],
        label: times,
        value: plain,
    },
];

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
            .any(|(l, c)| l.same_row(&run.level) && *c == controller)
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
                    r.level.same_row(level)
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

/// The figure: for each perturbation with levels (not `none`, `realistic` or `randomized`), the finish rate
/// and the median time ratio against the level, one line per controller. Returns PNG bytes.
///
/// # Errors
/// A drawing or encoding failure, as text.
pub fn figure(rows: &[RobustnessRow]) -> Result<Vec<u8>, String> {
    crate::paper::register_font();
    let mut kinds: Vec<&str> = Vec::new();
    for r in rows {
        if !["none", "realistic", "randomized"].contains(&r.perturbation)
            && !kinds.contains(&r.perturbation)
        {
            kinds.push(r.perturbation);
        }
    }
    let (w, h) = (900u32, 260 * kinds.len().max(1) as u32);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let panels = root.split_evenly((kinds.len().max(1), 2));
        for (k, kind) in kinds.iter().enumerate() {
            let of_kind = rows_of(rows, kind);
            for column in [Column::FinishRate, Column::TimeRatio] {
                let panel = &panels[2 * k + column as usize];
                draw_panel(panel, kind, &of_kind, column, k == 0)?;
            }
        }
        root.present().map_err(|e| e.to_string())?;
    }
    crate::paper::encode_png(&rgb, w, h)
}

/// What a panel of the figure plots against the level.
#[derive(Clone, Copy, PartialEq)]
enum Column {
    FinishRate = 0,
    TimeRatio = 1,
}

/// The rows of perturbation `kind`, with the unperturbed plant as its level 0, by level.
fn rows_of(rows: &[RobustnessRow], kind: &str) -> Vec<RobustnessRow> {
    let nominal = rows
        .iter()
        .filter(|r| r.perturbation == "none")
        .map(|r| RobustnessRow {
            value: 0.0,
            ..r.clone()
        });
    let mut of_kind: Vec<RobustnessRow> = rows
        .iter()
        .filter(|r| r.perturbation == kind)
        .cloned()
        .chain(nominal)
        .collect();
    of_kind.sort_by(|a, b| a.value.total_cmp(&b.value));
    of_kind
}

/// One panel: `column` of `rows` (one perturbation) against the level, a line per controller,
/// with the legend when `legend`.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    kind: &str,
    rows: &[RobustnessRow],
    column: Column,
    legend: bool,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (x_min, x_max) = rows
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
            (lo.min(r.value), hi.max(r.value))
        });
    let span = (x_max - x_min).max(1e-9);
    let ratio_max = rows
        .iter()
        .filter_map(|r| r.time_ratio.map(|s| s.median))
        .fold(1.2_f64, f64::max);
    let (caption, y_range) = match column {
        Column::FinishRate => (format!("{kind}: finish rate"), 0.0..1.05),
        Column::TimeRatio => (format!("{kind}: median time ratio"), 0.9..ratio_max * 1.05),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(24)
        .y_label_area_size(40)
        .build_cartesian_2d((x_min - 0.05 * span)..(x_max + 0.05 * span), y_range)
        .map_err(err)?;
    chart
        .configure_mesh()
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    for (c, (solver, objective)) in CONTROLLERS.iter().enumerate() {
        let name = format!("{solver} {objective}");
        let colour = Palette99::pick(c).to_rgba();
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter(|r| r.controller == name)
            .filter_map(|r| {
                let y = match column {
                    Column::FinishRate => Some(r.finished as f64 / r.runs.max(1) as f64),
                    Column::TimeRatio => r.time_ratio.map(|s| s.median),
                };
                y.map(|y| (r.value, y))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
            .map_err(err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
        chart
            .draw_series(
                points
                    .into_iter()
                    .map(|p| Circle::new(p, 3, colour.filled())),
            )
            .map_err(err)?;
    }
    if legend && column == Column::FinishRate {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 12))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(err)?;
    }
    Ok(())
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
