//! The time-optimal planner: the fastest dynamically feasible full-state trajectory through a list
//! of waypoints, on the shared quadrotor model.
//!
//! The problem is transcribed by multiple shooting. The route is split into segments, one per
//! waypoint; segment `s` has `n_s` shooting intervals of equal length `T_s / n_s`, and its duration
//! `T_s` is a decision variable. The last node of a segment must lie within the waypoint's tolerance
//! ball, a second-order cone. This fixed node-to-waypoint assignment with free segment times spans
//! the same trajectories as CPC's complementary progress constraints at equal node density, and it
//! keeps every constraint smooth.
//!
//! The NLP `min Σ T_s` s.t. dynamics, bounds, cones is solved by SQP: at each iterate the
//! dynamics are linearised exactly (dual numbers on the shared model), the Lagrangian's Hessian is
//! evaluated exactly per interval and projected onto the positive semidefinite cone, and the
//! convex QP/SOCP subproblem goes to clarabel. An ℓ₁ merit function with backtracking globalises.
//!
//! This file holds the entry points, the re-meshing rounds and the final checks; the problem and
//! its bounds are in `problem`, the decision vector and the shooting intervals in
//! `transcription`, the initial guesses and the re-mesh in `guess`, the SQP iteration in `sqp`,
//! its clarabel subproblem in `subproblem` and the Hessians' PSD projection in `psd`.

mod guess;
mod problem;
mod psd;
mod sqp;
mod subproblem;
mod transcription;

pub use problem::{Plan, PlanError, PlanProblem, PlanProgress, PlanSettings, Ramp};

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;

use super::{Sample, Trajectory};
use crate::model::{INPUT_DIM, Input, State, T};
use guess::remesh;
use sqp::Sqp;
use transcription::{Layout, Shooting, shoot, waypoint_misses};

/// Solves a planning problem. `on_iteration` sees every SQP iteration (for a progress bar).
///
/// # Errors
/// [`PlanError::Invalid`] for a malformed problem, [`PlanError::Qp`] when a subproblem fails.
pub fn plan(
    problem: &PlanProblem,
    settings: &PlanSettings,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    solve(problem, settings, None, on_iteration)
}

/// [`plan`] started from an earlier trajectory `from` instead of the straight-line guess: a warm
/// start after a change of tolerance, limits or mesh, or a continuation from an easier problem.
/// Each waypoint's segment starts out ending at `from`'s first closest approach to it (see
/// [`WARM_START_REACH_M`]), in order, and the nodes take `from`'s states at their times.
///
/// # Errors
/// As [`plan`]; [`PlanError::WarmStart`] when `from` does not start at the problem's start or
/// does not pass every waypoint in order.
pub fn plan_from(
    problem: &PlanProblem,
    settings: &PlanSettings,
    from: &Trajectory,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    solve(problem, settings, Some(from), on_iteration)
}

/// How near a warm start must begin to the start and come to each waypoint, m; for a waypoint
/// at least the tolerance plus half of this (a plan at a looser tolerance still qualifies).
pub const WARM_START_REACH_M: f64 = 1.0;

