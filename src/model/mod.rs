//! The quadrotor: parameters, state layout, continuous dynamics (paper eq. 2) and the RK4 step.
//!
//! The state is `x = [p, v, q, ω, T]` (17 numbers: position and velocity in the world frame, the
//! body-to-world unit quaternion `(w, x, y, z)`, body rates, and the four rotor thrusts); the
//! input is `u = dT/dt`, the four rotor-thrust rates. Everything is generic over [`Real`] so that
//! the simulator, the MPPI rollouts and the OCP Jacobians use this one definition.

mod dual;
mod lanes;
mod real;

pub use dual::{Dual, Value, hessian_of_weighted, jacobian};
pub use lanes::{LanePoint, dot, lane_bits, lane_point, lane_position, splat_point};
pub(crate) use real::simd;
pub(crate) use real::{EIGHT, Eight};
pub use real::{LANES, LaneMask, Lanes, Real};

use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Number of state components.
pub const STATE_DIM: usize = 17;
/// Number of input components (rotor-thrust rates).
pub const INPUT_DIM: usize = 4;
/// Offset of the position `p` in the state vector.
pub const P: usize = 0;
/// Offset of the velocity `v`.
pub const V: usize = 3;
/// Offset of the quaternion `q = (w, x, y, z)`.
pub const Q: usize = 6;
/// Offset of the body rates `ω`.
pub const W: usize = 10;
/// Offset of the rotor thrusts `T1..T4`.
pub const T: usize = 13;

/// Gravity, m/s², along world −z.
pub const GRAVITY: f64 = 9.81;

/// A state vector; see the module docs for the layout.
pub type State<S> = [S; STATE_DIM];
/// An input vector: rotor-thrust rates in N/s.
pub type Input<S> = [S; INPUT_DIM];

/// Position of a state as a world-frame vector in `f64`, for geometry, metrics and drawing.
#[must_use]
pub fn position_of<S: Copy + Into<f64>>(x: &State<S>) -> DVec3 {
    DVec3::new(x[P].into(), x[P + 1].into(), x[P + 2].into())
}

/// Physical parameters of the quadrotor. Defaults are the CPC quadrotor of Foehn et al. (2021)
/// used by the paper (Table I).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuadParams {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Distance from the centre to each rotor, m (rotors sit on the diagonals of an X frame).
    pub arm_m: f64,
    /// Diagonal of the inertia tensor, kg m².
    pub inertia: [f64; 3],
    /// Rotor drag-torque coefficient: yaw torque per newton of thrust, m.
    pub c_tau: f64,
    /// Lowest rotor thrust, N.
    pub thrust_min_n: f64,
    /// Highest rotor thrust, N.
    pub thrust_max_n: f64,
    /// Largest rotor-thrust rate, N/s. Not in the paper's model: a 5" racing motor spins from idle
    /// to full thrust in roughly 0.1 s, so 60 N/s (6.9 N in 0.115 s) is a physical bound that still
    /// lets the controller use the full thrust range within four MPPI steps.
    pub thrust_rate_max_n_per_s: f64,
    /// Body-rate limit, rad/s (paper Table I); the controllers penalise or constrain beyond it.
    pub body_rate_max_rad_s: f64,
    /// Linear drag coefficients in the body frame, 1/s (`−R D Rᵀ v`); zero as in the paper's runs.
    pub drag: [f64; 3],
}

impl Default for QuadParams {
    fn default() -> Self {
        Self {
            mass_kg: 0.85,
            arm_m: 0.15,
            inertia: [0.001, 0.001, 0.0017],
            c_tau: 0.05,
            thrust_min_n: 0.0,
            thrust_max_n: 6.879,
            thrust_rate_max_n_per_s: 60.0,
            body_rate_max_rad_s: 10.0,
            drag: [0.0; 3],
        }
    }
}

impl QuadParams {
    /// The largest acceleration the four rotors' thrust gives the quadrotor, m/s².
    #[must_use]
    pub fn thrust_accel_m_s2(&self) -> f64 {
        4.0 * self.thrust_max_n / self.mass_kg
    }

