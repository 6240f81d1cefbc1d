//! Physical checks of the model: each fails if a sign, a factor or the integrator is wrong.

use super::*;

fn simulate(p: &QuadParams, mut x: State<f64>, u: Input<f64>, h: f64, steps: usize) -> State<f64> {
    let c = p.constants::<f64>();
    for _ in 0..steps {
        x = rk4_step(&c, &x, &u, h).0;
    }
    x
}

#[test]
fn hover_is_an_equilibrium() {
    let p = QuadParams::default();
    let x0 = p.hover_state([1.0, 2.0, 3.0], 0.7);
    let x = simulate(&p, x0, [0.0; 4], 0.001, 5000);
    for i in 0..STATE_DIM {
        assert!(
            (x[i] - x0[i]).abs() < 1e-9,
            "component {i} drifted: {} -> {}",
            x0[i],
            x[i]
        );
    }
}

#[test]
fn zero_thrust_is_free_fall() {
    let p = QuadParams::default();
    let mut x0 = p.hover_state([0.0, 0.0, 10.0], 0.0);
    x0[T..T + 4].fill(0.0);
    let x = simulate(&p, x0, [0.0; 4], 0.001, 1000);
    // z = z0 − g t²/2 after one second; RK4 is exact for this polynomial.
    assert!((x[P + 2] - (10.0 - GRAVITY / 2.0)).abs() < 1e-9);
    assert!((x[V + 2] + GRAVITY).abs() < 1e-9);
    assert!(x[P].abs() < 1e-12 && x[P + 1].abs() < 1e-12);
}

#[test]
fn each_rotor_torques_with_the_papers_signs() {
    let p = QuadParams::default();
    let c = p.constants::<f64>();
    // (roll, pitch, yaw) signs for rotors 1..4 from eq. 2.
    let expected = [
        [1.0, -1.0, 1.0],
        [1.0, 1.0, -1.0],
        [-1.0, 1.0, 1.0],
        [-1.0, -1.0, -1.0],
    ];
    let arm = 0.15 / 2f64.sqrt();
    let moment = [arm, arm, 0.05];
    for (rotor, signs) in expected.iter().enumerate() {
        // At rest one newton more on one rotor: the angular acceleration is J⁻¹ τ.
        let mut x = p.hover_state([0.0; 3], 0.0);
        x[T + rotor] += 1.0;
        let dx = derivative(&c, &x, &[0.0; 4]);
        for axis in 0..3 {
            let torque = dx[W + axis] * p.inertia[axis];
            assert!(
                (torque - signs[axis] * moment[axis]).abs() < 1e-12,
                "rotor {} axis {axis}: {torque}",
                rotor + 1
            );
        }
    }
}

#[test]
fn spinning_body_feels_the_gyroscopic_torque() {
    // Equal thrusts (no torque) and a body rate about all three axes: ω̇ = −J⁻¹ (ω × J ω).
    let p = QuadParams::default();
    let c = p.constants::<f64>();
    let mut x = p.hover_state([0.0; 3], 0.0);
    let w = [1.5, -2.0, 3.0];
    x[W..W + 3].copy_from_slice(&w);
    let j = p.inertia;
    let jw = [j[0] * w[0], j[1] * w[1], j[2] * w[2]];
    let cross = [
        w[1] * jw[2] - w[2] * jw[1],
        w[2] * jw[0] - w[0] * jw[2],
        w[0] * jw[1] - w[1] * jw[0],
    ];
    let dx = derivative(&c, &x, &[0.0; 4]);
    for axis in 0..3 {
        let expected = -cross[axis] / j[axis];
        assert!(
            (dx[W + axis] - expected).abs() < 1e-9,
            "axis {axis}: {} vs {expected}",
            dx[W + axis]
        );
    }
    assert!(dx[W + 2].abs() < 1e-12, "J_x = J_y: no yaw coupling");
    assert!(dx[W].abs() > 1.0, "the roll and pitch coupling is not zero");
}

#[test]
fn quaternion_stays_unit_while_tumbling() {
    let p = QuadParams::default();
    let mut x = p.hover_state([0.0, 0.0, 50.0], 0.3);
    // Balanced thrusts: the gyroscopic term alone keeps the rates moving.
    x[W..W + 3].copy_from_slice(&[7.0, -4.0, 2.5]);
    x[T..T + 4].fill(3.0);
    let x = simulate(&p, x, [0.0; 4], 0.001, 3000);
    let n: f64 = x[Q..Q + 4].iter().map(|v| v * v).sum();
    assert!((n - 1.0).abs() < 1e-12, "|q|² = {n}");
    assert!(x.iter().all(|v| v.is_finite()));
}

