//! The GPU backend against the CPU backend, and flights on it.
//!
//! These run on any compute-capable adapter, lavapipe included (as in CI). Without an adapter
//! they skip with a notice, unless `MPPI_RACING_REQUIRE_GPU=1` (set by `.ci/run`): then a missing
//! adapter fails them.

use std::sync::Arc;

use mppi_racing::controller::{ControlError, Controller};
use mppi_racing::gpu::{GpuContext, GpuError};
use mppi_racing::model::{LANES, QuadParams, State, V, rk4_step};
use mppi_racing::mppi::{
    Backend, CpuBackend, GpuBackend, Mppi, MppiParams, SampledPaths, benchmark_state,
};
use mppi_racing::objective::{
    Contouring, ContouringParams, GateProgress, GateProgressParams, LaneRollouts, Objective,
    ProgressMeasure, QNearMode, Rollout, StepContext, Tracking, TrackingParams,
};
use mppi_racing::reference::Trajectory;
use mppi_racing::sim::{self, SimConfig};
use mppi_racing::track::Track;

/// The shared device, or `None` (test skipped) when there is none and none is required.
fn gpu() -> Option<Arc<GpuContext>> {
    match GpuContext::new() {
        Ok(ctx) => Some(ctx),
        Err(e) if std::env::var("MPPI_RACING_REQUIRE_GPU").as_deref() == Ok("1") => {
            panic!("MPPI_RACING_REQUIRE_GPU=1 but {e}")
        }
        Err(e) => {
            eprintln!("skipped: {e}");
            None
        }
    }
}

fn gate_objective(track: &Track) -> Box<dyn Objective> {
    Box::new(GateProgress::new(
        GateProgressParams::default(),
        track.frames(),
    ))
}

/// MPPI on `ctx`'s GPU (or the CPU) for `track` with the default parameters but `samples`.
fn controller(ctx: Option<&Arc<GpuContext>>, track: &Track, samples: usize) -> Mppi {
    controller_with(
        ctx,
        track,
        samples,
        false,
        gate_objective(track),
        &QuadParams::default(),
    )
}

/// [`controller`] with `objective` and `quad`, handing over to the CPU on a GPU fault if
/// `fall_back`.
fn controller_with(
    ctx: Option<&Arc<GpuContext>>,
    track: &Track,
    samples: usize,
    fall_back: bool,
    objective: Box<dyn Objective>,
    quad: &QuadParams,
) -> Mppi {
    let params = MppiParams {
        samples,
        ..MppiParams::default()
    };
    let backend: Box<dyn Backend> = match ctx {
        Some(ctx) => Box::new(
            GpuBackend::new(
                Arc::clone(ctx),
                quad,
                &params,
                &*objective,
                SampledPaths::Private,
            )
            .unwrap(),
        ),
        None => Box::new(CpuBackend::new(quad)),
    };
    Mppi::for_track(track, quad, params, objective)
        .unwrap()
        .on_backend(backend, fall_back)
}

/// A state `before_m` in front of gate `gate`, flying at it at `speed` m/s.
fn approaching(track: &Track, gate: usize, before_m: f64, speed: f64) -> State<f64> {
    let frame = track.frames()[gate];
    let p = frame.center - frame.normal * before_m;
    let mut x = QuadParams::default().hover_state(p.to_array(), 0.0);
    x[V..V + 3].copy_from_slice(&(frame.normal * speed).to_array());
    x
}

/// Relative difference, measured against at least ten cost units. A gate-progress cost is a
/// telescoping sum of potentials of 10–100 units (16 per metre to the gate, the default
/// `linear_progress_weight`) that the GPU adds in `f32`, so its rounding scales with those terms,
/// not with the net cost, which passes through zero.
fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(10.0)
}

/// Runs both backends from the same state for a few control steps of one MPPI iteration (warm
/// start and feed-forward, gate bookkeeping, temporal rule), each from the same nominal (the
/// CPU's), and compares every sample's cost and the updated nominal.
fn assert_parity(track: &Track, start: &State<f64>, objective: fn(&Track) -> Box<dyn Objective>) {
    assert_parity_tuned(track, start, objective, |_| {}, 4, &QuadParams::default());
}

