// MPPI iteration on the GPU (paper eqs. 3-5): sampling and rollout, then the softmax weights and
// the weighted average, in four dispatches of one submit.
//
// Written for lavapipe as much as for GPUs. Lavapipe runs both sides of every branch and every
// storage-buffer load as a loop over the lanes, so:
// - the nominal and the cost parameters are a uniform buffer (a vector gather, or one scalar load
//   where the index is the same for all threads; a storage buffer only when a long horizon
//   outgrows the binding);
// - what is fixed for the life of the kernels (an objective with an auxiliary input, drag, a
//   renderer reading the paths, a horizon short enough for a private path, the objective's own
//   modes from `Objective::gpu_constants`) is a pipeline constant, so kernels carry no code
//   they never run;
// - each rollout keeps its positions in a private array, which lavapipe indexes as one vector
//   per step, and writes them to `paths` only for a renderer (or a horizon too long for it);
// - the iteration block is a storage buffer whose values each thread reads once into registers,
//   because lavapipe inlines uniforms that sit at a constant offset and feed a branch or a loop,
//   and recompiles the shader whenever they change (every `params` load has a run-time offset,
//   so it has none to inline: the blocks too are read through a run-time index, `it.blocks`);
// - no sample's inputs are stored: the weighted sums replay the few that carry weight;
// - the weighted sums use no barriers.
// Assembled by src/mppi/gpu/kernels.rs from the `params` declaration and the `OWN_PATH_CAPACITY` const
// it writes, this file, model.wgsl, noise.wgsl, gate_geometry.wgsl, feasibility.wgsl and the
// objective's twin.

struct Iteration {
    x0_p: vec4f,
    x0_v: vec4f,
    x0_q: vec4f,
    x0_w: vec4f,
    x0_t: vec4f,
    sigma: vec4f, // collective, roll, pitch, yaw (N/s)
    model: Model,
    samples: u32,
    horizon: u32,
    seed: u32,
    iteration: u32,
    hold_steps: u32,
    objective_offset: u32,
    inv_lambda: f32,
    dt: f32, // the first prediction step, s
    blocks: u32, // which element of `params.blocks` to read: 0, at run time (see `load_offsets`)
    dt_growth: f32, // ratio of each prediction step to the one before (1: uniform steps)
    _pad1: u32,
    _pad2: u32,
    aux: vec4f, // the objective's auxiliary input: σ, min, max, -
}

// The parameter blocks at the head of `params`: `FeasibilityBlock` of
// src/objective/feasibility.rs and the objective's (the struct `ObjectiveParams` its twin
// declares), each a `#[repr(C)]` struct on the host that these mirror field for field.
struct Blocks {
    feasibility: FeasibilityParams,
    objective: ObjectiveParams,
}

// Whether the objective samples an auxiliary input (Δv_θ of contouring).
override HAS_AUX: bool;
// Whether a renderer draws the fan from `paths` (else nothing reads them outside the rollout).
override STORE_PATHS: bool;
// Whether each rollout keeps its positions in a private array (horizons below
// OWN_PATH_CAPACITY, a const src/mppi/gpu/kernels.rs writes before this file): reading them back from
// `paths` costs lavapipe a per-lane loop per load, and storing them there a sixth of the rollout.
override OWN_PATH: bool;
// `WEIGHT_CUTOFF` of src/mppi/mod.rs: samples costing more than the best by this many λ weigh
// nothing in f32 sums (below e^-30 of its weight) and are left out of them.
override WEIGHT_CUTOFF: f32;

@group(0) @binding(0) var<storage, read> it: Iteration;
// The iteration block is `IterationBlock` of src/mppi/gpu/blocks.rs field for field (a test there
// compares the layouts of every block with its WGSL struct's).
// Binding 1, `params` (uniform where it fits, else storage; declared by src/mppi/gpu/kernels.rs
// as `struct Params { blocks: array<Blocks, 1>, words: array<vec4f, …> }`): the blocks, then the
// words: the nominal input sequence (K rotor-rate vectors, then the auxiliary input's K values in
// `.x`), the feasibility words (the nearby frames) from word 8K, then the objective's from word
// `it.objective_offset`.
// Per-sample total cost [m].
@group(0) @binding(2) var<storage, read_write> costs: array<f32>;
// Inputs that acted, sample-major: [m * K + k]; written by `store_inputs` only, on request.
@group(0) @binding(3) var<storage, read_write> inputs: array<vec4f>;
// Sampled positions, sample-major: [m * (K + 1) + k] (xyz, w = 1); the renderer's vertex buffer,
// written when STORE_PATHS or !OWN_PATH.
@group(0) @binding(4) var<storage, read_write> paths: array<vec4f>;
// Reduction scratch: [0] minimum cost, then per chunk of REDUCE_CHUNK samples (sum w, sum w², K
// weighted inputs as 4K words, K weighted auxiliary inputs).
@group(0) @binding(5) var<storage, read_write> scratch: array<f32>;
// Read back: K new nominal inputs, then (minimum cost, effective sample size, sum of weights),
// then the K new auxiliary nominal values in `.x`.
@group(0) @binding(6) var<storage, read_write> result: array<vec4f>;

