// WGSL twin of src/objective/tracking.rs: the trajectory-tracking objective (paper eq. 9).
// Implements the objective interface of shaders/README.md; parameters are written by
// `Tracking::gpu_params`: the block `objective_block()`, and in the words K + 1 reference
// points of 16 words (p, v, q, ω, padding) at the rollout's step times.

// `TrackingBlock` of src/objective/tracking.rs, field for field.
struct ObjectiveParams {
    horizon: u32,
    position: f32,
    velocity: f32,
    attitude: f32,
    body_rate: f32,
    input: f32,
    terminal: f32,
    _pad0: u32,
}

// Words per reference point (`GPU_REF_WORDS` of src/objective/tracking.rs).
const TR_POINT_WORDS: u32 = 16u;

struct TrWeights {
    horizon: u32,
    position: f32,
    velocity: f32,
    attitude: f32,
    body_rate: f32,
    input: f32,
    terminal: f32,
}

struct ObjectiveCarry {
    w: TrWeights,
    cost: f32,
}

fn tr_state_cost(w: TrWeights, k: u32, x: State, scale: f32) -> f32 {
    let base = k * TR_POINT_WORDS;
    let rp = vec3f(objective_param(base), objective_param(base + 1u), objective_param(base + 2u));
    let rv = vec3f(objective_param(base + 3u), objective_param(base + 4u), objective_param(base + 5u));
    let rq = vec4f(
        objective_param(base + 6u), objective_param(base + 7u),
        objective_param(base + 8u), objective_param(base + 9u),
    );
    let rw = vec3f(objective_param(base + 10u), objective_param(base + 11u), objective_param(base + 12u));
    let dp = x.p - rp;
    let dv = x.v - rv;
    let dw = x.w - rw;
    let c = dot(x.q, rq);
    return scale * (w.position * dot(dp, dp) + w.velocity * dot(dv, dv)
        + w.attitude * (1.0 - c * c) + w.body_rate * dot(dw, dw));
}

fn objective_start(x0: State) -> ObjectiveCarry {
    let o = objective_block();
    let w = TrWeights(
        o.horizon,
        o.position,
        o.velocity,
        o.attitude,
        o.body_rate,
        o.input,
        o.terminal,
    );
    return ObjectiveCarry(w, tr_state_cost(w, 0u, x0, 1.0));
}

fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32) {
    let w = (*c).w;
    var scale = 1.0;
    if k == w.horizon {
        scale = w.terminal;
    }
    (*c).cost += w.input * dot(u, u) + tr_state_cost(w, k, x, scale);
}

fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32 {
    return c.cost;
}
