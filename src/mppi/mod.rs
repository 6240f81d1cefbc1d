//! Model Predictive Path Integral control (paper eqs. 3–5, Algorithm 1), CPU backend.
//!
//! Each iteration draws `M` input sequences around the warm-started nominal, rolls them out with
//! the shared RK4 model, costs them with the objective plus the feasibility terms, and replaces
//! the nominal by the softmax-weighted average of the inputs that acted. Samples are advanced
//! `LANES` at a time in structure-of-arrays form (vectorised by the compiler) and blocks of lanes
//! run in parallel with rayon. Noise is a pure function of (seed, iteration, sample, step), so a
//! run is reproducible whatever the thread count.

mod noise;
mod params;

pub use noise::{normals, pcg4d};
pub use params::{MppiParams, NoiseSigma, ParamError};

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;

use crate::controller::{Controller, Diagnostics};
use crate::model::{
    Constants, INPUT_DIM, Input, LANES, Lanes, QuadParams, STATE_DIM, State, V, position_of,
    rk4_step,
};
use crate::objective::{Feasibility, FeasibilityParams, IterationContext, Objective, Rollout};
use crate::track::Track;

/// Samples per partial sum of the weighted update (fixed, for a thread-independent result).
const REDUCE_CHUNK: usize = 256;

/// Rotor signs of the roll, pitch and yaw noise directions (the torque map of paper eq. 2), so
/// noise drawn in the collective/roll/pitch/yaw basis becomes rotor-thrust rates.
const MIX: [[f32; 4]; 3] = [
    [1.0, 1.0, -1.0, -1.0],
    [-1.0, 1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0, -1.0],
];

/// The MPPI controller on the CPU.
pub struct Mppi {
    params: MppiParams,
    lanes_model: Constants<Lanes>,
    scalar_model: Constants<f32>,
    objective: Box<dyn Objective>,
    feasibility: Feasibility,
    /// Nominal input sequence, `K` rotor-rate vectors.
    nominal: Vec<Input<f32>>,
    /// Effective inputs of every sample, sample-major: `M × K`.
    sampled: Vec<Input<f32>>,
    costs: Vec<f64>,
    iteration: u32,
    last_time_s: Option<f64>,
    /// State the last iteration's rollouts started from.
    last_x0: State<f32>,
    /// Largest acceleration the quadrotor can reach (full thrust plus gravity), m/s².
    max_accel_m_s2: f64,
    diagnostics: Diagnostics,
}

impl Mppi {
    /// An MPPI controller for `quad` minimising `objective` plus `feasibility`.
    ///
    /// # Errors
    /// [`ParamError`] if the parameters are out of range.
    pub fn new(
        params: MppiParams,
        quad: &QuadParams,
        objective: Box<dyn Objective>,
        feasibility: Feasibility,
    ) -> Result<Self, ParamError> {
        params.validate()?;
        let (m, k) = (params.padded_samples(), params.horizon);
        Ok(Self {
            lanes_model: quad.constants(),
            scalar_model: quad.constants(),
            objective,
            feasibility,
            nominal: vec![[0.0; INPUT_DIM]; k],
            sampled: vec![[0.0; INPUT_DIM]; m * k],
            costs: vec![0.0; m],
            iteration: 0,
            last_time_s: None,
            last_x0: [0.0; STATE_DIM],
            max_accel_m_s2: 4.0 * quad.thrust_max_n / quad.mass_kg + crate::model::GRAVITY,
            diagnostics: Diagnostics::default(),
            params,
        })
    }

    /// An MPPI controller racing `track` with `objective` and the default feasibility costs.
    ///
    /// # Errors
    /// [`ParamError`] if the parameters are out of range.
    pub fn for_track(
        track: &Track,
        quad: &QuadParams,
        params: MppiParams,
        objective: Box<dyn Objective>,
    ) -> Result<Self, ParamError> {
        let feasibility = Feasibility::new(FeasibilityParams::default(), quad, track.frames());
        Self::new(params, quad, objective, feasibility)
    }

    /// The parameters in use.
    #[must_use]
    pub fn params(&self) -> &MppiParams {
        &self.params
    }

    /// Sampled costs of the last iteration (sample 0 is the unperturbed nominal).
    #[must_use]
    pub fn costs(&self) -> &[f64] {
        &self.costs[..self.params.samples]
    }

