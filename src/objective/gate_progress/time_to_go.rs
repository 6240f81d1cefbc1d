//! The time-to-go of [`GateProgressParams::time_weight`](super::GateProgressParams::time_weight): the least time in which a point mass at
//! the horizon's last state, accelerating in any direction, reaches its target gate through an
//! aim point in front of it ([`GateProgress::time_to_go`], [`GateProgress::reach`]).

use super::GateProgress;
use crate::model::{LANES, LaneMask, LanePoint, Lanes, Real, dot};
use crate::track::LaneFrame;

/// How many times [`GateProgress::reach`] tries, `0.0125 (j + 1)²` s for `j < TIME_STEPS` (up to
/// 4.05 s; closer together at the short times that tell rollouts apart).
const TIME_STEPS: u32 = 18;

/// How many times [`GateProgress::reach`] halves the interval its root lies in.
const TIME_BISECTIONS: u32 = 8;

/// Newton steps of [`GateProgress::reach`] toward the first minimum of its reach function.
const TIME_NEWTON_STEPS: u32 = 4;

/// Every lane, as mask bits.
const ALL_LANES: u32 = (1 << LANES) - 1;

impl GateProgress {
    /// Whether the time-to-go term is on (a positive weight and acceleration).
    pub(super) fn times_to_go(&self) -> bool {
        self.params.time_weight > 0.0 && self.params.time_accel_m_s2 > 0.0
    }

    /// The time-to-go from `p` at `v` to the gate (zero with the term off): a point mass
    /// accelerating at up to `time_accel_m_s2` in any direction flies first to the point on the
    /// gate's axis `time_aim_m` in front of the centre (or, closer in, at its own distance in
    /// front; so the aim point meets the centre at the plane, and behind the gate is the centre),
    /// then on to the centre with the velocity it arrives at: coming at a gate from its side pays
    /// for the turn into it.
    #[inline(always)]
    pub(super) fn time_to_go(&self, frame: &LaneFrame, p: &LanePoint, v: &LanePoint) -> Lanes {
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
    pub(super) fn reach(&self, d: &LanePoint, v: &LanePoint) -> (Lanes, LanePoint) {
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
}
