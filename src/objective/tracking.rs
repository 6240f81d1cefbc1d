//! The trajectory-tracking objective (paper eq. 9): the predicted states' errors to a
//! time-parameterised reference at the same times, plus an input-effort term.
//!
//! `J = Σ_{k<K} (‖x_k − x_ref(t + kΔt)‖²_Q + ‖u_k‖²_R) + ‖x_K − x_ref(t + KΔt)‖²_{Q_K}`, with the
//! attitude error measured on the quaternion as `1 − (q · q_ref)²` (`sin²` of half the rotation
//! angle between them: zero for `q` and `−q`, which are the same attitude). `Q_K = terminal · Q`.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::{IterationContext, Objective, Rollout};
use crate::model::{P, Q as QUAT, State, V, W};
use crate::reference::Trajectory;

/// Weights of the tracking cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingParams {
    /// Per m² of position error.
    pub position: f64,
    /// Per (m/s)² of velocity error.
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
            velocity: 2.0,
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
    fn state_cost(&self, x: &State<f32>, r: &RefPoint, scale: f32) -> f32 {
        let p = &self.params;
        let squared =
            |a: &[f32], b: &[f32]| -> f32 { a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum() };
        let e_p = squared(&x[P..P + 3], &r[0..3]);
        let e_v = squared(&x[V..V + 3], &r[3..6]);
        let dot: f32 = x[QUAT..QUAT + 4]
            .iter()
            .zip(&r[6..10])
            .map(|(a, b)| a * b)
            .sum();
        let e_q = 1.0 - dot * dot;
        let e_w = squared(&x[W..W + 3], &r[10..13]);
        scale
            * (p.position as f32 * e_p
                + p.velocity as f32 * e_v
                + p.attitude as f32 * e_q
                + p.body_rate as f32 * e_w)
    }
}

impl Objective for Tracking {
    fn name(&self) -> &'static str {
        "tracking"
    }

    fn begin_iteration(&mut self, ctx: &IterationContext<'_>) {
        self.at_steps.clear();
        for k in 0..=ctx.horizon {
            let x = self.reference.state_at(ctx.time_s + k as f64 * ctx.dt_s);
            self.at_steps.push(std::array::from_fn(|i| x[i] as f32));
        }
    }

    fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        let horizon = rollout.inputs.len();
        let r = self.params.input as f32;
        let mut cost = self.state_cost(&rollout.states[0], &self.at_steps[0], 1.0);
        for k in 1..=horizon {
            let u = &rollout.inputs[k - 1];
            cost += r * u.iter().map(|v| v * v).sum::<f32>();
            let scale = if k == horizon {
                self.params.terminal as f32
            } else {
                1.0
            };
            cost += self.state_cost(&rollout.states[k], &self.at_steps[k], scale);
        }
        f64::from(cost)
    }

    fn end_iteration(&mut self, _ctx: &IterationContext<'_>, _nominal: &Rollout<'_>) {}

    fn target_gate(&self) -> Option<usize> {
        None
    }

    fn wgsl(&self) -> Option<&'static str> {
        Some(include_str!("../../shaders/tracking.wgsl"))
    }

    fn gpu_params(&self, out: &mut Vec<f32>) {
        // The header of shaders/tracking.wgsl (TR_* offsets), then the reference points.
        let p = &self.params;
        let header = [
            (self.at_steps.len() - 1) as f64,
            p.position,
            p.velocity,
            p.attitude,
            p.body_rate,
            p.input,
            p.terminal,
            0.0,
        ];
        out.extend(header.map(|v| v as f32));
        for r in &self.at_steps {
            out.extend(r);
            out.extend([0.0; GPU_REF_WORDS - 13]);
        }
    }

    fn reference(&self) -> Option<&Trajectory> {
        Some(&self.reference)
    }
}
