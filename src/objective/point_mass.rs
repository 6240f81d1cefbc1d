//! The cost-to-go of gate progress: the least time a point mass needs to fly from a state through
//! the next gates, computed online from the gates alone (no reference).
//!
//! The model is the one of Teissing, Novosad, Pěnička and Saska, "Real-time planning of
//! minimum-time trajectories for agile UAV flight" (RA-L 2024), written anew from the paper: each
//! axis is a double integrator whose acceleration is bounded (the vertical one by what the thrust
//! gives above gravity, and gravity below), and a segment between two states takes the longest of
//! the three axes' bang-bang times. The velocities at which the gates are crossed are chosen to
//! minimise the time of a lap ([`GatePlan::optimise`]), and the time from a gate on through the
//! gates after it is a table ([`GatePlan::tail_s`]); a rollout's last state is charged only the
//! closed-form time to its target gate at that gate's velocity ([`time_to_state`]) plus the
//! table's tail.

use crate::model::{Lanes, Real};

/// What the point mass can accelerate with, m/s²: its thrust's acceleration in any direction
/// (the quadrotor's rotors together, over its mass), less gravity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Accel {
    /// The largest acceleration the thrust gives, in any direction.
    pub thrust: f64,
    /// Gravity, downward.
    pub gravity: f64,
}

/// How the thrust is shared between the three axes of a segment's frame (along the segment, and
/// two across it), each a unit vector: the time is the least over these shares, so the model
/// turns with the geometry instead of favouring the world's axes.
const SHARES: [[f32; 3]; 4] = [
    [0.905, 0.302, 0.302],
    [0.302, 0.905, 0.302],
    [0.302, 0.302, 0.905],
    [0.577, 0.577, 0.577],
];

/// A vector of one lane-block of points: x, y, z.
pub type LaneVec = [Lanes; 3];

/// The least time in which a double integrator `d` short of its target and moving at `v0`
/// reaches it moving at `v1`, with its acceleration in `[-down, up]`: bang-bang, accelerating
/// one way and then the other through a peak (or lowest) speed `vm`. Both orders are tried, and
/// for each the root `vm` that keeps both phases of non-negative length (within rounding); the
/// quicker valid one is taken.
#[inline(always)]
#[must_use]
pub fn axis_time(d: Lanes, v0: Lanes, v1: Lanes, up: Lanes, down: Lanes) -> Lanes {
    let (zero, half) = (Lanes::splat(0.0), Lanes::splat(0.5));
    let inf = Lanes::splat(f32::MAX);
    let (v0s, v1s) = (v0 * v0, v1 * v1);
    let tol = Lanes::splat(1e-3) * (Lanes::splat(1.0) + v0.abs() + v1.abs());
    let k = half / up + half / down;
    // Up first, then down: d = (vm² − v0²) / 2up + (vm² − v1²) / 2down with vm ≥ v0, v1; the
    // time grows with vm, so the smaller root if it is valid.
    let r = (d + half * v0s / up + half * v1s / down) / k;
    let s = r.max(zero).sqrt();
    let floor = v0.max(v1) - tol;
    let vm = Lanes::select(floor.le(-s), -s, s);
    let t_up = (vm - v0).max(zero) / up + (vm - v1).max(zero) / down;
    let t_up = Lanes::select(zero.le(r).and(floor.le(vm)), t_up, inf);
    // Down first, then up: vm ≤ v0, v1; the time falls with vm, so the larger root if valid.
    let r = (-d + half * v0s / down + half * v1s / up) / k;
    let s = r.max(zero).sqrt();
    let ceiling = v0.min(v1) + tol;
    let vm = Lanes::select(s.le(ceiling), s, -s);
    let t_down = (v0 - vm).max(zero) / down + (v1 - vm).max(zero) / up;
    let t_down = Lanes::select(zero.le(r).and(vm.le(ceiling)), t_down, inf);
    t_up.min(t_down)
}

