//! The GPU backend: the MPPI iteration as WGSL compute kernels on the shared wgpu device.
//!
//! Per iteration the host writes the iteration block (start state, model, noise keys) and one
//! parameter block (the nominal sequence, then the cost parameters), records four dispatches
//! (rollout, minimum, partial sums, final average) and a copy of the result into a mappable
//! buffer, submits once and waits once. The rollouts store only their costs: the partial sums
//! replay the inputs of the samples that carry weight, and a fifth kernel replays every sample's
//! when the host asks for them ([`Backend::samples`]).
//! Only the new nominal (K × 4) and three diagnostics come back; for a renderer on the same
//! device ([`SampledPaths::Drawn`]) the sampled paths stay on the GPU in a `STORAGE | VERTEX`
//! buffer that it draws directly.
//!
//! This file holds the backend and its iteration; `kernels` the WGSL source, its pipeline
//! constants and the compiled pipelines; `buffers` the device buffers and their bind group;
//! `blocks` the iteration block the kernels read as `Iteration`.
//!
//! The parameter buffer (`params`) begins with the feasibility cost's and the objective's
//! parameter blocks (`#[repr(C)]` structs that the kernels read as `Blocks`, field for field),
//! followed by the words: the nominal, then the feasibility cost's and the objective's data.

mod blocks;
mod buffers;
mod kernels;

#[cfg(test)]
mod tests;

use std::sync::Arc;

use super::{Backend, Job, KernelTimes, Samples, Stats};
use crate::gpu::{FanSource, GpuContext, GpuError};
use crate::model::{Input, P, Q, QuadParams, T, V, W};
use crate::mppi::MppiParams;
use crate::objective::Objective;
use blocks::{IterationBlock, ModelBlock};
use buffers::{Buffers, Timing, bind};
use kernels::{
    BLOCK_WORDS_MAX, KernelConfig, Kernels, ParamsBinding, REDUCE_CHUNK, REDUCE_PARTIAL_WG,
    ROLLOUT_WG, begin_pass,
};

/// Who reads the sampled positions besides the rollout that computes them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampledPaths {
    /// A renderer on the same device draws the fan from them ([`Backend::fan`]): every
    /// iteration writes them to a `STORAGE | VERTEX` buffer.
    Drawn,
    /// Nobody: each rollout keeps its positions in a private array for its own cost (on lavapipe
    /// the stores and loads of a shared buffer are a sixth of an iteration). Horizons of
    /// `OWN_PATH_CAPACITY` steps or more still go through the buffer.
    Private,
}

/// `COST_INFINITE` of `shaders/mppi.wgsl`: costs at or above it have weight zero.
const COST_INFINITE: f32 = 1e30;

/// MPPI sampling, rollouts and update in WGSL compute kernels.
pub struct GpuBackend {
    ctx: Arc<GpuContext>,
    objective: &'static str,
    twin: &'static str,
    model: ModelBlock,
    samples: u32,
    horizon: u32,
    kernels: Kernels,
    buffers: Buffers,
    bind_group: wgpu::BindGroup,
    /// Reused for the contents of the parameter buffer of each iteration (`params` in
    /// `shaders/mppi.wgsl`): the blocks, then the words.
    params: Vec<f32>,
    /// Reused for the feasibility cost's and the objective's parameter blocks.
    blocks: Vec<u8>,
    /// Reused for the words (`params.words`).
    words: Vec<f32>,
    /// Timestamp queries around each kernel, while they are timed.
    timing: Option<Timing>,
}

