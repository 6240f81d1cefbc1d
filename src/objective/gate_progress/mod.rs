//! The reference-free gate-progress objective (paper eqs. 7–8).
//!
//! Each step of a rollout is charged the change of its distance to its target gate (squared, as
//! in the paper, or linear and scaled — the default), so moving toward the gate is negative cost.
//! A predicted state that flies through its target gate switches that rollout's target to the
//! next gate — with the paper's temporal rule (off by default since 2026-12-22), only if the
//! previous control step's nominal trajectory was still in front of the gate at the
//! corresponding step, which keeps the predicted crossing time from chattering between steps;
//! every MPPI iteration of a step checks against that same plan.
//!
//! Beyond the paper, and each switchable: a pass through the opening is rewarded, fully within
//! the free radius the references are planned with and less the further out beyond it (this is
//! what the waypoint-distance metric measures); crossing the target gate's
//! plane beside its opening, or its opening the wrong way, is charged like a miss; progress for
//! states behind the target gate is measured around its frame; and `Q_near` can act on the
//! lateral offset from the gate's axis with a weight fading to zero at the threshold, so that
//! entering the near zone or passing the gate is never more expensive than waiting in front of it;
//! and the horizon's last state is charged its point-mass cost-to-go through the next gates (on
//! by default), or, the older form, its time-to-go to its target alone (off by default). A race
//! that ends ([`GateProgress::with_finish`]) charges a rollout that passes its last gate the time
//! it does so, and nothing after.
//!
//! This file holds the objective and its CPU costs; `params` its parameters; `cost_to_go` the
//! cost-to-go through the next gates; `time_to_go` the one-gate time-to-go; `tests` its tests. Its WGSL twin is
//! `shaders/gate_progress.wgsl`, fed [`GateProgressBlock`].

mod cost_to_go;
mod params;
mod time_to_go;

pub use params::{GateProgressParams, ProgressMeasure, QNearMode, RaceEnd, TemporalRule};

use bytemuck::{Pod, Zeroable};
use glam::DVec3;

use super::point_mass::GatePlan;
use super::{LaneRollouts, Objective, PackedRollouts, Rollout, StepContext};
use crate::model::{
    LANES, LaneMask, LanePoint, Lanes, Real, State, V, dot, lane_bits, lane_point, lane_position,
    position_of, splat_point,
};
use crate::track::{Crossing, GateFrame, LaneFrame};

/// How far outside a gate's frame the detour of [`GateProgressParams::detour_behind`] goes, m.
const DETOUR_CLEARANCE_M: f64 = 0.3;

/// The gate-progress objective with its gate bookkeeping.
#[derive(Clone, Debug)]
pub struct GateProgress {
    params: GateProgressParams,
    frames: Vec<GateFrame>,
    /// The frames in SIMD lanes, for [`GateProgress::evaluate_lanes`].
    lane_frames: Vec<LaneFrame>,
    /// Gates passed so far by the real quadrotor; the target is `passed % gates`.
    passed: usize,
    last_position: Option<DVec3>,
    /// What a switch from each gate to the next charges ([`GateProgress::handover`]).
    handovers: Vec<f64>,
    /// Previous nominal trajectory: its start time and positions at its steps.
    previous: Option<(f64, Vec<DVec3>)>,
    /// The previous nominal's positions at this iteration's step times (empty: no rule).
    previous_at_steps: Vec<DVec3>,
    /// The point mass's racing line through the gates, for the cost-to-go (none: off).
    plan: Option<GatePlan>,
    /// The line through the race's last gates (none: a race without end).
    finish: Option<cost_to_go::Finish>,
    /// The cost-to-go's rows for the race's target ([`cost_to_go`]).
    ctg_table: Vec<[f32; 4]>,
    /// The time of each prediction step's start, s, as `f32` (the last: the horizon's end): a
    /// rollout that finishes the race is charged when it does.
    step_times: Vec<f32>,
}

