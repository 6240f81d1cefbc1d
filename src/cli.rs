//! The command line: `mppi-racing fly …`.
//!
//! Exit codes: 0 when the command ran (whatever the flight's outcome, which the report states),
//! 2 for bad input (arguments, track files), 1 for anything else.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::controller::{Controller, SolverKind};
use crate::model::QuadParams;
use crate::mppi::{
    BackendChoice, KernelTimes, Mppi, MppiParams, NoiseSigma, benchmark_state, make_backend,
};
use crate::objective::{
    self, ContouringParams, GateProgress, GateProgressParams, Objective, ObjectiveKind,
    ObjectiveParams, ProgressMeasure, QNearMode, TemporalRule, TrackingParams,
};
use crate::ocp::{self, OcpSettings};
use crate::record::{self, Recorder, Sink};
use crate::reference::{self, PlanError, PlanProblem, PlanSettings, Trajectory};
use crate::sim::{self, GatePass, RunReport, SimConfig};
use crate::sweep::{self, SweepRun, Vary};
use crate::track::Track;
use crate::{fsutil, paper, viewer};

/// Exit code for bad input.
pub const EXIT_BAD_INPUT: u8 = 2;

#[derive(Parser, Debug)]
#[command(
    name = "mppi-racing",
    version,
    about = "Drone racing with MPPI control"
)]
struct Cli {
    /// Without a command: `gui` (the interactive window).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Fly a race in the simulator and report its metrics.
    Fly(Box<FlyArgs>),
    /// Time full MPPI iterations (sampling, rollouts, costs, weights, update) on Split-S.
    BenchSolver(BenchSolverArgs),
    /// Regenerate the paper's comparison: fly every track × objective × solver and write Table II
    /// (`table2.md`, `.csv`), Table III (`table3.md`), Fig. 5 (`thrust_split_s.png`, `.svg`) and
    /// every run (`results.json`) into a directory.
    Bench(BenchArgs),
    /// Tune: fly the same races at several values of `fly`'s flags (every combination × track ×
    /// seed) and print one row per setting and track: finished runs, time ratio, waypoint
    /// distance, tracking RMSE and step time, each over the seeds.
    Sweep(SweepArgs),
    /// Watch MPPI fly and retune it live: the race on the GPU backend, drawn on the same device
    /// (drone, gates, trail, prediction, the fan of sampled trajectories), with a tuning panel.
    /// `--screenshot` renders offscreen instead and writes a PNG.
    Gui(GuiArgs),
    /// Plan a time-optimal reference trajectory through a track's gates (the tracking and
    /// contouring objectives follow it), or solve CPC's Split-S problem to check the planner.
    Plan(PlanArgs),
}

/// Built-in planning problems.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum PlanProblemKind {
    /// `rpg_time_optimal`'s Split-S problem with CPC's quadrotor (CPC: 17.56 s).
    CpcSplitS,
}

