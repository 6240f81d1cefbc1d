//! Initial guesses: the straight line flown at the guess speed, or an earlier trajectory (a warm
//! start) sampled onto the mesh, and the re-mesh that carries an iterate to new interval counts.

use glam::DVec3;

use super::WARM_START_REACH_M;
use super::problem::{PlanError, PlanProblem};
use super::transcription::Layout;
use crate::model::{INPUT_DIM, P, STATE_DIM, T, position_of};
use crate::reference::{Sample, Trajectory};

impl PlanProblem {
    /// When `from` passes each waypoint, in order: the first closest approach within reach
    /// ([`WARM_START_REACH_M`]) at or after the previous one's, s from `from`'s start.
    pub(super) fn passing_times(&self, from: &Trajectory) -> Result<Vec<f64>, PlanError> {
        let s = &from.samples;
        let start = DVec3::from_slice(&self.start[P..P + 3]);
        match s.first() {
            Some(first) if position_of(&first.x).distance(start) <= WARM_START_REACH_M => {}
            _ => {
                return Err(PlanError::WarmStart(format!(
                    "does not start within {WARM_START_REACH_M} m of the start {start}"
                )));
            }
        }
        let reach = WARM_START_REACH_M.max(self.tolerance_m + 0.5 * WARM_START_REACH_M);
        let mut i = 0;
        let mut times = Vec::with_capacity(self.waypoints.len());
        for (n, w) in self.waypoints.iter().enumerate() {
            let dist = |j: usize| position_of(&s[j].x).distance(*w);
            // A NaN position is never within reach.
            while i < s.len() && dist(i).partial_cmp(&reach) != Some(std::cmp::Ordering::Less) {
                i += 1;
            }
            if i == s.len() {
                return Err(PlanError::WarmStart(format!(
                    "does not pass waypoint {n} ({w}) within {reach} m, in order"
                )));
            }
            while i + 1 < s.len() && dist(i + 1) < dist(i) {
                i += 1;
            }
            times.push(s[i].t - s[0].t);
        }
        Ok(times)
    }

    /// An initial guess on `layout` from the trajectory `from`, its segments lasting `durations`:
    /// `from` in the solver's convention (with thrust as the input, each interval holds the
    /// thrust `from` holds from its start, and a node's thrust is the previous interval's),
    /// sampled onto the layout; the fixed part of the start state is the problem's.
    pub(super) fn guess_from(
        &self,
        layout: &Layout,
        durations: &[f64],
        from: &Trajectory,
    ) -> Vec<f64> {
        let mut z = if self.thrust_is_input {
            let held = Trajectory {
                samples: from
                    .samples
                    .iter()
                    .map(|a| Sample {
                        t: a.t,
                        x: a.x,
                        u: std::array::from_fn(|i| a.x[T + i]),
                    })
                    .collect(),
            };
            let mut z = sample_onto(layout, durations, &held);
            for k in 0..layout.n {
                let (x, u) = (layout.x(k + 1), layout.u(k));
                z.copy_within(u..u + INPUT_DIM, x + T);
            }
            z
        } else {
            sample_onto(layout, durations, from)
        };
        let fixed = if self.free_start_thrust { T } else { STATE_DIM };
        z[..fixed].copy_from_slice(&self.start[..fixed]);
        z
    }

    /// A straight-line initial guess flown at the guess speed, level, at hover thrust.
    pub(super) fn initial_guess(&self, layout: &Layout, speed: f64) -> Vec<f64> {
        let mut z = vec![0.0; layout.len()];
        let mut points = vec![DVec3::from_slice(&self.start[P..P + 3])];
        points.extend(&self.waypoints);
        let hover = self.quad.hover_thrust_n();
        let mut k = 0;
        for (s, &n_s) in layout.per_segment.iter().enumerate() {
            let (a, b) = (points[s], points[s + 1]);
            let duration = (a.distance(b) / speed).max(0.2);
            z[layout.t(s)] = duration;
            let v = (b - a) / duration;
            for i in 0..n_s {
                let p = a + (b - a) * (i as f64 / n_s as f64);
                let x = layout.x(k + i);
                z[x..x + 3].copy_from_slice(&p.to_array());
                if k + i > 0 {
                    z[x + 3..x + 6].copy_from_slice(&v.to_array());
                }
                z[x + 6..x + 10].copy_from_slice(&self.start[6..10]);
                z[x + T..x + T + 4].fill(hover);
            }
            k += n_s;
        }
        if self.thrust_is_input {
            for k in 0..layout.n {
                z[layout.u(k)..layout.u(k) + INPUT_DIM].fill(hover);
            }
        }
        let x = layout.x(layout.n);
        z[x..x + 3].copy_from_slice(&points[points.len() - 1].to_array());
        z[x + 6..x + 10].copy_from_slice(&self.start[6..10]);
        z[x + T..x + T + 4].fill(hover);
        z[..STATE_DIM].copy_from_slice(&self.start);
        z
    }
}

/// The iterate `z` on `old` carried over to the mesh `new` (same segments, other interval
/// counts).
pub(super) fn remesh(old: &Layout, z: &[f64], new: &Layout) -> Vec<f64> {
    let durations: Vec<f64> = (0..old.per_segment.len()).map(|s| z[old.t(s)]).collect();
    let samples = old
        .node_times(&durations)
        .into_iter()
        .enumerate()
        .map(|(k, t)| Sample {
            t,
            x: std::array::from_fn(|i| z[old.x(k) + i]),
            u: if k < old.n {
                std::array::from_fn(|i| z[old.u(k) + i])
            } else {
                [0.0; INPUT_DIM]
            },
        })
        .collect();
    // Node 0 too: the old node 0 (its free thrusts, if any, as optimised).
    sample_onto(new, &durations, &Trajectory { samples })
}

/// The trajectory `from` on `layout` with segments lasting `durations`, from `from`'s start:
/// node states interpolated in time, each interval's input held from the sample of `from` that
/// covers the interval's start (its last sample's input is never used).
fn sample_onto(layout: &Layout, durations: &[f64], from: &Trajectory) -> Vec<f64> {
    let s = &from.samples;
    let t0 = s.first().map_or(0.0, |a| a.t);
    let mut out = vec![0.0; layout.len()];
    for (seg, &d) in durations.iter().enumerate() {
        out[layout.t(seg)] = d;
    }
    for (k, t) in layout.node_times(durations).into_iter().enumerate() {
        out[layout.x(k)..layout.x(k) + STATE_DIM].copy_from_slice(&from.state_at(t0 + t));
        if k < layout.n {
            let j = s
                .partition_point(|a| a.t <= t0 + t + 1e-12)
                .clamp(1, s.len().max(2) - 1)
                - 1;
            out[layout.u(k)..layout.u(k) + INPUT_DIM].copy_from_slice(&s[j].u);
        }
    }
    out
}
