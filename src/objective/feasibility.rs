//! Costs shared by every objective: states the model allows but a race does not.
//!
//! Body rates beyond the limit, flying near or into the ground, and crossing any nearby gate's
//! solid frame. Thrust and thrust-rate limits need no cost: the model saturates them and MPPI
//! averages the inputs that acted.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::Rollout;
use crate::model::{QuadParams, W};
use crate::track::{Crossing, GateFrame};

/// Weights of the feasibility costs (in the objective's cost units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeasibilityParams {
    /// Cost per (rad/s)² of body rate beyond the limit, per step.
    pub body_rate_weight: f64,
    /// Height below which the ground cost starts, m.
    pub ground_margin_m: f64,
    /// Cost per m² below the ground margin, per step.
    pub ground_weight: f64,
    /// Cost of a rollout that hits the ground or a gate frame.
    pub crash_penalty: f64,
}

impl Default for FeasibilityParams {
    fn default() -> Self {
        Self {
            body_rate_weight: 10.0,
            ground_margin_m: 0.3,
            ground_weight: 200.0,
            crash_penalty: 1.0e4,
        }
    }
}

/// The feasibility cost, with the gates near the quadrotor selected once per iteration.
#[derive(Clone, Debug)]
pub struct Feasibility {
    params: FeasibilityParams,
    body_rate_max: f64,
    frames: Vec<GateFrame>,
    /// Indices of the gates a rollout of this iteration can reach.
    nearby: Vec<usize>,
}

impl Feasibility {
    /// Feasibility costs for `quad` racing through `frames`.
    #[must_use]
    pub fn new(params: FeasibilityParams, quad: &QuadParams, frames: Vec<GateFrame>) -> Self {
        Self {
            params,
            body_rate_max: quad.body_rate_max_rad_s,
            frames,
            nearby: Vec::new(),
        }
    }

    /// Selects the gates within `reach_m` of `position` for this iteration's frame checks.
    pub fn prepare(&mut self, position: DVec3, reach_m: f64) {
        self.nearby.clear();
        for (i, f) in self.frames.iter().enumerate() {
            if f.center.distance(position) <= reach_m + f.outer_radius2().sqrt() {
                self.nearby.push(i);
            }
        }
    }

    /// Appends this iteration's parameters of the WGSL twin (`shaders/feasibility.wgsl`).
    pub fn gpu_params(&self, out: &mut Vec<f32>) {
        let p = &self.params;
        out.extend(
            [
                self.body_rate_max,
                p.body_rate_weight,
                p.ground_margin_m,
                p.ground_weight,
                p.crash_penalty,
                self.nearby.len() as f64,
                0.0,
                0.0,
            ]
            .map(|v| v as f32),
        );
        for &g in &self.nearby {
            self.frames[g].push_gpu_words(out);
        }
    }

    /// The feasibility cost of one rollout.
    #[must_use]
    pub fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        let p = &self.params;
        let mut cost = 0.0;
        let mut crashed = false;
        let (mut lo, mut hi) = (rollout.position(0), rollout.position(0));
        for (k, s) in rollout.states.iter().enumerate().skip(1) {
            for &rate in &s[W..W + 3] {
                let excess = (f64::from(rate).abs() - self.body_rate_max).max(0.0);
                cost += p.body_rate_weight * excess * excess;
            }
            let b = rollout.position(k);
            (lo, hi) = (lo.min(b), hi.max(b));
            let below = (p.ground_margin_m - b.z).max(0.0);
            cost += p.ground_weight * below * below;
            crashed |= b.z < 0.0;
        }
        // Gate by gate, carrying each point's signed distance to the next segment: the full
        // crossing test runs only where the path changes side of a gate's plane. A path inside
        // its bounding box cannot touch a frame whose bounding sphere misses that box.
        for &g in &self.nearby {
            let frame = &self.frames[g];
            if frame.center.clamp(lo, hi).distance_squared(frame.center) > frame.outer_radius2() {
                continue;
            }
            let mut a = rollout.position(0);
            let mut sa = frame.signed_distance(a);
            for k in 1..rollout.states.len() {
                let b = rollout.position(k);
                let sb = frame.signed_distance(b);
                if (sa < 0.0) != (sb < 0.0) {
                    crashed |= frame.classify_signed(a, b, sa, sb) == Crossing::Frame;
                }
                (a, sa) = (b, sb);
            }
        }
        if crashed {
            cost + p.crash_penalty
        } else {
            cost
        }
    }
}
