//! Gate geometry: frames, planes, and how a path segment crosses a gate.
//!
//! A gate's traversal direction (its normal) is its local +x after yaw, pitch and roll; its
//! opening spans local y (width) and z (height). The referee and the objectives classify
//! segments with the one function [`GateFrame::classify`].

use glam::DVec3;

use crate::model::{LanePoint, Lanes, Real, dot, splat_point};

use super::Gate;

/// How far beside a gate's opening (from its centre, in its plane) a crossing of its plane still
/// counts as a miss of that gate rather than flying elsewhere, m.
pub const MISS_RADIUS_M: f64 = 3.0;

/// A gate placed in the world, ready for crossing tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateFrame {
    /// Centre of the opening in the world frame.
    pub center: DVec3,
    /// Traversal direction (unit).
    pub normal: DVec3,
    /// Width direction of the opening (unit).
    pub axis_w: DVec3,
    /// Height direction of the opening (unit).
    pub axis_h: DVec3,
    /// Half the inner width, m.
    pub half_w: f64,
    /// Half the inner height, m.
    pub half_h: f64,
    /// Width of the solid frame around the opening, m.
    pub border: f64,
}

/// What a straight segment from `a` to `b` does with respect to one gate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Crossing {
    /// The segment does not cross the gate's plane near the gate.
    Clear,
    /// Crossed the plane in the traversal direction inside the opening.
    Through {
        /// Distance of the crossing point from the opening's centre, m.
        offset_m: f64,
        /// Fraction of the segment at which the plane was crossed.
        fraction: f64,
    },
    /// Crossed the plane through the solid frame (either direction): a collision.
    Frame,
    /// Crossed the plane in the traversal direction beside the frame.
    Beside {
        /// Distance of the crossing point from the opening's centre, m.
        offset_m: f64,
    },
    /// Crossed through the opening against the traversal direction.
    WrongWay,
}

impl GateFrame {
    /// Places `gate` in the world.
    #[must_use]
    pub fn new(gate: &Gate) -> Self {
        let (yaw, pitch, roll) = (
            gate.yaw_deg.to_radians(),
            gate.pitch_deg.to_radians(),
            gate.roll_deg.to_radians(),
        );
        // R = Rz(yaw) Ry(pitch) Rx(roll); its columns are the gate's axes.
        let rot = glam::DMat3::from_rotation_z(yaw)
            * glam::DMat3::from_rotation_y(pitch)
            * glam::DMat3::from_rotation_x(roll);
        Self {
            center: DVec3::from(gate.position),
            normal: rot.x_axis,
            axis_w: rot.y_axis,
            axis_h: rot.z_axis,
            half_w: gate.size[0] / 2.0,
            half_h: gate.size[1] / 2.0,
            border: gate.border_m,
        }
    }

    /// Squared distance from the centre to a corner of the opening, m².
    #[must_use]
    pub fn corner_radius2(&self) -> f64 {
        self.half_w * self.half_w + self.half_h * self.half_h
    }

    /// Squared radius of the sphere around the centre that holds the whole frame, m².
    #[must_use]
    pub fn outer_radius2(&self) -> f64 {
        let (w, h) = (self.half_w + self.border, self.half_h + self.border);
        w * w + h * h
    }

    /// Signed distance of `p` from the gate's plane: negative in front (not yet passed).
    #[must_use]
    pub fn signed_distance(&self, p: DVec3) -> f64 {
        self.normal.dot(p - self.center)
    }

    /// Offset of `p` from the centre within the gate's plane, as (width, height) coordinates.
    #[must_use]
    pub fn in_plane(&self, p: DVec3) -> (f64, f64) {
        let d = p - self.center;
        (self.axis_w.dot(d), self.axis_h.dot(d))
    }

    /// Classifies the straight segment from `a` to `b`.
    #[must_use]
    pub fn classify(&self, a: DVec3, b: DVec3) -> Crossing {
        self.classify_signed(a, b, self.signed_distance(a), self.signed_distance(b))
    }

    /// [`GateFrame::classify`] given the ends' signed distances `sa`, `sb`, for loops that
    /// carry them from one segment to the next.
    #[inline]
    #[must_use]
    pub fn classify_signed(&self, a: DVec3, b: DVec3, sa: f64, sb: f64) -> Crossing {
        let forward = sa < 0.0 && sb >= 0.0;
        let backward = sa >= 0.0 && sb < 0.0;
        if !forward && !backward {
            return Crossing::Clear;
        }
        let fraction = sa / (sa - sb);
        let hit = a + (b - a) * fraction;
        let (y, z) = self.in_plane(hit);
        let inside = y.abs() <= self.half_w && z.abs() <= self.half_h;
        let in_frame = y.abs() <= self.half_w + self.border && z.abs() <= self.half_h + self.border;
        match (inside, in_frame, forward) {
            (true, _, true) => Crossing::Through {
                offset_m: norm(y, z),
                fraction,
            },
            (true, _, false) => Crossing::WrongWay,
            (false, true, _) => Crossing::Frame,
            (false, false, true) => Crossing::Beside {
                offset_m: norm(y, z),
            },
            (false, false, false) => Crossing::Clear,
        }
    }

