//! The reference-free gate-progress objective (paper eqs. 7–8).
//!
//! Each step of a rollout is charged the change of its distance to its target gate (squared, as
//! in the paper, or linear and scaled — the default), so moving toward the gate is negative cost. A predicted state that flies through its target gate
//! switches that rollout's target to the next gate — but only if the previous control step's
//! nominal trajectory was still in front of the gate at the corresponding step (the paper's
//! temporal rule, which keeps the predicted crossing time from chattering between steps; every
//! MPPI iteration of a step checks against that same plan).
//!
//! Beyond the paper, and each switchable: a pass through the opening is rewarded, fully within
//! the free radius the references are planned with and less the further out beyond it (this is
//! what the waypoint-distance metric measures); crossing the target gate's
//! plane beside its opening, or its opening the wrong way, is charged like a miss; progress for
//! states behind the target gate is measured around its frame; and `Q_near` can act on the
//! lateral offset from the gate's axis with a weight fading to zero at the threshold, so that
//! entering the near zone or passing the gate is never more expensive than waiting in front of it;
//! and the horizon's last state can be charged its time-to-go to its target (off by default).

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::{LaneRollouts, Objective, PackedRollouts, Rollout, StepContext};
use crate::model::{LANES, LaneMask, Lanes, Real, State, V, position_of};
use crate::track::{
    Crossing, GateFrame, LaneFrame, LanePoint, dot, lane_point, lane_position, splat_point,
};

/// How the `Q_near` term measures nearness to the current gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum QNearMode {
    /// The paper's form: `Q_near ‖p − p_gate‖²` for states within the threshold.
    Distance,
    /// `Q_near (1 − d²/r²) ‖lateral offset from the gate axis‖²` for states within the threshold
    /// `r` that have not passed the gate: continuous at the threshold and zero on the axis.
    Lateral,
}

/// When a predicted state that flew through its target gate may switch to the next gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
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

/// How progress toward the target gate is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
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
    /// session 15: time ratios 1.084 / 1.144 / 1.270 on circle / figure-8 / Split-S against
    /// 1.068 / 1.121 / 1.220 at 16, passing 0.28–0.30 m from the centres instead of 0.32–0.33 m).
    pub linear_progress_weight: f64,
    /// Weight of the near-gate term `Q_near`.
    pub q_near: f64,
    /// Distance from the gate centre within which `Q_near` acts, m.
    pub near_threshold_m: f64,
    /// Form of the near-gate term.
    pub q_near_mode: QNearMode,
    /// The paper's temporal condition on predicted gate passes.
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
    /// for the turn it has not flown yet. At 25 (seeds 1–5, session 17) Split-S, where the drone
    /// leaves gates[2] at 20 m/s and swings wide of gates[3], flew 1.146 instead of 1.220 (median
    /// time ratios), but the circle 1.118 instead of 1.068 and figure-8 1.135 instead of 1.121:
    /// every terminal term tried cost the circle its pace, so it is a knob, not a default.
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
}

/// How many times [`GateProgress::reach`] tries, `0.0125 (j + 1)²` s for `j < TIME_STEPS` (up to
/// 4.05 s; closer together at the short times that tell rollouts apart).
const TIME_STEPS: u32 = 18;

/// How many times [`GateProgress::reach`] halves the interval its root lies in.
const TIME_BISECTIONS: u32 = 8;

/// Newton steps of [`GateProgress::reach`] toward the first minimum of its reach function.
const TIME_NEWTON_STEPS: u32 = 4;

/// Every lane, as mask bits.
const ALL_LANES: u32 = (1 << LANES) - 1;

/// How far outside a gate's frame the detour of [`GateProgressParams::detour_behind`] goes, m.
const DETOUR_CLEARANCE_M: f64 = 0.3;

