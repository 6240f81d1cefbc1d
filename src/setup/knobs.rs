//! Every knob of a race that a person tunes — the solver, the objective and its weights, MPPI's
//! parameters, the seed, the rotors and the control period — declared once, as `fly`'s and
//! `gui`'s flags and as the keys of a settings file (`--config FILE.ron`), with the same names.
//!
//! A knob left unset takes the default of the solver and objective chosen (the objective's own
//! sampling noise, the solver's contour weight, the rotors' point-mass acceleration), so a file
//! or a command line states only what differs. A file's values are checked by the very parsers
//! that check the flags ([`super::rules`]), and a refusal names the file, the line and the key.
//! The window saves the race it flies as a complete file ([`Knobs::from_settings`]) and copies it
//! as a `fly` command line ([`Knobs::args`]); reports carry the same object, so any run can be
//! flown again from its report.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::{Deserialize, Serialize};

use super::RaceSettings;
use super::rules::{
    gates_ahead, non_negative_f32, non_negative_f64, positive_f64, positive_usize, prediction_step,
};
use crate::controller::SolverKind;
use crate::model::QuadParams;
use crate::mppi::{MppiParams, NoiseSigma};
use crate::objective::{ProgressMeasure, QNearMode, TemporalRule};
use crate::objective::{ObjectiveKind, ObjectiveParams};
use crate::sim::SimConfig;

/// The knobs, each `None` where the default of the chosen solver and objective holds. As flags,
/// every field is `--name-with-dashes`; in a settings file, `name_with_underscores: value`.
#[derive(Args, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Knobs {
    /// Optimiser: sampling MPPI, or the gradient-based OCP (SQP-RTI; tracking and contouring)
    /// [default: mppi].
    #[arg(long, value_enum)]
    pub solver: Option<SolverKind>,
    /// Control objective [default: gate].
    #[arg(long, value_enum)]
    pub objective: Option<ObjectiveKind>,
    /// Seed of the sampling noise [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Number of samples M [default: 8192].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub samples: Option<usize>,
    /// Horizon K in steps [default: 20].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub horizon: Option<usize>,
    /// Prediction step Δt, s (at most 0.1: one RK4 step must resolve the attitude dynamics)
    /// [default: 0.03].
    #[arg(long, value_parser = prediction_step, allow_negative_numbers = true)]
    pub dt: Option<f64>,
    /// Softmax temperature λ (in cost units, m²) [default: 1].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub lambda: Option<f64>,
    /// Noise σ of the collective thrust rate, N/s [default: 20 for gate progress; 0.5 for
    /// tracking and 1 for contouring, which sample around their reference's inputs].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_collective: Option<f32>,
    /// Noise σ of the roll, pitch and yaw differential thrust rates, N/s [default: 3 for gate
    /// progress, 0.25 for tracking, 0.5 for contouring].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_differential: Option<f32>,
    /// Noise σ of the roll differential thrust rate alone, N/s [default: --sigma-differential].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_roll: Option<f32>,
    /// Noise σ of the pitch differential thrust rate alone, N/s [default: --sigma-differential].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_pitch: Option<f32>,
    /// Noise σ of the yaw differential thrust rate alone, N/s [default: --sigma-differential].
    #[arg(long, value_parser = non_negative_f32, allow_negative_numbers = true)]
    pub sigma_yaw: Option<f32>,
    /// Steps each noise draw is held for (1: white noise) [default: 1].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub noise_hold: Option<usize>,
    /// MPPI iterations per control step (1–64), each sampling around the previous one's result
    /// (1: the paper's single update) [default: 2].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub iterations: Option<usize>,
    /// Gate progress: how progress toward the target gate is measured (`squared`: the paper's
    /// eq. 7) [default: linear].
    #[arg(long, value_enum)]
    pub progress: Option<ProgressMeasure>,
    /// Gate progress: cost per metre of progress with `--progress linear` [default: 16].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub progress_weight: Option<f64>,
    /// Gate progress: weight `Q_near` of the near-gate term [default: 1].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_near: Option<f64>,
    /// Gate progress: distance from the gate within which `Q_near` acts, m [default: 2].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub q_near_threshold: Option<f64>,
    /// Gate progress: form of the near-gate term [default: lateral].
    #[arg(long, value_enum)]
    pub q_near_mode: Option<QNearMode>,
    /// Gate progress: weight of the crossing offset from the gate centre, per m² [default: 80].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub center_weight: Option<f64>,
    /// Gate progress: passes this close to the gate centre earn the full centre reward, m
    /// [default: 0.3].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub center_free_radius: Option<f64>,
    /// Gate progress: cost per second of the point-mass time-to-go from the horizon's last state
    /// to its target gate (0: off; 25 flew Split-S 6 % faster and the circle 5 % slower)
    /// [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_weight: Option<f64>,
    /// Gate progress: the time-to-go's point-mass acceleration, m/s² [default: 60].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub time_accel: Option<f64>,
    /// Gate progress: how far in front of a gate the time-to-go aims first, m [default: 1].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_aim: Option<f64>,
    /// Gate progress: speed through a gate's centre at which switching to the next is neutral
    /// for the time-to-go, m/s [default: 10].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_handover_speed: Option<f64>,
    /// Gate progress: the temporal condition on predicted gate passes (`same-step`: the paper's;
    /// off by default, where the cost-to-go makes the time continuous through a gate)
    /// [default: off].
    #[arg(long, value_enum)]
    pub temporal_rule: Option<TemporalRule>,
    /// Gate progress: gates the point-mass cost-to-go looks ahead from the target (0: off)
    /// [default: 3].
    #[arg(long, value_parser = gates_ahead, allow_negative_numbers = true)]
    pub lookahead_gates: Option<usize>,
    /// Gate progress: cost per second of the cost-to-go [default: 25].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub cost_to_go_weight: Option<f64>,
    /// Gate progress: the cost-to-go's point-mass acceleration, m/s² [default: the
    /// quadrotor's thrust over its mass, 32.4 with the default rotors].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub point_mass_accel: Option<f64>,
    /// Tracking: weight of the position error, per m² [default: 200].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_position: Option<f64>,
    /// Tracking: weight of the velocity error, per (m/s)² [default: 10].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_velocity: Option<f64>,
    /// Tracking: weight of the attitude error `1 − (q·q_ref)²` [default: 20].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_attitude: Option<f64>,
    /// Tracking: weight of the body-rate error, per (rad/s)² [default: 0.05].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_body_rate: Option<f64>,
    /// Tracking: input weight R, per (N/s)² of rotor-thrust rate [default: 0.00001].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub r_input: Option<f64>,
    /// Tracking: terminal weight `Q_K = q_terminal · Q` [default: 5].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_terminal: Option<f64>,
    /// Contouring: reward μ per m/s of progress speed [default: 2].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub mu: Option<f64>,
    /// Contouring: weight of the lag error, per m² [default: 20].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_lag: Option<f64>,
    /// Contouring: weight of the contour error, per m² [default: 200 for MPPI, 400 for the OCP].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub q_contour: Option<f64>,
    /// Highest rotor thrust, N (plan a reference on the limits the controller flies with)
    /// [default: 6.879].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub thrust_max: Option<f64>,
    /// Largest rotor-thrust rate, N/s [default: 60].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub thrust_rate_max: Option<f64>,
    /// Controller period, ms [default: 20].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub period_ms: Option<f64>,
}