impl GpuBackend {
    /// Builds the kernels for `objective`'s WGSL twin and buffers for `params` on `ctx`; `paths`
    /// says whether a renderer draws the sampled paths.
    ///
    /// # Errors
    /// The objective has no twin, a kernel fails to compile, or the problem exceeds the limits.
    pub fn new(
        ctx: Arc<GpuContext>,
        quad: &QuadParams,
        params: &MppiParams,
        objective: &dyn Objective,
        paths: SampledPaths,
    ) -> Result<Self, GpuError> {
        let twin = objective.wgsl().ok_or_else(|| GpuError::Shader {
            label: objective.name().to_owned(),
            message: "the objective has no WGSL twin; use the CPU backend".into(),
        })?;
        let (samples, horizon) = problem_size(&ctx, params)?;
        let limits = ctx.device.limits();
        let binding = ParamsBinding::Uniform {
            vec4s: u32::try_from(limits.max_uniform_buffer_binding_size / 16).unwrap_or(u32::MAX),
        };
        let config = KernelConfig {
            has_aux: objective.aux_input().is_some(),
            objective_constants: objective.gpu_constants(),
            has_drag: quad.constants::<f32>().drag.is_some(),
            paths,
            own_path: false,
        }
        .for_horizon(horizon);
        let buffers = Buffers::new(&ctx, samples, horizon, binding, 0, &config, &limits)?;
        let kernels = Kernels::build(&ctx, objective.name(), twin, binding, config)?;
        let bind_group = bind(&ctx, &kernels.layout, &buffers);
        Ok(Self {
            objective: objective.name(),
            twin,
            model: ModelBlock::new(quad),
            samples,
            horizon,
            kernels,
            buffers,
            bind_group,
            params: Vec::new(),
            blocks: Vec::new(),
            words: Vec::new(),
            timing: None,
            ctx,
        })
    }

    fn iteration_block(&self, job: &Job<'_>, objective_offset: usize) -> IterationBlock {
        let x = job.x0;
        let pad3 = |i: usize| [x[i], x[i + 1], x[i + 2], 0.0];
        let p = job.params;
        IterationBlock {
            x0_p: pad3(P),
            x0_v: pad3(V),
            x0_q: [x[Q], x[Q + 1], x[Q + 2], x[Q + 3]],
            x0_w: pad3(W),
            x0_t: [x[T], x[T + 1], x[T + 2], x[T + 3]],
            sigma: job.sigma(),
            model: self.model,
            samples: self.samples,
            horizon: self.horizon,
            seed: p.seed_u32(),
            iteration: job.iteration,
            hold_steps: p.noise_hold_steps as u32,
            objective_offset: objective_offset as u32,
            blocks: 0,
            _pad1: 0,
            _pad2: 0,
            inv_lambda: (1.0 / p.lambda) as f32,
            dt: job.grid.dt_s as f32,
            dt_growth: job.grid.growth as f32,
            aux: job.aux.map_or([0.0; 4], |a| [a.sigma, a.min, a.max, 0.0]),
        }
    }

    /// Makes the kernels and buffers ready for a parameter buffer of `words` (the words, and
    /// room for the largest blocks) and an objective with (`has_aux`) or without an auxiliary
    /// input and with `objective_constants`: rare rebuilds, e.g. a storage block once a long
    /// horizon outgrows the uniform binding (kept from then on, so it never alternates), or a
    /// retuned mode of the objective.
    fn prepare(
        &mut self,
        words: usize,
        has_aux: bool,
        objective_constants: Vec<(&'static str, f64)>,
    ) -> Result<(), GpuError> {
        let binding = if self.buffers.binding.holds(words) {
            self.buffers.binding
        } else {
            ParamsBinding::Storage
        };
        let config = KernelConfig {
            has_aux,
            objective_constants,
            ..self.kernels.config.clone()
        };
        let rebuild = binding != self.buffers.binding || config != self.kernels.config;
        let regrow = binding != self.buffers.binding || words > self.buffers.params_words;
        if rebuild {
            self.kernels = Kernels::build(&self.ctx, self.objective, self.twin, binding, config)?;
        }
        if regrow {
            self.buffers.replace_params(&self.ctx, binding, words);
        }
        if rebuild || regrow {
            self.bind_group = bind(&self.ctx, &self.kernels.layout, &self.buffers);
        }
        Ok(())
    }

    /// The kernels' durations from the eight resolved timestamps.
    fn kernel_times(&self, bytes: &[u8]) -> KernelTimes {
        let ticks: &[u64] = bytemuck::cast_slice(bytes);
        let tick_ms = f64::from(self.ctx.queue.get_timestamp_period()) * 1e-6;
        let ms = |i: usize| ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * tick_ms;
        KernelTimes {
            rollout: ms(0),
            minimum: ms(1),
            partial_sums: ms(2),
            final_average: ms(3),
        }
    }

    /// Copies `buffer` (`COPY_SRC`) into a fresh mappable buffer and reads it, after running
    /// `writer` (a kernel with a thread per sample that fills it) if there is one.
    fn read_buffer(
        &self,
        buffer: &wgpu::Buffer,
        writer: Option<&wgpu::ComputePipeline>,
    ) -> Result<Vec<u8>, GpuError> {
        let device = &self.ctx.device;
        let staging = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("mppi samples readback"),
            size: buffer.size(),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("mppi samples readback"),
        });
        if let Some(pipeline) = writer {
            let mut pass = begin_pass(&mut encoder, "mppi samples", &self.bind_group, None);
            pass.set_pipeline(pipeline);
            pass.dispatch_workgroups(self.samples.div_ceil(ROLLOUT_WG), 1, 1);
        }
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, buffer.size());
        let submission = self.ctx.queue.submit([encoder.finish()]);
        self.ctx.read(&staging, submission)
    }
}

