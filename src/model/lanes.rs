//! Points in SIMD lanes: a position for each of `LANES` samples, one [`Lanes`] register per
//! coordinate, and the few vector helpers the CPU backend's objectives, the gate geometry and the
//! arc-length path compute with.

use glam::DVec3;

use super::{LANES, Lanes, P, State};

/// One bit per lane for which `pred` holds (lane `l` is bit `l`), for a `LaneMask` or a test of
/// whether any lane needs a branch.
#[inline(always)]
#[must_use]
pub fn lane_bits(pred: impl Fn(usize) -> bool) -> u32 {
    (0..LANES).filter(|&l| pred(l)).fold(0, |b, l| b | 1 << l)
}

/// A point for each of `LANES` samples, one register per coordinate.
pub type LanePoint = [Lanes; 3];

/// `p` in every lane.
#[must_use]
pub fn splat_point(p: DVec3) -> LanePoint {
    p.to_array().map(|c| Lanes::splat(c as f32))
}

/// The position of lane `l` of `p`, in `f64` for the exact crossing tests.
#[must_use]
pub fn lane_point(p: &LanePoint, l: usize) -> DVec3 {
    DVec3::new(
        f64::from(p[0].lane(l)),
        f64::from(p[1].lane(l)),
        f64::from(p[2].lane(l)),
    )
}

/// The position of every lane of a state.
#[inline(always)]
#[must_use]
pub fn lane_position(s: &State<Lanes>) -> LanePoint {
    [s[P], s[P + 1], s[P + 2]]
}

/// The dot product of two lane points, lane by lane.
#[inline(always)]
#[must_use]
pub fn dot(a: &LanePoint, b: &LanePoint) -> Lanes {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