    /// Appends the frame in the layout of `Frame` in `shaders/gate_geometry.wgsl` (16 words).
    pub fn push_gpu_words(&self, out: &mut Vec<f32>) {
        debug_assert!(
            out.len().is_multiple_of(4),
            "the kernels load a frame as four vec4s"
        );
        for v in [self.center, self.normal, self.axis_w, self.axis_h] {
            out.extend(v.to_array().map(|c| c as f32));
        }
        out.extend([
            self.half_w as f32,
            self.half_h as f32,
            self.border as f32,
            0.0,
        ]);
    }

    /// The four outer and four inner corners of the frame, for drawing.
    #[must_use]
    pub fn corners(&self, outer: bool) -> [DVec3; 4] {
        let grow = if outer { self.border } else { 0.0 };
        let (w, h) = (self.half_w + grow, self.half_h + grow);
        [(-w, -h), (w, -h), (w, h), (-w, h)]
            .map(|(y, z)| self.center + self.axis_w * y + self.axis_h * z)
    }
}

/// A gate's geometry in [`Lanes`], for costing `LANES` rollouts at once (the CPU backend's
/// objectives; `f32`, like their WGSL twins).
#[derive(Clone, Copy, Debug)]
pub struct LaneFrame {
    center: LanePoint,
    normal: LanePoint,
    axis_w: LanePoint,
    axis_h: LanePoint,
    outer: [f32; 2],
}

impl LaneFrame {
    /// `frame` broadcast to every lane.
    #[must_use]
    pub fn new(frame: &GateFrame) -> Self {
        Self {
            center: splat_point(frame.center),
            normal: splat_point(frame.normal),
            axis_w: splat_point(frame.axis_w),
            axis_h: splat_point(frame.axis_h),
            outer: [
                (frame.half_w + frame.border) as f32,
                (frame.half_h + frame.border) as f32,
            ],
        }
    }

    /// `p` relative to the gate centre.
    #[inline(always)]
    #[must_use]
    pub fn offset(&self, p: &LanePoint) -> LanePoint {
        std::array::from_fn(|i| p[i] - self.center[i])
    }

    /// The traversal direction, in every lane.
    #[inline(always)]
    #[must_use]
    pub fn normal_lanes(&self) -> &LanePoint {
        &self.normal
    }

    /// Signed distance from the gate's plane: negative in front (not yet passed).
    #[inline(always)]
    #[must_use]
    pub fn signed_distance(&self, p: &LanePoint) -> Lanes {
        dot(&self.normal, &self.offset(p))
    }

    /// The component along the traversal direction of an offset from the centre.
    #[inline(always)]
    #[must_use]
    pub fn axial(&self, d: &LanePoint) -> Lanes {
        dot(&self.normal, d)
    }

    /// Length of a path from `p` to the gate centre that reaches it from the front.
    ///
    /// In front of the gate's plane this is the straight distance. Behind it, the path goes
    /// radially out and around the frame (kept `clearance_m` away from its outer edge) and back
    /// through the plane: `|p − e| + |e − c|` with `e` the point on the plane where it passes.
    #[inline(always)]
    #[must_use]
    pub fn distance_from_front(&self, p: &LanePoint, clearance_m: f32) -> Lanes {
        let d = self.offset(p);
        let straight = dot(&d, &d).sqrt();
        let behind = dot(&self.normal, &d);
        let zero = Lanes::splat(0.0);
        if zero.lt(behind).bits() == 0 {
            return straight; // every lane in front: the common case, and a cheap one
        }
        let (y, z) = (dot(&self.axis_w, &d), dot(&self.axis_h, &d));
        let outer_w = Lanes::splat(self.outer[0] + clearance_m);
        let scale = (y.abs() * Lanes::splat(1.0 / (self.outer[0] + clearance_m)))
            .max(z.abs() * Lanes::splat(1.0 / (self.outer[1] + clearance_m)));
        // Already beside the frame: straight back through the plane, then in to the centre.
        let beside = behind + norm(y, z);
        // Behind the frame: out to its edge, radially from the centre, then around.
        let radial = Lanes::splat(1e-9).lt(scale);
        let inv_scale = Lanes::splat(1.0) / scale.max(Lanes::splat(1e-9));
        let ey = Lanes::select(radial, y * inv_scale, outer_w);
        let ez = Lanes::select(radial, z * inv_scale, zero);
        let around = norm(behind, norm(ey - y, ez - z)) + norm(ey, ez);
        let behind_distance = Lanes::select(Lanes::splat(1.0).le(scale), beside, around);
        Lanes::select(behind.le(zero), straight, behind_distance)
    }
}