/// A knob whose value cannot make a race: the knob (its flag's name without dashes, with `_`)
/// and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct KnobError {
    /// The knob, as a settings file's key.
    pub key: String,
    /// What is wrong with its value.
    pub message: String,
}

impl KnobError {
    fn new(key: &str, message: impl Into<String>) -> Self {
        Self {
            key: key.to_owned(),
            message: message.into(),
        }
    }
}

/// Why a settings file could not be read: its path and line, and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The file system's error.
        source: std::io::Error,
    },
    /// The file is not a settings file: a syntax error, an unknown key, a value of the wrong
    /// type, or a value its knob refuses.
    #[error("{path}:{line}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when it cannot be told).
        line: usize,
        /// What is wrong, naming the key where there is one.
        message: String,
    },
}

impl Knobs {
    /// Every knob of `settings`, set: the file the window saves, and what reports carry. The
    /// differential noise is written per axis (the window tunes each); the time-to-go's knobs,
    /// which the default does not use, are written too, so that the file is the whole race.
    #[must_use]
    pub fn from_settings(settings: &RaceSettings) -> Self {
        let (mppi, gate, tracking, contouring) = (
            &settings.mppi,
            &settings.objective_params.gate,
            &settings.objective_params.tracking,
            &settings.objective_params.contouring,
        );
        Self {
            solver: Some(settings.solver),
            objective: Some(settings.objective),
            seed: Some(mppi.seed),
            samples: Some(mppi.samples),
            horizon: Some(mppi.horizon),
            dt: Some(mppi.dt_s),
            lambda: Some(mppi.lambda),
            sigma_collective: Some(mppi.sigma.collective),
            sigma_differential: None,
            sigma_roll: Some(mppi.sigma.roll),
            sigma_pitch: Some(mppi.sigma.pitch),
            sigma_yaw: Some(mppi.sigma.yaw),
            noise_hold: Some(mppi.noise_hold_steps),
            iterations: Some(mppi.iterations),
            progress: Some(gate.progress),
            progress_weight: Some(gate.linear_progress_weight),
            q_near: Some(gate.q_near),
            q_near_threshold: Some(gate.near_threshold_m),
            q_near_mode: Some(gate.q_near_mode),
            center_weight: Some(gate.center_weight),
            center_free_radius: Some(gate.center_free_radius_m),
            time_weight: Some(gate.time_weight),
            time_accel: Some(gate.time_accel_m_s2),
            time_aim: Some(gate.time_aim_m),
            time_handover_speed: Some(gate.time_handover_speed_m_s),
            temporal_rule: Some(gate.temporal_rule),
            lookahead_gates: Some(gate.lookahead_gates),
            cost_to_go_weight: Some(gate.cost_to_go_weight),
            point_mass_accel: Some(gate.point_mass_accel_m_s2),
            q_position: Some(tracking.position),
            q_velocity: Some(tracking.velocity),
            q_attitude: Some(tracking.attitude),
            q_body_rate: Some(tracking.body_rate),
            r_input: Some(tracking.input),
            q_terminal: Some(tracking.terminal),
            mu: Some(contouring.progress),
            q_lag: Some(contouring.lag),
            q_contour: Some(contouring.contour),
            thrust_max: Some(settings.quad.thrust_max_n),
            thrust_rate_max: Some(settings.quad.thrust_rate_max_n_per_s),
            period_ms: Some(settings.sim.control_period_s * 1e3),
        }
    }

