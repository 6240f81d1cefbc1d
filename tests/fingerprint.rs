//! A seed flies the same race on every machine: the seed-1 flights of the three tuning tracks,
//! flown by the binary with one thread and with two, must match the fingerprints committed in
//! `tests/flight-fingerprint.txt` bit for bit. The file was written on an AVX2 machine (8 lanes);
//! `tools/flight-fingerprint.sh --check` flies the same races with the other lane width's build
//! against it. A change that means to alter flights regenerates the file
//! (`tools/flight-fingerprint.sh > tests/flight-fingerprint.txt`) and names its commit there.

use std::process::Command;

/// The committed lines: track, flight time, fingerprint.
fn committed() -> Vec<(String, String, String)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/flight-fingerprint.txt");
    let text = std::fs::read_to_string(path).expect("tests/flight-fingerprint.txt");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            assert_eq!(w.len(), 3, "line {l:?}: track, flight time, fingerprint");
            (w[0].to_owned(), w[1].to_owned(), w[2].to_owned())
        })
        .collect()
}

/// The flight time and fingerprint of `fly --track track --seed 1` on `threads` threads.
fn fly(track: &str, threads: usize) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
        .args(["fly", "--track", track, "--seed", "1", "--backend", "cpu"])
        .args(["--json", "--quiet"])
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output()
        .expect("the binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("a JSON report");
    assert!(
        report["adapter"]
            .as_str()
            .is_some_and(|a| a.starts_with(&format!("{threads} threads"))),
        "{}",
        report["adapter"]
    );
    (
        report["flight_time_s"].to_string(),
        report["fingerprint"]
            .as_str()
            .unwrap_or_default()
            .to_owned(),
    )
}

#[test]
fn seed_one_flies_the_committed_races_on_one_thread_and_on_two() {
    let lines = committed();
    assert_eq!(lines.len(), 3, "circle, figure8, split_s");
    for (track, time, print) in &lines {
        for threads in [1, 2] {
            assert_eq!(
                &fly(track, threads),
                &(time.clone(), print.clone()),
                "{track} on {threads} thread(s): not the committed flight (flight time, fingerprint)"
            );
        }
    }
}
