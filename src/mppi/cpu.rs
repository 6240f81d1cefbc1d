//! The CPU backend: samples advanced `LANES` at a time in structure-of-arrays form (one SIMD
//! register per state component), blocks of lanes in parallel with rayon, and a weighted update
//! summed over fixed chunks so the result does not depend on the thread count.

use rayon::prelude::*;

use super::{AUX_NOISE_KEY, Backend, Job, MIX, Samples, Stats};
use crate::gpu::GpuError;
use crate::model::{
    Constants, INPUT_DIM, Input, LANES, Lanes, QuadParams, STATE_DIM, State, rk4_step,
};
use crate::mppi::normals;
use crate::objective::Rollout;

/// Samples per partial sum of the weighted update (fixed, for a thread-independent result).
const REDUCE_CHUNK: usize = 256;

/// MPPI sampling, rollouts and update on the CPU.
pub struct CpuBackend {
    model: Constants<Lanes>,
    /// Effective inputs of every sample, sample-major: `M × K`.
    sampled: Vec<Input<f32>>,
    /// The auxiliary input of every sample, `M × K` (zeros without one).
    sampled_aux: Vec<f32>,
    costs: Vec<f64>,
}

impl CpuBackend {
    /// A backend for `quad`.
    #[must_use]
    pub fn new(quad: &QuadParams) -> Self {
        Self {
            model: quad.constants(),
            sampled: Vec::new(),
            sampled_aux: Vec::new(),
            costs: Vec::new(),
        }
    }

    /// Rolls out every sample and costs it; fills `self.sampled` and `self.costs`.
    fn evaluate_samples(&mut self, job: &Job<'_>, nominal: &[Input<f32>], aux_nominal: &[f32]) {
        let params = job.params;
        let k_len = params.horizon;
        let m = params.padded_samples();
        self.sampled.resize(m * k_len, [0.0; INPUT_DIM]);
        // Sized the same with or without an auxiliary input, so blocks line up (it is small).
        self.sampled_aux.resize(m * k_len, 0.0);
        let aux_len = if job.aux.is_some() { k_len } else { 0 };
        self.costs.resize(m, 0.0);
        let dt = Lanes::splat(params.dt_s as f32);
        let sigma = params.sigma.as_array();
        let seed = params.seed_u32();
        let (iteration, hold) = (job.iteration, params.noise_hold_steps);
        let (model, objective, feasibility) = (&self.model, job.objective, job.feasibility);
        let x0_lanes: crate::model::State<Lanes> = job.x0.map(Lanes::splat);

        if let Some(a) = job.aux {
            // Sampled like the rotor inputs, clamped to its range; sample 0 is the nominal.
            self.sampled_aux
                .par_chunks_mut(LANES * k_len)
                .enumerate()
                .for_each(|(block, aux_block)| {
                    let first = (block * LANES) as u32;
                    for k in 0..k_len {
                        let n = normals(seed, iteration ^ AUX_NOISE_KEY, first, (k / hold) as u32)
                            [0]
                        .to_array();
                        for l in 0..LANES {
                            let noise = if first == 0 && l == 0 {
                                0.0
                            } else {
                                n[l] * a.sigma
                            };
                            aux_block[l * k_len + k] = (aux_nominal[k] + noise).clamp(a.min, a.max);
                        }
                    }
                });
        }
        let sampled_aux = &self.sampled_aux;
        self.sampled
            .par_chunks_mut(LANES * k_len)
            .zip(self.costs.par_chunks_mut(LANES))
            .enumerate()
            .for_each_init(
                || {
                    (
                        vec![[Lanes::splat(0.0); STATE_DIM]; k_len + 1],
                        vec![vec![[0f32; STATE_DIM]; k_len + 1]; LANES],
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
                            let v = Lanes::splat(nominal[k][r]) + noise;
                            if first == 0 {
                                // Sample 0 is the nominal itself.
                                let mut lanes = v.to_array();
                                lanes[0] = nominal[k][r];
                                Lanes::from_array(lanes)
                            } else {
                                v
                            }
                        });
                        let (next, acted) = rk4_step(model, &lane_states[k], &u, dt);
                        lane_states[k + 1] = next;
                        let acted = acted.map(Lanes::to_array);
                        for l in 0..LANES {
                            inputs[l * k_len + k] = std::array::from_fn(|r| acted[r][l]);
                        }
                    }
                    for (k, x) in lane_states.iter().enumerate() {
                        unpack_state(x, k, states);
                    }
                    for l in 0..LANES {
                        let states = &states[l];
                        let rollout = Rollout {
                            states,
                            inputs: &inputs[l * k_len..(l + 1) * k_len],
                            aux: &sampled_aux[(first as usize + l) * k_len..][..aux_len],
                        };
                        costs[l] = feasibility.cost(&rollout) + objective.cost(&rollout);
                    }
                },
            );
    }

    /// Softmax weights of the sampled costs at temperature λ, and the weighted-average update.
    fn update_nominal(&self, job: &Job<'_>, nominal: &mut [Input<f32>], aux: &mut [f32]) -> Stats {
        let k_len = job.params.horizon;
        let costs = &self.costs[..job.params.samples];
        let min_cost = costs.iter().copied().fold(f64::INFINITY, f64::min);
        let inv_lambda = 1.0 / job.params.lambda;
        // Partial sums over fixed chunks, added in order: the result does not depend on how
        // rayon splits the work, so a seed fixes the run whatever the thread count.
        // Each weighted step holds the rotor inputs and the auxiliary input (zero without one,
        // and then its buffer is not read).
        let has_aux = job.aux.is_some();
        let partials: Vec<(f64, f64, Vec<[f64; INPUT_DIM + 1]>)> = costs
            .par_chunks(REDUCE_CHUNK)
            .zip(self.sampled.par_chunks(REDUCE_CHUNK * k_len))
            .zip(self.sampled_aux.par_chunks(REDUCE_CHUNK * k_len))
            .map(|((chunk_costs, chunk_inputs), chunk_aux)| {
                let (mut s, mut s2) = (0.0f64, 0.0f64);
                let mut acc = vec![[0.0f64; INPUT_DIM + 1]; k_len];
                for ((&c, seq), aux_seq) in chunk_costs
                    .iter()
                    .zip(chunk_inputs.chunks(k_len))
                    .zip(chunk_aux.chunks(k_len))
                {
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
                    if has_aux {
                        for (a, &e) in acc.iter_mut().zip(aux_seq) {
                            a[INPUT_DIM] += w * f64::from(e);
                        }
                    }
                }
                (s, s2, acc)
            })
            .collect();
        let (mut sum, mut sum_sq) = (0.0, 0.0);
        let mut weighted = vec![[0.0f64; INPUT_DIM + 1]; k_len];
        for (s, s2, acc) in &partials {
            sum += s;
            sum_sq += s2;
            for (a, b) in weighted.iter_mut().zip(acc) {
                for i in 0..=INPUT_DIM {
                    a[i] += b[i];
                }
            }
        }
        if sum > 0.0 && min_cost.is_finite() {
            for (u, a) in nominal.iter_mut().zip(&weighted) {
                *u = std::array::from_fn(|i| (a[i] / sum) as f32);
            }
            if has_aux {
                for (v, a) in aux.iter_mut().zip(&weighted) {
                    *v = (a[INPUT_DIM] / sum) as f32;
                }
            }
        }
        Stats {
            min_cost,
            effective_samples: if sum_sq > 0.0 {
                sum * sum / sum_sq
            } else {
                0.0
            },
        }
    }
}