    /// The race these knobs describe: the defaults of their solver and objective, on their
    /// rotors, with every knob that is set in place of its default.
    ///
    /// # Errors
    /// A knob whose value no race can fly: rotors that cannot lift the drone, a parameter out
    /// of MPPI's range, a control period the simulator refuses.
    pub fn settings(&self) -> Result<RaceSettings, KnobError> {
        let default_quad = QuadParams::default();
        let quad = QuadParams {
            thrust_max_n: self.thrust_max.unwrap_or(default_quad.thrust_max_n),
            thrust_rate_max_n_per_s: self
                .thrust_rate_max
                .unwrap_or(default_quad.thrust_rate_max_n_per_s),
            ..default_quad
        };
        quad.check_lift()
            .map_err(|e| KnobError::new("thrust_max", e))?;
        let d = RaceSettings::for_objective(
            self.solver.unwrap_or(SolverKind::Mppi),
            self.objective.unwrap_or(ObjectiveKind::Gate),
        )
        .with_quad(quad);
        let differential = self.sigma_differential;
        let sigma = NoiseSigma {
            collective: self.sigma_collective.unwrap_or(d.mppi.sigma.collective),
            roll: self.sigma_roll.or(differential).unwrap_or(d.mppi.sigma.roll),
            pitch: self
                .sigma_pitch
                .or(differential)
                .unwrap_or(d.mppi.sigma.pitch),
            yaw: self.sigma_yaw.or(differential).unwrap_or(d.mppi.sigma.yaw),
        };
        let mppi = MppiParams {
            samples: self.samples.unwrap_or(d.mppi.samples),
            horizon: self.horizon.unwrap_or(d.mppi.horizon),
            dt_s: self.dt.unwrap_or(d.mppi.dt_s),
            lambda: self.lambda.unwrap_or(d.mppi.lambda),
            sigma,
            seed: self.seed.unwrap_or(d.mppi.seed),
            noise_hold_steps: self.noise_hold.unwrap_or(d.mppi.noise_hold_steps),
            iterations: self.iterations.unwrap_or(d.mppi.iterations),
        };
        mppi.validate().map_err(|e| {
            let key = match e.name {
                "noise_hold_steps" => "noise_hold",
                "sigma" => "sigma_collective",
                name => name,
            };
            KnobError::new(key, format!("{}: {}", e.value, e.reason))
        })?;
        let sim = SimConfig {
            control_period_s: self
                .period_ms
                .map_or(d.sim.control_period_s, |ms| ms * 1e-3),
            ..d.sim
        };
        sim.validate()
            .map_err(|e| KnobError::new("period_ms", e))?;
        Ok(RaceSettings {
            solver: d.solver,
            objective: d.objective,
            objective_params: self.objective_params(d.objective_params),
            mppi,
            quad: d.quad,
            sim,
        })
    }