    /// Rotor thrust that holds the quadrotor in hover, N.
    #[must_use]
    pub fn hover_thrust_n(&self) -> f64 {
        self.mass_kg * GRAVITY / 4.0
    }

    /// Refuses rotors that cannot lift the quadrotor above hover (every race starts hovering),
    /// naming the thrust needed.
    ///
    /// # Errors
    /// The highest rotor thrust is at or below the hover thrust.
    pub fn check_lift(&self) -> Result<(), String> {
        let hover = self.hover_thrust_n();
        if self.thrust_max_n <= hover {
            return Err(format!(
                "{} N is at or below the {hover:.3} N per rotor that hovers the {} kg quadrotor \
                 (every race starts hovering)",
                self.thrust_max_n, self.mass_kg
            ));
        }
        Ok(())
    }

    /// The state hovering at `position` with heading `yaw_rad`.
    #[must_use]
    pub fn hover_state(&self, position: [f64; 3], yaw_rad: f64) -> State<f64> {
        let mut x = [0.0; STATE_DIM];
        x[P..P + 3].copy_from_slice(&position);
        x[Q] = (yaw_rad / 2.0).cos();
        x[Q + 3] = (yaw_rad / 2.0).sin();
        x[T..T + 4].fill(self.hover_thrust_n());
        x
    }

    /// The parameters converted once to the scalar type `S`, for use in inner loops.
    #[must_use]
    pub fn constants<S: Real>(&self) -> Constants<S> {
        let [jx, jy, jz] = self.inertia;
        let arm_diag = self.arm_m / std::f64::consts::SQRT_2;
        Constants {
            inv_mass: S::cst(1.0 / self.mass_kg),
            two_inv_mass: S::cst(2.0 / self.mass_kg),
            torque_gain: [
                S::cst(arm_diag / jx),
                S::cst(arm_diag / jy),
                S::cst(self.c_tau / jz),
            ],
            gyro_gain: [
                S::cst((jy - jz) / jx),
                S::cst((jz - jx) / jy),
                S::cst((jx - jy) / jz),
            ],
            gravity: S::cst(GRAVITY),
            drag: self
                .drag
                .iter()
                .any(|&d| d != 0.0)
                .then(|| self.drag.map(S::cst)),
            thrust_min: S::cst(self.thrust_min_n),
            thrust_max: S::cst(self.thrust_max_n),
            rate_max: S::cst(self.thrust_rate_max_n_per_s),
        }
    }
}

/// [`QuadParams`] in the scalar type of a computation, folded into the factors the dynamics
/// multiply by (the rollout's inner loop then spends no operation on combining parameters).
#[derive(Clone, Copy, Debug)]
pub struct Constants<S> {
    pub(crate) inv_mass: S,
    /// `2 / m`: the thrust direction's factor 2 folded into the collective acceleration.
    pub(crate) two_inv_mass: S,
    /// Angular acceleration per unit of the roll, pitch and yaw rotor sums of [`rotor_sums`]:
    /// `(l/√2 / J_x, l/√2 / J_y, c_τ / J_z)`.
    pub(crate) torque_gain: [S; 3],
    /// The gyroscopic term `−J⁻¹ (ω × J ω)` for a diagonal `J` is `gyro_gain ⊙ (ω_y ω_z, ω_z ω_x,
    /// ω_x ω_y)` with `((J_y − J_z)/J_x, (J_z − J_x)/J_y, (J_x − J_y)/J_z)`.
    pub(crate) gyro_gain: [S; 3],
    pub(crate) gravity: S,
    /// `None` when there is no drag, so the common case skips the two rotations.
    pub(crate) drag: Option<[S; 3]>,
    pub(crate) thrust_min: S,
    pub(crate) thrust_max: S,
    pub(crate) rate_max: S,
}

