//! The device buffers of one problem size (`M` samples, `K` steps), the parameter block's
//! binding, the timestamp queries, and the bind group that hands them to the kernels.

use bytemuck::Zeroable;
use wgpu::util::DeviceExt;

use super::blocks::IterationBlock;
use super::kernels::{KernelConfig, ParamsBinding, REDUCE_CHUNK};
use crate::gpu::{GpuContext, GpuError};

/// Device buffers sized for `M` samples and `K` steps.
pub(super) struct Buffers {
    /// The iteration block (`it` in `shaders/mppi.wgsl`).
    pub(super) iteration: wgpu::Buffer,
    /// The parameter blocks, then the words: the nominal sequence and the costs' data (`params`
    /// in `shaders/mppi.wgsl`).
    pub(super) params: wgpu::Buffer,
    /// How `params` is bound, which the kernels were compiled for.
    pub(super) binding: ParamsBinding,
    /// Capacity of `params` in words.
    pub(super) params_words: usize,
    pub(super) costs: wgpu::Buffer,
    pub(super) inputs: wgpu::Buffer,
    pub(super) paths: wgpu::Buffer,
    pub(super) scratch: wgpu::Buffer,
    pub(super) result: wgpu::Buffer,
    pub(super) readback: wgpu::Buffer,
}

/// Timestamps at the start and end of each of the four kernels' passes, resolved and read back
/// with the result.
pub(super) struct Timing {
    pub(super) queries: wgpu::QuerySet,
    pub(super) resolved: wgpu::Buffer,
    pub(super) readback: wgpu::Buffer,
}

impl Timing {
    pub(super) const QUERIES: u32 = 8;

    pub(super) fn new(device: &wgpu::Device) -> Self {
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
    pub(super) fn pass_writes(&self, i: u32) -> wgpu::ComputePassTimestampWrites<'_> {
        wgpu::ComputePassTimestampWrites {
            query_set: &self.queries,
            beginning_of_pass_write_index: Some(2 * i),
            end_of_pass_write_index: Some(2 * i + 1),
        }
    }
}

impl Buffers {
    /// Buffers for `samples` × `horizon` and kernels built for `config`, the parameter block
    /// bound as `binding` with room for at least `params_words` (a storage block grows in powers
    /// of two).
    pub(super) fn new(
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
    pub(super) fn replace_params(
        &mut self,
        ctx: &GpuContext,
        binding: ParamsBinding,
        words: usize,
    ) {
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

pub(super) fn bind(
    ctx: &GpuContext,
    layout: &wgpu::BindGroupLayout,
    b: &Buffers,
) -> wgpu::BindGroup {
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
