// WGSL twin of src/objective/contouring.rs: the contouring objective (MPCC, paper eq. 10) with
// its progress state θ, v_θ driven by the auxiliary input Δv_θ. Implements the objective
// interface of shaders/README.md; parameters are written by `Contouring::gpu_params`: the block
// `objective_block()`, and in the words the reachable window of the arc-length table, 6 words per
// point (position, unit tangent) every ARC_STEP metres from the window's start.

// `ContouringBlock` of src/objective/contouring.rs, field for field.
struct ObjectiveParams {
    theta0: f32, // progress of the measured state, from the window's start
    speed0: f32,
    dt: f32,
    points: u32, // points of the window
    lag: f32,
    contour: f32,
    body_rate: f32,
    progress_accel: f32,
    thrust_rate: f32,
    progress: f32,
    speed_max: f32,
    _pad0: u32,
}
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
    let b = 6u * i;
    return vec3f(objective_param(b), objective_param(b + 1u), objective_param(b + 2u));
}

fn ct_tangent(i: u32) -> vec3f {
    let b = 6u * i + 3u;
    return vec3f(objective_param(b), objective_param(b + 1u), objective_param(b + 2u));
}

fn objective_start(x0: State) -> ObjectiveCarry {
    let o = objective_block();
    let p = CtParams(
        o.dt,
        o.points,
        o.lag,
        o.contour,
        o.body_rate,
        o.progress_accel,
        o.thrust_rate,
        o.progress,
        o.speed_max,
    );
    return ObjectiveCarry(p, o.theta0, o.speed0, 0.0);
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
