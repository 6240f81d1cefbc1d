//! The time-optimal planner: the fastest dynamically feasible full-state trajectory through a list
//! of waypoints, on the shared quadrotor model.
//!
//! The problem is transcribed by multiple shooting. The route is split into segments, one per
//! waypoint; segment `s` has `n_s` shooting intervals of equal length `T_s / n_s`, and its duration
//! `T_s` is a decision variable. The last node of a segment must lie within the waypoint's tolerance
//! ball, a second-order cone. This fixed node-to-waypoint assignment with free segment times spans
//! the same trajectories as CPC's complementary progress constraints at equal node density, and it
//! keeps every constraint smooth.
//!
//! The NLP `min Σ T_s` s.t. dynamics, bounds, cones is solved by SQP: at each iterate the
//! dynamics are linearised exactly (dual numbers on the shared model), the Lagrangian's Hessian is
//! evaluated exactly per interval and projected onto the positive semidefinite cone, and the
//! convex QP/SOCP subproblem goes to clarabel. An ℓ₁ merit function with backtracking globalises.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};
use glam::DVec3;
use rayon::prelude::*;

use crate::model::{
    Constants, Dual, INPUT_DIM, Input, P, QuadParams, STATE_DIM, State, T, Value, W,
    hessian_of_weighted, position_of, rk4,
};

use super::{Sample, Trajectory};
use crate::track::Track;

/// Variables of one shooting interval: its start state, its input and its segment's duration.
const NZ: usize = STATE_DIM + INPUT_DIM + 1;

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

/// Index layout of the decision vector: nodes' states, intervals' inputs, segments' durations.
struct Layout {
    /// Shooting intervals.
    n: usize,
    /// Segment of each interval.
    segment_of: Vec<usize>,
    /// Intervals in each segment.
    per_segment: Vec<usize>,
    /// Node index ending each segment.
    segment_end: Vec<usize>,
    /// Ramp-up coordinate of each node, m of the waypoint polyline (see `PlanProblem::layout`).
    distance_at: Vec<f64>,
}

