//! Criterion benchmark of one full MPPI iteration (sampling, rollouts, costs, weights, update,
//! readback) on the CPU backend and, when an adapter exists, the GPU backend, at the sample
//! counts of BENCHMARKS.md.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use mppi_racing::mppi::{BackendChoice, benchmark_state, make_backend};
use mppi_racing::{
    Controller, GateProgress, GateProgressParams, Mppi, MppiParams, QuadParams, Track,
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
            let params = MppiParams {
                samples,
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

criterion_group!(benches, iteration);
criterion_main!(benches);
