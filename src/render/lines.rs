//! The scene's line geometry, built on the CPU each frame: floor grid, gate frames, the drone,
//! and coloured polylines (trail, prediction).

use bytemuck::{Pod, Zeroable};
use glam::{DVec3, Vec3};

use crate::model::{P, Q, QuadParams, State, T, rotate};
use crate::track::GateFrame;

/// One end of a line segment.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct LineVertex {
    /// World position, m.
    pub position: [f32; 3],
    /// Linear RGBA.
    pub color: [f32; 4],
}

impl LineVertex {
    /// The vertex buffer layout of `vs_line` in `shaders/scene.wgsl`.
    pub const LAYOUT: wgpu::VertexBufferLayout<'static> = wgpu::VertexBufferLayout {
        array_stride: std::mem::size_of::<Self>() as u64,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x4],
    };
}

/// Gate frames not targeted.
const GATE: [f32; 4] = [0.85, 0.85, 0.9, 1.0];
/// The gate the controller flies to.
const TARGET: [f32; 4] = [0.2, 1.0, 0.35, 1.0];
const GRID: [f32; 4] = [0.35, 0.38, 0.45, 0.5];
/// Optimal predicted trajectory.
const PREDICTED: [f32; 4] = [0.3, 1.0, 0.3, 1.0];
/// Colour of the reference path: pale grey-blue, under everything else.
const REFERENCE: [f32; 4] = [0.55, 0.62, 0.75, 0.6];
/// The drone is drawn this many times its size, so it reads at track scale.
const DRONE_SCALE: f64 = 2.0;
/// The external force's arrow (wind and gusts): orange.
const WIND: [f32; 4] = [1.0, 0.6, 0.1, 1.0];

/// Line segments of a scene (pairs of vertices).
#[derive(Clone, Debug, Default)]
pub struct SceneLines {
    vertices: Vec<LineVertex>,
}

fn vertex(p: Vec3, color: [f32; 4]) -> LineVertex {
    LineVertex {
        position: p.to_array(),
        color,
    }
}

impl SceneLines {
    /// No lines.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// The segments, two vertices each.
    #[must_use]
    pub fn vertices(&self) -> &[LineVertex] {
        &self.vertices
    }

    /// A segment from `a` to `b`.
    pub fn segment(&mut self, a: DVec3, b: DVec3, color: [f32; 4]) {
        self.vertices
            .extend([vertex(a.as_vec3(), color), vertex(b.as_vec3(), color)]);
    }

    /// A polyline through `points`, segment `i` coloured `color(i)`.
    pub fn polyline(&mut self, points: &[DVec3], color: impl Fn(usize) -> [f32; 4]) {
        for (i, pair) in points.windows(2).enumerate() {
            self.segment(pair[0], pair[1], color(i));
        }
    }

    /// An arrow from `from` to `to` with a head of two short strokes (the wind on the drone).
    pub fn wind_arrow(&mut self, from: DVec3, to: DVec3) {
        let along = to - from;
        if along.length() < 1e-9 {
            return;
        }
        self.segment(from, to, WIND);
        let back = -0.25 * along;
        let side = along.cross(DVec3::Z).normalize_or(DVec3::X) * 0.12 * along.length();
        self.segment(to, to + back + side, WIND);
        self.segment(to, to + back - side, WIND);
    }

    /// The floor grid (z = 0), 1 m spacing, over `lo..hi` in x and y.
    pub fn grid(&mut self, lo: DVec3, hi: DVec3) {
        let (x0, x1, y0, y1) = (lo.x.floor(), hi.x.ceil(), lo.y.floor(), hi.y.ceil());
        let mut x = x0;
        while x <= x1 {
            self.segment(DVec3::new(x, y0, 0.0), DVec3::new(x, y1, 0.0), GRID);
            x += 1.0;
        }
        let mut y = y0;
        while y <= y1 {
            self.segment(DVec3::new(x0, y, 0.0), DVec3::new(x1, y, 0.0), GRID);
            y += 1.0;
        }
    }

    /// A gate: its opening and outer edge joined at the corners, a post to the floor and a short
    /// arrow along the traversal direction.
    pub fn gate(&mut self, frame: &GateFrame, target: bool) {
        let color = if target { TARGET } else { GATE };
        let (inner, outer) = (frame.corners(false), frame.corners(true));
        for i in 0..4 {
            let j = (i + 1) % 4;
            self.segment(inner[i], inner[j], color);
            self.segment(outer[i], outer[j], color);
            self.segment(inner[i], outer[i], color);
        }
        let bottom = 0.5 * (outer[0] + outer[1]);
        self.segment(bottom, DVec3::new(bottom.x, bottom.y, 0.0), GRID);
        self.segment(frame.center, frame.center + 0.5 * frame.normal, color);
    }

    /// The drone at state `x`: body axes, four arms and a ring per rotor shaded by its thrust
    /// (green at hover, red at full thrust).
    pub fn drone(&mut self, x: &State<f64>, quad: &QuadParams) {
        let center = DVec3::new(x[P], x[P + 1], x[P + 2]);
        let q = [x[Q], x[Q + 1], x[Q + 2], x[Q + 3]];
        let world = |b: [f64; 3]| center + DRONE_SCALE * DVec3::from(rotate(q, b));
        let d = quad.arm_m / std::f64::consts::SQRT_2;
        // Rotor positions of the torque map in `model::derivative` (1: front left, then clockwise
        // seen from below).
        let rotors = [[d, d], [-d, d], [-d, -d], [d, -d]];
        self.segment(center, world([0.12, 0.0, 0.0]), [1.0, 0.3, 0.3, 1.0]);
        self.segment(center, world([0.0, 0.0, 0.1]), [0.4, 0.6, 1.0, 1.0]);
        for (r, [rx, ry]) in rotors.into_iter().enumerate() {
            self.segment(center, world([rx, ry, 0.0]), [0.9, 0.9, 0.9, 1.0]);
            let load = ((x[T + r] - quad.thrust_min_n) / (quad.thrust_max_n - quad.thrust_min_n))
                .clamp(0.0, 1.0) as f32;
            let color = [load, 1.0 - load, 0.2, 1.0];
            let ring: Vec<DVec3> = (0..=12)
                .map(|i| {
                    let a = std::f64::consts::TAU * f64::from(i) / 12.0;
                    world([rx + 0.05 * a.cos(), ry + 0.05 * a.sin(), 0.0])
                })
                .collect();
            self.polyline(&ring, |_| color);
        }
    }

    /// The flown trail coloured by speed: blue when slow, red at `top_speed` and above.
    pub fn trail(&mut self, points: &[DVec3], speeds: &[f64], top_speed: f64) {
        self.polyline(points, |i| {
            let s = (speeds.get(i).copied().unwrap_or(0.0) / top_speed).clamp(0.0, 1.0) as f32;
            [0.2 + 0.8 * s, 0.3, 1.0 - 0.8 * s, 1.0]
        });
    }

    /// The optimal predicted trajectory.
    pub fn predicted(&mut self, points: &[DVec3]) {
        self.polyline(points, |_| PREDICTED);
    }

    /// The reference path an objective follows.
    pub fn reference(&mut self, points: &[DVec3]) {
        self.polyline(points, |_| REFERENCE);
    }
}
