//! The Mehrotra predictor–corrector iteration: the bounds' slacks and multipliers, the residuals
//! an iterate is judged by, and each Newton step's predictor, corrector and step length.

use std::ops::ControlFlow;

use super::dense::{dot, mat_vec, transpose};
use super::riccati::Factor;
use super::{MAX_DIM, Mat, OcpQp, QpSettings, QpStatus};

/// One bounded component's interior-point variables: slack `s > 0` and multiplier `λ > 0` for
/// `lo ≤ z` (side −1) or `z ≤ hi` (side +1).
#[derive(Clone, Copy, Debug)]
struct Bound {
    /// Stage `0..=N`.
    stage: usize,
    /// Component: `0..NX` a state, `NX..NX+NU` an input.
    index: usize,
    /// The bound's value.
    value: f64,
    /// `−1.0` for a lower bound, `+1.0` for an upper bound.
    side: f64,
    s: f64,
    lambda: f64,
}

impl Bound {
    /// The slack the primal point `z` implies: `z − lo` or `hi − z`.
    fn gap(&self, z: f64) -> f64 {
        -self.side * (z - self.value)
    }
}

/// A Newton direction: primal steps and, per bound, slack and multiplier steps.
struct Direction<const NX: usize, const NU: usize> {
    dx: Vec<[f64; NX]>,
    du: Vec<[f64; NU]>,
    ds: Vec<f64>,
    dl: Vec<f64>,
    /// The LQ gradient it was computed from (scratch).
    gradient: Vec<[f64; MAX_DIM]>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    fn new(horizon: usize, bounds: usize) -> Self {
        Self {
            dx: Vec::new(),
            du: Vec::new(),
            ds: vec![0.0; bounds],
            dl: vec![0.0; bounds],
            gradient: vec![[0.0; MAX_DIM]; horizon + 1],
        }
    }
}

/// Workspace and state of one solve.
pub(super) struct Ipm<'a, const NX: usize, const NU: usize> {
    pub(super) qp: &'a OcpQp<NX, NU>,
    bounds: Vec<Bound>,
    /// Barrier diagonal `Σ λ/s` per stage and component.
    pub(super) diag: Vec<[f64; 32]>,
    pub(super) x: Vec<[f64; NX]>,
    pub(super) u: Vec<[f64; NU]>,
    /// `A_kᵀ` and `B_kᵀ`, for row-major products.
    pub(super) at: Vec<Mat<NX, NX>>,
    pub(super) bt: Vec<Mat<NU, NX>>,
}

/// A slack residual this many times its tolerance at the iteration limit means infeasible
/// (an interior-point method closes the residual by `1 − α` per step while it can).
const INFEASIBLE_RESIDUAL: f64 = 1e3;

/// How much larger than its tolerance the stationarity residual may be when the factorisation
/// breaks down at the end of a solve (the Riccati step's round-off grows like `1/μ`).
const PRECISION_LIMIT: f64 = 100.0;

/// The measures of an iterate that the loop judges it by.
struct Residuals<const NU: usize> {
    /// Mean complementarity `Σ sλ / m`.
    mu: f64,
    /// The bound residual ([`Ipm::bound_residual`]).
    bound: f64,
    /// The inputs' stationarity residuals ([`Ipm::input_residuals`]).
    inputs: Vec<[f64; NU]>,
    /// The largest of them.
    stationarity: f64,
    /// The largest complementarity `sλ`.
    worst_complementarity: f64,
}

impl<const NU: usize> Residuals<NU> {
    /// Whether the iterate meets the tolerances, stationarity within `slack` times its own
    /// (relative to the gradient's size).
    fn converged(&self, settings: &QpSettings, gradient_size: f64, slack: f64) -> bool {
        self.worst_complementarity < settings.tol_complementarity
            && self.bound < settings.tol_residual
            && self.stationarity < slack * settings.tol_residual * gradient_size
    }
}

/// The buffers every Newton step reuses: the factorisation, the complementarity targets, and
/// the predictor's and corrector's directions.
struct Workspace<const NX: usize, const NU: usize> {
    factor: Factor<NX, NU>,
    targets: Vec<f64>,
    aff: Direction<NX, NU>,
    step: Direction<NX, NU>,
}

impl<const NX: usize, const NU: usize> Workspace<NX, NU> {
    fn new(horizon: usize, bounds: usize) -> Self {
        Self {
            factor: Factor::new(horizon),
            targets: vec![0.0; bounds],
            aff: Direction::new(horizon, bounds),
            step: Direction::new(horizon, bounds),
        }
    }
}

