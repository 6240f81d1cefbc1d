//! The gradient-based baseline the paper compares MPPI with (its "Opt." columns, acados
//! SQP-RTI): a nonlinear MPC on the shared model, multiple shooting over the same horizon `K`
//! and step `Δt` as MPPI, Gauss–Newton Hessian of the same tracking and contouring costs, exact
//! Jacobians of the RK4 step from dual numbers, and the limits as hard bounds. Real-time
//! iteration: each control step linearises once around the previous solution shifted in time
//! and solves one structured QP ([`qp`]).
//!
//! A [`Formulation`] says what is optimised (states, costs, bounds); [`Nmpc`] runs any of them.
//! The gate-progress objective has none: its cost counts gate passes, which has no useful
//! gradient, and that is the paper's point.

mod contouring;
pub mod qp;
mod tracking;

pub use contouring::ContouringOcp;
pub use tracking::TrackingOcp;

use std::sync::Arc;
use std::time::Instant;

use crate::controller::{ControlError, Controller, Diagnostics};
use crate::model::{
    Constants, Dual, INPUT_DIM, Input, QuadParams, STATE_DIM, State, jacobian, position_of, rk4,
};
use crate::objective::{ContouringParams, FeasibilityParams, ObjectiveKind, ObjectiveParams};
use crate::reference::Trajectory;
use qp::{Mat, OcpQp, QpSettings, QpStatus};

/// The OCP's default contouring weight per m² of contour error (MPPI's is 200): a local
/// optimiser with a 0.6 s horizon follows the progress reward's gradient all the way, and at 200
/// its Split-S run hit the ground; at 400 it flies the three tracks at 1.00–1.02 of the
/// reference time (measured; the paper, too, tuned each solver's weights).
pub const CONTOURING_CONTOUR_WEIGHT: f64 = 400.0;

/// The objectives' weights a solver starts from (`fly` without `--q-contour`): the objectives'
/// own defaults, which are MPPI's, with the OCP's in [`set_solver_weights`].
#[must_use]
pub fn default_objective_params(solver: crate::controller::SolverKind) -> ObjectiveParams {
    let mut params = ObjectiveParams::default();
    set_solver_weights(&mut params, solver);
    params
}

/// Sets the weight whose default differs between the solvers, the contour weight, to
/// `solver`'s, keeping the rest (the viewer's solver menu): MPPI's is the objective's own
/// default, the OCP's [`CONTOURING_CONTOUR_WEIGHT`].
pub fn set_solver_weights(params: &mut ObjectiveParams, solver: crate::controller::SolverKind) {
    params.contouring.contour = match solver {
        crate::controller::SolverKind::Mppi => ContouringParams::default().contour,
        crate::controller::SolverKind::Ocp => CONTOURING_CONTOUR_WEIGHT,
    };
}

/// Horizon, step and QP settings of the NMPC.
#[derive(Clone, Copy, Debug)]
pub struct OcpSettings {
    /// Prediction steps `K`.
    pub horizon: usize,
    /// Prediction step `Δt`, s.
    pub dt_s: f64,
    /// The interior-point solver's settings.
    pub qp: QpSettings,
}

impl Default for OcpSettings {
    fn default() -> Self {
        Self {
            horizon: 20,
            dt_s: 0.03,
            // Control needs a good step, not 1e-11 complementarity: looser than the solver's
            // defaults (which the clarabel cross-check uses), as acados runs HPIPM.
            qp: QpSettings {
                max_iterations: 30,
                tol_complementarity: 1e-5,
                tol_residual: 1e-5,
            },
        }
    }
}

/// The ground cost MPPI's feasibility term charges (`w (margin − z)²` below the margin), and its
/// Gauss–Newton model, added to a state's Hessian and gradient. A cost, not a hard bound: near
/// the ground a linearised height bound can leave the QP without a solution.
fn ground_cost<const NX: usize>(
    x: &[f64; NX],
    hess: &mut Mat<NX, NX>,
    grad: &mut [f64; NX],
) -> f64 {
    let params = FeasibilityParams::default();
    let z = crate::model::P + 2;
    let below = params.ground_margin_m - x[z];
    if below <= 0.0 {
        return 0.0;
    }
    hess[z][z] += 2.0 * params.ground_weight;
    grad[z] -= 2.0 * params.ground_weight * below;
    params.ground_weight * below * below
}

