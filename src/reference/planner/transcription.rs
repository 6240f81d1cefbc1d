//! The transcription by multiple shooting: the decision vector's layout (nodes' states,
//! intervals' inputs, segments' durations), the mesh spread over the segments, one shooting
//! interval's map, and the defects and waypoint misses of an iterate.

use glam::DVec3;
use rayon::prelude::*;

use super::problem::PlanProblem;
use crate::model::{Constants, INPUT_DIM, Input, P, STATE_DIM, State, T, Value, rk4};

/// Variables of one shooting interval: its start state, its input and its segment's duration.
pub(super) const NZ: usize = STATE_DIM + INPUT_DIM + 1;

/// Index layout of the decision vector: nodes' states, intervals' inputs, segments' durations.
pub(super) struct Layout {
    /// Shooting intervals.
    pub(super) n: usize,
    /// Segment of each interval.
    pub(super) segment_of: Vec<usize>,
    /// Intervals in each segment.
    pub(super) per_segment: Vec<usize>,
    /// Node index ending each segment.
    pub(super) segment_end: Vec<usize>,
    /// Ramp-up coordinate of each node, m of the waypoint polyline (see `PlanProblem::layout`).
    pub(super) distance_at: Vec<f64>,
}

impl Layout {
    #[expect(
        clippy::unused_self,
        reason = "one accessor style for every block of the layout"
    )]
    pub(super) fn x(&self, k: usize) -> usize {
        k * STATE_DIM
    }
    pub(super) fn u(&self, k: usize) -> usize {
        (self.n + 1) * STATE_DIM + k * INPUT_DIM
    }
    pub(super) fn t(&self, s: usize) -> usize {
        (self.n + 1) * STATE_DIM + self.n * INPUT_DIM + s
    }
    pub(super) fn len(&self) -> usize {
        self.t(self.per_segment.len())
    }
    /// The time of every node, from 0, when segment `s` lasts `durations[s]`.
    pub(super) fn node_times(&self, durations: &[f64]) -> Vec<f64> {
        let mut t = vec![0.0];
        for k in 0..self.n {
            let s = self.segment_of[k];
            t.push(t[k] + durations[s] / self.per_segment[s] as f64);
        }
        t
    }
    /// Global indices of interval `k`'s variables, in the order of [`NZ`].
    pub(super) fn interval(&self, k: usize) -> [usize; NZ] {
        std::array::from_fn(|i| match i {
            i if i < STATE_DIM => self.x(k) + i,
            i if i < STATE_DIM + INPUT_DIM => self.u(k) + i - STATE_DIM,
            _ => self.t(self.segment_of[k]),
        })
    }
}

impl PlanProblem {
    /// Lengths of the polyline's segments: start → first waypoint → … → last.
    pub(super) fn segment_lengths(&self) -> Vec<f64> {
        let mut points = vec![DVec3::from_slice(&self.start[P..P + 3])];
        points.extend(&self.waypoints);
        points.windows(2).map(|w| w[0].distance(w[1])).collect()
    }

    /// The intervals spread over the segments in proportion to `weights` (at least 2 each).
    pub(super) fn spread(&self, weights: &[f64]) -> Vec<usize> {
        let total: f64 = weights.iter().sum::<f64>().max(1e-9);
        weights
            .iter()
            .map(|w| ((w / total * self.intervals as f64).round() as usize).max(2))
            .collect()
    }

    pub(super) fn layout(&self, per_segment: &[usize]) -> Layout {
        let lengths = self.segment_lengths();
        let per_segment = per_segment.to_vec();
        let mut segment_of = Vec::new();
        let mut segment_end = Vec::new();
        for (s, &n_s) in per_segment.iter().enumerate() {
            segment_of.extend(std::iter::repeat_n(s, n_s));
            segment_end.push(segment_of.len());
        }
        let n = segment_of.len();
        // CPC's ramp coordinate: node k counts as k · L / N metres of the polyline of length L,
        // its N nodes being uniform in time. The final mesh is spread by time, so this is the
        // same measure; the distance actually flown lags it while the drone speeds up, and
        // ramping over that was 0.5 s slower than CPC (18.10 s).
        let length: f64 = lengths.iter().sum();
        let distance_at = (0..=n).map(|k| length * k as f64 / n as f64).collect();
        Layout {
            n,
            segment_of,
            per_segment,
            segment_end,
            distance_at,
        }
    }

