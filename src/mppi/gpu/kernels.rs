//! The kernels: the WGSL source assembled from `shaders/`, the pipeline constants it is compiled
//! for, the compiled pipelines and their bind group layout.

use super::SampledPaths;
use crate::gpu::{GpuContext, GpuError};

/// Threads per workgroup of the kernels with a thread per sample, the rollout and the input
/// replay (`@workgroup_size` in `shaders/mppi.wgsl`).
pub(super) const ROLLOUT_WG: u32 = 64;
/// Samples per partial sum (`REDUCE_CHUNK` in `shaders/mppi.wgsl`), one thread each.
pub(super) const REDUCE_CHUNK: u32 = 64;
/// Threads per workgroup of the partial sums, a thread per chunk.
pub(super) const REDUCE_PARTIAL_WG: u32 = 64;

/// The positions a rollout can keep to itself (`OWN_PATH_CAPACITY`, declared in the kernels'
/// source from this value).
pub(super) const OWN_PATH_CAPACITY: u32 = 64;

const KERNEL_SOURCES: [&str; 5] = [
    include_str!("../../../shaders/mppi.wgsl"),
    include_str!("../../../shaders/model.wgsl"),
    include_str!("../../../shaders/noise.wgsl"),
    include_str!("../../../shaders/gate_geometry.wgsl"),
    include_str!("../../../shaders/feasibility.wgsl"),
];

/// How the kernels bind the parameter block (`params` in `shaders/mppi.wgsl`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum ParamsBinding {
    /// A uniform array of this many `vec4f`: a load is a vector gather there, or one scalar load
    /// when every thread reads the same word.
    Uniform { vec4s: u32 },
    /// A storage array, for a block larger than the device's uniform binding (long horizons).
    Storage,
}

/// Words the parameter buffer keeps for the blocks before its words (`Blocks` in
/// `shaders/mppi.wgsl`: the feasibility cost's and the objective's, 48 words at most now).
pub(super) const BLOCK_WORDS_MAX: usize = 64;

impl ParamsBinding {
    /// The WGSL declaration of `params`, prepended to the kernel source: the blocks, then the
    /// words (a uniform binding declares as many as fit beside the largest blocks).
    fn declaration(self) -> String {
        let (space, words) = match self {
            Self::Uniform { vec4s } => (
                "uniform",
                format!("array<vec4f, {}>", vec4s as usize - BLOCK_WORDS_MAX / 4),
            ),
            Self::Storage => ("storage, read", "array<vec4f>".to_owned()),
        };
        format!(
            "struct Params {{ blocks: array<Blocks, 1>, words: {words} }}\n\
             @group(0) @binding(1) var<{space}> params: Params;\n"
        )
    }

    fn binding_type(self) -> wgpu::BufferBindingType {
        match self {
            Self::Uniform { .. } => wgpu::BufferBindingType::Uniform,
            Self::Storage => wgpu::BufferBindingType::Storage { read_only: true },
        }
    }

    /// Whether a block of `words` fits (room for the largest blocks included).
    pub(super) fn holds(self, words: usize) -> bool {
        match self {
            Self::Uniform { vec4s } => words <= 4 * vec4s as usize,
            Self::Storage => true,
        }
    }
}

/// What the kernels are compiled for, as pipeline constants of `shaders/mppi.wgsl`, so that they
/// carry no code for what they never run (lavapipe executes both sides of every branch).
#[derive(Clone, Debug, PartialEq)]
pub(super) struct KernelConfig {
    /// The objective samples an auxiliary input (`HAS_AUX`).
    pub(super) has_aux: bool,
    /// The objective twin's own pipeline constants ([`Objective::gpu_constants`]).
    pub(super) objective_constants: Vec<(&'static str, f64)>,
    /// The model has drag (`HAS_DRAG`).
    pub(super) has_drag: bool,
    /// Whether a renderer reads the sampled positions (`STORE_PATHS`).
    pub(super) paths: SampledPaths,
    /// Each rollout keeps its positions in a private array (`OWN_PATH`).
    pub(super) own_path: bool,
}

impl KernelConfig {
    /// This configuration for a horizon of `horizon` steps.
    pub(super) fn for_horizon(self, horizon: u32) -> Self {
        Self {
            own_path: horizon < OWN_PATH_CAPACITY,
            ..self
        }
    }

    /// Whether the `paths` buffer must hold every sample's positions.
    pub(super) fn writes_paths(&self) -> bool {
        self.paths == SampledPaths::Drawn || !self.own_path
    }
}

/// The compiled kernels and their layout (for the parameter binding of [`Buffers::binding`]).
pub(super) struct Kernels {
    pub(super) layout: wgpu::BindGroupLayout,
    /// Rollout, minimum, partial sums, final average.
    pub(super) pipelines: [wgpu::ComputePipeline; 4],
    /// Every sample's acted inputs into `inputs`, on request.
    pub(super) store_inputs: wgpu::ComputePipeline,
    pub(super) config: KernelConfig,
}

impl Kernels {
    /// Compiles the kernels with the objective's `twin` for `config`.
    pub(super) fn build(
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
        let source = kernel_source(params, twin);
        let flag = |on: bool| f64::from(u8::from(on));
        let constants: Vec<(&str, f64)> = [
            ("HAS_AUX", flag(config.has_aux)),
            ("HAS_DRAG", flag(config.has_drag)),
            ("STORE_PATHS", flag(config.paths == SampledPaths::Drawn)),
            ("OWN_PATH", flag(config.own_path)),
            ("WEIGHT_CUTOFF", crate::mppi::WEIGHT_CUTOFF),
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

/// The kernels' WGSL: the `params` declaration for `params`, the `OWN_PATH_CAPACITY` const, the
/// shared kernels and the objective's `twin`.
pub(super) fn kernel_source(params: ParamsBinding, twin: &str) -> String {
    let capacity = format!("const OWN_PATH_CAPACITY: u32 = {OWN_PATH_CAPACITY}u;\n");
    [params.declaration().as_str(), capacity.as_str()]
        .into_iter()
        .chain(KERNEL_SOURCES)
        .chain(std::iter::once(twin))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Bindings of the kernels: iteration, params, costs, inputs, paths, scratch, result.
pub(super) const BINDINGS: u32 = 7;

/// A compute pass labelled `label` with the kernels' bind group set.
pub(super) fn begin_pass<'e>(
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
