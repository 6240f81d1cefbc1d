//! Closed-loop flights through the library: laps get completed, and a seed fixes the run.

use std::ops::ControlFlow;

use mppi_racing::objective::ObjectiveKind;
use mppi_racing::{
    GateProgress, GateProgressParams, Mppi, MppiParams, QuadParams, RunReport, SimConfig, Track,
    sim,
};

fn controller(track: &Track, samples: usize, seed: u64) -> Mppi {
    let objective = GateProgress::new(GateProgressParams::default(), track.frames());
    let params = MppiParams {
        samples,
        seed,
        ..MppiParams::default()
    };
    Mppi::for_track(track, &QuadParams::default(), params, Box::new(objective)).unwrap()
}

fn fly(track: &str, laps: u32, samples: usize, seed: u64) -> RunReport {
    let track = Track::resolve(track).unwrap();
    let mut mppi = controller(&track, samples, seed);
    race(&track, laps, &mut mppi)
}

/// `laps` laps of `track` with `mppi`, the default quadrotor and simulation.
fn race(track: &Track, laps: u32, mppi: &mut Mppi) -> RunReport {
    sim::run(
        track,
        laps,
        &QuadParams::default(),
        mppi,
        &SimConfig::default(),
        &mut |_| {},
        &mut |_| ControlFlow::Continue(()),
    )
}

#[test]
fn gate_progress_flies_three_laps_of_the_circle() {
    let r = fly("circle", 3, 4096, 1);
    assert!(r.finished && !r.crashed, "{}", r.summary());
    assert_eq!(
        (r.laps_completed, r.gates_passed, r.gates_missed),
        (3, 18, 0),
        "{}",
        r.summary()
    );
    assert!(r.waypoint_dist_mean_m.unwrap() <= 0.4, "{}", r.summary());
    assert_eq!(r.lap_times_s.len(), 3);
    let total: f64 = r.lap_times_s.iter().sum();
    assert!((total - r.flight_time_s.unwrap()).abs() < 1e-9);
}

#[test]
fn gate_progress_flies_a_lap_of_split_s() {
    let r = fly("split_s", 1, 4096, 2);
    assert!(r.finished && r.gates_missed == 0, "{}", r.summary());
}

#[test]
fn a_seed_fixes_the_run() {
    let a = fly("figure8", 1, 512, 4);
    let b = fly("figure8", 1, 512, 4);
    let c = fly("figure8", 1, 512, 5);
    assert_eq!(a.passes, b.passes);
    assert_eq!(a.series.total_thrust_n, b.series.total_thrust_n);
    assert_ne!(a.series.total_thrust_n, c.series.total_thrust_n);
}

#[test]
fn the_thread_count_does_not_change_the_run() {
    let with = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| fly("circle", 1, 1024, 7))
    };
    let (one, three) = (with(1), with(3));
    assert_eq!(one.passes, three.passes);
    assert_eq!(one.series.total_thrust_n, three.series.total_thrust_n);
}

#[test]
fn stepping_a_simulation_by_hand_flies_the_same_race_as_run() {
    // The viewer advances a `Simulation` one control period per frame; it must be the race
    // `run` flies, to the last digit.
    let track = Track::resolve("circle").unwrap();
    let quad = QuadParams::default();
    let config = SimConfig::default();
    let by_run = fly("circle", 1, 1024, 3);
    let mut mppi = controller(&track, 1024, 3);
    let mut sim = sim::Simulation::new(&track, 1, &quad, &config);
    let mut frames = 0;
    while !sim.over() {
        sim.control(&mut mppi);
        sim.advance(&mut |_| {});
        frames += 1;
    }
    let by_hand = sim.report(&mppi, false);
    assert!(by_run.finished, "{}", by_run.summary());
    assert_eq!(by_hand.flight_time_s, by_run.flight_time_s);
    assert_eq!(by_hand.series.position_m, by_run.series.position_m);
    assert_eq!(frames, by_run.series.time_s.len());
}

/// Flies `laps` laps of `track` with a reference-based objective built from the shipped
/// reference, and compares the report with that reference.
fn fly_with_reference(
    track: &str,
    laps: u32,
    tracking: bool,
    make: impl Fn(std::sync::Arc<mppi_racing::reference::Trajectory>) -> Box<dyn mppi_racing::Objective>,
) -> RunReport {
    let track = Track::resolve(track).unwrap();
    let reference = mppi_racing::reference::Trajectory::builtin(&track.name).unwrap();
    let reference_passes =
        mppi_racing::sim::race(&reference, &track, laps, std::path::Path::new("ref")).unwrap();
    let reference = std::sync::Arc::new(reference);
    let quad = QuadParams::default();
    let objective = make(std::sync::Arc::clone(&reference));
    let kind = if tracking {
        ObjectiveKind::Tracking
    } else {
        ObjectiveKind::Contouring
    };
    let params = MppiParams {
        sigma: mppi_racing::setup::default_sigma(kind),
        ..MppiParams::default()
    };
    let mut mppi = Mppi::for_track(&track, &quad, params, objective).unwrap();
    let mut report = race(&track, laps, &mut mppi);
    report.compare_with_reference(&reference, &reference_passes, tracking);
    report
}

#[test]
fn tracking_follows_the_reference_through_a_lap_of_the_circle() {
    use mppi_racing::objective::{Tracking, TrackingParams};
    let r = fly_with_reference("circle", 1, true, |reference| {
        Box::new(Tracking::new(TrackingParams::default(), reference))
    });
    assert!(r.finished && r.gates_missed == 0, "{}", r.summary());
    // On the reference (the tracking target, 0.15 m), and at its time: sampled around the reference's own
    // inputs, MPPI neither falls behind nor brakes at the finish.
    assert!(r.tracking_rmse_m.unwrap() < 0.15, "{:?}", r.tracking_rmse_m);
    assert!(r.time_ratio.unwrap() < 1.01, "{:?}", r.time_ratio);
}

#[test]
fn contouring_flies_three_laps_of_the_circle() {
    use mppi_racing::objective::{Contouring, ContouringParams};
    let r = fly_with_reference("circle", 3, false, |reference| {
        Box::new(Contouring::new(ContouringParams::default(), reference))
    });
    assert!(r.finished && r.gates_missed == 0, "{}", r.summary());
    assert!(r.waypoint_dist_max_m.unwrap() < 0.75, "{}", r.summary());
    assert!(r.time_ratio.unwrap() < 1.2, "{:?}", r.time_ratio);
}

#[test]
fn the_control_period_changes_mid_race_and_bad_periods_are_refused() {
    let track = Track::resolve("circle").unwrap();
    let mut mppi = controller(&track, 1024, 1);
    let mut sim = sim::Simulation::new(&track, 1, &QuadParams::default(), &SimConfig::default());
    sim.control(&mut mppi);
    sim.advance(&mut |_| {});
    assert!((sim.time_s() - 0.020).abs() < 1e-9);
    sim.set_control_period(0.010).unwrap();
    sim.control(&mut mppi);
    sim.advance(&mut |_| {});
    assert!((sim.time_s() - 0.030).abs() < 1e-9, "{}", sim.time_s());
    // Not a whole number of 1 ms plant steps: refused, the period stays.
    assert!(sim.set_control_period(0.0105).is_err());
    assert!(sim.set_control_period(-0.01).is_err());
    assert!((sim.control_period_s() - 0.010).abs() < 1e-12);
}
