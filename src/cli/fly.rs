//! `fly`: one race in the simulator, its report as a summary or JSON; and the flight that `bench`
//! and `sweep` fly for each of their runs ([`fly_report`]).

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::Ordering;

use clap::Args;
use indicatif::ProgressBar;

use super::args::{
    RotorArgs, SamplesArg, TrackArg, check_output, gates_ahead, non_negative_f32, non_negative_f64,
    positive_f64, positive_usize, prediction_step,
};
use super::output::{print_result, progress_bar};
use super::{CliError, interrupt_flag};
use crate::controller::{Controller, SolverKind};
use crate::mppi::{BackendChoice, MppiParams, NoiseSigma};
use crate::objective::{
    ContouringParams, GateProgressParams, ObjectiveKind, ObjectiveParams, ProgressMeasure,
    QNearMode, TemporalRule, TrackingParams,
};
use crate::record::{self, Recorder, Sink};
use crate::reference::Trajectory;
use crate::setup::{self, Device, RaceReference, RaceSettings};
use crate::sim::{self, RunReport, SimConfig};
use crate::track::Track;

#[derive(Args, Debug, Clone)]
pub(super) struct FlyArgs {
    #[command(flatten)]
    pub track: TrackArg,
    /// Control objective.
    #[arg(long, value_enum, default_value_t = ObjectiveKind::Gate)]
    pub objective: ObjectiveKind,
    /// Optimiser: sampling MPPI, or the gradient-based OCP (SQP-RTI; tracking and contouring).
    #[arg(long, value_enum, default_value_t = SolverKind::Mppi)]
    pub solver: SolverKind,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Reference trajectory CSV (from `mppi-racing plan`); default: the one shipped for a
    /// built-in track. Every objective is compared with it (`time_ratio`).
    #[arg(long, value_name = "FILE.csv")]
    pub reference: Option<PathBuf>,
    /// Laps to fly (default: the track's own).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub laps: Option<u32>,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub samples: SamplesArg,
    #[command(flatten)]
    pub mppi: MppiFlags,
    #[command(flatten)]
    pub gate: GateFlags,
    #[command(flatten)]
    pub tracking: TrackingFlags,
    #[command(flatten)]
    pub contouring: ContouringFlags,
    #[command(flatten)]
    pub rotors: RotorArgs,
    /// Controller period, ms.
    #[arg(long, default_value_t = SimConfig::default().control_period_s * 1e3, value_parser = positive_f64, allow_negative_numbers = true)]
    pub period_ms: f64,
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

/// The optimiser's horizon and step (both solvers), and the sampling flags (MPPI only).
#[derive(Args, Debug, Clone)]
pub(super) struct MppiFlags {
    /// Horizon K in steps.
    #[arg(long, default_value_t = 20, value_parser = positive_usize, allow_negative_numbers = true)]
    pub horizon: usize,
    /// Prediction step Δt, s (at most 0.1: one RK4 step must resolve the attitude dynamics).
    #[arg(long, default_value_t = 0.03, value_parser = prediction_step, allow_negative_numbers = true)]
    pub dt: f64,
    /// Softmax temperature λ (in cost units, m²).
    #[arg(long, default_value_t = MppiParams::default().lambda, value_parser = positive_f64, allow_negative_numbers = true)]
    pub lambda: f64,
    /// Noise σ of the collective thrust rate, N/s [default: 20 for gate progress; 0.5 for
    /// tracking and 1 for contouring, which sample around their reference's inputs].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_collective: Option<f32>,
    /// Noise σ of the roll / pitch / yaw differential thrust rates, N/s [default: 3 for gate
    /// progress, 0.25 for tracking, 0.5 for contouring].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_differential: Option<f32>,
    /// Steps each noise draw is held for (1: white noise).
    #[arg(long, default_value_t = MppiParams::default().noise_hold_steps, value_parser = positive_usize, allow_negative_numbers = true)]
    pub noise_hold: usize,
    /// MPPI iterations per control step (1–64), each sampling around the previous one's result
    /// (1: the paper's single update).
    #[arg(long, default_value_t = MppiParams::default().iterations, value_parser = positive_usize, allow_negative_numbers = true)]
    pub iterations: usize,
}

/// The gate-progress objective's weights.
#[derive(Args, Debug, Clone)]
pub(super) struct GateFlags {
    /// How progress toward the target gate is measured (`squared`: the paper's eq. 7).
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().progress)]
    pub progress: ProgressMeasure,
    /// Cost per metre of progress with `--progress linear`.
    #[arg(long, default_value_t = GateProgressParams::default().linear_progress_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub progress_weight: f64,
    /// Weight `Q_near` of the near-gate term.
    #[arg(long, default_value_t = GateProgressParams::default().q_near, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_near: f64,
    /// Distance from the gate within which `Q_near` acts, m.
    #[arg(long, default_value_t = GateProgressParams::default().near_threshold_m, value_parser = positive_f64, allow_negative_numbers = true)]
    pub q_near_threshold: f64,
    /// Form of the near-gate term.
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().q_near_mode)]
    pub q_near_mode: QNearMode,
    /// Weight of the crossing offset from the gate centre, per m².
    #[arg(long, default_value_t = GateProgressParams::default().center_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub center_weight: f64,
    /// Passes this close to the gate centre earn the full centre reward, m.
    #[arg(long, default_value_t = GateProgressParams::default().center_free_radius_m, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub center_free_radius: f64,
    /// Gate progress: cost per second of the point-mass time-to-go from the horizon's last state
    /// to its target gate (0: off; 25 flew Split-S 6 % faster and the circle 5 % slower).
    #[arg(long, default_value_t = GateProgressParams::default().time_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_weight: f64,
    /// Gate progress: the time-to-go's point-mass acceleration, m/s².
    #[arg(long, default_value_t = GateProgressParams::default().time_accel_m_s2, value_parser = positive_f64, allow_negative_numbers = true)]
    pub time_accel: f64,
    /// Gate progress: how far in front of a gate the time-to-go aims first, m.
    #[arg(long, default_value_t = GateProgressParams::default().time_aim_m, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_aim: f64,
    /// Gate progress: speed through a gate's centre at which switching to the next is neutral
    /// for the time-to-go, m/s.
    #[arg(long, default_value_t = GateProgressParams::default().time_handover_speed_m_s, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_handover_speed: f64,
    /// The temporal condition on predicted gate passes (`same-step`: the paper's; off by default,
    /// where the cost-to-go makes the time continuous through a gate).
    #[arg(long, value_enum, default_value_t = GateProgressParams::default().temporal_rule)]
    pub temporal_rule: TemporalRule,
    /// Gate progress: gates the point-mass cost-to-go looks ahead from the target (0: off).
    #[arg(long, default_value_t = GateProgressParams::default().lookahead_gates, value_parser = gates_ahead, allow_negative_numbers = true)]
    pub lookahead_gates: usize,
    /// Gate progress: cost per second of the cost-to-go.
    #[arg(long, default_value_t = GateProgressParams::default().cost_to_go_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub cost_to_go_weight: f64,
    /// Gate progress: the cost-to-go's point-mass acceleration, m/s² [default: the
    /// quadrotor's thrust over its mass, 32.4 with the default rotors].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub point_mass_accel: Option<f64>,
}

