//! The scalar abstraction the dynamics are written over.
//!
//! One definition of the quadrotor model serves three users: the simulator (`f64`), the CPU MPPI
//! backend ([`Lanes`], several samples at once in SIMD-friendly arrays) and, later, the OCP's
//! Jacobians (dual numbers). Each of them implements [`Real`].

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic the quadrotor model needs from its scalar type.
pub trait Real:
    Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// A constant, converted from `f64` (model parameters are stored in `f64`).
    fn cst(x: f64) -> Self;
    /// Square root.
    #[must_use]
    fn sqrt(self) -> Self;
    /// The smaller of two values (element-wise for lanes).
    #[must_use]
    fn min(self, other: Self) -> Self;
    /// The larger of two values (element-wise for lanes).
    #[must_use]
    fn max(self, other: Self) -> Self;
    /// `self` limited to `[lo, hi]`.
    #[must_use]
    fn clamp_to(self, lo: Self, hi: Self) -> Self {
        self.max(lo).min(hi)
    }
}

impl Real for f64 {
    fn cst(x: f64) -> Self {
        x
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
}

impl Real for f32 {
    fn cst(x: f64) -> Self {
        x as f32
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn min(self, other: Self) -> Self {
        f32::min(self, other)
    }
    fn max(self, other: Self) -> Self {
        f32::max(self, other)
    }
}

/// Number of MPPI samples advanced together by the CPU backend (one AVX2 register of `f32`).
pub const LANES: usize = 8;

/// `LANES` independent `f32` values operated on element-wise; plain arrays that LLVM vectorises.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes(pub [f32; LANES]);

impl Lanes {
    /// All lanes set to `x`.
    #[must_use]
    pub const fn splat(x: f32) -> Self {
        Self([x; LANES])
    }

    /// Applies `f` to every lane.
    #[inline(always)]
    #[must_use]
    pub fn map(self, f: impl Fn(f32) -> f32) -> Self {
        Self(self.0.map(f))
    }

    /// Combines two lane sets element-wise with `f`.
    #[inline(always)]
    #[must_use]
    pub fn zip(self, o: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        Self(std::array::from_fn(|i| f(self.0[i], o.0[i])))
    }
}

macro_rules! lanes_binop {
    ($tr:ident, $m:ident, $op:tt) => {
        impl $tr for Lanes {
            type Output = Self;
            #[inline(always)]
            fn $m(self, o: Self) -> Self {
                self.zip(o, |a, b| a $op b)
            }
        }
    };
}
lanes_binop!(Add, add, +);
lanes_binop!(Sub, sub, -);
lanes_binop!(Mul, mul, *);
lanes_binop!(Div, div, /);

impl Neg for Lanes {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn cst(x: f64) -> Self {
        Self::splat(x as f32)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f32::sqrt)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        self.zip(other, f32::min)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        self.zip(other, f32::max)
    }
}