impl<'a, const NX: usize, const NU: usize> Ipm<'a, NX, NU> {
    pub(super) fn new(qp: &'a OcpQp<NX, NU>) -> Self {
        let n = qp.stages.len();
        let mut bounds = Vec::new();
        let mut add = |stage: usize, index: usize, lo: f64, hi: f64| {
            for (value, side) in [(lo, -1.0), (hi, 1.0)] {
                if value.is_finite() {
                    bounds.push(Bound {
                        stage,
                        index,
                        value,
                        side,
                        s: 1.0,
                        lambda: 1.0,
                    });
                }
            }
        };
        for (k, s) in qp.stages.iter().enumerate() {
            if k > 0 {
                for i in 0..NX {
                    add(k, i, s.x_lo[i], s.x_hi[i]);
                }
            }
            for i in 0..NU {
                add(k, NX + i, s.u_lo[i], s.u_hi[i]);
            }
        }
        for i in 0..NX {
            add(n, i, qp.terminal.x_lo[i], qp.terminal.x_hi[i]);
        }
        Self {
            qp,
            bounds,
            diag: vec![[0.0; MAX_DIM]; n + 1],
            x: vec![qp.x0; n + 1],
            u: vec![[0.0; NU]; n],
            at: qp.stages.iter().map(|s| transpose(&s.a)).collect(),
            bt: qp.stages.iter().map(|s| transpose(&s.b)).collect(),
        }
    }

    /// The stationarity residuals `∂L/∂u_k`, with the dynamics' multipliers chosen by the
    /// backward recursion that makes every `∂L/∂x_k` vanish (so only the inputs' remain).
    fn input_residuals(&self) -> Vec<[f64; NU]> {
        let qp = self.qp;
        let n = qp.stages.len();
        let mut bound_term = vec![[0.0; MAX_DIM]; n + 1];
        for b in &self.bounds {
            bound_term[b.stage][b.index] += b.side * b.lambda;
        }
        let t = &qp.terminal;
        let mut pi: [f64; NX] =
            std::array::from_fn(|i| dot(&t.q_xx[i], &self.x[n]) + t.q[i] + bound_term[n][i]);
        let mut out = vec![[0.0; NU]; n];
        for k in (0..n).rev() {
            let s = &qp.stages[k];
            let (x, u) = (&self.x[k], &self.u[k]);
            let bt_pi = mat_vec(&self.bt[k], &pi);
            let at_pi = mat_vec(&self.at[k], &pi);
            out[k] = std::array::from_fn(|i| {
                dot(&s.r_uu[i], u) + dot(&s.s_ux[i], x) + s.r[i] + bt_pi[i] + bound_term[k][NX + i]
            });
            pi = std::array::from_fn(|i| {
                dot(&s.q_xx[i], x)
                    + (0..NU).map(|j| s.s_ux[j][i] * u[j]).sum::<f64>()
                    + s.q[i]
                    + at_pi[i]
                    + bound_term[k][i]
            });
        }
        out
    }

    /// The primal value of a bounded component.
    fn value(&self, b: &Bound) -> f64 {
        if b.index < NX {
            self.x[b.stage][b.index]
        } else {
            self.u[b.stage][b.index - NX]
        }
    }

    pub(super) fn run(&mut self, settings: &QpSettings) -> (QpStatus, usize) {
        if self.bounds.is_empty() {
            return self.solve_unconstrained();
        }
        self.start();
        // Buffers reused by every iteration.
        let mut work = Workspace::new(self.qp.stages.len(), self.bounds.len());
        let gradient_size = self.gradient_size();
        // One pass more than the limit: the last step's iterate is judged too.
        for iteration in 1..=settings.max_iterations + 1 {
            let residuals = self.residuals();
            if residuals.converged(settings, gradient_size, 1.0) {
                return (QpStatus::Solved, iteration - 1);
            }
            if self.bounds.iter().any(|b| b.lambda > 1e12) {
                return (QpStatus::Infeasible, iteration - 1);
            }
            if iteration > settings.max_iterations {
                break;
            }
            if let ControlFlow::Break(status) =
                self.newton_step(&mut work, &residuals, settings, gradient_size)
            {
                return (status, iteration);
            }
        }
        // Still far from the bounds after every iteration: no point meets them.
        if self.bound_residual() > INFEASIBLE_RESIDUAL * settings.tol_residual {
            (QpStatus::Infeasible, settings.max_iterations)
        } else {
            (QpStatus::MaxIterations, settings.max_iterations)
        }
    }