    pub(super) fn shooting(&self, layout: &Layout, k: usize) -> Shooting {
        Shooting {
            intervals: layout.per_segment[layout.segment_of[k]],
            substeps: self.substeps,
            thrust_is_input: self.thrust_is_input,
        }
    }
}

/// How an interval is integrated.
#[derive(Clone, Copy)]
pub(super) struct Shooting {
    /// Intervals in the segment (the interval lasts `T_s / intervals`).
    pub(super) intervals: usize,
    /// RK4 steps per interval.
    pub(super) substeps: usize,
    /// The input is the thrust, held (CPC), instead of the thrust rate.
    pub(super) thrust_is_input: bool,
}

/// The state after one shooting interval of `duration / intervals` seconds from `x` with `u`
/// held, in `substeps` RK4 steps. Generic so that dual numbers differentiate it.
pub(super) fn shoot<S: Value>(
    c: &Constants<S>,
    x: &State<S>,
    u: &Input<S>,
    duration: S,
    how: Shooting,
) -> State<S> {
    let h = duration / S::cst((how.intervals * how.substeps) as f64);
    let mut x = *x;
    let rates = if how.thrust_is_input {
        x[T..T + 4].copy_from_slice(u);
        [S::cst(0.0); INPUT_DIM]
    } else {
        *u
    };
    for _ in 0..how.substeps {
        x = rk4(c, &x, &rates, h);
    }
    x
}

/// The interval map on its packed variables `[x, u, T_s]`.
pub(super) fn shoot_packed<S: Value>(c: &Constants<S>, z: &[S; NZ], how: Shooting) -> State<S> {
    let x: State<S> = std::array::from_fn(|i| z[i]);
    let u: Input<S> = std::array::from_fn(|i| z[STATE_DIM + i]);
    shoot(c, &x, &u, z[NZ - 1], how)
}

pub(super) fn interval_inputs(layout: &Layout, z: &[f64], k: usize) -> [f64; NZ] {
    layout.interval(k).map(|i| z[i])
}

fn interval_defect(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    k: usize,
) -> [f64; STATE_DIM] {
    let c = problem.quad.constants::<f64>();
    let next = shoot_packed(
        &c,
        &interval_inputs(layout, z, k),
        problem.shooting(layout, k),
    );
    let x1 = layout.x(k + 1);
    std::array::from_fn(|i| next[i] - z[x1 + i])
}

/// The sum of every interval's absolute defects: computed in parallel, added in interval order
/// (rayon's `sum` adds in the order its split took, which follows the thread count, and this
/// sum steers the line search).
pub(super) fn l1_defect(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    let per_interval: Vec<f64> = (0..layout.n)
        .into_par_iter()
        .map(|k| {
            interval_defect(problem, layout, z, k)
                .iter()
                .map(|d| d.abs())
                .sum::<f64>()
        })
        .collect();
    per_interval.iter().sum()
}

pub(super) fn max_defect(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    (0..layout.n)
        .into_par_iter()
        .map(|k| {
            interval_defect(problem, layout, z, k)
                .iter()
                .fold(0.0_f64, |m, d| m.max(d.abs()))
        })
        .reduce(|| 0.0, f64::max)
}

/// The distance from each waypoint to the node that must pass it.
pub(super) fn waypoint_misses<'a>(
    problem: &'a PlanProblem,
    layout: &'a Layout,
    z: &'a [f64],
) -> impl Iterator<Item = f64> + 'a {
    problem.waypoints.iter().enumerate().map(|(s, w)| {
        let x = layout.x(layout.segment_end[s]);
        DVec3::from_slice(&z[x..x + 3]).distance(*w)
    })
}

/// How far the waypoint nodes lie outside the tolerance, summed, m (zero on any iterate of a
/// cold start, which begins on the waypoints; a warm start at another tolerance begins outside).
pub(super) fn waypoint_excess(problem: &PlanProblem, layout: &Layout, z: &[f64]) -> f64 {
    waypoint_misses(problem, layout, z)
        .map(|d| (d - problem.tolerance_m).max(0.0))
        .sum()
}
