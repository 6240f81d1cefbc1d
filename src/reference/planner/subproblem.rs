//! The SQP's convex subproblem in clarabel's form: the projected Hessians, the linearised
//! dynamics as equalities, the bounds as inequalities and the waypoint balls as second-order
//! cones; and its solve.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};

use super::problem::PlanProblem;
use super::sqp::IntervalModel;
use super::transcription::{Layout, NZ};
use crate::model::{P, STATE_DIM, T};

/// A QP in clarabel's form: `min ½ dᵀPd + qᵀd` s.t. `A d + s = b`, `s ∈ cones`.
pub(super) struct Qp {
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
    /// Rows of the dynamics equalities (their duals are the next multipliers).
    dynamics_rows: std::ops::Range<usize>,
}

/// Proximal weight on every step component: keeps the subproblem strictly convex.
const PROXIMAL: f64 = 1e-3;

/// The subproblem at the iterate `z` with bounds `lo`, `hi` and the intervals' `models`: the
/// step `d` minimises the total time's change plus the curvature terms, and keeps the start
/// fixed, the linearised dynamics, the bounds and the waypoint balls.
pub(super) fn build_qp(
    problem: &PlanProblem,
    layout: &Layout,
    z: &[f64],
    lo: &[f64],
    hi: &[f64],
    models: &[IntervalModel],
) -> Qp {
    let nv = layout.len();
    let p = hessian(layout, models);
    let mut q = vec![0.0; nv];
    for s in 0..layout.per_segment.len() {
        q[layout.t(s)] = 1.0;
    }
    let mut rows = Rows::default();
    rows.fix_start(problem, z);
    let dynamics_start = rows.len();
    rows.dynamics(layout, models);
    let dynamics_rows = dynamics_start..rows.len();
    let n_eq = rows.len();
    rows.bounds(z, lo, hi);
    let n_ineq = rows.len() - n_eq;
    rows.waypoint_cones(problem, layout, z);
    let mut cones = vec![ZeroConeT(n_eq), NonnegativeConeT(n_ineq)];
    cones.extend(problem.waypoints.iter().map(|_| SecondOrderConeT(4)));
    let (a, b) = rows.finish(nv);
    Qp {
        p,
        q,
        a,
        b,
        cones,
        dynamics_rows,
    }
}

/// The upper triangle of the intervals' projected Hessians, each on its interval's variables
/// (a segment's duration is shared, so its entries add up), plus the proximal diagonal.
fn hessian(layout: &Layout, models: &[IntervalModel]) -> CscMatrix<f64> {
    let nv = layout.len();
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for (k, model) in models.iter().enumerate() {
        let idx = layout.interval(k);
        for a in 0..NZ {
            for b in 0..NZ {
                let (r, c) = (idx[a], idx[b]);
                if r <= c && model.hess[a][b] != 0.0 {
                    pi.push(r);
                    pj.push(c);
                    pv.push(model.hess[a][b]);
                }
            }
        }
    }
    for i in 0..nv {
        pi.push(i);
        pj.push(i);
        pv.push(PROXIMAL);
    }
    CscMatrix::new_from_triplets(nv, nv, pi, pj, pv)
}

/// The constraint rows `A d + s = b` as triplets, added block by block in the cones' order.
#[derive(Default)]
struct Rows {
    ai: Vec<usize>,
    aj: Vec<usize>,
    av: Vec<f64>,
    b: Vec<f64>,
}

impl Rows {
    /// Rows so far.
    fn len(&self) -> usize {
        self.b.len()
    }

    /// The entry `v` at column `c` of the row about to be closed.
    fn entry(&mut self, c: usize, v: f64) {
        self.ai.push(self.b.len());
        self.aj.push(c);
        self.av.push(v);
    }

    /// The start state is fixed (its thrusts too, unless free).
    fn fix_start(&mut self, problem: &PlanProblem, z: &[f64]) {
        let fixed = if problem.free_start_thrust {
            T
        } else {
            STATE_DIM
        };
        for i in 0..fixed {
            self.entry(i, 1.0);
            self.b.push(problem.start[i] - z[i]);
        }
    }

    /// The linearised dynamics: `J d_k − d_{x,k+1} = −defect_k`, per interval and component.
    fn dynamics(&mut self, layout: &Layout, models: &[IntervalModel]) {
        for (k, model) in models.iter().enumerate() {
            let idx = layout.interval(k);
            let x1 = layout.x(k + 1);
            for i in 0..STATE_DIM {
                for (c, &col) in idx.iter().enumerate() {
                    if model.jac[i][c] != 0.0 {
                        self.entry(col, model.jac[i][c]);
                    }
                }
                self.entry(x1 + i, -1.0);
                self.b.push(-model.defect[i]);
            }
        }
    }

    /// The finite bounds, each a row of the nonnegative cone: `d ≤ hi − z`, `−d ≤ z − lo`.
    fn bounds(&mut self, z: &[f64], lo: &[f64], hi: &[f64]) {
        for i in 0..z.len() {
            if hi[i].is_finite() {
                self.entry(i, 1.0);
                self.b.push(hi[i] - z[i]);
            }
            if lo[i].is_finite() {
                self.entry(i, -1.0);
                self.b.push(z[i] - lo[i]);
            }
        }
    }

    /// Each waypoint's ball around the node that must pass it, a second-order cone of 4 rows:
    /// `‖p + d_p − w‖ ≤ r  ⇔  (r, w − p − d_p) ∈ SOC`.
    fn waypoint_cones(&mut self, problem: &PlanProblem, layout: &Layout, z: &[f64]) {
        for (s, w) in problem.waypoints.iter().enumerate() {
            let x = layout.x(layout.segment_end[s]);
            self.b.push(problem.tolerance_m);
            for i in 0..3 {
                self.entry(x + P + i, 1.0);
                self.b.push(w[i] - z[x + P + i]);
            }
        }
    }

    /// `A` (rows × `nv`) and `b`.
    fn finish(self, nv: usize) -> (CscMatrix<f64>, Vec<f64>) {
        let a = CscMatrix::new_from_triplets(self.b.len(), nv, self.ai, self.aj, self.av);
        (a, self.b)
    }
}

/// Solves the subproblem; returns the step and the duals of the dynamics rows.
pub(super) fn solve_qp(qp: &Qp) -> Result<(Vec<f64>, Vec<f64>), String> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| format!("{e:?}"))?;
    let mut solver = DefaultSolver::new(&qp.p, &qp.q, &qp.a, &qp.b, &qp.cones, settings)
        .map_err(|e| format!("{e:?}"))?;
    solver.solve();
    let status = solver.solution.status;
    if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
        return Err(format!("{status:?}"));
    }
    let duals = solver.solution.z[qp.dynamics_rows.clone()].to_vec();
    Ok((solver.solution.x, duals))
}