#[test]
fn thrusts_stay_within_bounds_and_effective_input_reports_saturation() {
    let p = QuadParams::default();
    let c = p.constants::<f64>();
    let x = p.hover_state([0.0; 3], 0.0);
    let (_, u_eff) = rk4_step(&c, &x, &[1000.0, -1000.0, 10.0, 0.0], 0.01);
    assert!(
        (u_eff[0] - p.thrust_rate_max_n_per_s).abs() < 1e-9,
        "rate limit"
    );
    assert!(
        (u_eff[1] + p.thrust_rate_max_n_per_s).abs() < 1e-9,
        "rate limit"
    );
    let (next, u_eff) = rk4_step(&c, &x, &[50.0, -50.0, 10.0, 0.0], 0.1);
    assert!(
        (next[T] - p.thrust_max_n).abs() < 1e-12,
        "upper thrust bound"
    );
    assert!(
        (next[T + 1] - p.thrust_min_n).abs() < 1e-12,
        "lower thrust bound"
    );
    assert!((u_eff[1] - (p.thrust_min_n - x[T + 1]) / 0.1).abs() < 1e-9);
    assert!((next[T + 2] - (x[T + 2] + 1.0)).abs() < 1e-12);
}

#[test]
fn positive_collective_climbs_and_yawed_tilt_moves_sideways() {
    let p = QuadParams::default();
    let mut x = p.hover_state([0.0; 3], std::f64::consts::FRAC_PI_2);
    // Pitch the body forward (about body y) a little: thrust tilts toward body +x = world +y.
    let a = 0.1_f64;
    let yaw = [x[Q], 0.0, 0.0, x[Q + 3]];
    let pitch = [(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0];
    // q = yaw ⊗ pitch
    x[Q] = yaw[0] * pitch[0] - yaw[3] * pitch[3];
    x[Q + 1] = -yaw[3] * pitch[2];
    x[Q + 2] = yaw[0] * pitch[2];
    x[Q + 3] = yaw[3] * pitch[0];
    let c = p.constants::<f64>();
    let dx = derivative(&c, &x, &[0.0; 4]);
    assert!(
        dx[V + 1] > 0.5 && dx[V].abs() < 1e-9,
        "acc {:?}",
        &dx[V..V + 3]
    );
}

#[test]
fn lanes_match_scalar_f32() {
    let p = QuadParams::default();
    let cs = p.constants::<f32>();
    let cl = p.constants::<Lanes>();
    let mut xs = [[0f32; STATE_DIM]; LANES];
    let mut us = [[0f32; INPUT_DIM]; LANES];
    for l in 0..LANES {
        let base = p.hover_state([l as f64, 0.5, 2.0], 0.1 * l as f64);
        xs[l] = base.map(|v| v as f32);
        xs[l][W] = 0.3 * l as f32;
        us[l] = [l as f32, -2.0, 5.0, 0.5];
    }
    let xl: State<Lanes> =
        std::array::from_fn(|i| Lanes::from_array(std::array::from_fn(|l| xs[l][i])));
    let ul: Input<Lanes> =
        std::array::from_fn(|i| Lanes::from_array(std::array::from_fn(|l| us[l][i])));
    let (nl, _) = rk4_step(&cl, &xl, &ul, Lanes::splat(0.03));
    for l in 0..LANES {
        let (ns, _) = rk4_step(&cs, &xs[l], &us[l], 0.03);
        for i in 0..STATE_DIM {
            assert_eq!(
                ns[i].to_bits(),
                nl[i].to_array()[l].to_bits(),
                "lane {l} component {i}"
            );
        }
    }
}

#[test]
fn drag_opposes_velocity() {
    let p = QuadParams {
        drag: [0.5, 0.5, 0.2],
        ..QuadParams::default()
    };
    let c = p.constants::<f64>();
    let mut x = p.hover_state([0.0; 3], 0.4);
    x[V..V + 3].copy_from_slice(&[3.0, -2.0, 0.0]);
    let dx = derivative(&c, &x, &[0.0; 4]);
    assert!((dx[V] + 1.5).abs() < 1e-12 && (dx[V + 1] - 1.0).abs() < 1e-12);
}