    /// `defaults` with every objective weight that is set in its place.
    fn objective_params(&self, defaults: ObjectiveParams) -> ObjectiveParams {
        let ObjectiveParams {
            mut gate,
            mut tracking,
            mut contouring,
        } = defaults;
        let set = |to: &mut f64, from: Option<f64>| *to = from.unwrap_or(*to);
        gate.progress = self.progress.unwrap_or(gate.progress);
        set(&mut gate.linear_progress_weight, self.progress_weight);
        set(&mut gate.q_near, self.q_near);
        set(&mut gate.near_threshold_m, self.q_near_threshold);
        gate.q_near_mode = self.q_near_mode.unwrap_or(gate.q_near_mode);
        set(&mut gate.center_weight, self.center_weight);
        set(&mut gate.center_free_radius_m, self.center_free_radius);
        set(&mut gate.time_weight, self.time_weight);
        set(&mut gate.time_accel_m_s2, self.time_accel);
        set(&mut gate.time_aim_m, self.time_aim);
        set(&mut gate.time_handover_speed_m_s, self.time_handover_speed);
        gate.temporal_rule = self.temporal_rule.unwrap_or(gate.temporal_rule);
        gate.lookahead_gates = self.lookahead_gates.unwrap_or(gate.lookahead_gates);
        set(&mut gate.cost_to_go_weight, self.cost_to_go_weight);
        set(&mut gate.point_mass_accel_m_s2, self.point_mass_accel);
        set(&mut tracking.position, self.q_position);
        set(&mut tracking.velocity, self.q_velocity);
        set(&mut tracking.attitude, self.q_attitude);
        set(&mut tracking.body_rate, self.q_body_rate);
        set(&mut tracking.input, self.r_input);
        set(&mut tracking.terminal, self.q_terminal);
        set(&mut contouring.progress, self.mu);
        set(&mut contouring.lag, self.q_lag);
        set(&mut contouring.contour, self.q_contour);
        ObjectiveParams {
            gate,
            tracking,
            contouring,
        }
    }

    /// These knobs with every one that `over` sets in its place: a settings file (`self`)
    /// under the flags of a command line (`over`).
    #[must_use]
    pub fn overlaid(&self, over: &Self) -> Self {
        let mut merged = self.values();
        merged.extend(over.values());
        serde_json::from_value(serde_json::Value::Object(merged.into_iter().collect()))
            .expect("knobs read back from their own values")
    }

    /// Whether these knobs tune the controller `solver` flying `objective` (named as their flags
    /// take them): they name neither, or these.
    #[must_use]
    pub fn tunes(&self, solver: &str, objective: &str) -> bool {
        self.solver.is_none_or(|s| s.name() == solver)
            && self.objective.is_none_or(|o| o.name() == objective)
    }

    /// The knobs as a command of their own (the flags alone, for their order and their parsers).
    #[must_use]
    pub fn flags() -> clap::Command {
        Self::augment_args(clap::Command::new("knobs"))
    }

    /// The knobs that are set, as `(key, JSON value)` in declaration order.
    fn values(&self) -> Vec<(String, serde_json::Value)> {
        let serde_json::Value::Object(map) =
            serde_json::to_value(self).expect("knobs serialise to JSON")
        else {
            unreachable!("a struct serialises to an object")
        };
        let order: Vec<String> = Self::flags()
            .get_arguments()
            .map(|a| a.get_id().to_string())
            .collect();
        let mut set: Vec<_> = map.into_iter().filter(|(_, v)| !v.is_null()).collect();
        set.sort_by_key(|(k, _)| order.iter().position(|o| o == k));
        set
    }

    /// The knobs that are set as `fly` flags, `--name value` each: with a track, the command
    /// line that flies the same race (the window's Copy as command).
    #[must_use]
    pub fn args(&self) -> Vec<String> {
        self.values()
            .into_iter()
            .flat_map(|(key, value)| [format!("--{}", key.replace('_', "-")), flag_value(&value)])
            .collect()
    }

    /// The knobs that are set as a settings file: RON, one `key: value` a line.
    #[must_use]
    pub fn to_ron(&self) -> String {
        let lines: String = self
            .values()
            .into_iter()
            .map(|(key, value)| {
                let value = match &value {
                    serde_json::Value::String(name) => name.clone(),
                    other => other.to_string(),
                };
                format!("    {key}: {value},\n")
            })
            .collect();
        format!(
            "// mppi-racing settings: `fly --config FILE.ron` (a flag on the command line \
             overrides a key)\n(\n{lines})\n"
        )
    }

