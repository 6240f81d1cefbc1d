//! Tuning that lasts and scales, as a user meets it: a settings file flies what it says (a flag
//! overrides it, a bad one is refused with its line and key), a report flies its race again, and
//! a sweep split in shards or flown in parallel gives the rows one plain sweep gives.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn mppi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn ok(out: &Output) -> &[u8] {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    &out.stdout
}

fn json(args: &[&str]) -> serde_json::Value {
    serde_json::from_slice(ok(&mppi(args))).expect("one JSON object")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mppi-settings-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_owned()
}

const LAP: [&str; 8] = [
    "fly",
    "--track",
    "circle",
    "--laps",
    "1",
    "--backend",
    "cpu",
    "--json",
];

#[test]
fn a_settings_file_flies_what_it_says_and_a_flag_overrides_it() {
    let dir = temp_dir("config");
    let file = write(
        &dir,
        "tuned.ron",
        "(\n    lambda: 2.0,\n    q_near: 3.0,\n)\n",
    );
    let by_file = json(&[&LAP[..], &["--config", &file]].concat());
    let by_flags = json(&[&LAP[..], &["--lambda", "2", "--q-near", "3"]].concat());
    assert_eq!(by_file["flight_time_s"], by_flags["flight_time_s"]);
    assert_eq!(by_file["settings"]["lambda"], 2.0);
    let overridden = json(&[&LAP[..], &["--config", &file, "--lambda", "1.5"]].concat());
    assert_eq!(overridden["settings"]["lambda"], 1.5);
    assert_eq!(overridden["settings"]["q_near"], 3.0);
    // A report is a settings file: its race flies again, the same.
    let report = write(&dir, "run.json", &by_file.to_string());
    let again = json(&[&LAP[..], &["--config", &report]].concat());
    assert_eq!(again["flight_time_s"], by_file["flight_time_s"]);
    assert_eq!(again["settings"], by_file["settings"]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_bad_settings_file_is_refused_with_its_line_and_key() {
    let dir = temp_dir("bad");
    for (text, needle) in [
        ("(\n    lambda: 1.0,\n    lamda: 2.0,\n)\n", "bad.ron:3: "),
        (
            "(\n    q_near: 1.0,\n    lambda: -1.0,\n)\n",
            "bad.ron:3: lambda: ",
        ),
        ("(\n    iterations: 99,\n)\n", "bad.ron:2: iterations: "),
        ("(\n    objective: gates,\n)\n", "bad.ron:2: objective: "),
        ("(\n    lambda: 1.0\n", "bad.ron:"),
    ] {
        let file = write(&dir, "bad.ron", text);
        for command in [&["fly", "--config", &file][..], &["gui", "--config", &file]] {
            let out = mppi(command);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{text}: {stderr}");
            assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
            assert!(!stderr.contains("panicked"), "{stderr}");
        }
    }
    let missing = dir.join("missing.ron");
    let out = mppi(&["fly", "--config", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_plant_file_is_read_as_a_user_writes_it_and_a_bad_key_names_the_keys() {
    let dir = temp_dir("plant");
    let named = write(&dir, "heavy.ron", "Plant(\n    mass_scale: 1.15,\n)\n");
    let unnamed = write(&dir, "heavy2.ron", "(\n    mass_scale: 1.15,\n)\n");
    let by_named = json(&[&LAP[..], &["--plant", &named]].concat());
    let by_unnamed = json(&[&LAP[..], &["--plant", &unnamed]].concat());
    let by_flag = json(&[&LAP[..], &["--mass-scale", "1.15"]].concat());
    assert_eq!(by_named["plant"]["mass_scale"], 1.15);
    assert_eq!(by_named["fingerprint"], by_flag["fingerprint"]);
    assert_eq!(by_unnamed["fingerprint"], by_flag["fingerprint"]);
    let bad = write(
        &dir,
        "bad.ron",
        "Plant(\n    mass_scale: 1.1,\n    motor_lag: 30,\n)\n",
    );
    let out = mppi(&["fly", "--plant", &bad]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    for needle in [
        "bad.ron:3: motor_lag",
        "motor_lag_ms",
        "mass_scale",
        "latency_ms",
    ] {
        assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A sweep's rows without the step time (a wall time, which no two runs share).
fn rows(stdout: &[u8]) -> Vec<serde_json::Value> {
    let table: serde_json::Value = serde_json::from_slice(stdout).unwrap();
    let mut rows = table["rows"].as_array().unwrap().clone();
    for row in &mut rows {
        row.as_object_mut().unwrap().remove("solve_ms_median");
    }
    rows
}

const SWEEP: [&str; 8] = [
    "sweep",
    "--tracks",
    "circle,figure8",
    "--seeds",
    "1,2",
    "--vary",
    "lambda=0.5,1",
    "--json",
];

#[test]
fn a_sweep_in_three_shards_merges_into_the_sweep_one_machine_flies() {
    let dir = temp_dir("shards");
    let fly = ["--", "--laps", "1", "--backend", "cpu"];
    let whole = dir.join("whole");
    let whole_out = mppi(&[&SWEEP[..], &["--out", whole.to_str().unwrap()], &fly].concat());
    let whole_rows = rows(ok(&whole_out));
    let mut shards = Vec::new();
    for k in 1..=3 {
        let shard = dir.join(format!("shard{k}"));
        let flags = [
            "--shard",
            &format!("{k}/3"),
            "--out",
            shard.to_str().unwrap(),
        ];
        ok(&mppi(&[&SWEEP[..], &flags, &fly].concat()));
        shards.push(shard.to_str().unwrap().to_owned());
    }
    let merged = dir.join("merged");
    let shard_args: Vec<&str> = shards.iter().map(String::as_str).collect();
    let merge = [
        &[
            "sweep",
            "merge",
            "--json",
            "--out",
            merged.to_str().unwrap(),
        ][..],
        &shard_args,
    ]
    .concat();
    assert_eq!(rows(ok(&mppi(&merge))), whole_rows);
    // Row for row, and run for run: the same commands and flights, in the same order.
    let runs = |dir: &Path| -> Vec<(serde_json::Value, serde_json::Value)> {
        let text = std::fs::read(dir.join("results.json")).unwrap();
        let runs: Vec<serde_json::Value> = serde_json::from_slice(&text).unwrap();
        runs.iter()
            .map(|r| (r["command"].clone(), r["report"]["passes"].clone()))
            .collect()
    };
    assert_eq!(runs(&merged), runs(&whole));
    assert_eq!(runs(&whole).len(), 8);
    let csv = |d: &Path| {
        std::fs::read_to_string(d.join("sweep.csv"))
            .unwrap()
            .lines()
            .count()
    };
    assert_eq!(csv(&merged), csv(&whole));
    // A missing shard is refused, naming what is missing.
    let out = mppi(&["sweep", "merge", &shards[0], &shards[1]]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("are in no shard"), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_sweep_flown_in_parallel_gives_the_rows_of_one_job() {
    let fly = ["--", "--laps", "1", "--backend", "cpu", "--samples", "2048"];
    let one = rows(ok(&mppi(&[&SWEEP[..], &["--jobs", "1"], &fly].concat())));
    let two = rows(ok(&mppi(&[&SWEEP[..], &["--jobs", "2"], &fly].concat())));
    assert_eq!(one.len(), 4);
    assert_eq!(one, two);
}
