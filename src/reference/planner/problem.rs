//! The planning problem (waypoints, tolerance, limits, the optional ramp-up), the planner's
//! settings and results, and the bounds the problem puts on every decision variable.

use glam::DVec3;

use super::transcription::Layout;
use crate::model::{INPUT_DIM, P, QuadParams, State, T, W};
use crate::reference::Trajectory;
use crate::track::Track;

/// CPC's ramp-up: near the start the limits grow linearly along the waypoint polyline, from a
/// gentler value to the full one. As in CPC, node `k` of `N` stands for `k · L / N` metres of the
/// polyline's length `L`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ramp {
    /// Distance over which the limits reach their full values, m.
    pub distance_m: f64,
    /// Thrust-to-weight ratio allowed at the start.
    pub start_thrust_to_weight: f64,
    /// Roll/pitch rate limit at the start, rad/s.
    pub start_rate_xy_rad_s: f64,
}

/// A time-optimal planning problem.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanProblem {
    /// Name used in reports.
    pub name: String,
    /// The quadrotor.
    pub quad: QuadParams,
    /// The initial state (its thrusts are free when `free_start_thrust`).
    pub start: State<f64>,
    /// Whether the initial rotor thrusts are decision variables (CPC: thrust is its input).
    pub free_start_thrust: bool,
    /// Waypoints in order; the last one ends the trajectory (end velocity free).
    pub waypoints: Vec<DVec3>,
    /// Each waypoint must be passed within this distance, m.
    pub tolerance_m: f64,
    /// Roll/pitch body-rate limit, rad/s.
    pub rate_xy_max_rad_s: f64,
    /// Yaw body-rate limit, rad/s.
    pub rate_z_max_rad_s: f64,
    /// Rotor-thrust-rate limit, N/s; `None`: unlimited.
    pub thrust_rate_max_n_per_s: Option<f64>,
    /// CPC's input convention: the interval's input is the rotor thrusts themselves, held for the
    /// interval (zero-order hold), instead of thrust rates.
    pub thrust_is_input: bool,
    /// Lowest allowed height, m.
    pub min_height_m: f64,
    /// Optional ramp-up of the thrust and roll/pitch-rate limits.
    pub ramp: Option<Ramp>,
    /// Shooting intervals in total, spread over the segments by length.
    pub intervals: usize,
    /// RK4 steps per shooting interval.
    pub substeps: usize,
}

/// The planner's knobs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanSettings {
    /// Most SQP iterations.
    pub max_iterations: usize,
    /// Converged when every dynamics defect is below this, m (or m/s, rad/s, N) …
    pub defect_tol: f64,
    /// … and the total time improved by less than this over the last iteration, s.
    pub time_tol_s: f64,
    /// Cruise speed of the initial guess, m/s.
    pub guess_speed_m_s: f64,
}

impl Default for PlanSettings {
    fn default() -> Self {
        Self {
            max_iterations: 300,
            defect_tol: 1e-6,
            time_tol_s: 1e-4,
            guess_speed_m_s: 6.0,
        }
    }
}

/// One SQP iteration, reported to the caller's progress callback.
#[derive(Clone, Copy, Debug)]
pub struct PlanProgress {
    /// Iteration number, from 1.
    pub iteration: usize,
    /// Most iterations.
    pub max_iterations: usize,
    /// Total time of the current iterate, s.
    pub total_time_s: f64,
    /// Largest dynamics defect of the current iterate.
    pub max_defect: f64,
    /// Line-search step taken.
    pub step: f64,
}

/// A solved plan with its own checks.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The trajectory at the shooting nodes.
    pub trajectory: Trajectory,
    /// Duration, s.
    pub total_time_s: f64,
    /// SQP iterations used.
    pub iterations: usize,
    /// Whether the convergence test passed (otherwise the iteration limit ended it).
    pub converged: bool,
    /// Largest distance from a waypoint to the trajectory, m (must be ≤ the tolerance).
    pub max_waypoint_miss_m: f64,
    /// Largest violation of a thrust, thrust-rate or body-rate limit, in that limit's unit.
    pub max_limit_violation: f64,
    /// Largest position gap between a shooting node and the previous node re-simulated with a
    /// 1 ms RK4 step, m.
    pub max_dynamics_defect_m: f64,
    /// Wall time of the solve, s.
    pub solve_s: f64,
}