/// `(M, K)` as the kernels take them, checked against the device's dispatch limit.
fn problem_size(ctx: &GpuContext, params: &MppiParams) -> Result<(u32, u32), GpuError> {
    let too_many = || {
        GpuError::Limits(format!(
            "{} samples exceed the device's dispatch size",
            params.samples
        ))
    };
    let samples = u32::try_from(params.samples).map_err(|_| too_many())?;
    if samples.div_ceil(ROLLOUT_WG) > ctx.device.limits().max_compute_workgroups_per_dimension {
        return Err(too_many());
    }
    Ok((samples, params.horizon as u32))
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }

    fn adapter(&self) -> String {
        self.ctx.adapter_name()
    }

    fn iterate(
        &mut self,
        job: &Job<'_>,
        nominal: &mut [Input<f32>],
        aux: &mut [f32],
    ) -> Result<Stats, GpuError> {
        self.ctx.check()?;
        let k = self.horizon as usize;
        self.upload(job, nominal, aux)?;
        let mut encoder = self.encode();
        let queue = &self.ctx.queue;
        let b = &self.buffers;
        encoder.copy_buffer_to_buffer(&b.result, 0, &b.readback, 0, b.result.size());
        let submission = queue.submit([encoder.finish()]);
        let bytes = self.ctx.read(&b.readback, submission.clone())?;
        let kernels = match &self.timing {
            Some(t) => Some(self.kernel_times(&self.ctx.read(&t.readback, submission)?)),
            None => None,
        };
        let result: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
        nominal.copy_from_slice(&result[..k]);
        if job.aux.is_some() {
            for (e, r) in aux.iter_mut().zip(&result[k + 1..=2 * k]) {
                *e = r[0];
            }
        }
        let [min_cost, effective_samples, _, _] = result[k];
        Ok(Stats {
            min_cost: f64::from(min_cost),
            effective_samples: f64::from(effective_samples),
            kernels,
        })
    }

    fn time_kernels(&mut self, on: bool) -> bool {
        if !self
            .ctx
            .device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
        {
            return false;
        }
        self.timing = on.then(|| Timing::new(&self.ctx.device));
        true
    }

    fn resize(&mut self, params: &MppiParams) -> Result<(), GpuError> {
        let (samples, horizon) = problem_size(&self.ctx, params)?;
        let limits = self.ctx.device.limits();
        let config = self.kernels.config.clone().for_horizon(horizon);
        let buffers = Buffers::new(
            &self.ctx,
            samples,
            horizon,
            self.buffers.binding,
            self.buffers.params_words,
            &config,
            &limits,
        )?;
        if config != self.kernels.config {
            let binding = self.buffers.binding;
            self.kernels = Kernels::build(&self.ctx, self.objective, self.twin, binding, config)?;
        }
        self.bind_group = bind(&self.ctx, &self.kernels.layout, &buffers);
        self.buffers = buffers;
        (self.samples, self.horizon) = (samples, horizon);
        Ok(())
    }

    fn fan(&self, lambda: f32) -> Option<FanSource<'_>> {
        (self.kernels.config.paths == SampledPaths::Drawn).then_some(FanSource {
            paths: &self.buffers.paths,
            costs: &self.buffers.costs,
            min_cost: &self.buffers.scratch,
            samples: self.samples,
            horizon: self.horizon,
            lambda,
        })
    }

    fn samples(&mut self, samples: usize, horizon: usize) -> Result<Samples, GpuError> {
        let costs_bytes = self.read_buffer(&self.buffers.costs, None)?;
        let inputs_bytes =
            self.read_buffer(&self.buffers.inputs, Some(&self.kernels.store_inputs))?;
        let costs: &[f32] = bytemuck::cast_slice(&costs_bytes);
        let inputs: &[Input<f32>] = bytemuck::cast_slice(&inputs_bytes);
        let samples = samples.min(self.samples as usize);
        Ok(Samples {
            // The kernels write "infinite" costs (NaN included) as COST_INFINITE.
            costs: costs[..samples]
                .iter()
                .map(|&c| {
                    if c >= COST_INFINITE {
                        f64::INFINITY
                    } else {
                        f64::from(c)
                    }
                })
                .collect(),
            inputs: inputs[..samples * horizon].to_vec(),
        })
    }
}