fn solve(
    problem: &PlanProblem,
    settings: &PlanSettings,
    from: Option<&Trajectory>,
    on_iteration: &mut dyn FnMut(PlanProgress),
) -> Result<Plan, PlanError> {
    problem.validate()?;
    let started = Instant::now();
    let (mut layout, mut z) = match from {
        None => {
            let layout = problem.layout(&problem.spread(&problem.segment_lengths()));
            let z = problem.initial_guess(&layout, settings.guess_speed_m_s);
            (layout, z)
        }
        Some(from) => {
            let passes = problem.passing_times(from)?;
            // The segments last what they last in `from` (the SQP lifts any below its bound).
            let durations: Vec<f64> = std::iter::once(0.0)
                .chain(passes.iter().copied())
                .collect::<Vec<_>>()
                .windows(2)
                .map(|w| w[1] - w[0])
                .collect();
            let layout = problem.layout(&problem.spread(&durations));
            let z = problem.guess_from(&layout, &durations, from);
            (layout, z)
        }
    };
    let mut sqp = Sqp {
        iteration: 0,
        penalty: 10.0,
    };
    // Intervals are first spread by length (by time, from a warm start); once the segment times
    // are known they are re-spread by time, so that every interval lasts about as long (what
    // CPC's uniform step gives). Coarse intervals where the drone turns slowly around would
    // otherwise cost agility.
    for round in 0..=REMESH_ROUNDS {
        let last = round == REMESH_ROUNDS;
        let (time_tol, budget) = if last {
            (
                settings.time_tol_s,
                settings.max_iterations.saturating_sub(sqp.iteration),
            )
        } else {
            (
                REMESH_TIME_TOL_S,
                REMESH_ITERATIONS.min(settings.max_iterations / 4),
            )
        };
        let converged = sqp.run(
            problem,
            &layout,
            &mut z,
            settings.defect_tol,
            time_tol,
            budget,
            &mut *on_iteration,
            settings.max_iterations,
        )?;
        if last {
            let (lo, hi) = problem.bounds(&layout);
            return Ok(finish(
                problem,
                &layout,
                &z,
                &lo,
                &hi,
                sqp.iteration,
                converged,
                started,
            ));
        }
        let durations: Vec<f64> = (0..layout.per_segment.len())
            .map(|s| z[layout.t(s)])
            .collect();
        let new_layout = problem.layout(&problem.spread(&durations));
        z = remesh(&layout, &z, &new_layout);
        layout = new_layout;
    }
    unreachable!("the last round returns")
}

/// Re-meshing rounds before the final solve.
const REMESH_ROUNDS: usize = 2;
/// SQP iterations per re-meshing round at most.
const REMESH_ITERATIONS: usize = 40;
/// A re-meshing round ends when the total time improves by less than this per iteration, s.
const REMESH_TIME_TOL_S: f64 = 2e-3;

#[expect(
    clippy::too_many_arguments,
    reason = "the solver's final state, checked once"
)]
fn finish(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    lo: &[f64],
    hi: &[f64],
    iterations: usize,
    converged: bool,
    started: Instant,
) -> Plan {
    let solve_s = started.elapsed().as_secs_f64();
    let mut samples = Vec::with_capacity(layout.n + 1);
    let mut t = 0.0;
    for k in 0..=layout.n {
        let mut x: State<f64> = std::array::from_fn(|i| z[layout.x(k) + i]);
        let mut u: Input<f64> = if k < layout.n {
            std::array::from_fn(|i| z[layout.u(k) + i])
        } else {
            [0.0; INPUT_DIM]
        };
        if problem.thrust_is_input {
            // In the state convention: the held thrust in the state, zero thrust rate.
            if k < layout.n {
                x[T..T + 4].copy_from_slice(&u);
            }
            u = [0.0; INPUT_DIM];
        }
        samples.push(Sample { t, x, u });
        if k < layout.n {
            let s = layout.segment_of[k];
            t += z[layout.t(s)] / layout.per_segment[s] as f64;
        }
    }
    let max_limit_violation = (0..z.len())
        .map(|i| (lo[i] - z[i]).max(z[i] - hi[i]).max(0.0))
        .fold(0.0, f64::max);
    let max_waypoint_miss_m = waypoint_misses(problem, layout, z).fold(0.0, f64::max);
    let c = problem.quad.constants::<f64>();
    let max_dynamics_defect_m = (0..layout.n)
        .into_par_iter()
        .map(|k| {
            let (a, b) = (&samples[k], &samples[k + 1]);
            let steps = ((b.t - a.t) / 1e-3).ceil().max(1.0) as usize;
            let how = Shooting {
                intervals: 1,
                substeps: steps,
                thrust_is_input: false,
            };
            let end = shoot(&c, &a.x, &a.u, b.t - a.t, how);
            DVec3::from_slice(&end[..3]).distance(DVec3::from_slice(&b.x[..3]))
        })
        .reduce(|| 0.0, f64::max);
    Plan {
        total_time_s: t,
        trajectory: Trajectory { samples },
        iterations,
        converged,
        max_waypoint_miss_m,
        max_limit_violation,
        max_dynamics_defect_m,
        solve_s,
    }
}

#[cfg(test)]
mod tests;
