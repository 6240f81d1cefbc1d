//! The GPU backend: the MPPI iteration as WGSL compute kernels on the shared wgpu device.
//!
//! Per iteration the host writes the iteration block (start state, model, noise keys), the nominal
//! sequence and the cost parameters, records four dispatches (rollout, minimum, partial sums,
//! final average) and a copy of the result into a mappable buffer, submits once and waits once.
//! Only the new nominal (K × 4) and three diagnostics come back; the sampled paths stay on the
//! GPU in a `STORAGE | VERTEX` buffer that a renderer on the same device draws directly.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::{Backend, Job, Samples, Stats};
use crate::gpu::{GpuContext, GpuError};
use crate::model::{Input, P, Q, QuadParams, T, V, W};
use crate::mppi::MppiParams;
use crate::objective::Objective;
use crate::render::FanSource;

/// Threads per workgroup of the rollout kernel (`@workgroup_size` in `shaders/mppi.wgsl`).
const ROLLOUT_WG: u32 = 64;
/// Samples per partial sum (`REDUCE_CHUNK` in `shaders/mppi.wgsl`).
const REDUCE_CHUNK: u32 = 64;

/// `COST_INFINITE` of `shaders/mppi.wgsl`: costs at or above it have weight zero.
const COST_INFINITE: f32 = 1e30;

/// The kernels that are the same for every objective; the objective's twin is appended.
const KERNEL_SOURCES: [&str; 5] = [
    include_str!("../../shaders/mppi.wgsl"),
    include_str!("../../shaders/model.wgsl"),
    include_str!("../../shaders/noise.wgsl"),
    include_str!("../../shaders/gate_geometry.wgsl"),
    include_str!("../../shaders/feasibility.wgsl"),
];

/// `Iteration` of `shaders/mppi.wgsl`, field for field.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct IterationBlock {
    /// Start state: p, v, q (w, x, y, z), ω, T, each padded to four words.
    x0: [[f32; 4]; 5],
    sigma: [f32; 4],
    /// `Model` of `shaders/model.wgsl`.
    model: [[f32; 4]; 5],
    samples: u32,
    horizon: u32,
    seed: u32,
    iteration: u32,
    hold_steps: u32,
    objective_offset: u32,
    inv_lambda: f32,
    dt: f32,
    /// The objective's auxiliary input: σ, min, max, 1 if it has one else 0.
    aux: [f32; 4],
}

/// The model constants as `Model` in `shaders/model.wgsl`, converted like the CPU's.
fn model_words(quad: &QuadParams) -> [[f32; 4]; 5] {
    let c = quad.constants::<f32>();
    let drag = c.drag.unwrap_or([0.0; 3]);
    [
        [c.torque_gain[0], c.torque_gain[1], c.torque_gain[2], 0.0],
        [c.gyro_gain[0], c.gyro_gain[1], c.gyro_gain[2], 0.0],
        [
            drag[0],
            drag[1],
            drag[2],
            f32::from(u8::from(c.drag.is_some())),
        ],
        [c.inv_mass, c.two_inv_mass, 0.0, c.gravity],
        [c.thrust_min, c.thrust_max, c.rate_max, 0.0],
    ]
}

/// Device buffers sized for `M` samples and `K` steps.
struct Buffers {
    iteration: wgpu::Buffer,
    nominal: wgpu::Buffer,
    params: wgpu::Buffer,
    params_words: usize,
    costs: wgpu::Buffer,
    inputs: wgpu::Buffer,
    paths: wgpu::Buffer,
    scratch: wgpu::Buffer,
    result: wgpu::Buffer,
    readback: wgpu::Buffer,
}

/// MPPI sampling, rollouts and update in WGSL compute kernels.
pub struct GpuBackend {
    ctx: Arc<GpuContext>,
    model: [[f32; 4]; 5],
    samples: u32,
    horizon: u32,
    layout: wgpu::BindGroupLayout,
    /// Rollout, minimum, partial sums, final average.
    pipelines: [wgpu::ComputePipeline; 4],
    buffers: Buffers,
    bind_group: wgpu::BindGroup,
    /// Reused for the cost parameters of each iteration.
    words: Vec<f32>,
}

