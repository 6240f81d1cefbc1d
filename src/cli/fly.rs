//! `fly`: one race in the simulator, its report as a summary or JSON; and the flight that `bench`
//! and `sweep` fly for each of their runs ([`fly_report`]).

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::Ordering;

use clap::Args;
use indicatif::ProgressBar;

use super::args::{TrackArg, check_output};
use super::output::{print_result, progress_bar};
use super::{CliError, interrupt_flag};
use crate::controller::{Controller, SolverKind};
use crate::mppi::BackendChoice;
use crate::objective::ObjectiveKind;
use crate::record::{self, Recorder, Sink};
use crate::reference::Trajectory;
use crate::setup::knobs::{KnobError, KnobFile, Knobs, PlantKnobs};
use crate::setup::{self, Device, RaceReference, RaceSettings};
use crate::sim::{self, RunReport};
use crate::track::Track;

#[derive(Args, Debug, Clone)]
pub(super) struct FlyArgs {
    #[command(flatten)]
    pub track: TrackArg,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// A settings file (RON, as the window saves it, or a report's JSON) whose knobs this race
    /// flies; a knob's flag on the command line overrides the file.
    #[arg(long, value_name = "FILE.ron")]
    pub config: Option<PathBuf>,
    /// Reference trajectory CSV (from `mppi-racing plan`); default: the one shipped for a
    /// built-in track. Every objective is compared with it (`time_ratio`).
    #[arg(long, value_name = "FILE.csv")]
    pub reference: Option<PathBuf>,
    /// Laps to fly (default: the track's own).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub laps: Option<u32>,
    #[command(flatten)]
    pub knobs: Knobs,
    /// A plant file (RON, or a report's JSON): how the simulated drone differs from the
    /// controllers' model, what disturbs it and how late its state arrives; a plant flag on the
    /// command line overrides the file.
    #[arg(long, value_name = "FILE.ron")]
    pub plant: Option<PathBuf>,
    #[command(flatten)]
    pub plant_knobs: PlantKnobs,
    #[command(flatten)]
    pub record: RecordFlags,
    /// Write the flown trajectory to this CSV file (atomically): the state at every control step
    /// and where the race ended, in the reference's columns, with the thrust rates that acted
    /// until the next row, so `--reference` and other tools read it.
    #[arg(long, value_name = "FILE.csv")]
    pub trajectory: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the summary.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Recording the run for Rerun.
#[derive(Args, Debug, Clone)]
pub(super) struct RecordFlags {
    /// Record the run for Rerun: to a running viewer (no value; see --record-url) or to an
    /// `.rrd` file (a path).
    #[arg(long, value_name = "FILE.rrd", num_args = 0..=1)]
    #[expect(
        clippy::option_option,
        reason = "clap's form of a flag with an optional value"
    )]
    pub record: Option<Option<PathBuf>>,
    /// Address of the viewer for --record without a file.
    #[arg(long, value_name = "URL", default_value = record::DEFAULT_VIEWER_URL)]
    pub record_url: String,
    /// Start a Rerun viewer (`rerun` on PATH) and stream the run to it.
    #[arg(long, conflicts_with = "record")]
    pub spawn_viewer: bool,
    /// Sampled trajectories logged per MPPI iteration (the lowest-cost ones).
    #[arg(long, default_value_t = record::DEFAULT_BEST_SAMPLES)]
    pub record_samples: usize,
    /// Fly anyway, without recording, when the viewer cannot be reached.
    #[arg(long)]
    pub record_best_effort: bool,
}

impl RecordFlags {
    /// Whether a recording is asked for.
    pub fn any(&self) -> bool {
        self.record.is_some() || self.spawn_viewer
    }
}

/// The flags only MPPI reads (clap's ids), refused with `--solver ocp`.
pub(super) const MPPI_ONLY: [&str; 10] = [
    "samples",
    "lambda",
    "sigma_collective",
    "sigma_differential",
    "sigma_roll",
    "sigma_pitch",
    "sigma_yaw",
    "noise_hold",
    "iterations",
    "record_samples",
];