/// Box bounds of an augmented state and input (`±∞` where absent).
#[derive(Clone, Copy, Debug)]
pub struct Bounds<const NX: usize, const NU: usize> {
    /// Lowest state.
    pub x_lo: [f64; NX],
    /// Highest state.
    pub x_hi: [f64; NX],
    /// Lowest input.
    pub u_lo: [f64; NU],
    /// Highest input.
    pub u_hi: [f64; NU],
}

impl<const NX: usize, const NU: usize> Bounds<NX, NU> {
    /// The quadrotor's limits: thrusts and body rates on the state, thrust rates on the input;
    /// the formulation's extra components unbounded.
    fn of_quad(quad: &QuadParams) -> Self {
        use crate::model::{T, W};
        let mut b = Self {
            x_lo: [f64::NEG_INFINITY; NX],
            x_hi: [f64::INFINITY; NX],
            u_lo: [f64::NEG_INFINITY; NU],
            u_hi: [f64::INFINITY; NU],
        };
        for i in 0..4 {
            b.x_lo[T + i] = quad.thrust_min_n;
            b.x_hi[T + i] = quad.thrust_max_n;
            b.u_lo[i] = -quad.thrust_rate_max_n_per_s;
            b.u_hi[i] = quad.thrust_rate_max_n_per_s;
        }
        for i in 0..3 {
            b.x_lo[W + i] = -quad.body_rate_max_rad_s;
            b.x_hi[W + i] = quad.body_rate_max_rad_s;
        }
        b
    }
}

/// What the NMPC optimises: the augmented state (the quadrotor's 17 components first), its
/// dynamics, the Gauss–Newton model of the cost, and the bounds.
pub trait Formulation<const NX: usize, const NU: usize>: Send {
    /// The objective's name in reports (`tracking`, `contouring`).
    fn name(&self) -> &'static str;

    /// Prepares a control step at `time_s` (reference samples, path progress) and returns the
    /// augmented initial state for the measured `state`.
    fn begin_step(&mut self, time_s: f64, state: &State<f64>) -> [f64; NX];

    /// The augmented state one step `Δt` after `x` under input `u`.
    fn step(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX];

    /// [`Formulation::step`] with its Jacobians `A = ∂/∂x`, `B = ∂/∂u`.
    fn linearize(&self, x: &[f64; NX], u: &[f64; NU]) -> ([f64; NX], Mat<NX, NX>, Mat<NX, NU>);

    /// The cost of predicted state `k` (`1..=K`; `K` is the terminal one) and its Gauss–Newton
    /// model around `x`: adds the Hessian to `hess` and the gradient to `grad`.
    fn state_cost(
        &self,
        k: usize,
        x: &[f64; NX],
        hess: &mut Mat<NX, NX>,
        grad: &mut [f64; NX],
    ) -> f64;

    /// The cost of an input and its quadratic model, added to `hess` and `grad`.
    fn input_cost(&self, u: &[f64; NU], hess: &mut Mat<NU, NU>, grad: &mut [f64; NU]) -> f64;

    /// The limits, the same at every stage.
    fn bounds(&self) -> &Bounds<NX, NU>;
}

/// The quadrotor's RK4 step and its exact Jacobians at `(x, u)`, by one forward pass on dual
/// numbers over the 21 inputs of the step.
fn quad_linearization(
    c: &Constants<Dual<f64, 21>>,
    x: &State<f64>,
    u: &Input<f64>,
    h: f64,
) -> (
    State<f64>,
    Mat<STATE_DIM, STATE_DIM>,
    Mat<STATE_DIM, INPUT_DIM>,
) {
    let z: [f64; 21] = std::array::from_fn(|i| {
        if i < STATE_DIM {
            x[i]
        } else {
            u[i - STATE_DIM]
        }
    });
    let (next, jac) = jacobian(
        |v: &[Dual<f64, 21>; 21]| {
            let x: State<Dual<f64, 21>> = std::array::from_fn(|i| v[i]);
            let u: Input<Dual<f64, 21>> = std::array::from_fn(|i| v[STATE_DIM + i]);
            rk4(c, &x, &u, Dual::constant(h))
        },
        &z,
    );
    let a = jac.map(|row| std::array::from_fn(|j| row[j]));
    let b = jac.map(|row| std::array::from_fn(|j| row[STATE_DIM + j]));
    (next, a, b)
}