impl Layout {
    #[expect(
        clippy::unused_self,
        reason = "one accessor style for every block of the layout"
    )]
    fn x(&self, k: usize) -> usize {
        k * STATE_DIM
    }
    fn u(&self, k: usize) -> usize {
        (self.n + 1) * STATE_DIM + k * INPUT_DIM
    }
    fn t(&self, s: usize) -> usize {
        (self.n + 1) * STATE_DIM + self.n * INPUT_DIM + s
    }
    fn len(&self) -> usize {
        self.t(self.per_segment.len())
    }
    /// The time of every node, from 0, when segment `s` lasts `durations[s]`.
    fn node_times(&self, durations: &[f64]) -> Vec<f64> {
        let mut t = vec![0.0];
        for k in 0..self.n {
            let s = self.segment_of[k];
            t.push(t[k] + durations[s] / self.per_segment[s] as f64);
        }
        t
    }
    /// Global indices of interval `k`'s variables, in the order of [`NZ`].
    fn interval(&self, k: usize) -> [usize; NZ] {
        std::array::from_fn(|i| match i {
            i if i < STATE_DIM => self.x(k) + i,
            i if i < STATE_DIM + INPUT_DIM => self.u(k) + i - STATE_DIM,
            _ => self.t(self.segment_of[k]),
        })
    }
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

    fn validate(&self) -> Result<(), PlanError> {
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

    /// Lengths of the polyline's segments: start → first waypoint → … → last.
    fn segment_lengths(&self) -> Vec<f64> {
        let mut points = vec![DVec3::from_slice(&self.start[P..P + 3])];
        points.extend(&self.waypoints);
        points.windows(2).map(|w| w[0].distance(w[1])).collect()
    }

    /// The intervals spread over the segments in proportion to `weights` (at least 2 each).
    fn spread(&self, weights: &[f64]) -> Vec<usize> {
        let total: f64 = weights.iter().sum::<f64>().max(1e-9);
        weights
            .iter()
            .map(|w| ((w / total * self.intervals as f64).round() as usize).max(2))
            .collect()
    }

    fn layout(&self, per_segment: &[usize]) -> Layout {
        let lengths = self.segment_lengths();
        let per_segment = per_segment.to_vec();
        let mut segment_of = Vec::new();
        let mut segment_end = Vec::new();
        for (s, &n_s) in per_segment.iter().enumerate() {
            segment_of.extend(std::iter::repeat_n(s, n_s));
            segment_end.push(segment_of.len());
        }
        let n = segment_of.len();
        // CPC's ramp coordinate: node k counts as k · L / N metres of the polyline of length L,
        // its N nodes being uniform in time. The final mesh is spread by time, so this is the
        // same measure; the distance actually flown lags it while the drone speeds up, and
        // ramping over that was 0.5 s slower than CPC (18.10 s).
        let length: f64 = lengths.iter().sum();
        let distance_at = (0..=n).map(|k| length * k as f64 / n as f64).collect();
        Layout {
            n,
            segment_of,
            per_segment,
            segment_end,
            distance_at,
        }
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

    fn shooting(&self, layout: &Layout, k: usize) -> Shooting {
        Shooting {
            intervals: layout.per_segment[layout.segment_of[k]],
            substeps: self.substeps,
            thrust_is_input: self.thrust_is_input,
        }
    }

    /// Lower and upper bound of every decision variable (infinite where unbounded).
    fn bounds(&self, layout: &Layout) -> (Vec<f64>, Vec<f64>) {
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

    /// When `from` passes each waypoint, in order: the first closest approach within reach
    /// ([`WARM_START_REACH_M`]) at or after the previous one's, s from `from`'s start.
    fn passing_times(&self, from: &Trajectory) -> Result<Vec<f64>, PlanError> {
        let s = &from.samples;
        let start = DVec3::from_slice(&self.start[P..P + 3]);
        match s.first() {
            Some(first) if position_of(&first.x).distance(start) <= WARM_START_REACH_M => {}
            _ => {
                return Err(PlanError::WarmStart(format!(
                    "does not start within {WARM_START_REACH_M} m of the start {start}"
                )));
            }
        }
        let reach = WARM_START_REACH_M.max(self.tolerance_m + 0.5 * WARM_START_REACH_M);
        let mut i = 0;
        let mut times = Vec::with_capacity(self.waypoints.len());
        for (n, w) in self.waypoints.iter().enumerate() {
            let dist = |j: usize| position_of(&s[j].x).distance(*w);
            // A NaN position is never within reach.
            while i < s.len() && dist(i).partial_cmp(&reach) != Some(std::cmp::Ordering::Less) {
                i += 1;
            }
            if i == s.len() {
                return Err(PlanError::WarmStart(format!(
                    "does not pass waypoint {n} ({w}) within {reach} m, in order"
                )));
            }
            while i + 1 < s.len() && dist(i + 1) < dist(i) {
                i += 1;
            }
            times.push(s[i].t - s[0].t);
        }
        Ok(times)
    }

    /// An initial guess on `layout` from the trajectory `from`, its segments lasting `durations`:
    /// `from` in the solver's convention (with thrust as the input, each interval holds the
    /// thrust `from` holds from its start, and a node's thrust is the previous interval's),
    /// sampled onto the layout; the fixed part of the start state is the problem's.
    fn guess_from(&self, layout: &Layout, durations: &[f64], from: &Trajectory) -> Vec<f64> {
        let mut z = if self.thrust_is_input {
            let held = Trajectory {
                samples: from
                    .samples
                    .iter()
                    .map(|a| Sample {
                        t: a.t,
                        x: a.x,
                        u: std::array::from_fn(|i| a.x[T + i]),
                    })
                    .collect(),
            };
            let mut z = sample_onto(layout, durations, &held);
            for k in 0..layout.n {
                let (x, u) = (layout.x(k + 1), layout.u(k));
                z.copy_within(u..u + INPUT_DIM, x + T);
            }
            z
        } else {
            sample_onto(layout, durations, from)
        };
        let fixed = if self.free_start_thrust { T } else { STATE_DIM };
        z[..fixed].copy_from_slice(&self.start[..fixed]);
        z
    }

    /// A straight-line initial guess flown at the guess speed, level, at hover thrust.
    fn initial_guess(&self, layout: &Layout, speed: f64) -> Vec<f64> {
        let mut z = vec![0.0; layout.len()];
        let mut points = vec![DVec3::from_slice(&self.start[P..P + 3])];
        points.extend(&self.waypoints);
        let hover = self.quad.hover_thrust_n();
        let mut k = 0;
        for (s, &n_s) in layout.per_segment.iter().enumerate() {
            let (a, b) = (points[s], points[s + 1]);
            let duration = (a.distance(b) / speed).max(0.2);
            z[layout.t(s)] = duration;
            let v = (b - a) / duration;
            for i in 0..n_s {
                let p = a + (b - a) * (i as f64 / n_s as f64);
                let x = layout.x(k + i);
                z[x..x + 3].copy_from_slice(&p.to_array());
                if k + i > 0 {
                    z[x + 3..x + 6].copy_from_slice(&v.to_array());
                }
                z[x + 6..x + 10].copy_from_slice(&self.start[6..10]);
                z[x + T..x + T + 4].fill(hover);
            }
            k += n_s;
        }
        if self.thrust_is_input {
            for k in 0..layout.n {
                z[layout.u(k)..layout.u(k) + INPUT_DIM].fill(hover);
            }
        }
        let x = layout.x(layout.n);
        z[x..x + 3].copy_from_slice(&points[points.len() - 1].to_array());
        z[x + 6..x + 10].copy_from_slice(&self.start[6..10]);
        z[x + T..x + T + 4].fill(hover);
        z[..STATE_DIM].copy_from_slice(&self.start);
        z
    }
}

/// How an interval is integrated.
#[derive(Clone, Copy)]
struct Shooting {
    /// Intervals in the segment (the interval lasts `T_s / intervals`).
    intervals: usize,
    /// RK4 steps per interval.
    substeps: usize,
    /// The input is the thrust, held (CPC), instead of the thrust rate.
    thrust_is_input: bool,
}

/// The state after one shooting interval of `duration / intervals` seconds from `x` with `u`
/// held, in `substeps` RK4 steps. Generic so that dual numbers differentiate it.
fn shoot<S: Value>(
    c: &Constants<S>,
    x: &State<S>,
    u: &Input<S>,
    duration: S,
    how: Shooting,
) -> State<S> {
    let h = duration / S::cst((how.intervals * how.substeps) as f64);
    let mut x = *x;
    let rates = if how.thrust_is_input {
        x[T..T + 4].copy_from_slice(u);
        [S::cst(0.0); INPUT_DIM]
    } else {
        *u
    };
    for _ in 0..how.substeps {
        x = rk4(c, &x, &rates, h);
    }
    x
}

/// The interval map on its packed variables `[x, u, T_s]`.
fn shoot_packed<S: Value>(c: &Constants<S>, z: &[S; NZ], how: Shooting) -> State<S> {
    let x: State<S> = std::array::from_fn(|i| z[i]);
    let u: Input<S> = std::array::from_fn(|i| z[STATE_DIM + i]);
    shoot(c, &x, &u, z[NZ - 1], how)
}

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations; returns it rebuilt with
/// negative eigenvalues set to zero, the nearest positive semidefinite matrix.
fn project_psd<const N: usize>(a: &[[f64; N]; N]) -> [[f64; N]; N] {
    let mut m = *a;
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..30 {
        let off: f64 = (0..N)
            .flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i][j] * m[i][j])
            .sum();
        let scale: f64 = (0..N).map(|i| m[i][i] * m[i][i]).sum::<f64>() + off;
        if off <= 1e-24 * scale.max(1e-300) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if m[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..N {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
                for row in &mut v {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut out = [[0.0; N]; N];
    for e in 0..N {
        let lambda = m[e][e];
        if lambda <= 0.0 {
            continue;
        }
        for i in 0..N {
            for j in 0..N {
                out[i][j] += lambda * v[i][e] * v[j][e];
            }
        }
    }
    out
}

/// Linearisation of one interval: defect value, Jacobian, and the PSD part of `λᵀ ∇² F`.
struct IntervalModel {
    defect: [f64; STATE_DIM],
    jac: [[f64; NZ]; STATE_DIM],
    hess: [[f64; NZ]; NZ],
}

/// Solves a planning problem. `on_iteration` sees every SQP iteration (for a progress bar).
///
/// # Errors
/// [`PlanError::Invalid`] for a malformed problem, [`PlanError::Qp`] when a subproblem fails.
pub fn plan(
    problem: &PlanProblem,
    settings: &PlanSettings,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    solve(problem, settings, None, on_iteration)
}

/// [`plan`] started from an earlier trajectory `from` instead of the straight-line guess: a warm
/// start after a change of tolerance, limits or mesh, or a continuation from an easier problem.
/// Each waypoint's segment starts out ending at `from`'s first closest approach to it (see
/// [`WARM_START_REACH_M`]), in order, and the nodes take `from`'s states at their times.
///
/// # Errors
/// As [`plan`]; [`PlanError::WarmStart`] when `from` does not start at the problem's start or
/// does not pass every waypoint in order.
pub fn plan_from(
    problem: &PlanProblem,
    settings: &PlanSettings,
    from: &Trajectory,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    solve(problem, settings, Some(from), on_iteration)
}

/// How near a warm start must begin to the start and come to each waypoint, m; for a waypoint
/// at least the tolerance plus half of this (a plan at a looser tolerance still qualifies).
pub const WARM_START_REACH_M: f64 = 1.0;

fn solve(
    problem: &PlanProblem,
    settings: &PlanSettings,
    from: Option<&Trajectory>,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    problem.validate()?;
    let started = Instant::now();
    let (mut layout, mut z) = match from {
        None => {
            let layout = problem.layout(&problem.spread(&problem.segment_lengths()));
            let z = problem.initial_guess(&layout, settings.guess_speed_m_s);
            (layout, z)
        }
        Some(from) => {
            let passes = problem.passing_times(from)?;
            // The segments last what they last in `from` (the SQP lifts any below its bound).
            let durations: Vec<f64> = std::iter::once(0.0)
                .chain(passes.iter().copied())
                .collect::<Vec<_>>()
                .windows(2)
                .map(|w| w[1] - w[0])
                .collect();
            let layout = problem.layout(&problem.spread(&durations));
            let z = problem.guess_from(&layout, &durations, from);
            (layout, z)
        }
    };
    let mut sqp = Sqp {
        iteration: 0,
        penalty: 10.0,
    };
    // Intervals are first spread by length (by time, from a warm start); once the segment times
    // are known they are re-spread by time, so that every interval lasts about as long (what
    // CPC's uniform step gives). Coarse intervals where the drone turns slowly around would
    // otherwise cost agility.
    for round in 0..=REMESH_ROUNDS {
        let last = round == REMESH_ROUNDS;
        let (time_tol, budget) = if last {
            (
                settings.time_tol_s,
                settings.max_iterations.saturating_sub(sqp.iteration),
            )
        } else {
            (
                REMESH_TIME_TOL_S,
                REMESH_ITERATIONS.min(settings.max_iterations / 4),
            )
        };
        let converged = sqp.run(
            problem,
            &layout,
            &mut z,
            settings.defect_tol,
            time_tol,
            budget,
            &mut *on_iteration,
            settings.max_iterations,
        )?;
        if last {
            let (lo, hi) = problem.bounds(&layout);
            return Ok(finish(
                problem,
                &layout,
                &z,
                &lo,
                &hi,
                sqp.iteration,
                converged,
                started,
            ));
        }
        let durations: Vec<f64> = (0..layout.per_segment.len())
            .map(|s| z[layout.t(s)])
            .collect();
        let new_layout = problem.layout(&problem.spread(&durations));
        z = remesh(&layout, &z, &new_layout);
        layout = new_layout;
    }
    unreachable!("the last round returns")
}

/// Re-meshing rounds before the final solve.
const REMESH_ROUNDS: usize = 2;
/// SQP iterations per re-meshing round at most.
const REMESH_ITERATIONS: usize = 40;
/// A re-meshing round ends when the total time improves by less than this per iteration, s.
const REMESH_TIME_TOL_S: f64 = 2e-3;

/// The SQP's state carried across re-meshing rounds.
struct Sqp {
    iteration: usize,
    penalty: f64,
}

impl Sqp {
    /// Iterates on `z` until converged or `budget` iterations; returns whether it converged.
    #[expect(
        clippy::too_many_arguments,
        reason = "the loop's tolerances and reporting"
    )]
    fn run(
        &mut self,
        problem: &PlanProblem,
        layout: &Layout,
        z: &mut Vec<f64>,
        defect_tol: f64,
        time_tol: f64,
        budget: usize,
        on_iteration: &mut dyn FnMut(PlanProgress),
        max_iterations: usize,
    ) -> Result<bool, PlanError> {
        let (lo, hi) = problem.bounds(layout);
        for (v, (l, h)) in z.iter_mut().zip(lo.iter().zip(&hi)) {
            *v = v.clamp(*l, *h);
        }
        let total_time =
            |z: &[f64]| -> f64 { (0..layout.per_segment.len()).map(|s| z[layout.t(s)]).sum() };
        let mut multipliers = vec![0.0; layout.n * STATE_DIM];
        let mut previous_time = f64::INFINITY;
        for _ in 0..budget {
            self.iteration += 1;
            let iteration = self.iteration;
            let models = linearise(problem, layout, z, &multipliers);
            let qp = build_qp(problem, layout, z, &lo, &hi, &models);
            let (step, duals) =
                solve_qp(&qp).map_err(|status| PlanError::Qp { iteration, status })?;

            // ℓ₁ merit: total time + penalty · (Σ|defect| + Σ waypoint excess); the QP step
            // keeps bounds and cones (the cones are linear in the positions, so the full step
            // meets them and the excess shrinks at least in proportion to the step).
            let max_dual = duals.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
            self.penalty = self.penalty.max(2.0 * max_dual + 1.0);
            let infeasibility = l1_defect_of(&models) + waypoint_excess(problem, layout, z);
            let merit0 = total_time(z) + self.penalty * infeasibility;
            let slope = total_time(&step) - self.penalty * infeasibility;
            let mut alpha = 1.0;
            let mut candidate;
            loop {
                candidate = z
                    .iter()
                    .zip(&step)
                    .map(|(a, d)| a + alpha * d)
                    .collect::<Vec<_>>();
                let merit = total_time(&candidate)
                    + self.penalty
                        * (l1_defect(problem, layout, &candidate)
                            + waypoint_excess(problem, layout, &candidate));
                if merit <= merit0 + 1e-4 * alpha * slope.min(0.0) || alpha < 1e-3 {
                    break;
                }
                alpha *= 0.5;
            }
            for (m, d) in multipliers.iter_mut().zip(&duals) {
                *m += alpha * (d - *m);
            }
            *z = candidate;
            let now_time = total_time(z);
            let max_defect = max_defect(problem, layout, z);
            on_iteration(PlanProgress {
                iteration,
                max_iterations,
                total_time_s: now_time,
                max_defect,
                step: alpha,
            });
            if max_defect < defect_tol
                && waypoint_excess(problem, layout, z) < defect_tol
                && (previous_time - now_time).abs() < time_tol
            {
                return Ok(true);
            }
            previous_time = now_time;
        }
        Ok(false)
    }
}

/// The iterate `z` on `old` carried over to the mesh `new` (same segments, other interval
/// counts).
fn remesh(old: &Layout, z: &[f64], new: &Layout) -> Vec<f64> {
    let durations: Vec<f64> = (0..old.per_segment.len()).map(|s| z[old.t(s)]).collect();
    let samples = old
        .node_times(&durations)
        .into_iter()
        .enumerate()
        .map(|(k, t)| Sample {
            t,
            x: std::array::from_fn(|i| z[old.x(k) + i]),
            u: if k < old.n {
                std::array::from_fn(|i| z[old.u(k) + i])
            } else {
                [0.0; INPUT_DIM]
            },
        })
        .collect();
    // Node 0 too: the old node 0 (its free thrusts, if any, as optimised).
    sample_onto(new, &durations, &Trajectory { samples })
}

/// The trajectory `from` on `layout` with segments lasting `durations`, from `from`'s start:
/// node states interpolated in time, each interval's input held from the sample of `from` that
/// covers the interval's start (its last sample's input is never used).
fn sample_onto(layout: &Layout, durations: &[f64], from: &Trajectory) -> Vec<f64> {
    let s = &from.samples;
    let t0 = s.first().map_or(0.0, |a| a.t);
    let mut out = vec![0.0; layout.len()];
    for (seg, &d) in durations.iter().enumerate() {
        out[layout.t(seg)] = d;
    }
    for (k, t) in layout.node_times(durations).into_iter().enumerate() {
        out[layout.x(k)..layout.x(k) + STATE_DIM].copy_from_slice(&from.state_at(t0 + t));
        if k < layout.n {
            let j = s
                .partition_point(|a| a.t <= t0 + t + 1e-12)
                .clamp(1, s.len().max(2) - 1)
                - 1;
            out[layout.u(k)..layout.u(k) + INPUT_DIM].copy_from_slice(&s[j].u);
        }
    }
    out
}

fn interval_inputs(layout: &Layout, z: &[f64], k: usize) -> [f64; NZ] {
    layout.interval(k).map(|i| z[i])
}

fn interval_defect(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    k: usize,
) -> [f64; STATE_DIM] {
    let c = problem.quad.constants::<f64>();
    let next = shoot_packed(
        &c,
        &interval_inputs(layout, z, k),
        problem.shooting(layout, k),
    );
    let x1 = layout.x(k + 1);
    std::array::from_fn(|i| next[i] - z[x1 + i])
}

fn l1_defect(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    (0..layout.n)
        .into_par_iter()
        .map(|k| {
            interval_defect(problem, layout, z, k)
                .iter()
                .map(|d| d.abs())
                .sum::<f64>()
        })
        .sum()
}

fn max_defect(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    (0..layout.n)
        .into_par_iter()
        .map(|k| {
            interval_defect(problem, layout, z, k)
                .iter()
                .fold(0.0_f64, |m, d| m.max(d.abs()))
        })
        .reduce(|| 0.0, f64::max)
}

/// The distance from each waypoint to the node that must pass it.
fn waypoint_misses<'a>(
    problem: &'a PlanProblem,
    layout: &'a Layout,
    z: &'a [f64],
) -> impl Iterator<Item = f64> + 'a {
    problem.waypoints.iter().enumerate().map(|(s, w)| {
        let x = layout.x(layout.segment_end[s]);
        DVec3::from_slice(&z[x..x + 3]).distance(*w)
    })
}

