//! The command line as a user meets it: bad input gives a clear message and exit code 2.

use std::process::{Command, Output};

use mppi_racing::Track;
use mppi_racing::model::{INPUT_DIM, T};
use mppi_racing::reference::Trajectory;

fn mppi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn assert_bad_input(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "{needle:?} not in: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// Runs `mppi-racing args`, asserts that it succeeded (showing its stderr if not) and returns
/// the one JSON object it printed.
fn mppi_json(args: &[&str]) -> serde_json::Value {
    let out = mppi(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn temp_track(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mppi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

const CIRCLE: &str = include_str!("../tracks/circle.ron");

/// One quick lap of the circle with the JSON report.
const ONE_LAP_JSON: [&str; 9] = [
    "fly",
    "--track",
    "circle",
    "--laps",
    "1",
    "--samples",
    "1024",
    "--json",
    "--quiet",
];

#[test]
fn malformed_track_names_file_and_line() {
    let path = temp_track(
        "broken.ron",
        &CIRCLE.replacen("gates: [", "gates: [ Gate(position: (1.0,)),", 1),
    );
    let out = mppi(&["fly", "--track", path.to_str().unwrap(), "--quiet"]);
    let line = CIRCLE.lines().position(|l| l.contains("gates: [")).unwrap() + 1;
    assert_bad_input(&out, &[&format!("broken.ron:{line}:")]);
}

#[test]
fn nan_and_negative_sizes_name_the_field() {
    let nan = temp_track(
        "nan.ron",
        &CIRCLE.replacen("(4.0, 0.0, 1.5)", "(NaN, 0.0, 1.5)", 1),
    );
    assert_bad_input(
        &mppi(&["fly", "--track", nan.to_str().unwrap()]),
        &["gates[0].position", "finite"],
    );
    let neg = temp_track(
        "neg.ron",
        &CIRCLE.replacen("size: (1.5, 1.5)", "size: (1.5, -1.0)", 2),
    );
    let out = mppi(&["fly", "--track", neg.to_str().unwrap()]);
    assert_bad_input(&out, &["neg.ron:", "gates[0].size", "positive"]);
}

#[test]
fn unknown_track_lists_the_builtin_ones() {
    assert_bad_input(
        &mppi(&["fly", "--track", "nurburgring"]),
        &["nurburgring", "circle, figure8, split_s"],
    );
    assert_bad_input(
        &mppi(&["fly", "--track", "missing/file.ron"]),
        &["missing/file.ron"],
    );
}

#[test]
fn bad_numbers_and_rotors_too_weak_to_hover_are_refused() {
    assert_bad_input(&mppi(&["fly", "--lambda", "0"]), &["--lambda", "positive"]);
    assert_bad_input(&mppi(&["fly", "--lambda", "-1"]), &["--lambda"]);
    assert_bad_input(&mppi(&["fly", "--lambda", "nan"]), &["--lambda"]);
    // A negative value is refused with the flag's rule, not as an unknown argument.
    assert_bad_input(
        &mppi(&["fly", "--time-weight", "-1"]),
        &["--time-weight", "≥ 0, got -1"],
    );
    assert_bad_input(
        &mppi(&["fly", "--samples", "-3"]),
        &["--samples", "at least 1, got -3"],
    );
    assert_bad_input(
        &mppi(&["fly", "--samples", "0"]),
        &["--samples", "at least 1"],
    );
    assert_bad_input(&mppi(&["fly", "--laps", "0"]), &["--laps"]);
    // Rotors that cannot hover the 0.85 kg quadrotor the race starts with (2.085 N each).
    let weak = [
        "--thrust-max: 2 N is at or below the 2.085 N per rotor",
        "hovers",
    ];
    assert_bad_input(&mppi(&["fly", "--thrust-max", "2"]), &weak);
    let never = std::env::temp_dir().join(format!("mppi-never-{}.png", std::process::id()));
    let shot = never.to_str().unwrap();
    assert_bad_input(
        &mppi(&["gui", "--thrust-max", "2", "--screenshot", shot]),
        &weak,
    );
    assert_bad_input(
        &mppi(&["gui", "--thrust-rate-max", "0", "--screenshot", shot]),
        &["--thrust-rate-max"],
    );
    assert!(!never.exists());
    assert_bad_input(
        &mppi(&["fly", "--period-ms", "2.5"]),
        &["--period-ms", "whole multiple"],
    );
}

#[test]
fn the_json_report_states_what_the_lap_flew() {
    let report = mppi_json(&ONE_LAP_JSON);
    let gates = Track::resolve("circle").unwrap().gates.len();
    assert_eq!(report["track"], "circle");
    assert_eq!(report["objective"], "gate");
    assert_eq!(report["solver"], "mppi");
    assert!(
        ["cpu", "gpu"].contains(&report["backend"].as_str().unwrap()),
        "{report}"
    );
    assert!(!report["adapter"].as_str().unwrap().is_empty(), "{report}");
    assert_eq!(report["seed"], 1, "fly's default seed");
    assert_eq!(report["laps"], 1);
    assert_eq!(report["laps_completed"], 1, "{report}");
    assert_eq!(report["finished"], true);
    assert_eq!(report["end"], "finished");
    assert_eq!(report["crashed"], false);
    assert!(report["crash_reason"].is_null(), "{report}");
    assert!(report["error"].is_null(), "{report}");
    assert_eq!(report["gates_passed"].as_u64(), Some(gates as u64));
    assert_eq!(report["gates_missed"], 0);
    // One lap: the flight time is the lap time, and the time of the last gate pass.
    let flight = report["flight_time_s"].as_f64().unwrap();
    let laps = report["lap_times_s"].as_array().unwrap();
    assert_eq!(laps.len(), 1, "{report}");
    assert_eq!(laps[0].as_f64(), Some(flight));
    let passes = report["passes"].as_array().unwrap();
    assert_eq!(passes.len(), gates);
    let last = passes.last().unwrap()["time_s"].as_f64().unwrap();
    assert!((last - flight).abs() < 1e-9, "{last} vs {flight}");
    assert!(
        (1.5..15.0).contains(&flight),
        "a lap of the circle: {flight} s"
    );
    let (mean, max) = (
        report["waypoint_dist_mean_m"].as_f64().unwrap(),
        report["waypoint_dist_max_m"].as_f64().unwrap(),
    );
    assert!(0.0 <= mean && mean <= max && max < 1.0, "{report}");
    let (median, p99) = (
        report["solve_ms_median"].as_f64().unwrap(),
        report["solve_ms_p99"].as_f64().unwrap(),
    );
    assert!(0.0 < median && median <= p99, "{report}");
    assert!(report["sim_wall_s"].as_f64().unwrap() > 0.0, "{report}");
    // The shipped reference is flown three laps; compared over the lap flown.
    let ratio = report["time_ratio"].as_f64().unwrap();
    let reference = report["reference_time_s"].as_f64().unwrap();
    assert!((ratio - flight / reference).abs() < 1e-9, "{report}");
}

#[test]
fn bench_solver_reports_iteration_times() {
    let r = mppi_json(&["bench-solver", "--samples", "256", "--iters", "5", "--json"]);
    assert_eq!(r["backend"], "cpu", "bench-solver's default backend");
    assert!(!r["adapter"].as_str().unwrap().is_empty(), "{r}");
    assert_eq!(r["horizon"], 20, "the default horizon");
    assert_eq!(
        (r["samples"].as_u64(), r["iters"].as_u64()),
        (Some(256), Some(5))
    );
    assert_eq!(
        r["time_weight"].as_f64(),
        Some(0.0),
        "the gate objective's default"
    );
    let (p10, p50, p90) = (
        r["ms_p10"].as_f64().unwrap(),
        r["ms_median"].as_f64().unwrap(),
        r["ms_p90"].as_f64().unwrap(),
    );
    assert!(0.0 < p10 && p10 <= p50 && p50 <= p90, "{r}");
    assert!(r["kernels_ms_median"].is_null(), "kernels untimed: {r}");
    assert_bad_input(&mppi(&["bench-solver", "--samples", "0"]), &["--samples"]);
    // Kernel timing is the GPU's: on the CPU backend it is refused, naming the flag.
    assert_bad_input(
        &mppi(&["bench-solver", "--samples", "256", "--kernels"]),
        &["--kernels", "cpu"],
    );
}

/// `mppi-racing` with `WGPU_ADAPTER_NAME` set to a name no adapter has.
fn mppi_without_matching_adapter(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
        .args(args)
        .env("WGPU_ADAPTER_NAME", "no-such-adapter-xyz")
        .output()
        .expect("binary runs")
}

#[test]
fn backend_gpu_without_an_adapter_fails_with_a_clear_message() {
    let out =
        mppi_without_matching_adapter(&["fly", "--track", "circle", "--backend", "gpu", "--quiet"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("no GPU adapter"), "{stderr}");
    assert!(stderr.contains("no-such-adapter-xyz"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn backend_auto_without_an_adapter_flies_on_the_cpu_with_a_notice() {
    let out = mppi_without_matching_adapter(&ONE_LAP_JSON);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let notices: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("using the CPU backend"))
        .collect();
    assert_eq!(notices.len(), 1, "one line of notice: {stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["backend"], "cpu");
    assert_eq!(report["end"], "finished");
}

#[test]
fn gui_without_a_display_says_so_and_points_to_fly() {
    for args in [&["gui"][..], &[][..]] {
        let out = Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
            .args(args)
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .output()
            .expect("binary runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
        assert!(
            stderr.contains("no display") && stderr.contains("mppi-racing fly"),
            "{stderr}"
        );
    }
}

#[test]
fn a_malformed_or_foreign_reference_is_bad_input() {
    let cases = [
        ("bad_ref.csv", "t,px\n0,1\n", "bad_ref.csv:1: header"),
        (
            "split_ref.csv",
            include_str!("../tracks/split_s_ref.csv"),
            "not a reference for track 'circle'",
        ),
    ];
    for (name, text, expected) in cases {
        let path = temp_track(name, text);
        let out = mppi(&[
            "fly",
            "--track",
            "circle",
            "--objective",
            "tracking",
            "--reference",
            path.to_str().unwrap(),
            "--quiet",
        ]);
        assert_bad_input(&out, &[name, expected]);
    }
}

#[test]
fn an_edited_track_flies_gate_progress_without_the_shipped_reference() {
    // The viewer saves an edit under the track's own name: the shipped reference no longer flies
    // it, so the gate objective flies without one and the reference-based ones say what to do.
    let edited = CIRCLE.replacen("(4.0, 0.0, 1.5)", "(4.0, 0.5, 2.5)", 1);
    assert_ne!(edited, CIRCLE, "the first gate moved");
    let path = temp_track("circle.ron", &edited);
    let track = path.to_str().unwrap();
    let report = mppi_json(&[
        "fly",
        "--track",
        track,
        "--laps",
        "1",
        "--backend",
        "cpu",
        "--json",
        "--quiet",
    ]);
    assert!(report["reference_time_s"].is_null(), "{report}");
    let out = mppi(&[
        "fly",
        "--track",
        track,
        "--objective",
        "tracking",
        "--quiet",
    ]);
    assert_bad_input(
        &out,
        &[
            "not a reference for track 'circle'",
            "mppi-racing plan --track",
        ],
    );
}

#[test]
fn plan_refuses_an_unknown_track_and_limits_below_hover() {
    let out = mppi(&["plan", "--track", "no_such_track", "--quiet"]);
    assert_bad_input(&out, &["unknown track 'no_such_track'"]);
    // 20 % of the thrust range is below the hover thrust the race starts at.
    let out = mppi(&[
        "plan",
        "--track",
        "circle",
        "--limit-fraction",
        "0.2",
        "--quiet",
    ]);
    assert_bad_input(&out, &["start thrusts", "outside the thrust limits"]);
    let out = mppi(&["plan", "--track", "circle", "--limit-fraction", "1.5"]);
    assert_bad_input(&out, &["--limit-fraction"]);
    // Rotors too weak to hover; and CPC's problem, which has its own quadrotor.
    let out = mppi(&["plan", "--track", "circle", "--thrust-max", "1", "--quiet"]);
    assert_bad_input(&out, &["--thrust-max: 1 N is at or below"]);
    let out = mppi(&["plan", "--problem", "cpc-split-s", "--thrust-max", "10"]);
    assert_bad_input(&out, &["--thrust-max", "--problem"]);
    // A warm start that is not a reference file, and one that flies another track.
    let out = mppi(&["plan", "--track", "circle", "--warm-start", "Cargo.toml"]);
    assert_bad_input(&out, &["Cargo.toml"]);
    let out = mppi(&[
        "plan",
        "--track",
        "circle",
        "--warm-start",
        "tracks/split_s_ref.csv",
        "--quiet",
    ]);
    assert_bad_input(
        &out,
        &["tracks/split_s_ref.csv", "the warm start does not start"],
    );
    // An output file in a directory that does not exist, before any planning.
    let out = mppi(&["plan", "--track", "circle", "-o", "no/such/dir/ref.csv"]);
    assert_bad_input(&out, &["--output no/such/dir/ref.csv", "does not exist"]);
}

#[test]
fn a_flown_trajectory_is_a_reference_of_its_own_race() {
    let dir = std::env::temp_dir().join(format!("mppi-cli-flown-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flown.csv");
    let file = path.to_str().unwrap();
    let report = mppi_json(&[&ONE_LAP_JSON[..], &["--trajectory", file]].concat());
    assert_eq!(report["end"], "finished", "{report}");
    // It loads as a reference, and the referee sees it fly the lap as the run did: every gate,
    // the last one at the run's flight time (the file ends where the race did).
    let flown = Trajectory::load(&path).unwrap();
    let track = Track::resolve("circle").unwrap();
    let race_time = mppi_racing::sim::check_flies(&flown, &track, 1, &path).unwrap();
    let flight_time = report["flight_time_s"].as_f64().unwrap();
    assert!(
        (race_time - flight_time).abs() < 2e-3,
        "{race_time} against {flight_time} s"
    );
    // Its thrust rates carry each sample's thrusts to the next one's.
    for pair in flown.samples.windows(2) {
        let dt = pair[1].t - pair[0].t;
        for r in 0..INPUT_DIM {
            let reached = pair[0].x[T + r] + pair[0].u[r] * dt;
            assert!(
                (reached - pair[1].x[T + r]).abs() < 1e-6,
                "at {} s",
                pair[0].t
            );
        }
    }
    // A directory that does not exist, or a directory as the file, is refused before anything
    // flies.
    let out = mppi(
        &[
            &ONE_LAP_JSON[..],
            &["--trajectory", "no/such/dir/flown.csv"],
        ]
        .concat(),
    );
    assert_bad_input(
        &out,
        &["--trajectory no/such/dir/flown.csv", "does not exist"],
    );
    assert!(out.stdout.is_empty(), "no report");
    let out = mppi(&[&ONE_LAP_JSON[..], &["--trajectory", dir.to_str().unwrap()]].concat());
    assert_bad_input(&out, &["is a directory"]);
    std::fs::remove_dir_all(&dir).ok();
}

/// `fly --solver SOLVER --json` of tracking and contouring on every track, each finished with
/// no gate missed: (track, objective, report, a description for failures).
fn reference_flights(solver: &str) -> Vec<(&'static str, &'static str, serde_json::Value, String)> {
    let mut flights = Vec::new();
    for track in ["circle", "figure8", "split_s"] {
        for objective in ["tracking", "contouring"] {
            let r = mppi_json(&[
                "fly",
                "--track",
                track,
                "--solver",
                solver,
                "--objective",
                objective,
                "--backend",
                "cpu",
                "--json",
                "--quiet",
            ]);
            let what = format!("{solver} {track} {objective}: {:.300}", r.to_string());
            assert_eq!(r["solver"], solver, "{what}");
            assert_eq!(r["end"], "finished", "{what}");
            assert_eq!(r["gates_missed"], 0, "{what}");
            flights.push((track, objective, r, what));
        }
    }
    flights
}

#[test]
fn ocp_tracks_and_contours_three_laps_of_every_track() {
    for (track, objective, r, what) in reference_flights("ocp") {
        // Every QP answered: no step failed or was skipped.
        let statuses = r["solver_status"].as_object().unwrap();
        let steps: u64 = statuses.values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(
            steps,
            r["series"]["time_s"].as_array().unwrap().len() as u64
        );
        assert!(
            statuses
                .keys()
                .all(|s| s == "solved" || s == "max_iterations"),
            "{what}"
        );
        if objective == "tracking" {
            // On the reference to the millimetre, so through every gate where it passes: the
            // reference itself crosses figure-8's finish 0.405 m from the centre (its 0.3 m
            // comes after the line, where a race has ended).
            assert!(r["tracking_rmse_m"].as_f64().unwrap() <= 0.02, "{what}");
            let shipped = Track::resolve(track).unwrap();
            let referee =
                mppi_racing::sim::judge(&Trajectory::builtin(track).unwrap(), &shipped, 3);
            let passes = r["passes"].as_array().unwrap();
            assert_eq!(passes.len(), referee.passes().len(), "{what}");
            // The report carries where the reference passes each gate, leg by leg.
            let planned_times: Vec<f64> = r["reference_pass_times_s"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_f64().unwrap())
                .collect();
            let judged: Vec<f64> = referee.passes().iter().map(|p| p.time_s).collect();
            assert_eq!(planned_times, judged, "{what}");
            for (flown, planned) in passes.iter().zip(referee.passes()) {
                let closest = flown["closest_m"].as_f64().unwrap();
                assert!(
                    (closest - planned.closest_m).abs() < 0.02,
                    "{what}: {flown}"
                );
            }
        } else {
            assert!(r["waypoint_dist_max_m"].as_f64().unwrap() <= 0.40, "{what}");
        }
    }
}

#[test]
fn mppi_tracks_and_contours_three_laps_of_every_track_close_to_the_reference() {
    for (_, objective, r, what) in reference_flights("mppi") {
        let ratio = r["time_ratio"].as_f64().unwrap();
        if objective == "tracking" {
            // The tracking target (0.15 m), at the reference's own pace.
            assert!(r["tracking_rmse_m"].as_f64().unwrap() <= 0.15, "{what}");
            assert!((ratio - 1.0).abs() <= 0.005, "{what}");
        } else {
            // Within 5 % of the reference time (seeds 1-5: 0.4-3.6 %), through the gates about
            // as close as the reference (0.40 m).
            assert!(ratio <= 1.05, "{what}");
            assert!(
                r["waypoint_dist_mean_m"].as_f64().unwrap() <= 0.40,
                "{what}"
            );
        }
    }
}

#[test]
fn ocp_refuses_the_gate_objective() {
    let out = mppi(&["fly", "--solver", "ocp", "--objective", "gate", "--quiet"]);
    assert_bad_input(
        &out,
        &["--solver ocp", "gate objective cannot be solved by the OCP"],
    );
}

#[test]
fn bench_writes_the_papers_tables_and_figure() {
    let out = std::env::temp_dir().join(format!("mppi-bench-{}", std::process::id()));
    let run = mppi(&[
        "bench",
        "--tracks",
        "split_s",
        "--seeds",
        "4",
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--",
        "--laps",
        "1",
        "--thrust-max",
        "10",
        "--reference",
        "tracks/{track}_ref.csv",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // Table II: the paper's 14 columns; the OCP has no gate objective. The shared `fly` flags
    // head it.
    let table2 = std::fs::read_to_string(out.join("table2.md")).unwrap();
    assert!(
        table2.starts_with(
            "Every run with the `fly` flags `--laps 1 --thrust-max 10 --reference \
             'tracks/{track}_ref.csv'`."
        ),
        "{table2}"
    );
    let row = table2.lines().find(|l| l.starts_with("| split_s")).unwrap();
    let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
    assert_eq!(cells.len(), 14, "{row}");
    assert_eq!((cells[6], cells[10]), ("–", "–"), "{row}");
    assert!(cells[1].parse::<f64>().is_ok(), "reference time: {row}");
    assert!(cells[12].contains(" ± "), "OCP tracking RMSE: {row}");
    let csv = std::fs::read_to_string(out.join("table2.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2);
    // Every run, each with the `fly` command that reproduces it.
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let runs = results.as_array().unwrap();
    assert_eq!(runs.len(), 5);
    assert!(runs.iter().all(|r| {
        let command = r["command"].as_str().unwrap();
        command.starts_with("mppi-racing fly")
            && command.ends_with(" --laps 1 --thrust-max 10 --reference tracks/split_s_ref.csv")
    }));
    assert!(
        runs.iter().all(|r| r["report"]["laps"] == 1),
        "every run flies the one lap it was given"
    );
    let table3 = std::fs::read_to_string(out.join("table3.md")).unwrap();
    assert!(table3.starts_with("Every run with the `fly` flags"));
    assert!(table3.contains("tracking / Opt. (SQP-RTI)") && table3.contains("gate / MPPI"));
    assert!(
        std::fs::read(out.join("thrust_split_s.png"))
            .unwrap()
            .starts_with(b"\x89PNG")
    );
    // Fig. 5's limit line is the runs' own: four rotors of 10 N.
    let svg = std::fs::read_to_string(out.join("thrust_split_s.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("thrust limit 40.0 N"));
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bench_refuses_bad_fly_flags_before_flying() {
    let out = std::env::temp_dir().join(format!("mppi-bench-bad-{}", std::process::id()));
    for (flags, needle) in [
        (&["--objective", "gate"][..], "--objective: the bench sets"),
        (&["--backend=cpu"][..], "--backend: the bench sets"),
        (&["--reference", "x.csv"][..], "x.csv: No such file"),
        (&["--json"][..], "--json: the bench sets"),
        (
            &["--record", "x.rrd"][..],
            "record one flight; fly it on its own",
        ),
        (
            &["--trajectory", "x.csv"][..],
            "record one flight; fly it on its own",
        ),
        (&["--lambda", "-1"][..], "must be a positive number, got -1"),
    ] {
        // One short cell each, should a refusal ever let it fly.
        let mut argv = vec!["bench", "--quiet", "--out", out.to_str().unwrap()];
        argv.extend([
            "--tracks",
            "circle",
            "--seeds",
            "1",
            "--backend",
            "cpu",
            "--",
        ]);
        argv.extend(["--laps", "1"]);
        argv.extend(flags);
        let run = mppi(&argv);
        assert_bad_input(&run, &[needle]);
        assert!(run.stdout.is_empty(), "{flags:?} flew");
        assert!(!out.exists(), "{flags:?} created {}", out.display());
    }
    let run = mppi(&["bench", "--seeds", "2,2", "--out", out.to_str().unwrap()]);
    assert_bad_input(&run, &["--seeds: 2 is given twice"]);
    assert!(!out.exists());
    // One track's reference handed to every track: refused with the run it does not fit.
    let run = mppi(&[
        "bench",
        "--tracks",
        "circle,split_s",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
        "--",
        "--reference",
        "tracks/circle_ref.csv",
    ]);
    assert_bad_input(
        &run,
        &["--track split_s", "not a reference for track 'split_s'"],
    );
    assert!(!out.exists());
}

#[test]
fn sweep_tabulates_each_setting_per_track_and_its_runs_reproduce() {
    let out = std::env::temp_dir().join(format!("mppi-sweep-{}", std::process::id()));
    let run = mppi(&[
        "sweep",
        "--vary",
        "samples=1024,2048",
        "--tracks",
        "circle",
        "--seeds",
        "1,2",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--",
        "--laps",
        "1",
        "--backend",
        "cpu",
        "--reference",
        "tracks/{track}_ref.csv",
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // One row per setting, each over both seeds, every lap flown.
    let rows: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("| samples="))
        .collect();
    assert_eq!(rows.len(), 2, "{stdout}");
    for (row, samples) in rows.iter().zip(["1024", "2048"]) {
        assert!(
            row.starts_with(&format!("| samples={samples} | circle | 2/2 |")),
            "{row}"
        );
    }
    assert_eq!(
        std::fs::read_to_string(out.join("sweep.md")).unwrap(),
        stdout
    );
    assert_eq!(
        std::fs::read_to_string(out.join("sweep.csv"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let runs = results.as_array().unwrap();
    assert_eq!(runs.len(), 4);
    // The recorded command flies the same race again, to the last digit.
    let last = &runs[3];
    assert_eq!(last["setting"], "samples=2048");
    let command = last["command"].as_str().unwrap();
    assert_eq!(
        command,
        "mppi-racing fly --track circle --seed 2 --samples=2048 --laps 1 --backend cpu \
         --reference tracks/circle_ref.csv"
    );
    let argv: Vec<&str> = command
        .strip_prefix("mppi-racing ")
        .unwrap()
        .split(' ')
        .chain(["--json", "--quiet"])
        .collect();
    let again: serde_json::Value = serde_json::from_slice(&mppi(&argv).stdout).unwrap();
    for key in ["flight_time_s", "waypoint_dist_mean_m", "passes"] {
        assert_eq!(again[key], last["report"][key], "{key}");
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn sweep_refuses_bad_flags_before_flying() {
    for (args, needle) in [
        (&["--vary", "nosuch=1"][..], "--nosuch"),
        (&["--vary", "lambda=1,-1"][..], "--lambda"),
        (&["--vary", "mu"][..], "NAME=V1,V2"),
        (&["--vary", "mu=5,8,5"][..], "5 is given twice"),
        (&["--vary", "seed=1,2"][..], "--seeds"),
        (
            &["--vary", "mu=8", "--", "--track", "circle"][..],
            "--tracks",
        ),
        (&["--vary", "mu=8", "--", "--seed=3"][..], "--seeds"),
        (&["--vary", "mu=8", "--", "--mu", "5"][..], "--mu"),
        (&["--", "--json"][..], "--json: the sweep sets"),
        (
            &["--vary", "mu=8", "--", "--record", "x.rrd"][..],
            "--record",
        ),
        (
            &["--vary", "mu=8", "--", "--spawn-viewer"][..],
            "--spawn-viewer",
        ),
        (&["--seeds", "1,2,1"][..], "1 is given twice"),
        (
            &["--tracks", "circle,tracks/circle.ron"][..],
            "both the track 'circle'",
        ),
    ] {
        let mut argv = vec!["sweep", "--quiet"];
        argv.extend(args);
        let out = mppi(&argv);
        assert_bad_input(&out, &[needle]);
        assert!(out.stdout.is_empty(), "{args:?} flew");
    }
}

#[test]
fn flags_a_command_would_ignore_are_refused() {
    // The OCP samples nothing: MPPI's flags are refused with the reason, not ignored.
    for flag in [
        &["--lambda", "2"][..],
        &["--samples", "1024"],
        &["--backend", "gpu"],
    ] {
        let out = mppi(&[&["fly", "--solver", "ocp", "--objective", "tracking"], flag].concat());
        assert_bad_input(&out, &[flag[0], "--solver ocp"]);
    }
    // A sweep of an MPPI flag over OCP runs would fly one race many times.
    let out = mppi(&[
        "sweep",
        "--vary",
        "lambda=1,2",
        "--tracks",
        "circle",
        "--seeds",
        "1",
        "--",
        "--solver",
        "ocp",
        "--objective",
        "tracking",
    ]);
    assert_bad_input(&out, &["--lambda", "--solver ocp"]);
    // The cost-to-go's look-ahead is bounded, and its point mass must accelerate.
    assert_bad_input(
        &mppi(&["fly", "--lookahead-gates", "65"]),
        &["--lookahead-gates", "from 0 to 64, got 65"],
    );
    assert_bad_input(
        &mppi(&["fly", "--point-mass-accel", "0"]),
        &["--point-mass-accel", "positive"],
    );
    // A prediction step long enough to skip the attitude dynamics is refused, saying why.
    assert_bad_input(
        &mppi(&["fly", "--dt", "1e9"]),
        &["--dt", "at most 0.1", "attitude dynamics"],
    );
    // The screenshot's size and length mean nothing without a screenshot.
    for flag in ["--frames", "--width", "--height"] {
        let out = mppi(&["gui", flag, "100"]);
        assert_bad_input(&out, &[flag, "--screenshot"]);
    }
}

#[test]
fn an_interrupted_sweep_writes_the_runs_it_flew_and_exits_130() {
    let out = std::env::temp_dir().join(format!("mppi-sweep-ctrl-c-{}", std::process::id()));
    let child = Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
        .args([
            "sweep",
            "--tracks",
            "circle",
            "--seeds",
            "1,2,3,4,5,6,7,8",
            "--quiet",
        ])
        .arg("--out")
        .arg(&out)
        // One lap at the default M: about 2.5 s a run here, so Ctrl-C at 4 s stops the sweep
        // early even on a fast machine.
        .args(["--", "--laps", "1", "--backend", "cpu"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(4));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let done = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("stopped after"), "{stderr}");
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let flown = runs.as_array().map_or(0, Vec::len);
    assert!(
        flown < 8,
        "{flown} of 8 runs: the sweep was not interrupted"
    );
    assert!(out.join("sweep.csv").exists());
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_bad_ranges_file_for_randomized_plants_is_refused_before_flying() {
    let bad = temp_track(
        "bad-ranges.ron",
        "Ranges(\n    mass_scale: (1.3, 0.8),\n)\n",
    );
    let out = mppi(&[
        "robustness",
        "--randomize",
        "2",
        "--ranges",
        bad.to_str().unwrap(),
        "--out",
        std::env::temp_dir()
            .join("mppi-ranges-out")
            .to_str()
            .unwrap(),
    ]);
    assert_bad_input(&out, &["bad-ranges.ron:2: mass_scale"]);
    let out = mppi(&["robustness", "--randomize", "0", "--out", "x"]);
    assert_bad_input(&out, &["--randomize"]);
}
