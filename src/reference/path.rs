//! The reference's geometric path parameterised by arc length: what the contouring objective
//! measures lag and contour errors against.
//!
//! Built from a [`Trajectory`]'s positions through the cubic Hermite interpolation of
//! [`Trajectory::state_at`], resampled at a uniform arc-length step into a table of points and unit
//! tangents. Lookups interpolate that table linearly, the same formula the WGSL twin uses, so CPU
//! and GPU agree on the path.

use glam::DVec3;

use crate::model::{LANES, LanePoint, Lanes, Real, dot};

use super::Trajectory;

/// Arc-length step of the table, m.
pub const ARC_STEP_M: f64 = 0.02;

/// A path `p(θ)`, `θ ∈ [0, length]` metres along it.
#[derive(Clone, Debug, PartialEq)]
pub struct ArcPath {
    /// Points at `θ = i · ARC_STEP_M`.
    points: Vec<DVec3>,
    /// Unit tangents at the same arc lengths.
    tangents: Vec<DVec3>,
    /// Arc length reached by the trajectory every [`TIME_STEP_S`] from its start.
    arc_at_time: Vec<f64>,
}

/// How far around the last progress a measured position is projected, m.
const LOCATE_WINDOW_M: f64 = 3.0;

/// Time step of the time-to-arc-length table, s.
const TIME_STEP_S: f64 = 0.01;