/// The point mass's time from `p0` at `v0` to `p1` at `v1`: in the frame of the segment (along
/// it, across it horizontally, and the third axis), each axis a double integrator bounded by its
/// share of the thrust with gravity's component added, the slowest axis's time; the least over
/// the [`SHARES`].
#[inline(always)]
#[must_use]
pub fn time_to_state(p0: &LaneVec, v0: &LaneVec, p1: &LaneVec, v1: &LaneVec, a: Accel) -> Lanes {
    let (zero, one) = (Lanes::splat(0.0), Lanes::splat(1.0));
    let d: LaneVec = std::array::from_fn(|i| p1[i] - p0[i]);
    let length = dot(&d, &d).sqrt();
    // Along the segment (along x where there is none).
    let short = length.lt(Lanes::splat(1e-4));
    let inv = one / length.max(Lanes::splat(1e-4));
    let e1: LaneVec = [
        Lanes::select(short, one, d[0] * inv),
        Lanes::select(short, zero, d[1] * inv),
        Lanes::select(short, zero, d[2] * inv),
    ];
    // Across it horizontally (along y for a vertical segment), and the third axis.
    let across = (e1[0] * e1[0] + e1[1] * e1[1]).sqrt();
    let vertical = across.lt(Lanes::splat(1e-4));
    let inv = one / across.max(Lanes::splat(1e-4));
    let e2: LaneVec = [
        Lanes::select(vertical, zero, -e1[1] * inv),
        Lanes::select(vertical, one, e1[0] * inv),
        zero,
    ];
    let e3: LaneVec = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let axes = [e1, e2, e3];
    let dist = [length, zero, zero];
    let (thrust, g) = (a.thrust as f32, Lanes::splat(a.gravity as f32));
    let least = Lanes::splat(0.5);
    let mut best = Lanes::splat(f32::MAX);
    for share in SHARES {
        let mut slowest = zero;
        for (i, e) in axes.iter().enumerate() {
            let bound = Lanes::splat(share[i] * thrust);
            // Gravity pulls along −z: the axis's reach is its share of thrust, shifted by it.
            let up = (bound - g * e[2]).max(least);
            let down = (bound + g * e[2]).max(least);
            let t = axis_time(dist[i], dot(v0, e), dot(v1, e), up, down);
            slowest = slowest.max(t);
        }
        best = best.min(slowest);
    }
    best
}

/// The dot product of two lane vectors.
#[inline(always)]
fn dot(a: &LaneVec, b: &LaneVec) -> Lanes {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The same for one state, in `f64` at the caller (computed in lanes: one code for both).
#[must_use]
pub fn time_between(p0: [f64; 3], v0: [f64; 3], p1: [f64; 3], v1: [f64; 3], a: Accel) -> f64 {
    let splat = |v: [f64; 3]| v.map(|x| Lanes::splat(x as f32));
    f64::from(time_to_state(&splat(p0), &splat(v0), &splat(p1), &splat(v1), a).lane(0))
}

/// The velocities a pattern search tries from `v` with step `step`, m/s: along each axis either
/// way, faster and slower, and turned left and right about the vertical by `step / |v|` rad.
fn moves(v: [f64; 3], step: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(10);
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut m = v;
            m[axis] += sign * step;
            out.push(m);
        }
    }
    let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if speed > 1e-6 {
        for sign in [-1.0, 1.0] {
            let k = 1.0 + sign * step / speed;
            out.push(v.map(|c| c * k));
            let (s, c) = (sign * step / speed).sin_cos();
            out.push([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]);
        }
    }
    out
}

/// The velocities at which a lap's gates are crossed and the time from each gate to the next:
/// the point mass's racing line through the gates. A lap is closed (the last gate leads to the
/// first); a race's finish is an open chain ([`GatePlan::finish`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GatePlan {
    /// Gate centres.
    pub positions: Vec<[f64; 3]>,
    /// The velocity through each gate.
    pub velocities: Vec<[f64; 3]>,
    /// The time from gate `i` (at its velocity) to gate `i + 1` (at its), s: one per gate on a
    /// lap, one fewer on an open chain.
    pub segment_s: Vec<f64>,
    /// The bounds it was planned with.
    pub accel: Accel,
    /// An open chain: the first gate's velocity is given, and nothing follows the last.
    pub open: bool,
}