/// The model in the two scalar types a formulation needs: plain, and dual for the Jacobians.
#[derive(Clone, Copy, Debug)]
struct Model {
    plain: Constants<f64>,
    dual: Constants<Dual<f64, 21>>,
    dt: f64,
}

impl Model {
    fn new(quad: &QuadParams, dt: f64) -> Self {
        Self {
            plain: quad.constants(),
            dual: quad.constants(),
            dt,
        }
    }
}

/// The SQP-RTI controller over a formulation.
pub struct Nmpc<F, const NX: usize, const NU: usize> {
    formulation: F,
    settings: OcpSettings,
    /// The last solution: states `0..=K` and inputs `0..K` from `planned_at`.
    x: Vec<[f64; NX]>,
    u: Vec<[f64; NU]>,
    /// Time of the last solution's first state; `None` before the first step.
    planned_at: Option<f64>,
    diagnostics: Diagnostics,
}

impl<F: Formulation<NX, NU>, const NX: usize, const NU: usize> Nmpc<F, NX, NU> {
    /// An NMPC over `formulation`.
    #[must_use]
    pub fn new(formulation: F, settings: OcpSettings) -> Self {
        Self {
            formulation,
            settings,
            x: Vec::new(),
            u: Vec::new(),
            planned_at: None,
            diagnostics: Diagnostics::default(),
        }
    }

    /// The linearisation point for a step at `time_s` from `x0`: the last solution shifted by the
    /// time since it was made (any number of steps, interpolated, extended by holding its last
    /// input), or at the first step a rollout of zero inputs.
    fn warm_start(&mut self, time_s: f64, x0: [f64; NX]) {
        let k_max = self.settings.horizon;
        let Some(planned_at) = self.planned_at else {
            self.u = vec![[0.0; NU]; k_max];
            self.x = vec![x0];
            for k in 0..k_max {
                let next = self.formulation.step(&self.x[k], &self.u[k]);
                self.x.push(next);
            }
            return;
        };
        // The plan extended beyond its horizon by holding its last input, far enough for the
        // shift (a control period may exceed Δt), then read `shift` steps later, interpolated.
        let shift = ((time_s - planned_at) / self.settings.dt_s).max(0.0);
        let whole = shift.floor() as usize;
        let fraction = shift - whole as f64;
        let mut x = std::mem::take(&mut self.x);
        let mut u = std::mem::take(&mut self.u);
        let last = u[k_max - 1];
        while u.len() < k_max + whole + 1 {
            u.push(last);
        }
        while x.len() < k_max + whole + 2 {
            let k = x.len() - 1;
            let next = self.formulation.step(&x[k], &u[k.min(u.len() - 1)]);
            x.push(next);
        }
        let lerp = |a: &[f64], b: &[f64], i: usize| a[i] + fraction * (b[i] - a[i]);
        self.u = (0..k_max)
            .map(|k| std::array::from_fn(|i| lerp(&u[k + whole], &u[k + whole + 1], i)))
            .collect();
        self.x = (0..=k_max)
            .map(|k| std::array::from_fn(|i| lerp(&x[k + whole], &x[k + whole + 1], i)))
            .collect();
        self.x[0] = x0;
    }