/// [`assert_parity`] over `steps` control steps (one MPPI iteration each) with `quad` and the
/// parameters changed by `tune` on both backends.
fn assert_parity_tuned(
    track: &Track,
    start: &State<f64>,
    objective: fn(&Track) -> Box<dyn Objective>,
    tune: fn(&mut MppiParams),
    steps: u32,
    quad: &QuadParams,
) {
    let Some(ctx) = gpu() else { return };
    let mut cpu = controller_with(None, track, 8192, false, objective(track), quad);
    let mut gpu = controller_with(Some(&ctx), track, 8192, false, objective(track), quad);
    for mppi in [&mut cpu, &mut gpu] {
        let mut params = mppi.params().clone();
        // One iteration per step, so each step's samples are drawn around the same nominal.
        params.iterations = 1;
        tune(&mut params);
        mppi.set_params(params).unwrap();
    }
    for i in 0..steps {
        let t = 0.02 * f64::from(i);
        // The first step starts both from the objective's feed-forward; later ones the GPU from
        // the CPU's plan, so that each step compares one iteration from the same nominal.
        if i > 0 {
            let nominal = cpu.nominal().to_vec();
            gpu.set_nominal(&nominal, cpu.aux_nominal());
        }
        let u_cpu = cpu.step(t, start).unwrap();
        let u_gpu = gpu.step(t, start).unwrap();
        let (a, b) = (cpu.samples().unwrap(), gpu.samples().unwrap());
        assert_eq!(a.costs.len(), b.costs.len());
        let (worst, at) = a
            .costs
            .iter()
            .zip(&b.costs)
            .map(|(&x, &y)| {
                // Both infinite: the same crash or NaN on both; one infinite: a mismatch.
                if x.is_infinite() && y.is_infinite() {
                    0.0
                } else {
                    relative(x, y)
                }
            })
            .zip(0..)
            .fold(
                (0.0, 0),
                |best, (r, m)| if r > best.0 { (r, m) } else { best },
            );
        assert!(
            worst <= 1e-4,
            "step {i}: sample {at} costs {} (CPU) and {} (GPU), relative {worst:e}",
            a.costs[at],
            b.costs[at]
        );
        for (k, (x, y)) in cpu.nominal().iter().zip(gpu.nominal()).enumerate() {
            for r in 0..4 {
                assert!(
                    (x[r] - y[r]).abs() <= 1e-3 * (1.0 + x[r].abs()),
                    "step {i}: nominal step {k} rotor {r}: {} vs {}",
                    x[r],
                    y[r]
                );
            }
        }
        for r in 0..4 {
            assert!((u_cpu[r] - u_gpu[r]).abs() <= 1e-3 * (1.0 + u_cpu[r].abs()));
        }
        for (k, (x, y)) in cpu.aux_nominal().iter().zip(gpu.aux_nominal()).enumerate() {
            assert!(
                (x - y).abs() <= 1e-3 * (1.0 + x.abs()),
                "step {i}: auxiliary nominal step {k}: {x} vs {y}"
            );
        }
        let (dc, dg) = (cpu.diagnostics(), gpu.diagnostics());
        assert!(relative(dc.min_cost, dg.min_cost) <= 1e-4);
        assert!((dc.effective_samples - dg.effective_samples).abs() <= 1e-3 * dc.effective_samples);
    }
}

#[test]
fn costs_and_update_agree_with_the_cpu_cruising_at_speed() {
    let track = Track::resolve("split_s").unwrap();
    assert_parity(
        &track,
        &benchmark_state(&track, &QuadParams::default()),
        gate_objective,
    );
}

fn tracking_objective(track: &Track) -> Box<dyn Objective> {
    tracking_objective_with(track, TrackingParams::default())
}

/// [`tracking_objective`] with a lighter velocity weight (2 instead of the default 10).
fn lightly_damped_tracking_objective(track: &Track) -> Box<dyn Objective> {
    let params = TrackingParams {
        velocity: 2.0,
        ..TrackingParams::default()
    };
    tracking_objective_with(track, params)
}

fn tracking_objective_with(track: &Track, params: TrackingParams) -> Box<dyn Objective> {
    let reference = Trajectory::builtin(&track.name).expect("shipped reference");
    Box::new(Tracking::new(params, Arc::new(reference)))
}

