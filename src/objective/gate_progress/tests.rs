//! Tests of the gate-progress objective: passes, misses, switches and the temporal rule, the
//! rewards and the time-to-go, lanes costed independently.

use super::*;
use crate::model::{P, STATE_DIM};
use crate::objective::StepGrid;
use crate::track::Gate;

/// Two gates facing +x at x = 0 and x = 4.
fn objective(params: GateProgressParams) -> GateProgress {
    let gates = [
        Gate::new([0.0, 0.0, 2.0], 1.5),
        Gate::new([4.0, 0.0, 2.0], 1.5),
    ];
    GateProgress::new(params, gates.iter().map(GateFrame::new).collect())
}

/// States at the (x, y) `points`, z = 2.
fn states_at(points: &[(f64, f64)]) -> Vec<State<f32>> {
    points
        .iter()
        .map(|&(x, y)| {
            let mut s = [0f32; STATE_DIM];
            s[P..P + 3].copy_from_slice(&[x as f32, y as f32, 2.0]);
            s
        })
        .collect()
}

/// Cost and passes of a rollout through the (x, y) `points`.
fn evaluate_at(o: &GateProgress, points: &[(f64, f64)]) -> (f64, usize) {
    let states = states_at(points);
    o.evaluate(&Rollout {
        states: &states,
        inputs: &[],
        aux: &[],
    })
}

/// Cost and passes of a rollout moving along +x through `xs` at y = `y`.
fn evaluate(o: &GateProgress, xs: &[f64], y: f64) -> (f64, usize) {
    evaluate_at(o, &xs.iter().map(|&x| (x, y)).collect::<Vec<_>>())
}

/// An objective whose previous iteration planned the path along +x through `plan_xs`
/// (steps of 0.1 s from t = 0), at the start of the next iteration on the same time grid.
fn after_plan(params: GateProgressParams, plan_xs: &[f64]) -> GateProgress {
    let mut o = objective(params);
    let x0 = [0f64; STATE_DIM];
    o.begin_step(&context(&x0, 0.0));
    let plan = states_at(&plan_xs.iter().map(|&x| (x, 0.0)).collect::<Vec<_>>());
    o.end_step(
        &context(&x0, 0.0),
        &Rollout {
            states: &plan,
            inputs: &[],
            aux: &[],
        },
    );
    o.begin_step(&context(&x0, 0.0));
    o
}

fn context(state: &State<f64>, time_s: f64) -> StepContext<'_> {
    StepContext {
        time_s,
        state,
        grid: StepGrid::uniform(0.1, 4),
    }
}

/// The paper's form, in which these tests were written: the temporal rule on, no cost-to-go
/// (it has tests of its own, and the default turns it on), 16 per metre of progress and 80 per m²
/// of crossing offset.
fn params() -> GateProgressParams {
    GateProgressParams {
        temporal_rule: TemporalRule::SameStep,
        lookahead_gates: 0,
        linear_progress_weight: 16.0,
        center_weight: 80.0,
        ..GateProgressParams::default()
    }
}

#[test]
fn passing_switches_the_target_to_the_next_gate() {
    let o = objective(params());
    let (through, passes) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5, 2.5], 0.0);
    assert_eq!(passes, 1);
    // Without the switch, moving away from gate 0 after the pass would be charged; with it,
    // the rollout keeps gaining toward gate 1, so it beats stopping short of gate 0.
    let (stopped, _) = evaluate(&o, &[-1.0, -0.5, -0.2, -0.1, -0.05], 0.0);
    assert!(through < stopped, "{through} vs {stopped}");
}

#[test]
fn passes_beside_or_backwards_do_not_switch_and_cost_a_miss() {
    let o = objective(params());
    let (beside, passes) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5], 1.5);
    assert_eq!(passes, 0);
    let (through, _) = evaluate(&o, &[-1.0, -0.5, 0.5, 1.5], 0.0);
    assert!(beside > through + 500.0);
    let (_, passes) = evaluate(&o, &[1.0, 0.5, -0.5, -1.0], 0.0);
    assert_eq!(passes, 0, "wrong way");
}

#[test]
fn central_passes_are_cheaper_than_passes_near_the_frame() {
    let o = objective(params());
    let (center, _) = evaluate(&o, &[-1.0, 0.5, 1.0], 0.0);
    let (edge, _) = evaluate(&o, &[-1.0, 0.5, 1.0], 0.7);
    assert!(center < edge);
}

