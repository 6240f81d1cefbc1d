//! The NMPC's quadratic program and its structure-exploiting solver: a Mehrotra predictor–corrector
//! interior-point method whose Newton systems are solved by a Riccati recursion over the horizon,
//! as HPIPM does for acados.
//!
//! The QP has the optimal-control shape
//! ```text
//! min  Σ_{k<N} ½ [x_k; u_k]ᵀ [Q_k S_kᵀ; S_k R_k] [x_k; u_k] + q_kᵀ x_k + r_kᵀ u_k  +  ½ x_Nᵀ Q_N x_N + q_Nᵀ x_N
//! s.t. x_0 given,  x_{k+1} = A_k x_k + B_k u_k + c_k,
//!      x_lo ≤ x_k ≤ x_hi (k ≥ 1),  u_lo ≤ u_k ≤ u_hi          (infinite bounds are absent)
//! ```
//! Only box constraints occur in the NMPC (thrusts, body rates, thrust rates, progress speed), so
//! the barrier of every inequality is diagonal and folds into `Q_k`, `R_k`: each interior-point
//! iteration factorises one Riccati recursion and runs its vector pass twice (predictor and
//! corrector). The iterates satisfy the dynamics exactly; the slack and stationarity residuals
//! shrink by `1 − α` with each step of length `α`; both are recomputed exactly at every iteration
//! (stationarity with the dynamics' multipliers from a backward recursion).
//!
//! This file holds the QP and the solver's entry point; `ipm` the interior-point iteration,
//! `riccati` the factorisation and vector pass of its Newton systems, `dense` the small dense
//! matrix algebra they run on.

mod dense;
mod ipm;
mod riccati;

use dense::{dot, mat_vec, quad_form};
use ipm::Ipm;

/// `NX × NX` and similar small dense matrices, row-major.
pub type Mat<const R: usize, const C: usize> = [[f64; C]; R];

/// One stage `k < N` of the QP.
#[derive(Clone, Debug)]
pub struct Stage<const NX: usize, const NU: usize> {
    /// `Q_k`, symmetric.
    pub q_xx: Mat<NX, NX>,
    /// `S_k` (`NU × NX`): the cost's coupling of input and state.
    pub s_ux: Mat<NU, NX>,
    /// `R_k`, symmetric positive definite once the barrier is added (positive semidefinite is
    /// enough when the dynamics make `R + BᵀPB` definite).
    pub r_uu: Mat<NU, NU>,
    /// `q_k`.
    pub q: [f64; NX],
    /// `r_k`.
    pub r: [f64; NU],
    /// `A_k`.
    pub a: Mat<NX, NX>,
    /// `B_k` (`NX × NU`).
    pub b: Mat<NX, NU>,
    /// `c_k`.
    pub c: [f64; NX],
    /// Lower bounds of `x_k` (ignored at `k = 0`, where `x_0` is given); `−∞` where absent.
    pub x_lo: [f64; NX],
    /// Upper bounds of `x_k`; `+∞` where absent.
    pub x_hi: [f64; NX],
    /// Lower bounds of `u_k`.
    pub u_lo: [f64; NU],
    /// Upper bounds of `u_k`.
    pub u_hi: [f64; NU],
}

impl<const NX: usize, const NU: usize> Default for Stage<NX, NU> {
    fn default() -> Self {
        Self {
            q_xx: [[0.0; NX]; NX],
            s_ux: [[0.0; NX]; NU],
            r_uu: [[0.0; NU]; NU],
            q: [0.0; NX],
            r: [0.0; NU],
            a: [[0.0; NX]; NX],
            b: [[0.0; NU]; NX],
            c: [0.0; NX],
            x_lo: [f64::NEG_INFINITY; NX],
            x_hi: [f64::INFINITY; NX],
            u_lo: [f64::NEG_INFINITY; NU],
            u_hi: [f64::INFINITY; NU],
        }
    }
}

/// The terminal stage: cost and bounds of `x_N`.
#[derive(Clone, Debug)]
pub struct Terminal<const NX: usize> {
    /// `Q_N`, symmetric.
    pub q_xx: Mat<NX, NX>,
    /// `q_N`.
    pub q: [f64; NX],
    /// Lower bounds of `x_N`.
    pub x_lo: [f64; NX],
    /// Upper bounds of `x_N`.
    pub x_hi: [f64; NX],
}

impl<const NX: usize> Default for Terminal<NX> {
    fn default() -> Self {
        Self {
            q_xx: [[0.0; NX]; NX],
            q: [0.0; NX],
            x_lo: [f64::NEG_INFINITY; NX],
            x_hi: [f64::INFINITY; NX],
        }
    }
}

