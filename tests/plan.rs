//! The time-optimal planner and the reference files it writes.

use std::path::Path;

use mppi_racing::model::{QuadParams, T};
use mppi_racing::reference::{
    PlanError, PlanProblem, PlanSettings, ReferenceError, Trajectory, plan, plan_from,
};
use mppi_racing::sim;
use mppi_racing::track::Track;

#[test]
fn the_cpc_problem_is_rpg_time_optimal_split_s() {
    let p = PlanProblem::cpc_split_s();
    // 7 gates, the same 7, the first 5, then the end point.
    assert_eq!(p.waypoints.len(), 20);
    assert!(p.waypoints[7].distance(p.waypoints[0]) < 1e-12);
    assert!(p.waypoints[19].distance(glam::DVec3::new(4.75, -0.9, 1.2)) < 1e-12);
    assert!((p.tolerance_m - 0.3).abs() < 1e-12);
    assert!(p.thrust_is_input && p.thrust_rate_max_n_per_s.is_none());
    assert!((p.rate_xy_max_rad_s - 15.0).abs() + (p.rate_z_max_rad_s - 0.3).abs() < 1e-12);
    // CPC's moment arm is its full arm length; ours sits on the diagonal.
    assert!((p.quad.arm_m / std::f64::consts::SQRT_2 - 0.15).abs() < 1e-12);
}

/// One lap of the circle on a coarse mesh (80 intervals), and settings allowing `iterations`.
fn a_lap_of_the_circle(iterations: usize) -> (Track, PlanProblem, PlanSettings) {
    let track = Track::resolve("circle").unwrap();
    let mut problem = PlanProblem::for_track(&track, 1, &QuadParams::default(), 1.0);
    problem.intervals = 80;
    let settings = PlanSettings {
        max_iterations: iterations,
        ..PlanSettings::default()
    };
    (track, problem, settings)
}

#[test]
fn a_planned_lap_satisfies_the_model_limits_and_gates() {
    let (track, problem, settings) = a_lap_of_the_circle(80);
    let mut iterations = 0;
    let planned = plan(&problem, &settings, &mut |p| iterations = p.iteration).unwrap();
    assert_eq!(iterations, planned.iterations);
    // Re-simulated with a 1 ms step, every interval ends where the next node starts.
    assert!(
        planned.max_dynamics_defect_m < 1e-3,
        "defect {} m",
        planned.max_dynamics_defect_m
    );
    assert!(planned.max_waypoint_miss_m <= problem.tolerance_m + 1e-6);
    assert!(planned.max_limit_violation < 1e-6);
    // A lap of a 4 m circle at racing speed: well under the 4.5 s of a 6 m/s cruise.
    assert!(planned.total_time_s < 3.5, "{} s", planned.total_time_s);
    let race_time = sim::check_flies(&planned.trajectory, &track, 1, Path::new("<plan>")).unwrap();
    assert!(race_time < planned.total_time_s);
}

#[test]
fn shipped_references_fly_three_laps_of_their_tracks() {
    for name in ["circle", "figure8", "split_s"] {
        let track = Track::resolve(name).unwrap();
        let reference = Trajectory::builtin(name).unwrap();
        let time = sim::check_flies(&reference, &track, 3, Path::new(name))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(time > 1.0, "{name}: {time} s");
        // The same track planned for the paper's 10 N rotors (`plan --thrust-max 10`): it flies
        // the track too, sooner, and uses thrust the 6.879 N rotors do not have.
        let path = format!("tracks/10n/{name}_ref.csv");
        let strong = Trajectory::load(Path::new(&path)).unwrap();
        let strong_time = sim::check_flies(&strong, &track, 3, Path::new(&path))
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(strong_time < 0.9 * time, "{path}: {strong_time} s");
        let most = (0..=1000)
            .map(|i| strong.state_at(strong.duration_s() * f64::from(i) / 1000.0))
            .flat_map(|x| x[T..T + 4].to_vec())
            .fold(0.0, f64::max);
        assert!((8.0..=10.0 + 1e-9).contains(&most), "{path}: {most} N");
    }
}

#[test]
fn a_reference_for_another_track_is_refused() {
    let track = Track::resolve("figure8").unwrap();
    let circle = Trajectory::builtin("circle").unwrap();
    let err = sim::check_flies(&circle, &track, 3, Path::new("circle_ref.csv")).unwrap_err();
    assert!(matches!(err, ReferenceError::WrongTrack { .. }));
    let text = err.to_string();
    assert!(
        text.contains("circle_ref.csv") && text.contains("figure8"),
        "{text}"
    );
}