impl GateProgress {
    /// The objective for a race through `frames`.
    #[must_use]
    pub fn new(params: GateProgressParams, frames: Vec<GateFrame>) -> Self {
        let mut objective = Self {
            params,
            lane_frames: frames.iter().map(LaneFrame::new).collect(),
            frames,
            handovers: Vec::new(),
            passed: 0,
            last_position: None,
            previous: None,
            previous_at_steps: Vec::new(),
            plan: None,
            finish: None,
            ctg_table: Vec::new(),
            step_times: Vec::new(),
        };
        objective.handovers = (0..objective.frames.len())
            .map(|i| objective.handover(i))
            .collect();
        objective.plan = cost_to_go::plan(&objective.params, &objective.frames);
        objective.update_table();
        objective
    }

    /// The same objective for a race that ends at its `gates`-th pass (laps × gates): the
    /// cost-to-go stops at the finish (`cost_to_go::Finish`).
    #[must_use]
    pub fn with_finish(mut self, gates: usize) -> Self {
        self.finish = self
            .plan
            .as_ref()
            .filter(|_| self.params.race_end == RaceEnd::Finish)
            .map(|lap| cost_to_go::Finish::new(&self.params, lap, gates));
        self.update_table();
        self
    }

    /// The cost-to-go's table for the race's target.
    fn update_table(&mut self) {
        self.ctg_table = self.cost_to_go_table();
    }

    /// What a rollout's step is charged, beyond its progress, when its target switches from
    /// gate `i` to the next: the step's cost is `P_next(b) − P_i(a) + handover(i)`, with
    /// `handover(i) = P_i(c⁺) − P_next(c)` at gate `i`'s centre `c` (`c⁺` just behind it), the
    /// per-step accounting of a pass through the very centre. Measured at the step's end
    /// behind the gate instead (until 00a06b9), the handover rewarded passing off-centre (by
    /// the progress weight per metre: behind the gate `P_i` leads around the frame) and far from
    /// the next gate, whatever the line to it; as a constant it leaves where a pass goes through
    /// the opening to the pass reward and to the progress beyond, and each step needs one
    /// potential. With the time-to-go on, the handover also takes off the time-to-go to the next
    /// gate from gate `i`'s centre, flown through at the handover speed: a switch then charges
    /// only for arriving worse placed than that for the next gate.
    fn handover(&self, i: usize) -> f64 {
        let frame = &self.frames[i];
        let next = &self.lane_frames[(i + 1) % self.frames.len()];
        // Just behind the centre the way around the frame goes out to its edge and back in
        // (`LaneFrame::distance_from_front` there; a test holds the two together).
        let behind = if self.params.detour_behind {
            2.0 * (frame.half_w + frame.border + DETOUR_CLEARANCE_M)
        } else {
            0.0
        };
        let centre = splat_point(frame.center);
        let progress = f64::from(self.potential_of(Lanes::splat(behind as f32)).lane(0))
            - f64::from(self.potential(next, &centre).lane(0));
        // The time-to-go's share: from the centre, flown through along the normal at the
        // handover speed, the time to the next gate is what the switch takes off.
        let through = splat_point(frame.normal * self.params.time_handover_speed_m_s);
        let time = f64::from(self.time_to_go(next, &centre, &through).lane(0));
        progress - self.params.time_weight * time
    }

    /// The same objective for a race that has already passed `passed` gates.
    #[must_use]
    pub fn with_passed(mut self, passed: usize) -> Self {
        self.passed = passed;
        self.update_table();
        self
    }

    fn frame(&self, passes: usize) -> &GateFrame {
        &self.frames[passes % self.frames.len()]
    }

    /// The potential whose decrease is progress: (squared, as in paper eq. 7, or scaled) distance
    /// to the gate centre, or, with `detour_behind`, along the way around the frame for states
    /// behind the gate.
    #[inline(always)]
    fn potential(&self, frame: &LaneFrame, p: &LanePoint) -> Lanes {
        let distance = if self.params.detour_behind {
            frame.distance_from_front(p, DETOUR_CLEARANCE_M as f32)
        } else {
            let d = frame.offset(p);
            dot(&d, &d).sqrt()
        };
        self.potential_of(distance)
    }

