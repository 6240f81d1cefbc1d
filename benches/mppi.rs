//! Criterion benchmarks of one controller step: a full MPPI iteration (sampling, rollouts, costs,
//! weights, update, readback) on the CPU backend and, when an adapter exists, the GPU backend, at
//! the sample counts of BENCHMARKS.md; and one OCP real-time iteration (linearisation, QP) for
//! tracking and contouring along Split-S's reference.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use mppi_racing::mppi::{BackendChoice, benchmark_state, make_backend};
use mppi_racing::{
    Controller, GateProgress, GateProgressParams, Mppi, MppiParams, QuadParams, SimConfig, Track,
};

fn iteration(c: &mut Criterion) {
    let track = Track::resolve("split_s").expect("built-in track");
    let quad = QuadParams::default();
    let x = benchmark_state(&track, &quad);
    for (choice, name) in [
        (BackendChoice::Cpu, "mppi_iteration_cpu"),
        (BackendChoice::Gpu, "mppi_iteration_gpu"),
    ] {
        let mut group = c.benchmark_group(name);
        group.sample_size(20);
        for samples in [1024, 2048, 8192, 32768] {
            // One iteration per step: each measurement is one full MPPI iteration.
            let params = MppiParams {
                samples,
                iterations: 1,
                ..MppiParams::default()
            };
            let objective = Box::new(GateProgress::new(
                GateProgressParams::default(),
                track.frames(),
            ));
            let backend = match make_backend(choice, &quad, &params, &*objective) {
                Ok((backend, _)) => backend,
                Err(e) => {
                    eprintln!("{name}: skipped: {e}");
                    break;
                }
            };
            let mut mppi = Mppi::for_track(&track, &quad, params, objective)
                .expect("valid parameters")
                .on_backend(backend, false);
            let mut t = 0.0;
            group.bench_with_input(BenchmarkId::from_parameter(samples), &samples, |b, _| {
                b.iter(|| {
                    t += 0.02;
                    mppi.step(t, &x).expect("the backend runs")
                });
            });
        }
        group.finish();
    }
}

/// The OCP's step in closed loop on Split-S (the plant flies between steps, a new race starts
/// when one ends), so the warm start and the active bounds are those of a real flight. Only the
/// controller's step is timed.
fn ocp_step(c: &mut Criterion) {
    use mppi_racing::objective::ObjectiveKind;
    use mppi_racing::ocp::{self, OcpSettings};
    use mppi_racing::sim::Simulation;
    let track = Track::resolve("split_s").expect("built-in track");
    let quad = QuadParams::default();
    let reference = std::sync::Arc::new(
        mppi_racing::reference::Trajectory::builtin("split_s").expect("shipped reference"),
    );
    let params = ocp::default_objective_params(mppi_racing::controller::SolverKind::Ocp);
    let mut group = c.benchmark_group("ocp_step");
    for kind in [ObjectiveKind::Tracking, ObjectiveKind::Contouring] {
        let build = || {
            let controller = ocp::build(
                kind,
                &params,
                &quad,
                Some(std::sync::Arc::clone(&reference)),
                OcpSettings::default(),
            )
            .expect("an OCP objective");
            let sim = Simulation::new(&track, track.laps, &quad, &SimConfig::default());
            (controller, sim)
        };
        let (mut controller, mut sim) = build();
        group.bench_function(kind.name(), |b| {
            b.iter_custom(|iters| {
                let mut timed = 0.0;
                for _ in 0..iters {
                    if sim.over() {
                        (controller, sim) = build();
                    }
                    sim.control(&mut *controller);
                    timed += controller.diagnostics().solve_s;
                    sim.advance(&mut |_| {});
                }
                std::time::Duration::from_secs_f64(timed)
            });
        });
    }
    group.finish();
}

criterion_group!(benches, iteration, ocp_step);
criterion_main!(benches);
