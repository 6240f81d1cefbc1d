//! The Newton systems' Riccati recursion: the backward factorisation of the cost plus barrier
//! diagonal over the horizon, and the vector pass that both the predictor and the corrector run
//! on it.

use super::MAX_DIM;
use super::Mat;
use super::dense::{chol_solve, chol_solve_mat, cholesky, mat_mul, mat_vec, transpose};
use super::ipm::Ipm;

/// The Riccati factorisation of one Newton system, reused by both of its vector passes.
pub(super) struct Factor<const NX: usize, const NU: usize> {
    /// `P_{k+1}` for each stage `k` (so `p_next[N − 1]` is `Q_N` plus its barrier diagonal).
    p_next: Vec<Mat<NX, NX>>,
    /// Cholesky factor of `G_k = R_k + D + B_kᵀ P_{k+1} B_k` (lower).
    chol: Vec<Mat<NU, NU>>,
    /// `H_k = S_k + B_kᵀ P_{k+1} A_k`.
    h: Vec<Mat<NU, NX>>,
}

impl<const NX: usize, const NU: usize> Factor<NX, NU> {
    pub(super) fn new(horizon: usize) -> Self {
        Self {
            p_next: vec![[[0.0; NX]; NX]; horizon],
            chol: vec![[[0.0; NU]; NU]; horizon],
            h: vec![[[0.0; NX]; NU]; horizon],
        }
    }
}

impl<const NX: usize, const NU: usize> Ipm<'_, NX, NU> {
    /// Backward Riccati recursion on the matrices (cost plus barrier diagonal) into `factor`.
    /// `None` when a `G_k` is not positive definite.
    pub(super) fn factorize(&self, factor: &mut Factor<NX, NU>) -> Option<()> {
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
    pub(super) fn solve_lq(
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