    /// Shifts the nominal forward by `elapsed_s`, interpolating between steps; inputs past the
    /// end of the old horizon are zero (hold the thrusts).
    fn warm_start(&mut self, elapsed_s: f64) {
        // Clamped: past the horizon every input is zero anyway.
        let shift = (elapsed_s / self.params.dt_s).clamp(0.0, self.params.horizon as f64);
        let old = self.nominal.clone();
        let at = |i: usize| old.get(i).copied().unwrap_or([0.0; INPUT_DIM]);
        let whole = shift.floor() as usize;
        let frac = (shift - shift.floor()) as f32;
        for (k, u) in self.nominal.iter_mut().enumerate() {
            let (a, b) = (at(k + whole), at(k + whole + 1));
            *u = std::array::from_fn(|i| a[i] + (b[i] - a[i]) * frac);
        }
    }

    /// Rolls out every sample and costs it; fills `self.sampled` and `self.costs`.
    fn evaluate_samples(&mut self, x0: &State<f32>) {
        let k_len = self.params.horizon;
        let dt = Lanes::splat(self.params.dt_s as f32);
        let sigma = self.params.sigma.as_array();
        let seed = self.params.seed_u32();
        let iteration = self.iteration;
        let hold = self.params.noise_hold_steps;
        let (model, objective, feasibility, nominal) = (
            &self.lanes_model,
            &*self.objective,
            &self.feasibility,
            &self.nominal,
        );
        let x0_lanes: State<Lanes> = x0.map(Lanes::splat);

        self.sampled
            .par_chunks_mut(LANES * k_len)
            .zip(self.costs.par_chunks_mut(LANES))
            .enumerate()
            .for_each_init(
                || {
                    (
                        vec![[Lanes::splat(0.0); STATE_DIM]; k_len + 1],
                        vec![[0f32; STATE_DIM]; k_len + 1],
                    )
                },
                |(lane_states, states), (block, (inputs, costs))| {
                    let first = (block * LANES) as u32;
                    lane_states[0] = x0_lanes;
                    for k in 0..k_len {
                        let n = normals(seed, iteration, first, (k / hold) as u32);
                        let u: Input<Lanes> = std::array::from_fn(|r| {
                            let noise = n[0] * Lanes::splat(sigma[0])
                                + n[1] * Lanes::splat(sigma[1] * MIX[0][r])
                                + n[2] * Lanes::splat(sigma[2] * MIX[1][r])
                                + n[3] * Lanes::splat(sigma[3] * MIX[2][r]);
                            let mut v = Lanes::splat(nominal[k][r]) + noise;
                            if first == 0 {
                                v.0[0] = nominal[k][r]; // sample 0 is the nominal itself
                            }
                            v
                        });
                        let (next, acted) = rk4_step(model, &lane_states[k], &u, dt);
                        lane_states[k + 1] = next;
                        for l in 0..LANES {
                            inputs[l * k_len + k] = std::array::from_fn(|r| acted[r].0[l]);
                        }
                    }
                    for l in 0..LANES {
                        for (s, ls) in states.iter_mut().zip(lane_states.iter()) {
                            *s = std::array::from_fn(|i| ls[i].0[l]);
                        }
                        let rollout = Rollout {
                            states,
                            inputs: &inputs[l * k_len..(l + 1) * k_len],
                        };
                        costs[l] = feasibility.cost(&rollout) + objective.cost(&rollout);
                    }
                },
            );
    }

