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
//! This file holds the objective and its CPU costs; `cost_to_go` the cost-to-go through the next
//! gates; `time_to_go` the one-gate time-to-go; `tests` its tests. Its WGSL twin is
//! `shaders/gate_progress.wgsl`, fed [`GateProgressBlock`].

mod cost_to_go;
mod time_to_go;

use bytemuck::{Pod, Zeroable};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::point_mass::GatePlan;
use super::{LaneRollouts, Objective, PackedRollouts, Rollout, StepContext};
use crate::model::{
    LANES, LaneMask, LanePoint, Lanes, Real, State, V, dot, lane_point, lane_position, position_of,
    splat_point,
};
use crate::track::{Crossing, GateFrame, LaneFrame};

/// How the `Q_near` term measures nearness to the current gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum QNearMode {
    /// The paper's form: `Q_near ‖p − p_gate‖²` for states within the threshold.
    Distance,
    /// `Q_near (1 − d²/r²) ‖lateral offset from the gate axis‖²` for states within the threshold
    /// `r` that have not passed the gate: continuous at the threshold and zero on the axis.
    Lateral,
}

/// When a predicted state that flew through its target gate may switch to the next gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum TemporalRule {
    /// Every geometric pass switches.
    Off,
    /// Only if the previous control step's nominal state at the same step index was still in
    /// front of the gate (the paper's rule, read literally).
    SameStep,
    /// Only if the previous control step's nominal was still in front of the gate at the same
    /// time (its trajectory interpolated to this step's prediction times).
    SameTime,
}

/// How the cost-to-go treats the race's end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum RaceEnd {
    /// The race ends at its last gate: the line through the last gates is chosen for an end
    /// that flies on nowhere, and nothing after the last gate is charged
    /// ([`cost_to_go::Finish`]).
    Finish,
    /// As if the laps went on: the lap's line to the end, progress toward the next lap's first
    /// gate after the last (the form before 2026-12-22's finish).
    Endless,
}

/// How progress toward the target gate is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ProgressMeasure {
    /// The paper's eq. 7: the change of the squared distance, m².
    Squared,
    /// The change of the distance times `linear_progress_weight`: a metre of progress is worth
    /// the same far from the gate and near it (squared, it is worth `2d`: ten times more 5 m away
    /// than 0.5 m away, so the drone rushes toward each gate and dawdles at it).
    Linear,
}

