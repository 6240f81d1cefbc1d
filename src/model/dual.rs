//! Forward-mode dual numbers: the model evaluated on them gives exact Jacobians, and nested once,
//! exact second derivatives. The planner and the OCP differentiate the one model this way.

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::Real;

/// A value and its derivatives along `N` directions: `re + Σ eps[i] εᵢ` with `εᵢ εⱼ = 0`.
///
/// The inner scalar `S` is `f64` for first derivatives, or `Dual<f64, M>` for second ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual<S, const N: usize> {
    /// The value.
    pub re: S,
    /// The derivatives along each direction.
    pub eps: [S; N],
}

/// A scalar whose value can be compared: what [`Dual`] needs from its inner type for `min`/`max`.
pub trait Value: Real {
    /// The real part, all derivatives dropped.
    fn value(self) -> f64;
}

impl Value for f64 {
    fn value(self) -> f64 {
        self
    }
}

impl<S: Value, const N: usize> Value for Dual<S, N> {
    fn value(self) -> f64 {
        self.re.value()
    }
}

impl<S: Real, const N: usize> Dual<S, N> {
    /// A constant: all derivatives zero.
    #[must_use]
    pub fn constant(re: S) -> Self {
        Self {
            re,
            eps: [S::cst(0.0); N],
        }
    }

    /// The `i`-th independent variable with value `re`.
    #[must_use]
    pub fn variable(re: S, i: usize) -> Self {
        let mut d = Self::constant(re);
        d.eps[i] = S::cst(1.0);
        d
    }

    /// `f(self)` given `f(re)` and `f'(re)`: the chain rule.
    fn chain(self, f: S, df: S) -> Self {
        Self {
            re: f,
            eps: self.eps.map(|e| e * df),
        }
    }
}

impl<S: Real, const N: usize> Add for Dual<S, N> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            re: self.re + o.re,
            eps: std::array::from_fn(|i| self.eps[i] + o.eps[i]),
        }
    }
}

impl<S: Real, const N: usize> Sub for Dual<S, N> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self {
            re: self.re - o.re,
            eps: std::array::from_fn(|i| self.eps[i] - o.eps[i]),
        }
    }
}

#[expect(clippy::suspicious_arithmetic_impl, reason = "the product rule adds")]
impl<S: Real, const N: usize> Mul for Dual<S, N> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        Self {
            re: self.re * o.re,
            eps: std::array::from_fn(|i| self.re * o.eps[i] + self.eps[i] * o.re),
        }
    }
}

impl<S: Real, const N: usize> Div for Dual<S, N> {
    type Output = Self;
    fn div(self, o: Self) -> Self {
        let inv = S::cst(1.0) / o.re;
        let re = self.re * inv;
        Self {
            re,
            eps: std::array::from_fn(|i| (self.eps[i] - re * o.eps[i]) * inv),
        }
    }
}

impl<S: Real, const N: usize> Neg for Dual<S, N> {
    type Output = Self;
    fn neg(self) -> Self {
        Self {
            re: -self.re,
            eps: self.eps.map(|e| -e),
        }
    }
}

impl<S: Value, const N: usize> Real for Dual<S, N> {
    fn cst(x: f64) -> Self {
        Self::constant(S::cst(x))
    }
    fn sqrt(self) -> Self {
        let r = self.re.sqrt();
        self.chain(r, S::cst(0.5) / r)
    }
    fn min(self, other: Self) -> Self {
        if other.re.value() < self.re.value() {
            other
        } else {
            self
        }
    }
    fn max(self, other: Self) -> Self {
        if other.re.value() > self.re.value() {
            other
        } else {
            self
        }
    }
}

/// Value and Jacobian of `f: Rⁿ → Rᵐ` at `x`, by one forward pass on [`Dual`] numbers.
/// The Jacobian is row-major, `m × n`.
pub fn jacobian<const N: usize, const M: usize>(
    f: impl Fn(&[Dual<f64, N>; N]) -> [Dual<f64, N>; M],
    x: &[f64; N],
) -> ([f64; M], [[f64; N]; M]) {
    let seeded = std::array::from_fn(|i| Dual::variable(x[i], i));
    let out = f(&seeded);
    (out.map(|d| d.re), out.map(|d| d.eps))
}

/// Value, Jacobian and the Hessian of `wᵀ f` at `x`, for a weight vector `w` (the Hessian of a
/// Lagrangian when `w` holds the multipliers). One nested forward pass per input direction.
pub fn hessian_of_weighted<const N: usize, const M: usize>(
    f: impl Fn(&[Dual<Dual<f64, N>, 1>; N]) -> [Dual<Dual<f64, N>, 1>; M] + Sync,
    x: &[f64; N],
    w: &[f64; M],
) -> ([f64; M], [[f64; N]; M], [[f64; N]; N]) {
    let mut value = [0.0; M];
    let mut jac = [[0.0; N]; M];
    let mut hess = [[0.0; N]; N];
    for j in 0..N {
        let seeded: [Dual<Dual<f64, N>, 1>; N] = std::array::from_fn(|i| {
            let inner = Dual::variable(x[i], i);
            let mut d = Dual::constant(inner);
            if i == j {
                d.eps[0] = Dual::constant(1.0);
            }
            d
        });
        let out = f(&seeded);
        if j == 0 {
            value = out.map(|d| d.re.re);
            jac = out.map(|d| d.re.eps);
        }
        // out[m].eps[0] = ∂f_m/∂x_j as a dual in all directions: its eps are ∂²f_m/∂x_j∂x_k.
        for (m, d) in out.iter().enumerate() {
            for k in 0..N {
                hess[j][k] += w[m] * d.eps[0].eps[k];
            }
        }
    }
    (value, jac, hess)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_of_a_known_function() {
        // f(x, y) = (x y / sqrt(x), x - y²) = (sqrt(x) y, x - y²) at (4, 3).
        let f = |v: &[Dual<f64, 2>; 2]| [v[0] * v[1] / v[0].sqrt(), v[0] - v[1] * v[1]];
        let (val, jac) = jacobian(f, &[4.0, 3.0]);
        assert!((val[0] - 6.0).abs() < 1e-12 && (val[1] + 5.0).abs() < 1e-12);
        // ∂(√x y)/∂x = y / (2√x) = 0.75, ∂/∂y = √x = 2; ∂(x − y²) = (1, −6).
        let expect = [[0.75, 2.0], [1.0, -6.0]];
        for (row, want) in jac.iter().zip(expect) {
            for (a, b) in row.iter().zip(want) {
                assert!((a - b).abs() < 1e-12, "{jac:?}");
            }
        }
    }

    #[test]
    fn hessian_of_a_weighted_sum() {
        // w = (1, 2): L = √x y + 2 (x − y²); ∂²L/∂x² = −y / (4 x^1.5) = −3/32, ∂²/∂x∂y = 1/(2√x)
        // = 0.25, ∂²/∂y² = −4.
        let f = |v: &[Dual<Dual<f64, 2>, 1>; 2]| [v[0] * v[1] / v[0].sqrt(), v[0] - v[1] * v[1]];
        let (_, _, h) = hessian_of_weighted(f, &[4.0, 3.0], &[1.0, 2.0]);
        let expect = [[-3.0 / 32.0, 0.25], [0.25, -4.0]];
        for (row, want) in h.iter().zip(expect) {
            for (a, b) in row.iter().zip(want) {
                assert!((a - b).abs() < 1e-12, "{h:?}");
            }
        }
    }
}
