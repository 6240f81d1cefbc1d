//! Small dense matrices, row-major and sized at compile time: products, transposes and the
//! Cholesky factorisation the Riccati recursion solves with.

use super::Mat;

pub(super) fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

pub(super) fn quad_form<const N: usize>(m: &Mat<N, N>, v: &[f64; N]) -> f64 {
    dot(v, &mat_vec(m, v))
}

pub(super) fn mat_vec<const R: usize, const C: usize>(m: &Mat<R, C>, v: &[f64; C]) -> [f64; R] {
    std::array::from_fn(|i| dot(&m[i], v))
}

/// `A B`, skipping the zeros of `A`. Each output row is accumulated in a local array (registers)
/// with fused multiply-adds (the target has FMA: `.cargo/config.toml`).
#[inline(always)]
pub(super) fn mat_mul<const R: usize, const I: usize, const C: usize>(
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

pub(super) fn transpose<const R: usize, const C: usize>(m: &Mat<R, C>) -> Mat<C, R> {
    std::array::from_fn(|i| std::array::from_fn(|j| m[j][i]))
}

/// Lower Cholesky factor of a symmetric positive definite matrix; `None` if it is not.
pub(super) fn cholesky<const N: usize>(m: &Mat<N, N>) -> Option<Mat<N, N>> {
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
pub(super) fn chol_solve<const N: usize>(l: &Mat<N, N>, v: &[f64; N]) -> [f64; N] {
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
pub(super) fn chol_solve_mat<const N: usize, const C: usize>(
    l: &Mat<N, N>,
    m: &Mat<N, C>,
) -> Mat<N, C> {
    let mut out = [[0.0; C]; N];
    for j in 0..C {
        let col = chol_solve(l, &std::array::from_fn(|i| m[i][j]));
        for i in 0..N {
            out[i][j] = col[i];
        }
    }
    out
}