/// The sums of rotor thrusts the dynamics need: `T1 + T2 + T3 + T4`, and the roll, pitch and
/// yaw combinations `(T1 + T2 − T3 − T4, −T1 + T2 + T3 − T4, T1 − T2 + T3 − T4)` (X configuration,
/// arms on the diagonals; rotor 1 rolls positive, pitches negative and yaws positive, paper
/// eq. 2), from six pairwise sums.
#[inline(always)]
fn rotor_sums<S: Real>(t: [S; 4]) -> (S, [S; 3]) {
    let [t1, t2, t3, t4] = t;
    let (front, back) = (t1 + t2, t3 + t4);
    (
        front + back,
        [front - back, (t2 + t3) - (t1 + t4), (t1 + t3) - (t2 + t4)],
    )
}

/// Rotates the body-frame vector `b` into the world frame by the unit quaternion `q = (w, x, y, z)`.
#[inline(always)]
pub fn rotate<S: Real>(q: [S; 4], b: [S; 3]) -> [S; 3] {
    let [w, x, y, z] = q;
    let two = S::cst(2.0);
    // t = 2 (q_vec × b);  result = b + w t + q_vec × t
    let t = [
        two * (y * b[2] - z * b[1]),
        two * (z * b[0] - x * b[2]),
        two * (x * b[1] - y * b[0]),
    ];
    [
        b[0] + w * t[0] + (y * t[2] - z * t[1]),
        b[1] + w * t[1] + (z * t[0] - x * t[2]),
        b[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// The continuous dynamics `ẋ = f(x, u)` of paper eq. 2, written with the parameters folded
/// into [`Constants`] (the WGSL twin is written operation for operation the same).
#[inline(always)]
pub fn derivative<S: Real>(c: &Constants<S>, x: &State<S>, u: &Input<S>) -> State<S> {
    let [qw, qx, qy, qz] = [x[Q], x[Q + 1], x[Q + 2], x[Q + 3]];
    let [wx, wy, wz] = [x[W], x[W + 1], x[W + 2]];
    let (thrust_sum, [roll, pitch, yaw]) = rotor_sums([x[T], x[T + 1], x[T + 2], x[T + 3]]);

    // Thrust acts along body z, whose world direction is the third column of R(q):
    // (2(qx qz + qw qy), 2(qy qz − qw qx), 1 − 2(qx² + qy²)).
    let collective = thrust_sum * c.inv_mass;
    let twice = thrust_sum * c.two_inv_mass;
    let mut acc = [
        twice * (qx * qz + qw * qy),
        twice * (qy * qz - qw * qx),
        (collective - twice * (qx * qx + qy * qy)) - c.gravity,
    ];
    if let Some(d) = c.drag {
        // −R D Rᵀ v: rotate v into the body frame, scale, rotate back.
        let conj = [qw, -qx, -qy, -qz];
        let vb = rotate(conj, [x[V], x[V + 1], x[V + 2]]);
        let drag = rotate([qw, qx, qy, qz], [d[0] * vb[0], d[1] * vb[1], d[2] * vb[2]]);
        for i in 0..3 {
            acc[i] = acc[i] - drag[i];
        }
    }

    // q̇ = ½ q ⊗ (0, ω), the ½ folded into ω.
    let half = S::cst(0.5);
    let [hx, hy, hz] = [half * wx, half * wy, half * wz];

    [
        x[V],
        x[V + 1],
        x[V + 2],
        acc[0],
        acc[1],
        acc[2],
        -(qx * hx + qy * hy + qz * hz),
        qw * hx + qy * hz - qz * hy,
        qw * hy - qx * hz + qz * hx,
        qw * hz + qx * hy - qy * hx,
        c.torque_gain[0] * roll + c.gyro_gain[0] * (wy * wz),
        c.torque_gain[1] * pitch + c.gyro_gain[1] * (wz * wx),
        c.torque_gain[2] * yaw + c.gyro_gain[2] * (wx * wy),
        u[0],
        u[1],
        u[2],
        u[3],
    ]
}

/// The input that actually acts during a step of `h` seconds from `x`, and the thrusts it
/// reaches: the commanded rates limited to the rate bound and to what keeps each thrust inside
/// `[T_min, T_max]` over the step.
///
/// MPPI averages these effective inputs (not the raw samples), so a nominal sequence cannot drift
/// to the rate bound while the thrusts sit at their limit.
#[inline(always)]
pub fn saturate_input<S: Real>(
    c: &Constants<S>,
    x: &State<S>,
    u: &Input<S>,
    h: S,
) -> (Input<S>, [S; 4]) {
    let inv_h = S::cst(1.0) / h;
    let reached: [S; 4] = std::array::from_fn(|i| {
        let rate = u[i].clamp_to(-c.rate_max, c.rate_max);
        (x[T + i] + rate * h).clamp_to(c.thrust_min, c.thrust_max)
    });
    (
        std::array::from_fn(|i| (reached[i] - x[T + i]) * inv_h),
        reached,
    )
}

/// One RK4 step of `h` seconds with the input held constant. Returns the next state (quaternion
/// renormalised, thrusts the bounded values they reach) and the effective input that acted.
#[inline(always)]
pub fn rk4_step<S: Real>(
    c: &Constants<S>,
    x: &State<S>,
    u: &Input<S>,
    h: S,
) -> (State<S>, Input<S>) {
    let (u, reached) = saturate_input(c, x, u, h);
    let mut next = rk4(c, x, &u, h);
    // Thrust is linear in time, so RK4 lands on `reached` up to rounding; take it exactly.
    next[T..T + 4].copy_from_slice(&reached);
    (next, u)
}

/// The plain RK4 step of `h` seconds with `u` held, quaternion renormalised, no limits applied:
/// smooth in `(x, u, h)`, so the planner and the OCP differentiate it (their constraints keep the
/// limits instead of a clamp).
#[inline(always)]
pub fn rk4<S: Real>(c: &Constants<S>, x: &State<S>, u: &Input<S>, h: S) -> State<S> {
    let half = h * S::cst(0.5);
    let k1 = derivative(c, x, u);
    let k2 = derivative(c, &axpy(x, &k1, half), u);
    let k3 = derivative(c, &axpy(x, &k2, half), u);
    let x3 = axpy(x, &k3, h);
    let k4 = derivative(c, &x3, u);
    let sixth = h / S::cst(6.0);
    let two = S::cst(2.0);
    let mut next: State<S> = each_component(|i| {
        if i >= T {
            // The thrusts' slope is the input in every stage: the last stage already holds
            // `x + h u`, which RK4's weighted sum would only re-round.
            x3[i]
        } else {
            x[i] + sixth * (k1[i] + two * (k2[i] + k3[i]) + k4[i])
        }
    });
    let norm = (next[Q] * next[Q]
        + next[Q + 1] * next[Q + 1]
        + next[Q + 2] * next[Q + 2]
        + next[Q + 3] * next[Q + 3])
        .sqrt();
    let inv_norm = S::cst(1.0) / norm;
    for value in &mut next[Q..Q + 4] {
        *value = *value * inv_norm;
    }
    next
}

/// `x + h k`.
#[inline(always)]
fn axpy<S: Real>(x: &State<S>, k: &State<S>, h: S) -> State<S> {
    each_component(|i| x[i] + h * k[i])
}

/// The state `[f(0), …, f(16)]`, written out: `std::array::from_fn` stays a loop over memory
/// in the lanes' RK4 step, which then keeps every stage on the stack.
#[inline(always)]
fn each_component<S>(f: impl Fn(usize) -> S) -> State<S> {
    [
        f(0),
        f(1),
        f(2),
        f(3),
        f(4),
        f(5),
        f(6),
        f(7),
        f(8),
        f(9),
        f(10),
        f(11),
        f(12),
        f(13),
        f(14),
        f(15),
        f(16),
    ]
}

#[cfg(test)]
mod tests;