impl GateFlags {
    fn params(&self) -> GateProgressParams {
        GateProgressParams {
            progress: self.progress,
            linear_progress_weight: self.progress_weight,
            q_near: self.q_near,
            near_threshold_m: self.q_near_threshold,
            q_near_mode: self.q_near_mode,
            temporal_rule: self.temporal_rule,
            center_weight: self.center_weight,
            center_free_radius_m: self.center_free_radius,
            time_weight: self.time_weight,
            time_accel_m_s2: self.time_accel,
            time_handover_speed_m_s: self.time_handover_speed,
            time_aim_m: self.time_aim,
            lookahead_gates: self.lookahead_gates,
            cost_to_go_weight: self.cost_to_go_weight,
            ..GateProgressParams::default()
        }
    }
}

/// The tracking objective's weights.
#[derive(Args, Debug, Clone)]
pub(super) struct TrackingFlags {
    /// Tracking: weight of the position error, per m².
    #[arg(long, default_value_t = TrackingParams::default().position, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_position: f64,
    /// Tracking: weight of the velocity error, per (m/s)².
    #[arg(long, default_value_t = TrackingParams::default().velocity, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_velocity: f64,
    /// Tracking: weight of the attitude error `1 − (q·q_ref)²`.
    #[arg(long, default_value_t = TrackingParams::default().attitude, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_attitude: f64,
    /// Tracking: weight of the body-rate error, per (rad/s)².
    #[arg(long, default_value_t = TrackingParams::default().body_rate, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_body_rate: f64,
    /// Tracking: input weight R, per (N/s)² of rotor-thrust rate.
    #[arg(long, default_value_t = TrackingParams::default().input, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub r_input: f64,
    /// Tracking: terminal weight `Q_K = q_terminal · Q`.
    #[arg(long, default_value_t = TrackingParams::default().terminal, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_terminal: f64,
}