/// Refuses flags given on a `fly` command line (`matches`) that its solver would ignore, naming
/// them: a sweep over `--lambda` with `--solver ocp` would fly one race many times.
pub(super) fn refuse_ignored_flags(matches: &clap::ArgMatches) -> Result<(), String> {
    let given =
        |id: &&&str| matches.value_source(id) == Some(clap::parser::ValueSource::CommandLine);
    let flag = |id: &str| format!("--{}", id.replace('_', "-"));
    let solver = matches.get_one::<SolverKind>("solver").copied();
    if solver == Some(SolverKind::Ocp)
        && let Some(id) = MPPI_ONLY.iter().find(given)
    {
        return Err(format!(
            "{} sets the sampling optimiser (MPPI), which `--solver ocp` does not run; leave it \
             out or fly `--solver mppi`",
            flag(id)
        ));
    }
    // `--backend cpu` is where the OCP runs anyway; a GPU it would not use is refused.
    if solver == Some(SolverKind::Ocp)
        && matches.get_one::<BackendChoice>("backend") == Some(&BackendChoice::Gpu)
    {
        return Err("--backend gpu: `--solver ocp` runs on the CPU; leave it out".to_owned());
    }
    Ok(())
}

impl FlyArgs {
    /// The knobs this race flies: the settings file's, under the flags given.
    pub fn knobs(&self) -> Result<Knobs, CliError> {
        Knobs::under(&self.knobs, self.config.as_deref()).map_err(CliError::bad)
    }

    /// The race settings these flags describe: the knobs, and the objective's and the solver's
    /// own defaults where one is left out (σ, the contour weight).
    pub fn settings(&self) -> Result<RaceSettings, CliError> {
        let flag = |e: KnobError| CliError::BadInput(e.as_flag());
        let mut settings = self.knobs()?.settings().map_err(flag)?;
        let plant =
            PlantKnobs::under(&self.plant_knobs, self.plant.as_deref()).map_err(CliError::bad)?;
        // The plant's gusts and noise are drawn from the race's seed.
        settings.sim.plant = plant.plant(settings.mppi.seed).map_err(flag)?;
        Ok(settings)
    }
}

pub(super) fn fly(args: &FlyArgs) -> Result<(), CliError> {
    let bar = progress_bar(
        args.quiet,
        0,
        "{spinner} {msg} [{bar:30}] {pos}/{len} gates ({elapsed})",
    )?;
    let flown = args.settings()?;
    let report = fly_report(args, &bar)?;
    bar.finish_and_clear();
    let json = Reported {
        report: &report,
        settings: Knobs::from_settings(&flown),
        plant: PlantKnobs::from_plant(&flown.sim.plant),
    };
    print_result(args.json, &json, || format!("{}\n", report.summary()))?;
    match report.error {
        Some(e) => Err(CliError::Failed(anyhow::anyhow!(
            "the controller failed: {e}"
        ))),
        None => Ok(()),
    }
}

/// `fly --json`: the report, every knob the race flew (`fly --config` reads them back) and the
/// plant it flew (`fly --plant` reads it back).
#[derive(serde::Serialize)]
struct Reported<'a> {
    #[serde(flatten)]
    report: &'a RunReport,
    settings: Knobs,
    plant: PlantKnobs,
}

/// What a flight needs, built and checked from the `fly` arguments.
pub(super) struct Flight {
    track: Track,
    laps: u32,
    settings: RaceSettings,
    /// The reference and its gate passes, when there is one.
    reference: Option<RaceReference>,
    controller: Box<dyn Controller>,
}