impl ArcPath {
    /// The path of a trajectory's positions.
    ///
    /// # Panics
    /// If the trajectory does not move (a path needs a length).
    #[must_use]
    pub fn from_trajectory(trajectory: &Trajectory) -> Self {
        // Dense samples in time (1 ms), then cumulative chord length ≈ arc length.
        let t0 = trajectory.samples[0].t;
        let duration = trajectory.duration_s();
        let steps = (duration / 1e-3).ceil().max(1.0) as usize;
        let dense: Vec<DVec3> = (0..=steps)
            .map(|i| {
                let x = trajectory.state_at(t0 + duration * i as f64 / steps as f64);
                DVec3::new(x[0], x[1], x[2])
            })
            .collect();
        let mut cumulative = vec![0.0];
        for w in dense.windows(2) {
            cumulative.push(cumulative[cumulative.len() - 1] + w[0].distance(w[1]));
        }
        let length = cumulative[cumulative.len() - 1];
        assert!(length > ARC_STEP_M, "a reference path needs a length");
        let n = (length / ARC_STEP_M).floor() as usize;
        let mut points = Vec::with_capacity(n + 1);
        let mut j = 0;
        for i in 0..=n {
            let s = i as f64 * ARC_STEP_M;
            while j + 2 < cumulative.len() && cumulative[j + 1] < s {
                j += 1;
            }
            let span = (cumulative[j + 1] - cumulative[j]).max(1e-12);
            let f = ((s - cumulative[j]) / span).clamp(0.0, 1.0);
            points.push(dense[j].lerp(dense[j + 1], f));
        }
        let last = points.len() - 1;
        let tangents = (0..points.len())
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(last));
                (points[b] - points[a]).normalize_or_zero()
            })
            .collect();
        // Dense samples are 1 ms apart.
        let stride = ((TIME_STEP_S / (duration / steps as f64)).round() as usize).max(1);
        let arc_at_time = cumulative.iter().step_by(stride).copied().collect();
        Self {
            points,
            tangents,
            arc_at_time,
        }
    }

    /// The arc length the trajectory had reached `t` seconds after its start (clamped).
    #[must_use]
    pub fn arc_length_at_time(&self, t: f64) -> f64 {
        let x = (t / TIME_STEP_S).clamp(0.0, (self.arc_at_time.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.arc_at_time.len().saturating_sub(2));
        let f = x - i as f64;
        match (self.arc_at_time.get(i), self.arc_at_time.get(i + 1)) {
            (Some(a), Some(b)) => a + f * (b - a),
            (Some(a), None) => *a,
            _ => 0.0,
        }
    }

    /// The time after its start at which the trajectory reached arc length `theta` (clamped):
    /// the inverse of [`ArcPath::arc_length_at_time`].
    #[must_use]
    pub fn time_at_arc_length(&self, theta: f64) -> f64 {
        let table = &self.arc_at_time;
        let i = table.partition_point(|&s| s <= theta);
        if i == 0 {
            return 0.0;
        }
        if i == table.len() {
            return (table.len() - 1) as f64 * TIME_STEP_S;
        }
        let (a, b) = (table[i - 1], table[i]);
        let f = if b > a { (theta - a) / (b - a) } else { 0.0 };
        (i as f64 - 1.0 + f) * TIME_STEP_S
    }

    /// Length of the path, m.
    #[must_use]
    pub fn length(&self) -> f64 {
        (self.points.len() - 1) as f64 * ARC_STEP_M
    }

    /// Position and unit tangent at arc length `theta` (clamped to the path).
    #[must_use]
    pub fn sample(&self, theta: f64) -> (DVec3, DVec3) {
        let (i, f) = self.segment(theta);
        (
            self.points[i].lerp(self.points[i + 1], f),
            self.tangents[i]
                .lerp(self.tangents[i + 1], f)
                .normalize_or_zero(),
        )
    }

    /// The table interval holding arc length `theta` (clamped to the path) and the fraction of
    /// it before `theta`.
    fn segment(&self, theta: f64) -> (usize, f64) {
        let x = (theta / ARC_STEP_M).clamp(0.0, (self.points.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.points.len() - 2);
        (i, x - i as f64)
    }

    /// [`ArcPath::sample`] at `theta0 + advanced` for each of `LANES` progress values, in `f32`
    /// lanes (the CPU backend's rollouts): the point and the unit tangent.
    #[must_use]
    pub fn sample_lanes(&self, theta0: f64, advanced: Lanes) -> (LanePoint, LanePoint) {
        // Columns: this point, the next, this tangent, the next (xyz each), then the fraction.
        let mut columns = [[0f32; LANES]; 13];
        for (l, a) in advanced.to_array().into_iter().enumerate() {
            let (i, f) = self.segment(theta0 + f64::from(a));
            let ends = [
                self.points[i],
                self.points[i + 1],
                self.tangents[i],
                self.tangents[i + 1],
            ];
            for (e, v) in ends.iter().enumerate() {
                for c in 0..3 {
                    columns[3 * e + c][l] = v[c] as f32;
                }
            }
            columns[12][l] = f as f32;
        }
        let f = Lanes::from_array(columns[12]);
        let lerp = |at: usize| {
            let (a, b) = (
                Lanes::from_array(columns[at]),
                Lanes::from_array(columns[at + 3]),
            );
            a + (b - a) * f
        };
        let point = [lerp(0), lerp(1), lerp(2)];
        let tangent = [lerp(6), lerp(7), lerp(8)];
        let length2 = dot(&tangent, &tangent);
        let zero = Lanes::splat(0.0);
        let inv = Lanes::splat(1.0) / length2.max(Lanes::splat(f32::MIN_POSITIVE)).sqrt();
        let nonzero = zero.lt(length2);
        (
            point,
            tangent.map(|t| Lanes::select(nonzero, t * inv, zero)),
        )
    }

    /// The arc length of the point of the path nearest to `p`, searched within `window` metres of
    /// `guess` (the path crosses itself on a figure-8: a global search would jump branches).
    #[must_use]
    pub fn project(&self, p: DVec3, guess: f64, window: f64) -> f64 {
        let last = self.points.len() - 1;
        let lo = ((guess - window) / ARC_STEP_M).floor().max(0.0) as usize;
        let hi = (((guess + window) / ARC_STEP_M).ceil() as usize).min(last);
        let lo = lo.min(hi);
        let best = (lo..=hi)
            .min_by(|&a, &b| {
                self.points[a]
                    .distance_squared(p)
                    .total_cmp(&self.points[b].distance_squared(p))
            })
            .unwrap_or(lo);
        // Refine on the two segments next to the nearest table point.
        let mut result = best as f64 * ARC_STEP_M;
        let mut nearest = self.points[best].distance_squared(p);
        for i in [best.saturating_sub(1), best.min(last - 1)] {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let f = ((p - a).dot(b - a) / (b - a).length_squared().max(1e-18)).clamp(0.0, 1.0);
            let d = a.lerp(b, f).distance_squared(p);
            if d < nearest {
                nearest = d;
                result = (i as f64 + f) * ARC_STEP_M;
            }
        }
        result
    }

    /// The measured state's progress along the path and its speed along the tangent (clamped to
    /// `0..=speed_max`), continuing from `last` (the previous step's progress, `None` at the
    /// first step). Never backwards: a projection behind the last one is noise around a stop.
    /// The first step (a controller may start mid-race, when the viewer switches to it) searches
    /// around where the reference was at `time_s`, so that it finds the lap being flown.
    #[must_use]
    pub fn locate(
        &self,
        time_s: f64,
        position: DVec3,
        velocity: DVec3,
        last: Option<f64>,
        speed_max: f64,
    ) -> (f64, f64) {
        let theta = match last {
            Some(last) => self.project(position, last, LOCATE_WINDOW_M).max(last),
            None => self.project(
                position,
                self.arc_length_at_time(time_s),
                4.0 * LOCATE_WINDOW_M,
            ),
        };
        let (_, tangent) = self.sample(theta);
        (theta, tangent.dot(velocity).clamp(0.0, speed_max))
    }

    /// The part of the table covering arc lengths `lo..hi` (clamped to the path), as GPU words:
    /// per point `(x, y, z, tx, ty, tz)`. Returns the arc length of its first point and the
    /// number of points (at least 2). A WGSL lookup at `θ − first` with the formula of
    /// [`ArcPath::sample`] gives the same point, so only the reachable window need be uploaded.
    pub fn push_gpu_window(&self, lo: f64, hi: f64, out: &mut Vec<f32>) -> (f64, usize) {
        let last = self.points.len() - 1;
        let first = ((lo / ARC_STEP_M).floor().max(0.0) as usize).min(last - 1);
        let end = (((hi / ARC_STEP_M).ceil() as usize) + 1).clamp(first + 1, last);
        for (p, t) in self.points[first..=end]
            .iter()
            .zip(&self.tangents[first..=end])
        {
            out.extend([p.x, p.y, p.z, t.x, t.y, t.z].map(|v| v as f32));
        }
        (first as f64 * ARC_STEP_M, end - first + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::Sample;

    /// A quarter circle of radius 2 flown at 1 rad/s, sampled every 0.05 s.
    fn quarter_circle() -> Trajectory {
        let samples = (0..=31)
            .map(|i| {
                let t = f64::from(i) * 0.05;
                let mut x = [0.0; crate::model::STATE_DIM];
                x[0] = 2.0 * t.cos();
                x[1] = 2.0 * t.sin();
                x[3] = -2.0 * t.sin();
                x[4] = 2.0 * t.cos();
                x[6] = 1.0;
                Sample { t, x, u: [0.0; 4] }
            })
            .collect();
        Trajectory { samples }
    }

    #[test]
    fn arc_length_tangent_and_projection_of_a_circle() {
        let path = ArcPath::from_trajectory(&quarter_circle());
        // Arc length of 1.55 rad on radius 2.
        assert!((path.length() - 3.1).abs() < 0.03, "{}", path.length());
        let (p, t) = path.sample(2.0);
        // θ = 2 m is the angle 1 rad.
        assert!(p.distance(DVec3::new(2.0 * 1f64.cos(), 2.0 * 1f64.sin(), 0.0)) < 1e-3);
        assert!(t.distance(DVec3::new(-(1f64.sin()), 1f64.cos(), 0.0)) < 1e-2);
        // A point 0.5 m outside the circle at angle 0.5 projects to θ = 1.
        let outside = DVec3::new(2.5 * 0.5f64.cos(), 2.5 * 0.5f64.sin(), 0.0);
        assert!((path.project(outside, 1.2, 1.0) - 1.0).abs() < 1e-3);
        // Flown at 2 m/s: 1.1 s in, the trajectory is 2.2 m along, and back.
        assert!((path.arc_length_at_time(1.1) - 2.2).abs() < 1e-3);
        assert!((path.time_at_arc_length(2.2) - 1.1).abs() < 1e-3);
        assert!(path.time_at_arc_length(-1.0).abs() < 1e-12);
        assert!((path.time_at_arc_length(10.0) - 1.55).abs() < 0.011);
    }
}