fn contouring_objective(track: &Track) -> Box<dyn Objective> {
    let reference = Trajectory::builtin(&track.name).expect("shipped reference");
    Box::new(Contouring::new(
        ContouringParams::default(),
        Arc::new(reference),
    ))
}

#[test]
fn contouring_costs_and_update_agree_with_the_cpu() {
    // Just after the start of the circle, beside the path: lag, contour and progress terms all
    // act, and the auxiliary input (Δv_θ) is sampled, averaged and read back.
    let track = Track::resolve("circle").unwrap();
    let reference = Trajectory::builtin("circle").unwrap();
    let mut start = reference.state_at(0.3);
    start[2] += 0.2;
    assert_parity(&track, &start, contouring_objective);
}

/// Split-S and a state off its reference at 0.4 s: every tracking error term is non-zero.
fn off_the_split_s_reference() -> (Track, State<f64>) {
    let track = Track::resolve("split_s").unwrap();
    let reference = Trajectory::builtin("split_s").unwrap();
    let mut start = reference.state_at(0.4);
    start[0] += 0.3;
    start[V + 1] -= 0.5;
    (track, start)
}

#[test]
fn tracking_costs_and_update_agree_with_the_cpu() {
    let (track, start) = off_the_split_s_reference();
    assert_parity(&track, &start, tracking_objective);
}

#[test]
fn costs_and_update_agree_with_the_cpu_through_a_gate() {
    // Rollouts pass gate 2 and switch to gate 3 within the horizon: the pass reward, the temporal
    // rule, Q_near and the frame checks all act.
    let track = Track::resolve("circle").unwrap();
    assert_parity(&track, &approaching(&track, 2, 1.5, 6.0), gate_objective);
}

#[test]
fn costs_and_update_agree_with_the_cpu_in_the_papers_gate_modes() {
    // The modes are pipeline constants of the GPU kernels: squared progress (paper eq. 7),
    // Q_near on the distance, and no detour behind the gate are compiled in instead.
    let track = Track::resolve("circle").unwrap();
    let papers = |track: &Track| -> Box<dyn Objective> {
        let params = GateProgressParams {
            progress: ProgressMeasure::Squared,
            q_near_mode: QNearMode::Distance,
            detour_behind: false,
            ..GateProgressParams::default()
        };
        Box::new(GateProgress::new(params, track.frames()))
    };
    assert_parity(&track, &approaching(&track, 2, 1.5, 6.0), papers);
}

#[test]
fn costs_and_update_agree_with_the_cpu_with_the_time_to_go() {
    // Into Split-S's gates[2] at 15 m/s, on toward gates[3]: the horizon's last states are
    // charged their time-to-go, both legs of it (the handovers, with the time-to-go's share, are
    // the CPU's, uploaded).
    let track = Track::resolve("split_s").unwrap();
    let timed = |track: &Track| -> Box<dyn Objective> {
        let params = GateProgressParams {
            time_weight: 25.0,
            ..GateProgressParams::default()
        };
        Box::new(GateProgress::new(params, track.frames()).with_passed(2))
    };
    assert_parity(&track, &approaching(&track, 2, 4.0, 15.0), timed);
}

#[test]
fn costs_and_update_agree_with_the_cpu_with_the_cost_to_go() {
    // Into Split-S's gates[2] at 15 m/s: the horizon's last states are charged the point mass's
    // time through gates[2] and on to gates[5] (the table of planned velocities and times is the
    // CPU's, uploaded). On the circle, whose gates are close, samples pass one or two gates in a
    // horizon and take other rows of the table.
    let planned = |track: &Track| -> Box<dyn Objective> {
        let params = GateProgressParams {
            lookahead_gates: 3,
            cost_to_go_weight: 25.0,
            temporal_rule: mppi_racing::objective::TemporalRule::Off,
            ..GateProgressParams::default()
        };
        Box::new(GateProgress::new(params, track.frames()).with_passed(2))
    };
    let split_s = Track::resolve("split_s").unwrap();
    assert_parity(&split_s, &approaching(&split_s, 2, 4.0, 15.0), planned);
    let circle = Track::resolve("circle").unwrap();
    assert_parity(&circle, &approaching(&circle, 2, 1.5, 12.0), planned);
}