    /// The potential of a progress distance.
    #[inline(always)]
    fn potential_of(&self, distance: Lanes) -> Lanes {
        match self.params.progress {
            ProgressMeasure::Squared => distance * distance,
            ProgressMeasure::Linear => {
                Lanes::splat(self.params.linear_progress_weight as f32) * distance
            }
        }
    }

    #[inline(always)]
    fn near_cost(&self, frame: &LaneFrame, p: &LanePoint) -> Lanes {
        let zero = Lanes::splat(0.0);
        if self.params.q_near == 0.0 {
            return zero;
        }
        let q = Lanes::splat(self.params.q_near as f32);
        let r = self.params.near_threshold_m as f32;
        let r2 = Lanes::splat(r * r);
        let d = frame.offset(p);
        let d2 = dot(&d, &d);
        let within = d2.lt(r2);
        if within.bits() == 0 {
            return zero;
        }
        let cost = match self.params.q_near_mode {
            QNearMode::Distance => q * d2,
            QNearMode::Lateral => {
                // Only in front of the gate, fading to zero at the threshold.
                let axial = frame.axial(&d);
                let lateral2 = d2 - axial * axial;
                let faded = q * (Lanes::splat(1.0) - d2 * Lanes::splat(1.0 / (r * r))) * lateral2;
                Lanes::select(axial.lt(zero), faded, zero)
            }
        };
        Lanes::select(within, cost, zero)
    }

    /// `f` of each lane's own target gate, `ahead[l]` gates past the race's: one evaluation
    /// when every lane flies to the same gate (nearly always), else one per target, blended.
    #[inline(always)]
    fn per_target<const N: usize>(
        &self,
        ahead: &[usize; LANES],
        f: impl Fn(&LaneFrame) -> [Lanes; N],
    ) -> [Lanes; N] {
        let frame = |j: usize| &self.lane_frames[(self.passed + j) % self.frames.len()];
        let lo = ahead.iter().copied().fold(usize::MAX, usize::min);
        let hi = ahead.iter().copied().fold(0, usize::max);
        let mut out = f(frame(lo));
        for j in lo + 1..=hi {
            let bits = lane_bits(|l| ahead[l] == j);
            if bits != 0 {
                let mask = LaneMask::from_bits(bits);
                let v = f(frame(j));
                for (o, v) in out.iter_mut().zip(v) {
                    *o = Lanes::select(mask, v, *o);
                }
            }
        }
        out
    }

    /// The cost of a rollout and the number of gates it passes (with its target switches):
    /// [`GateProgress::evaluate_lanes`] of the rollout in every lane.
    #[must_use]
    pub fn evaluate(&self, rollout: &Rollout<'_>) -> (f64, usize) {
        let (costs, passes) = self.evaluate_lanes(PackedRollouts::splat(rollout).view().states);
        (costs[0], passes[0])
    }

