//! `bench-solver`: full MPPI iterations timed from a fixed flight state on Split-S, the median
//! and spread (and, on the GPU, each kernel's median).

use clap::Args;
use serde::Serialize;

use super::CliError;
use super::args::{SamplesArg, cpu_name, non_negative_f64, positive_usize};
use super::output::print_result;
use crate::controller::Controller;
use crate::model::QuadParams;
use crate::mppi::{BackendChoice, KernelTimes, MppiParams, benchmark_state};
use crate::objective::{GateProgress, GateProgressParams};
use crate::setup::{self, Device};
use crate::sim::SimConfig;
use crate::stats;
use crate::track::Track;

#[derive(Args, Debug)]
pub(super) struct BenchSolverArgs {
    /// Where MPPI runs.
    #[arg(long, value_enum, default_value_t = BackendChoice::Cpu)]
    pub backend: BackendChoice,
    #[command(flatten)]
    pub samples: SamplesArg,
    /// Horizon K in steps.
    #[arg(long, default_value_t = 20, value_parser = positive_usize, allow_negative_numbers = true)]
    pub horizon: usize,
    /// Timed iterations (after 10 untimed warm-up iterations).
    #[arg(long, default_value_t = 200, value_parser = positive_usize, allow_negative_numbers = true)]
    pub iters: usize,
    /// The gate objective's time-to-go weight (as `fly --time-weight`; 0: off, its default).
    #[arg(long, default_value_t = GateProgressParams::default().time_weight, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub time_weight: f64,
    /// Also time each GPU kernel by timestamp queries and report their medians
    /// (`kernels_ms_median`); the timestamps' readback adds to the iteration time.
    #[arg(long)]
    pub kernels: bool,
    /// Print one JSON object instead of a line of text.
    #[arg(long)]
    pub json: bool,
}

/// What `bench-solver --json` prints.
#[derive(Serialize)]
struct SolverBench {
    backend: String,
    adapter: String,
    samples: usize,
    horizon: usize,
    iters: usize,
    time_weight: f64,
    ms_median: f64,
    ms_p10: f64,
    ms_p90: f64,
    kernels_ms_median: Option<KernelTimes>,
}

/// One controller step per call from a fixed flight state, timed; median and spread.
pub(super) fn bench_solver(args: &BenchSolverArgs) -> Result<(), CliError> {
    let track = Track::resolve("split_s").map_err(CliError::failed)?;
    let quad = QuadParams::default();
    // One iteration per step: the figure is the cost of one full MPPI iteration.
    let params = MppiParams {
        samples: args.samples.samples,
        horizon: args.horizon,
        iterations: 1,
        ..MppiParams::default()
    };
    let gate = GateProgressParams {
        time_weight: args.time_weight,
        ..GateProgressParams::default()
    };
    let objective = Box::new(GateProgress::new(gate, track.frames()));
    let mut mppi = setup::mppi(
        &track,
        &quad,
        params,
        objective,
        Device::Choice(args.backend),
    )?;
    if args.kernels && !mppi.time_kernels(true) {
        return Err(CliError::BadInput(format!(
            "--kernels needs the GPU backend on an adapter with timestamp queries; this run is on the {} backend ({})",
            mppi.backend(),
            mppi.adapter()
        )));
    }
    let x = benchmark_state(&track, &quad);
    let period = SimConfig::default().control_period_s;
    let mut ms = Vec::with_capacity(args.iters);
    let mut kernels = Vec::with_capacity(args.iters);
    for i in 0..10 + args.iters {
        let started = std::time::Instant::now();
        let u = mppi.step(i as f64 * period, &x).map_err(CliError::failed)?;
        std::hint::black_box(u);
        if i >= 10 {
            ms.push(started.elapsed().as_secs_f64() * 1e3);
            kernels.extend(mppi.kernel_times());
        }
    }
    let backend = mppi.backend().to_owned();
    let adapter = if backend == "cpu" {
        format!("{} ({})", cpu_name(), mppi.adapter())
    } else {
        mppi.adapter()
    };
    let quantile = |q: f64| stats::percentile(ms.iter().copied(), q).unwrap_or(0.0);
    let bench = SolverBench {
        backend,
        adapter,
        samples: args.samples.samples,
        horizon: args.horizon,
        iters: args.iters,
        time_weight: args.time_weight,
        ms_median: stats::median(ms.iter().copied()).unwrap_or(0.0),
        ms_p10: quantile(0.1),
        ms_p90: quantile(0.9),
        kernels_ms_median: median_kernel_times(&kernels),
    };
    print_result(args.json, &bench, || {
        let kernels = bench.kernels_ms_median.map_or(String::new(), |k| {
            format!(
                "; kernels (medians): rollout {:.3}, minimum {:.3}, partial sums {:.3}, final average {:.3} ms",
                k.rollout, k.minimum, k.partial_sums, k.final_average
            )
        });
        format!(
            "{} · {} · M {} K {}: median {:.3} ms (p10 {:.3}, p90 {:.3}) over {} iterations{kernels}\n",
            bench.backend,
            bench.adapter,
            bench.samples,
            bench.horizon,
            bench.ms_median,
            bench.ms_p10,
            bench.ms_p90,
            bench.iters
        )
    })
}

/// Each kernel's median over `times`; `None` when there are none (kernels not timed).
fn median_kernel_times(times: &[KernelTimes]) -> Option<KernelTimes> {
    let median = |of: fn(&KernelTimes) -> f64| stats::median(times.iter().map(of));
    Some(KernelTimes {
        rollout: median(|k| k.rollout)?,
        minimum: median(|k| k.minimum)?,
        partial_sums: median(|k| k.partial_sums)?,
        final_average: median(|k| k.final_average)?,
    })
}
