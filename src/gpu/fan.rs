//! The handle a renderer draws the fan of sampled trajectories through: the GPU backend's own
//! path and cost buffers on the shared device, which the solver hands out
//! (`Controller::fan`) and the renderer reads, so neither depends on the other.

/// Where the fan of sampled trajectories lives on the GPU (the GPU backend's buffers).
#[derive(Clone, Copy, Debug)]
pub struct FanSource<'a> {
    /// Sampled positions, `[m · (K + 1) + k]` as `vec4<f32>`.
    pub paths: &'a wgpu::Buffer,
    /// Per-sample costs.
    pub costs: &'a wgpu::Buffer,
    /// A buffer whose first `f32` is the iteration's minimum cost.
    pub min_cost: &'a wgpu::Buffer,
    /// Number of samples M.
    pub samples: u32,
    /// Horizon K.
    pub horizon: u32,
    /// Softmax temperature λ, for the weights the colours show.
    pub lambda: f32,
}