// Offsets in `params` of the auxiliary nominal (in vec4s), the feasibility and the objective
// words (in words), read from the iteration block once per thread rather than at every
// parameter load: every entry point that reads them calls `load_offsets` first.
var<private> aux_base: u32;
var<private> feasibility_base: u32;
var<private> objective_base: u32;
var<private> blocks_index: u32;

fn load_offsets() {
    aux_base = it.horizon;
    feasibility_base = 8u * it.horizon;
    objective_base = it.objective_offset;
    blocks_index = it.blocks;
}

// The feasibility cost's parameter block (after `load_offsets`).
fn feasibility_block() -> FeasibilityParams {
    return params.blocks[blocks_index].feasibility;
}

// The objective's parameter block (after `load_offsets`).
fn objective_block() -> ObjectiveParams {
    return params.blocks[blocks_index].objective;
}

fn param(i: u32) -> f32 {
    return params.words[i >> 2u][i & 3u];
}

fn nominal_input(k: u32) -> vec4f {
    return params.words[k];
}

fn nominal_aux(k: u32) -> f32 {
    return params.words[aux_base + k].x;
}

// This sample's positions, k = 0..=K: a private copy (OWN_PATH) and / or its row of `paths`.
var<private> own_path: array<vec3f, OWN_PATH_CAPACITY>;
var<private> path_base: u32;

fn record_position(k: u32, p: vec3f) {
    if OWN_PATH {
        own_path[k] = p;
    }
    if STORE_PATHS || !OWN_PATH {
        paths[path_base + k] = vec4f(p, 1.0);
    }
}

// Position `k` of this sample's path (written earlier in the same thread).
fn path_position(k: u32) -> vec3f {
    if OWN_PATH {
        return own_path[k];
    }
    return paths[path_base + k].xyz;
}

// Costs at or above this are treated as infinite (weight zero), as the CPU does non-finite ones.
const COST_INFINITE: f32 = 1e30;
// `AUX_NOISE_KEY` of src/mppi/mod.rs: the auxiliary input's noise stream.
const AUX_NOISE_KEY: u32 = 0x80000000u;
// Threads of the minimum's workgroup; samples per partial sum (per thread of reduce_partial).
const REDUCE_WG: u32 = 256u;
const REDUCE_CHUNK: u32 = 64u;

// Noise directions of roll, pitch and yaw on the four rotors (the torque map's signs).
const MIX_ROLL = vec4f(1.0, 1.0, -1.0, -1.0);
const MIX_PITCH = vec4f(-1.0, 1.0, 1.0, -1.0);
const MIX_YAW = vec4f(1.0, -1.0, 1.0, -1.0);

fn objective_param(i: u32) -> f32 {
    return param(objective_base + i);
}

// A frame of `FRAME_WORDS` words from word `base` (a multiple of four) of `params`.
fn load_frame(base: u32) -> Frame {
    let v = base >> 2u;
    let a = params.words[v];
    let b = params.words[v + 1u];
    let c = params.words[v + 2u];
    let d = params.words[v + 3u];
    return Frame(a.xyz, vec3f(a.w, b.xy), vec3f(b.zw, c.x), c.yzw, d.x, d.y, d.z);
}

fn load_feasibility_frame(base: u32) -> Frame {
    return load_frame(feasibility_base + base);
}

fn load_objective_frame(base: u32) -> Frame {
    return load_frame(objective_base + base);
}

// What a thread needs to draw any sample's inputs, read from the iteration block once (each
// storage load is a loop over the lanes on lavapipe).
struct Sampling {
    collective: f32,
    roll: vec4f,
    pitch: vec4f,
    yaw: vec4f,
    seed: u32,
    iteration: u32,
    hold: u32,
    aux: vec4f,
}

fn load_sampling() -> Sampling {
    let s = it.sigma;
    return Sampling(s.x, s.y * MIX_ROLL, s.z * MIX_PITCH, s.w * MIX_YAW, it.seed, it.iteration, it.hold_steps, it.aux);
}

// Sample m's draws at horizon step k, from noise draw `noise_step`: the rotor rates before
// saturation, and the auxiliary input clamped to its range (a replay's step hands back the
// rates that acted in the same struct). Sample 0 is the nominal itself.
// The rollout and the replays of the reductions draw through this one function, so they agree.
struct Draw {
    rates: vec4f,
    aux: f32,
}

