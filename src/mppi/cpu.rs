//! The CPU backend: samples advanced `LANES` at a time in structure-of-arrays form (one SIMD
//! register per state component), blocks of lanes in parallel with rayon, and a weighted update
//! summed in one fixed order, so the result depends neither on the thread count nor on the lane
//! width: a seed flies the same race on every x86-64 machine.

use rayon::prelude::*;

use super::{AUX_NOISE_KEY, Backend, Job, MIX, Samples, Stats, WEIGHT_CUTOFF};
use crate::gpu::GpuError;
use crate::model::{
    Constants, EIGHT, Eight, INPUT_DIM, Input, LANES, Lanes, QuadParams, Real, STATE_DIM, State,
    rk4_step,
};
use crate::mppi::normals;
use crate::objective::{AuxInput, LaneRollouts};

/// Samples per partial sum of the weighted update (fixed, for a thread-independent result).
const REDUCE_CHUNK: usize = 256;

/// The weighted update's `f32` partial sums are [`Eight`] lanes wide whatever `LANES` is:
/// sample `s` of a chunk adds into slot `s mod 8`, in sample order (a 16-lane block adds its
/// two halves in turn), and Σw, Σw² add the weights eight at a time. These are the sums an
/// AVX2 build formed before they were fixed (2026-12-25), so its flights did not change, and
/// every width now flies them.
const _: () = assert!(LANES.is_multiple_of(EIGHT) && REDUCE_CHUNK.is_multiple_of(LANES));

/// One step's weighted inputs (the rotor inputs and the auxiliary input) in the slots of a chunk.
type SlotSums = [Eight; INPUT_DIM + 1];

