//! One place that builds a race from its settings — the reference with its gate passes, the
//! objective, and the controller (MPPI on its backend, or the OCP) — and writes the settings down
//! for a recording. The command line, the window and the recorder all call it, so what `fly`
//! flies and what the window flies cannot drift apart. Its knobs, as flags and as a settings
//! file, are [`knobs`]; the rule each value obeys is in [`rules`].

pub mod knobs;
pub mod rules;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::controller::{Controller, SolverKind};
use crate::gpu::{GpuContext, GpuError};
use crate::model::QuadParams;
use crate::mppi::{BackendChoice, GpuBackend, Mppi, MppiParams, NoiseSigma, SampledPaths};
use crate::objective::{self, Objective, ObjectiveKind, ObjectiveParams};
use crate::ocp::{self, OcpSettings};
use crate::reference::{ReferenceError, Trajectory};
use crate::sim::{GatePass, SimConfig};
use crate::track::Track;

/// Everything that decides how a race is flown, but the track: the solver and its objective with
/// every weight, MPPI's parameters (the OCP takes its horizon and step from them), the quadrotor
/// and the closed loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RaceSettings {
    /// The optimiser.
    pub solver: SolverKind,
    /// The objective flown.
    pub objective: ObjectiveKind,
    /// Every objective's weights.
    pub objective_params: ObjectiveParams,
    /// The sampling optimiser's parameters (the OCP uses the horizon and the step).
    pub mppi: MppiParams,
    /// The quadrotor, for the plant and the controllers.
    pub quad: QuadParams,
    /// The closed loop (control period).
    pub sim: SimConfig,
}

impl Default for RaceSettings {
    fn default() -> Self {
        Self::for_objective(SolverKind::Mppi, ObjectiveKind::Gate)
    }
}

impl RaceSettings {
    /// The defaults for `objective` flown by `solver`: the objective's own sampling noise and the
    /// solver's own contour weight.
    #[must_use]
    pub fn for_objective(solver: SolverKind, objective: ObjectiveKind) -> Self {
        Self {
            solver,
            objective,
            objective_params: ocp::default_objective_params(solver),
            mppi: default_mppi(objective),
            quad: QuadParams::default(),
            sim: SimConfig::default(),
        }
    }

    /// The same flown by `quad`: the cost-to-go's point mass takes its thrust.
    #[must_use]
    pub fn with_quad(mut self, quad: QuadParams) -> Self {
        self.objective_params.gate.point_mass_accel_m_s2 = quad.thrust_accel_m_s2();
        self.quad = quad;
        self
    }
}

/// MPPI's parameters for `objective`: Table I's, with the objective's own sampling
/// ([`sampling_defaults`]).
#[must_use]
pub fn default_mppi(objective: ObjectiveKind) -> MppiParams {
    let mut mppi = MppiParams::default();
    sampling_defaults(objective, &mut mppi);
    mppi
}

/// Sets how MPPI samples for `objective`: its noise, and the iterations and steps it flies
/// best with. Gate progress, which samples widely around no reference, anneals its noise over
/// four iterations (σ halved from each to the next) and stretches its horizon with the speed
/// (0.045 s per m/s, up to 1.1 s): chosen on the tuning tracks on 2026-12-22
/// (`docs/EXPERIMENTS.md`, *Annealed iterations and a horizon stretched with the speed*; the
/// fourth iteration since the race's finish was priced, *The race's finish*).
/// Tracking and contouring keep two iterations of the same noise on uniform steps.
pub fn sampling_defaults(objective: ObjectiveKind, mppi: &mut MppiParams) {
    let table = MppiParams::default();
    mppi.sigma = default_sigma(objective);
    let (iterations, sigma_decay, horizon_per_speed_s) = match objective {
        ObjectiveKind::Gate => (4, 0.5, 0.045),
        ObjectiveKind::Tracking | ObjectiveKind::Contouring => (
            table.iterations,
            table.sigma_decay,
            table.horizon_per_speed_s,
        ),
    };
    mppi.iterations = iterations;
    mppi.sigma_decay = sigma_decay;
    mppi.horizon_per_speed_s = horizon_per_speed_s;
    mppi.dt_growth = table.dt_growth;
}