impl Default for GateProgressParams {
    fn default() -> Self {
        Self {
            progress: ProgressMeasure::Linear,
            linear_progress_weight: 16.0,
            q_near: 1.0,
            near_threshold_m: 2.0,
            q_near_mode: QNearMode::Lateral,
            temporal_rule: TemporalRule::SameStep,
            center_weight: 80.0,
            center_free_radius_m: 0.3,
            miss_penalty: 1.0e3,
            miss_radius_m: 50.0,
            detour_behind: true,
            time_weight: 0.0,
            time_accel_m_s2: 60.0,
            time_aim_m: 1.0,
            time_handover_speed_m_s: 10.0,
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
        };
        objective.handovers = (0..objective.frames.len())
            .map(|i| objective.handover(i))
            .collect();
        objective
    }

    /// What a rollout's step is charged, beyond its progress, when its target switches from
    /// gate `i` to the next: the step's cost is `P_next(b) − P_i(a) + handover(i)`, with
    /// `handover(i) = P_i(c⁺) − P_next(c)` at gate `i`'s centre `c` (`c⁺` just behind it), the
    /// per-step accounting of a pass through the very centre. Measured at the step's end
    /// behind the gate instead (until session 12), the handover rewarded passing off-centre (by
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

    /// Whether the time-to-go term is on (a positive weight and acceleration).
    fn times_to_go(&self) -> bool {
        self.params.time_weight > 0.0 && self.params.time_accel_m_s2 > 0.0
    }

    /// The time-to-go from `p` at `v` to the gate (zero with the term off): a point mass
    /// accelerating at up to `time_accel_m_s2` in any direction flies first to the point on the
    /// gate's axis `time_aim_m` in front of the centre (or, closer in, at its own distance in
    /// front; so the aim point meets the centre at the plane, and behind the gate is the centre),
    /// then on to the centre with the velocity it arrives at: coming at a gate from its side pays
    /// for the turn into it.
    #[inline(always)]
    fn time_to_go(&self, frame: &LaneFrame, p: &LanePoint, v: &LanePoint) -> Lanes {
        if !self.times_to_go() {
            return Lanes::splat(0.0);
        }
        let d = frame.offset(p);
        let aim_m = (-frame.axial(&d))
            .max(Lanes::splat(0.0))
            .min(Lanes::splat(self.params.time_aim_m as f32));
        let aim: LanePoint = frame.normal_lanes().map(|n| -aim_m * n);
        let (to_aim, arrival) = self.reach(&std::array::from_fn(|i| d[i] - aim[i]), v);
        to_aim + self.reach(&aim, &arrival).0
    }

