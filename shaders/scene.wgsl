// The 3D scene of the viewer and of `gui --screenshot`: coloured lines (floor grid, gates, drone,
// trail, prediction) and the fan of sampled trajectories, read straight from the MPPI kernels'
// path and cost buffers on the same device (no copy through the CPU).

struct Camera {
    view_proj: mat4x4f,
}

@group(0) @binding(0) var<uniform> camera: Camera;

struct LineOut {
    @builtin(position) position: vec4f,
    @location(0) color: vec4f,
}

@vertex
fn vs_line(@location(0) p: vec3f, @location(1) color: vec4f) -> LineOut {
    return LineOut(camera.view_proj * vec4f(p, 1.0), color);
}

@fragment
fn fs_color(v: LineOut) -> @location(0) vec4f {
    return v.color;
}

struct Fan {
    horizon: u32,
    // Every `stride`-th sample is drawn (1: all M).
    stride: u32,
    inv_lambda: f32,
    _pad: f32,
}

@group(1) @binding(0) var<uniform> fan: Fan;
// `paths` of shaders/mppi.wgsl: [m * (K + 1) + k], xyz.
@group(1) @binding(1) var<storage, read> paths: array<vec4f>;
@group(1) @binding(2) var<storage, read> costs: array<f32>;
// `scratch` of shaders/mppi.wgsl: [0] is the iteration's minimum cost.
@group(1) @binding(3) var<storage, read> scratch: array<f32>;

// One instance per drawn sample, two vertices per segment of its path; coloured by its softmax
// weight exp(-(J - J_min)/λ): heavy samples bright orange, the rest faint blue.
@vertex
fn vs_fan(@builtin(vertex_index) v: u32, @builtin(instance_index) i: u32) -> LineOut {
    let m = i * fan.stride;
    let k = v / 2u + v % 2u;
    let p = paths[m * (fan.horizon + 1u) + k].xyz;
    let w = exp(-max(costs[m] - scratch[0], 0.0) * fan.inv_lambda);
    let heavy = clamp(pow(w, 0.25), 0.0, 1.0);
    let color = mix(vec4f(0.25, 0.45, 1.0, 0.06), vec4f(1.0, 0.6, 0.1, 0.8), heavy);
    return LineOut(camera.view_proj * vec4f(p, 1.0), color);
}
