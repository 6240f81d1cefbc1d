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

/// The Riccati factorisation of one Newton system, reused by both of its vector passes.
struct Factor<const NX: usize, const NU: usize> {
    /// `P_{k+1}` for each stage `k` (so `p_next[N − 1]` is `Q_N` plus its barrier diagonal).
    p_next: Vec<Mat<NX, NX>>,
    /// Cholesky factor of `G_k = R_k + D + B_kᵀ P_{k+1} B_k` (lower).
    chol: Vec<Mat<NU, NU>>,
    /// `H_k = S_k + B_kᵀ P_{k+1} A_k`.
    h: Vec<Mat<NU, NX>>,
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

impl<const NX: usize, const NU: usize> Factor<NX, NU> {
    fn new(horizon: usize) -> Self {
        Self {
            p_next: vec![[[0.0; NX]; NX]; horizon],
            chol: vec![[[0.0; NU]; NU]; horizon],
            h: vec![[[0.0; NX]; NU]; horizon],
        }
    }
}

/// Workspace and state of one solve.
struct Ipm<'a, const NX: usize, const NU: usize> {
    qp: &'a OcpQp<NX, NU>,
    bounds: Vec<Bound>,
    /// Barrier diagonal `Σ λ/s` per stage and component.
    diag: Vec<[f64; 32]>,
    x: Vec<[f64; NX]>,
    u: Vec<[f64; NU]>,
    /// `A_kᵀ` and `B_kᵀ`, for row-major products.
    at: Vec<Mat<NX, NX>>,
    bt: Vec<Mat<NU, NX>>,
}

/// A slack residual this many times its tolerance at the iteration limit means infeasible
/// (an interior-point method closes the residual by `1 − α` per step while it can).
const INFEASIBLE_RESIDUAL: f64 = 1e3;

/// How much larger than its tolerance the stationarity residual may be when the factorisation
/// breaks down at the end of a solve (the Riccati step's round-off grows like `1/μ`).
const PRECISION_LIMIT: f64 = 100.0;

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