impl GpuBackend {
    /// Writes one iteration's inputs: the iteration block, then the parameter buffer (the
    /// feasibility cost's and the objective's blocks, then the words).
    fn upload(
        &mut self,
        job: &Job<'_>,
        nominal: &[Input<f32>],
        aux: &[f32],
    ) -> Result<(), GpuError> {
        let k = self.horizon as usize;
        // The words: nominal rotor inputs (K vec4), the auxiliary nominal one per vec4 (zero
        // without one), the feasibility words (its frames) from word 8K, the objective's from a
        // multiple of four words (its frames are loaded as vec4s). Before them in the parameter
        // buffer: the feasibility cost's block and the objective's.
        self.words.clear();
        self.words.extend(nominal.iter().flatten());
        self.words
            .extend(aux.iter().flat_map(|&e| [e, 0.0, 0.0, 0.0]));
        self.words.resize(8 * k, 0.0);
        self.blocks.clear();
        job.feasibility
            .gpu_params(&mut self.blocks, &mut self.words);
        self.words.resize(self.words.len().next_multiple_of(4), 0.0);
        let objective_offset = self.words.len();
        job.objective.gpu_params(&mut self.blocks, &mut self.words);
        if self.blocks.len() > 4 * BLOCK_WORDS_MAX || !self.blocks.len().is_multiple_of(16) {
            return Err(GpuError::Limits(format!(
                "the {} objective's parameter blocks take {} bytes: at most {} in whole vec4s",
                self.objective,
                self.blocks.len(),
                4 * BLOCK_WORDS_MAX
            )));
        }
        self.params.clear();
        self.params.extend(
            self.blocks
                .chunks_exact(4)
                .map(|b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]])),
        );
        self.params.extend_from_slice(&self.words);
        self.prepare(
            BLOCK_WORDS_MAX + self.words.len(),
            job.aux.is_some(),
            job.objective.gpu_constants(),
        )?;
        let queue = &self.ctx.queue;
        let b = &self.buffers;
        queue.write_buffer(
            &b.iteration,
            0,
            bytemuck::bytes_of(&self.iteration_block(job, objective_offset)),
        );
        queue.write_buffer(&b.params, 0, bytemuck::cast_slice(&self.params));
        Ok(())
    }

    /// The iteration's kernels, one pass (or, timed, one pass each), and the result's copy out.
    fn encode(&self) -> wgpu::CommandEncoder {
        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("mppi iteration"),
            });
        let groups = [
            self.samples.div_ceil(ROLLOUT_WG),
            1,
            self.samples
                .div_ceil(REDUCE_CHUNK)
                .div_ceil(REDUCE_PARTIAL_WG),
            1,
        ];
        let dispatches = self.kernels.pipelines.iter().zip(groups);
        if let Some(t) = &self.timing {
            // A pass per kernel, each bracketed by its two timestamps.
            for (i, (pipeline, groups)) in (0..).zip(dispatches) {
                let mut pass = begin_pass(
                    &mut encoder,
                    "mppi iteration",
                    &self.bind_group,
                    Some(t.pass_writes(i)),
                );
                pass.set_pipeline(pipeline);
                pass.dispatch_workgroups(groups, 1, 1);
            }
            encoder.resolve_query_set(&t.queries, 0..Timing::QUERIES, &t.resolved, 0);
            encoder.copy_buffer_to_buffer(&t.resolved, 0, &t.readback, 0, t.resolved.size());
        } else {
            // One pass: a pass per kernel costs lavapipe about 0.07 ms more per iteration.
            let mut pass = begin_pass(&mut encoder, "mppi iteration", &self.bind_group, None);
            for (pipeline, groups) in dispatches {
                pass.set_pipeline(pipeline);
                pass.dispatch_workgroups(groups, 1, 1);
            }
        }
        encoder
    }
}