/// Parameters of the gate-progress objective.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateProgressParams {
    /// How progress is measured.
    pub progress: ProgressMeasure,
    /// Cost per metre of progress with [`ProgressMeasure::Linear`]. 16 against the pass reward's
    /// 80 per m² (`center_weight`): at 10 the drone traded speed for centred passes (seeds 1–5,
    /// c060b50: time ratios 1.084 / 1.144 / 1.270 on circle / figure-8 / Split-S against
    /// 1.068 / 1.121 / 1.220 at 16, passing 0.28–0.30 m from the centres instead of 0.32–0.33 m).
    /// 16 is the paper's form's; 32 the default's since 2026-12-22, with the cost-to-go at 110 per
    /// s, its racing line at 0.65 of the thrust
    /// ([`GateProgressParams::racing_line_thrust_share`]) and a centre weight of 90 (80 passed
    /// Split-S 0.402 m from the centres on average, over the 0.40 m the references are held to).
    pub linear_progress_weight: f64,
    /// Weight of the near-gate term `Q_near`.
    pub q_near: f64,
    /// Distance from the gate centre within which `Q_near` acts, m.
    pub near_threshold_m: f64,
    /// Form of the near-gate term.
    pub q_near_mode: QNearMode,
    /// The paper's temporal condition on predicted gate passes. Off by default since 2026-12-22:
    /// with the cost-to-go the time is continuous through a gate, and the rule only holds back
    /// rollouts that pass earlier than the last plan (seeds 1–2, look-ahead 3 at 25 per s:
    /// 1.036 / 1.098 / 1.090 on circle / figure-8 / Split-S off, 1.145 / 1.150 / 1.133 with it).
    pub temporal_rule: TemporalRule,
    /// Cost per m² of crossing offset from the gate centre when a rollout flies through its target,
    /// counted from the opening's corner `r` (so a pass is a reward of up to
    /// `center_weight · (r² − center_free_radius_m²)`).
    pub center_weight: f64,
    /// Passes this close to the centre earn the full reward, m: the tolerance the references are
    /// planned with, so that the objective may cut a gate's corner as far as the reference does
    /// (rewarding the very centre flew every track 2–10 % slower, passing at 0.22 m mean). Held
    /// below each opening's corner radius, so that a pass is never charged.
    pub center_free_radius_m: f64,
    /// Cost of a rollout crossing its target gate's plane beside the opening (a miss).
    pub miss_penalty: f64,
    /// How far from the gate centre a rollout's crossing of the target plane is charged as a
    /// miss, m. Far wider than the referee's miss radius: a drone that slips past the plane
    /// anywhere ends up behind the gate, and a myopic objective cannot find its way back.
    pub miss_radius_m: f64,
    /// Measure progress for states behind the target gate along the way around its frame. The
    /// paper's distance to the centre has a minimum behind the gate, where a drone that slipped
    /// past the plane hovers for ever; in front of the gate the two measures are identical.
    pub detour_behind: bool,
    /// Cost per second of the **time-to-go**: the least time in which a point mass at the
    /// horizon's last state (its position and velocity) reaches its target gate (0: off, the
    /// default). The progress term sees only the horizon; this one prices where its last state is
    /// heading, so a rollout that leaves a gate fast in the wrong direction for the next one pays
    /// for the turn it has not flown yet. At 25 (seeds 1–5, 7cfc61c) Split-S, where the drone
    /// leaves gates[2] at 20 m/s and swings wide of gates[3], flew 1.146 instead of 1.220 (median
    /// time ratios), but the circle 1.118 instead of 1.068 and figure-8 1.135 instead of 1.121:
    /// every terminal term tried until then cost the circle its pace, so it is a knob, not a
    /// default; the cost-to-go through the next gates ([`GateProgressParams::lookahead_gates`])
    /// replaced it as the default's terminal term on 2026-12-22.
    pub time_weight: f64,
    /// The point mass's acceleration, in any direction and without gravity, m/s². A shaping
    /// constant, not the drone's (32 m/s² with gravity flew every track slower: circle 1.12,
    /// figure-8 1.16 at a weight of 40); 60 flew Split-S fastest of 20–130.
    pub time_accel_m_s2: f64,
    /// How far in front of a gate's centre the time-to-go aims first, m (0: straight at the
    /// centre): coming at a gate from its side pays for the turn into it.
    pub time_aim_m: f64,
    /// Speed along a gate's normal, through its centre, from which the time-to-go to the next
    /// gate is what a switch to it takes off (the time-to-go's share of the handover), m/s.
    pub time_handover_speed_m_s: f64,
    /// Gates the **cost-to-go** looks ahead (0: off, the paper's form): the horizon's last state
    /// is charged the least time a point mass needs from it through its target gate and on to the
    /// gate this many past the race's target ([`cost_to_go`]). At 3 and 25 per s (seeds 1–5,
    /// 2026-12-22) the median time ratios went from 1.068 / 1.121 / 1.220 to 1.040 / 1.107 / 1.096
    /// on circle / figure-8 / Split-S, and on the evaluation tracks, never tuned on, from
    /// 1.338 / 1.682 / 1.268 / 1.354 to 1.187 / 1.367 / 1.086 / 1.150 (hairpin / oval / dive /
    /// slalom).
    pub lookahead_gates: usize,
    /// Cost per second of the cost-to-go: 110 since 2026-12-22 (25 before, when the racing line
    /// was chosen at the full thrust and a heavier weight slowed the circle and figure-8).
    pub cost_to_go_weight: f64,
    /// The point mass's largest acceleration from its thrust, in any direction, m/s² (the
    /// default quadrotor's four rotors over its mass, 4 · 6.879 N / 0.85 kg; the setup gives the
    /// quadrotor's own).
    pub point_mass_accel_m_s2: f64,
    /// The share of [`GateProgressParams::point_mass_accel_m_s2`] at which the lap's racing line
    /// (the velocity through each gate) is chosen, (0, 1]; the planned times from each gate on
    /// stay at the full acceleration. The point mass turns without an attitude to turn, so at
    /// its full acceleration it plans gate crossings faster than the drone flies them (figure-8:
    /// 8.9 and 11.7 m/s against the reference's 7.1 and 10.4); a line chosen at a lower share
    /// crosses them slower. With 0.65, a cost-to-go of 110 per s and a progress weight of 32 (the
    /// default since 2026-12-22, with a centre weight of 90; before: 1, 25, 16 and 80) the tuning
    /// set's medians (seeds 1–5) went from 1.029 / 1.087 / 1.080 to 1.026 / 1.049 / 1.049: a line
    /// the drone can fly can be trusted with more weight.
    pub racing_line_thrust_share: f64,
    /// How the race's end is priced: at the finish since 2026-12-22 (tuning set, seeds 1–5, three
    /// iterations: 1.026 / 1.049 / 1.049 → 1.029 / 1.043 / 1.038; evaluation set 1.018–1.077,
    /// every track faster than 1.038–1.101 before, the hairpin by 5.5 %).
    pub race_end: RaceEnd,
}