/// How far the waypoint nodes lie outside the tolerance, summed, m (zero on any iterate of a
/// cold start, which begins on the waypoints; a warm start at another tolerance begins outside).
fn waypoint_excess(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    waypoint_misses(problem, layout, z)
        .map(|d| (d - problem.tolerance_m).max(0.0))
        .sum()
}

fn l1_defect_of(models: &[IntervalModel]) -> f64 {
    models.iter().flat_map(|m| m.defect).map(f64::abs).sum()
}

fn linearise(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    multipliers: &[f64],
) -> Vec<IntervalModel> {
    (0..layout.n)
        .into_par_iter()
        .map(|k| {
            let c = problem.quad.constants::<Dual<Dual<f64, NZ>, 1>>();
            let how = problem.shooting(layout, k);
            let w: [f64; STATE_DIM] = std::array::from_fn(|i| multipliers[k * STATE_DIM + i]);
            let (value, jac, hess) = hessian_of_weighted(
                |v| shoot_packed(&c, v, how),
                &interval_inputs(layout, z, k),
                &w,
            );
            let x1 = layout.x(k + 1);
            IntervalModel {
                defect: std::array::from_fn(|i| value[i] - z[x1 + i]),
                jac,
                hess: project_psd(&hess),
            }
        })
        .collect()
}

