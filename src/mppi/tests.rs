//! The optimiser on its own: it must lower a cost it is given and be reproducible.

use super::*;
use crate::model::{LANES, lane_point, lane_position};
use crate::objective::{FeasibilityParams, LaneRollouts};
use crate::track::Track;

/// Toy objective: squared distance of the rollout's end from a point 1 m above and 0.3 m ahead.
struct ReachPoint;

impl Objective for ReachPoint {
    fn name(&self) -> &'static str {
        "reach"
    }
    fn begin_step(&mut self, _: &StepContext<'_>) {}
    fn cost(&self, rollout: &Rollout<'_>) -> f64 {
        let end = rollout.position(rollout.states.len() - 1);
        end.distance_squared(REACH_TARGET)
    }
    fn lane_costs(&self, rollouts: &LaneRollouts<'_>) -> [f64; LANES] {
        let end = lane_position(&rollouts.states[rollouts.states.len() - 1]);
        std::array::from_fn(|l| lane_point(&end, l).distance_squared(REACH_TARGET))
    }
}

/// Where [`ReachPoint`] wants the rollout to end.
const REACH_TARGET: DVec3 = DVec3::new(0.3, 0.0, 3.0);

fn controller(seed: u64) -> Mppi {
    let quad = QuadParams::default();
    let frames = Track::resolve("circle").unwrap().frames();
    // λ on the toy's cost scale (≈ 1 m²), as the racing default is on the race's.
    let params = MppiParams {
        samples: 1024,
        seed,
        lambda: 0.02,
        ..MppiParams::default()
    };
    let feasibility = Feasibility::new(FeasibilityParams::default(), &quad, frames);
    Mppi::new(params, &quad, Box::new(ReachPoint), feasibility).unwrap()
}

#[test]
fn iterations_lower_the_cost_of_the_nominal() {
    for seed in 1..=4 {
        lowers_the_cost(seed);
    }
}

fn lowers_the_cost(seed: u64) {
    let mut mppi = controller(seed);
    let x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
    mppi.step(0.0, &x).unwrap();
    let first = mppi.samples().unwrap().costs[0];
    for _ in 0..40 {
        // Same time: no warm-start shift, so each call refines the same problem.
        mppi.step(0.0, &x).unwrap();
    }
    let last = mppi.samples().unwrap().costs[0];
    assert!(
        last < 0.5 * first,
        "seed {seed}: nominal cost {first} -> {last}"
    );
    assert!(mppi.diagnostics().effective_samples >= 1.0);
}