/// The contouring objective's weights.
#[derive(Args, Debug, Clone)]
pub(super) struct ContouringFlags {
    /// Contouring: reward μ per m/s of progress speed.
    #[arg(long, default_value_t = ContouringParams::default().progress, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub mu: f64,
    /// Contouring: weight of the lag error, per m².
    #[arg(long, default_value_t = ContouringParams::default().lag, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_lag: f64,
    /// Contouring: weight of the contour error, per m² (default: 200 for MPPI, 400 for the OCP).
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_contour: Option<f64>,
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
pub(super) const MPPI_ONLY: [&str; 7] = [
    "samples",
    "lambda",
    "sigma_collective",
    "sigma_differential",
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
    /// The race settings these flags describe: the flags, and the objective's and the solver's
    /// own defaults where a flag is left out (σ, the contour weight).
    pub fn settings(&self) -> Result<RaceSettings, CliError> {
        let quad = self.rotors.quad()?;
        let defaults =
            RaceSettings::for_objective(self.solver, self.objective).with_quad(quad.clone());
        let sigma = NoiseSigma::new(
            self.mppi
                .sigma_collective
                .unwrap_or(defaults.mppi.sigma.collective),
            self.mppi
                .sigma_differential
                .unwrap_or(defaults.mppi.sigma.roll),
        );
        let contour = self
            .contouring
            .q_contour
            .unwrap_or(defaults.objective_params.contouring.contour);
        let sim = SimConfig {
            control_period_s: self.period_ms * 1e-3,
            ..SimConfig::default()
        };
        sim.validate()
            .map_err(|e| CliError::BadInput(format!("--period-ms: {e}")))?;
        let mut gate = self.gate.params();
        gate.point_mass_accel_m_s2 = self
            .gate
            .point_mass_accel
            .unwrap_or(defaults.objective_params.gate.point_mass_accel_m_s2);
        Ok(RaceSettings {
            solver: self.solver,
            objective: self.objective,
            objective_params: ObjectiveParams {
                gate,
                tracking: TrackingParams {
                    position: self.tracking.q_position,
                    velocity: self.tracking.q_velocity,
                    attitude: self.tracking.q_attitude,
                    body_rate: self.tracking.q_body_rate,
                    input: self.tracking.r_input,
                    terminal: self.tracking.q_terminal,
                },
                contouring: ContouringParams {
                    progress: self.contouring.mu,
                    lag: self.contouring.q_lag,
                    contour,
                    ..ContouringParams::default()
                },
            },
            mppi: MppiParams {
                samples: self.samples.samples,
                horizon: self.mppi.horizon,
                dt_s: self.mppi.dt,
                lambda: self.mppi.lambda,
                sigma,
                seed: self.seed,
                noise_hold_steps: self.mppi.noise_hold,
                iterations: self.mppi.iterations,
            },
            quad,
            sim,
        })
    }
}

pub(super) fn fly(args: &FlyArgs) -> Result<(), CliError> {
    let bar = progress_bar(
        args.quiet,
        0,
        "{spinner} {msg} [{bar:30}] {pos}/{len} gates ({elapsed})",
    )?;
    let report = fly_report(args, &bar)?;
    bar.finish_and_clear();
    print_result(args.json, &report, || format!("{}\n", report.summary()))?;
    match report.error {
        Some(e) => Err(CliError::Failed(anyhow::anyhow!(
            "the controller failed: {e}"
        ))),
        None => Ok(()),
    }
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
    let track = Track::resolve(&args.track.track).map_err(CliError::bad)?;
    let laps = args.laps.unwrap_or(track.laps);
    let settings = args.settings()?;
    let reference = setup::load_reference(
        args.reference.as_deref(),
        args.objective,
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

    // The measured state at every control step, for --trajectory.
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
    report.seed = args.seed;
    if let Some((reference, passes)) = &reference {
        report.compare_with_reference(reference, passes, args.objective == ObjectiveKind::Tracking);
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