fn draw(s: Sampling, m: u32, k: u32, noise_step: u32) -> Draw {
    var u = nominal_input(k);
    var e = 0.0;
    if HAS_AUX {
        e = nominal_aux(k);
    }
    if m != 0u {
        let n = normals(s.seed, s.iteration, m, noise_step);
        u = u + (vec4f(n.x * s.collective) + n.y * s.roll + n.z * s.pitch + n.w * s.yaw);
        if HAS_AUX {
            e += normals(s.seed, s.iteration ^ AUX_NOISE_KEY, m, noise_step).x * s.aux.x;
        }
    }
    if HAS_AUX {
        e = clamp(e, s.aux.y, s.aux.z);
    }
    return Draw(u, e);
}

// Which noise draw a step uses: each is held for `hold` steps. Counted rather than divided (a
// vector integer division is eight scalar ones on a CPU adapter): (draw, steps it was held).
fn next_noise_step(clock: vec2u, hold: u32) -> vec2u {
    let held = clock.y + 1u;
    return select(vec2u(clock.x, held), vec2u(clock.x + 1u, 0u), held == hold);
}

// One thread per sample: draw its inputs around the nominal, roll it out, cost it. Only the
// cost is stored: the reductions replay the inputs of the few samples that carry weight
// (storing every sample's cost lavapipe 8-18 % of this kernel).
@compute @workgroup_size(64)
fn rollout(@builtin(global_invocation_id) gid: vec3u) {
    let m = gid.x;
    if m >= it.samples {
        return;
    }
    var h = it.dt;
    let model = it.model;
    let horizon = it.horizon;
    load_offsets();
    let sampling = load_sampling();
    var x = State(it.x0_p.xyz, it.x0_v.xyz, it.x0_q, it.x0_w.xyz, it.x0_t);
    var objective = objective_start(x);
    var feasibility = feasibility_start(x);
    path_base = m * (horizon + 1u);
    record_position(0u, x.p);
    var clock = vec2u(0u);
    for (var k = 0u; k < horizon; k++) {
        let d = draw(sampling, m, k, clock.x);
        let step = rk4_step(model, x, d.rates, h);
        h *= it.dt_growth;
        x = step.next;
        record_position(k + 1u, x.p);
        feasibility_step(&feasibility, x);
        objective_step(&objective, k + 1u, x, step.acted, d.aux);
        clock = next_noise_step(clock, sampling.hold);
    }
    let cost = feasibility_cost(feasibility, horizon) + objective_cost(objective, horizon);
    // NaN fails the comparison too, so it also becomes "infinite".
    costs[m] = select(COST_INFINITE, cost, cost < COST_INFINITE);
}

// Replays sample m's inputs step by step without its rollout: the rates that acted depend only
// on the draws and the thrusts, which the rates themselves integrate (exactly, as in rk4_step).
struct Replay {
    sample: u32,
    thrusts: vec4f,
    clock: vec2u,
    h: f32, // this step's length, growing as the rollout's
}

fn replay_start(m: u32) -> Replay {
    return Replay(m, it.x0_t, vec2u(0u), it.dt);
}

// Step k of the replay: the rotor rates that acted (as rk4_step's `acted`) and the auxiliary
// input.
fn replay_step(r: ptr<function, Replay>, s: Sampling, model: Model, k: u32) -> Draw {
    let d = draw(s, (*r).sample, k, (*r).clock.x);
    let sat = saturate_input(model, (*r).thrusts, d.rates, (*r).h);
    (*r).h *= it.dt_growth;
    (*r).thrusts = sat.reached;
    (*r).clock = next_noise_step((*r).clock, s.hold);
    return Draw(sat.rate, d.aux);
}

var<workgroup> shared_min: array<f32, REDUCE_WG>;

// One workgroup: the minimum cost into scratch[0].
@compute @workgroup_size(256)
fn reduce_min(@builtin(local_invocation_index) t: u32) {
    var lowest = COST_INFINITE;
    for (var m = t; m < it.samples; m += REDUCE_WG) {
        lowest = min(lowest, costs[m]);
    }
    shared_min[t] = lowest;
    workgroupBarrier();
    for (var width = REDUCE_WG / 2u; width > 0u; width /= 2u) {
        if t < width {
            shared_min[t] = min(shared_min[t], shared_min[t + width]);
        }
        workgroupBarrier();
    }
    if t == 0u {
        scratch[0] = shared_min[0];
    }
}

// Words of one chunk's partial sums in `scratch`: Σw, Σw², K weighted inputs, K weighted
// auxiliary inputs.
fn partial_words() -> u32 {
    return 2u + 5u * it.horizon;
}

