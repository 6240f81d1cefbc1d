//! The NMPC's pieces: exact Jacobians of the RK4 step.

use super::*;
use crate::model::{T, rk4};

#[test]
fn the_linearisation_matches_finite_differences() {
    let quad = QuadParams::default();
    let model = Model::new(&quad, 0.03);
    let mut x = quad.hover_state([1.0, -2.0, 3.0], 0.4);
    x[3] = 4.0;
    x[W_TEST] = 2.0;
    x[T] = 3.0;
    let u = [5.0, -3.0, 1.0, 0.5];
    let (next, a, b) = quad_linearization(&model.dual, &x, &u, 0.03);
    let plain = rk4(&model.plain, &x, &u, 0.03);
    let h = 1e-6;
    for i in 0..STATE_DIM {
        assert!((next[i] - plain[i]).abs() < 1e-12);
    }
    for j in 0..STATE_DIM + INPUT_DIM {
        let (mut xp, mut up) = (x, u);
        let (mut xm, mut um) = (x, u);
        if j < STATE_DIM {
            xp[j] += h;
            xm[j] -= h;
        } else {
            up[j - STATE_DIM] += h;
            um[j - STATE_DIM] -= h;
        }
        let fp = rk4(&model.plain, &xp, &up, 0.03);
        let fm = rk4(&model.plain, &xm, &um, 0.03);
        for i in 0..STATE_DIM {
            let fd = (fp[i] - fm[i]) / (2.0 * h);
            let exact = if j < STATE_DIM {
                a[i][j]
            } else {
                b[i][j - STATE_DIM]
            };
            assert!((fd - exact).abs() < 1e-6, "∂x{i}/∂z{j}: {exact} vs {fd}");
        }
    }
}

const W_TEST: usize = crate::model::W;

#[test]
fn the_solver_weights_switch_both_ways_and_leave_the_other_weights() {
    use crate::controller::SolverKind;
    let own = ObjectiveParams::default();
    let mut params = own.clone();
    params.contouring.lag = 33.0;
    let weights = |p: &ObjectiveParams| [p.contouring.contour].map(f64::to_bits);
    set_solver_weights(&mut params, SolverKind::Ocp);
    assert_eq!(
        weights(&params),
        [CONTOURING_CONTOUR_WEIGHT].map(f64::to_bits)
    );
    assert_ne!(
        weights(&params),
        weights(&own),
        "the OCP has weights of its own"
    );
    set_solver_weights(&mut params, SolverKind::Mppi);
    assert_eq!(weights(&params), weights(&own));
    assert_eq!(params.contouring.lag.to_bits(), 33.0f64.to_bits());
}
