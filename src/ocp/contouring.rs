//! The contouring cost of paper eq. 10 (MPCC) for the NMPC, with the weights and limits of the
//! MPPI objective ([`ContouringParams`]). The augmented state appends the progress `θ` and its
//! speed `v_θ` to the quadrotor's, the input appends the progress acceleration `Δv_θ`, with the
//! MPPI objective's integration `v' = v + Δv_θ Δt`, `θ' = θ + v' Δt` (linear, so its Jacobian is
//! exact) and `0 ≤ v_θ ≤ v_θ,max`, `|Δv_θ| ≤` its range as hard bounds.
//!
//! Gauss–Newton on the lag error `e_l = t·(p − p(θ))` and the contour error
//! `e_c = (I − t tᵀ)(p − p(θ))`, linearised with `∂p(θ)/∂θ = t` (the tangent's own change is
//! left out, as MPCC implementations do); `−μ v_θ` is linear and enters the gradient.

use glam::DVec3;

use super::qp::Mat;
use super::{Bounds, Formulation, Model, OcpSettings, quad_linearization};
use crate::model::{INPUT_DIM, P, QuadParams, STATE_DIM, State, V, W, position_of, rk4};
use crate::objective::ContouringParams;
use crate::reference::{ArcPath, Trajectory};

/// Augmented state: the quadrotor's 17, then `θ`, `v_θ`.
const NX: usize = STATE_DIM + 2;
/// Augmented input: the four thrust rates, then `Δv_θ`.
const NU: usize = INPUT_DIM + 1;
/// Offset of `θ`.
const THETA: usize = STATE_DIM;
/// Offset of `v_θ`.
const SPEED: usize = STATE_DIM + 1;

/// The augmented state of quadrotor state `quad` at progress `θ` with speed `v_θ`.
fn augmented(quad: &State<f64>, (theta, speed): (f64, f64)) -> [f64; NX] {
    std::array::from_fn(|i| match i {
        THETA => theta,
        SPEED => speed,
        _ => quad[i],
    })
}

/// Contouring along a reference's path.
pub struct ContouringOcp {
    params: ContouringParams,
    model: Model,
    path: ArcPath,
    bounds: Bounds<NX, NU>,
    /// Progress of the last measured state, once located.
    theta0: Option<f64>,
}

impl ContouringOcp {
    /// Contouring along the path of `reference` with the limits of `quad`.
    #[must_use]
    pub fn new(
        params: ContouringParams,
        quad: &QuadParams,
        reference: &Trajectory,
        settings: OcpSettings,
    ) -> Self {
        let mut bounds = Bounds::of_quad(quad);
        bounds.x_lo[SPEED] = 0.0;
        bounds.x_hi[SPEED] = params.progress_speed_max;
        bounds.u_lo[INPUT_DIM] = -params.progress_accel_max;
        bounds.u_hi[INPUT_DIM] = params.progress_accel_max;
        Self {
            params,
            model: Model::new(quad, settings.dt_s),
            path: ArcPath::from_trajectory(reference),
            bounds,
            theta0: None,
        }
    }

    /// The quadrotor's part of an augmented state.
    fn quad_part(x: &[f64; NX]) -> State<f64> {
        std::array::from_fn(|i| x[i])
    }

    /// The progress states one step on: `v' = v + a Δt`, `θ' = θ + v' Δt`.
    fn progress_step(&self, x: &[f64; NX], accel: f64) -> (f64, f64) {
        let dt = self.model.dt;
        let speed = x[SPEED] + accel * dt;
        (x[THETA] + speed * dt, speed)
    }
}