/// Five gates 1.5 m apart along +x, one lap.
const ROW: &str = r#"Track(
    name: "row",
    laps: 1,
    start: Pose(position: (0.0, 0.0, 1.5), yaw_deg: 0.0),
    gates: [
        Gate(position: (2.0, 0.0, 1.5), yaw_deg: 0.0, size: (1.5, 1.5)),
        Gate(position: (3.5, 0.0, 1.5), yaw_deg: 0.0, size: (1.5, 1.5)),
        Gate(position: (5.0, 0.0, 1.5), yaw_deg: 0.0, size: (1.5, 1.5)),
        Gate(position: (6.5, 0.0, 1.5), yaw_deg: 0.0, size: (1.5, 1.5)),
        Gate(position: (8.0, 0.0, 1.5), yaw_deg: 0.0, size: (1.5, 1.5)),
    ],
)"#;

#[test]
fn costs_and_update_agree_with_the_cpu_through_a_row_of_close_gates() {
    // Gates 1.5 m apart flown at 12 m/s: the nominal passes four within the 0.6 s horizon, so
    // the GPU twin switches target after target (a frame and a handover loaded per pass).
    let track = Track::from_ron(ROW, std::path::Path::new("row.ron")).unwrap();
    assert!(
        track.frames()[0].normal.x > 0.999,
        "the row is flown along +x"
    );
    assert_parity(&track, &approaching(&track, 0, 1.0, 12.0), gate_objective);
}

#[test]
fn costs_and_update_agree_with_the_cpu_through_the_finish() {
    // The last two gates of a one-lap race at 12 m/s: most samples finish within the horizon,
    // are charged the time they finish before its end and nothing after; the others the
    // point mass's time to the finish on its finishing line.
    let track = Track::from_ron(ROW, std::path::Path::new("row.ron")).unwrap();
    let finishing = |track: &Track| -> Box<dyn Objective> {
        let gates = track.gates.len();
        let o = GateProgress::new(GateProgressParams::default(), track.frames());
        Box::new(o.with_finish(gates).with_passed(gates - 2))
    };
    assert_parity(&track, &approaching(&track, 3, 1.0, 12.0), finishing);
}

#[test]
fn costs_and_update_agree_with_the_cpu_past_the_uniform_binding() {
    // A 1000-step tracking horizon needs about 24 k parameter words (nominal 8K, reference
    // 16 (K + 1)), more than a 64 KiB uniform binding holds: the kernels switch to a storage array.
    // Two steps, the second from the updated (non-zero) nominal. With the default velocity weight
    // that nominal's 30 s of open loop tumbles and the costs grow past 1e12, where rounding
    // differences between the backends, amplified over a thousand steps, exceed 1e-4; with the
    // lighter one they stay comparable.
    let (track, start) = off_the_split_s_reference();
    let long = |p: &mut MppiParams| {
        p.horizon = 1000;
        p.samples = 256;
    };
    assert_parity_tuned(
        &track,
        &start,
        lightly_damped_tracking_objective,
        long,
        2,
        &QuadParams::default(),
    );
}

#[test]
fn costs_and_update_agree_with_the_cpu_with_held_noise() {
    // Each noise draw held for three steps (the kernels count the held steps instead of dividing).
    let track = Track::resolve("circle").unwrap();
    assert_parity_tuned(
        &track,
        &approaching(&track, 2, 1.5, 6.0),
        gate_objective,
        |p| p.noise_hold_steps = 3,
        4,
        &QuadParams::default(),
    );
}

#[test]
fn costs_and_update_agree_with_the_cpu_on_steps_growing_with_the_speed() {
    // At 7.9 m/s, 0.12 s per m/s stretches the 20 steps to 0.95 s (each 1.06 times the one
    // before): the kernels grow their steps as the CPU does, and the warm start moves the plan
    // between step grids.
    let track = Track::resolve("split_s").unwrap();
    assert_parity_tuned(
        &track,
        &benchmark_state(&track, &QuadParams::default()),
        gate_objective,
        |p| p.horizon_per_speed_s = 0.12,
        4,
        &QuadParams::default(),
    );
}