/// A QP in clarabel's form: `min ½ dᵀPd + qᵀd` s.t. `A d + s = b`, `s ∈ cones`.
struct Qp {
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    /// Rows of the dynamics equalities (their duals are the next multipliers).
    dynamics_rows: std::ops::Range<usize>,
}

/// Proximal weight on every step component: keeps the subproblem strictly convex.
const PROXIMAL: f64 = 1e-3;

fn build_qp(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    lo: &[f64],
    hi: &[f64],
    models: &[IntervalModel],
) -> Qp {
    let nv = layout.len();
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for (k, model) in models.iter().enumerate() {
        let idx = layout.interval(k);
        for a in 0..NZ {
            for b in 0..NZ {
                let (r, c) = (idx[a], idx[b]);
                if r <= c && model.hess[a][b] != 0.0 {
                    pi.push(r);
                    pj.push(c);
                    pv.push(model.hess[a][b]);
                }
            }
        }
    }
    for i in 0..nv {
        pi.push(i);
        pj.push(i);
        pv.push(PROXIMAL);
    }
    let p = CscMatrix::new_from_triplets(nv, nv, pi, pj, pv);
    let mut q = vec![0.0; nv];
    for s in 0..layout.per_segment.len() {
        q[layout.t(s)] = 1.0;
    }

    let (mut ai, mut aj, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut row = 0;
    let mut entry = |ai: &mut Vec<usize>, r: usize, c: usize, v: f64| {
        ai.push(r);
        aj.push(c);
        av.push(v);
    };
    // The start state is fixed (its thrusts too, unless free).
    let fixed = if problem.free_start_thrust {
        T
    } else {
        STATE_DIM
    };
    for i in 0..fixed {
        entry(&mut ai, row, i, 1.0);
        b.push(problem.start[i] - z[i]);
        row += 1;
    }
    let dynamics_start = row;
    for (k, model) in models.iter().enumerate() {
        let idx = layout.interval(k);
        let x1 = layout.x(k + 1);
        for i in 0..STATE_DIM {
            for (c, &col) in idx.iter().enumerate() {
                if model.jac[i][c] != 0.0 {
                    entry(&mut ai, row, col, model.jac[i][c]);
                }
            }
            entry(&mut ai, row, x1 + i, -1.0);
            b.push(-model.defect[i]);
            row += 1;
        }
    }
    let dynamics_rows = dynamics_start..row;
    let n_eq = row;
    for i in 0..nv {
        if hi[i].is_finite() {
            entry(&mut ai, row, i, 1.0);
            b.push(hi[i] - z[i]);
            row += 1;
        }
        if lo[i].is_finite() {
            entry(&mut ai, row, i, -1.0);
            b.push(z[i] - lo[i]);
            row += 1;
        }
    }
    let n_ineq = row - n_eq;
    for (s, w) in problem.waypoints.iter().enumerate() {
        // ‖p + d_p − w‖ ≤ r  ⇔  (r, w − p − d_p) ∈ SOC.
        let x = layout.x(layout.segment_end[s]);
        b.push(problem.tolerance_m);
        row += 1;
        for i in 0..3 {
            entry(&mut ai, row, x + P + i, 1.0);
            b.push(w[i] - z[x + P + i]);
            row += 1;
        }
    }
    let a = CscMatrix::new_from_triplets(row, nv, ai, aj, av);
    let mut cones = vec![ZeroConeT(n_eq), NonnegativeConeT(n_ineq)];
    cones.extend(problem.waypoints.iter().map(|_| SecondOrderConeT(4)));
    Qp {
        p,
        q,
        a,
        b,
        cones,
        dynamics_rows,
    }
}

/// Solves the subproblem; returns the step and the duals of the dynamics rows.
fn solve_qp(qp: &Qp) -> Result<(Vec<f64>, Vec<f64>), String> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| format!("{e:?}"))?;
    let mut solver = DefaultSolver::new(&qp.p, &qp.q, &qp.a, &qp.b, &qp.cones, settings)
        .map_err(|e| format!("{e:?}"))?;
    solver.solve();
    let status = solver.solution.status;
    if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        return Err(format!("{status:?}"));
    }
    let duals = solver.solution.z[qp.dynamics_rows.clone()].to_vec();
    Ok((solver.solution.x, duals))
}

