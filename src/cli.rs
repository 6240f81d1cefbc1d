//! The command line: `mppi-racing fly …`.
//!
//! Exit codes: 0 when the command ran (whatever the flight's outcome, which the report states),
//! 2 for bad input (arguments, track files), 1 for anything else.

use std::io::Write;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::model::QuadParams;
use crate::mppi::{Mppi, MppiParams, NoiseSigma};
use crate::objective::{
    Feasibility, FeasibilityParams, GateProgress, GateProgressParams, QNearMode, TemporalRule,
};
use crate::sim::{self, SimConfig};
use crate::track::Track;

/// Exit code for bad input.
pub const EXIT_BAD_INPUT: u8 = 2;

#[derive(Parser, Debug)]
#[command(
    name = "mppi-racing",
    version,
    about = "Drone racing with MPPI control"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Fly a race in the simulator and report its metrics.
    Fly(FlyArgs),
}

/// Control objectives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ObjectiveKind {
    /// Reference-free gate progress (paper eqs. 7–8).
    Gate,
}

#[derive(Args, Debug)]
struct FlyArgs {
    /// Track: a built-in name (`circle`, `figure8`, `split_s`), `tracks/<name>.ron`, or a path.
    #[arg(long, default_value = "split_s")]
    track: String,
    /// Control objective.
    #[arg(long, value_enum, default_value_t = ObjectiveKind::Gate)]
    objective: ObjectiveKind,
    /// Laps to fly (default: the track's own).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    laps: Option<u32>,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of samples M.
    #[arg(long, default_value_t = 8192, value_parser = positive_usize)]
    samples: usize,
    /// Horizon K in steps.
    #[arg(long, default_value_t = 20, value_parser = positive_usize)]
    horizon: usize,
    /// Prediction step Δt, s.
    #[arg(long, default_value_t = 0.03, value_parser = positive_f64, allow_negative_numbers = true)]
    dt: f64,
    /// Softmax temperature λ (in cost units, m²).
    #[arg(long, default_value_t = MppiParams::default().lambda, value_parser = positive_f64, allow_negative_numbers = true)]
    lambda: f64,
    /// Noise σ of the collective thrust rate, N/s.
    #[arg(long, default_value_t = NoiseSigma::default().collective, value_parser = non_negative_f32)]
    sigma_collective: f32,
    /// Noise σ of the roll / pitch / yaw differential thrust rates, N/s.
    #[arg(long, default_value_t = NoiseSigma::default().roll, value_parser = non_negative_f32)]
    sigma_differential: f32,
    /// Steps each noise draw is held for (1: white noise).
    #[arg(long, default_value_t = MppiParams::default().noise_hold_steps, value_parser = positive_usize)]
    noise_hold: usize,
    /// Weight `Q_near` of the near-gate term.
    #[arg(long, default_value_t = GateProgressParams::default().q_near, value_parser = non_negative_f64)]
    q_near: f64,
    /// Distance from the gate within which `Q_near` acts, m.
    #[arg(long, default_value_t = GateProgressParams::default().near_threshold_m, value_parser = positive_f64)]
    q_near_threshold: f64,
    /// Form of the near-gate term.
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().q_near_mode)]
    q_near_mode: QNearMode,
    /// Weight of the crossing offset from the gate centre, per m².
    #[arg(long, default_value_t = GateProgressParams::default().center_weight, value_parser = non_negative_f64)]
    center_weight: f64,
    /// The temporal condition on predicted gate passes.
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().temporal_rule)]
    temporal_rule: TemporalRule,
    /// Controller period, ms.
    #[arg(long, default_value_t = SimConfig::default().control_period_s * 1e3, value_parser = positive_f64)]
    period_ms: f64,
    /// Print one JSON object on stdout instead of the summary.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn positive_usize(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if v > 0 => Ok(v),
        Ok(_) => Err("must be at least 1".into()),
        Err(e) => Err(e.to_string()),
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
        Command::Fly(args) => fly(&args),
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

fn fly(args: &FlyArgs) -> Result<(), CliError> {
    let track = Track::resolve(&args.track).map_err(|e| CliError::BadInput(e.to_string()))?;
    let laps = args.laps.unwrap_or(track.laps);
    let quad = QuadParams::default();
    let sigma = NoiseSigma {
        collective: args.sigma_collective,
        roll: args.sigma_differential,
        pitch: args.sigma_differential,
        yaw: args.sigma_differential,
    };
    let params = MppiParams {
        samples: args.samples,
        horizon: args.horizon,
        dt_s: args.dt,
        lambda: args.lambda,
        sigma,
        seed: args.seed,
        noise_hold_steps: args.noise_hold,
    };
    let objective = match args.objective {
        ObjectiveKind::Gate => Box::new(GateProgress::new(
            GateProgressParams {
                q_near: args.q_near,
                near_threshold_m: args.q_near_threshold,
                q_near_mode: args.q_near_mode,
                temporal_rule: args.temporal_rule,
                center_weight: args.center_weight,
                ..GateProgressParams::default()
            },
            track.frames(),
        )),
    };
    let feasibility = Feasibility::new(FeasibilityParams::default(), &quad, track.frames());
    let mut controller = Mppi::new(params, &quad, objective, feasibility)
        .map_err(|e| CliError::BadInput(e.to_string()))?;
    let config = SimConfig {
        control_period_s: args.period_ms * 1e-3,
        ..SimConfig::default()
    };

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let total = (track.gates.len() * laps as usize) as u64;
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} {msg} [{bar:30}] {pos}/{len} gates ({elapsed})",
            )
            .map_err(|e| CliError::Failed(e.into()))?
            .progress_chars("=> "),
        );
        bar.set_message(format!("{} t = 0.0 s", track.name));
        bar
    };
    let mut report = sim::run(
        &track,
        laps,
        &quad,
        &mut controller,
        &config,
        &mut |p| {
            bar.set_position(p.gates_passed as u64);
            bar.set_message(format!("{} t = {:.1} s", track.name, p.time_s));
        },
        &mut |_| {},
    );
    bar.finish_and_clear();
    report.seed = args.seed;

    let mut out = std::io::stdout().lock();
    let written = if args.json {
        serde_json::to_writer(&mut out, &report)
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out))
    } else {
        writeln!(out, "{}", report.summary())
    };
    written.map_err(|e| CliError::Failed(e.into()))
}