impl GatePlan {
    /// The racing line through the gates at `positions` (in race order, a closed lap) with unit
    /// normals `normals` (the direction of flight through each): every gate crossed along its
    /// normal at each of `speed_guesses` to start, the velocities refined
    /// ([`GatePlan::optimise`]), and the quickest lap kept (the search finds a local optimum).
    ///
    /// # Panics
    /// Without any speed guess.
    #[must_use]
    pub fn new(
        positions: &[[f64; 3]],
        normals: &[[f64; 3]],
        speed_guesses: &[f64],
        accel: Accel,
    ) -> Self {
        let from = |speed: f64| {
            let mut plan = Self {
                segment_s: vec![0.0; positions.len()],
                positions: positions.to_vec(),
                velocities: normals.iter().map(|n| n.map(|c| c * speed)).collect(),
                accel,
                open: false,
            };
            plan.optimise(400);
            plan
        };
        speed_guesses
            .iter()
            .map(|&s| from(s))
            .min_by(|a, b| a.lap_s().total_cmp(&b.lap_s()))
            .expect("at least one guess")
    }

    /// The line through a race's last gates, `positions` (a chain that ends there), entered
    /// through the first at `velocities[0]`: the other velocities refined from `velocities`
    /// ([`GatePlan::optimise`]) for a race that flies on nowhere, so the last gate is crossed at
    /// whatever velocity is quickest.
    ///
    /// # Panics
    /// When the two differ in length.
    #[must_use]
    pub fn finish(positions: &[[f64; 3]], velocities: Vec<[f64; 3]>, accel: Accel) -> Self {
        assert_eq!(positions.len(), velocities.len(), "a velocity per gate");
        let mut plan = Self {
            segment_s: Vec::new(),
            positions: positions.to_vec(),
            velocities,
            accel,
            open: true,
        };
        plan.optimise(400);
        plan
    }

    /// The segments: every gate's on a lap, all but the last's on an open chain.
    fn segments(&self) -> usize {
        self.positions.len() - usize::from(self.open)
    }

    /// The time of gate `i`'s segment with gate `i`'s velocity `vi` and the next gate's `vj`.
    fn segment(&self, i: usize, vi: [f64; 3], vj: [f64; 3]) -> f64 {
        let j = (i + 1) % self.positions.len();
        time_between(self.positions[i], vi, self.positions[j], vj, self.accel)
    }

    /// The same gate velocities, each segment's time taken at `accel` (a line chosen at one
    /// acceleration, timed at another).
    #[must_use]
    pub fn retimed(mut self, accel: Accel) -> Self {
        self.accel = accel;
        self.update_segments();
        self
    }

    /// Recomputes every segment's time.
    fn update_segments(&mut self) {
        let n = self.positions.len();
        self.segment_s = (0..self.segments())
            .map(|i| self.segment(i, self.velocities[i], self.velocities[(i + 1) % n]))
            .collect();
    }

    /// The lap's time.
    #[must_use]
    pub fn lap_s(&self) -> f64 {
        self.segment_s.iter().sum()
    }

    /// Refines the gate velocities to shorten the lap: `rounds` sweeps of a pattern search over
    /// each gate's velocity (the two segments meeting at a gate are all its velocity changes).
    /// The moves are along each axis, faster or slower, and turned left or right, each step
    /// halved when no move helps: the lap time is a max of per-axis bang-bang times, piecewise
    /// smooth with kinks where two axes bind, on which moves along one axis alone stall. An open
    /// chain keeps its first velocity, and its last gate has only the segment into it.
    pub fn optimise(&mut self, rounds: usize) {
        let n = self.positions.len();
        let mut step = vec![4.0f64; n];
        if self.open {
            step[0] = 0.0;
        }
        self.update_segments();
        for _ in 0..rounds {
            for i in usize::from(self.open)..n {
                let before = (i + n - 1) % n;
                let last = self.open && i + 1 == n;
                let around = |v: [f64; 3]| {
                    let out = if last {
                        0.0
                    } else {
                        self.segment(i, v, self.velocities[(i + 1) % n])
                    };
                    self.segment(before, self.velocities[before], v) + out
                };
                let mut best = (around(self.velocities[i]), None);
                for v in moves(self.velocities[i], step[i]) {
                    let t = around(v);
                    if t < best.0 - 1e-9 {
                        best = (t, Some(v));
                    }
                }
                match best.1 {
                    Some(v) => self.velocities[i] = v,
                    None => step[i] *= 0.5,
                }
            }
            if step.iter().all(|&s| s < 1e-3) {
                break;
            }
        }
        self.update_segments();
    }