/// How far outside a gate's frame the detour of [`GateProgressParams::detour_behind`] goes, m.
const DETOUR_CLEARANCE_M: f64 = 0.3;

impl Default for GateProgressParams {
    fn default() -> Self {
        Self {
            progress: ProgressMeasure::Linear,
            linear_progress_weight: 32.0,
            q_near: 1.0,
            near_threshold_m: 2.0,
            q_near_mode: QNearMode::Lateral,
            temporal_rule: TemporalRule::Off,
            center_weight: 90.0,
            center_free_radius_m: 0.3,
            miss_penalty: 1.0e3,
            miss_radius_m: 50.0,
            detour_behind: true,
            time_weight: 0.0,
            time_accel_m_s2: 60.0,
            time_aim_m: 1.0,
            time_handover_speed_m_s: 10.0,
            lookahead_gates: 3,
            cost_to_go_weight: 110.0,
            point_mass_accel_m_s2: 4.0 * 6.879 / 0.85,
            racing_line_thrust_share: 0.65,
            race_end: RaceEnd::Finish,
        }
    }
}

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
    /// cost-to-go stops at the finish ([`cost_to_go::Finish`]).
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
            let bits = (0..LANES)
                .filter(|&l| ahead[l] == j)
                .fold(0, |b, l| b | 1 << l);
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
        let finished = |ahead: &[usize; LANES]| {
            LaneMask::from_bits(
                (0..LANES)
                    .filter(|&l| ahead[l] >= left)
                    .fold(0, |b, l| b | 1 << l),
            )
        };
        // Each lane's target, as gates beyond the race's; pass rewards and miss penalties.
        let mut ahead = [0usize; LANES];
        let mut events = [0f64; LANES];
        // A lane that finishes within the horizon is charged the time it finishes before the
        // horizon's end (negative) in place of the cost-to-go: continuous with a rollout that
        // reaches the finish just at the end.
        let finish_s = |k: usize, sa: f64, sb: f64| match self.step_times.as_slice() {
            [.., end] if self.plan.is_some() => {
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

        self.step_times = (0..=ctx.grid.horizon)
            .map(|k| ctx.grid.start_s(k) as f32)
            .collect();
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

    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> Option<[f64; LANES]> {
        Some(self.evaluate_lanes(rollouts.states).0)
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