impl GpuBackend {
    /// Builds the kernels for `objective`'s WGSL twin and buffers for `params` on `ctx`.
    ///
    /// # Errors
    /// The objective has no twin, a kernel fails to compile, or the problem exceeds the limits.
    pub fn new(
        ctx: Arc<GpuContext>,
        quad: &QuadParams,
        params: &MppiParams,
        objective: &dyn Objective,
    ) -> Result<Self, GpuError> {
        let twin = objective.wgsl().ok_or_else(|| GpuError::Shader {
            label: objective.name().to_owned(),
            message: "the objective has no WGSL twin; use the CPU backend".into(),
        })?;
        let (samples, horizon) = problem_size(&ctx, params)?;
        let limits = ctx.device.limits();
        let device = &ctx.device;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("mppi"),
            entries: &(0..8)
                .map(|binding| wgpu::BindGroupLayoutEntry {
                    binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match binding {
                            0..=2 => wgpu::BufferBindingType::Storage { read_only: true },
                            _ => wgpu::BufferBindingType::Storage { read_only: false },
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                })
                .collect::<Vec<_>>(),
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("mppi"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let source = KERNEL_SOURCES
            .iter()
            .chain(std::iter::once(&twin))
            .copied()
            .collect::<Vec<_>>()
            .join("\n");
        let label = format!("mppi kernels with the {} objective", objective.name());
        let pipelines = ctx.compile(&label, &source, |module| {
            ["rollout", "reduce_min", "reduce_partial", "reduce_final"].map(|entry| {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&pipeline_layout),
                    module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    cache: None,
                })
            })
        })?;
        let buffers = Buffers::new(&ctx, samples, horizon, 1024, &limits)?;
        let bind_group = bind(&ctx, &layout, &buffers);
        Ok(Self {
            model: model_words(quad),
            samples,
            horizon,
            layout,
            pipelines,
            buffers,
            bind_group,
            words: Vec::new(),
            ctx,
        })
    }

    fn iteration_block(&self, job: &Job<'_>, objective_offset: usize) -> IterationBlock {
        let x = job.x0;
        let pad3 = |i: usize| [x[i], x[i + 1], x[i + 2], 0.0];
        let p = job.params;
        IterationBlock {
            x0: [
                pad3(P),
                pad3(V),
                [x[Q], x[Q + 1], x[Q + 2], x[Q + 3]],
                pad3(W),
                [x[T], x[T + 1], x[T + 2], x[T + 3]],
            ],
            sigma: p.sigma.as_array(),
            model: self.model,
            samples: self.samples,
            horizon: self.horizon,
            seed: p.seed_u32(),
            iteration: job.iteration,
            hold_steps: p.noise_hold_steps as u32,
            objective_offset: objective_offset as u32,
            inv_lambda: (1.0 / p.lambda) as f32,
            dt: p.dt_s as f32,
            aux: job.aux.map_or([0.0; 4], |a| [a.sigma, a.min, a.max, 1.0]),
        }
    }

    /// Copies `buffer` (`COPY_SRC`) into a fresh mappable buffer and reads it.
    fn read_buffer(&self, buffer: &wgpu::Buffer) -> Result<Vec<u8>, GpuError> {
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

impl Buffers {
    fn new(
        ctx: &GpuContext,
        samples: u32,
        horizon: u32,
        params_words: usize,
        limits: &wgpu::Limits,
    ) -> Result<Self, GpuError> {
        use wgpu::BufferUsages as U;
        let (m, k) = (u64::from(samples), u64::from(horizon));
        let vec4 = 16u64;
        let groups = u64::from(samples.div_ceil(REDUCE_CHUNK));
        let largest = m * (k + 1) * vec4;
        if largest
            > limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size)
        {
            return Err(GpuError::Limits(format!(
                "the sampled paths need {largest} bytes, more than the device's {} per buffer",
                limits.max_storage_buffer_binding_size
            )));
        }
        let device = &ctx.device;
        let storage = |label: &str, size: u64, extra: wgpu::BufferUsages| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE | extra,
                mapped_at_creation: false,
            })
        };
        Ok(Self {
            iteration: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mppi iteration"),
                contents: bytemuck::bytes_of(&IterationBlock::zeroed()),
                usage: U::STORAGE | U::COPY_DST,
            }),
            nominal: storage("mppi nominal", 2 * k * vec4, U::COPY_DST),
            params: storage("mppi cost parameters", params_words as u64 * 4, U::COPY_DST),
            params_words,
            costs: storage(
                "mppi costs and auxiliary inputs",
                (m + m * k) * 4,
                U::COPY_SRC,
            ),
            inputs: storage("mppi sampled inputs", m * k * vec4, U::COPY_SRC),
            paths: storage("mppi sampled paths", largest, U::VERTEX | U::COPY_SRC),
            scratch: storage("mppi reduction", (1 + groups * (2 + 5 * k)) * 4, U::empty()),
            // The nominal, the diagnostics, the auxiliary nominal.
            result: storage("mppi result", (2 * k + 1) * vec4, U::COPY_SRC),
            readback: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("mppi result readback"),
                size: (2 * k + 1) * vec4,
                usage: U::MAP_READ | U::COPY_DST,
                mapped_at_creation: false,
            }),
        })
    }
}