#[derive(Args, Debug)]
struct PlanArgs {
    /// Track: a built-in name, `tracks/<name>.ron`, or a path.
    #[arg(long, default_value = "split_s", conflicts_with = "problem")]
    track: String,
    /// Laps (default: the track's).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=20))]
    laps: Option<u32>,
    /// Solve a built-in problem instead of a track.
    #[arg(long, value_enum)]
    problem: Option<PlanProblemKind>,
    /// Shooting intervals in total (default: about one per 0.3 m of the gate polyline; 400 for
    /// the CPC problem).
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    intervals: Option<usize>,
    /// Most SQP iterations.
    #[arg(long, default_value_t = 300, value_parser = positive_usize, allow_negative_numbers = true)]
    max_iterations: usize,
    /// Waypoint tolerance, m (default 0.3).
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    tolerance: Option<f64>,
    /// Fraction of the quadrotor's thrust, thrust-rate and body-rate limits a track's plan may
    /// use (the rest is the tracking controller's margin).
    #[arg(long, default_value_t = 1.0, value_parser = fraction)]
    limit_fraction: f64,
    /// Highest rotor thrust of the quadrotor planned for, N (as `fly --thrust-max`: plan the
    /// reference on the limits the controller flies with).
    #[arg(long, default_value_t = QuadParams::default().thrust_max_n, value_parser = positive_f64, conflicts_with = "problem", allow_negative_numbers = true)]
    thrust_max: f64,
    /// Highest rotor-thrust rate of the quadrotor planned for, N/s (as `fly --thrust-rate-max`).
    #[arg(long, default_value_t = QuadParams::default().thrust_rate_max_n_per_s, value_parser = positive_f64, conflicts_with = "problem", allow_negative_numbers = true)]
    thrust_rate_max: f64,
    /// Start from this trajectory (a CSV from `plan`) instead of a straight line: a warm start
    /// after changing the tolerance, the limits, the intervals or a gate a little. It must begin
    /// within 1 m of the start and pass every waypoint in order within 1 m (or the tolerance
    /// plus 0.5 m, if more).
    #[arg(long, value_name = "FILE.csv")]
    warm_start: Option<PathBuf>,
    /// Write the trajectory to this CSV file (atomically).
    #[arg(short, long, value_name = "FILE.csv")]
    output: Option<PathBuf>,
    /// Print one JSON object instead of lines of text.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Parser, Debug)]
struct GuiArgs {
    /// Track: a built-in name, `tracks/<name>.ron`, or a path.
    #[arg(long, default_value = "split_s")]
    track: String,
    /// Render offscreen, without a window, and write the last frame to this PNG.
    #[arg(long, value_name = "FILE.png")]
    screenshot: Option<PathBuf>,
    /// Control steps to fly (one frame each) before the picture is taken.
    #[arg(long, default_value_t = 120, value_parser = positive_usize, allow_negative_numbers = true)]
    frames: usize,
    /// Image width, pixels.
    #[arg(long, default_value_t = 1280, value_parser = clap::value_parser!(u32).range(16..=8192))]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 720, value_parser = clap::value_parser!(u32).range(16..=8192))]
    height: u32,
    /// Number of samples M.
    #[arg(long, default_value_t = 8192, value_parser = positive_usize, allow_negative_numbers = true)]
    samples: usize,
    /// Draw every N-th sampled trajectory (1: all M).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..))]
    fan_stride: u32,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Objective flown in the screenshot (the window has a menu).
    #[arg(long, value_enum, default_value_t = ObjectiveKind::Gate)]
    objective: ObjectiveKind,
    /// Reference trajectory (CSV from `plan`) for tracking and contouring (default: the track's
    /// shipped one).
    #[arg(long, value_name = "FILE.csv")]
    reference: Option<PathBuf>,
    /// Highest rotor thrust, N (as `fly --thrust-max`).
    #[arg(long, default_value_t = QuadParams::default().thrust_max_n, value_parser = positive_f64, allow_negative_numbers = true)]
    thrust_max: f64,
    /// Largest rotor-thrust rate, N/s (as `fly --thrust-rate-max`).
    #[arg(long, default_value_t = QuadParams::default().thrust_rate_max_n_per_s, value_parser = positive_f64, allow_negative_numbers = true)]
    thrust_rate_max: f64,
    /// With --screenshot: render the whole window headless (panel, plots, the viewport with the
    /// fan), the gate objective flying; without it, the 3D view alone.
    #[arg(long, requires = "screenshot", conflicts_with_all = ["objective", "fan_stride"])]
    window: bool,
}

#[derive(Args, Debug)]
struct BenchSolverArgs {
    /// Where MPPI runs.
    #[arg(long, value_enum, default_value_t = BackendChoice::Cpu)]
    backend: BackendChoice,
    /// Number of samples M.
    #[arg(long, default_value_t = 8192, value_parser = positive_usize, allow_negative_numbers = true)]
    samples: usize,
    /// Horizon K in steps.
    #[arg(long, default_value_t = 20, value_parser = positive_usize, allow_negative_numbers = true)]
    horizon: usize,
    /// Timed iterations (after 10 untimed warm-up iterations).
    #[arg(long, default_value_t = 200, value_parser = positive_usize, allow_negative_numbers = true)]
    iters: usize,
    /// The gate objective's time-to-go weight (as `fly --time-weight`; 0: off, its default).
    #[arg(long, default_value_t = GateProgressParams::default().time_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    time_weight: f64,
    /// Also time each GPU kernel by timestamp queries and report their medians
    /// (`kernels_ms_median`); the timestamps' readback adds to the iteration time.
    #[arg(long)]
    kernels: bool,
    /// Print one JSON object instead of a line of text.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct BenchArgs {
    /// Tracks to fly, comma-separated (built-in names, `tracks/<name>.ron`, or paths).
    #[arg(long, value_delimiter = ',', default_value = "circle,figure8,split_s")]
    tracks: Vec<String>,
    /// Seeds of the MPPI runs, comma-separated. The OCP samples nothing, so it flies each cell
    /// once (with the first seed).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    seeds: Vec<u64>,
    /// Directory for the tables, the figure and `results.json` (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// `fly` flags every run shares, after `--` (e.g. `-- --thrust-max 10`); `{track}` in them
    /// stands for each run's track name (`--reference refs/{track}.csv`). The bench sets each
    /// run's track, seed, solver, objective and backend itself.
    #[arg(last = true, value_name = "FLY FLAGS")]
    fly: Vec<String>,
}

#[derive(Args, Debug)]
struct SweepArgs {
    /// A flag of `fly` and the values to fly it at, `NAME=V1,V2,…` (e.g. `mu=5,8,12`); repeat it
    /// to fly every combination. Without it the sweep flies `fly`'s defaults (and the flags after
    /// `--`) over the tracks and seeds.
    #[arg(long, value_name = "NAME=V1,V2,…")]
    vary: Vec<Vary>,
    /// Tracks to fly, comma-separated (built-in names, `tracks/<name>.ron`, or paths).
    #[arg(long, value_delimiter = ',', default_value = "circle,figure8,split_s")]
    tracks: Vec<String>,
    /// Seeds, comma-separated: each setting flies each track once per seed.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    seeds: Vec<u64>,
    /// Also write the table (`sweep.md`, `sweep.csv`) and every run (`results.json`) here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the rows as one JSON object instead of the Markdown table.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// `fly` flags every run shares, after `--` (e.g. `-- --objective tracking --backend cpu`);
    /// `{track}` in them, or in a swept value, stands for each run's track name.
    #[arg(last = true, value_name = "FLY FLAGS")]
    fly: Vec<String>,
}

#[derive(Args, Debug)]
#[expect(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
struct FlyArgs {
    /// Track: a built-in name (`circle`, `figure8`, `split_s`), `tracks/<name>.ron`, or a path.
    #[arg(long, default_value = "split_s")]
    track: String,
    /// Control objective.
    #[arg(long, value_enum, default_value_t = ObjectiveKind::Gate)]
    objective: ObjectiveKind,
    /// Optimiser: sampling MPPI, or the gradient-based OCP (SQP-RTI; tracking and contouring).
    #[arg(long, value_enum, default_value_t = SolverKind::Mppi)]
    solver: SolverKind,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// Reference trajectory CSV (from `mppi-racing plan`); default: the one shipped for a
    /// built-in track. Every objective is compared with it (`time_ratio`).
    #[arg(long, value_name = "FILE.csv")]
    reference: Option<PathBuf>,
    /// Laps to fly (default: the track's own).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    laps: Option<u32>,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of samples M.
    #[arg(long, default_value_t = 8192, value_parser = positive_usize, allow_negative_numbers = true)]
    samples: usize,
    /// Horizon K in steps.
    #[arg(long, default_value_t = 20, value_parser = positive_usize, allow_negative_numbers = true)]
    horizon: usize,
    /// Prediction step Δt, s.
    #[arg(long, default_value_t = 0.03, value_parser = positive_f64, allow_negative_numbers = true)]
    dt: f64,
    /// Softmax temperature λ (in cost units, m²).
    #[arg(long, default_value_t = MppiParams::default().lambda, value_parser = positive_f64, allow_negative_numbers = true)]
    lambda: f64,
    /// Noise σ of the collective thrust rate, N/s [default: 20 for gate progress; 0.5 for
    /// tracking and 1 for contouring, which sample around their reference's inputs].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    sigma_collective: Option<f32>,
    /// Noise σ of the roll / pitch / yaw differential thrust rates, N/s [default: 3 for gate
    /// progress, 0.25 for tracking, 0.5 for contouring].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    sigma_differential: Option<f32>,
    /// Steps each noise draw is held for (1: white noise).
    #[arg(long, default_value_t = MppiParams::default().noise_hold_steps, value_parser = positive_usize, allow_negative_numbers = true)]
    noise_hold: usize,
    /// MPPI iterations per control step (1–64), each sampling around the previous one's result
    /// (1: the paper's single update).
    #[arg(long, default_value_t = MppiParams::default().iterations, value_parser = positive_usize, allow_negative_numbers = true)]
    iterations: usize,
    /// How progress toward the target gate is measured (`squared`: the paper's eq. 7).
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().progress)]
    progress: ProgressMeasure,
    /// Cost per metre of progress with `--progress linear`.
    #[arg(long, default_value_t = GateProgressParams::default().linear_progress_weight, value_parser = positive_f64, allow_negative_numbers = true)]
    progress_weight: f64,
    /// Weight `Q_near` of the near-gate term.
    #[arg(long, default_value_t = GateProgressParams::default().q_near, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_near: f64,
    /// Distance from the gate within which `Q_near` acts, m.
    #[arg(long, default_value_t = GateProgressParams::default().near_threshold_m, value_parser = positive_f64, allow_negative_numbers = true)]
    q_near_threshold: f64,
    /// Form of the near-gate term.
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().q_near_mode)]
    q_near_mode: QNearMode,
    /// Weight of the crossing offset from the gate centre, per m².
    #[arg(long, default_value_t = GateProgressParams::default().center_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    center_weight: f64,
    /// Passes this close to the gate centre earn the full centre reward, m.
    #[arg(long, default_value_t = GateProgressParams::default().center_free_radius_m, value_parser = non_negative_f64, allow_negative_numbers = true)]
    center_free_radius: f64,
    /// Gate progress: cost per second of the point-mass time-to-go from the horizon's last state
    /// to its target gate (0: off; 25 flew Split-S 6 % faster and the circle 5 % slower).
    #[arg(long, default_value_t = GateProgressParams::default().time_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    time_weight: f64,
    /// Gate progress: the time-to-go's point-mass acceleration, m/s².
    #[arg(long, default_value_t = GateProgressParams::default().time_accel_m_s2, value_parser = positive_f64, allow_negative_numbers = true)]
    time_accel: f64,
    /// Gate progress: how far in front of a gate the time-to-go aims first, m.
    #[arg(long, default_value_t = GateProgressParams::default().time_aim_m, value_parser = non_negative_f64, allow_negative_numbers = true)]
    time_aim: f64,
    /// Gate progress: speed through a gate's centre at which switching to the next is neutral
    /// for the time-to-go, m/s.
    #[arg(long, default_value_t = GateProgressParams::default().time_handover_speed_m_s, value_parser = non_negative_f64, allow_negative_numbers = true)]
    time_handover_speed: f64,
    /// Tracking: weight of the position error, per m².
    #[arg(long, default_value_t = TrackingParams::default().position, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_position: f64,
    /// Tracking: weight of the velocity error, per (m/s)².
    #[arg(long, default_value_t = TrackingParams::default().velocity, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_velocity: f64,
    /// Tracking: weight of the attitude error `1 − (q·q_ref)²`.
    #[arg(long, default_value_t = TrackingParams::default().attitude, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_attitude: f64,
    /// Tracking: weight of the body-rate error, per (rad/s)².
    #[arg(long, default_value_t = TrackingParams::default().body_rate, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_body_rate: f64,
    /// Tracking: input weight R, per (N/s)² of rotor-thrust rate.
    #[arg(long, default_value_t = TrackingParams::default().input, value_parser = non_negative_f64, allow_negative_numbers = true)]
    r_input: f64,
    /// Contouring: reward μ per m/s of progress speed.
    #[arg(long, default_value_t = ContouringParams::default().progress, value_parser = non_negative_f64, allow_negative_numbers = true)]
    mu: f64,
    /// Contouring: weight of the lag error, per m².
    #[arg(long, default_value_t = ContouringParams::default().lag, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_lag: f64,
    /// Contouring: weight of the contour error, per m² (default: 200 for MPPI, 400 for the OCP).
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_contour: Option<f64>,
    /// Tracking: terminal weight `Q_K = q_terminal · Q`.
    #[arg(long, default_value_t = TrackingParams::default().terminal, value_parser = non_negative_f64, allow_negative_numbers = true)]
    q_terminal: f64,
    /// The temporal condition on predicted gate passes.
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().temporal_rule)]
    temporal_rule: TemporalRule,
    /// Largest rotor-thrust rate of the quadrotor, N/s.
    #[arg(long, default_value_t = QuadParams::default().thrust_rate_max_n_per_s, value_parser = positive_f64, allow_negative_numbers = true)]
    thrust_rate_max: f64,
    /// Highest rotor thrust, N.
    #[arg(long, default_value_t = QuadParams::default().thrust_max_n, value_parser = positive_f64, allow_negative_numbers = true)]
    thrust_max: f64,
    /// Controller period, ms.
    #[arg(long, default_value_t = SimConfig::default().control_period_s * 1e3, value_parser = positive_f64, allow_negative_numbers = true)]
    period_ms: f64,
    /// Record the run for Rerun: to a running viewer (no value; see --record-url) or to an
    /// `.rrd` file (a path).
    #[arg(long, value_name = "FILE.rrd", num_args = 0..=1)]
    #[expect(
        clippy::option_option,
        reason = "clap's form of a flag with an optional value"
    )]
    record: Option<Option<PathBuf>>,
    /// Address of the viewer for --record without a file.
    #[arg(long, value_name = "URL", default_value = record::DEFAULT_VIEWER_URL)]
    record_url: String,
    /// Start a Rerun viewer (`rerun` on PATH) and stream the run to it.
    #[arg(long, conflicts_with = "record")]
    spawn_viewer: bool,
    /// Sampled trajectories logged per MPPI iteration (the lowest-cost ones).
    #[arg(long, default_value_t = record::DEFAULT_BEST_SAMPLES)]
    record_samples: usize,
    /// Fly anyway, without recording, when the viewer cannot be reached.
    #[arg(long)]
    record_best_effort: bool,
    /// Write the flown trajectory to this CSV file (atomically): the state at every control step
    /// and where the race ended, in the reference's columns, with the thrust rates that acted
    /// until the next row, so `--reference` and other tools read it.
    #[arg(long, value_name = "FILE.csv")]
    trajectory: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the summary.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Refuses an output file `path` (given with `flag`) that could not be created, before the work