    /// The costs of `LANES` rollouts at once (lane `l` of `states[k]` is step `k` of rollout
    /// `l`) and the number of gates each passes. The smooth terms run in SIMD lanes; the few
    /// steps that change side of a lane's target plane are classified one lane at a time.
    #[must_use]
    pub fn evaluate_lanes(&self, states: &[State<Lanes>]) -> ([f64; LANES], [usize; LANES]) {
        let zero = Lanes::splat(0.0);
        // Lanes that have passed the race's last gate: nothing after it is charged.
        let left = self.passes_left();
        let finished =
            |ahead: &[usize; LANES]| LaneMask::from_bits(lane_bits(|l| ahead[l] >= left));
        // Each lane's target, as gates beyond the race's; pass rewards and miss penalties.
        let mut ahead = [0usize; LANES];
        let mut events = [0f64; LANES];
        // A lane that finishes within the horizon is charged the time it finishes before the
        // horizon's end (negative) in place of the cost-to-go: continuous with a rollout that
        // reaches the finish just at the end.
        let finish_s = |k: usize, sa: f64, sb: f64| match self.step_times.as_slice() {
            [.., end] => {
                let (t0, t1) = (self.step_times[k - 1], self.step_times[k]);
                let at = f64::from(t0) + sa / (sa - sb) * f64::from(t1 - t0);
                self.params.cost_to_go_weight * (at - f64::from(*end))
            }
            _ => 0.0,
        };
        let mut cost = zero;
        let mut a = lane_position(&states[0]);
        // Carried from one step to the next: the point's signed distance and potential.
        let [mut sa, mut potential_a] =
            self.per_target(&ahead, |f| [f.signed_distance(&a), self.potential(f, &a)]);
        let mut done = finished(&ahead);
        for (k, state) in states.iter().enumerate().skip(1) {
            let b = lane_position(state);
            // Toward each lane's target before the step; redone below if a lane switches.
            let [mut sb, mut potential_b, near_a] = self.per_target(&ahead, |f| {
                [
                    f.signed_distance(&b),
                    self.potential(f, &b),
                    self.near_cost(f, &a),
                ]
            });
            let crossed = (sa.lt(zero).bits() ^ sb.lt(zero).bits()) & !done.bits();
            let mut switched = false;
            for l in (0..LANES).filter(|&l| crossed >> l & 1 == 1) {
                let gate = (self.passed + ahead[l]) % self.frames.len();
                let frame = &self.frames[gate];
                let (pa, pb) = (lane_point(&a, l), lane_point(&b, l));
                let (sa, sb) = (f64::from(sa.lane(l)), f64::from(sb.lane(l)));
                match frame.classify_signed(pa, pb, sa, sb) {
                    Crossing::Through { offset_m, .. } => {
                        // Measured from the opening's corner: every pass lowers the cost, so
                        // waiting in front of a gate never beats flying through; passes within
                        // the free radius (held inside the opening) alike, and the most.
                        let free2 = self.params.center_free_radius_m.powi(2);
                        let offset2 = (offset_m * offset_m).max(free2.min(frame.corner_radius2()));
                        events[l] += self.params.center_weight * (offset2 - frame.corner_radius2());
                        if self.registers(frame, k) {
                            ahead[l] += 1;
                            events[l] += self.handovers[gate];
                            switched = true;
                            if ahead[l] >= left {
                                events[l] += finish_s(k, sa, sb);
                            }
                        }
                    }
                    Crossing::Beside { offset_m } if offset_m <= self.params.miss_radius_m => {
                        events[l] += self.params.miss_penalty;
                    }
                    Crossing::WrongWay => events[l] += self.params.miss_penalty,
                    Crossing::Beside { .. } | Crossing::Clear | Crossing::Frame => {}
                }
            }
            if switched {
                // The switched lanes measure toward their new target from here on.
                [sb, potential_b] =
                    self.per_target(&ahead, |f| [f.signed_distance(&b), self.potential(f, &b)]);
            }
            // Masked term by term: unmasked, the sum rounds as it did before the finish.
            cost = cost
                + Lanes::select(done, zero, potential_b - potential_a)
                + Lanes::select(done, zero, near_a);
            (a, sa, potential_a) = (b, sb, potential_b);
            done = finished(&ahead);
        }
        if self.plan.is_some() {
            let last = &states[states.len() - 1];
            let v = [last[V], last[V + 1], last[V + 2]];
            cost = cost + self.cost_to_go(&ahead, &a, &v);
        }
        if self.times_to_go() {
            let last = &states[states.len() - 1];
            let v = [last[V], last[V + 1], last[V + 2]];
            let [time] = self.per_target(&ahead, |f| [self.time_to_go(f, &a, &v)]);
            let time = Lanes::select(done, zero, time);
            cost = cost + Lanes::splat(self.params.time_weight as f32) * time;
        }
        let cost = cost.to_array();
        (
            std::array::from_fn(|l| f64::from(cost[l]) + events[l]),
            ahead,
        )
    }