#[test]
fn where_a_pass_crosses_the_opening_counts_only_through_the_pass_reward() {
    // Two rollouts from the same start to the same end, one through the centre and one
    // 0.2 m off it (inside the free radius): the handover is charged as if both went through
    // the centre, so they cost the same. Measured at the step's end, the one off-centre
    // was cheaper by about the progress weight times the offset.
    let o = objective(params());
    let (central, passes) = evaluate_at(&o, &[(-1.0, 0.0), (0.4, 0.0), (1.5, 0.0)]);
    assert_eq!(passes, 1);
    let (off_centre, passes) = evaluate_at(&o, &[(-1.0, 0.0), (0.4, 0.28), (1.5, 0.0)]);
    assert_eq!(passes, 1);
    assert!(
        (central - off_centre).abs() < 1e-3,
        "{central} vs {off_centre}"
    );
}

fn with_time_to_go() -> GateProgressParams {
    GateProgressParams {
        time_weight: 25.0,
        ..params()
    }
}

fn lanes(v: [f64; 3]) -> LanePoint {
    splat_point(DVec3::from_array(v))
}

#[test]
fn a_point_mass_reaches_its_target_in_the_least_time() {
    let o = objective(with_time_to_go());
    let a = o.params.time_accel_m_s2;
    let reach = |d: [f64; 3], v: [f64; 3]| f64::from(o.reach(&lanes(d), &lanes(v)).0.lane(0));
    // 10 m out on a line, at speed s toward the target or away from it: accelerating
    // straight at it, |L ∓ s t| = a t² / 2. Slow approaches too, whose unaccelerated
    // closest approach lies far beyond the root.
    for s in [0.0, 0.01, 0.1, 0.3, 1.0, 10.0, 30.0] {
        let toward = (-s + (s * s + 2.0 * a * 10.0).sqrt()) / a;
        let away = (s + (s * s + 2.0 * a * 10.0).sqrt()) / a;
        let got = reach([-10.0, 0.0, 0.0], [s, 0.0, 0.0]);
        assert!(
            (got / toward - 1.0).abs() < 1e-3,
            "toward at {s}: {got} against {toward}"
        );
        let got = reach([-10.0, 0.0, 0.0], [-s, 0.0, 0.0]);
        assert!(
            (got / away - 1.0).abs() < 1e-3,
            "away at {s}: {got} against {away}"
        );
    }
    // Fast and close, straight at it: the root before the path overshoots, not after.
    for (l, s) in [(1.0, 30.0), (0.5, 25.0), (0.25, 15.0)] {
        let expected = (-s + (s * s + 2.0 * a * l).sqrt()) / a;
        let got = reach([-l, 0.0, 0.0], [s, 0.0, 0.0]);
        assert!(
            (got / expected - 1.0).abs() < 1e-3,
            "{l} m at {s}: {got} against {expected}"
        );
    }
    // Already there; and a fast path past the target, whose reachable window opens after
    // the closest approach, changes smoothly with its miss distance.
    assert!(reach([0.0; 3], [5.0, 0.0, 0.0]).abs() < 1e-9);
    let past = |m| reach([-10.0, m, 0.0], [40.0, 0.0, 0.0]);
    assert!(
        (past(1.87) - past(1.88)).abs() < 0.01,
        "{} {}",
        past(1.87),
        past(1.88)
    );
    // Too far for the trial times: their last, 4.05 s, toward or not.
    let slow = objective(GateProgressParams {
        time_accel_m_s2: 1.0,
        ..with_time_to_go()
    });
    for v in [[0.0; 3], [1.0, 0.0, 0.0]] {
        let t = f64::from(slow.reach(&lanes([-20.0, 0.0, 0.0]), &lanes(v)).0.lane(0));
        assert!((t - 4.05).abs() < 1e-6, "{t}");
    }
}