/// that would write it.
fn check_output(flag: &str, path: &Path) -> Result<(), CliError> {
    fsutil::check_creatable(path)
        .map_err(|reason| CliError::BadInput(format!("{flag} {}: {reason}", path.display())))
}

fn positive_usize(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if v > 0 => Ok(v),
        Ok(_) => Err("must be at least 1".into()),
        Err(_) => Err(format!("must be a whole number of at least 1, got {s}")),
    }
}

fn parse_f64(s: &str, ok: impl Fn(f64) -> bool, what: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e: std::num::ParseFloatError| e.to_string())?;
    if v.is_finite() && ok(v) {
        Ok(v)
    } else {
        Err(format!("must be {what}, got {s}"))
    }
}

fn positive_f64(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v > 0.0, "a positive number")
}

fn fraction(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v > 0.0 && v <= 1.0, "a number in (0, 1]")
}

fn non_negative_f64(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v >= 0.0, "a number ≥ 0")
}

fn non_negative_f32(s: &str) -> Result<f32, String> {
    non_negative_f64(s).map(|v| v as f32)
}

/// Runs the command line; returns the process exit code.
#[must_use]
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // clap prints help/version to stdout (exit 0) and usage errors to stderr (exit 2).
            e.print().ok();
            return ExitCode::from(e.exit_code() as u8);
        }
    };
    let result = match cli.command {
        Some(Command::Fly(args)) => fly(&args),
        Some(Command::BenchSolver(args)) => bench_solver(&args),
        Some(Command::Bench(args)) => bench(&args),
        Some(Command::Sweep(args)) => sweep(&args),
        Some(Command::Gui(args)) => gui(&args),
        Some(Command::Plan(args)) => plan(&args),
        None => gui(&GuiArgs::parse_from(["gui"])),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(CliError::BadInput(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
        Err(CliError::Failed(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Why a command did not run.
#[derive(Debug)]
enum CliError {
    /// The user's input is unusable (exit code 2).
    BadInput(String),
    /// Something else went wrong (exit code 1).
    Failed(anyhow::Error),
}

#[expect(
    clippy::too_many_lines,
    reason = "problem, progress, checks and both output forms in order"
)]
fn plan(args: &PlanArgs) -> Result<(), CliError> {
    let track = match args.problem {
        Some(PlanProblemKind::CpcSplitS) => None,
        None => Some(Track::resolve(&args.track).map_err(|e| CliError::BadInput(e.to_string()))?),
    };
    let laps = args.laps.or(track.as_ref().map(|t| t.laps)).unwrap_or(1);
    let mut problem = match &track {
        None => PlanProblem::cpc_split_s(),
        Some(track) => PlanProblem::for_track(
            track,
            laps,
            &rotors(args.thrust_max, args.thrust_rate_max)?,
            args.limit_fraction,
        ),
    };
    if let Some(n) = args.intervals {
        problem.intervals = n;
    }
    if let Some(tol) = args.tolerance {
        problem.tolerance_m = tol;
    }
    let settings = PlanSettings {
        max_iterations: args.max_iterations,
        ..PlanSettings::default()
    };
    if let Some(path) = &args.output {
        check_output("--output", path)?;
    }
    let warm_start = match &args.warm_start {
        Some(path) => Some((
            path,
            Trajectory::load(path).map_err(|e| CliError::BadInput(e.to_string()))?,
        )),
        None => None,
    };
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(settings.max_iterations as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} plan {msg} [{bar:30}] {pos}/{len} SQP iterations ({elapsed})",
            )
            .map_err(|e| CliError::Failed(e.into()))?
            .progress_chars("=> "),
        );
        bar.set_message(problem.name.clone());
        bar
    };
    let name = problem.name.clone();
    let mut on_iteration = |p: reference::PlanProgress| {
        bar.set_position(p.iteration as u64);
        bar.set_message(format!(
            "{name}: {:.3} s, defect {:.1e}, step {:.2}",
            p.total_time_s, p.max_defect, p.step
        ));
    };
    let planning_error = |e: PlanError| match e {
        PlanError::Invalid(_) | PlanError::WarmStart(_) => CliError::BadInput(e.to_string()),
        PlanError::Qp { .. } => CliError::Failed(e.into()),
    };
    let result = match &warm_start {
        Some((path, from)) => reference::plan_from(&problem, &settings, from, &mut on_iteration)
            .map_err(|e| match e {
                PlanError::WarmStart(_) => CliError::BadInput(format!("{}: {e}", path.display())),
                e => planning_error(e),
            }),
        None => reference::plan(&problem, &settings, &mut on_iteration).map_err(planning_error),
    };
    bar.finish_and_clear();
    let planned = result?;
    let flies = match &track {
        Some(track) => {
            let name = args.output.as_deref().unwrap_or(Path::new("<plan>"));
            sim::check_flies(&planned.trajectory, track, laps, name).map(drop)
        }
        None => Ok(()),
    };
    if let Some(path) = &args.output {
        planned
            .trajectory
            .save(path)
            .map_err(|e| CliError::Failed(e.into()))?;
    }
    if args.json {
        let json = serde_json::json!({
            "problem": problem.name,
            "laps": laps,
            "intervals": planned.trajectory.samples.len() - 1,
            "total_time_s": planned.total_time_s,
            "iterations": planned.iterations,
            "converged": planned.converged,
            "max_waypoint_miss_m": planned.max_waypoint_miss_m,
            "max_limit_violation": planned.max_limit_violation,
            "max_dynamics_defect_m": planned.max_dynamics_defect_m,
            "solve_s": planned.solve_s,
            "flies_track": flies.is_ok(),
        });
        println!("{json}");
    } else {
        println!(
            "{}: {:.3} s in {} SQP iterations ({}), {:.1} s to solve; waypoint distance max {:.3} m, \
             limit violation max {:.1e}, dynamics defect (1 ms re-simulation) max {:.1e} m",
            problem.name,
            planned.total_time_s,
            planned.iterations,
            if planned.converged {
                "converged"
            } else {
                "iteration limit"
            },
            planned.solve_s,
            planned.max_waypoint_miss_m,
            planned.max_limit_violation,
            planned.max_dynamics_defect_m,
        );
        if let Some(path) = &args.output {
            println!("wrote {}", path.display());
        }
    }
    flies.map_err(|e| CliError::Failed(e.into()))
}