#[test]
fn same_seed_same_inputs_other_seed_other_inputs() {
    let x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
    let run = |seed| {
        let mut mppi = controller(seed);
        (0..3)
            .map(|i| mppi.step(0.02 * f64::from(i), &x).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn a_controller_taking_over_a_plan_steps_as_its_owner_would() {
    // The viewer rebuilds the controller mid-race; the new one must shift the running plan by
    // the time since it was made, as the old one would have, not fly it from its first step.
    let x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
    let mut owner = controller(7);
    owner.step(0.0, &x).unwrap();
    owner.step(0.02, &x).unwrap();
    let mut heir = controller(7);
    heir.continue_plan(&owner);
    let mut copied = controller(7);
    copied.set_nominal(owner.nominal(), owner.aux_nominal());
    // Bit for bit: the same plan, shift, noise and update.
    let input_bits = |u: Input<f64>| u.map(f64::to_bits);
    let plan_bits =
        |plan: &[Input<f32>]| -> Vec<u32> { plan.iter().flatten().map(|v| v.to_bits()).collect() };
    let expected = input_bits(owner.step(0.04, &x).unwrap());
    assert_eq!(input_bits(heir.step(0.04, &x).unwrap()), expected);
    assert_eq!(plan_bits(heir.nominal()), plan_bits(owner.nominal()));
    assert_ne!(input_bits(copied.step(0.04, &x).unwrap()), expected);
}

#[test]
fn iterations_of_one_step_are_steps_at_the_same_state() {
    // Three iterations in one control step refine the plan exactly as three steps at the same
    // time and state would: the same noise (keyed by the iteration counter), nominal and input.
    let x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
    let fly = |iterations, steps| {
        let mut mppi = controller(3);
        let mut params = mppi.params().clone();
        params.iterations = iterations;
        mppi.set_params(params).unwrap();
        let mut input = [0.0; INPUT_DIM];
        for _ in 0..steps {
            input = mppi.step(0.0, &x).unwrap();
        }
        (input, mppi.nominal().to_vec())
    };
    let three_in_one = fly(3, 1);
    assert_eq!(three_in_one, fly(1, 3));
    assert_ne!(
        three_in_one.1,
        fly(1, 1).1,
        "the further iterations change the plan"
    );
}

#[test]
fn warm_start_shifts_by_the_elapsed_time() {
    let mut mppi = controller(1);
    mppi.nominal = (0..mppi.params.horizon).map(|k| [k as f32; 4]).collect();
    mppi.planned = mppi.params.horizon;
    let grid = mppi.params.grid(0.0);
    mppi.warm_start(2.0, 2.0 + 1.5 * mppi.params.dt_s, grid, grid);
    assert!((mppi.nominal[0][0] - 1.5).abs() < 1e-5);
    assert!((mppi.nominal[3][2] - 4.5).abs() < 1e-5);
    let k = mppi.params.horizon;
    assert!(
        (mppi.nominal[k - 2][0] - 0.5 * (k - 1) as f32).abs() < 1e-4,
        "tail fades to zero"
    );
    assert!(mppi.nominal[k - 1].iter().all(|&u| u == 0.0));
}

/// Costs nothing, and expects the rates `[1, 2, 3, 4] + t` N/s at race time `t`.
struct FeedForward;

impl Objective for FeedForward {
    fn name(&self) -> &'static str {
        "feed-forward"
    }
    fn begin_step(&mut self, _: &StepContext<'_>) {}
    fn cost(&self, _: &Rollout<'_>) -> f64 {
        0.0
    }
    fn lane_costs(&self, _: &LaneRollouts<'_>) -> [f64; LANES] {
        [0.0; LANES]
    }
    fn feedforward(&self, t0_s: f64, _t1_s: f64) -> Option<Input<f32>> {
        Some(std::array::from_fn(|i| (i + 1) as f32 + t0_s as f32))
    }
}

#[test]
fn steps_without_a_plan_start_from_the_objectives_feed_forward() {
    let quad = QuadParams::default();
    let frames = Track::resolve("circle").unwrap().frames();
    // No noise and no cost: the update returns the nominal it started from.
    let params = MppiParams {
        samples: 64,
        sigma: NoiseSigma::new(0.0, 0.0),
        ..MppiParams::default()
    };
    let feasibility = Feasibility::new(FeasibilityParams::default(), &quad, frames);
    let mut mppi = Mppi::new(params, &quad, Box::new(FeedForward), feasibility).unwrap();
    let x = quad.hover_state([0.0, 0.0, 2.0], 0.0);
    let (k_len, dt) = (mppi.params.horizon, mppi.params.dt_s);
    // The rates at horizon step `k` of the step at `t0`, plus `offset` up to step `planned`.
    let expect = |mppi: &Mppi, t0: f64, offset: f64, planned: usize| {
        for (k, u) in mppi.nominal().iter().enumerate() {
            let t = t0 + k as f64 * dt;
            for (i, &v) in u.iter().enumerate() {
                let want = (i + 1) as f64 + t + if k < planned { offset } else { 0.0 };
                assert!(
                    (f64::from(v) - want).abs() < 1e-3,
                    "step {k}: {v} != {want}"
                );
            }
        }
    };
    // The first step has no plan: every horizon step comes from the feed-forward.
    mppi.step(0.5, &x).unwrap();
    expect(&mppi, 0.5, 0.0, 0);
    // A plan 2 N/s above it (the thrusts stay inside their limits), one step later: shifted,
    // and only the new last step fed forward.
    let raised: Vec<Input<f32>> = mppi.nominal().iter().map(|u| u.map(|v| v + 2.0)).collect();
    mppi.set_nominal(&raised, &vec![0.0; k_len]);
    mppi.step(0.5 + dt, &x).unwrap();
    expect(&mppi, 0.5 + dt, 2.0, k_len - 1);
}

#[test]
fn growing_steps_reach_further_and_the_warm_start_follows_them_in_time() {
    let params = MppiParams {
        horizon_per_speed_s: 0.045,
        ..MppiParams::default()
    };
    let uniform = params.grid(0.0);
    assert!(uniform.is_uniform());
    assert!((uniform.length_s() - 0.6).abs() < 1e-12);
    // At 20 m/s the horizon stretches to 0.9 s on the same 20 steps; at 40 m/s to the cap.
    let fast = params.grid(20.0);
    assert!(fast.growth > 1.0 && (fast.length_s() - 0.9).abs() < 1e-9);
    assert!((params.grid(40.0).length_s() - params.horizon_max_s).abs() < 1e-9);
    let dts = fast.dts();
    assert!((f64::from(dts[0]) - 0.03).abs() < 1e-9);
    let summed: f64 = dts.iter().map(|&d| f64::from(d)).sum();
    assert!((summed - 0.9).abs() < 1e-5, "{summed}");
    for k in [0, 7, 20] {
        assert!((fast.at(fast.start_s(k)) - k as f64).abs() < 1e-9);
    }
    // Ten steps cannot reach 1.1 s without a step over 0.1 s: they stretch only that far.
    let short = MppiParams {
        horizon: 10,
        ..params.clone()
    };
    short.validate().unwrap();
    let stretched = short.grid(40.0);
    assert!((stretched.dt(9) - MAX_DT_S).abs() < 1e-9, "{stretched:?}");
    assert!(stretched.length_s() < short.horizon_max_s);
    // A plan on the fast steps whose inputs are their start times, shifted by 0.02 s onto
    // uniform steps: each new step takes the old plan's input at the same instant.
    let mut mppi = controller(1);
    mppi.nominal = (0..20).map(|k| [fast.start_s(k) as f32; 4]).collect();
    mppi.planned = 20;
    mppi.warm_start(1.0, 1.02, fast, uniform);
    for k in 0..15 {
        let want = uniform.start_s(k) + 0.02;
        assert!(
            (f64::from(mppi.nominal[k][0]) - want).abs() < 1e-5,
            "step {k}: {:?} against {want}",
            mppi.nominal[k]
        );
    }
}

#[test]
fn rejects_invalid_parameters() {
    let quad = QuadParams::default();
    let feas = || Feasibility::new(FeasibilityParams::default(), &quad, Vec::new());
    for params in [
        MppiParams {
            samples: 0,
            ..MppiParams::default()
        },
        MppiParams {
            lambda: 0.0,
            ..MppiParams::default()
        },
        MppiParams {
            lambda: f64::NAN,
            ..MppiParams::default()
        },
        MppiParams {
            dt_s: -0.1,
            ..MppiParams::default()
        },
        MppiParams {
            iterations: 0,
            ..MppiParams::default()
        },
        MppiParams {
            iterations: 65,
            ..MppiParams::default()
        },
        // The last of 20 steps growing by 1.1 lasts 0.18 s: one RK4 step no longer resolves it.
        MppiParams {
            dt_growth: 1.1,
            ..MppiParams::default()
        },
        MppiParams {
            horizon_max_s: 0.0,
            ..MppiParams::default()
        },
        // A fixed growth beside a stretch that would set its own.
        MppiParams {
            dt_growth: 1.02,
            horizon_per_speed_s: 0.045,
            ..MppiParams::default()
        },
        MppiParams {
            sigma_decay: 0.0,
            ..MppiParams::default()
        },
    ] {
        assert!(Mppi::new(params, &quad, Box::new(ReachPoint), feas()).is_err());
    }
}

#[test]
fn samples_keep_their_layout_when_the_horizon_is_retuned() {
    // The viewer may ask for the fan between a retune and the next iteration.
    let mut mppi = controller(1);
    let x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
    mppi.step(0.0, &x).unwrap();
    let before = mppi.samples().unwrap();
    let k = mppi.params().horizon;
    let mut longer = mppi.params().clone();
    longer.horizon = k + 5;
    mppi.set_params(longer).unwrap();
    let after = mppi.samples().unwrap();
    assert_eq!(after.inputs.len(), after.costs.len() * (k + 5));
    for (m, (old, new)) in before
        .inputs
        .chunks(k)
        .zip(after.inputs.chunks(k + 5))
        .enumerate()
    {
        assert_eq!(old, &new[..k], "sample {m}: the sampled steps are kept");
        assert!(
            new[k..].iter().flatten().all(|v| v.to_bits() == 0),
            "sample {m}: unsampled steps are zero"
        );
    }
}
