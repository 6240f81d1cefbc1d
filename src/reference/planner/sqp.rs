//! The SQP iteration: exact linearisation of every interval (dual numbers), the subproblem's step,
//! and the ℓ₁ merit function's backtracking line search.

use rayon::prelude::*;

use super::problem::{PlanError, PlanProblem, PlanProgress};
use super::psd::project_psd;
use super::subproblem::{build_qp, solve_qp};
use super::transcription::{
    Layout, NZ, interval_inputs, l1_defect, max_defect, shoot_packed, waypoint_excess,
};
use crate::model::{Dual, STATE_DIM, hessian_of_weighted};

/// Linearisation of one interval: defect value, Jacobian, and the PSD part of `λᵀ ∇² F`.
pub(super) struct IntervalModel {
    pub(super) defect: [f64; STATE_DIM],
    pub(super) jac: [[f64; NZ]; STATE_DIM],
    pub(super) hess: [[f64; NZ]; NZ],
}

/// The SQP's state carried across re-meshing rounds.
pub(super) struct Sqp {
    pub(super) iteration: usize,
    pub(super) penalty: f64,
}

impl Sqp {
    /// Iterates on `z` until converged or `budget` iterations; returns whether it converged.
    #[expect(
        clippy::too_many_arguments,
        reason = "the loop's tolerances and reporting"
    )]
    pub(super) fn run(
        &mut self,
        problem: &PlanProblem,
        layout: &Layout,
        z: &mut Vec<f64>,
        defect_tol: f64,
        time_tol: f64,
        budget: usize,
        on_iteration: &mut dyn FnMut(PlanProgress),
        max_iterations: usize,
    ) -> Result<bool, PlanError> {
        let (lo, hi) = problem.bounds(layout);
        for (v, (l, h)) in z.iter_mut().zip(lo.iter().zip(&hi)) {
            *v = v.clamp(*l, *h);
        }
        let total_time =
            |z: &[f64]| -> f64 { (0..layout.per_segment.len()).map(|s| z[layout.t(s)]).sum() };
        let mut multipliers = vec![0.0; layout.n * STATE_DIM];
        let mut previous_time = f64::INFINITY;
        for _ in 0..budget {
            self.iteration += 1;
            let iteration = self.iteration;
            let models = linearise(problem, layout, z, &multipliers);
            let qp = build_qp(problem, layout, z, &lo, &hi, &models);
            let (step, duals) =
                solve_qp(&qp).map_err(|status| PlanError::Qp { iteration, status })?;

            // ℓ₁ merit: total time + penalty · (Σ|defect| + Σ waypoint excess); the QP step
            // keeps bounds and cones (the cones are linear in the positions, so the full step
            // meets them and the excess shrinks at least in proportion to the step).
            let max_dual = duals.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
            self.penalty = self.penalty.max(2.0 * max_dual + 1.0);
            let infeasibility = l1_defect_of(&models) + waypoint_excess(problem, layout, z);
            let merit0 = total_time(z) + self.penalty * infeasibility;
            let slope = total_time(&step) - self.penalty * infeasibility;
            let mut alpha = 1.0;
            let mut candidate;
            loop {
                candidate = z
                    .iter()
                    .zip(&step)
                    .map(|(a, d)| a + alpha * d)
                    .collect::<Vec<_>>();
                let merit = total_time(&candidate)
                    + self.penalty
                        * (l1_defect(problem, layout, &candidate)
                            + waypoint_excess(problem, layout, &candidate));
                if merit <= merit0 + 1e-4 * alpha * slope.min(0.0) || alpha < 1e-3 {
                    break;
                }
                alpha *= 0.5;
            }
            for (m, d) in multipliers.iter_mut().zip(&duals) {
                *m += alpha * (d - *m);
            }
            *z = candidate;
            let now_time = total_time(z);
            let max_defect = max_defect(problem, layout, z);
            on_iteration(PlanProgress {
                iteration,
                max_iterations,
                total_time_s: now_time,
                max_defect,
                step: alpha,
            });
            if max_defect < defect_tol
                && waypoint_excess(problem, layout, z) < defect_tol
                && (previous_time - now_time).abs() < time_tol
            {
                return Ok(true);
            }
            previous_time = now_time;
        }
        Ok(false)
    }
}

fn l1_defect_of(models: &[IntervalModel]) -> f64 {
    models.iter().flat_map(|m| m.defect).map(f64::abs).sum()
}

fn linearise(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    multipliers: &[f64],
) -> Vec<IntervalModel> {
    (0..layout.n)
        .into_par_iter()
        .map(|k| {
            let c = problem.quad.constants::<Dual<Dual<f64, NZ>, 1>>();
            let how = problem.shooting(layout, k);
            let w: [f64; STATE_DIM] = std::array::from_fn(|i| multipliers[k * STATE_DIM + i]);
            let (value, jac, hess) = hessian_of_weighted(
                |v| shoot_packed(&c, v, how),
                &interval_inputs(layout, z, k),
                &w,
            );
            let x1 = layout.x(k + 1);
            IntervalModel {
                defect: std::array::from_fn(|i| value[i] - z[x1 + i]),
                jac,
                hess: project_psd(&hess),
            }
        })
        .collect()
}
