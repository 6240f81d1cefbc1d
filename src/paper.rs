//! The paper's comparison from a set of runs: Table II (waypoint distance, flight time, tracking
//! RMSE per objective and solver), Table III (solve times) and Fig. 5 (total commanded thrust on
//! Split-S). `mppi-racing bench` flies the runs and writes these.

use std::fmt::Write as _;

use plotters::prelude::*;
use serde::Serialize;

use crate::sim::RunReport;
use crate::stats::{self, mean};

/// One run of the benchmark: the `fly` command that reproduces it, and its report.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRun {
    /// `mppi-racing fly …` with every flag that differs from the defaults.
    pub command: String,
    /// Every knob it flew, as a settings file holds them (`setup::knobs::Knobs`).
    pub settings: serde_json::Value,
    /// The plant it flew (`setup::knobs::PlantKnobs`).
    pub plant: serde_json::Value,
    /// What it measured.
    pub report: RunReport,
}

/// The (solver, objective) pairs the comparison covers, in Table II's order.
pub const CONFIGURATIONS: [(&str, &str); 5] = [
    ("ocp", "tracking"),
    ("mppi", "tracking"),
    ("ocp", "contouring"),
    ("mppi", "contouring"),
    ("mppi", "gate"),
];

/// The runs of one cell: a track, a solver and an objective.
fn cell<'a>(
    runs: &'a [BenchRun],
    track: &str,
    solver: &str,
    objective: &str,
) -> Vec<&'a RunReport> {
    runs.iter()
        .map(|r| &r.report)
        .filter(|r| r.track == track && r.solver == solver && r.objective == objective)
        .collect()
}

/// One metric of a cell for the Markdown table and the CSV: the mean over the cell's runs, `–`
/// where the pair does not exist (the OCP has no gate objective), and the count of finished runs
/// when some did not finish.
struct Metric {
    markdown: String,
    csv: String,
}

impl Metric {
    fn absent() -> Self {
        Self {
            markdown: "–".to_owned(),
            csv: String::new(),
        }
    }

    /// `value` over `reports` (only finished runs when `finished_only`), with `decimals`.
    fn of(
        reports: &[&RunReport],
        finished_only: bool,
        decimals: usize,
        value: impl Fn(&RunReport) -> Option<f64>,
    ) -> Self {
        if reports.is_empty() {
            return Self::absent();
        }
        let finished = reports.iter().filter(|r| r.finished).count();
        let m = mean(
            reports
                .iter()
                .filter(|r| r.finished || !finished_only)
                .filter_map(|r| value(r)),
        );
        let note = if finished == reports.len() {
            String::new()
        } else {
            format!(" ({finished}/{} finished)", reports.len())
        };
        match m {
            Some(m) => Self {
                markdown: format!("{m:.decimals$}{note}"),
                csv: format!("{m:.6}"),
            },
            None => Self {
                markdown: format!("✗{note}"),
                csv: String::new(),
            },
        }
    }
}

/// Table II: Markdown and CSV.
#[must_use]
pub fn table2(runs: &[BenchRun], tracks: &[String]) -> (String, String) {
    let mut md = String::from(
        "| Track | CPC-equivalent reference time (s) | Waypoint dist. (m) tracking Opt. | \
         tracking Ours | contour Opt. | contour Ours | gate Opt. | gate Ours | Flight time (s) \
         contour Opt. | contour Ours | gate Opt. | gate Ours | Tracking RMSE (m) Opt. | \
         Tracking RMSE Ours |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut csv = String::from(
        "track,reference_time_s,waypoint_tracking_ocp,waypoint_tracking_mppi,\
         waypoint_contouring_ocp,waypoint_contouring_mppi,waypoint_gate_ocp,waypoint_gate_mppi,\
         time_contouring_ocp,time_contouring_mppi,time_gate_ocp,time_gate_mppi,\
         rmse_tracking_ocp,rmse_std_tracking_ocp,rmse_tracking_mppi,rmse_std_tracking_mppi,\
         finished_tracking_ocp,finished_tracking_mppi,finished_contouring_ocp,\
         finished_contouring_mppi,finished_gate_mppi\n",
    );
    for track in tracks {
        let get = |solver: &str, objective: &str| cell(runs, track, solver, objective);
        let reference = runs
            .iter()
            .find_map(|r| (r.report.track == *track).then_some(r.report.reference_time_s)?);
        let waypoint = |solver, objective| {
            Metric::of(&get(solver, objective), false, 3, |r| {
                r.waypoint_dist_mean_m
            })
        };
        let time =
            |solver, objective| Metric::of(&get(solver, objective), true, 2, |r| r.flight_time_s);
        let rmse = |solver| {
            let reports = get(solver, "tracking");
            (
                Metric::of(&reports, true, 2, |r| r.tracking_rmse_m),
                Metric::of(&reports, true, 2, |r| r.tracking_rmse_std_m),
            )
        };
        let cells = [
            waypoint("ocp", "tracking"),
            waypoint("mppi", "tracking"),
            waypoint("ocp", "contouring"),
            waypoint("mppi", "contouring"),
            Metric::absent(),
            waypoint("mppi", "gate"),
            time("ocp", "contouring"),
            time("mppi", "contouring"),
            Metric::absent(),
            time("mppi", "gate"),
        ];
        let (rmse_ocp, std_ocp) = rmse("ocp");
        let (rmse_mppi, std_mppi) = rmse("mppi");
        let reference_md = reference.map_or_else(|| "–".to_owned(), |t| format!("{t:.2}"));
        let _ = write!(md, "| {track} | {reference_md} |");
        for c in &cells {
            let _ = write!(md, " {} |", c.markdown);
        }
        // RMSE ± its spread over the flight, in one cell as the paper prints it.
        let pm = |m: &Metric, s: &Metric| {
            if m.csv.is_empty() || s.csv.is_empty() {
                return m.markdown.clone();
            }
            let (value, note) = m.markdown.split_once(' ').unwrap_or((&m.markdown, ""));
            let std = s.markdown.split(' ').next().unwrap_or_default();
            format!("{value} ± {std} {note}").trim_end().to_owned()
        };
        let _ = writeln!(
            md,
            " {} | {} |",
            pm(&rmse_ocp, &std_ocp),
            pm(&rmse_mppi, &std_mppi)
        );
        let finished = |solver, objective| {
            let reports = get(solver, objective);
            format!(
                "{}/{}",
                reports.iter().filter(|r| r.finished).count(),
                reports.len()
            )
        };
        let _ = write!(
            csv,
            "{track},{}",
            reference.map(|t| format!("{t:.6}")).unwrap_or_default()
        );
        for c in cells
            .iter()
            .chain([&rmse_ocp, &std_ocp, &rmse_mppi, &std_mppi])
        {
            let _ = write!(csv, ",{}", c.csv);
        }
        let _ = writeln!(
            csv,
            ",{},{},{},{},{}",
            finished("ocp", "tracking"),
            finished("mppi", "tracking"),
            finished("ocp", "contouring"),
            finished("mppi", "contouring"),
            finished("mppi", "gate"),
        );
    }
    (md, csv)
}

