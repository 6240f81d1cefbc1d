//! Tests of the planner's pieces: the ramp-up's node coordinate, a warm start from its own plan,
//! the PSD projection.

use super::psd::project_psd;
use super::*;
use crate::model::{INPUT_DIM, QuadParams, T, W};
use crate::track::Track;

#[test]
fn ramp_follows_cpcs_node_coordinate() {
    // CPC counts node k of N as k · L / N metres: the limits reach their full values at node
    // 35 N / L, whatever the segments' lengths, and grow linearly in the node index before.
    let p = PlanProblem::cpc_split_s();
    let layout = p.layout(&p.spread(&p.segment_lengths()));
    let length: f64 = p.segment_lengths().iter().sum();
    let (_, hi) = p.bounds(&layout);
    let rate_xy = |k: usize| hi[layout.x(k) + W];
    let node_at = |m: f64| (m / length * layout.n as f64).round() as usize;
    assert!((rate_xy(0) - 4.5).abs() < 1e-12);
    let half = node_at(17.5);
    let expected = 4.5 + (15.0 - 4.5) * (half as f64 * length / layout.n as f64) / 35.0;
    assert!((rate_xy(half) - expected).abs() < 1e-9, "{}", rate_xy(half));
    let full = node_at(35.0) + 1;
    assert!((rate_xy(full) - 15.0).abs() < 1e-12);
    assert!((hi[layout.x(full) + T] - p.quad.thrust_max_n).abs() < 1e-12);
    assert!(rate_xy(full - 2) < 15.0);
}

#[test]
fn a_plans_own_trajectory_warm_starts_it_where_it_was() {
    // Both input conventions: CPC's held thrusts and the rate inputs of a track's plan.
    let track = Track::resolve("circle").unwrap();
    for problem in [
        PlanProblem {
            intervals: 60,
            ..PlanProblem::cpc_split_s()
        },
        PlanProblem::for_track(&track, 1, &QuadParams::default(), 1.0),
    ] {
        let layout = problem.layout(&problem.spread(&problem.segment_lengths()));
        let mut z = problem.initial_guess(&layout, 6.0);
        // Inputs that differ from interval to interval, the thrusts following them as the
        // solver's convention has it, so that an off-by-one interval shows.
        for k in 0..layout.n {
            for i in 0..INPUT_DIM {
                let u = layout.u(k) + i;
                if problem.thrust_is_input {
                    z[u] = 2.0 + 0.01 * k as f64 + 0.1 * i as f64;
                    z[layout.x(k + 1) + T + i] = z[u];
                } else {
                    z[u] = (k % 7) as f64 - 3.0 + i as f64;
                }
            }
        }
        let (lo, hi) = problem.bounds(&layout);
        let plan = finish(&problem, &layout, &z, &lo, &hi, 0, false, Instant::now());
        let passes = problem.passing_times(&plan.trajectory).unwrap();
        let durations: Vec<f64> = (0..layout.per_segment.len())
            .map(|s| z[layout.t(s)])
            .collect();
        let mut end = 0.0;
        for (s, d) in durations.iter().enumerate() {
            end += d;
            assert!((passes[s] - end).abs() < 1e-9, "{}: pass {s}", problem.name);
        }
        let guess = problem.guess_from(&layout, &durations, &plan.trajectory);
        for (i, (g, v)) in guess.iter().zip(&z).enumerate() {
            // The start's free thrusts are a guess either way.
            let free = problem.free_start_thrust && (T..T + 4).contains(&i);
            assert!(
                free || (g - v).abs() < 1e-9,
                "{}: z[{i}] {g} vs {v}",
                problem.name
            );
        }
    }
}

#[test]
fn psd_projection_keeps_psd_and_drops_negative_directions() {
    // diag(2, −1) rotated by 30°: projection must be 2 v vᵀ for the first eigenvector.
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let a = [
        [2.0 * c * c - s * s, (2.0 + 1.0) * c * s],
        [(2.0 + 1.0) * c * s, 2.0 * s * s - c * c],
    ];
    let p = project_psd(&a);
    let want = [[2.0 * c * c, 2.0 * c * s], [2.0 * c * s, 2.0 * s * s]];
    for i in 0..2 {
        for j in 0..2 {
            assert!((p[i][j] - want[i][j]).abs() < 1e-12, "{p:?}");
        }
    }
}