    /// Whether a predicted crossing of gate `frame` arriving at step `k` may switch the target.
    fn registers(&self, frame: &GateFrame, k: usize) -> bool {
        if self.params.temporal_rule == TemporalRule::Off || self.previous_at_steps.is_empty() {
            return true;
        }
        let previous = self.previous_at_steps[k.min(self.previous_at_steps.len() - 1)];
        frame.signed_distance(previous) < 0.0
    }
}

impl Objective for GateProgress {
    fn name(&self) -> &'static str {
        "gate"
    }

    fn begin_step(&mut self, ctx: &StepContext<'_>) {
        let here = position_of(ctx.state);
        // The straight line between control steps only approximates the flown path; a forward
        // crossing within the frame's outer edge is a pass (a real frame hit has ended the race),
        // so this count cannot fall behind the referee's at the opening's edge.
        if let Some(before) = self.last_position
            && matches!(
                self.frame(self.passed).classify(before, here),
                Crossing::Through { .. } | Crossing::Frame
            )
            && self.frame(self.passed).signed_distance(here) >= 0.0
        {
            self.passed += 1;
            self.update_table();
        }
        self.last_position = Some(here);

        self.step_times.clear();
        self.step_times
            .extend((0..=ctx.grid.horizon).map(|k| ctx.grid.start_s(k) as f32));
        self.previous_at_steps.clear();
        if let Some((t0, positions)) = &self.previous {
            let shift = match self.params.temporal_rule {
                TemporalRule::SameTime => ctx.grid.at(ctx.time_s - t0).max(0.0),
                TemporalRule::SameStep | TemporalRule::Off => 0.0,
            };
            for k in 0..=ctx.grid.horizon {
                let s = shift + k as f64;
                let i = (s.floor() as usize).min(positions.len() - 1);
                let j = (i + 1).min(positions.len() - 1);
                self.previous_at_steps
                    .push(positions[i].lerp(positions[j], s - i as f64));
            }
        }
    }

    fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        self.evaluate(rollout).0
    }

    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> [f64; LANES] {
        self.evaluate_lanes(rollouts.states).0
    }

    fn end_step(&mut self, ctx: &StepContext<'_>, nominal: &Rollout<'_>) {
        let positions = (0..nominal.states.len())
            .map(|k| nominal.position(k))
            .collect();
        self.previous = Some((ctx.time_s, positions));
    }

    fn target_gate(&self) -> Option<usize> {
        Some(self.passed % self.frames.len())
    }

    fn wgsl(&self) -> Option<&'static str> {
        Some(include_str!("../../../shaders/gate_progress.wgsl"))
    }

    fn gpu_constants(&self) -> Vec<(&'static str, f64)> {
        let p = &self.params;
        let flag = |on: bool| f64::from(u8::from(on));
        vec![
            ("GP_LINEAR", flag(p.progress == ProgressMeasure::Linear)),
            ("GP_LATERAL", flag(p.q_near_mode == QNearMode::Lateral)),
            ("GP_DETOUR", flag(p.detour_behind)),
            ("GP_TIME", flag(self.times_to_go())),
            ("GP_CTG", flag(self.plan.is_some())),
        ]
    }

    fn gpu_params(&self, block: &mut Vec<u8>, words: &mut Vec<f32>) {
        let p = &self.params;
        // The twin's block, then its words: the frames, their handovers (padded to four words),
        // then the previous nominal's positions (none: the temporal rule does not apply), and
        // with the cost-to-go its table and the step times (`gp_finish_cost`).
        let previous = if p.temporal_rule == TemporalRule::Off {
            0
        } else {
            self.previous_at_steps.len()
        };
        block.extend_from_slice(bytemuck::bytes_of(&GateProgressBlock {
            gates: self.frames.len() as u32,
            passed: (self.passed % self.frames.len()) as u32,
            previous: previous as u32,
            linear_weight: p.linear_progress_weight as f32,
            q_near: p.q_near as f32,
            near_radius: p.near_threshold_m as f32,
            center_weight: p.center_weight as f32,
            miss_penalty: p.miss_penalty as f32,
            miss_radius: p.miss_radius_m as f32,
            clearance: DETOUR_CLEARANCE_M as f32,
            free_radius: p.center_free_radius_m as f32,
            time_weight: p.time_weight as f32,
            time_accel: p.time_accel_m_s2 as f32,
            time_aim: p.time_aim_m as f32,
            ctg_weight: p.cost_to_go_weight as f32,
            ctg_accel: p.point_mass_accel_m_s2 as f32,
            ctg_gravity: crate::model::GRAVITY as f32,
            ctg_rows: self.ctg_table.len() as u32,
            passes_left: self.passes_left().min(u32::MAX as usize) as u32,
            _pad1: 0,
        }));
        for frame in &self.frames {
            frame.push_gpu_words(words);
        }
        words.extend(self.handovers.iter().map(|&h| h as f32));
        words.resize(words.len().next_multiple_of(4), 0.0);
        for q in &self.previous_at_steps[..previous] {
            words.extend([q.x as f32, q.y as f32, q.z as f32, 0.0]);
        }
        for row in &self.ctg_table {
            words.extend(row);
        }
        if !self.ctg_table.is_empty() {
            words.extend(&self.step_times);
        }
    }
}