/// Why planning failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The problem is malformed.
    #[error("invalid planning problem: {0}")]
    Invalid(String),
    /// The trajectory to start from does not begin at the start or pass the waypoints in order.
    #[error("the warm start {0}")]
    WarmStart(String),
    /// The QP subproblem could not be solved.
    #[error("SQP iteration {iteration}: the QP subproblem ended with status {status}")]
    Qp {
        /// SQP iteration.
        iteration: usize,
        /// clarabel's status.
        status: String,
    },
}

/// Per-node limits (after the ramp-up).
#[derive(Clone, Copy)]
struct Limits {
    thrust_max: f64,
    rate_xy: f64,
}

impl PlanProblem {
    /// `rpg_time_optimal`'s Split-S problem, for checking this planner against CPC (17.56 s):
    /// CPC's quadrotor, thrust as the input (no thrust-rate limit), no drag, its ramp-up, and the
    /// 20 waypoints within 0.3 m.
    #[must_use]
    pub fn cpc_split_s() -> Self {
        let gates = [
            [-1.1, -1.6, 3.6],
            [9.2, 6.6, 1.0],
            [9.2, -4.0, 1.2],
            [-4.5, -6.0, 3.5],
            [-4.5, -6.0, 0.8],
            [4.75, -0.9, 1.2],
            [-2.8, 6.8, 1.2],
        ];
        let mut waypoints: Vec<DVec3> = gates
            .iter()
            .chain(&gates)
            .chain(&gates[..5])
            .map(|g| DVec3::from_array(*g))
            .collect();
        waypoints.push(DVec3::new(4.75, -0.9, 1.2));
        let quad = QuadParams {
            // CPC's allocation uses the arm as the full moment arm; ours puts the rotors on the
            // diagonals (moment arm `arm / √2`), so the equivalent arm is √2 longer. The rotor
            // numbering differs by a permutation, which the planner does not see.
            arm_m: 0.15 * std::f64::consts::SQRT_2,
            ..QuadParams::default()
        };
        let mut start = quad.hover_state([-5.0, 4.5, 1.2], 0.0);
        start[T..T + 4].fill(0.0);
        Self {
            name: "cpc-split-s".into(),
            quad,
            start,
            free_start_thrust: true,
            waypoints,
            tolerance_m: 0.3,
            rate_xy_max_rad_s: 15.0,
            rate_z_max_rad_s: 0.3,
            thrust_rate_max_n_per_s: None,
            thrust_is_input: true,
            min_height_m: 0.5,
            ramp: Some(Ramp {
                distance_m: 35.0,
                start_thrust_to_weight: 1.5,
                start_rate_xy_rad_s: 4.5,
            }),
            intervals: 400,
            substeps: 2,
        }
    }

    /// `laps` laps of a track from its start (hovering), through every gate's centre within
    /// 0.3 m, on `quad` with `fraction` of the controller's thrust, thrust-rate and body-rate
    /// limits (1: all of them; less leaves a tracking controller authority to correct errors).
    #[must_use]
    pub fn for_track(track: &Track, laps: u32, quad: &QuadParams, fraction: f64) -> Self {
        let mut waypoints: Vec<DVec3> = (0..laps)
            .flat_map(|_| track.gates.iter().map(|g| DVec3::from_array(g.position)))
            .collect();
        // Finish 1 m beyond the last gate, so the trajectory crosses its plane (the referee's pass).
        if let Some(last) = track.frames().last() {
            waypoints.push(last.center + last.normal);
        }
        let start = quad.hover_state(track.start.position, track.start.yaw_deg.to_radians());
        let mut length = 0.0;
        let mut at = DVec3::from_array(track.start.position);
        for w in &waypoints {
            length += at.distance(*w);
            at = *w;
        }
        let planned_quad = QuadParams {
            thrust_max_n: quad.thrust_min_n + fraction * (quad.thrust_max_n - quad.thrust_min_n),
            ..quad.clone()
        };
        Self {
            name: track.name.clone(),
            quad: planned_quad,
            start,
            free_start_thrust: false,
            tolerance_m: 0.3,
            rate_xy_max_rad_s: fraction * quad.body_rate_max_rad_s,
            rate_z_max_rad_s: fraction * quad.body_rate_max_rad_s,
            thrust_rate_max_n_per_s: Some(fraction * quad.thrust_rate_max_n_per_s),
            thrust_is_input: false,
            min_height_m: 0.2,
            ramp: None,
            // About one interval per 0.3 m of the gate polyline (≈ 30 ms at racing speed).
            intervals: ((length / 0.3).ceil() as usize).max(2 * waypoints.len()),
            waypoints,
            substeps: 2,
        }
    }