#[expect(
    clippy::too_many_arguments,
    reason = "the solver's final state, checked once"
)]
fn finish(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    lo: &[f64],
    hi: &[f64],
    iterations: usize,
    converged: bool,
    started: Instant,
) -> Plan {
    let solve_s = started.elapsed().as_secs_f64();
    let mut samples = Vec::with_capacity(layout.n + 1);
    let mut t = 0.0;
    for k in 0..=layout.n {
        let mut x: State<f64> = std::array::from_fn(|i| z[layout.x(k) + i]);
        let mut u: Input<f64> = if k < layout.n {
            std::array::from_fn(|i| z[layout.u(k) + i])
        } else {
            [0.0; INPUT_DIM]
        };
        if problem.thrust_is_input {
            // In the state convention: the held thrust in the state, zero thrust rate.
            if k < layout.n {
                x[T..T + 4].copy_from_slice(&u);
            }
            u = [0.0; INPUT_DIM];
        }
        samples.push(Sample { t, x, u });
        if k < layout.n {
            let s = layout.segment_of[k];
            t += z[layout.t(s)] / layout.per_segment[s] as f64;
        }
    }
    let max_limit_violation = (0..z.len())
        .map(|i| (lo[i] - z[i]).max(z[i] - hi[i]).max(0.0))
        .fold(0.0, f64::max);
    let max_waypoint_miss_m = waypoint_misses(problem, layout, z).fold(0.0, f64::max);
    let c = problem.quad.constants::<f64>();
    let max_dynamics_defect_m = (0..layout.n)
        .into_par_iter()
        .map(|k| {
            let (a, b) = (&samples[k], &samples[k + 1]);
            let steps = ((b.t - a.t) / 1e-3).ceil().max(1.0) as usize;
            let how = Shooting {
                intervals: 1,
                substeps: steps,
                thrust_is_input: false,
            };
            let end = shoot(&c, &a.x, &a.u, b.t - a.t, how);
            DVec3::from_slice(&end[..3]).distance(DVec3::from_slice(&b.x[..3]))
        })
        .reduce(|| 0.0, f64::max);
    Plan {
        total_time_s: t,
        trajectory: Trajectory { samples },
        iterations,
        converged,
        max_waypoint_miss_m,
        max_limit_violation,
        max_dynamics_defect_m,
        solve_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_follows_cpcs_node_coordinate() {
        // CPC counts node k of N as k · L / N metres: the limits reach their full values at node
        // 35 N / L, whatever the segments' lengths, and grow linearly in the node index before.
        let p = PlanProblem::cpc_split_s();
        let layout = p.layout(&p.spread(&p.segment_lengths()));
        let length: f64 = p.segment_lengths().iter().sum();
        let (_, hi) = p.bounds(&layout);
        let rate_xy = |k: usize| hi[layout.x(k) + W];
        let node_at = |m: f64| (m / length * layout.n as f64).round() as usize;
        assert!((rate_xy(0) - 4.5).abs() < 1e-12);
        let half = node_at(17.5);
        let expected = 4.5 + (15.0 - 4.5) * (half as f64 * length / layout.n as f64) / 35.0;
        assert!((rate_xy(half) - expected).abs() < 1e-9, "{}", rate_xy(half));
        let full = node_at(35.0) + 1;
        assert!((rate_xy(full) - 15.0).abs() < 1e-12);
        assert!((hi[layout.x(full) + T] - p.quad.thrust_max_n).abs() < 1e-12);
        assert!(rate_xy(full - 2) < 15.0);
    }

    #[test]
    fn a_plans_own_trajectory_warm_starts_it_where_it_was() {
        // Both input conventions: CPC's held thrusts and the rate inputs of a track's plan.
        let track = Track::resolve("circle").unwrap();
        for problem in [
            PlanProblem {
                intervals: 60,
                ..PlanProblem::cpc_split_s()
            },
            PlanProblem::for_track(&track, 1, &QuadParams::default(), 1.0),
        ] {
            let layout = problem.layout(&problem.spread(&problem.segment_lengths()));
            let mut z = problem.initial_guess(&layout, 6.0);
            // Inputs that differ from interval to interval, the thrusts following them as the
            // solver's convention has it, so that an off-by-one interval shows.
            for k in 0..layout.n {
                for i in 0..INPUT_DIM {
                    let u = layout.u(k) + i;
                    if problem.thrust_is_input {
                        z[u] = 2.0 + 0.01 * k as f64 + 0.1 * i as f64;
                        z[layout.x(k + 1) + T + i] = z[u];
                    } else {
                        z[u] = (k % 7) as f64 - 3.0 + i as f64;
                    }
                }
            }
            let (lo, hi) = problem.bounds(&layout);
            let plan = finish(&problem, &layout, &z, &lo, &hi, 0, false, Instant::now());
            let passes = problem.passing_times(&plan.trajectory).unwrap();
            let durations: Vec<f64> = (0..layout.per_segment.len())
                .map(|s| z[layout.t(s)])
                .collect();
            let mut end = 0.0;
            for (s, d) in durations.iter().enumerate() {
                end += d;
                assert!((passes[s] - end).abs() < 1e-9, "{}: pass {s}", problem.name);
            }
            let guess = problem.guess_from(&layout, &durations, &plan.trajectory);
            for (i, (g, v)) in guess.iter().zip(&z).enumerate() {
                // The start's free thrusts are a guess either way.
                let free = problem.free_start_thrust && (T..T + 4).contains(&i);
                assert!(
                    free || (g - v).abs() < 1e-9,
                    "{}: z[{i}] {g} vs {v}",
                    problem.name
                );
            }
        }
    }

    #[test]
    fn psd_projection_keeps_psd_and_drops_negative_directions() {
        // diag(2, −1) rotated by 30°: projection must be 2 v vᵀ for the first eigenvector.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let a = [
            [2.0 * c * c - s * s, (2.0 + 1.0) * c * s],
            [(2.0 + 1.0) * c * s, 2.0 * s * s - c * c],
        ];
        let p = project_psd(&a);
        let want = [[2.0 * c * c, 2.0 * c * s], [2.0 * c * s, 2.0 * s * s]];
        for i in 0..2 {
            for j in 0..2 {
                assert!((p[i][j] - want[i][j]).abs() < 1e-12, "{p:?}");
            }
        }
    }
}
