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

pub(crate) mod file;
mod plant;

pub use file::{KnobError, KnobFile, SettingsError};
pub use plant::PlantKnobs;

use clap::Args;
use serde::{Deserialize, Serialize};

use super::RaceSettings;
use super::rules::{
    dt_growth, fraction, gates_ahead, non_negative_f32, non_negative_f64, positive_f64,
    positive_usize, prediction_step,
};
use crate::controller::SolverKind;
use crate::model::QuadParams;
use crate::mppi::{MppiParams, NoiseSigma};
use crate::objective::{
    ObjectiveKind, ObjectiveParams, ProgressMeasure, QNearMode, RaceEnd, TemporalRule,
};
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
    /// Ratio of each prediction step to the one before (1–1.5; 1: uniform steps), so that
    /// the horizon reaches further with the same K; with gate progress it needs
    /// `--horizon-per-speed 0`, which it replaces [default: 1].
    #[arg(long, value_parser = dt_growth, allow_negative_numbers = true)]
    pub dt_growth: Option<f64>,
    /// Factor on σ from each MPPI iteration of a control step to the next ((0, 1]; 1: the same
    /// noise each iteration) [default: 0.5 for gate progress, 1 for tracking and contouring].
    #[arg(long, value_parser = fraction, allow_negative_numbers = true)]
    pub sigma_decay: Option<f64>,
    /// Seconds of horizon per m/s of the drone's speed (0: off): above K·Δt the steps grow
    /// geometrically so that the plan reaches as far as braking takes (contouring needs 0)
    /// [default: 0.045 for gate progress, 0 for tracking and contouring].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub horizon_per_speed: Option<f64>,
    /// The longest horizon `--horizon-per-speed` may stretch to, s [default: 1.1].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub horizon_max: Option<f64>,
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
    /// (1: the paper's single update) [default: 4 for gate progress, 2 for tracking and
    /// contouring].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub iterations: Option<usize>,
    /// Gate progress: how progress toward the target gate is measured (`squared`: the paper's
    /// eq. 7) [default: linear].
    #[arg(long, value_enum)]
    pub progress: Option<ProgressMeasure>,
    /// Gate progress: cost per metre of progress with `--progress linear` (16: the paper's form)
    /// [default: 32].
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
    /// Gate progress: weight of the crossing offset from the gate centre, per m² [default: 90].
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
    /// Gate progress: cost per second of the cost-to-go [default: 110].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub cost_to_go_weight: Option<f64>,
    /// Gate progress: the cost-to-go's point-mass acceleration, m/s² [default: the
    /// quadrotor's thrust over its mass, 32.4 with the default rotors].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub point_mass_accel: Option<f64>,
    /// Gate progress: the share of the point-mass acceleration at which the cost-to-go's racing
    /// line (its gate velocities) is chosen, (0, 1]; its times stay at the full acceleration
    /// [default: 0.65].
    #[arg(long, value_parser = fraction, allow_negative_numbers = true)]
    pub racing_line_thrust_share: Option<f64>,
    /// Gate progress: how the race's end is priced (`endless`: as if the laps went on, the form
    /// before 2026-12-22) [default: finish].
    #[arg(long, value_enum)]
    pub race_end: Option<RaceEnd>,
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

impl KnobFile for Knobs {
    const HEADER: &'static str = "mppi-racing settings: `fly --config FILE.ron` (a flag on the command line overrides a key)";
    const REPORT_KEY: &'static str = "settings";

    fn check(&self) -> Result<(), KnobError> {
        self.settings().map(drop)
    }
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
            dt_growth: Some(mppi.dt_growth),
            sigma_decay: Some(mppi.sigma_decay),
            horizon_per_speed: Some(mppi.horizon_per_speed_s),
            horizon_max: Some(mppi.horizon_max_s),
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
            racing_line_thrust_share: Some(gate.racing_line_thrust_share),
            race_end: Some(gate.race_end),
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
            roll: self
                .sigma_roll
                .or(differential)
                .unwrap_or(d.mppi.sigma.roll),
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
            dt_growth: self.dt_growth.unwrap_or(d.mppi.dt_growth),
            sigma_decay: self.sigma_decay.unwrap_or(d.mppi.sigma_decay),
            horizon_per_speed_s: self.horizon_per_speed.unwrap_or(d.mppi.horizon_per_speed_s),
            horizon_max_s: self.horizon_max.unwrap_or(d.mppi.horizon_max_s),
        };
        mppi.validate().map_err(|e| {
            let key = match e.name {
                "noise_hold_steps" => "noise_hold",
                "sigma" => "sigma_collective",
                name => name,
            };
            KnobError::new(key, format!("{}: {}", e.value, e.reason))
        })?;
        if d.objective == ObjectiveKind::Contouring && mppi.grows() {
            let key = if mppi.horizon_per_speed_s > 0.0 {
                "horizon_per_speed"
            } else {
                "dt_growth"
            };
            return Err(KnobError::new(key, crate::setup::GROWING_STEPS_RULE));
        }
        let sim = SimConfig {
            control_period_s: self
                .period_ms
                .map_or(d.sim.control_period_s, |ms| ms * 1e-3),
            ..d.sim
        };
        sim.validate().map_err(|e| KnobError::new("period_ms", e))?;
        Ok(RaceSettings {
            solver: d.solver,
            objective: d.objective,
            objective_params: self.objective_params(d.objective_params),
            mppi,
            quad: d.quad,
            sim,
        })
    }

    /// Whether these knobs tune the controller `solver` flying `objective` (named as their flags
    /// take them): they name neither, or these.
    #[must_use]
    pub fn tunes(&self, solver: &str, objective: &str) -> bool {
        self.solver.is_none_or(|s| s.name() == solver)
            && self.objective.is_none_or(|o| o.name() == objective)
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
        set(
            &mut gate.racing_line_thrust_share,
            self.racing_line_thrust_share,
        );
        gate.race_end = self.race_end.unwrap_or(gate.race_end);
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
}

#[cfg(test)]
mod tests;
