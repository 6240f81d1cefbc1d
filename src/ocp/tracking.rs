//! The tracking cost of paper eq. 9 for the NMPC, with the weights of the MPPI objective
//! ([`TrackingParams`]): Gauss–Newton on the residuals `p − p_ref`, `v − v_ref`, `ω − ω_ref`
//! and `q − s q_ref` (`s = ±1`, the sign nearer `q`). For unit quaternions
//! `‖q − s q_ref‖² = 2 (1 − |q·q_ref|)`, which agrees with MPPI's `1 − (q·q_ref)²` to second
//! order around the reference, so both optimise the same cost near it.

use std::sync::Arc;

use super::qp::Mat;
use super::{Bounds, Formulation, Model, OcpSettings, quad_linearization};
use crate::model::{INPUT_DIM, P, Q, QuadParams, STATE_DIM, State, V, W, rk4};
use crate::objective::TrackingParams;
use crate::reference::Trajectory;

/// Tracking a reference trajectory: the augmented state is the quadrotor's own.
pub struct TrackingOcp {
    params: TrackingParams,
    model: Model,
    reference: Arc<Trajectory>,
    bounds: Bounds<STATE_DIM, INPUT_DIM>,
    /// The reference at `t + kΔt`, `k = 0..=K`, for this step.
    at_steps: Vec<State<f64>>,
    horizon: usize,
}

impl TrackingOcp {
    /// Tracking `reference` (its time 0 is the race start) with the limits of `quad`.
    #[must_use]
    pub fn new(
        params: TrackingParams,
        quad: &QuadParams,
        reference: Arc<Trajectory>,
        settings: OcpSettings,
    ) -> Self {
        Self {
            params,
            model: Model::new(quad, settings.dt_s),
            reference,
            bounds: Bounds::of_quad(quad),
            at_steps: Vec::new(),
            horizon: settings.horizon,
        }
    }
}

impl Formulation<STATE_DIM, INPUT_DIM> for TrackingOcp {
    fn name(&self) -> &'static str {
        "tracking"
    }

    fn begin_step(&mut self, time_s: f64, state: &State<f64>) -> State<f64> {
        self.at_steps = (0..=self.horizon)
            .map(|k| self.reference.state_at(time_s + k as f64 * self.model.dt))
            .collect();
        *state
    }

    fn step(&self, x: &State<f64>, u: &[f64; INPUT_DIM]) -> State<f64> {
        rk4(&self.model.plain, x, u, self.model.dt)
    }

    fn linearize(
        &self,
        x: &State<f64>,
        u: &[f64; INPUT_DIM],
    ) -> (
        State<f64>,
        Mat<STATE_DIM, STATE_DIM>,
        Mat<STATE_DIM, INPUT_DIM>,
    ) {
        quad_linearization(&self.model.dual, x, u, self.model.dt)
    }

    fn state_cost(
        &self,
        k: usize,
        x: &State<f64>,
        hess: &mut Mat<STATE_DIM, STATE_DIM>,
        grad: &mut State<f64>,
    ) -> f64 {
        let p = &self.params;
        let r = &self.at_steps[k];
        let scale = if k == self.horizon { p.terminal } else { 1.0 };
        let dot: f64 = (0..4).map(|i| x[Q + i] * r[Q + i]).sum();
        let sign = if dot < 0.0 { -1.0 } else { 1.0 };
        let mut cost = 0.0;
        let mut term = |offset: usize, len: usize, weight: f64, sign: f64| {
            for i in offset..offset + len {
                let e = x[i] - sign * r[i];
                let w = scale * weight;
                cost += w * e * e;
                hess[i][i] += 2.0 * w;
                grad[i] += 2.0 * w * e;
            }
        };
        term(P, 3, p.position, 1.0);
        term(V, 3, p.velocity, 1.0);
        term(Q, 4, p.attitude, sign);
        term(W, 3, p.body_rate, 1.0);
        cost
    }

    fn input_cost(
        &self,
        u: &[f64; INPUT_DIM],
        hess: &mut Mat<INPUT_DIM, INPUT_DIM>,
        grad: &mut [f64; INPUT_DIM],
    ) -> f64 {
        let w = self.params.input;
        for i in 0..INPUT_DIM {
            hess[i][i] += 2.0 * w;
            grad[i] += 2.0 * w * u[i];
        }
        w * u.iter().map(|v| v * v).sum::<f64>()
    }

    fn bounds(&self) -> &Bounds<STATE_DIM, INPUT_DIM> {
        &self.bounds
    }
}