    /// Writes [`Knobs::to_ron`] to `path` atomically (a temporary file renamed over it).
    ///
    /// # Errors
    /// The file system's error, with the path.
    pub fn save(&self, path: &Path) -> Result<(), SettingsError> {
        crate::fsutil::write_atomic(path, self.to_ron().as_bytes()).map_err(|source| {
            SettingsError::Io {
                path: path.to_owned(),
                source,
            }
        })
    }

    /// Reads a settings file: RON (`(lambda: 2.0, objective: gate)`), or the JSON of a report
    /// (`fly --json`, a sweep's or a bench's run), whose `settings` it takes. Every value is
    /// checked by its flag's parser, and the race they describe is built once to check the rest.
    ///
    /// # Errors
    /// [`SettingsError::Io`] for an unreadable file; [`SettingsError::Invalid`] naming the line
    /// and the key for bad syntax, an unknown key, a value of the wrong type or out of range.
    pub fn load(path: &Path) -> Result<Self, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// [`Knobs::load`] of the file `path` that holds `text`.
    ///
    /// # Errors
    /// As [`Knobs::load`].
    pub fn parse(text: &str, path: &Path) -> Result<Self, SettingsError> {
        let invalid = |line: usize, message: String| SettingsError::Invalid {
            path: path.to_owned(),
            line,
            message,
        };
        let knobs: Self = if path.extension().is_some_and(|e| e == "json") {
            let value: serde_json::Value = serde_json::from_str(text)
                .map_err(|e| invalid(e.line(), e.to_string()))?;
            let settings = value.get("settings").cloned().unwrap_or(value);
            serde_json::from_value(settings).map_err(|e| {
                let message = e.to_string();
                let line = key_in(&message).map_or(0, |key| line_of(text, key));
                invalid(line, message)
            })?
        } else {
            ron::Options::default()
                .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
                .from_str(text)
                .map_err(|e| {
                    let line = e.position.line;
                    let key = key_on_line(text, line);
                    let message = match key {
                        Some(key) => format!("{key}: {}", e.code),
                        None => e.code.to_string(),
                    };
                    invalid(line, message)
                })?
        };
        knobs
            .check_values()
            .and_then(|()| knobs.settings().map(drop))
            .map_err(|e| invalid(line_of(text, &e.key), e.to_string()))?;
        Ok(knobs)
    }

    /// Runs every value that is set through its flag's own parser (the range rules).
    fn check_values(&self) -> Result<(), KnobError> {
        let command = Self::flags().no_binary_name(true);
        for (key, value) in self.values() {
            let flag = format!("--{}", key.replace('_', "-"));
            let argv = [OsString::from(flag), OsString::from(flag_value(&value))];
            if let Err(e) = command.clone().try_get_matches_from(argv) {
                let message = e.to_string();
                let first = message.lines().next().unwrap_or_default();
                return Err(KnobError::new(&key, first.trim_start_matches("error: ")));
            }
        }
        Ok(())
    }
}

/// A knob's value as its flag takes it: an enum's name with dashes (`same_step` → `same-step`),
/// a number or a boolean as written.
fn flag_value(value: &serde_json::Value) -> String {
    match value {
        serde_json::Value::String(name) => name.replace('_', "-"),
        other => other.to_string(),
    }
}

/// The 1-based line where `key` is first given (`key:` or `"key":`), 0 if nowhere.
fn line_of(text: &str, key: &str) -> usize {
    text.lines()
        .position(|line| key_on(line).contains(&key))
        .map_or(0, |i| i + 1)
}

/// The keys given on `line` (each word followed by `:`).
fn key_on(line: &str) -> Vec<&str> {
    let is_word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    let mut keys = Vec::new();
    let mut rest = line;
    while let Some(colon) = rest.find(':') {
        let before = rest[..colon].trim_end().trim_end_matches('"');
        let start = before.rfind(|c: char| !is_word(c)).map_or(0, |i| i + 1);
        if start < before.len() {
            keys.push(&before[start..]);
        }
        rest = &rest[colon + 1..];
    }
    keys
}

/// The key given on 1-based `line` of `text`, if one is.
fn key_on_line(text: &str, line: usize) -> Option<&str> {
    let line = text.lines().nth(line.checked_sub(1)?)?;
    key_on(line).into_iter().next()
}

/// The key a serde message names in backquotes (``unknown field `lamda` ``), if any.
fn key_in(message: &str) -> Option<&str> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(&message[start..start + len])
}

#[cfg(test)]
mod tests;