#[test]
fn the_time_to_go_is_a_point_mass_accelerating_at_the_gate() {
    let o = objective(with_time_to_go());
    let a = o.params.time_accel_m_s2;
    let time = |p: [f64; 3], v: [f64; 3]| {
        f64::from(
            o.time_to_go(&o.lane_frames[1], &lanes(p), &lanes(v))
                .lane(0),
        )
    };
    // From rest on the axis, 3 m in front (first to the aim point 1 m in front, then on):
    // one constant acceleration, √(2d/a); from 0.5 m, the same.
    let from_rest = time([1.0, 0.0, 2.0], [0.0; 3]);
    assert!(
        (from_rest / (2.0 * 3.0 / a).sqrt() - 1.0).abs() < 1e-3,
        "{from_rest}"
    );
    let near = time([3.5, 0.0, 2.0], [0.0; 3]);
    assert!((near / (2.0 * 0.5 / a).sqrt() - 1.0).abs() < 1e-3, "{near}");
    // Moving toward the gate is sooner than at rest, moving away or across later, and
    // coming in from the side later than from the front at the same distance.
    let toward = time([1.0, 0.0, 2.0], [10.0, 0.0, 0.0]);
    let away = time([1.0, 0.0, 2.0], [-10.0, 0.0, 0.0]);
    let across = time([1.0, 0.0, 2.0], [0.0, 10.0, 0.0]);
    assert!(
        toward < from_rest && from_rest < across.min(away),
        "{toward} {from_rest} {across} {away}"
    );
    let side = time([1.88, 2.12, 2.0], [0.0; 3]);
    assert!(side > from_rest, "{side} {from_rest}");
    // No step where the aim point stops at the state's own distance in front.
    let outside = time([2.999, 2.0, 2.0], [0.0; 3]);
    let inside = time([3.001, 2.0, 2.0], [0.0; 3]);
    assert!((outside - inside).abs() < 0.01, "{outside} {inside}");
}

#[test]
fn the_time_to_go_charges_a_rollout_for_leaving_a_gate_the_wrong_way() {
    // Through gate 0 and on to x = 1: heading on to gate 1 (at x = 4), or sideways.
    let ending = |o: &GateProgress, velocity: [f32; 3]| {
        let mut states = states_at(&[(-1.0, 0.0), (0.0, 0.0), (1.0, 0.0)]);
        states[2][V..V + 3].copy_from_slice(&velocity);
        o.evaluate(&Rollout {
            states: &states,
            inputs: &[],
            aux: &[],
        })
    };
    let off = objective(params());
    assert_eq!(
        ending(&off, [10.0, 0.0, 0.0]),
        ending(&off, [0.0, 10.0, 0.0])
    );
    let on = objective(with_time_to_go());
    let (on_course, passes) = ending(&on, [10.0, 0.0, 0.0]);
    let (sideways, _) = ending(&on, [0.0, 10.0, 0.0]);
    assert_eq!(passes, 1);
    assert!(sideways > on_course + 1.0, "{sideways} {on_course}");
    // The switch costs what it did without the term, less the next gate's time-to-go from
    // a pass through the centre at the handover speed.
    let centre = lanes(on.frames[0].center.to_array());
    let through = lanes((on.frames[0].normal * on.params.time_handover_speed_m_s).to_array());
    let time = on.time_to_go(&on.lane_frames[1], &centre, &through).lane(0);
    let share = -on.params.time_weight * f64::from(time);
    assert!(share < -1.0, "{share}");
    assert!((on.handovers[0] - off.handovers[0] - share).abs() < 1e-9);
}

#[test]
fn the_handover_is_the_way_around_the_frame_from_just_behind_the_centre() {
    for detour_behind in [true, false] {
        let o = objective(GateProgressParams {
            detour_behind,
            ..params()
        });
        let (gate, next) = (&o.frames[0], &o.lane_frames[1]);
        let behind = splat_point(gate.center + gate.normal * 1e-4);
        let expected = f64::from(o.potential(&o.lane_frames[0], &behind).lane(0))
            - f64::from(o.potential(next, &splat_point(gate.center)).lane(0));
        // 0.1 mm behind is worth 1.6e-3 of straight progress (the weight is 16 per metre).
        assert!(
            (o.handovers[0] - expected).abs() < 2e-3,
            "detour {detour_behind}: {} vs {expected}",
            o.handovers[0]
        );
    }
}

#[test]
fn passes_within_the_free_radius_earn_the_same_reward() {
    let free = params();
    let (r, w) = (free.center_free_radius_m, free.center_weight);
    let quadratic = objective(GateProgressParams {
        center_free_radius_m: 0.0,
        ..free.clone()
    });
    let free = objective(free);
    // The same paths, costed with and without the free radius: within it a pass is charged
    // as if it were at the radius; beyond it nothing changes.
    for y in [0.0, 0.1, 0.25, 0.4, 0.6] {
        let path = [-1.0, 0.5, 1.0];
        let difference = evaluate(&free, &path, y).0 - evaluate(&quadratic, &path, y).0;
        let expected = w * (y.max(r).powi(2) - y * y);
        assert!(
            (difference - expected).abs() < 1e-4 * w,
            "offset {y}: {difference} vs {expected}"
        );
    }
}