/// Whether `mppi` samples as `objective`'s own [`sampling_defaults`] say.
#[must_use]
pub fn samples_by_default(objective: ObjectiveKind, mppi: &MppiParams) -> bool {
    let mut own = mppi.clone();
    sampling_defaults(objective, &mut own);
    own == *mppi
}

/// The sampling noise `objective` declares for itself ([`ObjectiveKind::noise_sigma_n_per_s`]).
#[must_use]
pub fn default_sigma(objective: ObjectiveKind) -> NoiseSigma {
    let [collective, differential] = objective.noise_sigma_n_per_s();
    NoiseSigma::new(collective, differential)
}

/// Why a race could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The settings or a file cannot make a race (a parameter out of range, a reference that
    /// misses the track, an objective the solver cannot fly): the user's input.
    #[error("{0}")]
    Input(String),
    /// The GPU backend could not be built.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Where MPPI runs.
#[derive(Clone, Copy)]
pub enum Device<'a> {
    /// As `--backend` says: the CPU, a GPU of its own (its sampled paths kept private), or `auto`
    /// (a hardware GPU if there is one, the CPU otherwise, with a notice on stderr).
    Choice(BackendChoice),
    /// The GPU backend on a device shared with a renderer, its rollouts kept for the fan.
    Shared(&'a Arc<GpuContext>),
}

/// MPPI for `track` with `params` and `objective`, on `device`.
///
/// # Errors
/// A parameter is out of range ([`SetupError::Input`]) or the GPU backend fails to build.
pub fn mppi(
    track: &Track,
    quad: &QuadParams,
    params: MppiParams,
    objective: Box<dyn Objective>,
    device: Device<'_>,
) -> Result<Mppi, SetupError> {
    params
        .validate()
        .map_err(|e| SetupError::Input(e.to_string()))?;
    let (backend, fall_back) = match device {
        Device::Choice(choice) => {
            let (backend, notice) = crate::mppi::make_backend(choice, quad, &params, &*objective)?;
            if let Some(notice) = notice {
                eprintln!("{notice}");
            }
            (backend, choice == BackendChoice::Auto)
        }
        Device::Shared(ctx) => {
            let backend: Box<dyn crate::mppi::Backend> = Box::new(GpuBackend::new(
                Arc::clone(ctx),
                quad,
                &params,
                &*objective,
                SampledPaths::Drawn,
            )?);
            (backend, false)
        }
    };
    Mppi::for_track(track, quad, params, objective)
        .map(|m| m.on_backend(backend, fall_back))
        .map_err(|e| SetupError::Input(e.to_string()))
}

/// The OCP for `kind` with `params`, on MPPI's horizon and step in `mppi`.
///
/// # Errors
/// The OCP cannot fly `kind` (the gate objective), or it needs a reference and has none.
pub fn ocp(
    kind: ObjectiveKind,
    params: &ObjectiveParams,
    quad: &QuadParams,
    reference: Option<Arc<Trajectory>>,
    mppi: &MppiParams,
) -> Result<Box<dyn Controller>, SetupError> {
    let settings = OcpSettings {
        horizon: mppi.horizon,
        dt_s: mppi.dt_s,
        ..OcpSettings::default()
    };
    ocp::build(kind, params, quad, reference, settings)
        .map_err(|e| SetupError::Input(format!("--solver ocp: {e}")))
}