impl Formulation<NX, NU> for ContouringOcp {
    fn name(&self) -> &'static str {
        "contouring"
    }

    fn begin_step(&mut self, time_s: f64, state: &State<f64>) -> [f64; NX] {
        let v = DVec3::new(state[V], state[V + 1], state[V + 2]);
        let (theta, speed) = self.path.locate(
            time_s,
            position_of(state),
            v,
            self.theta0,
            self.params.progress_speed_max,
        );
        self.theta0 = Some(theta);
        augmented(state, (theta, speed))
    }

    fn step(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX] {
        let quad_u = std::array::from_fn(|i| u[i]);
        let next = rk4(
            &self.model.plain,
            &Self::quad_part(x),
            &quad_u,
            self.model.dt,
        );
        augmented(&next, self.progress_step(x, u[INPUT_DIM]))
    }

    fn linearize(&self, x: &[f64; NX], u: &[f64; NU]) -> ([f64; NX], Mat<NX, NX>, Mat<NX, NU>) {
        let quad_u = std::array::from_fn(|i| u[i]);
        let (next, qa, qb) = quad_linearization(
            &self.model.dual,
            &Self::quad_part(x),
            &quad_u,
            self.model.dt,
        );
        let dt = self.model.dt;
        let mut a = [[0.0; NX]; NX];
        let mut b = [[0.0; NU]; NX];
        for i in 0..STATE_DIM {
            a[i][..STATE_DIM].copy_from_slice(&qa[i]);
            b[i][..INPUT_DIM].copy_from_slice(&qb[i]);
        }
        a[THETA][THETA] = 1.0;
        a[THETA][SPEED] = dt;
        b[THETA][INPUT_DIM] = dt * dt;
        a[SPEED][SPEED] = 1.0;
        b[SPEED][INPUT_DIM] = dt;
        (augmented(&next, self.progress_step(x, u[INPUT_DIM])), a, b)
    }

    fn state_cost(
        &self,
        _k: usize,
        x: &[f64; NX],
        hess: &mut Mat<NX, NX>,
        grad: &mut [f64; NX],
    ) -> f64 {
        let p = &self.params;
        let (on_path, t) = self.path.sample(x[THETA]);
        let e = DVec3::new(x[P], x[P + 1], x[P + 2]) - on_path;
        let lag = e.dot(t);
        let contour = e - lag * t;
        let (t, contour) = (t.to_array(), contour.to_array());
        for i in 0..3 {
            for j in 0..3 {
                let projector = f64::from(u8::from(i == j)) - t[i] * t[j];
                hess[P + i][P + j] += 2.0 * (p.lag * t[i] * t[j] + p.contour * projector);
            }
            // e_l depends on θ through −t·t = −1; e_c not at all (it is across the tangent).
            hess[P + i][THETA] -= 2.0 * p.lag * t[i];
            hess[THETA][P + i] -= 2.0 * p.lag * t[i];
            grad[P + i] += 2.0 * (p.lag * lag * t[i] + p.contour * contour[i]);
        }
        hess[THETA][THETA] += 2.0 * p.lag;
        grad[THETA] -= 2.0 * p.lag * lag;
        let mut rates = 0.0;
        for i in W..W + 3 {
            rates += x[i] * x[i];
            hess[i][i] += 2.0 * p.body_rate;
            grad[i] += 2.0 * p.body_rate * x[i];
        }
        grad[SPEED] -= p.progress;
        let contour_sq: f64 = contour.iter().map(|c| c * c).sum();
        p.lag * lag * lag + p.contour * contour_sq + p.body_rate * rates - p.progress * x[SPEED]
    }

    fn input_cost(&self, u: &[f64; NU], hess: &mut Mat<NU, NU>, grad: &mut [f64; NU]) -> f64 {
        let p = &self.params;
        let mut cost = 0.0;
        for i in 0..NU {
            let w = if i == INPUT_DIM {
                p.progress_accel
            } else {
                p.thrust_rate
            };
            hess[i][i] += 2.0 * w;
            grad[i] += 2.0 * w * u[i];
            cost += w * u[i] * u[i];
        }
        cost
    }

    fn bounds(&self) -> &Bounds<NX, NU> {
        &self.bounds
    }
}
