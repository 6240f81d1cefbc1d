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

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::{Backend, Job, KernelTimes, Samples, Stats};
use crate::gpu::{GpuContext, GpuError};
use crate::model::{Input, P, Q, QuadParams, T, V, W};
use crate::mppi::MppiParams;
use crate::objective::Objective;
use crate::render::FanSource;

/// Threads per workgroup of the kernels with a thread per sample, the rollout and the input
/// replay (`@workgroup_size` in `shaders/mppi.wgsl`).
const ROLLOUT_WG: u32 = 64;
/// Samples per partial sum (`REDUCE_CHUNK` in `shaders/mppi.wgsl`), one thread each.
const REDUCE_CHUNK: u32 = 64;
/// Threads per workgroup of the partial sums, a thread per chunk.
const REDUCE_PARTIAL_WG: u32 = 64;

/// The positions a rollout can keep to itself (`OWN_PATH_CAPACITY`, declared in the kernels'
/// source from this value).
const OWN_PATH_CAPACITY: u32 = 64;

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
    /// The objective's auxiliary input: σ, min, max, -.
    aux: [f32; 4],
}

/// The model constants as `Model` in `shaders/model.wgsl`, converted like the CPU's.
fn model_words(quad: &QuadParams) -> [[f32; 4]; 5] {
    let c = quad.constants::<f32>();
    let drag = c.drag.unwrap_or([0.0; 3]);
    [
        [c.torque_gain[0], c.torque_gain[1], c.torque_gain[2], 0.0],
        [c.gyro_gain[0], c.gyro_gain[1], c.gyro_gain[2], 0.0],
        [drag[0], drag[1], drag[2], 0.0],
        [c.inv_mass, c.two_inv_mass, 0.0, c.gravity],
        [c.thrust_min, c.thrust_max, c.rate_max, 0.0],
    ]
}

/// How the kernels bind the parameter block (`params` in `shaders/mppi.wgsl`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ParamsBinding {
    /// A uniform array of this many `vec4f`: a load is a vector gather there, or one scalar load
    /// when every thread reads the same word.
    Uniform { vec4s: u32 },
    /// A storage array, for a block larger than the device's uniform binding (long horizons).
    Storage,
}

impl ParamsBinding {
    /// The WGSL declaration of `params`, prepended to the kernel source.
    fn declaration(self) -> String {
        match self {
            Self::Uniform { vec4s } => {
                format!("@group(0) @binding(1) var<uniform> params: array<vec4f, {vec4s}>;\n")
            }
            Self::Storage => {
                "@group(0) @binding(1) var<storage, read> params: array<vec4f>;\n".into()
            }
        }
    }

    fn binding_type(self) -> wgpu::BufferBindingType {
        match self {
            Self::Uniform { .. } => wgpu::BufferBindingType::Uniform,
            Self::Storage => wgpu::BufferBindingType::Storage { read_only: true },
        }
    }

    /// Whether a block of `words` fits.
    fn holds(self, words: usize) -> bool {
        match self {
            Self::Uniform { vec4s } => words <= 4 * vec4s as usize,
            Self::Storage => true,
        }
    }
}

/// What the kernels are compiled for, as pipeline constants of `shaders/mppi.wgsl`, so that they
/// carry no code for what they never run (lavapipe executes both sides of every branch).
#[derive(Clone, Debug, PartialEq)]
struct KernelConfig {
    /// The objective samples an auxiliary input (`HAS_AUX`).
    has_aux: bool,
    /// The objective twin's own pipeline constants ([`Objective::gpu_constants`]).
    objective_constants: Vec<(&'static str, f64)>,
    /// The model has drag (`HAS_DRAG`).
    has_drag: bool,
    /// Whether a renderer reads the sampled positions (`STORE_PATHS`).
    paths: SampledPaths,
    /// Each rollout keeps its positions in a private array (`OWN_PATH`).
    own_path: bool,
}

impl KernelConfig {
    /// This configuration for a horizon of `horizon` steps.
    fn for_horizon(self, horizon: u32) -> Self {
        Self {
            own_path: horizon < OWN_PATH_CAPACITY,
            ..self
        }
    }

