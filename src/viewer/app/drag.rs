//! Gates moved with the pointer in the viewport: picking the gate under a click and dragging it
//! over the ground, up and down, or around, through the camera's projection.

use eframe::egui;

use super::RaceApp;
use crate::render::Camera;
use crate::track::Gate;

/// How near a click must land to a gate's drawn centre to pick it, points.
const PICK_RADIUS_PX: f32 = 30.0;

/// A gate that follows a drag in the viewport.
#[derive(Clone, Debug)]
pub(super) struct MovingGate {
    /// Its index in the edited track.
    gate: usize,
    how: GateDrag,
    /// Where the pointer was (viewport pixels) when the gate was `start`, seen through `camera`
    /// in a viewport at `rect`: where the drag began, or where any of these last changed (a
    /// modifier pressed or released, a panel resized, the camera reset by a new race).
    from: egui::Vec2,
    start: Gate,
    camera: Camera,
    rect: egui::Rect,
}

impl RaceApp {
    /// The viewport's pointer on the gates: a click picks a gate for the editor, a drag that
    /// starts on a gate moves it over the ground (Ctrl: up and down; Alt: turns it). Returns
    /// whether a gate holds the pointer, so the camera leaves the drag alone.
    pub(super) fn gate_input(&mut self, ui: &egui::Ui, response: &egui::Response) -> bool {
        let size = response.rect.size();
        let pick = |camera: &Camera, gates: &[Gate], pointer: egui::Pos2| {
            pick_gate(
                camera,
                gates,
                size,
                pointer - response.rect.min,
                PICK_RADIUS_PX,
            )
        };
        // A click on a gate selects it in the track editor (and opens it).
        if response.clicked()
            && let Some(pointer) = response.interact_pointer_pos()
            && let Some(i) = pick(&self.camera, &self.editor.track.gates, pointer)
        {
            self.editor.selected = Some(i);
            self.open_editor = true;
        }
        let (modifiers, press_origin) = ui.input(|i| (i.modifiers, i.pointer.press_origin()));
        let how = if modifiers.command {
            GateDrag::Height
        } else if modifiers.alt {
            GateDrag::Turn
        } else {
            GateDrag::Ground
        };
        if response.drag_started_by(egui::PointerButton::Primary)
            && !modifiers.shift
            && let Some(origin) = press_origin
            && let Some(gate) = pick(&self.camera, &self.editor.track.gates, origin)
        {
            self.gate_drag = Some(MovingGate {
                gate,
                how,
                from: origin - response.rect.min,
                start: self.editor.track.gates[gate].clone(),
                camera: self.camera,
                rect: response.rect,
            });
            self.editor.selected = Some(gate);
        }
        if let Some(moving) = &mut self.gate_drag
            && let Some(pointer) = response.interact_pointer_pos()
            && let Some(gate) = self.editor.track.gates.get_mut(moving.gate)
        {
            let to = pointer - response.rect.min;
            if (moving.how, moving.camera, moving.rect) != (how, self.camera, response.rect) {
                // Go on from here: the pointer's old position means nothing in the new view.
                *moving = MovingGate {
                    how,
                    from: to,
                    start: gate.clone(),
                    camera: self.camera,
                    rect: response.rect,
                    ..*moving
                };
            }
            if let Some(moved) =
                dragged_gate(&self.camera, size, moving.from, to, &moving.start, how)
            {
                *gate = moved;
            }
            if !response.drag_stopped() {
                return true;
            }
        }
        if !response.dragged() && self.gate_drag.take().is_some() {
            // Opened once the drag is over, so that the panel does not widen under it.
            self.open_editor = true;
        }
        false
    }
}

/// The gate whose centre is drawn nearest to `pointer` (pixels from the viewport's top-left
/// corner of a viewport of `size` pixels), within `radius` pixels: a click in the viewport
/// selects it, a drag from it moves it.
#[must_use]
pub(super) fn pick_gate(
    camera: &Camera,
    gates: &[Gate],
    size: egui::Vec2,
    pointer: egui::Vec2,
    radius: f32,
) -> Option<usize> {
    gates
        .iter()
        .enumerate()
        .filter_map(|(i, g)| {
            let screen =
                camera.project(glam_vec2(size), glam::DVec3::from(g.position).as_vec3())?;
            Some((i, screen.distance(glam_vec2(pointer))))
        })
        .filter(|&(_, d)| d <= radius)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// How a gate follows a drag in the viewport.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum GateDrag {
    /// Over the ground, at its height.
    Ground,
    /// Straight up or down.
    Height,
    /// About the vertical through its centre: its heading.
    Turn,
}