fn fly(args: &FlyArgs) -> Result<(), CliError> {
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} {msg} [{bar:30}] {pos}/{len} gates ({elapsed})",
            )
            .map_err(|e| CliError::Failed(e.into()))?
            .progress_chars("=> "),
        );
        bar
    };
    let report = fly_report(args, &bar)?;
    bar.finish_and_clear();

    let mut out = std::io::stdout().lock();
    let written = if args.json {
        serde_json::to_writer(&mut out, &report)
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out))
    } else {
        writeln!(out, "{}", report.summary())
    };
    written.map_err(|e| CliError::Failed(e.into()))?;
    match report.error {
        Some(e) => Err(CliError::Failed(anyhow::anyhow!(
            "the controller failed: {e}"
        ))),
        None => Ok(()),
    }
}

/// A reference, and where it passes the gates of the race.
type RaceReference = (Arc<Trajectory>, Vec<GatePass>);

/// What a flight needs, built and checked from the `fly` arguments.
struct Flight {
    track: Track,
    laps: u32,
    quad: QuadParams,
    /// The reference and its gate passes, when there is one.
    reference: Option<RaceReference>,
    controller: Box<dyn Controller>,
    config: SimConfig,
}

/// The flight `args` describe, its MPPI on `backend`: the track, the reference, the
/// parameters and the controller built and checked (not the recorder, nor a GPU's limits), so
/// a bench or a sweep can build each of its runs on the CPU before flying any (`batch_fly`).
fn prepare_flight(args: &FlyArgs, backend: BackendChoice) -> Result<Flight, CliError> {
    let track = Track::resolve(&args.track).map_err(|e| CliError::BadInput(e.to_string()))?;
    let laps = args.laps.unwrap_or(track.laps);
    let quad = rotors(args.thrust_max, args.thrust_rate_max)?;
    let reference = load_reference(
        args.reference.as_deref(),
        args.objective,
        &track,
        &args.track,
        laps,
    )?;
    let controller = controller(
        args,
        backend,
        &track,
        &quad,
        reference.as_ref().map(|(r, _)| r.clone()),
    )?;
    let config = SimConfig {
        control_period_s: args.period_ms * 1e-3,
        ..SimConfig::default()
    };
    config
        .validate()
        .map_err(|e| CliError::BadInput(format!("--period-ms: {e}")))?;
    Ok(Flight {
        track,
        laps,
        quad,
        reference,
        controller,
        config,
    })
}

