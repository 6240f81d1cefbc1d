//! The command line as a user meets it: bad input gives a clear message and exit code 2.

use std::process::{Command, Output};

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

/// Asserts that `value` has every one of `keys`.
fn assert_keys(value: &serde_json::Value, keys: &[&str]) {
    for key in keys {
        assert!(value.get(key).is_some(), "missing {key} in {value}");
    }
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
fn non_positive_lambda_and_zero_samples_are_refused() {
    assert_bad_input(&mppi(&["fly", "--lambda", "0"]), &["--lambda", "positive"]);
    assert_bad_input(&mppi(&["fly", "--lambda", "-1"]), &["--lambda"]);
    assert_bad_input(&mppi(&["fly", "--lambda", "nan"]), &["--lambda"]);
    assert_bad_input(
        &mppi(&["fly", "--samples", "0"]),
        &["--samples", "at least 1"],
    );
    assert_bad_input(&mppi(&["fly", "--laps", "0"]), &["--laps"]);
    assert_bad_input(
        &mppi(&["fly", "--period-ms", "2.5"]),
        &["--period-ms", "whole multiple"],
    );
}

#[test]
fn json_report_has_the_documented_fields() {
    let out = mppi(&ONE_LAP_JSON);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_keys(
        &report,
        &[
            "track",
            "objective",
            "solver",
            "backend",
            "adapter",
            "seed",
            "laps_completed",
            "finished",
            "crashed",
            "crash_reason",
            "gates_passed",
            "gates_missed",
            "flight_time_s",
            "lap_times_s",
            "waypoint_dist_mean_m",
            "waypoint_dist_max_m",
            "solve_ms_median",
            "solve_ms_p99",
            "sim_wall_s",
        ],
    );
    assert_eq!(report["track"], "circle");
    assert_eq!(report["objective"], "gate");
    assert_eq!(report["laps_completed"], 1, "{report}");
}

#[test]
fn bench_solver_reports_iteration_times() {
    let out = mppi(&["bench-solver", "--samples", "256", "--iters", "5", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_keys(
        &r,
        &[
            "backend",
            "adapter",
            "samples",
            "horizon",
            "iters",
            "ms_median",
            "ms_p10",
            "ms_p90",
        ],
    );
    assert_eq!(
        (r["samples"].as_u64(), r["iters"].as_u64()),
        (Some(256), Some(5))
    );
    let (p10, p50, p90) = (
        r["ms_p10"].as_f64().unwrap(),
        r["ms_median"].as_f64().unwrap(),
        r["ms_p90"].as_f64().unwrap(),
    );
    assert!(0.0 < p10 && p10 <= p50 && p50 <= p90, "{r}");
    assert_bad_input(&mppi(&["bench-solver", "--samples", "0"]), &["--samples"]);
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
}