    /// One real-time iteration: linearise, build and solve the QP, take its full step.
    fn iterate(&mut self, time_s: f64) -> Result<(), ControlError> {
        let f = &self.formulation;
        let k_max = self.settings.horizon;
        let bounds = *f.bounds();
        let mut problem = OcpQp::<NX, NU>::new(k_max, [0.0; NX]);
        let mut cost = 0.0;
        for (k, stage) in problem.stages.iter_mut().enumerate() {
            let (next, a, b) = f.linearize(&self.x[k], &self.u[k]);
            stage.a = a;
            stage.b = b;
            stage.c = std::array::from_fn(|i| next[i] - self.x[k + 1][i]);
            cost += f.input_cost(&self.u[k], &mut stage.r_uu, &mut stage.r);
            if k > 0 {
                cost += f.state_cost(k, &self.x[k], &mut stage.q_xx, &mut stage.q);
                cost += ground_cost(&self.x[k], &mut stage.q_xx, &mut stage.q);
            }
            // Bounds on the step: the limits less the linearisation point. The first predicted
            // state is one step from the measurement: only its thrusts are sure to be reachable
            // (a body rate already past its limit cannot be brought back in 30 ms), so its other
            // bounds are left out rather than make the QP infeasible.
            for i in 0..NX {
                let thrust = (crate::model::T..crate::model::T + 4).contains(&i);
                if k > 1 || thrust {
                    stage.x_lo[i] = bounds.x_lo[i] - self.x[k][i];
                    stage.x_hi[i] = bounds.x_hi[i] - self.x[k][i];
                }
            }
            for i in 0..NU {
                stage.u_lo[i] = bounds.u_lo[i] - self.u[k][i];
                stage.u_hi[i] = bounds.u_hi[i] - self.u[k][i];
            }
        }
        let t = &mut problem.terminal;
        cost += f.state_cost(k_max, &self.x[k_max], &mut t.q_xx, &mut t.q);
        cost += ground_cost(&self.x[k_max], &mut t.q_xx, &mut t.q);
        for i in 0..NX {
            t.x_lo[i] = bounds.x_lo[i] - self.x[k_max][i];
            t.x_hi[i] = bounds.x_hi[i] - self.x[k_max][i];
        }
        let solution = qp::solve(&problem, &self.settings.qp);
        self.diagnostics.solver_status = Some(solution.status.name());
        self.diagnostics.solver_iterations = solution.iterations;
        self.diagnostics.min_cost = cost;
        if !matches!(solution.status, QpStatus::Solved | QpStatus::MaxIterations) {
            return Err(ControlError::Solver {
                time_s,
                status: solution.status.name(),
            });
        }
        for (x, dx) in self.x.iter_mut().zip(&solution.x) {
            for i in 0..NX {
                x[i] += dx[i];
            }
        }
        for (u, du) in self.u.iter_mut().zip(&solution.u) {
            for i in 0..NU {
                u[i] += du[i];
            }
        }
        Ok(())
    }
}

impl<F: Formulation<NX, NU>, const NX: usize, const NU: usize> Controller for Nmpc<F, NX, NU> {
    fn step(&mut self, time_s: f64, state: &State<f64>) -> Result<Input<f64>, ControlError> {
        let started = Instant::now();
        let x0 = self.formulation.begin_step(time_s, state);
        self.warm_start(time_s, x0);
        let result = self.iterate(time_s);
        self.planned_at = Some(time_s);
        self.diagnostics.solve_s = started.elapsed().as_secs_f64();
        result?;
        self.diagnostics.predicted = self
            .x
            .iter()
            .map(|x| position_of(&std::array::from_fn::<f64, STATE_DIM, _>(|i| x[i])))
            .collect();
        Ok(std::array::from_fn(|i| self.u[0][i]))
    }

    fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    fn solver(&self) -> &'static str {
        "ocp"
    }

    fn objective(&self) -> &'static str {
        self.formulation.name()
    }

    fn backend(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        "1 thread".to_owned()
    }
}

/// The OCP controller for `kind`, with the objectives' weights from `params`.
///
/// # Errors
/// The gate objective (the OCP cannot optimise it), a missing reference, or contouring limits
/// out of range.
pub fn build(
    kind: ObjectiveKind,
    params: &ObjectiveParams,
    quad: &QuadParams,
    reference: Option<Arc<Trajectory>>,
    settings: OcpSettings,
) -> Result<Box<dyn Controller>, String> {
    let reference = || {
        reference
            .ok_or_else(|| format!("the {} objective needs a reference trajectory", kind.name()))
    };
    Ok(match kind {
        ObjectiveKind::Gate => {
            return Err(
                "the gate objective cannot be solved by the OCP: its cost counts gate \
                        passes and has no useful gradient (the paper's point); fly it with MPPI"
                    .to_owned(),
            );
        }
        ObjectiveKind::Tracking => Box::new(Nmpc::new(
            TrackingOcp::new(params.tracking.clone(), quad, reference()?, settings),
            settings,
        )),
        ObjectiveKind::Contouring => {
            params.contouring.validate()?;
            Box::new(Nmpc::new(
                ContouringOcp::new(params.contouring.clone(), quad, &*reference()?, settings),
                settings,
            ))
        }
    })
}

#[cfg(test)]
mod tests;