/// Flies the race `args` describe and returns its report (compared with the reference when there
/// is one), showing gates passed on `bar` and writing the recording and the `--trajectory` file
/// when asked: what `fly` prints and what `bench` and `sweep` collect.
fn fly_report(args: &FlyArgs, bar: &ProgressBar) -> Result<RunReport, CliError> {
    if let Some(path) = &args.trajectory {
        check_output("--trajectory", path)?;
    }
    let Flight {
        track,
        laps,
        quad,
        reference,
        mut controller,
        config,
    } = prepare_flight(args, args.backend)?;
    let mut recorder = open_recorder(args)?;
    if let Some(r) = recorder.as_mut() {
        r.log_setup(
            &track,
            &quad,
            &metadata_markdown(&track, laps, controller.backend(), args),
        );
    }
    let stop = interrupt_flag();

    // The measured state at every control step, for --trajectory.
    let mut flown = Vec::new();
    bar.set_length((track.gates.len() * laps as usize) as u64);
    bar.set_position(0);
    bar.set_message(format!("{} t = 0.0 s", track.name));
    let mut report = sim::run(
        &track,
        laps,
        &quad,
        &mut *controller,
        &config,
        &mut |p| {
            bar.set_position(p.gates_passed as u64);
            bar.set_message(format!("{} t = {:.1} s", track.name, p.time_s));
        },
        &mut |mut view| {
            if args.trajectory.is_some() {
                flown.push((view.time_s, *view.state));
            }
            if let Some(r) = recorder.as_mut() {
                r.log_step(&mut view);
            }
            if stop.load(Ordering::Relaxed) {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    );
    report.seed = args.seed;
    if let Some((reference, passes)) = &reference {
        report.compare_with_reference(reference, passes, args.objective == ObjectiveKind::Tracking);
    }
    if let Some(r) = recorder {
        r.finish(&report).map_err(|e| CliError::Failed(e.into()))?;
    }
    if let Some(path) = &args.trajectory {
        // The control steps, and the state the race ended in (the finish, for a finished run;
        // an interrupted one ends at its last control step).
        if flown.last().is_none_or(|&(t, _)| report.final_state.0 > t) {
            flown.push(report.final_state);
        }
        if flown.len() < 2 {
            // The report says why (a controller that failed at once, an interrupt).
            eprintln!(
                "warning: --trajectory {}: the race ended at its start; nothing written",
                path.display()
            );
        } else {
            Trajectory::from_states(&flown)
                .save(path)
                .map_err(|e| CliError::Failed(e.into()))?;
        }
    }
    Ok(report)
}

/// The quadrotor with rotors of `thrust_max` N and `thrust_rate_max` N/s (`--thrust-max`,
/// `--thrust-rate-max` of `fly`, `plan` and `gui`), refused when they cannot lift it.
fn rotors(thrust_max: f64, thrust_rate_max: f64) -> Result<QuadParams, CliError> {
    let quad = QuadParams {
        thrust_max_n: thrust_max,
        thrust_rate_max_n_per_s: thrust_rate_max,
        ..QuadParams::default()
    };
    quad.check_lift()
        .map_err(|e| CliError::BadInput(format!("--thrust-max: {e}")))?;
    Ok(quad)
}

/// The reference of a flight on `track` (given as `track_arg`) with its gate passes over `laps`:
/// `file` (`--reference`), which must fly the track, else the shipped one of the track's name
/// when it flies the track (otherwise none, an error when `objective` needs one).
fn load_reference(
    file: Option<&Path>,
    objective: ObjectiveKind,
    track: &Track,
    track_arg: &str,
    laps: u32,
) -> Result<Option<RaceReference>, CliError> {
    let bad = |e: reference::ReferenceError| CliError::BadInput(e.to_string());
    if let Some(path) = file {
        let trajectory = Trajectory::load(path).map_err(bad)?;
        let passes = sim::race(&trajectory, track, laps, path).map_err(bad)?;
        return Ok(Some((Arc::new(trajectory), passes)));
    }
    // The shipped reference belongs to the shipped track: an edited one of the same name (a local
    // `tracks/<name>.ron`, say the viewer's save) may not fly it, and then only the objectives
    // that follow a reference are refused.
    let plan_one = format!(
        "make one with `mppi-racing plan --track {track_arg} -o ref.csv` and pass `--reference \
         ref.csv`"
    );
    let shipped = Trajectory::builtin(&track.name).map(|t| {
        let path = PathBuf::from(format!("tracks/{}_ref.csv", track.name));
        sim::race(&t, track, laps, &path).map(|passes| (t, passes))
    });
    match shipped {
        Some(Ok((trajectory, passes))) => Ok(Some((Arc::new(trajectory), passes))),
        Some(Err(e)) if objective.needs_reference() => {
            Err(CliError::BadInput(format!("{e}: {plan_one}")))
        }
        None if objective.needs_reference() => Err(CliError::BadInput(format!(
            "track '{}' has no shipped reference: {plan_one}",
            track.name
        ))),
        _ => Ok(None),
    }
}

/// The controller the `fly` arguments describe: MPPI on its backend, or the OCP.
fn controller(
    args: &FlyArgs,
    backend: BackendChoice,
    track: &Track,
    quad: &QuadParams,
    reference: Option<Arc<Trajectory>>,
) -> Result<Box<dyn Controller>, CliError> {
    let objective_params = objective_params(args);
    if args.solver == SolverKind::Ocp {
        let settings = OcpSettings {
            horizon: args.horizon,
            dt_s: args.dt,
            ..OcpSettings::default()
        };
        return ocp::build(args.objective, &objective_params, quad, reference, settings)
            .map_err(|e| CliError::BadInput(format!("--solver ocp: {e}")));
    }
    let sigma = noise_sigma(args);
    let params = MppiParams {
        samples: args.samples,
        horizon: args.horizon,
        dt_s: args.dt,
        lambda: args.lambda,
        sigma,
        seed: args.seed,
        noise_hold_steps: args.noise_hold,
        iterations: args.iterations,
    };
    let objective = objective::build(
        args.objective,
        &objective_params,
        track.frames(),
        reference,
        0,
    )
    .map_err(CliError::BadInput)?;
    Ok(Box::new(on_backend(
        backend, track, quad, params, objective,
    )?))
}

/// The sampling noise the `fly` arguments set: the flags, or the objective's defaults.
fn noise_sigma(args: &FlyArgs) -> NoiseSigma {
    let default = NoiseSigma::default_for(args.objective);
    NoiseSigma::new(
        args.sigma_collective.unwrap_or(default.collective),
        args.sigma_differential.unwrap_or(default.roll),
    )
}

/// The objectives' weights the `fly` arguments set.
fn objective_params(args: &FlyArgs) -> ObjectiveParams {
    let defaults = ocp::default_objective_params(args.solver);
    ObjectiveParams {
        gate: GateProgressParams {
            progress: args.progress,
            linear_progress_weight: args.progress_weight,
            q_near: args.q_near,
            near_threshold_m: args.q_near_threshold,
            q_near_mode: args.q_near_mode,
            temporal_rule: args.temporal_rule,
            center_weight: args.center_weight,
            center_free_radius_m: args.center_free_radius,
            time_weight: args.time_weight,
            time_accel_m_s2: args.time_accel,
            time_handover_speed_m_s: args.time_handover_speed,
            time_aim_m: args.time_aim,
            ..GateProgressParams::default()
        },
        tracking: TrackingParams {
            position: args.q_position,
            velocity: args.q_velocity,
            attitude: args.q_attitude,
            body_rate: args.q_body_rate,
            input: args.r_input,
            terminal: args.q_terminal,
        },
        contouring: ContouringParams {
            progress: args.mu,
            lag: args.q_lag,
            contour: args.q_contour.unwrap_or(defaults.contouring.contour),
            ..ContouringParams::default()
        },
    }
}

/// An MPPI controller for `track` on the backend `choice` names; prints `auto`'s notice.
fn on_backend(
    choice: BackendChoice,
    track: &Track,
    quad: &QuadParams,
    params: MppiParams,
    objective: Box<dyn Objective>,
) -> Result<Mppi, CliError> {
    params
        .validate()
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let (backend, notice) = make_backend(choice, quad, &params, &*objective)
        .map_err(|e| CliError::Failed(anyhow::anyhow!("--backend gpu: {e}")))?;
    if let Some(notice) = notice {
        eprintln!("{notice}");
    }
    Mppi::for_track(track, quad, params, objective)
        .map(|m| m.on_backend(backend, choice == BackendChoice::Auto))
        .map_err(|e| CliError::BadInput(e.to_string()))
}

/// Opens the recording the arguments ask for, before anything flies.
fn open_recorder(args: &FlyArgs) -> Result<Option<Recorder>, CliError> {
    let sink = match (&args.record, args.spawn_viewer) {
        (_, true) => Sink::Spawn,
        (Some(Some(path)), false) => Sink::File(path.clone()),
        (Some(None), false) => Sink::Viewer(args.record_url.clone()),
        (None, false) => return Ok(None),
    };
    match Recorder::open(&sink, args.record_samples) {
        Ok(r) => Ok(Some(r)),
        Err(e @ record::RecordError::Unreachable { .. }) if args.record_best_effort => {
            eprintln!("warning: {e}; flying without recording (--record-best-effort)");
            Ok(None)
        }
        Err(e @ record::RecordError::Unwritable { .. }) => Err(CliError::BadInput(e.to_string())),
        Err(e) => Err(CliError::Failed(e.into())),
    }
}

/// The run's parameters as Markdown, for the recording's metadata.
fn metadata_markdown(track: &Track, laps: u32, backend: &str, args: &FlyArgs) -> String {
    let rows = [
        (
            "track",
            format!("{} ({} gates, {laps} laps)", track.name, track.gates.len()),
        ),
        ("objective", format!("{:?}", args.objective)),
        ("solver", format!("{} ({backend})", args.solver.name())),
        ("seed", args.seed.to_string()),
        ("samples M (MPPI)", args.samples.to_string()),
        ("horizon K", args.horizon.to_string()),
        ("Δt", format!("{} s", args.dt)),
        ("λ (MPPI)", args.lambda.to_string()),
        ("σ collective, differential (MPPI)", {
            let sigma = noise_sigma(args);
            format!("{}, {} N/s", sigma.collective, sigma.roll)
        }),
        (
            "Q_near",
            format!(
                "{} within {} m ({:?})",
                args.q_near, args.q_near_threshold, args.q_near_mode
            ),
        ),
        (
            "progress",
            format!(
                "{:?} (weight {} per m if linear)",
                args.progress, args.progress_weight
            ),
        ),
        ("centre weight", args.center_weight.to_string()),
        (
            "centre free radius",
            format!("{} m", args.center_free_radius),
        ),
        (
            "time-to-go",
            if args.time_weight > 0.0 {
                format!(
                    "{} per s (point mass at {} m/s², aiming {} m in front; handover at {} m/s)",
                    args.time_weight, args.time_accel, args.time_aim, args.time_handover_speed
                )
            } else {
                "off".to_owned()
            },
        ),
        ("temporal rule", format!("{:?}", args.temporal_rule)),
        ("noise hold (MPPI)", format!("{} steps", args.noise_hold)),
        ("iterations per step (MPPI)", args.iterations.to_string()),
        ("thrust-rate limit", format!("{} N/s", args.thrust_rate_max)),
        ("thrust limit", format!("{} N", args.thrust_max)),
        ("control period", format!("{} ms", args.period_ms)),
    ];
    let table = rows.map(|(k, v)| format!("| {k} | {v} |\n")).join("");
    format!("# mppi-racing run\n\n| parameter | value |\n|---|---|\n{table}")
}

/// A flag set by the first Ctrl-C, so the run ends cleanly (report printed, recording closed);
/// a second Ctrl-C exits at once. Installed once per process (`bench` flies many runs).
fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    Arc::clone(FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let handler_flag = Arc::clone(&flag);
        let installed = ctrlc::set_handler(move || {
            if handler_flag.swap(true, Ordering::Relaxed) {
                std::process::exit(130);
            }
        });
        if let Err(e) = installed {
            // Only one handler per process can be installed; without it Ctrl-C simply exits.
            eprintln!("warning: Ctrl-C handler not installed: {e}");
        }
        flag
    }))
}