/// The flight `args` describe, its MPPI on `backend`: the track, the reference, the
/// parameters and the controller built and checked (not the recorder, nor a GPU's limits), so
/// a bench or a sweep can build each of its runs on the CPU before flying any (`batch_fly`).
pub(super) fn prepare_flight(args: &FlyArgs, backend: BackendChoice) -> Result<Flight, CliError> {
    let mut track = Track::resolve(&args.track.track).map_err(CliError::bad)?;
    let laps = args.laps.unwrap_or(track.laps);
    // The race flown is `laps` long: the controller is built for the race's finish.
    track.laps = laps;
    let settings = args.settings()?;
    let reference = setup::load_reference(
        args.reference.as_deref(),
        settings.objective,
        &track,
        &args.track.track,
        laps,
    )?;
    let controller = setup::controller(
        &settings,
        &track,
        reference.as_ref().map(|(r, _)| r.clone()),
        Device::Choice(backend),
        0,
    )?;
    Ok(Flight {
        track,
        laps,
        settings,
        reference,
        controller,
    })
}

/// Flies the race `args` describe and returns its report (compared with the reference when there
/// is one), showing gates passed on `bar` and writing the recording and the `--trajectory` file
/// when asked: what `fly` prints and what `bench` and `sweep` collect.
pub(super) fn fly_report(args: &FlyArgs, bar: &ProgressBar) -> Result<RunReport, CliError> {
    if let Some(path) = &args.trajectory {
        check_output("--trajectory", path)?;
    }
    let Flight {
        track,
        laps,
        settings,
        reference,
        mut controller,
    } = prepare_flight(args, args.backend)?;
    let mut recorder = open_recorder(&args.record)?;
    if let Some(r) = recorder.as_mut() {
        let metadata = setup::metadata_markdown(
            "mppi-racing run",
            &track,
            laps,
            controller.backend(),
            &settings,
        );
        r.log_setup(&track, &settings.quad, &metadata);
    }
    let stop = interrupt_flag();

    // The plant's true state at every control step, for --trajectory.
    let mut flown = Vec::new();
    bar.set_length((track.gates.len() * laps as usize) as u64);
    bar.set_position(0);
    bar.set_message(format!("{} t = 0.0 s", track.name));
    let mut report = sim::run(
        &track,
        laps,
        &settings.quad,
        &mut *controller,
        &settings.sim,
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
    report.seed = settings.mppi.seed;
    if let Some((reference, passes)) = &reference {
        let tracking = settings.objective == ObjectiveKind::Tracking;
        report.compare_with_reference(reference, passes, tracking);
    }
    if let Some(r) = recorder {
        r.finish(&report).map_err(CliError::failed)?;
    }
    if let Some(path) = &args.trajectory {
        write_trajectory(path, flown, report.final_state)?;
    }
    Ok(report)
}

/// Writes `--trajectory`: the control steps `flown`, and the state the race ended in,
/// `final_state` (the finish, for a finished run; an interrupted one ends at its last control
/// step).
fn write_trajectory(
    path: &std::path::Path,
    mut flown: Vec<(f64, crate::model::State<f64>)>,
    final_state: (f64, crate::model::State<f64>),
) -> Result<(), CliError> {
    if flown.last().is_none_or(|&(t, _)| final_state.0 > t) {
        flown.push(final_state);
    }
    if flown.len() < 2 {
        // The report says why (a controller that failed at once, an interrupt).
        eprintln!(
            "warning: --trajectory {}: the race ended at its start; nothing written",
            path.display()
        );
        return Ok(());
    }
    Trajectory::from_states(&flown)
        .save(path)
        .map_err(CliError::failed)
}

/// Opens the recording the flags ask for, before anything flies.
fn open_recorder(flags: &RecordFlags) -> Result<Option<Recorder>, CliError> {
    let sink = match (&flags.record, flags.spawn_viewer) {
        (_, true) => Sink::Spawn,
        (Some(Some(path)), false) => Sink::File(path.clone()),
        (Some(None), false) => Sink::Viewer(flags.record_url.clone()),
        (None, false) => return Ok(None),
    };
    match Recorder::open(&sink, flags.record_samples) {
        Ok(r) => Ok(Some(r)),
        Err(e @ record::RecordError::Unreachable { .. }) if flags.record_best_effort => {
            eprintln!("warning: {e}; flying without recording (--record-best-effort)");
            Ok(None)
        }
        Err(e @ record::RecordError::Unwritable { .. }) => Err(CliError::bad(e)),
        Err(e) => Err(CliError::failed(e)),
    }
}