/// The controller `settings` describe for `track`: MPPI on `device` or the OCP, its objective
/// counting `gates_passed` gates already passed (a controller taking over a race).
///
/// # Errors
/// As [`mppi`] and [`ocp`], and an objective that cannot be built (a reference it needs).
pub fn controller(
    settings: &RaceSettings,
    track: &Track,
    reference: Option<Arc<Trajectory>>,
    device: Device<'_>,
    gates_passed: usize,
) -> Result<Box<dyn Controller>, SetupError> {
    if settings.solver == SolverKind::Ocp {
        return ocp(
            settings.objective,
            &settings.objective_params,
            &settings.quad,
            reference,
            &settings.mppi,
        );
    }
    if settings.objective == ObjectiveKind::Contouring && settings.mppi.grows() {
        return Err(SetupError::Input(GROWING_STEPS_RULE.into()));
    }
    let objective = objective::build(
        settings.objective,
        &settings.objective_params,
        track,
        reference,
        gates_passed,
    )
    .map_err(SetupError::Input)?;
    Ok(Box::new(mppi(
        track,
        &settings.quad,
        settings.mppi.clone(),
        objective,
        device,
    )?))
}

/// Why contouring refuses growing prediction steps, in words.
pub const GROWING_STEPS_RULE: &str = "contouring integrates its progress over uniform prediction steps: --dt-growth and --horizon-per-speed serve gate progress and tracking";

/// A reference, and where it passes the gates of the race.
pub type RaceReference = (Arc<Trajectory>, Vec<GatePass>);

/// The reference of a race on `track` (named `track_arg` by the user) over `laps`, with its gate
/// passes: `file`, which must fly the track, else the shipped one of the track's name when it
/// flies the track (otherwise none, an error when `objective` needs one).
///
/// # Errors
/// The file cannot be read or misses the track, or `objective` needs a reference and there is
/// none that flies the track.
pub fn load_reference(
    file: Option<&Path>,
    objective: ObjectiveKind,
    track: &Track,
    track_arg: &str,
    laps: u32,
) -> Result<Option<RaceReference>, SetupError> {
    let bad = |e: ReferenceError| SetupError::Input(e.to_string());
    if let Some(path) = file {
        let trajectory = Trajectory::load(path).map_err(bad)?;
        let passes = crate::sim::race(&trajectory, track, laps, path).map_err(bad)?;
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
        crate::sim::race(&t, track, laps, &path).map(|passes| (t, passes))
    });
    match shipped {
        Some(Ok((trajectory, passes))) => Ok(Some((Arc::new(trajectory), passes))),
        Some(Err(e)) if objective.needs_reference() => {
            Err(SetupError::Input(format!("{e}: {plan_one}")))
        }
        None if objective.needs_reference() => Err(SetupError::Input(format!(
            "track '{}' has no shipped reference: {plan_one}",
            track.name
        ))),
        _ => Ok(None),
    }
}