#[test]
fn the_second_iteration_samples_half_as_widely_on_both_backends() {
    // The annealed σ is the host's (`Job::sigma`), given to both backends; each must sample
    // with it. Two iterations a step: with σ halved from the first to the second, the second's
    // acted inputs spread half as far about their mean as with the same σ, on the GPU as on the
    // CPU. (The second iteration starts from each backend's own result of the first, nearly
    // but not exactly the same, so its costs are not compared sample for sample.)
    let Some(ctx) = gpu() else { return };
    let track = Track::resolve("circle").unwrap();
    let start = approaching(&track, 2, 3.0, 4.0);
    let spread = |gpu: bool, decay: f64| {
        let mut mppi = controller(gpu.then_some(&ctx), &track, 8192);
        let params = MppiParams {
            iterations: 2,
            sigma_decay: decay,
            ..mppi.params().clone()
        };
        mppi.set_params(params).unwrap();
        mppi.step(0.0, &start).unwrap();
        let samples = mppi.samples().unwrap();
        let k_len = mppi.params().horizon;
        // The collective rate of the first step: the mean over the rotors.
        let first: Vec<f64> = samples
            .inputs
            .chunks(k_len)
            .map(|seq| seq[0].iter().map(|&r| f64::from(r)).sum::<f64>() / 4.0)
            .collect();
        let mean = first.iter().sum::<f64>() / first.len() as f64;
        (first.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / first.len() as f64).sqrt()
    };
    for gpu in [false, true] {
        let (same, halved) = (spread(gpu, 1.0), spread(gpu, 0.5));
        let ratio = halved / same;
        assert!(
            (ratio - 0.5).abs() < 0.05,
            "gpu {gpu}: spread {halved} N/s against {same} N/s, ratio {ratio}"
        );
    }
    let (cpu, gpu) = (spread(false, 0.5), spread(true, 0.5));
    assert!((cpu - gpu).abs() <= 0.01 * cpu, "{cpu} against {gpu} N/s");
}

#[test]
fn costs_and_update_agree_with_the_cpu_with_drag() {
    // The kernels are built with drag (`HAS_DRAG`) for a quadrotor that has it; at 6 m/s the body
    // -frame drag is a sizeable force.
    let track = Track::resolve("circle").unwrap();
    let quad = QuadParams {
        drag: [0.3, 0.3, 0.1],
        ..QuadParams::default()
    };
    assert_parity_tuned(
        &track,
        &approaching(&track, 2, 1.5, 6.0),
        gate_objective,
        |_| {},
        4,
        &quad,
    );
}

#[test]
fn timestamps_split_an_iteration_into_its_kernels() {
    let Some(ctx) = gpu() else { return };
    let track = Track::resolve("circle").unwrap();
    let mut mppi = controller(Some(&ctx), &track, 2048);
    let x = approaching(&track, 2, 1.5, 6.0);
    if !mppi.time_kernels(true) {
        eprintln!("skipped: {} has no timestamp queries", mppi.adapter());
        return;
    }
    mppi.step(0.0, &x).unwrap();
    let k = mppi.kernel_times().expect("timed kernels");
    let step_ms = mppi.diagnostics().solve_s * 1e3;
    let parts = [k.rollout, k.minimum, k.partial_sums, k.final_average];
    assert!(parts.iter().all(|&t| t >= 0.0), "{k:?}");
    assert!(k.rollout > 0.0, "the rollout takes time: {k:?}");
    assert!(
        parts.iter().sum::<f64>() <= step_ms,
        "{k:?} within the {step_ms} ms step"
    );
    assert!(mppi.time_kernels(false));
    mppi.step(0.02, &x).unwrap();
    assert!(mppi.kernel_times().is_none(), "timing is off again");
}