    /// The time from gate `from` to gate `to` (indices counted on through the laps, `to` may lie
    /// before `from`: then it is negative), each at its velocity, s: what a rollout that has
    /// reached `from` still has to fly to reach `to`, whichever gates it passed on the way.
    #[must_use]
    pub fn tail_s(&self, from: usize, to: usize) -> f64 {
        let n = self.positions.len();
        signed_span(from, to, |k| self.segment_s[k % n])
    }
}

/// The sum of `segment_s(k)` from `from` up to `to`, negated when `to` lies before `from`.
pub fn signed_span(from: usize, to: usize, segment_s: impl Fn(usize) -> f64) -> f64 {
    let span = |a: usize, b: usize| (a..b).map(&segment_s).sum::<f64>();
    if to >= from {
        span(from, to)
    } else {
        -span(to, from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: Accel = Accel {
        thrust: 20.0,
        gravity: 0.0,
    };

    /// The acceleration along a segment with the share that favours it.
    const ALONG: f64 = 0.905 * 20.0;

    fn t(p0: [f64; 3], v0: [f64; 3], p1: [f64; 3], v1: [f64; 3]) -> f64 {
        time_between(p0, v0, p1, v1, A)
    }

    #[test]
    fn from_rest_to_rest_the_point_mass_accelerates_half_way_and_brakes_the_rest() {
        // 10 m, rest to rest: 2 √(d/a), a the thrust's share along the segment.
        let got = t([0.0; 3], [0.0; 3], [10.0, 0.0, 0.0], [0.0; 3]);
        assert!((got - 2.0 * (10.0 / ALONG).sqrt()).abs() < 1e-4, "{got}");
        // Backwards, and along any direction, the same: the frame turns with the segment.
        let back = t([10.0, 0.0, 0.0], [0.0; 3], [0.0; 3], [0.0; 3]);
        let diagonal = t([0.0; 3], [0.0; 3], [6.0, 8.0, 0.0], [0.0; 3]);
        assert!((back - got).abs() < 1e-4, "{back}");
        assert!((diagonal - got).abs() < 1e-4, "{diagonal}");
    }

    #[test]
    fn arriving_at_the_speed_of_a_flat_out_run_takes_the_run_s_time() {
        // From rest, 10 m flat out: √(2d/a), arriving at a √(2d/a).
        let run = (20.0 / ALONG).sqrt();
        let got = t(
            [0.0; 3],
            [0.0; 3],
            [10.0, 0.0, 0.0],
            [ALONG * run, 0.0, 0.0],
        );
        assert!((got - run).abs() < 1e-3, "{got} vs {run}");
        // At 10 m/s, 10 m to go at 10 m/s: not d / v = 1 s, but speeding up to
        // vm = √(a d + v²) and back, 2 (vm − v) / a.
        let cruise = t(
            [0.0; 3],
            [10.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
        );
        let vm = (ALONG * 10.0 + 100.0f64).sqrt();
        assert!(
            (cruise - 2.0 * (vm - 10.0) / ALONG).abs() < 1e-4,
            "{cruise}"
        );
    }

    #[test]
    fn turning_costs_the_velocity_across_and_gravity_slows_a_climb() {
        // Arriving across the segment takes the time to build that velocity on the slower axis.
        let straight = t([0.0; 3], [0.0; 3], [10.0, 0.0, 0.0], [0.0; 3]);
        let across = t([0.0; 3], [0.0; 3], [10.0, 0.0, 0.0], [0.0, 15.0, 0.0]);
        assert!(across > straight, "{across} vs {straight}");
        let g = Accel {
            thrust: 20.0,
            gravity: 9.81,
        };
        let climb = time_between([0.0; 3], [0.0; 3], [0.0, 0.0, 10.0], [0.0; 3], g);
        let dive = time_between([0.0, 0.0, 10.0], [0.0; 3], [0.0; 3], [0.0; 3], g);
        let level = time_between([0.0; 3], [0.0; 3], [10.0, 0.0, 0.0], [0.0; 3], g);
        // Up at a − g, braking at a + g: d = vm²/2 (1/(a − g) + 1/(a + g)).
        let (up, down) = (ALONG - 9.81, ALONG + 9.81);
        let vm = (10.0 / (0.5 / up + 0.5 / down)).sqrt();
        assert!((climb - (vm / up + vm / down)).abs() < 1e-3, "{climb}");
        assert!(
            (dive - climb).abs() < 1e-3,
            "braking a dive is the climb's mirror"
        );
        assert!(climb > level + 0.1, "{climb} vs {level}");
    }

    #[test]
    fn overshooting_costs_the_turn_back() {
        // Moving away at 10 m/s from a target 5 m behind: brake, then come back.
        let away = t([0.0; 3], [10.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [0.0; 3]);
        let toward = t([0.0; 3], [-10.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [0.0; 3]);
        assert!(away > toward + 0.9, "{away} vs {toward}");
    }

    #[test]
    fn the_planned_lap_is_quicker_than_crossing_every_gate_at_a_guess() {
        // A square of gates 10 m apart, flown counter-clockwise.
        let positions = vec![
            [10.0, 0.0, 2.0],
            [10.0, 10.0, 2.0],
            [0.0, 10.0, 2.0],
            [0.0, 0.0, 2.0],
        ];
        let normals = [
            [0.0, 1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0],
        ];
        let mut guessed = GatePlan {
            segment_s: vec![0.0; 4],
            positions: positions.clone(),
            velocities: normals.iter().map(|n| n.map(|c| c * 5.0)).collect(),
            accel: A,
            open: false,
        };
        guessed.update_segments();
        let plan = GatePlan::new(&positions, &normals, &[5.0], A);
        assert!(
            plan.lap_s() < guessed.lap_s() - 0.1,
            "{} vs {}",
            plan.lap_s(),
            guessed.lap_s()
        );
        // Every gate is crossed forward, at speed.
        for (v, n) in plan.velocities.iter().zip(&normals) {
            let along: f64 = v.iter().zip(n).map(|(a, b)| a * b).sum();
            assert!(along > 3.0, "{v:?} through a gate facing {n:?}");
        }
        assert!((plan.tail_s(1, 3) - plan.segment_s[1] - plan.segment_s[2]).abs() < 1e-12);
        assert!(
            (plan.tail_s(3, 7) - plan.lap_s()).abs() < 1e-9,
            "wraps around"
        );
        assert!(
            (plan.tail_s(3, 1) + plan.tail_s(1, 3)).abs() < 1e-12,
            "backwards"
        );
        // A race that ends at the last gate: from the first at the lap's velocity, the
        // finish is crossed faster than the lap's line, which sets up the turn that follows, and
        // the three legs to it take less time.
        let finish = GatePlan::finish(&positions, plan.velocities.clone(), A);
        let kept = (0..3).all(|i| (finish.velocities[0][i] - plan.velocities[0][i]).abs() < 1e-12);
        assert!(kept, "the first gate's velocity is given");
        assert_eq!(finish.segment_s.len(), 3);
        let speed = |v: [f64; 3]| v.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!(
            speed(finish.velocities[3]) > speed(plan.velocities[3]) + 1.0,
            "{:?} vs {:?}",
            finish.velocities[3],
            plan.velocities[3]
        );
        let legs: f64 = plan.segment_s[..3].iter().sum();
        assert!(finish.lap_s() < legs - 0.05, "{} vs {legs}", finish.lap_s());
    }
}