impl<'a, const NX: usize, const NU: usize> Ipm<'a, NX, NU> {
    fn new(qp: &'a OcpQp<NX, NU>) -> Self {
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

    fn run(&mut self, settings: &QpSettings) -> (QpStatus, usize) {
        let n = self.qp.stages.len();
        if self.bounds.is_empty() {
            // An LQ problem: one Riccati pass solves it.
            let mut factor = Factor::new(n);
            if self.factorize(&mut factor).is_none() {
                return (QpStatus::NumericalError, 0);
            }
            (self.x, self.u) = self.solve_lq(&factor, &vec![[0.0; MAX_DIM]; n + 1], true);
            return (QpStatus::Solved, 1);
        }
        self.start();
        let m = self.bounds.len() as f64;
        // Buffers reused by every iteration.
        let mut factor = Factor::new(n);
        let mut targets = vec![0.0; self.bounds.len()];
        let mut aff = Direction::new(n, self.bounds.len());
        let mut step = Direction::new(n, self.bounds.len());
        // Stationarity is judged relative to the gradient's size: with the barrier diagonal near
        // 1/μ the Riccati step carries a round-off of about 1e-16/μ times the gradient.
        let gradient_size = self
            .qp
            .stages
            .iter()
            .flat_map(|s| s.q.iter().chain(&s.r))
            .chain(&self.qp.terminal.q)
            .fold(1.0f64, |m, v| m.max(v.abs()));
        // One pass more than the limit: the last step's iterate is judged too.
        for iteration in 1..=settings.max_iterations + 1 {
            let mu = self.bounds.iter().map(|b| b.s * b.lambda).sum::<f64>() / m;
            let residual = self.bound_residual();
            let input_residuals = self.input_residuals();
            let stationarity = input_residuals
                .iter()
                .flatten()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            // Converged on the largest complementarity, not the mean: a weakly active bound
            // (small λ) can keep a slack far from zero while the mean is already tiny.
            let worst_complementarity = self
                .bounds
                .iter()
                .map(|b| b.s * b.lambda)
                .fold(0.0, f64::max);
            if worst_complementarity < settings.tol_complementarity
                && residual < settings.tol_residual
                && stationarity < settings.tol_residual * gradient_size
            {
                return (QpStatus::Solved, iteration - 1);
            }
            if self.bounds.iter().any(|b| b.lambda > 1e12) {
                return (QpStatus::Infeasible, iteration - 1);
            }
            if iteration > settings.max_iterations {
                break;
            }
            // Barrier diagonal and factorisation, shared by predictor and corrector.
            for d in &mut self.diag {
                d.fill(0.0);
            }
            for b in &self.bounds {
                self.diag[b.stage][b.index] += b.lambda / b.s;
            }
            if self.factorize(&mut factor).is_none() {
                // The barrier diagonal (≈ λ/s) has outgrown double precision. If the bounds
                // are already met to tolerance this is the precision limit, not a failure.
                let at_limit = worst_complementarity < settings.tol_complementarity
                    && residual < settings.tol_residual
                    && stationarity < PRECISION_LIMIT * settings.tol_residual * gradient_size;
                let status = if at_limit {
                    QpStatus::Solved
                } else {
                    QpStatus::NumericalError
                };
                return (status, iteration);
            }
            // Predictor (affine scaling): complementarity target 0.
            targets.fill(0.0);
            self.direction(&factor, &input_residuals, &targets, &mut aff);
            let alpha_aff = self.step_length(&aff, 1.0);
            let mu_aff = self
                .bounds
                .iter()
                .zip(aff.ds.iter().zip(&aff.dl))
                .map(|(b, (ds, dl))| (b.s + alpha_aff * ds) * (b.lambda + alpha_aff * dl))
                .sum::<f64>()
                / m;
            let sigma = (mu_aff / mu).powi(3).min(1.0);
            // Corrector: centring plus Mehrotra's second-order term.
            for (t, (ds, dl)) in targets.iter_mut().zip(aff.ds.iter().zip(&aff.dl)) {
                *t = sigma * mu - ds * dl;
            }
            self.direction(&factor, &input_residuals, &targets, &mut step);
            let alpha = self.step_length(&step, 0.995);
            if !alpha.is_finite() || step.dx.iter().flatten().any(|v| !v.is_finite()) {
                return (QpStatus::NumericalError, iteration);
            }
            self.take_step(&step, alpha);
        }
        // Still far from the bounds after every iteration: no point meets them.
        if self.bound_residual() > INFEASIBLE_RESIDUAL * settings.tol_residual {
            (QpStatus::Infeasible, settings.max_iterations)
        } else {
            (QpStatus::MaxIterations, settings.max_iterations)
        }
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

    /// Backward Riccati recursion on the matrices (cost plus barrier diagonal) into `factor`.
    /// `None` when a `G_k` is not positive definite.
    fn factorize(&self, factor: &mut Factor<NX, NU>) -> Option<()> {
        let qp = self.qp;
        let n = qp.stages.len();
        let mut p = qp.terminal.q_xx;
        for i in 0..NX {
            p[i][i] += self.diag[n][i];
        }
        for k in (0..n).rev() {
            let s = &qp.stages[k];
            let (at, bt) = (&self.at[k], &self.bt[k]);
            factor.p_next[k] = p;
            // Products keep the sparse Aᵀ on the left, where `mat_mul` skips its zeros (about
            // half of an RK4 Jacobian's entries), and run over contiguous rows.
            // G = R + D_u + Bᵀ P B, H = S + Bᵀ P A, F = Q + D_x + Aᵀ P A.
            let at_p = mat_mul(at, &p);
            let pa = transpose(&at_p);
            let bt_p = mat_mul(bt, &p);
            let mut g = mat_mul(&bt_p, &s.b);
            for i in 0..NU {
                for j in 0..NU {
                    g[i][j] += s.r_uu[i][j];
                }
                g[i][i] += self.diag[k][NX + i];
            }
            let mut h = mat_mul(&bt_p, &s.a);
            for i in 0..NU {
                for j in 0..NX {
                    h[i][j] += s.s_ux[i][j];
                }
            }
            let chol = cholesky(&g)?;
            // P_k = F − Hᵀ G⁻¹ H, with G⁻¹ H from the factor.
            let ginv_h = chol_solve_mat(&chol, &h);
            // P_k = Q + D_x + Aᵀ P A − Hᵀ G⁻¹ H, one row at a time in registers.
            let mut next = [[0.0; NX]; NX];
            for i in 0..NX {
                let mut acc = s.q_xx[i];
                acc[i] += self.diag[k][i];
                for r in 0..NX {
                    let a_ri = at[i][r];
                    if a_ri != 0.0 {
                        for j in 0..NX {
                            acc[j] = a_ri.mul_add(pa[r][j], acc[j]);
                        }
                    }
                }
                for r in 0..NU {
                    let h_ri = h[r][i];
                    for j in 0..NX {
                        acc[j] = (-h_ri).mul_add(ginv_h[r][j], acc[j]);
                    }
                }
                next[i] = acc;
            }
            // Symmetrise against round-off.
            for i in 0..NX {
                for j in 0..i {
                    let m = 0.5 * (next[i][j] + next[j][i]);
                    next[i][j] = m;
                    next[j][i] = m;
                }
            }
            factor.chol[k] = chol;
            factor.h[k] = h;
            p = next;
        }
        Some(())
    }

    /// The vector pass. With `affine`, the LQ's solution for the cost's gradient plus `extra`
    /// (per stage, `x` components then `u` components) simulated from `x0` with the offsets
    /// `c_k`; without, the step for the gradient `extra` alone under the homogeneous dynamics
    /// from `Δx_0 = 0`.
    fn solve_lq(
        &self,
        factor: &Factor<NX, NU>,
        extra: &[[f64; MAX_DIM]],
        affine: bool,
    ) -> (Vec<[f64; NX]>, Vec<[f64; NU]>) {
        let qp = self.qp;
        let n = qp.stages.len();
        let on = if affine { 1.0 } else { 0.0 };
        let mut feedforward = vec![[0.0; NU]; n];
        let mut p: [f64; NX] = std::array::from_fn(|i| on * qp.terminal.q[i] + extra[n][i]);
        for k in (0..n).rev() {
            let s = &qp.stages[k];
            // h = P_{k+1} c + p_{k+1};  g_u = r + Bᵀ h;  kff = −G⁻¹ g_u;  p_k = q + Aᵀ h + Hᵀ kff.
            let mut h = if affine {
                mat_vec(&factor.p_next[k], &s.c)
            } else {
                [0.0; NX]
            };
            for i in 0..NX {
                h[i] += p[i];
            }
            let bt_h = mat_vec(&self.bt[k], &h);
            let g_u: [f64; NU] = std::array::from_fn(|i| on * s.r[i] + extra[k][NX + i] + bt_h[i]);
            let kff = chol_solve(&factor.chol[k], &g_u).map(|v| -v);
            let at_h = mat_vec(&self.at[k], &h);
            p = std::array::from_fn(|i| {
                on * s.q[i]
                    + extra[k][i]
                    + at_h[i]
                    + (0..NU).map(|r| factor.h[k][r][i] * kff[r]).sum::<f64>()
            });
            feedforward[k] = kff;
        }
        let mut x = vec![if affine { qp.x0 } else { [0.0; NX] }; n + 1];
        let mut u = vec![[0.0; NU]; n];
        for k in 0..n {
            let s = &qp.stages[k];
            // u = −G⁻¹ H x + kff.
            let hx = mat_vec(&factor.h[k], &x[k]);
            let fb = chol_solve(&factor.chol[k], &hx);
            u[k] = std::array::from_fn(|i| feedforward[k][i] - fb[i]);
            let ax = mat_vec(&s.a, &x[k]);
            let bu = mat_vec(&s.b, &u[k]);
            x[k + 1] = std::array::from_fn(|i| ax[i] + bu[i] + on * s.c[i]);
        }
        (x, u)
    }
}

fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn quad_form<const N: usize>(m: &Mat<N, N>, v: &[f64; N]) -> f64 {
    dot(v, &mat_vec(m, v))
}

fn mat_vec<const R: usize, const C: usize>(m: &Mat<R, C>, v: &[f64; C]) -> [f64; R] {
    std::array::from_fn(|i| dot(&m[i], v))
}

/// `A B`, skipping the zeros of `A`. Each output row is accumulated in a local array (registers)
/// with fused multiply-adds (the target has FMA: `.cargo/config.toml`).
#[inline(always)]
fn mat_mul<const R: usize, const I: usize, const C: usize>(
    a: &Mat<R, I>,
    b: &Mat<I, C>,
) -> Mat<R, C> {
    let mut out = [[0.0; C]; R];
    for i in 0..R {
        let mut acc = [0.0; C];
        for r in 0..I {
            let a_ir = a[i][r];
            if a_ir != 0.0 {
                for j in 0..C {
                    acc[j] = a_ir.mul_add(b[r][j], acc[j]);
                }
            }
        }
        out[i] = acc;
    }
    out
}

fn transpose<const R: usize, const C: usize>(m: &Mat<R, C>) -> Mat<C, R> {
    std::array::from_fn(|i| std::array::from_fn(|j| m[j][i]))
}

/// Lower Cholesky factor of a symmetric positive definite matrix; `None` if it is not.
fn cholesky<const N: usize>(m: &Mat<N, N>) -> Option<Mat<N, N>> {
    let mut l = [[0.0; N]; N];
    for j in 0..N {
        let d = m[j][j] - (0..j).map(|k| l[j][k] * l[j][k]).sum::<f64>();
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        l[j][j] = d.sqrt();
        for i in j + 1..N {
            l[i][j] = (m[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>()) / l[j][j];
        }
    }
    Some(l)
}

/// `(L Lᵀ)⁻¹ v`.
fn chol_solve<const N: usize>(l: &Mat<N, N>, v: &[f64; N]) -> [f64; N] {
    let mut y = *v;
    for i in 0..N {
        for k in 0..i {
            y[i] -= l[i][k] * y[k];
        }
        y[i] /= l[i][i];
    }
    for i in (0..N).rev() {
        for k in i + 1..N {
            y[i] -= l[k][i] * y[k];
        }
        y[i] /= l[i][i];
    }
    y
}

/// `(L Lᵀ)⁻¹ M` column by column.
fn chol_solve_mat<const N: usize, const C: usize>(l: &Mat<N, N>, m: &Mat<N, C>) -> Mat<N, C> {
    let mut out = [[0.0; C]; N];
    for j in 0..C {
        let col = chol_solve(l, &std::array::from_fn(|i| m[i][j]));
        for i in 0..N {
            out[i][j] = col[i];
        }
    }
    out
}

#[cfg(test)]
mod tests;
