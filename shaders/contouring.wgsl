// WGSL twin of src/objective/contouring.rs: the contouring objective (MPCC, paper eq. 10) with
// its progress state θ, v_θ driven by the auxiliary input Δv_θ. Implements the objective
// interface of shaders/README.md; parameters are written by `Contouring::gpu_params`: a header
// of CT_* words, then the reachable window of the arc-length table, 6 words per point
// (position, unit tangent) every ARC_STEP metres from the window's start.

const CT_THETA0: u32 = 0u;       // progress of the measured state, from the window's start
const CT_SPEED0: u32 = 1u;
const CT_DT: u32 = 2u;
const CT_POINTS_LEN: u32 = 3u;
const CT_LAG: u32 = 4u;
const CT_CONTOUR: u32 = 5u;
const CT_BODY_RATE: u32 = 6u;
const CT_PROGRESS_ACCEL: u32 = 7u;
const CT_THRUST_RATE: u32 = 8u;
const CT_PROGRESS: u32 = 9u;
const CT_SPEED_MAX: u32 = 10u;
const CT_POINTS: u32 = 12u;
// `ARC_STEP_M` of src/reference/path.rs.
const ARC_STEP: f32 = 0.02;

struct CtParams {
    dt: f32,
    points: u32,
    lag: f32,
    contour: f32,
    body_rate: f32,
    progress_accel: f32,
    thrust_rate: f32,
    progress: f32,
    speed_max: f32,
}

struct ObjectiveCarry {
    p: CtParams,
    theta: f32,
    speed: f32,
    cost: f32,
}

fn ct_point(i: u32) -> vec3f {
    let b = CT_POINTS + 6u * i;
    return vec3f(objective_param(b), objective_param(b + 1u), objective_param(b + 2u));
}

fn ct_tangent(i: u32) -> vec3f {
    let b = CT_POINTS + 6u * i + 3u;
    return vec3f(objective_param(b), objective_param(b + 1u), objective_param(b + 2u));
}

fn objective_start(x0: State) -> ObjectiveCarry {
    let p = CtParams(
        objective_param(CT_DT),
        u32(objective_param(CT_POINTS_LEN)),
        objective_param(CT_LAG),
        objective_param(CT_CONTOUR),
        objective_param(CT_BODY_RATE),
        objective_param(CT_PROGRESS_ACCEL),
        objective_param(CT_THRUST_RATE),
        objective_param(CT_PROGRESS),
        objective_param(CT_SPEED_MAX),
    );
    return ObjectiveCarry(p, objective_param(CT_THETA0), objective_param(CT_SPEED0), 0.0);
}

fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32) {
    let p = (*c).p;
    let speed = clamp((*c).speed + aux * p.dt, 0.0, p.speed_max);
    let theta = (*c).theta + speed * p.dt;
    (*c).speed = speed;
    (*c).theta = theta;
    // `ArcPath::sample`: linear interpolation of the table, tangent renormalised.
    let s = clamp(theta / ARC_STEP, 0.0, f32(p.points - 1u));
    let i = min(u32(floor(s)), p.points - 2u);
    let f = s - f32(i);
    let on_path = mix(ct_point(i), ct_point(i + 1u), f);
    let tangent = normalize(mix(ct_tangent(i), ct_tangent(i + 1u), f));
    let error = x.p - on_path;
    let lag = dot(error, tangent);
    let across = error - lag * tangent;
    (*c).cost += p.lag * lag * lag + p.contour * dot(across, across)
        + p.body_rate * dot(x.w, x.w) + p.progress_accel * aux * aux
        + p.thrust_rate * dot(u, u) - p.progress * speed;
}

fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32 {
    return c.cost;
}