fn bind(ctx: &GpuContext, layout: &wgpu::BindGroupLayout, b: &Buffers) -> wgpu::BindGroup {
    let buffers = [
        &b.iteration,
        &b.nominal,
        &b.params,
        &b.costs,
        &b.inputs,
        &b.paths,
        &b.scratch,
        &b.result,
    ];
    ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("mppi"),
        layout,
        entries: &buffers
            .iter()
            .enumerate()
            .map(|(i, buffer)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: buffer.as_entire_binding(),
            })
            .collect::<Vec<_>>(),
    })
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
        self.words.clear();
        job.feasibility.gpu_params(&mut self.words);
        let objective_offset = self.words.len();
        job.objective.gpu_params(&mut self.words);
        if self.words.len() > self.buffers.params_words {
            // Grown (more gates): new parameter buffer, new bind group; rare.
            let limits = self.ctx.device.limits();
            let words = self.words.len().next_power_of_two();
            self.buffers = Buffers::new(&self.ctx, self.samples, self.horizon, words, &limits)?;
            self.bind_group = bind(&self.ctx, &self.layout, &self.buffers);
        }
        let queue = &self.ctx.queue;
        let b = &self.buffers;
        queue.write_buffer(
            &b.iteration,
            0,
            bytemuck::bytes_of(&self.iteration_block(job, objective_offset)),
        );
        // Rotor inputs, then the auxiliary input one per vec4 (zero without one).
        let mut nominal_words: Vec<[f32; 4]> = nominal.to_vec();
        nominal_words.extend(aux.iter().map(|&e| [e, 0.0, 0.0, 0.0]));
        nominal_words.resize(2 * self.horizon as usize, [0.0; 4]);
        queue.write_buffer(&b.nominal, 0, bytemuck::cast_slice(&nominal_words));
        queue.write_buffer(&b.params, 0, bytemuck::cast_slice(&self.words));

        let mut encoder = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("mppi iteration"),
            });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("mppi iteration"),
                timestamp_writes: None,
            });
            pass.set_bind_group(0, &self.bind_group, &[]);
            let groups = [
                self.samples.div_ceil(ROLLOUT_WG),
                1,
                self.samples.div_ceil(REDUCE_CHUNK),
                1,
            ];
            for (pipeline, groups) in self.pipelines.iter().zip(groups) {
                pass.set_pipeline(pipeline);
                pass.dispatch_workgroups(groups, 1, 1);
            }
        }
        encoder.copy_buffer_to_buffer(&b.result, 0, &b.readback, 0, b.result.size());
        let submission = queue.submit([encoder.finish()]);
        let bytes = self.ctx.read(&b.readback, submission)?;
        let result: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
        let k = self.horizon as usize;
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
        })
    }

    fn resize(&mut self, params: &MppiParams) -> Result<(), GpuError> {
        let (samples, horizon) = problem_size(&self.ctx, params)?;
        let limits = self.ctx.device.limits();
        let buffers = Buffers::new(
            &self.ctx,
            samples,
            horizon,
            self.buffers.params_words,
            &limits,
        )?;
        self.bind_group = bind(&self.ctx, &self.layout, &buffers);
        self.buffers = buffers;
        (self.samples, self.horizon) = (samples, horizon);
        Ok(())
    }

    fn fan(&self, lambda: f32) -> Option<FanSource<'_>> {
        Some(FanSource {
            paths: &self.buffers.paths,
            costs: &self.buffers.costs,
            min_cost: &self.buffers.scratch,
            samples: self.samples,
            horizon: self.horizon,
            lambda,
        })
    }

    fn samples(&mut self, samples: usize, horizon: usize) -> Result<Samples, GpuError> {
        let costs_bytes = self.read_buffer(&self.buffers.costs)?;
        let inputs_bytes = self.read_buffer(&self.buffers.inputs)?;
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