/// `settings` as a Markdown table under `title`, for a recording's metadata: what flew `laps`
/// laps of `track` on `backend` (`fly --record` and the window's Record toggle write the same).
#[must_use]
pub fn metadata_markdown(
    title: &str,
    track: &Track,
    laps: u32,
    backend: &str,
    settings: &RaceSettings,
) -> String {
    let (mppi, gate, quad) = (
        &settings.mppi,
        &settings.objective_params.gate,
        &settings.quad,
    );
    let rows = [
        (
            "track",
            format!("{} ({} gates, {laps} laps)", track.name, track.gates.len()),
        ),
        ("objective", format!("{:?}", settings.objective)),
        ("solver", format!("{} ({backend})", settings.solver.name())),
        ("seed", mppi.seed.to_string()),
        ("samples M (MPPI)", mppi.samples.to_string()),
        ("horizon K", mppi.horizon.to_string()),
        ("Δt", format!("{} s", mppi.dt_s)),
        ("λ (MPPI)", mppi.lambda.to_string()),
        (
            "σ collective, differential (MPPI)",
            format!("{}, {} N/s", mppi.sigma.collective, mppi.sigma.roll),
        ),
        (
            "Q_near",
            format!(
                "{} within {} m ({:?})",
                gate.q_near, gate.near_threshold_m, gate.q_near_mode
            ),
        ),
        (
            "progress",
            format!(
                "{:?} (weight {} per m if linear)",
                gate.progress, gate.linear_progress_weight
            ),
        ),
        ("centre weight", gate.center_weight.to_string()),
        (
            "centre free radius",
            format!("{} m", gate.center_free_radius_m),
        ),
        (
            "time-to-go",
            if gate.time_weight > 0.0 {
                format!(
                    "{} per s (point mass at {} m/s², aiming {} m in front; handover at {} m/s)",
                    gate.time_weight,
                    gate.time_accel_m_s2,
                    gate.time_aim_m,
                    gate.time_handover_speed_m_s
                )
            } else {
                "off".to_owned()
            },
        ),
        ("temporal rule", format!("{:?}", gate.temporal_rule)),
        (
            "noise hold (MPPI)",
            format!("{} steps", mppi.noise_hold_steps),
        ),
        ("iterations per step (MPPI)", mppi.iterations.to_string()),
        (
            "thrust-rate limit",
            format!("{} N/s", quad.thrust_rate_max_n_per_s),
        ),
        ("thrust limit", format!("{} N", quad.thrust_max_n)),
        (
            "control period",
            format!("{} ms", settings.sim.control_period_s * 1e3),
        ),
    ];
    let table = rows.map(|(k, v)| format!("| {k} | {v} |\n")).join("");
    let file = knobs::KnobFile::to_ron(&knobs::Knobs::from_settings(settings));
    let plant = knobs::KnobFile::to_ron(&knobs::PlantKnobs::from_plant(&settings.sim.plant));
    format!(
        "# {title}\n\n| parameter | value |\n|---|---|\n{table}\n## Settings\n\nEvery knob, as \
         `fly --config FILE.ron` reads them (save this block as the file):\n\n```ron\n{file}```\n\
         \n## Plant\n\nHow the simulated drone differed from the controllers' model, as `fly \
         --plant FILE.ron` reads it:\n\n```ron\n{plant}```\n"
    )
}

/// The words `argv` joined into one line a POSIX shell splits back into them: a word with
/// anything but letters, digits and `-_.,/=:+@%` is single-quoted (a path with a space stays one
/// argument).
#[must_use]
pub fn shell_words(argv: &[String]) -> String {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metadata_names_the_solver_that_flies() {
        let track = Track::resolve("circle").unwrap();
        let ocp = RaceSettings::for_objective(SolverKind::Ocp, ObjectiveKind::Tracking);
        let md = metadata_markdown("run", &track, 3, "cpu", &ocp);
        assert!(md.contains("| solver | ocp (cpu) |"), "{md}");
        assert!(md.contains("| objective | Tracking |"), "{md}");
        let mppi = RaceSettings::default();
        let md = metadata_markdown("run", &track, 3, "gpu", &mppi);
        assert!(md.contains("| solver | mppi (gpu) |"), "{md}");
        assert!(
            md.contains("| σ collective, differential (MPPI) | 20, 3 N/s |"),
            "{md}"
        );
        // The settings block reads back as the race's settings.
        let block = md
            .split("```ron\n")
            .nth(1)
            .unwrap()
            .split("```")
            .next()
            .unwrap();
        let knobs =
            <knobs::Knobs as knobs::KnobFile>::parse(block, Path::new("metadata.ron")).unwrap();
        assert_eq!(knobs.settings().unwrap(), mppi);
    }

    #[test]
    fn each_objective_starts_from_the_noise_it_declares() {
        let tracking = RaceSettings::for_objective(SolverKind::Mppi, ObjectiveKind::Tracking);
        assert_eq!(tracking.mppi.sigma, NoiseSigma::new(0.5, 0.25));
        assert_eq!(RaceSettings::default().mppi.sigma, NoiseSigma::default());
        let ocp = RaceSettings::for_objective(SolverKind::Ocp, ObjectiveKind::Contouring);
        let contour = ocp.objective_params.contouring.contour;
        assert!(
            (contour - ocp::CONTOURING_CONTOUR_WEIGHT).abs() < 1e-12,
            "{contour}"
        );
    }
}
