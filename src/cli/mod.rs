//! The command line: `mppi-racing fly …`, one file per command, the argument groups they share
//! ([`args`]), the runner of many `fly`s that `bench`, `sweep` and `robustness` are made of
//! ([`batch`]), and the output helpers ([`output`]).
//!
//! Exit codes: 0 when the command ran, a flight that crashed or ran out of time included (the
//! report states it); 1, after the report, when `fly`'s controller failed or its state diverged,
//! or when `plan`'s trajectory does not fly the track; 2 for bad input (arguments, track files;
//! clap's usage errors too); 1 for anything else; 130 after Ctrl-C (what was flown is written,
//! the report marked `interrupted`; a second Ctrl-C exits at once). A batch (`bench`,
//! `sweep`, `robustness`) keeps a run whose controller failed or whose state diverged and exits
//! 0; a run that cannot fly stops it, and it exits with that run's code after writing the runs
//! flown.

mod args;
mod batch;
mod bench;
mod bench_solver;
mod fly;
mod gui;
mod output;
mod plan;
mod robustness;
mod sweep;

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use crate::setup::SetupError;

/// Exit code for bad input.
pub const EXIT_BAD_INPUT: u8 = 2;

/// Exit code of a command that Ctrl-C stopped after it wrote what it had (128 + SIGINT, as a
/// shell reports a process killed by it, so a script can tell).
pub const EXIT_INTERRUPTED: u8 = 130;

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
    Fly(Box<fly::FlyArgs>),
    /// Time full MPPI iterations (sampling, rollouts, costs, weights, update) on Split-S.
    BenchSolver(bench_solver::BenchSolverArgs),
    /// Regenerate the paper's comparison: fly every track × objective × solver and write Table II
    /// (`table2.md`, `.csv`), Table III (`table3.md`), Fig. 5 (`thrust_split_s.png`, `.svg`) and
    /// every run (`results.json`) into a directory.
    Bench(bench::BenchArgs),
    /// Tune: fly the same races at several values of `fly`'s flags (every combination × track ×
    /// seed) and print one row per setting and track: finished runs, time ratio, waypoint
    /// distance, tracking RMSE and step time, each over the seeds.
    Sweep(sweep::SweepArgs),
    /// Watch MPPI fly and retune it live: the race on the GPU backend, drawn on the same device
    /// (drone, gates, trail, prediction, the fan of sampled trajectories), with a tuning panel.
    /// `--screenshot` renders offscreen instead and writes a PNG.
    Gui(Box<gui::GuiArgs>),
    /// Fly every controller on a drone that differs from its model: each plant perturbation
    /// (mass, thrust, a weak rotor, motor lag, drag, gusts, torque, latency, command delay,
    /// noise) alone at each level, and a realistic plant, or (`--randomize N`) N random plants a
    /// seed with all of them at once; write `robustness.md`, `.csv`, `.png`.
    Robustness(robustness::RobustnessArgs),
    /// Plan a time-optimal reference trajectory through a track's gates (the tracking and
    /// contouring objectives follow it), or solve CPC's Split-S problem to check the planner.
    Plan(plan::PlanArgs),
}

/// The command line `argv` (its first word the program's name) parsed, with the checks clap's
/// derive cannot express: flags given to a command that would ignore them.
fn parse<I, T>(argv: I) -> Result<Cli, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let mut command = Cli::command();
    let matches = command.try_get_matches_from_mut(argv)?;
    if let Some(("fly", fly)) = matches.subcommand() {
        fly::refuse_ignored_flags(fly)
            .map_err(|m| command.error(clap::error::ErrorKind::ArgumentConflict, m))?;
    }
    Cli::from_arg_matches(&matches).map_err(|e| e.format(&mut command))
}

/// Runs the command line; returns the process exit code.
#[must_use]
pub fn main() -> ExitCode {
    let cli = match parse(std::env::args_os()) {
        Ok(cli) => cli,
        Err(e) => {
            // clap prints help/version to stdout (exit 0) and usage errors to stderr (exit 2).
            e.print().ok();
            return ExitCode::from(e.exit_code() as u8);
        }
    };
    let result = match cli.command {
        Some(Command::Fly(args)) => fly::fly(&args),
        Some(Command::BenchSolver(args)) => bench_solver::bench_solver(&args),
        Some(Command::Bench(args)) => bench::bench(&args),
        Some(Command::Sweep(args)) => sweep::sweep(&args),
        Some(Command::Gui(args)) => gui::gui(&args),
        Some(Command::Plan(args)) => plan::plan(&args),
        Some(Command::Robustness(args)) => robustness::robustness(&args),
        None => gui::gui(&gui::GuiArgs::parse_from(["gui"])),
    };
    match result {
        Ok(()) if interrupted() => {
            eprintln!("interrupted: what was flown before Ctrl-C is written, marked as such");
            ExitCode::from(EXIT_INTERRUPTED)
        }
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

impl CliError {
    /// Something other than the user's input went wrong.
    fn failed(e: impl Into<anyhow::Error>) -> Self {
        Self::Failed(e.into())
    }

    /// The user's input, as `e` says.
    fn bad(e: impl std::fmt::Display) -> Self {
        Self::BadInput(e.to_string())
    }
}

impl From<SetupError> for CliError {
    fn from(e: SetupError) -> Self {
        match e {
            SetupError::Input(m) => Self::BadInput(m),
            SetupError::Gpu(e) => Self::Failed(anyhow::anyhow!("--backend gpu: {e}")),
        }
    }
}

/// The flag [`interrupt_flag`] hands out, once a command asked for it.
static INTERRUPT: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();

/// Whether Ctrl-C stopped the command.
fn interrupted() -> bool {
    INTERRUPT.get().is_some_and(|f| f.load(Ordering::Relaxed))
}

/// A flag set by the first Ctrl-C, so the run ends cleanly (report printed, recording closed)
/// and the command exits with [`EXIT_INTERRUPTED`]; a second Ctrl-C exits at once. Installed
/// once per process (`bench` flies many runs).
fn interrupt_flag() -> Arc<AtomicBool> {
    Arc::clone(INTERRUPT.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let handler_flag = Arc::clone(&flag);
        let installed = ctrlc::set_handler(move || {
            if handler_flag.swap(true, Ordering::Relaxed) {
                std::process::exit(i32::from(EXIT_INTERRUPTED));
            }
        });
        if let Err(e) = installed {
            // Only one handler per process can be installed; without it Ctrl-C simply exits.
            eprintln!("warning: Ctrl-C handler not installed: {e}");
        }
        flag
    }))
}