#[test]
fn temporal_rule_registers_only_passes_the_previous_plan_had_not_made() {
    let rule_off = GateProgressParams {
        temporal_rule: TemporalRule::Off,
        ..params()
    };
    // The previous plan crossed gate 0 by its step 1; a rollout crossing only at step 3 is
    // later than the plan, when the plan was already behind the gate: not registered.
    let crossed_early = [-0.5, 0.5, 1.0, 1.5, 2.0];
    let late = [-2.0, -1.5, -1.0, 0.5, 1.0];
    let o = after_plan(params(), &crossed_early);
    assert_eq!(evaluate(&o, &late, 0.0).1, 0);
    // Against a plan that crosses only at step 4, a rollout arriving behind the gate at
    // step 2 (the plan still in front then) registers.
    let o = after_plan(params(), &[-2.0, -1.5, -1.0, -0.5, 0.5]);
    assert_eq!(evaluate(&o, &[-0.8, -0.2, 0.5, 1.0, 1.5], 0.0).1, 1);
    // Without the rule every geometric pass registers.
    assert_eq!(
        evaluate(&after_plan(rule_off, &crossed_early), &late, 0.0).1,
        1
    );
}

#[test]
fn the_real_pass_advances_the_target() {
    let mut o = objective(params());
    let mut x = [0f64; STATE_DIM];
    x[P..P + 3].copy_from_slice(&[-0.1, 0.0, 2.0]);
    o.begin_step(&context(&x, 0.0));
    assert_eq!(o.target_gate(), Some(0));
    x[P] = 0.1;
    o.begin_step(&context(&x, 0.02));
    assert_eq!(o.target_gate(), Some(1));
}

#[test]
fn lanes_are_costed_independently_of_each_other() {
    // Eight different rollouts side by side (repeated across wider lanes): through gate 0
    // at different steps (so the lanes fly to different targets), beside it, backwards,
    // short of it, behind it.
    let o = objective(params());
    let paths: [Vec<(f64, f64)>; LANES] = std::array::from_fn(|l| {
        let y = [0.0, 0.2, 1.5, 0.0, -0.4, 0.0, 0.3, 2.5][l % 8];
        let step = [0.5, 0.9, 0.5, -0.5, 0.3, 0.05, 1.2, 0.7][l % 8];
        let x0 = [-1.0, -2.5, -1.0, 1.0, -0.8, -0.3, 0.3, -1.2][l % 8];
        (0..6).map(|k| (x0 + step * f64::from(k), y)).collect()
    });
    let states: Vec<Vec<State<f32>>> = paths.iter().map(|p| states_at(p)).collect();
    let packed = PackedRollouts::pack(&std::array::from_fn(|l| Rollout {
        states: &states[l],
        inputs: &[],
        aux: &[],
    }));
    let (costs, passes) = o.evaluate_lanes(packed.view().states);
    let mut targets = std::collections::BTreeSet::new();
    for l in 0..LANES {
        let (cost, passed) = evaluate_at(&o, &paths[l]);
        assert_eq!(passes[l], passed, "lane {l}");
        assert!(
            (costs[l] - cost).abs() <= 1e-9 * cost.abs().max(1.0),
            "lane {l}: {} vs {cost}",
            costs[l]
        );
        targets.insert(passed);
    }
    assert!(targets.len() > 1, "the lanes fly to different targets");
}

#[test]
fn behind_the_gate_progress_leads_around_the_frame() {
    let o = objective(params());
    // Just behind gate 0 (x = 0.3): moving further behind toward its centre line is not
    // progress; moving out sideways beyond the frame is.
    let (toward_center, _) = evaluate(&o, &[0.3, 0.2], 0.3);
    let (sideways, _) = evaluate_at(&o, &[(0.3, 0.3), (0.3, 0.9)]);
    assert!(
        sideways < 0.0 && sideways < toward_center,
        "{sideways} {toward_center}"
    );
}