#[test]
fn the_fan_buffer_holds_every_sampled_path() {
    // The viewer's backend (paths drawn) against the headless one (paths kept private): the
    // same costs, and the buffer holds each sample's positions as its inputs fly them; also
    // after a retune to a horizon past the private path's capacity (64 positions).
    let Some(ctx) = gpu() else { return };
    let track = Track::resolve("circle").unwrap();
    let quad = QuadParams::default();
    let params = MppiParams {
        samples: 256,
        ..MppiParams::default()
    };
    let on_gpu = |paths| {
        let objective = gate_objective(&track);
        let backend =
            GpuBackend::new(Arc::clone(&ctx), &quad, &params, &*objective, paths).unwrap();
        Mppi::for_track(&track, &quad, params.clone(), objective)
            .unwrap()
            .on_backend(Box::new(backend), false)
    };
    let (mut drawn, mut private) = (on_gpu(SampledPaths::Drawn), on_gpu(SampledPaths::Private));
    let x = approaching(&track, 0, 2.0, 6.0);
    for horizon in [params.horizon, 70] {
        for mppi in [&mut drawn, &mut private] {
            let mut retuned = mppi.params().clone();
            retuned.horizon = horizon;
            mppi.set_params(retuned).unwrap();
            mppi.step(0.0, &x).unwrap();
        }
        assert!(
            private.fan().is_none(),
            "nothing to draw from without a renderer"
        );
        let (samples, other) = (drawn.samples().unwrap(), private.samples().unwrap());
        for (m, (a, b)) in samples.costs.iter().zip(&other.costs).enumerate() {
            // Both infinite: the same crash (a 2.1 s horizon tumbles some samples).
            assert!(
                (a.is_infinite() && b.is_infinite()) || relative(*a, *b) <= 1e-6,
                "K {horizon}, sample {m}: {a} and {b}: where the paths live changes no cost"
            );
        }
        let positions = fan_positions(&ctx, &drawn);
        assert_eq!(
            positions.len(),
            256 * (horizon + 1),
            "M × (K + 1) positions"
        );
        let model = quad.constants::<f32>();
        for m in [0, 1, 137, 255] {
            let mut state = x.map(|v| v as f32);
            for k in 0..=horizon {
                let stored = positions[m * (horizon + 1) + k];
                let error = (0..3)
                    .map(|i| (stored[i] - state[i]).abs())
                    .fold(0.0, f32::max);
                assert!(
                    error <= 1e-3,
                    "K {horizon}, sample {m} step {k}: {stored:?} vs {:?}",
                    &state[..3]
                );
                assert!(
                    (stored[3] - 1.0).abs() <= f32::EPSILON,
                    "w = 1 for the vertex pull"
                );
                if k < horizon {
                    let u = &samples.inputs[m * horizon + k];
                    state = rk4_step(&model, &state, u, params.dt_s as f32).0;
                }
            }
        }
    }
}

/// The fan buffer of `mppi` (a GPU backend that draws it), read back.
fn fan_positions(ctx: &GpuContext, mppi: &Mppi) -> Vec<[f32; 4]> {
    let fan = mppi.fan().expect("the viewer's backend exposes its paths");
    assert!(
        fan.paths
            .usage()
            .contains(wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::VERTEX)
    );
    assert_eq!(
        fan.paths.size(),
        u64::from(fan.samples * (fan.horizon + 1)) * 16,
        "vec4 positions"
    );
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("fan readback"),
        size: fan.paths.size(),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
    encoder.copy_buffer_to_buffer(fan.paths, 0, &staging, 0, fan.paths.size());
    let bytes = ctx
        .read(&staging, ctx.queue.submit([encoder.finish()]))
        .unwrap();
    bytemuck::cast_slice(&bytes).to_vec()
}

/// Flies the track's laps on the GPU backend and checks the issue's acceptance.
fn flies_on_the_gpu(name: &str) {
    let Some(ctx) = gpu() else { return };
    let track = Track::resolve(name).unwrap();
    let mut mppi = controller(Some(&ctx), &track, 8192);
    let report = sim::run(
        &track,
        track.laps,
        &QuadParams::default(),
        &mut mppi,
        &SimConfig::default(),
        &mut |_| {},
        &mut |_| std::ops::ControlFlow::Continue(()),
    );
    assert_eq!(report.backend, "gpu");
    assert!(
        report.finished && report.gates_missed == 0,
        "{name}: {}",
        report.summary()
    );
    assert!(
        report.waypoint_dist_mean_m.unwrap() <= 0.40,
        "{}",
        report.summary()
    );
}

#[test]
fn three_laps_of_circle_on_the_gpu() {
    flies_on_the_gpu("circle");
}

#[test]
fn three_laps_of_figure8_on_the_gpu() {
    flies_on_the_gpu("figure8");
}