/// Flies every track × (solver, objective) × seed with `fly`'s defaults and the shared flags
/// after `--`, then writes the
/// paper's tables and figure. Each run is the `fly` command recorded with it in `results.json`.
fn bench(args: &BenchArgs) -> Result<(), CliError> {
    // Every track must load and have a reference (tracking and contouring fly against it)
    // before anything flies: a bench does not stop half-way on a track it could not finish.
    // A `--reference` among the shared flags is checked with each run (`batch_fly`).
    let own_reference = flag_names(&args.fly).any(|name| name == "reference");
    let mut names = Vec::new();
    for (track, entry) in batch_tracks(&args.tracks, &args.seeds)?
        .into_iter()
        .zip(&args.tracks)
    {
        if !own_reference && Trajectory::builtin(&track.name).is_none() {
            return Err(CliError::BadInput(format!(
                "--tracks {entry}: track '{}' has no shipped reference for the tracking and \
                 contouring runs; plan one with `mppi-racing plan` and give it after `--` as \
                 `--reference FILE.csv` (`{{track}}` in it stands for each track's name)",
                track.name
            )));
        }
        names.push(track.name);
    }
    refuse_own_flags(
        "bench",
        flag_names(&args.fly),
        &[
            "track",
            "seed",
            "solver",
            "objective",
            "backend",
            "json",
            "quiet",
        ],
        "the bench sets each run's track, seed, solver, objective and backend (it flies every \
         solver × objective) and writes its own output; choose the tracks, seeds and backend \
         with its --tracks, --seeds and --backend, and --quiet for no progress bar",
    )?;
    let mut settled = None;
    let commands = bench_commands(args, &names)
        .into_iter()
        .map(|argv| batch_fly("bench", argv, &mut settled))
        .collect::<Result<Vec<_>, _>>()?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| CliError::BadInput(format!("--out {}: {e}", args.out.display())))?;
    // Only the shared flags set the thrust limit, so the first run's is every run's (the
    // tracks and seeds are not empty, so there is a first run).
    let thrust_max_n = commands[0].1.thrust_max;
    let flown = fly_all(&commands, args.quiet)?;
    let runs: Vec<paper::BenchRun> = flown
        .runs
        .into_iter()
        .map(|(command, report)| paper::BenchRun { command, report })
        .collect();
    if !runs.is_empty() {
        write_bench_outputs(args, &names, &runs, thrust_max_n)?;
    }
    flown.ended
}

/// A `fly` run: the command that reproduces it (`mppi-racing fly …`) and its parsed arguments.
type FlyCommand = (String, FlyArgs);

/// A `fly` command line (`fly` and its arguments) parsed, with the command that reproduces it.
fn parse_fly(argv: &[String]) -> Result<FlyCommand, clap::Error> {
    let parsed =
        Cli::try_parse_from(std::iter::once("mppi-racing").chain(argv.iter().map(String::as_str)))?;
    let Some(Command::Fly(fly_args)) = parsed.command else {
        unreachable!("the command line starts with `fly`");
    };
    Ok((shell_command(argv), *fly_args))
}

/// `mppi-racing` and `argv` as one line a POSIX shell runs as given.
fn shell_command(argv: &[String]) -> String {
    format!("mppi-racing {}", shell_words(argv))
}

/// The words `argv` joined into one line a POSIX shell splits back into them: a word with
/// anything but letters, digits and `-_.,/=:+@%` is single-quoted (a path with a space stays one
/// argument).
fn shell_words(argv: &[String]) -> String {
    let word = |a: &String| {
        let plain = !a.is_empty()
            && a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.,/=:+@%".contains(c));
        if plain {
            a.clone()
        } else {
            format!("'{}'", a.replace('\'', "'\\''"))
        }
    };
    argv.iter().map(word).collect::<Vec<_>>().join(" ")
}

/// The runs `fly_all` flew, and how it ended: `Ok` when every run flew or Ctrl-C stopped it, the
/// error of the run that could not fly otherwise.
struct Flown {
    runs: Vec<(String, RunReport)>,
    ended: Result<(), CliError>,
}

/// Flies each parsed command in turn, with a progress bar over the runs unless `quiet`, and
/// returns each command with its report. A run that cannot fly ends the loop with its error, and
/// Ctrl-C ends the run in flight, which is left out; either way the runs already flown are kept
/// (and said on stderr), so the caller can still write them. A run whose controller failed is
/// kept, and named on stderr.
fn fly_all(commands: &[FlyCommand], quiet: bool) -> Result<Flown, CliError> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(commands.len() as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg}\n[{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})",
            )
            .map_err(|e| CliError::Failed(e.into()))?
            .progress_chars("=> "),
        );
        bar
    };
    let stop = interrupt_flag();
    let mut runs = Vec::new();
    let mut ended = Ok(());
    for (command, fly_args) in commands {
        bar.set_message(command.clone());
        let report = match fly_report(fly_args, &ProgressBar::hidden()) {
            Ok(report) => report,
            Err(e) => {
                ended = Err(e);
                break;
            }
        };
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Some(e) = &report.error {
            bar.suspend(|| eprintln!("warning: {command}: the controller failed: {e}"));
        }
        runs.push((command.clone(), report));
        bar.inc(1);
    }
    bar.finish_and_clear();
    if runs.len() < commands.len() {
        eprintln!(
            "note: stopped after {} of {} runs; the results cover those",
            runs.len(),
            commands.len()
        );
    }
    Ok(Flown { runs, ended })
}

/// The runs of a sweep, each its setting's label and its `fly` command line, checked (parsed,
/// and its track, reference and controller built on the CPU backend) before any flies: bad
/// input stops the sweep at once, not half-way. `--backend auto` is settled once and written
/// into each command, so the command reproduces the run.
fn sweep_commands(args: &SweepArgs) -> Result<Vec<(String, FlyCommand)>, CliError> {
    let tracks = check_sweep_axes(args)?;
    let mut settled = None;
    let mut runs = Vec::new();
    for setting in sweep::settings(&args.vary) {
        for (entry, track) in args.tracks.iter().zip(&tracks) {
            for seed in &args.seeds {
                let mut argv: Vec<String> = ["fly", "--track", entry, "--seed", &seed.to_string()]
                    .map(str::to_owned)
                    .into();
                argv.extend(for_track(&sweep::flags(&setting), &track.name));
                argv.extend(for_track(&args.fly, &track.name));
                let command = batch_fly("sweep", argv, &mut settled)?;
                runs.push((sweep::label(&setting), command));
            }
        }
    }
    Ok(runs)
}

/// The `fly` command line `argv` of a batch (bench or sweep) made ready before anything flies:
/// parsed and built on the CPU, so a bad flag, value, track, reference or parameter is refused
/// at once (exit code 2, the command named), with `--backend auto` settled once for the whole
/// batch (`settled`) and written into the command that reproduces the run. A recording is one
/// flight's, so a batch refuses it.
fn batch_fly(
    batch: &str,
    mut argv: Vec<String>,
    settled: &mut Option<BackendChoice>,
) -> Result<FlyCommand, CliError> {
    let shown = shell_command(&argv);
    let bad = |m: &str| CliError::BadInput(format!("{batch}: `{shown}`: {m}"));
    let clap_bad = |e: clap::Error| {
        let message = e.to_string();
        let first = message.lines().next().unwrap_or_default();
        bad(first.trim_start_matches("error: "))
    };
    let (_, fly_args) = parse_fly(&argv).map_err(clap_bad)?;
    if fly_args.record.is_some() || fly_args.spawn_viewer || fly_args.trajectory.is_some() {
        return Err(bad(
            "--record, --spawn-viewer and --trajectory record one flight; fly it on its own",
        ));
    }
    if fly_args.backend == BackendChoice::Auto && fly_args.solver == SolverKind::Mppi {
        let backend = *settled.get_or_insert_with(settle_auto);
        set_backend(&mut argv, backend);
    }
    let (command, fly_args) = parse_fly(&argv).map_err(clap_bad)?;
    prepare_flight(&fly_args, BackendChoice::Cpu).map_err(|e| match e {
        CliError::BadInput(m) => CliError::BadInput(format!("{batch}: `{command}`: {m}")),
        other @ CliError::Failed(_) => other,
    })?;
    Ok((command, fly_args))
}

/// Refuses the `fly` flags among `names` (without their dashes) that a batch sets for each run
/// itself (`own`), saying where they go instead (`hint`).
fn refuse_own_flags<'a>(
    batch: &str,
    names: impl IntoIterator<Item = &'a str>,
    own: &[&str],
    hint: &str,
) -> Result<(), CliError> {
    match names.into_iter().find(|name| own.contains(name)) {
        Some(name) => Err(CliError::BadInput(format!("{batch}: --{name}: {hint}"))),
        None => Ok(()),
    }
}