/// The parameters of the WGSL twin, `ObjectiveParams` of `shaders/gate_progress.wgsl` field for
/// field (`mppi::gpu`'s layout test compares the two); its frames, handovers and the previous
/// nominal follow in the parameter words.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct GateProgressBlock {
    /// Gates of the track.
    pub(crate) gates: u32,
    /// The quadrotor's target gate (gates passed, modulo the gates).
    pub(crate) passed: u32,
    /// The previous nominal's positions in the words (0: no temporal rule).
    pub(crate) previous: u32,
    /// [`GateProgressParams::linear_progress_weight`].
    pub(crate) linear_weight: f32,
    /// [`GateProgressParams::q_near`].
    pub(crate) q_near: f32,
    /// [`GateProgressParams::near_threshold_m`].
    pub(crate) near_radius: f32,
    /// [`GateProgressParams::center_weight`].
    pub(crate) center_weight: f32,
    /// [`GateProgressParams::miss_penalty`].
    pub(crate) miss_penalty: f32,
    /// [`GateProgressParams::miss_radius_m`].
    pub(crate) miss_radius: f32,
    /// How far outside the frame the detour goes (`DETOUR_CLEARANCE_M`).
    pub(crate) clearance: f32,
    /// [`GateProgressParams::center_free_radius_m`].
    pub(crate) free_radius: f32,
    /// [`GateProgressParams::time_weight`].
    pub(crate) time_weight: f32,
    /// [`GateProgressParams::time_accel_m_s2`].
    pub(crate) time_accel: f32,
    /// [`GateProgressParams::time_aim_m`].
    pub(crate) time_aim: f32,
    /// [`GateProgressParams::cost_to_go_weight`].
    pub(crate) ctg_weight: f32,
    /// [`GateProgressParams::point_mass_accel_m_s2`].
    pub(crate) ctg_accel: f32,
    /// Gravity, for the point mass.
    pub(crate) ctg_gravity: f32,
    /// Rows of the cost-to-go's table in the words (0: off).
    pub(crate) ctg_rows: u32,
    /// The gates the race still has to pass (`u32::MAX`: no end): samples that pass that many
    /// cost nothing after the last.
    pub(crate) passes_left: u32,
    /// Padding.
    pub(crate) _pad1: u32,
}

#[cfg(test)]
mod tests;