/// Positions dragged in the viewport snap to this grid, m, so that a saved track reads cleanly.
const DRAG_SNAP_M: f64 = 0.01;
/// Degrees a gate turns per pixel of a [`GateDrag::Turn`] (whole degrees after snapping).
const TURN_DEG_PER_PX: f64 = 0.5;

/// What a gate that was `start` when a drag began at `from` becomes with the pointer at `to`
/// (pixels from the top-left corner of a viewport of `size` pixels): moved as far as the pointer
/// moved on the horizontal plane through its centre ([`GateDrag::Ground`]) or on the vertical
/// plane through it that faces the camera, in height only and not below the ground
/// ([`GateDrag::Height`]), snapped to `DRAG_SNAP_M`; or turned by `TURN_DEG_PER_PX` per pixel
/// to the right, clockwise seen from above, to a whole degree in [-180, 180)
/// ([`GateDrag::Turn`]). `None` while either pointer's ray misses the plane or meets it beyond
/// the far end of the view (looking along the plane).
#[must_use]
pub(super) fn dragged_gate(
    camera: &Camera,
    size: egui::Vec2,
    from: egui::Vec2,
    to: egui::Vec2,
    start: &Gate,
    how: GateDrag,
) -> Option<Gate> {
    if how == GateDrag::Turn {
        let turned = start.yaw_deg - TURN_DEG_PER_PX * f64::from(to.x - from.x);
        let yaw_deg = (turned.round() + 180.0).rem_euclid(360.0) - 180.0;
        return Some(Gate {
            yaw_deg,
            ..start.clone()
        });
    }
    let ground = how == GateDrag::Ground;
    let p = start.position;
    let normal = if ground {
        glam::Vec3::Z
    } else {
        let back = camera.eye() - camera.target;
        glam::Vec3::new(back.x, back.y, 0.0).try_normalize()?
    };
    let anchor = glam::DVec3::from(p).as_vec3();
    let reach = camera.far();
    let hit = |pointer: egui::Vec2| {
        let (origin, direction) = camera.ray(glam_vec2(size), glam_vec2(pointer));
        let along = normal.dot(direction);
        let t = normal.dot(anchor - origin) / along;
        (along.abs() > 1e-4 && t > 0.0 && t < reach).then(|| origin + t * direction)
    };
    let moved = (hit(to)? - hit(from)?).as_dvec3();
    let snap = |v: f64| (v / DRAG_SNAP_M).round() * DRAG_SNAP_M;
    let position = if ground {
        [snap(p[0] + moved.x), snap(p[1] + moved.y), p[2]]
    } else {
        [p[0], p[1], snap(p[2] + moved.z).max(0.0)]
    };
    Some(Gate {
        position,
        ..start.clone()
    })
}