/// The names (without dashes or `=value`) of the flags among the `fly` arguments `argv`.
fn flag_names(argv: &[String]) -> impl Iterator<Item = &str> {
    argv.iter().filter_map(|a| {
        let name = a.strip_prefix("--")?;
        Some(name.split_once('=').map_or(name, |(n, _)| n))
    })
}

/// The tracks of a bench or a sweep, loaded, after refusing empty or repeated tracks or seeds
/// (their runs would merge into one cell or row).
fn batch_tracks(tracks: &[String], seeds: &[u64]) -> Result<Vec<Track>, CliError> {
    if seeds.is_empty() || tracks.is_empty() {
        return Err(CliError::BadInput(
            "--tracks and --seeds need at least one value".to_owned(),
        ));
    }
    if let Some(seed) = sweep::first_repeat(seeds) {
        return Err(CliError::BadInput(format!(
            "--seeds: {seed} is given twice"
        )));
    }
    let mut loaded: Vec<(Track, &str)> = Vec::new();
    for entry in tracks {
        let track =
            Track::resolve(entry).map_err(|e| CliError::BadInput(format!("--tracks: {e}")))?;
        if let Some((_, other)) = loaded.iter().find(|(t, _)| t.name == track.name) {
            return Err(CliError::BadInput(format!(
                "--tracks: {other} and {entry} are both the track '{}'",
                track.name
            )));
        }
        loaded.push((track, entry));
    }
    Ok(loaded.into_iter().map(|(track, _)| track).collect())
}

/// The tracks of a sweep, loaded, after refusing empty or repeated tracks or seeds, and flags
/// that set a run's track or seed itself.
fn check_sweep_axes(args: &SweepArgs) -> Result<Vec<Track>, CliError> {
    let tracks = batch_tracks(&args.tracks, &args.seeds)?;
    refuse_own_flags(
        "sweep",
        args.vary
            .iter()
            .map(|v| v.flag.as_str())
            .chain(flag_names(&args.fly)),
        &["track", "seed", "json", "quiet"],
        "the sweep sets each run's track and seed and writes its own output; give them as its \
         --tracks and --seeds, and its --json and --quiet for the table as JSON and no \
         progress bar",
    )?;
    Ok(tracks)
}

/// The `fly` arguments `argv` of one run of a batch on the track `name`: `{track}` in any of
/// them stands for the track's name (`--reference refs/{track}.csv` gives each track its own).
fn for_track(argv: &[String], name: &str) -> Vec<String> {
    argv.iter().map(|a| a.replace("{track}", name)).collect()
}

/// Sets `--backend` on the `fly` command line `argv` to `backend`: in place of `auto`, or added.
fn set_backend(argv: &mut Vec<String>, backend: BackendChoice) {
    let name = backend_flag(backend);
    if let Some(i) = argv.iter().position(|a| a == "--backend") {
        if let Some(value) = argv.get_mut(i + 1) {
            *value = name;
        }
    } else if let Some(a) = argv.iter_mut().find(|a| a.starts_with("--backend=")) {
        *a = format!("--backend={name}");
    } else {
        argv.extend(["--backend".to_owned(), name]);
    }
}

/// Flies every setting of the swept flags × track × seed and prints one row per setting and
/// track (with `--out`, also writes the table and every run). A run that cannot fly ends the
/// sweep with its error after the table of the runs before it.
fn sweep(args: &SweepArgs) -> Result<(), CliError> {
    let (settings, commands): (Vec<String>, Vec<FlyCommand>) =
        sweep_commands(args)?.into_iter().unzip();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| CliError::BadInput(format!("--out {}: {e}", dir.display())))?;
    }
    let flown = fly_all(&commands, args.quiet)?;
    let runs: Vec<SweepRun> = flown
        .runs
        .into_iter()
        .zip(settings)
        .map(|((command, report), setting)| SweepRun {
            setting,
            command,
            report,
        })
        .collect();
    let rows = sweep::summarise(&runs);
    let table = sweep::markdown(&rows);
    // Printed before the files are written: a full disk at the end of a long sweep does not
    // take the table with it.
    let mut out = std::io::stdout().lock();
    let written = if args.json {
        serde_json::to_writer(&mut out, &serde_json::json!({ "rows": rows }))
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out))
    } else {
        write!(out, "{table}")
    };
    written.map_err(|e| CliError::Failed(e.into()))?;
    if let Some(dir) = &args.out {
        let results = serde_json::to_vec(&runs).map_err(|e| CliError::Failed(e.into()))?;
        write_output(dir, "results.json", &results)?;
        write_output(dir, "sweep.md", table.as_bytes())?;
        write_output(dir, "sweep.csv", sweep::csv(&rows).as_bytes())?;
    }
    flown.ended
}

/// The `fly` command lines of a bench: every track × (solver, objective) × seed.
fn bench_commands(args: &BenchArgs, names: &[String]) -> Vec<Vec<String>> {
    let backend = backend_flag(args.backend);
    let mut commands: Vec<Vec<String>> = Vec::new();
    for (track, name) in args.tracks.iter().zip(names) {
        for (solver, objective) in paper::CONFIGURATIONS {
            let seeds = if solver == "ocp" {
                &args.seeds[..1]
            } else {
                &args.seeds[..]
            };
            for seed in seeds {
                let mut argv = vec!["fly", "--track", track, "--solver", solver];
                argv.extend(["--objective", objective]);
                let seed = seed.to_string();
                argv.extend(["--seed", &seed]);
                if solver == "mppi" {
                    argv.extend(["--backend", &backend]);
                }
                let mut argv: Vec<String> = argv.into_iter().map(str::to_owned).collect();
                argv.extend(for_track(&args.fly, name));
                commands.push(argv);
            }
        }
    }
    commands
}

/// Writes the tables, the figure (its limit line at four rotors of `thrust_max_n`) and
/// `results.json` of `runs` into `--out`, and prints the tables.
fn write_bench_outputs(
    args: &BenchArgs,
    tracks: &[String],
    runs: &[paper::BenchRun],
    thrust_max_n: f64,
) -> Result<(), CliError> {
    let machine = format!(
        "{} ({} threads), {}",
        cpu_name(),
        rayon::current_num_threads(),
        std::env::consts::OS
    );
    let (mut table2_md, table2_csv) = paper::table2(runs, tracks);
    let mut table3_md = paper::table3(runs, &machine);
    if !args.fly.is_empty() {
        let flags = format!(
            "Every run with the `fly` flags `{}`.\n\n",
            shell_words(&args.fly)
        );
        table2_md.insert_str(0, &flags);
        table3_md.insert_str(0, &flags);
    }
    let write = |name: &str, bytes: &[u8]| write_output(&args.out, name, bytes);
    let results = serde_json::to_vec(runs).map_err(|e| CliError::Failed(e.into()))?;
    write("results.json", &results)?;
    write("table2.md", table2_md.as_bytes())?;
    write("table2.csv", table2_csv.as_bytes())?;
    write("table3.md", table3_md.as_bytes())?;
    let split_s: Vec<_> = runs
        .iter()
        .map(|r| &r.report)
        .filter(|r| r.track == "split_s" && r.solver == "mppi" && r.seed == args.seeds[0])
        .map(|r| {
            (
                r.objective.as_str(),
                r.series.time_s.as_slice(),
                r.series.total_thrust_n.as_slice(),
            )
        })
        .collect();
    if !split_s.is_empty() {
        let limit = 4.0 * thrust_max_n;
        let title = format!(
            "Total commanded thrust on Split-S (MPPI, seed {})",
            args.seeds[0]
        );
        let (png, svg) = paper::thrust_figure(&split_s, limit, &title)
            .map_err(|e| CliError::Failed(anyhow::anyhow!("thrust figure: {e}")))?;
        write("thrust_split_s.png", &png)?;
        write("thrust_split_s.svg", svg.as_bytes())?;
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{table2_md}\n{table3_md}\n{} runs written to {}",
        runs.len(),
        args.out.display()
    )
    .map_err(|e| CliError::Failed(e.into()))
}