/// Writes the lanes of `x` into step `k` of each lane's own state sequence, by 8 × 8 register
/// transposes (element by element it cost 0.3 ms of a 5.9 ms iteration at M = 8192).
#[inline(always)]
fn unpack_state(x: &State<Lanes>, k: usize, states: &mut [Vec<State<f32>>]) {
    const FULL: usize = STATE_DIM / LANES * LANES;
    for first in (0..FULL).step_by(LANES) {
        let columns = Lanes::transpose(std::array::from_fn(|i| x[first + i]));
        for (lane_states, column) in states.iter_mut().zip(columns) {
            lane_states[k][first..first + LANES].copy_from_slice(&column);
        }
    }
    for i in FULL..STATE_DIM {
        for (lane_states, value) in states.iter_mut().zip(x[i].to_array()) {
            lane_states[k][i] = value;
        }
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn adapter(&self) -> String {
        format!(
            "{} threads, {LANES} lanes of f32",
            rayon::current_num_threads()
        )
    }

    fn iterate(
        &mut self,
        job: &Job<'_>,
        nominal: &mut [Input<f32>],
        aux: &mut [f32],
    ) -> Result<Stats, GpuError> {
        self.evaluate_samples(job, nominal, aux);
        Ok(self.update_nominal(job, nominal, aux))
    }

    fn samples(&mut self, samples: usize, horizon: usize) -> Result<Samples, GpuError> {
        Ok(Samples {
            costs: self.costs[..samples.min(self.costs.len())].to_vec(),
            inputs: self.sampled[..(samples * horizon).min(self.sampled.len())].to_vec(),
        })
    }
}