#[test]
fn the_cost_to_go_is_continuous_through_a_gate_and_charges_a_wrong_heading() {
    let track = crate::track::Track::resolve("circle").unwrap();
    let o = GateProgress::new(
        GateProgressParams {
            lookahead_gates: 2,
            cost_to_go_weight: 1.0,
            ..params()
        },
        track.frames(),
    );
    let (gate, n) = (track.frames()[0].center, track.frames()[0].normal);
    let v = o.plan.as_ref().expect("the cost-to-go is on").velocities[0];
    let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let along = v[0] * n.x + v[1] * n.y + v[2] * n.z;
    assert!(
        along > 0.9 * speed && speed > 5.0,
        "gate 0 is crossed forward: {v:?}"
    );
    let splat = |x: [f64; 3]| x.map(|c| Lanes::splat(c as f32));
    let at = |s: f64, ahead: usize, v: [f64; 3]| {
        let p = gate + s * n;
        f64::from(
            o.cost_to_go(&[ahead; LANES], &splat(p.to_array()), &splat(v))
                .lane(0),
        )
    };
    // Just in front of gate 0 (its target gate 0) and just behind it (target gate 1), at the
    // planned velocity: the switch of target neither rewards nor charges, only the 0.1 m flown.
    let (before, behind) = (at(-0.05, 0, v), at(0.05, 1, v));
    assert!(
        (before - behind - 0.1 / speed).abs() < 0.03,
        "{before} vs {behind} at {speed} m/s"
    );
    // Further from the gate costs more; heading away from it costs the turn back.
    assert!(at(-1.0, 0, v) > before + 0.5 / speed);
    let away = v.map(|c| -c);
    assert!(
        at(-1.0, 0, away) > at(-1.0, 0, v) + 0.3,
        "{} vs {}",
        at(-1.0, 0, away),
        at(-1.0, 0, v)
    );
}

#[test]
fn a_racing_line_chosen_at_a_lower_thrust_share_crosses_the_gates_slower() {
    let track = crate::track::Track::resolve("figure8").unwrap();
    let line = |share: f64| {
        let params = GateProgressParams {
            racing_line_thrust_share: share,
            ..GateProgressParams::default()
        };
        let o = GateProgress::new(params, track.frames());
        o.plan.expect("the cost-to-go is on by default")
    };
    let (full, share) = (line(1.0), line(0.5));
    let speed = |plan: &GatePlan| {
        let v = &plan.velocities;
        v.iter()
            .map(|v| v.iter().map(|c| c * c).sum::<f64>().sqrt())
            .sum::<f64>()
            / v.len() as f64
    };
    assert!(
        speed(&share) < 0.9 * speed(&full),
        "mean gate speed {} at half the thrust, {} at all of it",
        speed(&share),
        speed(&full)
    );
    // Both are timed at the full acceleration, at which the full line is the quicker: it is
    // that acceleration's own optimum.
    assert_eq!(share.accel, full.accel);
    assert!(
        full.lap_s() <= share.lap_s(),
        "{} > {}",
        full.lap_s(),
        share.lap_s()
    );
}

#[test]
fn a_finished_race_charges_nothing_after_its_last_gate_and_rewards_finishing_early() {
    // A race of two passes, the first flown: gate 1 (x = 4) is the finish. Steps of 0.1 s.
    let race = |finish: bool| {
        let o = objective(GateProgressParams::default());
        let mut o = if finish { o.with_finish(2) } else { o };
        o = o.with_passed(1);
        o.begin_step(&context(&[0f64; STATE_DIM], 0.0));
        o
    };
    let (ended, endless) = (race(true), race(false));
    // Through the finish at the same moment, then on at speed or dawdling: alike once the race
    // is over, not in a race without end (which heads for the next lap's gates).
    let on = [3.0, 4.5, 6.0, 7.5, 9.0];
    let dawdling = [3.0, 4.5, 4.6, 4.7, 4.8];
    let (a, b) = (evaluate(&ended, &on, 0.0), evaluate(&ended, &dawdling, 0.0));
    assert_eq!((a.1, b.1), (1, 1), "both pass the finish");
    assert!((a.0 - b.0).abs() < 1e-3, "{} vs {}", a.0, b.0);
    let (c, d) = (
        evaluate(&endless, &on, 0.0),
        evaluate(&endless, &dawdling, 0.0),
    );
    assert!((c.0 - d.0).abs() > 1.0, "{} vs {}", c.0, d.0);
    // Crossing later costs the cost-to-go's weight per second of the delay: 2/3 of the first
    // step in (at 0.067 s) against half of the second (at 0.15 s).
    let later = evaluate(&ended, &[3.0, 3.5, 4.5, 6.0, 7.5], 0.0);
    let delay = 0.15 - 0.1 * 2.0 / 3.0;
    let weight = GateProgressParams::default().cost_to_go_weight;
    assert!(
        (later.0 - a.0 - weight * delay).abs() < 0.05,
        "{} − {} against {}",
        later.0,
        a.0,
        weight * delay
    );
}