/// Writes `bytes` to the file `name` in `dir`, atomically.
fn write_output(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), CliError> {
    let path = dir.join(name);
    fsutil::write_atomic(&path, bytes)
        .map_err(|e| CliError::Failed(anyhow::anyhow!("{}: {e}", path.display())))
}

/// What `--backend auto` stands for in a bench or a sweep (`batch_fly` asks once per batch), with
/// one notice when it is the CPU: a hardware GPU if there is one, otherwise the CPU.
fn settle_auto() -> BackendChoice {
    match crate::gpu::GpuContext::new() {
        Ok(ctx) if !ctx.is_software() => BackendChoice::Gpu,
        Ok(ctx) => {
            eprintln!(
                "note: only the software adapter {} exists; MPPI runs on the CPU backend",
                ctx.adapter_name()
            );
            BackendChoice::Cpu
        }
        Err(e) => {
            eprintln!("note: {e}; MPPI runs on the CPU backend");
            BackendChoice::Cpu
        }
    }
}

/// `backend` as the value of `fly --backend` (the name clap parses it from).
fn backend_flag(backend: BackendChoice) -> String {
    backend
        .to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default()
}

/// One controller step per call from a fixed flight state, timed; median and spread.
fn bench_solver(args: &BenchSolverArgs) -> Result<(), CliError> {
    let track = Track::resolve("split_s").map_err(|e| CliError::Failed(e.into()))?;
    let quad = QuadParams::default();
    // One iteration per step: the figure is the cost of one full MPPI iteration.
    let params = MppiParams {
        samples: args.samples,
        horizon: args.horizon,
        iterations: 1,
        ..MppiParams::default()
    };
    let gate = GateProgressParams {
        time_weight: args.time_weight,
        ..GateProgressParams::default()
    };
    let objective = Box::new(GateProgress::new(gate, track.frames()));
    let mut mppi = on_backend(args.backend, &track, &quad, params, objective)?;
    if args.kernels && !mppi.time_kernels(true) {
        return Err(CliError::BadInput(format!(
            "--kernels needs the GPU backend on an adapter with timestamp queries; this run is on the {} backend ({})",
            mppi.backend(),
            mppi.adapter()
        )));
    }
    let x = benchmark_state(&track, &quad);
    let period = SimConfig::default().control_period_s;
    let mut ms = Vec::with_capacity(args.iters);
    let mut kernels = Vec::with_capacity(args.iters);
    for i in 0..10 + args.iters {
        let started = std::time::Instant::now();
        let u = mppi
            .step(i as f64 * period, &x)
            .map_err(|e| CliError::Failed(e.into()))?;
        std::hint::black_box(u);
        if i >= 10 {
            ms.push(started.elapsed().as_secs_f64() * 1e3);
            kernels.extend(mppi.kernel_times());
        }
    }
    ms.sort_by(f64::total_cmp);
    let kernels = median_kernel_times(&kernels);
    let backend = mppi.backend();
    let adapter = if backend == "cpu" {
        format!("{} ({})", cpu_name(), mppi.adapter())
    } else {
        mppi.adapter()
    };
    let (median, p10, p90) = (
        sim::percentile(&ms, 0.5),
        sim::percentile(&ms, 0.1),
        sim::percentile(&ms, 0.9),
    );
    let line = if args.json {
        serde_json::json!({
            "backend": backend,
            "adapter": adapter,
            "samples": args.samples,
            "horizon": args.horizon,
            "iters": args.iters,
            "time_weight": args.time_weight,
            "ms_median": median,
            "ms_p10": p10,
            "ms_p90": p90,
            "kernels_ms_median": kernels,
        })
        .to_string()
    } else {
        let kernels = kernels.map_or(String::new(), |k| {
            format!(
                "; kernels (medians): rollout {:.3}, minimum {:.3}, partial sums {:.3}, final average {:.3} ms",
                k.rollout, k.minimum, k.partial_sums, k.final_average
            )
        });
        format!(
            "{backend} · {adapter} · M {} K {}: median {median:.3} ms (p10 {p10:.3}, p90 {p90:.3}) over {} iterations{kernels}",
            args.samples, args.horizon, args.iters
        )
    };
    writeln!(std::io::stdout(), "{line}").map_err(|e| CliError::Failed(e.into()))
}

/// Each kernel's median over `times`; `None` when there are none (kernels not timed).
fn median_kernel_times(times: &[KernelTimes]) -> Option<KernelTimes> {
    if times.is_empty() {
        return None;
    }
    let median = |of: fn(&KernelTimes) -> f64| {
        let mut v: Vec<f64> = times.iter().map(of).collect();
        v.sort_by(f64::total_cmp);
        sim::percentile(&v, 0.5)
    };
    Some(KernelTimes {
        rollout: median(|k| k.rollout),
        minimum: median(|k| k.minimum),
        partial_sums: median(|k| k.partial_sums),
        final_average: median(|k| k.final_average),
    })
}

/// `gui`: the window, or with `--screenshot` fly, render offscreen, write the PNG, print a line.
fn gui(args: &GuiArgs) -> Result<(), CliError> {
    let track = Track::resolve(&args.track).map_err(|e| CliError::BadInput(e.to_string()))?;
    let quad = rotors(args.thrust_max, args.thrust_rate_max)?;
    // Only the screenshot of the 3D view flies its objective from the start; the window offers
    // the reference-based ones when there is a reference.
    let flown = if args.screenshot.is_some() && !args.window {
        args.objective
    } else {
        ObjectiveKind::Gate
    };
    let params = MppiParams {
        samples: args.samples,
        seed: args.seed,
        ..MppiParams::for_objective(flown)
    };
    params
        .validate()
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let reference = load_reference(
        args.reference.as_deref(),
        flown,
        &track,
        &args.track,
        track.laps,
    )?;
    let setup = viewer::RaceSetup {
        quad,
        reference: reference.map(|(r, _)| r),
    };
    let Some(screenshot) = &args.screenshot else {
        return viewer::app::run(&track, setup, params).map_err(|e| match e {
            viewer::ViewerError::Input(msg) => CliError::BadInput(msg),
            other => CliError::Failed(other.into()),
        });
    };
    check_output("--screenshot", screenshot)?;
    if args.window {
        let frame_ms = viewer::app::window_screenshot(
            &track,
            setup,
            params,
            args.frames,
            (args.width, args.height),
            screenshot,
        )
        .map_err(|e| CliError::Failed(e.into()))?;
        return writeln!(
            std::io::stdout(),
            "{}: the window after {} frames, {frame_ms:.1} ms per frame (mean)",
            screenshot.display(),
            args.frames
        )
        .map_err(|e| CliError::Failed(e.into()));
    }
    let request = viewer::ScreenshotRequest {
        frames: args.frames,
        width: args.width,
        height: args.height,
        fan_stride: args.fan_stride,
        params,
        objective: args.objective,
        setup,
    };
    let report = viewer::screenshot(&track, &request, screenshot).map_err(|e| match e {
        viewer::ViewerError::Input(msg) => CliError::BadInput(msg),
        other => CliError::Failed(other.into()),
    })?;
    writeln!(
        std::io::stdout(),
        "{}: {} frames of {} on {}, {} sampled paths in the fan, {:.1} ms per frame (median)",
        screenshot.display(),
        report.frames,
        track.name,
        report.adapter,
        report.fan_paths,
        report.frame_ms_median
    )
    .map_err(|e| CliError::Failed(e.into()))
}

/// The processor's name from `/proc/cpuinfo`, or `cpu` where there is none.
fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_owned())
        })
        .unwrap_or_else(|| "cpu".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_command_quotes_the_words_a_shell_would_split() {
        let argv = ["fly", "--reference", "my ref.csv", "--mu=8", "it's", ""].map(str::to_owned);
        assert_eq!(
            shell_command(&argv),
            r"mppi-racing fly --reference 'my ref.csv' --mu=8 'it'\''s' ''"
        );
    }
}
