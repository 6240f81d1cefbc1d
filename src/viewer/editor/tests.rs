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