/// An egui vector as glam's, for [`Camera`].
pub(super) fn glam_vec2(v: egui::Vec2) -> glam::Vec2 {
    glam::Vec2::new(v.x, v.y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Track;

    #[test]
    fn a_click_on_a_drawn_gate_picks_it() {
        let track = Track::resolve("figure8").unwrap();
        let camera = Camera::framing(&track);
        let size = egui::vec2(1280.0, 720.0);
        let view_proj = camera.view_proj(size.x / size.y);
        for (i, g) in track.gates.iter().enumerate() {
            let clip = view_proj * glam::Vec3::from(g.position.map(|c| c as f32)).extend(1.0);
            let ndc = clip.truncate() / clip.w;
            let at = egui::vec2((ndc.x + 1.0) * 0.5 * size.x, (1.0 - ndc.y) * 0.5 * size.y);
            let near = at + egui::vec2(3.0, -2.0);
            assert_eq!(pick_gate(&camera, &track.gates, size, near, 25.0), Some(i));
        }
        // Empty sky picks nothing.
        let corner = egui::vec2(2.0, 2.0);
        assert_eq!(pick_gate(&camera, &track.gates, size, corner, 25.0), None);
    }

    #[test]
    fn a_ground_drag_keeps_the_gate_under_the_pointer_at_its_height() {
        let track = Track::resolve("split_s").unwrap();
        let camera = Camera::framing(&track);
        let size = egui::vec2(1280.0, 720.0);
        for g in &track.gates {
            let at = camera
                .project(glam_vec2(size), glam::DVec3::from(g.position).as_vec3())
                .unwrap();
            let from = egui::vec2(at.x, at.y);
            let to = from + egui::vec2(40.0, 25.0);
            let moved = dragged_gate(&camera, size, from, to, g, GateDrag::Ground)
                .unwrap()
                .position;
            assert_eq!(
                moved[2].to_bits(),
                g.position[2].to_bits(),
                "a ground drag keeps the height"
            );
            assert!((moved[0] - g.position[0]).hypot(moved[1] - g.position[1]) > 0.3);
            let drawn = camera
                .project(glam_vec2(size), glam::DVec3::from(moved).as_vec3())
                .unwrap();
            // Within the 1 cm snap, a fraction of a pixel at this distance.
            assert!(drawn.distance(glam_vec2(to)) < 1.0, "{drawn} vs {to:?}");
        }
    }

    #[test]
    fn a_height_drag_moves_the_gate_up_or_down_only_and_not_below_the_ground() {
        let track = Track::resolve("circle").unwrap();
        let camera = Camera::framing(&track);
        let size = egui::vec2(1280.0, 720.0);
        let gate = &track.gates[0];
        let start = gate.position;
        let at = camera
            .project(glam_vec2(size), glam::DVec3::from(start).as_vec3())
            .unwrap();
        let from = egui::vec2(at.x, at.y);
        let drag = |by: egui::Vec2| {
            dragged_gate(&camera, size, from, from + by, gate, GateDrag::Height)
                .unwrap()
                .position
        };
        let up = drag(egui::vec2(0.0, -30.0));
        assert_eq!(
            [up[0], up[1]].map(f64::to_bits),
            [start[0], start[1]].map(f64::to_bits)
        );
        assert!(up[2] > start[2] + 0.1, "{up:?}");
        let drawn = camera
            .project(glam_vec2(size), glam::DVec3::from(up).as_vec3())
            .unwrap();
        assert!((drawn.y - (at.y - 30.0)).abs() < 1.0, "{drawn} vs {at}");
        let down = drag(egui::vec2(0.0, 300.0));
        assert_eq!(
            down.map(f64::to_bits),
            [start[0], start[1], 0.0].map(f64::to_bits)
        );
    }

    #[test]
    fn a_turn_drag_turns_the_heading_only_to_whole_degrees_and_wraps() {
        let track = Track::resolve("split_s").unwrap();
        let camera = Camera::framing(&track);
        let size = egui::vec2(1280.0, 720.0);
        let gate = &track.gates[2]; // yaw -130°
        let from = egui::vec2(600.0, 300.0);
        let turn = |dx: f32| {
            dragged_gate(
                &camera,
                size,
                from,
                from + egui::vec2(dx, 17.0),
                gate,
                GateDrag::Turn,
            )
            .unwrap()
        };
        let right = turn(41.0);
        assert_eq!(
            right.yaw_deg.to_bits(),
            (-151.0f64).to_bits(),
            "20.5° clockwise, rounded"
        );
        assert_eq!(
            right.position.map(f64::to_bits),
            gate.position.map(f64::to_bits)
        );
        assert_eq!(turn(-40.0).yaw_deg.to_bits(), (-110.0f64).to_bits());
        // Past -180° the heading wraps around to +180° and below.
        assert_eq!(turn(120.0).yaw_deg.to_bits(), 170.0f64.to_bits());
    }

    #[test]
    fn a_drag_above_the_horizon_leaves_the_gate_where_it_is() {
        let track = Track::resolve("circle").unwrap();
        let camera = Camera {
            pitch: 0.05,
            ..Camera::framing(&track)
        };
        let size = egui::vec2(1280.0, 720.0);
        let sky = egui::vec2(640.0, 5.0);
        let ground = egui::vec2(640.0, 700.0);
        let gate = &track.gates[0];
        assert_eq!(
            dragged_gate(&camera, size, ground, sky, gate, GateDrag::Ground),
            None
        );
    }
}
