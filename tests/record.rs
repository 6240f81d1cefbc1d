//! `--record`: a short flight recorded to an .rrd and read back with Rerun's own decoder.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::Command;

use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};

/// A short flight: one lap of the circle, no progress bar.
const ONE_LAP: [&str; 6] = ["fly", "--track", "circle", "--laps", "1", "--quiet"];

fn mppi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mppi-racing"))
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mppi-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Rows per entity path in the recording (not the blueprint), and the number of decoded messages.
fn rows_per_entity(path: &Path) -> BTreeMap<String, usize> {
    let mut rows = BTreeMap::new();
    for msg in DecoderApp::decode_lazy(BufReader::new(File::open(path).unwrap())) {
        if let LogMsg::ArrowMsg(store, arrow) = msg.expect("decodable message")
            && store.is_recording()
        {
            let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
            *rows.entry(chunk.entity_path().to_string()).or_default() += chunk.num_rows();
        }
    }
    rows
}

#[test]
fn a_recorded_flight_has_the_scene_and_one_pose_per_step() {
    let path = temp("flight.rrd");
    let out = mppi()
        .args(ONE_LAP)
        .args(["--samples", "512", "--json"])
        .args(["--record-samples", "16", "--record"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let steps = report["series"]["time_s"].as_array().unwrap().len();

    let rows = rows_per_entity(&path);
    for entity in [
        "/world/gates/0",
        "/world/gates/5",
        "/world/start",
        "/world/drone/body",
        "/world/trail",
        "/world/predicted",
        "/world/samples",
        "/plots/speed_m_s",
        "/plots/thrust_n",
        "/plots/solve_ms",
        "/plots/optimizer",
        "/race",
        "/run/metadata",
        "/run/result",
    ] {
        assert!(
            rows.contains_key(entity),
            "{entity} missing from {:?}",
            rows.keys()
        );
    }
    assert_eq!(
        rows["/world/drone"], steps,
        "one drone pose per control step"
    );
    assert_eq!(rows["/plots/speed_m_s"], steps);
    // The gap to the circle's shipped reference at every gate pass, and the series' name.
    let passes = report["passes"].as_array().unwrap().len();
    assert_eq!(
        rows["/plots/gap_to_reference_s"],
        passes + 1,
        "one gap per gate pass"
    );
}

#[test]
fn an_unwritable_path_fails_before_flying() {
    let out = mppi()
        .args(["fly", "--record", "/nonexistent-dir/x.rrd", "--quiet"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("/nonexistent-dir/x.rrd") && stderr.contains("does not exist"),
        "{stderr}"
    );
}

#[test]
fn an_unreachable_viewer_is_named_and_best_effort_flies_on() {
    // Port 9 (discard) is closed on a test machine.
    let url = "rerun+http://127.0.0.1:9/proxy";
    let out = mppi()
        .args(["fly", "--record", "--record-url", url, "--quiet"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("no Rerun viewer reachable at") && stderr.contains(url),
        "{stderr}"
    );

    let out = mppi()
        .args(ONE_LAP)
        .args(["--samples", "256"])
        .args(["--record", "--record-url", url, "--record-best-effort"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.contains("flying without recording"),
        "{stderr}"
    );
}

#[test]
fn an_interrupted_run_exits_130_with_its_report_and_a_complete_file() {
    let path = temp("interrupted.rrd");
    let child = mppi()
        .args(["fly", "--track", "split_s", "--quiet", "--json", "--record"])
        .arg(&path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the JSON report");
    assert_eq!(report["end"], "interrupted");
    assert_eq!(report["finished"], false);
    let rows = rows_per_entity(&path);
    assert!(
        rows.get("/world/drone").copied().unwrap_or(0) > 10,
        "{rows:?}"
    );
    assert!(rows.contains_key("/run/result"));
    verify_with_rerun(&path);
}

/// `rerun rrd verify FILE`, with the Rerun CLI of the SDK's version (`pip install
/// rerun-sdk==0.36.3`; `.ci/run` installs it and sets `MPPI_RACING_REQUIRE_RERUN=1`, so there
/// its absence fails the test instead of skipping the check).
fn verify_with_rerun(path: &Path) {
    let verified = Command::new("rerun")
        .args(["rrd", "verify"])
        .arg(path)
        .output();
    match verified {
        Ok(out) => assert!(
            out.status.success(),
            "rerun rrd verify {}: {}{}",
            path.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) if std::env::var_os("MPPI_RACING_REQUIRE_RERUN").is_some() => {
            panic!("MPPI_RACING_REQUIRE_RERUN is set but the rerun CLI does not run: {e}")
        }
        Err(e) => eprintln!("note: rerun CLI not found ({e}); `rerun rrd verify` skipped"),
    }
}

#[test]
fn the_windows_record_toggle_logs_one_pose_per_step_it_flies() {
    // `viewer::LiveRecording` is what the window's Record toggle runs; here it records `STEPS`
    // hand-stepped control steps (1.5 s: at M = 1024 the first pass comes at 0.5–1.1 s), as the
    // window does per frame.
    const STEPS: usize = 75;
    use mppi_racing::sim::Simulation;
    use mppi_racing::viewer::LiveRecording;
    use mppi_racing::{GateProgress, GateProgressParams, Mppi, MppiParams, QuadParams, SimConfig};
    let track = mppi_racing::Track::resolve("circle").unwrap();
    let quad = QuadParams::default();
    let params = MppiParams {
        samples: 1024,
        ..MppiParams::default()
    };
    let objective = GateProgress::new(GateProgressParams::default(), track.frames());
    let mut mppi = Mppi::for_track(&track, &quad, params.clone(), Box::new(objective)).unwrap();
    let mut sim = Simulation::new(&track, 1, &quad, &SimConfig::default());
    let path = temp("toggle.rrd");
    let sink = mppi_racing::record::Sink::File(path.clone());
    let settings = mppi_racing::setup::RaceSettings {
        mppi: params,
        ..mppi_racing::setup::RaceSettings::default()
    };
    let mut recording = LiveRecording::start(&sink, &track, &settings, "cpu").unwrap();
    for _ in 0..STEPS {
        sim.control(&mut mppi);
        recording.log(&sim, &mut mppi);
        sim.advance(&mut |_| {});
    }
    // The window hands over its report compared with the reference: the gaps are recorded.
    let mut report = sim.report(&mppi, false);
    let reference = mppi_racing::reference::Trajectory::builtin("circle").unwrap();
    let planned =
        mppi_racing::sim::race(&reference, &track, 1, std::path::Path::new("ref")).unwrap();
    report.compare_with_reference(&reference, &planned, false);
    assert!(!report.passes.is_empty(), "a gate passed in 1.5 s");
    recording.stop(&report).unwrap();
    let rows = rows_per_entity(&path);
    assert_eq!(rows["/plots/gap_to_reference_s"], report.passes.len() + 1);
    assert_eq!(
        rows["/world/drone"], STEPS,
        "one pose per recorded step: {rows:?}"
    );
    assert_eq!(rows["/plots/speed_m_s"], STEPS);
    for entity in [
        "/world/gates/0",
        "/world/samples",
        "/run/metadata",
        "/run/result",
    ] {
        assert!(
            rows.keys().any(|k| k.starts_with(entity)),
            "{entity} missing: {rows:?}"
        );
    }
}