/// Table III: solve time per solver and objective over every step of every run, on `machine`.
#[must_use]
pub fn table3(runs: &[BenchRun], machine: &str) -> String {
    let mut md = format!(
        "Solve time of one controller step over every step of every run, on {machine}.\n\n\
         | Objective / method | median (ms) | p99 (ms) | steps | runs | runs on |\n\
         |---|---|---|---|---|---|\n"
    );
    for (solver, objective) in CONFIGURATIONS {
        let reports: Vec<&RunReport> = runs
            .iter()
            .map(|r| &r.report)
            .filter(|r| r.solver == solver && r.objective == objective)
            .collect();
        if reports.is_empty() {
            continue;
        }
        let steps: Vec<f64> = reports
            .iter()
            .flat_map(|r| r.series.solve_ms.iter().copied())
            .collect();
        let label = match solver {
            "ocp" => format!("{objective} / Opt. (SQP-RTI)"),
            _ => format!("{objective} / MPPI"),
        };
        let _ = writeln!(
            md,
            "| {label} | {:.3} | {:.3} | {} | {} | {} ({}) |",
            stats::median(steps.iter().copied()).unwrap_or(0.0),
            stats::percentile(steps.iter().copied(), 0.99).unwrap_or(0.0),
            steps.len(),
            reports.len(),
            reports[0].backend,
            reports[0].adapter,
        );
    }
    md
}

/// Width and height of the thrust figure, px.
const FIGURE_SIZE: (u32, u32) = (1000, 450);

/// Fig. 5: total commanded thrust over time on Split-S for each objective's run in `series`
/// (name, times, thrusts), with the thrust limit. Returns the PNG bytes and the SVG text.
///
/// # Errors
/// A drawing or encoding failure, as text.
pub fn thrust_figure(
    series: &[(&str, &[f64], &[f64])],
    limit_n: f64,
    title: &str,
) -> Result<(Vec<u8>, String), String> {
    register_font();
    let (w, h) = FIGURE_SIZE;
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    draw_thrust(
        &BitMapBackend::with_buffer(&mut rgb, FIGURE_SIZE).into_drawing_area(),
        series,
        limit_n,
        title,
    )?;
    let mut svg = String::new();
    draw_thrust(
        &SVGBackend::with_string(&mut svg, FIGURE_SIZE).into_drawing_area(),
        series,
        limit_n,
        title,
    )?;
    Ok((encode_png(&rgb, w, h)?, svg))
}

/// `rgb` (8-bit RGB, `w` × `h`) as PNG bytes.
///
/// # Errors
/// The encoder's failure, as text.
pub(crate) fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let mut png_bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut png_bytes, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(rgb).map_err(|e| e.to_string())?;
    }
    Ok(png_bytes)
}

/// Gives plotters' text renderer the font egui ships (plotters is built without system fonts).
pub(crate) fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font, embedded by egui's font crate.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

fn draw_thrust<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    series: &[(&str, &[f64], &[f64])],
    limit_n: f64,
    title: &str,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let t_max = series
        .iter()
        .filter_map(|(_, t, _)| t.last().copied())
        .fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_max, 0.0..limit_n * 1.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("total thrust (N)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    let colours = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
    ];
    for (i, (name, t, thrust)) in series.iter().enumerate() {
        let colour = colours[i % colours.len()];
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(thrust.iter().copied()),
                // One pixel wide: wider strokes overshoot at the sharp corners of a saturating
                // thrust trace (miter joins), drawing peaks above the limit that are not there.
                colour.stroke_width(1),
            ))
            .map_err(err)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            [(0.0, limit_n), (t_max, limit_n)],
            BLACK.stroke_width(1),
        ))
        .map_err(err)?
        .label(format!("thrust limit {limit_n:.1} N"))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(1)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}