    /// Softmax weights of the sampled costs at temperature λ, and the weighted-average update.
    fn update_nominal(&mut self) {
        let k_len = self.params.horizon;
        let m = self.params.samples;
        let costs = &self.costs[..m];
        let min_cost = costs.iter().copied().fold(f64::INFINITY, f64::min);
        let inv_lambda = 1.0 / self.params.lambda;
        // Partial sums over fixed chunks, added in order: the result does not depend on how
        // rayon splits the work, so a seed fixes the run whatever the thread count.
        let partials: Vec<(f64, f64, Vec<Input<f64>>)> = costs
            .par_chunks(REDUCE_CHUNK)
            .zip(self.sampled.par_chunks(REDUCE_CHUNK * k_len))
            .map(|(chunk_costs, chunk_inputs)| {
                let (mut s, mut s2, mut acc) = (0.0f64, 0.0f64, vec![[0.0f64; INPUT_DIM]; k_len]);
                for (&c, seq) in chunk_costs.iter().zip(chunk_inputs.chunks(k_len)) {
                    let w = if c.is_finite() {
                        (-(c - min_cost) * inv_lambda).exp()
                    } else {
                        0.0
                    };
                    s += w;
                    s2 += w * w;
                    for (a, u) in acc.iter_mut().zip(seq) {
                        for i in 0..INPUT_DIM {
                            a[i] += w * f64::from(u[i]);
                        }
                    }
                }
                (s, s2, acc)
            })
            .collect();
        let (mut sum, mut sum_sq, mut weighted) = (0.0, 0.0, vec![[0.0f64; INPUT_DIM]; k_len]);
        for (s, s2, acc) in &partials {
            sum += s;
            sum_sq += s2;
            for (a, b) in weighted.iter_mut().zip(acc) {
                for i in 0..INPUT_DIM {
                    a[i] += b[i];
                }
            }
        }
        if sum > 0.0 && min_cost.is_finite() {
            for (u, a) in self.nominal.iter_mut().zip(&weighted) {
                *u = a.map(|v| (v / sum) as f32);
            }
        }
        self.diagnostics.min_cost = min_cost;
        self.diagnostics.effective_samples = if sum_sq > 0.0 {
            sum * sum / sum_sq
        } else {
            0.0
        };
    }

    /// Rolls `inputs` out from `x0` (scalar), returning states and acted inputs.
    fn rollout(
        &self,
        x0: &State<f32>,
        inputs: &[Input<f32>],
    ) -> (Vec<State<f32>>, Vec<Input<f32>>) {
        let dt = self.params.dt_s as f32;
        let mut states = vec![*x0];
        let mut acted_inputs = Vec::with_capacity(inputs.len());
        for u in inputs {
            let (next, acted) = rk4_step(&self.scalar_model, states.last().unwrap_or(x0), u, dt);
            states.push(next);
            acted_inputs.push(acted);
        }
        (states, acted_inputs)
    }
}

impl Controller for Mppi {
    fn step(&mut self, time_s: f64, state: &State<f64>) -> Input<f64> {
        let started = Instant::now();
        if let Some(last) = self.last_time_s {
            self.warm_start(time_s - last);
        }
        self.last_time_s = Some(time_s);
        let ctx = IterationContext {
            time_s,
            state,
            dt_s: self.params.dt_s,
            horizon: self.params.horizon,
        };
        self.objective.begin_iteration(&ctx);
        let here = position_of(state);
        // As far as any rollout can fly: current speed plus full acceleration over the horizon.
        let horizon_s = self.params.dt_s * self.params.horizon as f64;
        let speed = DVec3::new(state[V], state[V + 1], state[V + 2]).length();
        let reach = speed * horizon_s + 0.5 * self.max_accel_m_s2 * horizon_s * horizon_s;
        self.feasibility.prepare(here, reach);

        let x0 = state.map(|v| v as f32);
        self.evaluate_samples(&x0);
        self.update_nominal();

        let (states, inputs) = self.rollout(&x0, &self.nominal);
        self.last_x0 = x0;
        self.objective.end_iteration(
            &ctx,
            &Rollout {
                states: &states,
                inputs: &inputs,
            },
        );
        self.iteration = self.iteration.wrapping_add(1);

        let d = &mut self.diagnostics;
        d.target_gate = self.objective.target_gate();
        d.predicted = states.iter().map(position_of).collect();
        d.solve_s = started.elapsed().as_secs_f64();
        self.nominal[0].map(f64::from)
    }

    fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    fn solver(&self) -> &'static str {
        "mppi"
    }

    fn objective(&self) -> &'static str {
        self.objective.name()
    }

    fn backend(&self) -> &'static str {
        "cpu"
    }

    fn sampled_paths(&self, n: usize) -> Vec<(f64, Vec<DVec3>)> {
        let k_len = self.params.horizon;
        let mut order: Vec<usize> = (0..self.params.samples).collect();
        let n = n.min(order.len());
        if n == 0 {
            return Vec::new();
        }
        order.select_nth_unstable_by(n - 1, |&a, &b| self.costs[a].total_cmp(&self.costs[b]));
        order.truncate(n);
        order.sort_by(|&a, &b| self.costs[a].total_cmp(&self.costs[b]));
        order
            .into_iter()
            .map(|m| {
                let (states, _) =
                    self.rollout(&self.last_x0, &self.sampled[m * k_len..(m + 1) * k_len]);
                let path = states.iter().map(position_of).collect();
                (self.costs[m], path)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
