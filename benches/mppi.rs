//! Criterion benchmark of one full MPPI iteration (sampling, rollouts, costs, weights, update)
//! on the CPU backend, at the sample counts of BENCHMARKS.md.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use mppi_racing::model::V;
use mppi_racing::{
    Controller, GateProgress, GateProgressParams, Mppi, MppiParams, QuadParams, Track,
};

fn iteration(c: &mut Criterion) {
    let track = Track::resolve("split_s").expect("built-in track");
    let quad = QuadParams::default();
    let mut x = quad.hover_state(track.start.position, 0.0);
    x[V..V + 3].copy_from_slice(&[3.0, -7.0, 2.0]);
    let mut group = c.benchmark_group("mppi_iteration_cpu");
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
        let mut mppi = Mppi::for_track(&track, &quad, params, objective).expect("valid parameters");
        let mut t = 0.0;
        group.bench_with_input(BenchmarkId::from_parameter(samples), &samples, |b, _| {
            b.iter(|| {
                t += 0.02;
                mppi.step(t, &x)
            });
        });
    }
    group.finish();
}

criterion_group!(benches, iteration);
criterion_main!(benches);