    /// An LQ problem (no bounds): one Riccati pass solves it.
    fn solve_unconstrained(&mut self) -> (QpStatus, usize) {
        let n = self.qp.stages.len();
        let mut factor = Factor::new(n);
        if self.factorize(&mut factor).is_none() {
            return (QpStatus::NumericalError, 0);
        }
        (self.x, self.u) = self.solve_lq(&factor, &vec![[0.0; MAX_DIM]; n + 1], true);
        (QpStatus::Solved, 1)
    }

    /// The size stationarity is judged relative to: with the barrier diagonal near 1/μ the
    /// Riccati step carries a round-off of about 1e-16/μ times the gradient.
    fn gradient_size(&self) -> f64 {
        self.qp
            .stages
            .iter()
            .flat_map(|s| s.q.iter().chain(&s.r))
            .chain(&self.qp.terminal.q)
            .fold(1.0f64, |m, v| m.max(v.abs()))
    }

    /// The measures the loop judges the current iterate by.
    fn residuals(&self) -> Residuals<NU> {
        let m = self.bounds.len() as f64;
        let mu = self.bounds.iter().map(|b| b.s * b.lambda).sum::<f64>() / m;
        let bound = self.bound_residual();
        let inputs = self.input_residuals();
        let stationarity = inputs.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        // Converged on the largest complementarity, not the mean: a weakly active bound
        // (small λ) can keep a slack far from zero while the mean is already tiny.
        let worst_complementarity = self
            .bounds
            .iter()
            .map(|b| b.s * b.lambda)
            .fold(0.0, f64::max);
        Residuals {
            mu,
            bound,
            inputs,
            stationarity,
            worst_complementarity,
        }
    }

    /// One predictor–corrector step from the iterate `residuals` describe; `Break` with the
    /// status that ends the solve when the factorisation or the step fails.
    fn newton_step(
        &mut self,
        work: &mut Workspace<NX, NU>,
        residuals: &Residuals<NU>,
        settings: &QpSettings,
        gradient_size: f64,
    ) -> ControlFlow<QpStatus> {
        // Barrier diagonal and factorisation, shared by predictor and corrector.
        for d in &mut self.diag {
            d.fill(0.0);
        }
        for b in &self.bounds {
            self.diag[b.stage][b.index] += b.lambda / b.s;
        }
        if self.factorize(&mut work.factor).is_none() {
            // The barrier diagonal (≈ λ/s) has outgrown double precision. If the bounds
            // are already met to tolerance this is the precision limit, not a failure.
            let at_limit = residuals.converged(settings, gradient_size, PRECISION_LIMIT);
            return ControlFlow::Break(if at_limit {
                QpStatus::Solved
            } else {
                QpStatus::NumericalError
            });
        }
        let Workspace {
            factor,
            targets,
            aff,
            step,
        } = work;
        let m = self.bounds.len() as f64;
        // Predictor (affine scaling): complementarity target 0.
        targets.fill(0.0);
        self.direction(factor, &residuals.inputs, targets, aff);
        let alpha_aff = self.step_length(aff, 1.0);
        let mu_aff = self
            .bounds
            .iter()
            .zip(aff.ds.iter().zip(&aff.dl))
            .map(|(b, (ds, dl))| (b.s + alpha_aff * ds) * (b.lambda + alpha_aff * dl))
            .sum::<f64>()
            / m;
        let sigma = (mu_aff / residuals.mu).powi(3).min(1.0);
        // Corrector: centring plus Mehrotra's second-order term.
        for (t, (ds, dl)) in targets.iter_mut().zip(aff.ds.iter().zip(&aff.dl)) {
            *t = sigma * residuals.mu - ds * dl;
        }
        self.direction(factor, &residuals.inputs, targets, step);
        let alpha = self.step_length(step, 0.995);
        if !alpha.is_finite() || step.dx.iter().flatten().any(|v| !v.is_finite()) {
            return ControlFlow::Break(QpStatus::NumericalError);
        }
        self.take_step(step, alpha);
        ControlFlow::Continue(())
    }