#[test]
fn csv_round_trips_and_malformed_lines_name_line_and_column() {
    let reference = Trajectory::builtin("circle").unwrap();
    let csv = reference.to_csv();
    let back = Trajectory::from_csv(&csv, Path::new("x.csv")).unwrap();
    assert_eq!(back.samples.len(), reference.samples.len());
    assert!((back.duration_s() - reference.duration_s()).abs() < 1e-6);

    let mut lines: Vec<String> = csv.lines().map(str::to_string).collect();
    let mut fields: Vec<String> = lines[3].split(',').map(str::to_string).collect();
    fields[5] = "fast".into();
    lines[3] = fields.join(",");
    let err = Trajectory::from_csv(&lines.join("\n"), Path::new("bad.csv")).unwrap_err();
    assert_eq!(
        err.to_string(),
        "bad.csv:4: vy: `fast` is not a finite number"
    );

    let err = Trajectory::from_csv("t,x\n0,1\n", Path::new("short.csv")).unwrap_err();
    assert!(err.to_string().starts_with("short.csv:1: header"), "{err}");
}

#[test]
fn a_warm_start_begins_at_the_plan_it_is_given_and_a_foreign_one_is_refused() {
    let (_, problem, settings) = a_lap_of_the_circle(60);
    let cold = plan(&problem, &settings, &mut |_| {}).unwrap();
    let settings = PlanSettings {
        max_iterations: 20,
        ..settings
    };
    // The straight-line guess starts seconds away from the optimum; a warm start from a plan
    // starts at that plan's time and carries on from there, never slower.
    let mut first = None;
    let warm = plan_from(&problem, &settings, &cold.trajectory, &mut |p| {
        first.get_or_insert((p.total_time_s, p.max_defect));
    })
    .unwrap();
    let (first_time, first_defect) = first.unwrap();
    assert!(
        (first_time - cold.total_time_s).abs() < 0.02 && first_defect < 0.05,
        "first iterate {first_time} s (defect {first_defect}) from a {} s plan",
        cold.total_time_s
    );
    assert!(
        warm.total_time_s < cold.total_time_s + 1e-3,
        "{} s from a {} s plan",
        warm.total_time_s,
        cold.total_time_s
    );
    assert!(warm.max_waypoint_miss_m <= problem.tolerance_m + 1e-6);
    // A tighter tolerance from the same start meets it and the model.
    let tight = PlanProblem {
        tolerance_m: 0.1,
        ..problem.clone()
    };
    let tightened = plan_from(&tight, &settings, &cold.trajectory, &mut |_| {}).unwrap();
    assert!(
        tightened.max_waypoint_miss_m <= 0.1 + 1e-6,
        "{} m",
        tightened.max_waypoint_miss_m
    );
    assert!(tightened.max_dynamics_defect_m < 1e-3 && tightened.max_limit_violation < 1e-6);
    // Another track's reference starts elsewhere; half a lap does not pass every gate.
    let foreign = Trajectory::builtin("split_s").unwrap();
    let err = plan_from(&problem, &settings, &foreign, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, PlanError::WarmStart(_)) && err.to_string().contains("start"),
        "{err}"
    );
    let mut half = cold.trajectory.clone();
    half.samples.truncate(half.samples.len() / 2);
    let err = plan_from(&problem, &settings, &half, &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, PlanError::WarmStart(_))
            && err.to_string().contains("does not pass waypoint"),
        "{err}"
    );
}

#[test]
fn a_warm_start_outside_a_tighter_tolerance_ends_inside_it() {
    // CPC's problem on a coarse mesh, planned at 0.356 m and continued at its own 0.3 m: the
    // start lies outside the waypoints' cones, and the merit must bring it back inside.
    let strict = PlanProblem {
        intervals: 60,
        ..PlanProblem::cpc_split_s()
    };
    let loose = PlanProblem {
        tolerance_m: 0.356,
        ..strict.clone()
    };
    let settings = PlanSettings {
        max_iterations: 60,
        ..PlanSettings::default()
    };
    let from = plan(&loose, &settings, &mut |_| {}).unwrap();
    assert!(
        from.max_waypoint_miss_m > 0.35,
        "{} m",
        from.max_waypoint_miss_m
    );
    let planned = plan_from(&strict, &settings, &from.trajectory, &mut |_| {}).unwrap();
    assert!(
        planned.max_waypoint_miss_m <= 0.3 + 1e-6,
        "{} m",
        planned.max_waypoint_miss_m
    );
}