    /// Whether the `paths` buffer must hold every sample's positions.
    fn writes_paths(&self) -> bool {
        self.paths == SampledPaths::Drawn || !self.own_path
    }
}

/// The compiled kernels and their layout (for the parameter binding of [`Buffers::binding`]).
struct Kernels {
    layout: wgpu::BindGroupLayout,
    /// Rollout, minimum, partial sums, final average.
    pipelines: [wgpu::ComputePipeline; 4],
    /// Every sample's acted inputs into `inputs`, on request.
    store_inputs: wgpu::ComputePipeline,
    config: KernelConfig,
}

impl Kernels {
    /// Compiles the kernels with the objective's `twin` for `config`.
    fn build(
        ctx: &GpuContext,
        objective: &str,
        twin: &str,
        params: ParamsBinding,
        config: KernelConfig,
    ) -> Result<Self, GpuError> {
        let device = &ctx.device;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("mppi"),
            entries: &(0..BINDINGS)
                .map(|binding| wgpu::BindGroupLayoutEntry {
                    binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match binding {
                            0 => wgpu::BufferBindingType::Storage { read_only: true },
                            1 => params.binding_type(),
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
        let capacity = format!("const OWN_PATH_CAPACITY: u32 = {OWN_PATH_CAPACITY}u;\n");
        let source = [params.declaration().as_str(), capacity.as_str()]
            .into_iter()
            .chain(KERNEL_SOURCES)
            .chain(std::iter::once(twin))
            .collect::<Vec<_>>()
            .join("\n");
        let flag = |on: bool| f64::from(u8::from(on));
        let constants: Vec<(&str, f64)> = [
            ("HAS_AUX", flag(config.has_aux)),
            ("HAS_DRAG", flag(config.has_drag)),
            ("STORE_PATHS", flag(config.paths == SampledPaths::Drawn)),
            ("OWN_PATH", flag(config.own_path)),
            ("WEIGHT_CUTOFF", super::WEIGHT_CUTOFF),
        ]
        .into_iter()
        .chain(config.objective_constants.iter().copied())
        .collect();
        let label = format!("mppi kernels with the {objective} objective");
        let [
            rollout,
            reduce_min,
            reduce_partial,
            reduce_final,
            store_inputs,
        ] = ctx.compile(&label, &source, |module| {
            [
                "rollout",
                "reduce_min",
                "reduce_partial",
                "reduce_final",
                "store_inputs",
            ]
            .map(|entry| {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&pipeline_layout),
                    module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &constants,
                        ..Default::default()
                    },
                    cache: None,
                })
            })
        })?;
        Ok(Self {
            layout,
            pipelines: [rollout, reduce_min, reduce_partial, reduce_final],
            store_inputs,
            config,
        })
    }
}

/// Bindings of the kernels: iteration, params, costs, inputs, paths, scratch, result.
const BINDINGS: u32 = 7;

/// Device buffers sized for `M` samples and `K` steps.
struct Buffers {
    iteration: wgpu::Buffer,
    /// The nominal sequence, then the cost parameters (`params` in `shaders/mppi.wgsl`).
    params: wgpu::Buffer,
    /// How `params` is bound, which the kernels were compiled for.
    binding: ParamsBinding,
    /// Capacity of `params` in words.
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
    objective: &'static str,
    twin: &'static str,
    model: [[f32; 4]; 5],
    samples: u32,
    horizon: u32,
    kernels: Kernels,
    buffers: Buffers,
    bind_group: wgpu::BindGroup,
    /// Reused for the parameter block of each iteration.
    words: Vec<f32>,
    /// Timestamp queries around each kernel, while they are timed.
    timing: Option<Timing>,
}

/// Timestamps at the start and end of each of the four kernels' passes, resolved and read back
/// with the result.
struct Timing {
    queries: wgpu::QuerySet,
    resolved: wgpu::Buffer,
    readback: wgpu::Buffer,
}

impl Timing {
    const QUERIES: u32 = 8;

    fn new(device: &wgpu::Device) -> Self {
        let size = u64::from(Self::QUERIES) * 8;
        Self {
            queries: device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("mppi kernel timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: Self::QUERIES,
            }),
            resolved: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("mppi kernel timestamps"),
                size,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            readback: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("mppi kernel timestamps readback"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
        }
    }

    /// The pass of kernel `i`, bracketed by its two timestamps.
    fn pass_writes(&self, i: u32) -> wgpu::ComputePassTimestampWrites<'_> {
        wgpu::ComputePassTimestampWrites {
            query_set: &self.queries,
            beginning_of_pass_write_index: Some(2 * i),
            end_of_pass_write_index: Some(2 * i + 1),
        }
    }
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
            model: model_words(quad),
            samples,
            horizon,
            kernels,
            buffers,
            bind_group,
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
            aux: job.aux.map_or([0.0; 4], |a| [a.sigma, a.min, a.max, 0.0]),
        }
    }

    /// Makes the kernels and buffers ready for a parameter block of `words` and an objective
    /// with (`has_aux`) or without an auxiliary input and with `objective_constants`: rare
    /// rebuilds, e.g. a storage block once a long horizon outgrows the uniform binding (kept from
    /// then on, so it never alternates), or a retuned mode of the objective.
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

