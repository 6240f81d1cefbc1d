//! `plan`: a time-optimal reference through a track's gates (what tracking and contouring
//! follow), or CPC's Split-S problem to check the planner.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use serde::Serialize;

use super::CliError;
use super::args::{RotorArgs, TrackArg, check_output, fraction, positive_f64, positive_usize};
use super::output::{print_result, progress_bar};
use crate::reference::{self, Plan, PlanError, PlanProblem, PlanSettings, Trajectory};
use crate::track::Track;

/// Built-in planning problems.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(super) enum PlanProblemKind {
    /// `rpg_time_optimal`'s Split-S problem with CPC's quadrotor (CPC: 17.56 s).
    CpcSplitS,
}

#[derive(Args, Debug)]
pub(super) struct PlanArgs {
    #[command(flatten)]
    pub track: TrackArg,
    /// Laps (default: the track's).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub laps: Option<u32>,
    /// Solve a built-in problem instead of a track (with its own quadrotor).
    #[arg(long, value_enum, conflicts_with_all = ["track", "thrust_max", "thrust_rate_max"])]
    pub problem: Option<PlanProblemKind>,
    /// Shooting intervals in total (default: about one per 0.3 m of the gate polyline; 400 for
    /// the CPC problem).
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub intervals: Option<usize>,
    /// Most SQP iterations.
    #[arg(long, default_value_t = 300, value_parser = positive_usize, allow_negative_numbers = true)]
    pub max_iterations: usize,
    /// Waypoint tolerance, m (default 0.3).
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub tolerance: Option<f64>,
    /// Fraction of the quadrotor's thrust, thrust-rate and body-rate limits a track's plan may
    /// use (the rest is the tracking controller's margin).
    #[arg(long, default_value_t = 1.0, value_parser = fraction)]
    pub limit_fraction: f64,
    #[command(flatten)]
    pub rotors: RotorArgs,
    /// Start from this trajectory (a CSV from `plan`) instead of a straight line: a warm start
    /// after changing the tolerance, the limits, the intervals or a gate a little. It must begin
    /// within 1 m of the start and pass every waypoint in order within 1 m (or the tolerance
    /// plus 0.5 m, if more).
    #[arg(long, value_name = "FILE.csv")]
    pub warm_start: Option<PathBuf>,
    /// Write the trajectory to this CSV file (atomically).
    #[arg(short, long, value_name = "FILE.csv")]
    pub output: Option<PathBuf>,
    /// Print one JSON object instead of lines of text.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What `plan --json` prints.
#[derive(Serialize)]
struct PlanReport<'a> {
    problem: &'a str,
    laps: u32,
    intervals: usize,
    total_time_s: f64,
    iterations: usize,
    converged: bool,
    max_waypoint_miss_m: f64,
    max_limit_violation: f64,
    max_dynamics_defect_m: f64,
    solve_s: f64,
    flies_track: bool,
}

pub(super) fn plan(args: &PlanArgs) -> Result<(), CliError> {
    let track = match args.problem {
        Some(PlanProblemKind::CpcSplitS) => None,
        None => Some(Track::resolve(&args.track.track).map_err(CliError::bad)?),
    };
    let laps = args.laps.or(track.as_ref().map(|t| t.laps)).unwrap_or(1);
    let mut problem = match &track {
        None => PlanProblem::cpc_split_s(),
        Some(track) => {
            PlanProblem::for_track(track, laps, &args.rotors.quad()?, args.limit_fraction)
        }
    };
    if let Some(n) = args.intervals {
        problem.intervals = n;
    }
    if let Some(tol) = args.tolerance {
        problem.tolerance_m = tol;
    }
    if let Some(path) = &args.output {
        check_output("--output", path)?;
    }
    let planned = solve(args, &problem)?;
    let flies = match &track {
        Some(track) => {
            let name = args.output.as_deref().unwrap_or(Path::new("<plan>"));
            crate::sim::check_flies(&planned.trajectory, track, laps, name).map(drop)
        }
        None => Ok(()),
    };
    if let Some(path) = &args.output {
        planned.trajectory.save(path).map_err(CliError::failed)?;
    }
    let report = PlanReport {
        problem: &problem.name,
        laps,
        intervals: planned.trajectory.samples.len() - 1,
        total_time_s: planned.total_time_s,
        iterations: planned.iterations,
        converged: planned.converged,
        max_waypoint_miss_m: planned.max_waypoint_miss_m,
        max_limit_violation: planned.max_limit_violation,
        max_dynamics_defect_m: planned.max_dynamics_defect_m,
        solve_s: planned.solve_s,
        flies_track: flies.is_ok(),
    };
    print_result(args.json, &report, || {
        summary(&report, args.output.as_deref())
    })?;
    flies.map_err(CliError::failed)
}

/// Solves `problem` from a straight line or `--warm-start`, SQP progress on a bar.
fn solve(args: &PlanArgs, problem: &PlanProblem) -> Result<Plan, CliError> {
    let settings = PlanSettings {
        max_iterations: args.max_iterations,
        ..PlanSettings::default()
    };
    let warm_start = match &args.warm_start {
        Some(path) => Some((path, Trajectory::load(path).map_err(CliError::bad)?)),
        None => None,
    };
    let bar = progress_bar(
        args.quiet,
        settings.max_iterations as u64,
        "{spinner} plan {msg} [{bar:30}] {pos}/{len} SQP iterations ({elapsed})",
    )?;
    bar.set_message(problem.name.clone());
    let name = problem.name.clone();
    let mut on_iteration = |p: reference::PlanProgress| {
        bar.set_position(p.iteration as u64);
        bar.set_message(format!(
            "{name}: {:.3} s, defect {:.1e}, step {:.2}",
            p.total_time_s, p.max_defect, p.step
        ));
    };
    let planning_error = |e: PlanError| match e {
        PlanError::Invalid(_) | PlanError::WarmStart(_) => CliError::bad(e),
        PlanError::Qp { .. } => CliError::failed(e),
    };
    let result = match &warm_start {
        Some((path, from)) => reference::plan_from(problem, &settings, from, &mut on_iteration)
            .map_err(|e| match e {
                PlanError::WarmStart(_) => CliError::BadInput(format!("{}: {e}", path.display())),
                e => planning_error(e),
            }),
        None => reference::plan(problem, &settings, &mut on_iteration).map_err(planning_error),
    };
    bar.finish_and_clear();
    result
}

/// `plan`'s lines of text: the plan's time and quality, and the file it wrote.
fn summary(report: &PlanReport<'_>, output: Option<&Path>) -> String {
    let mut text = format!(
        "{}: {:.3} s in {} SQP iterations ({}), {:.1} s to solve; waypoint distance max {:.3} m, \
         limit violation max {:.1e}, dynamics defect (1 ms re-simulation) max {:.1e} m\n",
        report.problem,
        report.total_time_s,
        report.iterations,
        if report.converged {
            "converged"
        } else {
            "iteration limit"
        },
        report.solve_s,
        report.max_waypoint_miss_m,
        report.max_limit_violation,
        report.max_dynamics_defect_m,
    );
    if let Some(path) = output {
        let _ = writeln!(text, "wrote {}", path.display());
    }
    text
}
