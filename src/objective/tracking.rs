//! The trajectory-tracking objective (paper eq. 9): the predicted states' errors to a
//! time-parameterised reference at the same times, plus an input-effort term.
//!
//! `J = Σ_{k<K} (‖x_k − x_ref(t + kΔt)‖²_Q + ‖u_k‖²_R) + ‖x_K − x_ref(t + KΔt)‖²_{Q_K}`, with the
//! attitude error measured on the quaternion as `1 − (q · q_ref)²` (`sin²` of half the rotation
//! angle between them: zero for `q` and `−q`, which are the same attitude). `Q_K = terminal · Q`.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

use super::{LaneRollouts, Objective, Rollout, StepContext};
use crate::model::{Input, LANES, P, Q as QUAT, Real, State, V, W};
use crate::reference::Trajectory;

/// Weights of the tracking cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingParams {
    /// Per m² of position error.
    pub position: f64,
    /// Per (m/s)² of velocity error. 10: with 2, MPPI crashed on Split-S on seeds 1–3 and
    /// tracked the circle at 0.14–0.21 m RMSE (0.05–0.08 m at 10); the OCP tracks to 2–6 mm
    /// with either.
    pub velocity: f64,
    /// Per unit of `1 − (q · q_ref)²`.
    pub attitude: f64,
    /// Per (rad/s)² of body-rate error.
    pub body_rate: f64,
    /// `R`: per (N/s)² of rotor-thrust rate.
    pub input: f64,
    /// `Q_K = terminal · Q`.
    pub terminal: f64,
}

impl Default for TrackingParams {
    fn default() -> Self {
        Self {
            position: 200.0,
            velocity: 10.0,
            attitude: 20.0,
            body_rate: 0.05,
            input: 1e-5,
            terminal: 5.0,
        }
    }
}

/// One reference point in the cost's precision: `p, v, q, ω`.
type RefPoint = [f32; 13];

/// Words per reference point on the GPU (13 used, padded to a multiple of 4).
const GPU_REF_WORDS: usize = 16;

/// The parameters of the WGSL twin, `ObjectiveParams` of `shaders/tracking.wgsl` field for field
/// (`mppi::gpu`'s layout test compares the two); the reference points follow in the words.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct TrackingBlock {
    /// Horizon steps K (the reference has K + 1 points).
    pub(crate) horizon: u32,
    /// [`TrackingParams::position`].
    pub(crate) position: f32,
    /// [`TrackingParams::velocity`].
    pub(crate) velocity: f32,
    /// [`TrackingParams::attitude`].
    pub(crate) attitude: f32,
    /// [`TrackingParams::body_rate`].
    pub(crate) body_rate: f32,
    /// [`TrackingParams::input`].
    pub(crate) input: f32,
    /// [`TrackingParams::terminal`].
    pub(crate) terminal: f32,
    /// Padding to a multiple of 16 bytes.
    pub(crate) _pad0: u32,
}

/// The tracking objective over a shared reference.
#[derive(Clone, Debug)]
pub struct Tracking {
    params: TrackingParams,
    reference: Arc<Trajectory>,
    /// The reference at `t + kΔt`, `k = 0..=K`, for this iteration.
    at_steps: Vec<RefPoint>,
}

impl Tracking {
    /// Tracking `reference` (its time 0 is the race start).
    #[must_use]
    pub fn new(params: TrackingParams, reference: Arc<Trajectory>) -> Self {
        Self {
            params,
            reference,
            at_steps: Vec::new(),
        }
    }

    /// The cost of state `x` against reference point `r` with the weight scale `scale`
    /// (1 for stages, `terminal` for the last state), in `f32` like the WGSL twin.
    #[inline(always)]
    fn state_cost<S: Real>(&self, x: &State<S>, r: &RefPoint, scale: f32) -> S {
        let p = &self.params;
        let c = |v: f32| S::cst(f64::from(v));
        let squared = |at: usize, from: usize| {
            let e = |i: usize| x[at + i] - c(r[from + i]);
            e(0) * e(0) + e(1) * e(1) + e(2) * e(2)
        };
        let (e_p, e_v, e_w) = (squared(P, 0), squared(V, 3), squared(W, 10));
        let q = |i: usize| x[QUAT + i] * c(r[6 + i]);
        let dot = q(0) + q(1) + q(2) + q(3);
        let e_q = c(1.0) - dot * dot;
        let w = |v: f64| c(v as f32);
        c(scale)
            * (w(p.position) * e_p
                + w(p.velocity) * e_v
                + w(p.attitude) * e_q
                + w(p.body_rate) * e_w)
    }

    /// The cost of the rollout of `inputs` through `states`, for one rollout (`f32`) or for
    /// `LANES` of them at once (`Lanes`).
    #[inline(always)]
    fn rollout_cost<S: Real>(&self, states: &[State<S>], inputs: &[Input<S>]) -> S {
        let horizon = inputs.len();
        let r = S::cst(f64::from(self.params.input as f32));
        let mut cost = self.state_cost(&states[0], &self.at_steps[0], 1.0);
        for k in 1..=horizon {
            let u = &inputs[k - 1];
            cost = cost + r * (u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3]);
            let scale = if k == horizon {
                self.params.terminal as f32
            } else {
                1.0
            };
            cost = cost + self.state_cost(&states[k], &self.at_steps[k], scale);
        }
        cost
    }
}

impl Objective for Tracking {
    fn name(&self) -> &'static str {
        "tracking"
    }

    fn begin_step(&mut self, ctx: &StepContext<'_>) {
        self.at_steps.clear();
        for k in 0..=ctx.grid.horizon {
            let x = self.reference.state_at(ctx.time_s + ctx.grid.start_s(k));
            self.at_steps.push(std::array::from_fn(|i| x[i] as f32));
        }
    }

    fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        f64::from(self.rollout_cost(rollout.states, rollout.inputs))
    }

    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> [f64; LANES] {
        let cost = self.rollout_cost(rollouts.states, rollouts.inputs);
        cost.to_array().map(f64::from)
    }

    fn wgsl(&self) -> Option<&'static str> {
        Some(include_str!("../../shaders/tracking.wgsl"))
    }

    fn gpu_params(&self, block: &mut Vec<u8>, words: &mut Vec<f32>) {
        // The twin's block, then the reference points.
        let p = &self.params;
        block.extend_from_slice(bytemuck::bytes_of(&TrackingBlock {
            horizon: (self.at_steps.len() - 1) as u32,
            position: p.position as f32,
            velocity: p.velocity as f32,
            attitude: p.attitude as f32,
            body_rate: p.body_rate as f32,
            input: p.input as f32,
            terminal: p.terminal as f32,
            _pad0: 0,
        }));
        for r in &self.at_steps {
            words.extend(r);
            words.extend([0.0; GPU_REF_WORDS - 13]);
        }
    }

    fn reference(&self) -> Option<&Trajectory> {
        Some(&self.reference)
    }

    fn feedforward(&self, t0_s: f64, t1_s: f64) -> Option<Input<f32>> {
        // Sampling starts from the reference's own inputs where MPPI has no plan yet: its
        // aggressive manoeuvres (45 N/s of differential thrust rate in the first 0.1 s of the
        // circle) lie many noise σ from the zero rates it would otherwise start from.
        Some(self.reference.mean_input(t0_s, t1_s).map(|u| u as f32))
    }
}