/// `√(a² + b²)`; `f64::hypot` guards against overflow at a cost the hot loops do not need.
#[inline]
fn norm<S: Real>(a: S, b: S) -> S {
    (a * a + b * b).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gate_facing_x() -> GateFrame {
        GateFrame::new(&Gate {
            position: [0.0, 0.0, 2.0],
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            size: [1.5, 1.0],
            border_m: 0.2,
        })
    }

    #[test]
    fn forward_through_the_opening_passes() {
        let g = gate_facing_x();
        let c = g.classify(DVec3::new(-0.5, 0.3, 2.1), DVec3::new(0.5, 0.3, 2.1));
        let Crossing::Through { offset_m, fraction } = c else {
            panic!("{c:?}")
        };
        assert!((offset_m - 0.1f64.hypot(0.3)).abs() < 1e-12);
        assert!((fraction - 0.5).abs() < 1e-12);
    }

    #[test]
    fn backward_through_the_opening_is_wrong_way() {
        let g = gate_facing_x();
        let c = g.classify(DVec3::new(0.5, 0.0, 2.0), DVec3::new(-0.5, 0.0, 2.0));
        assert_eq!(c, Crossing::WrongWay);
    }

    #[test]
    fn through_the_border_is_a_collision_both_ways() {
        let g = gate_facing_x();
        // Width half 0.75, border to 0.95: y = 0.85 is in the frame.
        let (a, b) = (DVec3::new(-0.1, 0.85, 2.0), DVec3::new(0.1, 0.85, 2.0));
        assert_eq!(g.classify(a, b), Crossing::Frame);
        assert_eq!(g.classify(b, a), Crossing::Frame);
        // Height half 0.5: z = 2.6 is in the top bar.
        assert_eq!(
            g.classify(DVec3::new(-0.1, 0.0, 2.6), DVec3::new(0.1, 0.0, 2.6)),
            Crossing::Frame
        );
    }

    #[test]
    fn beside_the_frame_reports_the_offset() {
        let g = gate_facing_x();
        assert_eq!(
            g.classify(DVec3::new(-0.1, 1.5, 2.0), DVec3::new(0.1, 1.5, 2.0)),
            Crossing::Beside { offset_m: 1.5 }
        );
        // Beside and backwards: not this gate's business.
        assert_eq!(
            g.classify(DVec3::new(0.1, 1.5, 2.0), DVec3::new(-0.1, 1.5, 2.0)),
            Crossing::Clear
        );
    }

    #[test]
    fn segments_that_do_not_reach_the_plane_are_clear() {
        let g = gate_facing_x();
        assert_eq!(
            g.classify(DVec3::new(-2.0, 0.0, 2.0), DVec3::new(-0.01, 0.0, 2.0)),
            Crossing::Clear
        );
    }

    #[test]
    fn distance_from_front_goes_around_the_frame() {
        let g = gate_facing_x();
        let lanes = LaneFrame::new(&g);
        let c = g.center;
        let at = |p: DVec3| f64::from(lanes.distance_from_front(&splat_point(p), 0.3).lane(0));
        // In front: straight distance.
        let p = c + DVec3::new(-2.0, 0.5, 0.0);
        assert!((at(p) - p.distance(c)).abs() < 1e-5);
        // Just behind the centre: out to the edge (0.75 + 0.2 + 0.3 = 1.25 m) and back in.
        let p = c + DVec3::new(0.1, 0.0, 0.0);
        let d = at(p);
        assert!((d - (0.1f64.hypot(1.25) + 1.25)).abs() < 1e-5, "{d}");
        assert!(
            d > 2.0 * p.distance(c),
            "behind the gate is far from its front"
        );
        // On the axis behind the gate (no radial direction): out along the width.
        assert!((at(c + DVec3::new(0.5, 0.0, 0.0)) - (0.5f64.hypot(1.25) + 1.25)).abs() < 1e-5);
        // Behind and beside the frame: through the plane and in.
        let p = c + DVec3::new(0.5, 3.0, 0.0);
        assert!((at(p) - 3.5).abs() < 1e-5);
        // Continuous where the plane is crossed beside the frame.
        let q = c + DVec3::new(1e-4, 3.0, 0.0);
        assert!((at(q) - (c + DVec3::new(-1e-4, 3.0, 0.0)).distance(c)).abs() < 1e-3);
    }

    #[test]
    fn yaw_turns_the_traversal_direction() {
        let g = GateFrame::new(&Gate {
            yaw_deg: 90.0,
            ..Gate::new([0.0, 0.0, 2.0], 1.5)
        });
        assert!((g.normal - DVec3::Y).length() < 1e-12);
        let c = g.classify(DVec3::new(0.0, -0.2, 2.0), DVec3::new(0.0, 0.2, 2.0));
        assert!(matches!(c, Crossing::Through { .. }));
        assert_eq!(
            g.classify(DVec3::new(-0.2, 0.5, 2.0), DVec3::new(0.2, 0.5, 2.0)),
            Crossing::Clear
        );
    }
}