    /// The least time in which a point mass offset `d` from a target and moving at `v`,
    /// accelerating at up to `a = time_accel_m_s2`, reaches it — the first root `t` of
    /// `f(t) = |d + v t|² − (a t² / 2)²`, at most [`TIME_STEPS`]'s last trial time — and the
    /// velocity it arrives with, `v − a t (d + v t) / |d + v t|`.
    ///
    /// The trial times bracket the root: the first with `f ≤ 0` and the one before. They could
    /// step over a root where `f` dips below zero and comes back (a fast path past the target or
    /// straight at it): `f` falls up to its first minimum (the unaccelerated path's closest
    /// approach, or past it, where `f′ = 2|v|²(t − t_c) − a²t³` turns up; [`TIME_NEWTON_STEPS`]
    /// Newton steps), so if it is at or below zero there, the trial times stop at that minimum,
    /// and the root is the one below it. The bracket is then bisected [`TIME_BISECTIONS`] times
    /// and interpolated.
    #[inline(always)]
    fn reach(&self, d: &LanePoint, v: &LanePoint) -> (Lanes, LanePoint) {
        let accel = self.params.time_accel_m_s2 as f32;
        let (zero, half_a) = (Lanes::splat(0.0), Lanes::splat(0.5 * accel));
        let f = |t: Lanes| {
            let e: LanePoint = std::array::from_fn(|i| d[i] + v[i] * t);
            let r = half_a * t * t;
            dot(&e, &e) - r * r
        };
        let f0 = dot(d, d);
        let (vv, dv) = (dot(v, v), dot(d, v));
        let approaching = dv.lt(zero);
        // The closest approach, and f's first minimum at or after it.
        let closest = Lanes::select(approaching, -dv / vv.max(Lanes::splat(1e-12)), zero);
        let slope = |t: Lanes| {
            Lanes::splat(2.0) * vv * (t - closest) - Lanes::splat(accel * accel) * t * t * t
        };
        let top = (Lanes::splat(2.0 / 3.0) * vv).sqrt() / Lanes::splat(accel);
        let turns = LaneMask::from_bits(
            closest.lt(top).bits() & zero.lt(slope(top)).bits() & approaching.bits(),
        );
        // Up to `top`, f′ rises and is concave: Newton from `closest` climbs to its zero from
        // below without passing it, so f falls all the way to `minimum`.
        let mut minimum = closest;
        for _ in 0..TIME_NEWTON_STEPS {
            let curvature =
                Lanes::splat(2.0) * vv - Lanes::splat(3.0 * accel * accel) * minimum * minimum;
            let step = slope(minimum) / curvature.max(Lanes::splat(1e-12));
            minimum = Lanes::select(turns, minimum - step, closest);
        }
        let dips = f(minimum).le(zero).bits() & approaching.bits();
        let limit = Lanes::select(LaneMask::from_bits(dips), minimum, Lanes::splat(f32::MAX));
        // Already there: no time at all.
        let there = f0.le(zero).bits();
        let mut found = there;
        let (mut t_prev, mut f_prev) = (zero, f0);
        let (mut f_lo, mut f_hi) = (f0, f0);
        let (mut lo, mut hi) = (zero, zero);
        for j in 0..TIME_STEPS {
            if found == ALL_LANES {
                break;
            }
            let t = Lanes::splat(0.0125 * ((j + 1) * (j + 1)) as f32).min(limit);
            let ft = f(t);
            // At the minimum the root is below, whatever the rounding of f there.
            let first = LaneMask::from_bits((ft.le(zero).bits() | limit.le(t).bits()) & !found);
            lo = Lanes::select(first, t_prev, lo);
            hi = Lanes::select(first, t, hi);
            f_lo = Lanes::select(first, f_prev, f_lo);
            f_hi = Lanes::select(first, ft, f_hi);
            found |= first.bits();
            (t_prev, f_prev) = (t, ft);
        }
        for _ in 0..TIME_BISECTIONS {
            let mid = Lanes::splat(0.5) * (lo + hi);
            let f_mid = f(mid);
            let below = f_mid.le(zero);
            hi = Lanes::select(below, mid, hi);
            f_hi = Lanes::select(below, f_mid, f_hi);
            lo = Lanes::select(below, lo, mid);
            f_lo = Lanes::select(below, f_lo, f_mid);
        }
        let span = f_lo - f_hi;
        let span = Lanes::select(span.le(zero), Lanes::splat(1.0), span);
        let root = lo + (hi - lo) * f_lo / span;
        let cap = Lanes::splat(0.0125 * (TIME_STEPS * TIME_STEPS) as f32);
        let time = Lanes::select(
            LaneMask::from_bits(there),
            zero,
            Lanes::select(LaneMask::from_bits(found), root, cap),
        );
        // The acceleration that reaches the target at `time`, toward where the unaccelerated
        // path would be (none if that is the target).
        let e: LanePoint = std::array::from_fn(|i| d[i] + v[i] * time);
        let miss = dot(&e, &e);
        let pull = Lanes::select(
            miss.lt(Lanes::splat(1e-12)),
            zero,
            Lanes::splat(accel) * time / miss.max(Lanes::splat(1e-12)).sqrt(),
        );
        (time, std::array::from_fn(|i| v[i] - pull * e[i]))
    }