impl Buffers {
    /// Buffers for `samples` × `horizon` and kernels built for `config`, the parameter block
    /// bound as `binding` with room for at least `params_words` (a storage block grows in powers
    /// of two).
    fn new(
        ctx: &GpuContext,
        samples: u32,
        horizon: u32,
        binding: ParamsBinding,
        params_words: usize,
        config: &KernelConfig,
        limits: &wgpu::Limits,
    ) -> Result<Self, GpuError> {
        use wgpu::BufferUsages as U;
        let (m, k) = (u64::from(samples), u64::from(horizon));
        let vec4 = 16u64;
        let chunks = u64::from(samples.div_ceil(REDUCE_CHUNK));
        let paths_bytes = m * (k + 1) * vec4;
        let (largest, what) = if config.writes_paths() {
            (paths_bytes, "sampled paths")
        } else {
            (m * k * vec4, "sampled inputs")
        };
        if largest
            > limits
                .max_storage_buffer_binding_size
                .min(limits.max_buffer_size)
        {
            return Err(GpuError::Limits(format!(
                "the {what} need {largest} bytes, more than the device's {} per buffer",
                limits.max_storage_buffer_binding_size
            )));
        }
        let device = &ctx.device;
        let (params, params_words) = params_buffer(ctx, binding, params_words);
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
            params,
            binding,
            params_words,
            costs: storage("mppi costs", m * 4, U::COPY_SRC),
            // Written only when the host asks for the samples.
            inputs: storage("mppi sampled inputs", m * k * vec4, U::COPY_SRC),
            // Unread without a renderer while the rollouts keep their paths to themselves.
            paths: storage(
                "mppi sampled paths",
                if config.writes_paths() {
                    paths_bytes
                } else {
                    vec4
                },
                U::VERTEX | U::COPY_SRC,
            ),
            scratch: storage("mppi reduction", (1 + chunks * (2 + 5 * k)) * 4, U::empty()),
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

    /// A new parameter block bound as `binding` with room for `words`; the other buffers stay.
    fn replace_params(&mut self, ctx: &GpuContext, binding: ParamsBinding, words: usize) {
        (self.params, self.params_words) = params_buffer(ctx, binding, words);
        self.binding = binding;
    }
}

/// The parameter block for `binding` with room for at least `words`, and its capacity in words:
/// the whole declared array for a uniform binding, a power of two for a storage one.
fn params_buffer(ctx: &GpuContext, binding: ParamsBinding, words: usize) -> (wgpu::Buffer, usize) {
    use wgpu::BufferUsages as U;
    let (capacity, usage) = match binding {
        ParamsBinding::Uniform { vec4s } => (4 * vec4s as usize, U::UNIFORM),
        ParamsBinding::Storage => (words.max(1024).next_power_of_two(), U::STORAGE),
    };
    let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("mppi nominal and cost parameters"),
        size: capacity as u64 * 4,
        usage: usage | U::COPY_DST,
        mapped_at_creation: false,
    });
    (buffer, capacity)
}

/// A compute pass labelled `label` with the kernels' bind group set.
fn begin_pass<'e>(
    encoder: &'e mut wgpu::CommandEncoder,
    label: &str,
    bind_group: &wgpu::BindGroup,
    timestamp_writes: Option<wgpu::ComputePassTimestampWrites<'_>>,
) -> wgpu::ComputePass<'e> {
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: Some(label),
        timestamp_writes,
    });
    pass.set_bind_group(0, bind_group, &[]);
    pass
}

fn bind(ctx: &GpuContext, layout: &wgpu::BindGroupLayout, b: &Buffers) -> wgpu::BindGroup {
    let buffers = [
        &b.iteration,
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
        // The parameter block: nominal rotor inputs (K vec4), the auxiliary nominal one per vec4
        // (zero without one), the feasibility parameters from word 8K, the objective's from a
        // multiple of four words (its frames are loaded as vec4s).
        let k = self.horizon as usize;
        self.words.clear();
        self.words.extend(nominal.iter().flatten());
        self.words
            .extend(aux.iter().flat_map(|&e| [e, 0.0, 0.0, 0.0]));
        self.words.resize(8 * k, 0.0);
        job.feasibility.gpu_params(&mut self.words);
        self.words.resize(self.words.len().next_multiple_of(4), 0.0);
        let objective_offset = self.words.len();
        job.objective.gpu_params(&mut self.words);
        self.prepare(
            self.words.len(),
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
        queue.write_buffer(&b.params, 0, bytemuck::cast_slice(&self.words));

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