    /// Moves every primal and dual variable by `alpha` along `step` (one length for all, so the
    /// linear residuals shrink by `1 − α`).
    fn take_step(&mut self, step: &Direction<NX, NU>, alpha: f64) {
        for (x, dx) in self.x.iter_mut().zip(&step.dx) {
            for i in 0..NX {
                x[i] += alpha * dx[i];
            }
        }
        for (u, du) in self.u.iter_mut().zip(&step.du) {
            for i in 0..NU {
                u[i] += alpha * du[i];
            }
        }
        for (b, (ds, dl)) in self.bounds.iter_mut().zip(step.ds.iter().zip(&step.dl)) {
            b.s += alpha * ds;
            b.lambda += alpha * dl;
        }
    }

    /// The interior-point start: zero inputs and the states they give, slacks at least 1.
    fn start(&mut self) {
        let n = self.qp.stages.len();
        // Start from zero inputs (as `new` left them) and the states they give: in the NMPC that
        // is the shifted last solution, which nearly satisfies the bounds (the unconstrained LQ
        // optimum can be far outside them, e.g. an unbounded progress speed).
        for k in 0..n {
            let s = &self.qp.stages[k];
            let ax = mat_vec(&s.a, &self.x[k]);
            self.x[k + 1] = std::array::from_fn(|i| ax[i] + s.c[i]);
        }
        // Slacks at least 1 (or the bound's distance), multipliers 1.
        for i in 0..self.bounds.len() {
            let gap = self.bounds[i].gap(self.value(&self.bounds[i]));
            let b = &mut self.bounds[i];
            b.s = gap.max(1.0);
            b.lambda = 1.0;
        }
    }

    /// The largest `|gap(z) − s|`: how far the slacks are from the bounds they stand for.
    fn bound_residual(&self) -> f64 {
        self.bounds
            .iter()
            .map(|b| (b.gap(self.value(b)) - b.s).abs())
            .fold(0.0, f64::max)
    }

    /// The Newton direction for complementarity targets `τ` (one per bound).
    ///
    /// Per bound, with `gap(z) = −side (z − value)`, slack residual `r = gap(z) − s` and
    /// `D = λ/s`: eliminating `Δs = −side Δz + r` and `Δλ = (τ − sλ − λΔs)/s` from the
    /// Newton system leaves the LQ `min ½ Δzᵀ(H + D)Δz + ĝᵀΔz` under the homogeneous
    /// dynamics, with `ĝ = r_d + side (τ/s − λ − D r)` and `r_d` the stationarity residual.
    /// Every term of `ĝ` stays of the multipliers' size as `s → 0`, so the step keeps its
    /// precision when the barrier diagonal grows large.
    fn direction(
        &self,
        factor: &Factor<NX, NU>,
        input_residuals: &[[f64; NU]],
        targets: &[f64],
        out: &mut Direction<NX, NU>,
    ) {
        let gradient = &mut out.gradient;
        for (k, g) in gradient.iter_mut().enumerate() {
            g.fill(0.0);
            if let Some(r) = input_residuals.get(k) {
                g[NX..NX + NU].copy_from_slice(r);
            }
        }
        for (b, &tau) in self.bounds.iter().zip(targets) {
            let r = b.gap(self.value(b)) - b.s;
            gradient[b.stage][b.index] += b.side * (tau / b.s - b.lambda - b.lambda / b.s * r);
        }
        (out.dx, out.du) = self.solve_lq(factor, &out.gradient, false);
        for (i, (b, &tau)) in self.bounds.iter().zip(targets).enumerate() {
            let dz = if b.index < NX {
                out.dx[b.stage][b.index]
            } else {
                out.du[b.stage][b.index - NX]
            };
            let step_s = -b.side * dz + b.gap(self.value(b)) - b.s;
            out.ds[i] = step_s;
            out.dl[i] = (tau - b.s * b.lambda - b.lambda * step_s) / b.s;
        }
    }

    /// The largest `α ≤ 1` keeping every slack and multiplier positive, times `fraction`.
    fn step_length(&self, step: &Direction<NX, NU>, fraction: f64) -> f64 {
        let mut alpha = 1.0f64;
        for (b, (&ds, &dl)) in self.bounds.iter().zip(step.ds.iter().zip(&step.dl)) {
            if ds < 0.0 {
                alpha = alpha.min(-fraction * b.s / ds);
            }
            if dl < 0.0 {
                alpha = alpha.min(-fraction * b.lambda / dl);
            }
        }
        alpha
    }
}