fn weight(cost: f32, lowest: f32, inv_lambda: f32) -> f32 {
    let excess = (cost - lowest) * inv_lambda;
    return select(0.0, exp(-excess), carries_weight(cost, lowest, inv_lambda));
}

fn carries_weight(cost: f32, lowest: f32, inv_lambda: f32) -> bool {
    return cost < COST_INFINITE && (cost - lowest) * inv_lambda < WEIGHT_CUTOFF;
}

// One thread per REDUCE_CHUNK samples: sums the inputs of the chunk's samples within the cutoff,
// weighted by exp(-(c - min)/λ), in sample order, replaying each such sample's inputs; and w,
// w². The samples beyond the cutoff (nearly all) are skipped by a loop, which lavapipe leaves
// once no lane goes on (it would run a branch's body, masked).
// No barriers and no shared memory: on lavapipe a barrier costs more than this whole kernel.
@compute @workgroup_size(64)
fn reduce_partial(@builtin(global_invocation_id) gid: vec3u) {
    let samples = it.samples;
    let first = gid.x * REDUCE_CHUNK;
    if first >= samples {
        return;
    }
    load_offsets();
    let sampling = load_sampling();
    let model = it.model;
    let count = min(REDUCE_CHUNK, samples - first);
    let lowest = scratch[0];
    let inv_lambda = it.inv_lambda;
    let horizon = it.horizon;
    let words = partial_words();
    let base = 1u + gid.x * words;
    for (var i = 2u; i < words; i++) {
        scratch[base + i] = 0.0;
    }
    var sum = 0.0;
    var sum_sq = 0.0;
    for (var j = 0u; j < count; j++) {
        while j < count && !carries_weight(costs[first + j], lowest, inv_lambda) {
            j++;
        }
        if j == count {
            break;
        }
        let w = weight(costs[first + j], lowest, inv_lambda);
        sum += w;
        sum_sq += w * w;
        var replay = replay_start(first + j);
        for (var k = 0u; k < horizon; k++) {
            let d = replay_step(&replay, sampling, model, k);
            let at = base + 2u + 4u * k;
            scratch[at] += w * d.rates.x;
            scratch[at + 1u] += w * d.rates.y;
            scratch[at + 2u] += w * d.rates.z;
            scratch[at + 3u] += w * d.rates.w;
            if HAS_AUX {
                scratch[base + 2u + 4u * horizon + k] += w * d.aux;
            }
        }
    }
    scratch[base] = sum;
    scratch[base + 1u] = sum_sq;
}

// One thread per sample: its acted inputs into `inputs` (sample-major, [m * K + k]), for a host
// that asks for the samples (recording, tests); not part of an iteration.
@compute @workgroup_size(64)
fn store_inputs(@builtin(global_invocation_id) gid: vec3u) {
    let m = gid.x;
    if m >= it.samples {
        return;
    }
    load_offsets();
    let sampling = load_sampling();
    let model = it.model;
    let horizon = it.horizon;
    var replay = replay_start(m);
    for (var k = 0u; k < horizon; k++) {
        inputs[m * horizon + k] = replay_step(&replay, sampling, model, k).rates;
    }
}

// One workgroup: adds the partial sums in chunk order and writes the new nominal and the
// diagnostics. If no sample has a finite cost the nominal is kept.
@compute @workgroup_size(64)
fn reduce_final(@builtin(local_invocation_index) t: u32) {
    load_offsets();
    let chunks = (it.samples + REDUCE_CHUNK - 1u) / REDUCE_CHUNK;
    let words = partial_words();
    var sum = 0.0;
    for (var g = 0u; g < chunks; g++) {
        sum += scratch[1u + g * words];
    }
    for (var k = t; k < it.horizon; k += 64u) {
        var acc = vec4f(0.0);
        for (var g = 0u; g < chunks; g++) {
            let base = 1u + g * words + 2u + 4u * k;
            acc += vec4f(scratch[base], scratch[base + 1u], scratch[base + 2u], scratch[base + 3u]);
        }
        result[k] = select(nominal_input(k), acc / sum, sum > 0.0);
        if HAS_AUX {
            var acc_aux = 0.0;
            for (var g = 0u; g < chunks; g++) {
                acc_aux += scratch[1u + g * words + 2u + 4u * it.horizon + k];
            }
            result[it.horizon + 1u + k] = vec4f(select(nominal_aux(k), acc_aux / sum, sum > 0.0), 0.0, 0.0, 0.0);
        }
    }
    if t == 0u {
        var sum_sq = 0.0;
        for (var g = 0u; g < chunks; g++) {
            sum_sq += scratch[2u + g * words];
        }
        let ess = select(0.0, sum * sum / sum_sq, sum_sq > 0.0);
        result[it.horizon] = vec4f(scratch[0], ess, sum, 0.0);
    }
}