/// A QP of optimal-control shape over `N = stages.len()` steps.
#[derive(Clone, Debug)]
pub struct OcpQp<const NX: usize, const NU: usize> {
    /// The given initial state.
    pub x0: [f64; NX],
    /// Stages `0..N`.
    pub stages: Vec<Stage<NX, NU>>,
    /// Stage `N`.
    pub terminal: Terminal<NX>,
}

impl<const NX: usize, const NU: usize> OcpQp<NX, NU> {
    /// A QP of `horizon` zero stages starting from `x0`.
    #[must_use]
    pub fn new(horizon: usize, x0: [f64; NX]) -> Self {
        Self {
            x0,
            stages: vec![Stage::default(); horizon],
            terminal: Terminal::default(),
        }
    }

    /// The objective at the trajectory `(x, u)` (`x[0]` is `x0`).
    #[must_use]
    pub fn objective(&self, x: &[[f64; NX]], u: &[[f64; NU]]) -> f64 {
        let mut total = 0.0;
        for (k, s) in self.stages.iter().enumerate() {
            total += 0.5 * quad_form(&s.q_xx, &x[k]) + dot(&s.q, &x[k]);
            total += 0.5 * quad_form(&s.r_uu, &u[k]) + dot(&s.r, &u[k]);
            total += dot(&u[k], &mat_vec(&s.s_ux, &x[k]));
        }
        let n = self.stages.len();
        total + 0.5 * quad_form(&self.terminal.q_xx, &x[n]) + dot(&self.terminal.q, &x[n])
    }

    /// The largest violation of a bound by `(x, u)`.
    #[must_use]
    pub fn bound_violation(&self, x: &[[f64; NX]], u: &[[f64; NU]]) -> f64 {
        let over = |v: f64, lo: f64, hi: f64| (lo - v).max(v - hi).max(0.0);
        let mut worst = 0.0f64;
        for (k, s) in self.stages.iter().enumerate() {
            for i in 0..NU {
                worst = worst.max(over(u[k][i], s.u_lo[i], s.u_hi[i]));
            }
            if k > 0 {
                for i in 0..NX {
                    worst = worst.max(over(x[k][i], s.x_lo[i], s.x_hi[i]));
                }
            }
        }
        let (n, t) = (self.stages.len(), &self.terminal);
        for i in 0..NX {
            worst = worst.max(over(x[n][i], t.x_lo[i], t.x_hi[i]));
        }
        worst
    }
}

/// How the solve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpStatus {
    /// Converged to the tolerances.
    Solved,
    /// Stopped at the iteration limit before converging; the iterate is returned but may
    /// violate the bounds slightly.
    MaxIterations,
    /// The bounds cannot be met by any input sequence (the slacks stopped shrinking while the
    /// multipliers grew without bound).
    Infeasible,
    /// A factorisation failed or produced a non-finite number.
    NumericalError,
}

impl QpStatus {
    /// The status as reports spell it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Solved => "solved",
            Self::MaxIterations => "max_iterations",
            Self::Infeasible => "infeasible",
            Self::NumericalError => "numerical_error",
        }
    }
}

/// Interior-point settings.
#[derive(Clone, Copy, Debug)]
pub struct QpSettings {
    /// Iteration limit.
    pub max_iterations: usize,
    /// Converged when the mean complementarity is below this…
    pub tol_complementarity: f64,
    /// …and the bound and stationarity residuals are below this.
    pub tol_residual: f64,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 40,
            tol_complementarity: 1e-11,
            tol_residual: 1e-8,
        }
    }
}

/// The solver's answer.
#[derive(Clone, Debug)]
pub struct QpSolution<const NX: usize, const NU: usize> {
    /// States `x_0..=x_N`.
    pub x: Vec<[f64; NX]>,
    /// Inputs `u_0..u_{N−1}`.
    pub u: Vec<[f64; NU]>,
    /// How it ended.
    pub status: QpStatus,
    /// Interior-point iterations taken.
    pub iterations: usize,
}

/// Largest `NX + NU` the workspace holds.
const MAX_DIM: usize = 32;

/// Solves `qp`.
///
/// # Panics
/// If `NX + NU` exceeds 32 or the QP has no stage.
#[must_use]
pub fn solve<const NX: usize, const NU: usize>(
    qp: &OcpQp<NX, NU>,
    settings: &QpSettings,
) -> QpSolution<NX, NU> {
    assert!(NX + NU <= MAX_DIM && !qp.stages.is_empty());
    let mut ipm = Ipm::new(qp);
    let (status, iterations) = ipm.run(settings);
    QpSolution {
        x: ipm.x,
        u: ipm.u,
        status,
        iterations,
    }
}

#[cfg(test)]
mod tests;
