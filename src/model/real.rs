//! The scalar abstraction the dynamics are written over.
//!
//! One definition of the quadrotor model serves three users: the simulator (`f64`), the CPU MPPI
//! backend ([`Lanes`], several samples at once in SIMD registers, with the lane points of
//! `model::lanes`) and the Jacobians and Hessians of the OCP and the planner (dual numbers).
//! Each of them implements [`Real`].

use std::ops::{Add, Div, Mul, Neg, Sub};

/// The SIMD vectors the CPU backend computes in: one AVX-512 register of `f32` (16 lanes) when
/// the build targets AVX-512 (`target-cpu=native`, set in `.cargo/config.toml`, on such a
/// machine), one AVX2 register (8 lanes) otherwise. Chosen at compile time because `wide`
/// selects its instructions by the build's target features. The features `lanes-8` and
/// `lanes-16` force a width whatever the CPU (16 lanes on AVX2 run as two halves), so one
/// machine can check that both widths fly the same races (`tools/flight-fingerprint.sh
/// --check`): every lane's arithmetic is IEEE `+ − × ÷ √` without fused or approximate
/// instructions, and the reductions over samples are eight wide in every build (`mppi::cpu`).
#[cfg(all(feature = "lanes-8", feature = "lanes-16"))]
compile_error!("the features `lanes-8` and `lanes-16` exclude each other");
#[cfg(any(
    feature = "lanes-16",
    all(target_feature = "avx512f", not(feature = "lanes-8"))
))]
pub(crate) mod simd {
    pub use wide::{f32x16 as F32, i32x16 as I32, u32x16 as U32};
}
#[cfg(not(any(
    feature = "lanes-16",
    all(target_feature = "avx512f", not(feature = "lanes-8"))
)))]
pub(crate) mod simd {
    pub use wide::{f32x8 as F32, i32x8 as I32, u32x8 as U32};
}
use simd::F32;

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

/// Number of MPPI samples advanced together by the CPU backend (one SIMD register of `f32`).
pub const LANES: usize = F32::LANES as usize;

/// Eight `f32` lanes (an AVX2 register): the width in which the CPU backend's weighted update
/// sums in every build, so that its rounding does not follow `LANES` (`mppi::cpu`).
pub(crate) type Eight = wide::f32x8;

/// The lanes of an [`Eight`].
pub(crate) const EIGHT: usize = 8;

/// `LANES` independent `f32` values operated on element-wise, one SIMD register ([`simd`]`::F32`:
/// explicit SIMD instructions, not left to the auto-vectoriser, which scalarised parts of the
/// RK4 step and cost 1.6x; measured in BENCHMARKS.md). Products and sums are not fused: the
/// WGSL twin is not fused on lavapipe, and fusing only here moved CPU/GPU costs 1.6e-4 apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lanes(F32);

impl Lanes {
    /// All lanes set to `x`.
    #[inline(always)]
    #[must_use]
    pub fn splat(x: f32) -> Self {
        Self(F32::splat(x))
    }

    /// The lanes from an array.
    #[inline(always)]
    #[must_use]
    pub fn from_array(a: [f32; LANES]) -> Self {
        Self(F32::from_array(a))
    }

    /// The `LANES` × `LANES` transpose: lane `l` of `rows[i]` becomes element `i` of the `l`-th array
    /// (in-register shuffles; it turns sample-interleaved lanes back into per-sample vectors).
    #[inline(always)]
    #[must_use]
    pub fn transpose(rows: [Self; LANES]) -> [[f32; LANES]; LANES] {
        F32::transpose(rows.map(|r| r.0)).map(F32::to_array)
    }

    /// The lanes as an array.
    #[inline(always)]
    #[must_use]
    pub fn to_array(self) -> [f32; LANES] {
        self.0.to_array()
    }

    /// The lanes in groups of [`EIGHT`], in lane order (one group of 8 lanes, two of 16).
    #[inline(always)]
    #[must_use]
    pub(crate) fn eights(self) -> [Eight; LANES / EIGHT] {
        let a = self.0.to_array();
        std::array::from_fn(|g| {
            Eight::from(std::array::from_fn::<f32, EIGHT, _>(|l| a[g * EIGHT + l]))
        })
    }

    /// Lane `l`.
    #[inline(always)]
    #[must_use]
    pub fn lane(self, l: usize) -> f32 {
        self.0.to_array()[l]
    }

    /// `self` with lane `l` replaced by `value`.
    #[inline(always)]
    #[must_use]
    pub fn with_lane(self, l: usize, value: f32) -> Self {
        let mut a = self.0.to_array();
        a[l] = value;
        Self::from_array(a)
    }

    /// Absolute values.
    #[inline(always)]
    #[must_use]
    pub fn abs(self) -> Self {
        Self(self.0.abs())
    }

    /// Lanes where `self < other`.
    #[inline(always)]
    #[must_use]
    pub fn lt(self, other: Self) -> LaneMask {
        LaneMask(self.0.simd_lt(other.0))
    }

    /// Lanes where `self <= other`.
    #[inline(always)]
    #[must_use]
    pub fn le(self, other: Self) -> LaneMask {
        LaneMask(self.0.simd_le(other.0))
    }

    /// `if_true` in the lanes of `mask`, `if_false` in the others (branch-free `if`).
    #[inline(always)]
    #[must_use]
    pub fn select(mask: LaneMask, if_true: Self, if_false: Self) -> Self {
        Self(mask.0.select(if_true.0, if_false.0))
    }
}

/// The per-lane truth value of a comparison of [`Lanes`].
#[derive(Clone, Copy, Debug)]
pub struct LaneMask(F32);

impl LaneMask {
    /// The mask of the lanes whose bit is set in `bits` (lane `l` is bit `l`).
    #[inline(always)]
    #[must_use]
    pub fn from_bits(bits: u32) -> Self {
        Self(
            F32::from_array(std::array::from_fn(|l| (bits >> l & 1) as f32))
                .simd_eq(F32::splat(1.0)),
        )
    }

    /// The lanes in both masks.
    #[inline(always)]
    #[must_use]
    pub fn and(self, other: Self) -> Self {
        Self(self.0 & other.0)
    }

    /// One bit per lane, lane `l` in bit `l`.
    #[inline(always)]
    #[must_use]
    pub fn bits(self) -> u32 {
        self.0.to_bitmask()
    }
}

macro_rules! lanes_binop {
    ($tr:ident, $m:ident, $op:tt) => {
        impl $tr for Lanes {
            type Output = Self;
            #[inline(always)]
            fn $m(self, o: Self) -> Self {
                Self(self.0 $op o.0)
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
        Self(-self.0)
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn cst(x: f64) -> Self {
        Self::splat(x as f32)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Self(self.0.sqrt())
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        Self(self.0.min(other.0))
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        Self(self.0.max(other.0))
    }
}