    pub(super) fn validate(&self) -> Result<(), PlanError> {
        let bad = |m: String| Err(PlanError::Invalid(m));
        if self.waypoints.is_empty() {
            return bad("no waypoints".into());
        }
        if self.tolerance_m.is_nan() || self.tolerance_m <= 0.0 {
            return bad(format!("tolerance {} m must be positive", self.tolerance_m));
        }
        if !self.free_start_thrust
            && self.start[T..T + 4]
                .iter()
                .any(|&t| t < self.quad.thrust_min_n || t > self.limits_at(0.0).thrust_max)
        {
            return bad(format!(
                "the start thrusts {:?} N are outside the thrust limits [{}, {}] N",
                &self.start[T..T + 4],
                self.quad.thrust_min_n,
                self.limits_at(0.0).thrust_max
            ));
        }
        if self.intervals < 2 * self.waypoints.len() || self.substeps == 0 {
            return bad(format!(
                "{} intervals for {} waypoints: need at least 2 per waypoint and 1 substep",
                self.intervals,
                self.waypoints.len()
            ));
        }
        Ok(())
    }

    fn limits_at(&self, distance_m: f64) -> Limits {
        let full = Limits {
            thrust_max: self.quad.thrust_max_n,
            rate_xy: self.rate_xy_max_rad_s,
        };
        let Some(ramp) = self.ramp else {
            return full;
        };
        let f = (distance_m / ramp.distance_m).clamp(0.0, 1.0);
        let start_thrust = ramp.start_thrust_to_weight * self.quad.hover_thrust_n();
        Limits {
            thrust_max: start_thrust + f * (full.thrust_max - start_thrust),
            rate_xy: ramp.start_rate_xy_rad_s + f * (full.rate_xy - ramp.start_rate_xy_rad_s),
        }
    }

    /// Lower and upper bound of every decision variable (infinite where unbounded).
    pub(super) fn bounds(&self, layout: &Layout) -> (Vec<f64>, Vec<f64>) {
        let n = layout.len();
        let mut lo = vec![f64::NEG_INFINITY; n];
        let mut hi = vec![f64::INFINITY; n];
        for k in 0..=layout.n {
            let lim = self.limits_at(layout.distance_at[k]);
            let x = layout.x(k);
            for i in 0..3 {
                let r = if i == 2 {
                    self.rate_z_max_rad_s
                } else {
                    lim.rate_xy
                };
                lo[x + W + i] = -r;
                hi[x + W + i] = r;
            }
            for i in 0..4 {
                lo[x + T + i] = self.quad.thrust_min_n;
                hi[x + T + i] = lim.thrust_max;
            }
            lo[x + P + 2] = self.min_height_m;
            if self.thrust_is_input && k < layout.n {
                for i in 0..INPUT_DIM {
                    lo[layout.u(k) + i] = self.quad.thrust_min_n;
                    hi[layout.u(k) + i] = lim.thrust_max;
                }
            }
        }
        if let Some(rate) = self
            .thrust_rate_max_n_per_s
            .filter(|_| !self.thrust_is_input)
        {
            for k in 0..layout.n {
                for i in 0..INPUT_DIM {
                    lo[layout.u(k) + i] = -rate;
                    hi[layout.u(k) + i] = rate;
                }
            }
        }
        for (s, &n_s) in layout.per_segment.iter().enumerate() {
            // At least 5 ms per interval: keeps the step positive without binding at the optimum.
            lo[layout.t(s)] = 0.005 * n_s as f64;
        }
        (lo, hi)
    }
}