/// MPPI sampling, rollouts and update on the CPU.
pub struct CpuBackend {
    model: Constants<Lanes>,
    /// Effective inputs of every block of `LANES` samples, block-major: `M / LANES × K`, lane
    /// `l` of a block holding its sample `l` (the layout the rollout produces and the SIMD
    /// update reads, so neither transposes).
    sampled: Vec<Input<Lanes>>,
    /// The auxiliary input of every block, `M / LANES × K` (zeros without one).
    sampled_aux: Vec<Lanes>,
    costs: Vec<f64>,
    /// The horizon `K` of the last iteration (the stride of `sampled`).
    horizon: usize,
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
            horizon: 0,
        }
    }

    /// Rolls out every sample and costs it; fills `self.sampled` and `self.costs`.
    fn evaluate_samples(&mut self, job: &Job<'_>, nominal: &[Input<f32>], aux_nominal: &[f32]) {
        let params = job.params;
        let k_len = params.horizon;
        let m = params.padded_samples();
        let zero = Lanes::splat(0.0);
        self.sampled.resize(m / LANES * k_len, [zero; INPUT_DIM]);
        // Sized the same with or without an auxiliary input, so blocks line up (it is small).
        self.sampled_aux.resize(m / LANES * k_len, zero);
        self.horizon = k_len;
        let aux_len = if job.aux.is_some() { k_len } else { 0 };
        if let Some(a) = job.aux {
            self.sample_aux(job, a, aux_nominal);
        }
        self.costs.resize(m, 0.0);
        let dts: Vec<Lanes> = job.grid.dts().into_iter().map(Lanes::splat).collect();
        let sigma = job.sigma();
        let seed = params.seed_u32();
        let (iteration, hold) = (job.iteration, params.noise_hold_steps);
        let (model, objective, feasibility) = (&self.model, job.objective, job.feasibility);
        let x0_lanes: State<Lanes> = job.x0.map(Lanes::splat);

        let sampled_aux = &self.sampled_aux;
        self.sampled
            .par_chunks_mut(k_len)
            .zip(self.costs.par_chunks_mut(LANES))
            .enumerate()
            .for_each_init(
                || vec![[Lanes::splat(0.0); STATE_DIM]; k_len + 1],
                |lane_states, (block, (inputs, costs))| {
                    let first = (block * LANES) as u32;
                    lane_states[0] = x0_lanes;
                    for k in 0..k_len {
                        let n = normals(seed, iteration, first, (k / hold) as u32);
                        let u: Input<Lanes> = std::array::from_fn(|r| {
                            let noise = n[0] * Lanes::splat(sigma[0])
                                + n[1] * Lanes::splat(sigma[1] * MIX[0][r])
                                + n[2] * Lanes::splat(sigma[2] * MIX[1][r])
                                + n[3] * Lanes::splat(sigma[3] * MIX[2][r]);
                            nominal_in_lane_0(
                                first,
                                Lanes::splat(nominal[k][r]) + noise,
                                nominal[k][r],
                            )
                        });
                        let (next, acted) = rk4_step(model, &lane_states[k], &u, dts[k]);
                        lane_states[k + 1] = next;
                        inputs[k] = acted;
                    }
                    let feasible = feasibility.lane_costs(lane_states);
                    let lanes = LaneRollouts {
                        states: lane_states,
                        inputs,
                        aux: &sampled_aux[block * k_len..][..aux_len],
                    };
                    let task = objective.lane_costs(&lanes);
                    for (c, (f, t)) in costs.iter_mut().zip(feasible.into_iter().zip(task)) {
                        *c = f + t;
                    }
                },
            );
    }

    /// Samples the auxiliary input `a` around its nominal into `self.sampled_aux`.
    /// Sampled like the rotor inputs, clamped to its range; sample 0 is the nominal.
    fn sample_aux(&mut self, job: &Job<'_>, a: AuxInput, aux_nominal: &[f32]) {
        let k_len = job.params.horizon;
        let (seed, iteration) = (job.params.seed_u32(), job.iteration);
        let hold = job.params.noise_hold_steps;
        let (lo, hi, sigma) = (
            Lanes::splat(a.min),
            Lanes::splat(a.max),
            Lanes::splat(a.sigma),
        );
        self.sampled_aux
            .par_chunks_mut(k_len)
            .enumerate()
            .for_each(|(block, aux_block)| {
                let first = (block * LANES) as u32;
                for (k, out) in aux_block.iter_mut().enumerate() {
                    let n = normals(seed, iteration ^ AUX_NOISE_KEY, first, (k / hold) as u32);
                    let v = nominal_in_lane_0(
                        first,
                        Lanes::splat(aux_nominal[k]) + n[0] * sigma,
                        aux_nominal[k],
                    );
                    *out = v.clamp_to(lo, hi);
                }
            });
    }

    /// Softmax weights of the sampled costs at temperature λ, and the weighted-average update.
    fn update_nominal(&self, job: &Job<'_>, nominal: &mut [Input<f32>], aux: &mut [f32]) -> Stats {
        let k_len = job.params.horizon;
        let samples = job.params.samples;
        let min_cost = self.costs[..samples]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let inv_lambda = 1.0 / job.params.lambda;
        let weight = |sample: usize, c: f64| {
            let excess = (c - min_cost) * inv_lambda;
            if sample < samples && c.is_finite() && excess < WEIGHT_CUTOFF {
                (-excess).exp()
            } else {
                0.0 // padding of the last block, a rollout that blew up, or beyond the cutoff
            }
        };
        // Partial sums over fixed chunks, added in order, so the result does not depend on how
        // rayon splits the work. Within a chunk each of the eight slots sums its samples in `f32`
        // (at most REDUCE_CHUNK / 8 terms of weights in [0, 1]); the slots and the chunks are
        // then added in order in `f64`. A block whose weights are all zero is skipped: adding
        // its zero products would change no sum. Each weighted step holds the rotor inputs and
        // the auxiliary input (zero without one, and then its buffer is not read).
        let has_aux = job.aux.is_some();
        let blocks_per_chunk = REDUCE_CHUNK / LANES;
        let partials: Vec<(f64, f64, Vec<SlotSums>)> = self
            .costs
            .par_chunks(REDUCE_CHUNK)
            .zip(self.sampled.par_chunks(blocks_per_chunk * k_len))
            .zip(self.sampled_aux.par_chunks(blocks_per_chunk * k_len))
            .enumerate()
            .map(|(chunk, ((chunk_costs, chunk_inputs), chunk_aux))| {
                let (mut s, mut s2) = (0.0f64, 0.0f64);
                let mut acc: Vec<SlotSums> = vec![[Eight::splat(0.0); INPUT_DIM + 1]; k_len];
                for (b, ((block_costs, seq), aux_seq)) in chunk_costs
                    .chunks(LANES)
                    .zip(chunk_inputs.chunks(k_len))
                    .zip(chunk_aux.chunks(k_len))
                    .enumerate()
                {
                    let first = chunk * REDUCE_CHUNK + b * LANES;
                    let w: [f64; LANES] =
                        std::array::from_fn(|l| weight(first + l, block_costs[l]));
                    if w.iter().all(|&w| w <= 0.0) {
                        continue; // most blocks: every sample beyond the cutoff
                    }
                    for eight in w.chunks(EIGHT) {
                        s += eight.iter().sum::<f64>();
                        s2 += eight.iter().map(|w| w * w).sum::<f64>();
                    }
                    let w = Lanes::from_array(w.map(|w| w as f32)).eights();
                    for (a, u) in acc.iter_mut().zip(seq) {
                        for i in 0..INPUT_DIM {
                            for (&w, u) in w.iter().zip(u[i].eights()) {
                                a[i] += w * u;
                            }
                        }
                    }
                    if has_aux {
                        for (a, e) in acc.iter_mut().zip(aux_seq) {
                            for (&w, e) in w.iter().zip(e.eights()) {
                                a[INPUT_DIM] += w * e;
                            }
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
            for (a, slots) in weighted.iter_mut().zip(acc) {
                for i in 0..=INPUT_DIM {
                    a[i] += slots[i]
                        .to_array()
                        .iter()
                        .map(|&v| f64::from(v))
                        .sum::<f64>();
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
            kernels: None,
        }
    }
}

/// `v` with lane 0 replaced by `nominal` in the first block: sample 0 is the nominal itself.
#[inline(always)]
fn nominal_in_lane_0(first_sample: u32, v: Lanes, nominal: f32) -> Lanes {
    if first_sample == 0 {
        v.with_lane(0, nominal)
    } else {
        v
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
        // Laid out for `horizon` steps even when the parameters changed since the last
        // iteration: steps it did not sample are zero.
        let samples = samples.min(self.costs.len());
        let mut inputs = vec![[0.0; INPUT_DIM]; samples * horizon];
        for (s, row) in inputs.chunks_mut(horizon.max(1)).enumerate() {
            let block = &self.sampled[s / LANES * self.horizon..][..self.horizon];
            for (u, lanes) in row.iter_mut().zip(block) {
                *u = lanes.map(|r| r.lane(s % LANES));
            }
        }
        Ok(Samples {
            costs: self.costs[..samples].to_vec(),
            inputs,
        })
    }
}