    /// The same objective for a race that has already passed `passed` gates.
    #[must_use]
    pub fn with_passed(mut self, passed: usize) -> Self {
        self.passed = passed;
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
        // Each lane's target, as gates beyond the race's; pass rewards and miss penalties.
        let mut ahead = [0usize; LANES];
        let mut events = [0f64; LANES];
        let mut cost = zero;
        let mut a = lane_position(&states[0]);
        // Carried from one step to the next: the point's signed distance and potential.
        let [mut sa, mut potential_a] =
            self.per_target(&ahead, |f| [f.signed_distance(&a), self.potential(f, &a)]);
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
            let crossed = sa.lt(zero).bits() ^ sb.lt(zero).bits();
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
            cost = cost + (potential_b - potential_a) + near_a;
            (a, sa, potential_a) = (b, sb, potential_b);
        }
        if self.times_to_go() {
            let last = &states[states.len() - 1];
            let v = [last[V], last[V + 1], last[V + 2]];
            let [time] = self.per_target(&ahead, |f| [self.time_to_go(f, &a, &v)]);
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
        }
        self.last_position = Some(here);

        self.previous_at_steps.clear();
        if let Some((t0, positions)) = &self.previous {
            let shift = match self.params.temporal_rule {
                TemporalRule::SameTime => ((ctx.time_s - t0) / ctx.dt_s).max(0.0),
                TemporalRule::SameStep | TemporalRule::Off => 0.0,
            };
            for k in 0..=ctx.horizon {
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
        Some(include_str!("../../shaders/gate_progress.wgsl"))
    }

    fn gpu_constants(&self) -> Vec<(&'static str, f64)> {
        let p = &self.params;
        let flag = |on: bool| f64::from(u8::from(on));
        vec![
            ("GP_LINEAR", flag(p.progress == ProgressMeasure::Linear)),
            ("GP_LATERAL", flag(p.q_near_mode == QNearMode::Lateral)),
            ("GP_DETOUR", flag(p.detour_behind)),
            ("GP_TIME", flag(self.times_to_go())),
        ]
    }

    fn gpu_params(&self, out: &mut Vec<f32>) {
        let p = &self.params;
        // The header of shaders/gate_progress.wgsl (GP_* offsets), the frames, their handovers
        // (padded to four words), then the previous nominal's positions (none: the temporal
        // rule does not apply).
        let previous = if p.temporal_rule == TemporalRule::Off {
            0
        } else {
            self.previous_at_steps.len()
        };
        let header = [
            self.frames.len() as f64,
            (self.passed % self.frames.len()) as f64,
            previous as f64,
            p.linear_progress_weight,
            p.q_near,
            p.near_threshold_m,
            p.center_weight,
            p.miss_penalty,
            p.miss_radius_m,
            DETOUR_CLEARANCE_M,
            p.center_free_radius_m,
            p.time_weight,
            p.time_accel_m_s2,
            p.time_aim_m,
            0.0,
            0.0,
        ];
        out.extend(header.map(|v| v as f32));
        for frame in &self.frames {
            frame.push_gpu_words(out);
        }
        out.extend(self.handovers.iter().map(|&h| h as f32));
        out.resize(out.len().next_multiple_of(4), 0.0);
        for q in &self.previous_at_steps[..previous] {
            out.extend([q.x as f32, q.y as f32, q.z as f32, 0.0]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{P, STATE_DIM};
    use crate::track::Gate;

    /// Two gates facing +x at x = 0 and x = 4.
    fn objective(params: GateProgressParams) -> GateProgress {
        let gates = [
            Gate::new([0.0, 0.0, 2.0], 1.5),
            Gate::new([4.0, 0.0, 2.0], 1.5),
        ];
        GateProgress::new(params, gates.iter().map(GateFrame::new).collect())
    }

    /// States at the (x, y) `points`, z = 2.
    fn states_at(points: &[(f64, f64)]) -> Vec<State<f32>> {
        points
            .iter()
            .map(|&(x, y)| {
                let mut s = [0f32; STATE_DIM];
                s[P..P + 3].copy_from_slice(&[x as f32, y as f32, 2.0]);
                s
            })
            .collect()
    }

    /// Cost and passes of a rollout through the (x, y) `points`.
    fn evaluate_at(o: &GateProgress, points: &[(f64, f64)]) -> (f64, usize) {
        let states = states_at(points);
        o.evaluate(&Rollout {
            states: &states,
            inputs: &[],
            aux: &[],
        })
    }

    /// Cost and passes of a rollout moving along +x through `xs` at y = `y`.
    fn evaluate(o: &GateProgress, xs: &[f64], y: f64) -> (f64, usize) {
        evaluate_at(o, &xs.iter().map(|&x| (x, y)).collect::<Vec<_>>())
    }

    /// An objective whose previous iteration planned the path along +x through `plan_xs`
    /// (steps of 0.1 s from t = 0), at the start of the next iteration on the same time grid.
    fn after_plan(params: GateProgressParams, plan_xs: &[f64]) -> GateProgress {
        let mut o = objective(params);
        let x0 = [0f64; STATE_DIM];
        o.begin_step(&context(&x0, 0.0));
        let plan = states_at(&plan_xs.iter().map(|&x| (x, 0.0)).collect::<Vec<_>>());
        o.end_step(
            &context(&x0, 0.0),
            &Rollout {
                states: &plan,
                inputs: &[],
                aux: &[],
            },
        );
        o.begin_step(&context(&x0, 0.0));
        o
    }

    fn context(state: &State<f64>, time_s: f64) -> StepContext<'_> {
        StepContext {
            time_s,
            state,
            dt_s: 0.1,
            horizon: 4,
        }
    }

    #[test]
    fn passing_switches_the_target_to_the_next_gate() {
        let o = objective(GateProgressParams::default());
        let (through, passes) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5, 2.5], 0.0);
        assert_eq!(passes, 1);
        // Without the switch, moving away from gate 0 after the pass would be charged; with it,
        // the rollout keeps gaining toward gate 1, so it beats stopping short of gate 0.
        let (stopped, _) = evaluate(&o, &[-1.0, -0.5, -0.2, -0.1, -0.05], 0.0);
        assert!(through < stopped, "{through} vs {stopped}");
    }

    #[test]
    fn passes_beside_or_backwards_do_not_switch_and_cost_a_miss() {
        let o = objective(GateProgressParams::default());
        let (beside, passes) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5], 1.5);
        assert_eq!(passes, 0);
        let (through, _) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5], 0.0);
        assert!(beside > through + 500.0);
        let (_, passes) = evaluate(&o, &[1.0, 0.5, -0.5, -1.0], 0.0);
        assert_eq!(passes, 0, "wrong way");
    }

    #[test]
    fn central_passes_are_cheaper_than_passes_near_the_frame() {
        let o = objective(GateProgressParams::default());
        let (center, _) = evaluate(&o, &[-1.0, 0.5, 1.0], 0.0);
        let (edge, _) = evaluate(&o, &[-1.0, 0.5, 1.0], 0.7);
        assert!(center < edge);
    }

    #[test]
    fn where_a_pass_crosses_the_opening_counts_only_through_the_pass_reward() {
        // Two rollouts from the same start to the same end, one through the centre and one
        // 0.2 m off it (inside the free radius): the handover is charged as if both went through
        // the centre, so they cost the same. Measured at the step's end, the one off-centre
        // was cheaper by about the progress weight times the offset.
        let o = objective(GateProgressParams::default());
        let (central, passes) = evaluate_at(&o, &[(-1.0, 0.0), (0.4, 0.0), (1.5, 0.0)]);
        assert_eq!(passes, 1);
        let (off_centre, passes) = evaluate_at(&o, &[(-1.0, 0.0), (0.4, 0.28), (1.5, 0.0)]);
        assert_eq!(passes, 1);
        assert!(
            (central - off_centre).abs() < 1e-3,
            "{central} vs {off_centre}"
        );
    }

    fn with_time_to_go() -> GateProgressParams {
        GateProgressParams {
            time_weight: 25.0,
            ..GateProgressParams::default()
        }
    }

    fn lanes(v: [f64; 3]) -> LanePoint {
        splat_point(DVec3::from_array(v))
    }

    #[test]
    fn a_point_mass_reaches_its_target_in_the_least_time() {
        let o = objective(with_time_to_go());
        let a = o.params.time_accel_m_s2;
        let reach = |d: [f64; 3], v: [f64; 3]| f64::from(o.reach(&lanes(d), &lanes(v)).0.lane(0));
        // 10 m out on a line, at speed s toward the target or away from it: accelerating
        // straight at it, |L ∓ s t| = a t² / 2. Slow approaches too, whose unaccelerated
        // closest approach lies far beyond the root.
        for s in [0.0, 0.01, 0.1, 0.3, 1.0, 10.0, 30.0] {
            let toward = (-s + (s * s + 2.0 * a * 10.0).sqrt()) / a;
            let away = (s + (s * s + 2.0 * a * 10.0).sqrt()) / a;
            let got = reach([-10.0, 0.0, 0.0], [s, 0.0, 0.0]);
            assert!(
                (got / toward - 1.0).abs() < 1e-3,
                "toward at {s}: {got} against {toward}"
            );
            let got = reach([-10.0, 0.0, 0.0], [-s, 0.0, 0.0]);
            assert!(
                (got / away - 1.0).abs() < 1e-3,
                "away at {s}: {got} against {away}"
            );
        }
        // Fast and close, straight at it: the root before the path overshoots, not after.
        for (l, s) in [(1.0, 30.0), (0.5, 25.0), (0.25, 15.0)] {
            let expected = (-s + (s * s + 2.0 * a * l).sqrt()) / a;
            let got = reach([-l, 0.0, 0.0], [s, 0.0, 0.0]);
            assert!(
                (got / expected - 1.0).abs() < 1e-3,
                "{l} m at {s}: {got} against {expected}"
            );
        }
        // Already there; and a fast path past the target, whose reachable window opens after
        // the closest approach, changes smoothly with its miss distance.
        assert!(reach([0.0; 3], [5.0, 0.0, 0.0]).abs() < 1e-9);
        let past = |m| reach([-10.0, m, 0.0], [40.0, 0.0, 0.0]);
        assert!(
            (past(1.87) - past(1.88)).abs() < 0.01,
            "{} {}",
            past(1.87),
            past(1.88)
        );
        // Too far for the trial times: their last, 4.05 s, toward or not.
        let slow = objective(GateProgressParams {
            time_accel_m_s2: 1.0,
            ..with_time_to_go()
        });
        for v in [[0.0; 3], [1.0, 0.0, 0.0]] {
            let t = f64::from(slow.reach(&lanes([-20.0, 0.0, 0.0]), &lanes(v)).0.lane(0));
            assert!((t - 4.05).abs() < 1e-6, "{t}");
        }
    }

    #[test]
    fn the_time_to_go_is_a_point_mass_accelerating_at_the_gate() {
        let o = objective(with_time_to_go());
        let a = o.params.time_accel_m_s2;
        let time = |p: [f64; 3], v: [f64; 3]| {
            f64::from(
                o.time_to_go(&o.lane_frames[1], &lanes(p), &lanes(v))
                    .lane(0),
            )
        };
        // From rest on the axis, 3 m in front (first to the aim point 1 m in front, then on):
        // one constant acceleration, √(2d/a); from 0.5 m, the same.
        let from_rest = time([1.0, 0.0, 2.0], [0.0; 3]);
        assert!(
            (from_rest / (2.0 * 3.0 / a).sqrt() - 1.0).abs() < 1e-3,
            "{from_rest}"
        );
        let near = time([3.5, 0.0, 2.0], [0.0; 3]);
        assert!((near / (2.0 * 0.5 / a).sqrt() - 1.0).abs() < 1e-3, "{near}");
        // Moving toward the gate is sooner than at rest, moving away or across later, and
        // coming in from the side later than from the front at the same distance.
        let toward = time([1.0, 0.0, 2.0], [10.0, 0.0, 0.0]);
        let away = time([1.0, 0.0, 2.0], [-10.0, 0.0, 0.0]);
        let across = time([1.0, 0.0, 2.0], [0.0, 10.0, 0.0]);
        assert!(
            toward < from_rest && from_rest < across.min(away),
            "{toward} {from_rest} {across} {away}"
        );
        let side = time([1.88, 2.12, 2.0], [0.0; 3]);
        assert!(side > from_rest, "{side} {from_rest}");
        // No step where the aim point stops at the state's own distance in front.
        let outside = time([2.999, 2.0, 2.0], [0.0; 3]);
        let inside = time([3.001, 2.0, 2.0], [0.0; 3]);
        assert!((outside - inside).abs() < 0.01, "{outside} {inside}");
    }

    #[test]
    fn the_time_to_go_charges_a_rollout_for_leaving_a_gate_the_wrong_way() {
        // Through gate 0 and on to x = 1: heading on to gate 1 (at x = 4), or sideways.
        let ending = |o: &GateProgress, velocity: [f32; 3]| {
            let mut states = states_at(&[(-1.0, 0.0), (0.0, 0.0), (1.0, 0.0)]);
            states[2][V..V + 3].copy_from_slice(&velocity);
            o.evaluate(&Rollout {
                states: &states,
                inputs: &[],
                aux: &[],
            })
        };
        let off = objective(GateProgressParams::default());
        assert_eq!(
            ending(&off, [10.0, 0.0, 0.0]),
            ending(&off, [0.0, 10.0, 0.0])
        );
        let on = objective(with_time_to_go());
        let (on_course, passes) = ending(&on, [10.0, 0.0, 0.0]);
        let (sideways, _) = ending(&on, [0.0, 10.0, 0.0]);
        assert_eq!(passes, 1);
        assert!(sideways > on_course + 1.0, "{sideways} {on_course}");
        // The switch costs what it did without the term, less the next gate's time-to-go from
        // a pass through the centre at the handover speed.
        let centre = lanes(on.frames[0].center.to_array());
        let through = lanes((on.frames[0].normal * on.params.time_handover_speed_m_s).to_array());
        let time = on.time_to_go(&on.lane_frames[1], &centre, &through).lane(0);
        let share = -on.params.time_weight * f64::from(time);
        assert!(share < -1.0, "{share}");
        assert!((on.handovers[0] - off.handovers[0] - share).abs() < 1e-9);
    }

    #[test]
    fn the_handover_is_the_way_around_the_frame_from_just_behind_the_centre() {
        for detour_behind in [true, false] {
            let o = objective(GateProgressParams {
                detour_behind,
                ..GateProgressParams::default()
            });
            let (gate, next) = (&o.frames[0], &o.lane_frames[1]);
            let behind = splat_point(gate.center + gate.normal * 1e-4);
            let expected = f64::from(o.potential(&o.lane_frames[0], &behind).lane(0))
                - f64::from(o.potential(next, &splat_point(gate.center)).lane(0));
            // 0.1 mm behind is worth 1e-3 of straight progress (the weight is 10 per metre).
            assert!(
                (o.handovers[0] - expected).abs() < 2e-3,
                "detour {detour_behind}: {} vs {expected}",
                o.handovers[0]
            );
        }
    }

    #[test]
    fn passes_within_the_free_radius_earn_the_same_reward() {
        let free = GateProgressParams::default();
        let (r, w) = (free.center_free_radius_m, free.center_weight);
        let quadratic = objective(GateProgressParams {
            center_free_radius_m: 0.0,
            ..free.clone()
        });
        let free = objective(free);
        // The same paths, costed with and without the free radius: within it a pass is charged
        // as if it were at the radius; beyond it nothing changes.
        for y in [0.0, 0.1, 0.25, 0.4, 0.6] {
            let path = [-1.0, 0.5, 1.0];
            let difference = evaluate(&free, &path, y).0 - evaluate(&quadratic, &path, y).0;
            let expected = w * (y.max(r).powi(2) - y * y);
            assert!(
                (difference - expected).abs() < 1e-4 * w,
                "offset {y}: {difference} vs {expected}"
            );
        }
    }

    #[test]
    fn temporal_rule_registers_only_passes_the_previous_plan_had_not_made() {
        let rule_off = GateProgressParams {
            temporal_rule: TemporalRule::Off,
            ..Default::default()
        };
        // The previous plan crossed gate 0 by its step 1; a rollout crossing only at step 3 is
        // later than the plan, when the plan was already behind the gate: not registered.
        let crossed_early = [-0.5, 0.5, 1.0, 1.5, 2.0];
        let late = [-2.0, -1.5, -1.0, 0.5, 1.0];
        let o = after_plan(GateProgressParams::default(), &crossed_early);
        assert_eq!(evaluate(&o, &late, 0.0).1, 0);
        // Against a plan that crosses only at step 4, a rollout arriving behind the gate at
        // step 2 (the plan still in front then) registers.
        let o = after_plan(
            GateProgressParams::default(),
            &[-2.0, -1.5, -1.0, -0.5, 0.5],
        );
        assert_eq!(evaluate(&o, &[-0.8, -0.2, 0.5, 1.0, 1.5], 0.0).1, 1);
        // Without the rule every geometric pass registers.
        assert_eq!(
            evaluate(&after_plan(rule_off, &crossed_early), &late, 0.0).1,
            1
        );
    }

    #[test]
    fn the_real_pass_advances_the_target() {
        let mut o = objective(GateProgressParams::default());
        let mut x = [0f64; STATE_DIM];
        x[P..P + 3].copy_from_slice(&[-0.1, 0.0, 2.0]);
        o.begin_step(&context(&x, 0.0));
        assert_eq!(o.target_gate(), Some(0));
        x[P] = 0.1;
        o.begin_step(&context(&x, 0.02));
        assert_eq!(o.target_gate(), Some(1));
    }

    #[test]
    fn lanes_are_costed_independently_of_each_other() {
        // Eight different rollouts side by side (repeated across wider lanes): through gate 0
        // at different steps (so the lanes fly to different targets), beside it, backwards,
        // short of it, behind it.
        let o = objective(GateProgressParams::default());
        let paths: [Vec<(f64, f64)>; LANES] = std::array::from_fn(|l| {
            let y = [0.0, 0.2, 1.5, 0.0, -0.4, 0.0, 0.3, 2.5][l % 8];
            let step = [0.5, 0.9, 0.5, -0.5, 0.3, 0.05, 1.2, 0.7][l % 8];
            let x0 = [-1.0, -2.5, -1.0, 1.0, -0.8, -0.3, 0.3, -1.2][l % 8];
            (0..6).map(|k| (x0 + step * f64::from(k), y)).collect()
        });
        let states: Vec<Vec<State<f32>>> = paths.iter().map(|p| states_at(p)).collect();
        let packed = PackedRollouts::pack(&std::array::from_fn(|l| Rollout {
            states: &states[l],
            inputs: &[],
            aux: &[],
        }));
        let (costs, passes) = o.evaluate_lanes(packed.view().states);
        let mut targets = std::collections::BTreeSet::new();
        for l in 0..LANES {
            let (cost, passed) = evaluate_at(&o, &paths[l]);
            assert_eq!(passes[l], passed, "lane {l}");
            assert!(
                (costs[l] - cost).abs() <= 1e-9 * cost.abs().max(1.0),
                "lane {l}: {} vs {cost}",
                costs[l]
            );
            targets.insert(passed);
        }
        assert!(targets.len() > 1, "the lanes fly to different targets");
    }

    #[test]
    fn behind_the_gate_progress_leads_around_the_frame() {
        let o = objective(GateProgressParams::default());
        // Just behind gate 0 (x = 0.3): moving further behind toward its centre line is not
        // progress; moving out sideways beyond the frame is.
        let (toward_center, _) = evaluate(&o, &[0.3, 0.2], 0.3);
        let (sideways, _) = evaluate_at(&o, &[(0.3, 0.3), (0.3, 0.9)]);
        assert!(
            sideways < 0.0 && sideways < toward_center,
            "{sideways} {toward_center}"
        );
    }
}
