//! Tests of the track editor: edits, undo and redo, selection, saving and opening, replans.

use super::*;

#[test]
fn a_replan_continues_from_a_reference_that_still_flies_the_edit() {
    let mut track = Track::resolve("circle").unwrap();
    let mut problem = PlanProblem::for_track(&track, 1, &QuadParams::default(), 1.0);
    problem.intervals = 80;
    let settings = PlanSettings {
        max_iterations: 20,
        ..PlanSettings::default()
    };
    let (first, warm) = plan_from_or_afresh(&problem, &settings, None, &mut |_| {}).unwrap();
    assert!(!warm);
    // A gate moved by 0.2 m: the old plan still passes near every gate.
    track.gates[2].position[0] += 0.2;
    let moved = PlanProblem {
        waypoints: PlanProblem::for_track(&track, 1, &QuadParams::default(), 1.0).waypoints,
        ..problem.clone()
    };
    let (plan, warm) =
        plan_from_or_afresh(&moved, &settings, Some(&first.trajectory), &mut |_| {}).unwrap();
    assert!(warm && plan.max_waypoint_miss_m <= moved.tolerance_m + 1e-6);
    // Another track's reference does not: planned afresh.
    let foreign = Trajectory::builtin("split_s").unwrap();
    let (_, warm) = plan_from_or_afresh(&moved, &settings, Some(&foreign), &mut |_| {}).unwrap();
    assert!(!warm);
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mppi-editor-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn an_edited_gate_saves_and_loads_back_equal() {
    let path = temp("edited.ron");
    let mut editor = TrackEditor::new(&Track::resolve("circle").unwrap(), path.to_str().unwrap());
    assert!(!editor.unsaved());
    editor.track.gates[2].position[2] += 0.7;
    editor.track.gates[2].yaw_deg += 15.0;
    editor.add_gate();
    editor.reorder(3, true);
    editor.track.start.position[0] -= 1.0;
    assert!(editor.unsaved() && editor.problem().is_none());
    editor.save().unwrap();
    assert!(!editor.unsaved());
    assert_eq!(Track::load(&path).unwrap(), editor.track);
    // Opening drops nothing silently: the file is what was saved.
    editor.track.gates.clear();
    editor.open().unwrap();
    assert_eq!(editor.track, Track::load(&path).unwrap());
}

#[test]
fn an_invalid_edit_is_named_and_not_saved() {
    let path = temp("invalid.ron");
    let mut editor = TrackEditor::new(&Track::resolve("circle").unwrap(), path.to_str().unwrap());
    editor.save().unwrap();
    let before = std::fs::read_to_string(&path).unwrap();
    editor.track.gates[1].size[0] = -1.0;
    let problem = editor.problem().unwrap();
    assert!(problem.contains("gates[1].size"), "{problem}");
    assert!(editor.save().is_err());
    assert!(editor.unsaved());
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        before,
        "the file is untouched"
    );
    // Deleting down to one gate is refused as a track too.
    while editor.track.gates.len() > 1 {
        editor.delete_gate(0);
    }
    assert!(editor.problem().unwrap().contains("gates"));
}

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

#[test]
fn edits_undo_and_redo_one_settled_step_at_a_time() {
    let track = Track::resolve("split_s").unwrap();
    let mut editor = TrackEditor::new(&track, "x.ron");
    let x0 = track.gates[0].position[0];
    let x = |e: &TrackEditor| e.track.gates[0].position[0] - x0;
    assert!(!editor.can_undo() && !editor.undo());
    // Two settled edits, then one the window has not settled yet (a drag still held).
    for _ in 0..2 {
        editor.track.gates[0].position[0] += 1.0;
        editor.settle();
    }
    editor.settle(); // nothing changed: no step
    editor.track.gates[0].position[0] += 0.5;
    editor.track.gates[0].position[0] += 0.5;
    assert!(editor.undo());
    assert!(
        (x(&editor) - 2.0).abs() < 1e-12,
        "the unsettled drag is one step"
    );
    assert!(editor.undo() && editor.undo());
    assert!(x(&editor).abs() < 1e-12);
    assert_eq!(editor.track, track);
    assert!(!editor.undo());
    assert!(editor.redo());
    assert!((x(&editor) - 1.0).abs() < 1e-12);
    // A new edit forgets what was undone.
    editor.selected = Some(6);
    editor.delete_gate(6);
    editor.settle();
    assert!(!editor.can_redo() && !editor.redo());
    assert_eq!(editor.track.gates.len(), track.gates.len() - 1);
    assert!(editor.undo());
    assert_eq!(editor.track.gates.len(), track.gates.len());
    // Undone, then edited again before the window settled it: nothing is left to redo.
    editor.track.gates[0].yaw_deg += 10.0;
    assert!(!editor.can_redo() && !editor.redo());
    assert!(editor.can_undo());
}

#[test]
fn opening_a_file_starts_a_new_history() {
    let path = temp("history.ron");
    let mut editor = TrackEditor::new(
        &Track::resolve("circle").unwrap(),
        path.display().to_string(),
    );
    editor.save().unwrap();
    editor.track.gates[0].position[2] += 1.0;
    editor.settle();
    assert!(editor.can_undo());
    editor.open().unwrap();
    assert!(!editor.can_undo() && !editor.can_redo());
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn the_oldest_edits_are_forgotten_beyond_the_undo_depth() {
    let track = Track::resolve("circle").unwrap();
    let mut editor = TrackEditor::new(&track, "x.ron");
    for _ in 0..UNDO_DEPTH + 5 {
        editor.track.laps += 1;
        editor.settle();
    }
    let mut undone = 0;
    while editor.undo() {
        undone += 1;
    }
    assert_eq!(undone, UNDO_DEPTH);
    assert_eq!(editor.track.laps, track.laps + 5);
}

#[test]
fn undo_keeps_the_selection_on_an_existing_gate() {
    let mut editor = TrackEditor::new(&Track::resolve("circle").unwrap(), "x.ron");
    let n = editor.track.gates.len();
    editor.selected = Some(n - 1);
    editor.add_gate();
    editor.settle();
    assert_eq!(editor.selected, Some(n));
    assert!(editor.undo());
    assert_eq!(editor.selected, Some(n - 1));
}

#[test]
fn new_gates_follow_the_selected_one_and_reordering_keeps_the_selection() {
    let mut editor = TrackEditor::new(&Track::resolve("split_s").unwrap(), "x.ron");
    let n = editor.track.gates.len();
    editor.selected = Some(1);
    editor.add_gate();
    assert_eq!(editor.track.gates.len(), n + 1);
    assert_eq!(editor.selected, Some(2));
    let (a, b) = (&editor.track.gates[1], &editor.track.gates[2]);
    let d = glam::DVec3::from_array(a.position).distance(glam::DVec3::from_array(b.position));
    assert!((d - NEW_GATE_SPACING_M).abs() < 1e-9);
    let moved = editor.track.gates[2].clone();
    editor.reorder(2, false);
    assert_eq!((editor.selected, &editor.track.gates[3]), (Some(3), &moved));
    editor.delete_gate(3);
    assert_eq!(editor.track.gates.len(), n);
}