#[test]
fn three_laps_of_split_s_on_the_gpu() {
    flies_on_the_gpu("split_s");
}

/// An objective whose WGSL twin does not compile.
struct BrokenTwin;

impl Objective for BrokenTwin {
    fn name(&self) -> &'static str {
        "broken"
    }
    fn begin_step(&mut self, _: &StepContext<'_>) {}
    fn cost(&self, _: &Rollout<'_>) -> f64 {
        0.0
    }
    fn lane_costs(&self, _: &LaneRollouts<'_>) -> [f64; LANES] {
        [0.0; LANES]
    }
    fn wgsl(&self) -> Option<&'static str> {
        Some("fn objective_start(x0: State) -> ObjectiveCarry { return 1.0; }")
    }
}

#[test]
fn a_shader_that_fails_to_compile_is_an_error_naming_it() {
    let Some(ctx) = gpu() else { return };
    let quad = QuadParams::default();
    let params = MppiParams::default();
    let Err(e) = GpuBackend::new(ctx, &quad, &params, &BrokenTwin, SampledPaths::Private) else {
        panic!("a broken WGSL twin must not build");
    };
    let message = e.to_string();
    assert!(matches!(e, GpuError::Shader { .. }), "{message}");
    assert!(message.contains("broken objective"), "{message}");
}

#[test]
fn a_lost_device_fails_the_step_or_falls_back_to_the_cpu() {
    if gpu().is_none() {
        return;
    }
    let track = Track::resolve("circle").unwrap();
    let x = approaching(&track, 0, 3.0, 2.0);
    for fall_back in [false, true] {
        // A device of its own: destroying it must not disturb the other tests.
        let ctx = GpuContext::new().unwrap();
        let mut mppi = controller_with(
            Some(&ctx),
            &track,
            512,
            fall_back,
            gate_objective(&track),
            &QuadParams::default(),
        );
        mppi.step(0.0, &x).unwrap();
        ctx.device.destroy();
        let second = mppi.step(0.02, &x);
        if fall_back {
            assert!(second.is_ok(), "{second:?}");
            assert_eq!(mppi.backend(), "cpu", "handed over to the CPU backend");
            assert!(mppi.step(0.04, &x).is_ok());
        } else {
            let Err(ControlError::Gpu(e)) = second else {
                panic!("a lost device must fail the step, got {second:?}");
            };
            assert!(e.to_string().contains("GPU"), "{e}");
        }
    }
}

#[test]
fn retuning_takes_effect_at_the_next_step_on_both_backends() {
    let ctx = gpu();
    let track = Track::resolve("circle").unwrap();
    let x = approaching(&track, 0, 3.0, 4.0);
    let backends: Vec<Option<&Arc<GpuContext>>> = match &ctx {
        Some(ctx) => vec![None, Some(ctx)],
        None => vec![None],
    };
    for backend in backends {
        let mut mppi = controller(backend, &track, 1024);
        mppi.step(0.0, &x).unwrap();
        let sharp = mppi.diagnostics().effective_samples;
        // A hotter softmax spreads the weight over many more samples.
        let mut params = mppi.params().clone();
        params.lambda = 1000.0;
        mppi.set_params(params.clone()).unwrap();
        mppi.step(0.02, &x).unwrap();
        let flat = mppi.diagnostics().effective_samples;
        assert!(
            flat > 4.0 * sharp,
            "{}: ESS {sharp} -> {flat}",
            mppi.backend()
        );
        // More samples and a longer horizon, without a restart.
        params.samples = 2048;
        params.horizon = 25;
        mppi.set_params(params.clone()).unwrap();
        mppi.step(0.04, &x).unwrap();
        assert_eq!(mppi.nominal().len(), 25);
        let samples = mppi.samples().unwrap();
        assert_eq!(samples.costs.len(), 2048, "{}", mppi.backend());
        assert_eq!(samples.inputs.len(), 2048 * 25);
        assert_eq!(mppi.diagnostics().predicted.len(), 26);
        // Refused values leave the controller as it was.
        params.lambda = -1.0;
        assert!(mppi.set_params(params).is_err());
        assert!(mppi.params().lambda > 0.0);
    }
}
