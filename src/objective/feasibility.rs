//! Costs shared by every objective: states the model allows but a race does not.
//!
//! Body rates beyond the limit, flying near or into the ground, and crossing any nearby gate's
//! solid frame. Thrust and thrust-rate limits need no cost: the model saturates them and MPPI
//! averages the inputs that acted.

use bytemuck::{Pod, Zeroable};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::model::{LANES, Lanes, QuadParams, Real, State, W, dot, lane_point, lane_position};
use crate::track::{Crossing, GateFrame, LaneFrame};

/// The parameters of the WGSL twin, `FeasibilityParams` of `shaders/feasibility.wgsl` field for
/// field (`mppi::gpu`'s layout test compares the two); the nearby frames follow in the words.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct FeasibilityBlock {
    /// Body-rate limit, rad/s.
    pub(crate) rate_max: f32,
    /// [`FeasibilityParams::body_rate_weight`].
    pub(crate) rate_weight: f32,
    /// [`FeasibilityParams::ground_margin_m`].
    pub(crate) ground_margin: f32,
    /// [`FeasibilityParams::ground_weight`].
    pub(crate) ground_weight: f32,
    /// [`FeasibilityParams::crash_penalty`].
    pub(crate) crash_penalty: f32,
    /// Frames in the words.
    pub(crate) nearby: u32,
    /// Padding to a multiple of 16 bytes.
    pub(crate) _pad0: u32,
    /// Padding.
    pub(crate) _pad1: u32,
}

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
    /// The frames in SIMD lanes.
    lane_frames: Vec<LaneFrame>,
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
            lane_frames: frames.iter().map(LaneFrame::new).collect(),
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

    /// Appends this iteration's parameters of the WGSL twin (`shaders/feasibility.wgsl`): its
    /// [`FeasibilityBlock`] to `block`, the nearby gates' frames to `words`.
    pub fn gpu_params(&self, block: &mut Vec<u8>, words: &mut Vec<f32>) {
        let p = &self.params;
        block.extend_from_slice(bytemuck::bytes_of(&FeasibilityBlock {
            rate_max: self.body_rate_max as f32,
            rate_weight: p.body_rate_weight as f32,
            ground_margin: p.ground_margin_m as f32,
            ground_weight: p.ground_weight as f32,
            crash_penalty: p.crash_penalty as f32,
            nearby: self.nearby.len() as u32,
            _pad0: 0,
            _pad1: 0,
        }));
        for &g in &self.nearby {
            self.frames[g].push_gpu_words(words);
        }
    }

    /// The feasibility costs of `LANES` rollouts at once (lane `l` of `states[k]` is step `k`
    /// of rollout `l`): the smooth terms in SIMD lanes, the frame test one lane at a time
    /// where a path changes side of a gate's plane.
    #[must_use]
    pub fn lane_costs(&self, states: &[State<Lanes>]) -> [f64; LANES] {
        let p = &self.params;
        let splat = |v: f64| Lanes::splat(v as f32);
        let zero = Lanes::splat(0.0);
        let (rate_max, rate_weight) = (splat(self.body_rate_max), splat(p.body_rate_weight));
        let (margin, ground_weight) = (splat(p.ground_margin_m), splat(p.ground_weight));
        let mut cost = zero;
        let mut crashed = 0u32;
        let (mut lo, mut hi) = (lane_position(&states[0]), lane_position(&states[0]));
        for s in &states[1..] {
            for &rate in &s[W..W + 3] {
                let excess = (rate.abs() - rate_max).max(zero);
                cost = cost + rate_weight * excess * excess;
            }
            let b = lane_position(s);
            for i in 0..3 {
                (lo[i], hi[i]) = (lo[i].min(b[i]), hi[i].max(b[i]));
            }
            let below = (margin - b[2]).max(zero);
            cost = cost + ground_weight * below * below;
            crashed |= b[2].lt(zero).bits();
        }
        // Gate by gate, carrying each point's signed distance to the next segment: the full
        // crossing test runs only where a path changes side of a gate's plane. A path inside
        // its bounding box cannot touch a frame whose bounding sphere misses that box.
        for &g in &self.nearby {
            let (frame, lanes) = (&self.frames[g], &self.lane_frames[g]);
            let center = frame.center.to_array().map(splat);
            let gap: [Lanes; 3] =
                std::array::from_fn(|i| center[i].max(lo[i]).min(hi[i]) - center[i]);
            let reach = splat(frame.outer_radius2());
            let near = dot(&gap, &gap).le(reach).bits();
            if near & !crashed == 0 {
                continue;
            }
            let mut a = lane_position(&states[0]);
            let mut sa = lanes.signed_distance(&a);
            for s in &states[1..] {
                let b = lane_position(s);
                let sb = lanes.signed_distance(&b);
                let crossed = (sa.lt(zero).bits() ^ sb.lt(zero).bits()) & near & !crashed;
                for l in (0..LANES).filter(|&l| crossed >> l & 1 == 1) {
                    let (pa, pb) = (lane_point(&a, l), lane_point(&b, l));
                    let (sa, sb) = (f64::from(sa.lane(l)), f64::from(sb.lane(l)));
                    if frame.classify_signed(pa, pb, sa, sb) == Crossing::Frame {
                        crashed |= 1 << l;
                    }
                }
                (a, sa) = (b, sb);
            }
        }
        let cost = cost.to_array();
        std::array::from_fn(|l| {
            let crash = if crashed >> l & 1 == 1 {
                p.crash_penalty
            } else {
                0.0
            };
            f64::from(cost[l]) + crash
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{P, STATE_DIM};
    use crate::objective::{PackedRollouts, Rollout};
    use crate::track::Gate;

    /// The costs of rollouts along +x at height `z` and lateral offset `y`, from `x0` in steps
    /// of `step`, with roll rate `rate`, lane `l` flying `rollouts[l % rollouts.len()]` (so
    /// the test reads the same for any lane width).
    fn costs_of(f: &Feasibility, rollouts: &[(f32, f32, f32, f32, f32)]) -> [f64; LANES] {
        let states: Vec<Vec<State<f32>>> = (0..LANES)
            .map(|l| {
                let (x0, step, y, z, rate) = rollouts[l % rollouts.len()];
                (0..6)
                    .map(|k| {
                        let mut s = [0.0; STATE_DIM];
                        s[P..P + 3].copy_from_slice(&[x0 + step * k as f32, y, z]);
                        s[W] = rate;
                        s
                    })
                    .collect()
            })
            .collect();
        let packed = PackedRollouts::pack(&std::array::from_fn(|l| Rollout {
            states: &states[l],
            inputs: &[],
            aux: &[],
        }));
        f.lane_costs(packed.view().states)
    }

    #[test]
    fn crashes_and_limits_are_charged_lane_by_lane() {
        let quad = QuadParams::default();
        let gate = GateFrame::new(&Gate::new([0.0, 0.0, 2.0], 1.5));
        let mut f = Feasibility::new(FeasibilityParams::default(), &quad, vec![gate]);
        f.prepare(DVec3::new(-1.0, 0.0, 2.0), 10.0);
        let crash = FeasibilityParams::default().crash_penalty;
        // Through the opening; through the frame; beside it; into the ground; skimming the
        // ground; spinning beyond the body-rate limit; backwards through the frame; hovering.
        let rollouts = [
            (-1.0, 0.5, 0.0, 2.0, 0.0),
            (-1.0, 0.5, 0.85, 2.0, 0.0),
            (-1.0, 0.5, 3.0, 2.0, 0.0),
            (-1.0, 0.5, 5.0, -0.1, 0.0),
            (-1.0, 0.5, 5.0, 0.1, 0.0),
            (-1.0, 0.5, 5.0, 2.0, 12.0),
            (1.0, -0.5, 0.0, 2.9, 0.0),
            (-3.0, 0.0, 0.0, 2.0, 0.0),
        ];
        let costs = costs_of(&f, &rollouts);
        let expected = [
            Some(0.0),
            None,
            Some(0.0),
            None,
            Some(5.0 * 200.0 * 0.2f64.powi(2)),
            Some(5.0 * 10.0 * 2.0f64.powi(2)),
            None,
            Some(0.0),
        ];
        for (l, (cost, expected)) in costs.iter().zip(expected).enumerate() {
            match expected {
                Some(e) => assert!((cost - e).abs() < 1e-3, "lane {l}: {cost} vs {e}"),
                None => assert!(*cost >= crash, "lane {l} crashed: {cost}"),
            }
            // The same rollout in every lane costs the same: no lane leaks into another.
            let alone = costs_of(&f, &rollouts[l..=l])[0];
            assert!(
                (cost - alone).abs() < 1e-9,
                "lane {l}: {cost} vs {alone} alone"
            );
        }
    }
}
