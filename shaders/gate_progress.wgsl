// WGSL twin of src/objective/gate_progress.rs: the reference-free gate-progress objective
// (paper eqs. 6-8) with temporally consistent gate switching and the Q_near term.
//
// Objective interface (every objective twin provides it; the rollout kernel calls it):
//   struct ObjectiveCarry                   what the cost carries from one step to the next
//   fn objective_start(x0: State) -> ObjectiveCarry
//   fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32)
//   fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32
// and reads its parameters with `objective_param(i)` (written by `GateProgress::gpu_params`);
// `objective_cost` may replay the sample from its positions `path_position(k)`, k ≤ steps.

const GP_GATES: u32 = 0u;
const GP_PASSED: u32 = 1u;
const GP_PREVIOUS: u32 = 2u;
const GP_LINEAR: u32 = 3u;
const GP_LINEAR_WEIGHT: u32 = 4u;
const GP_Q_NEAR: u32 = 5u;
const GP_NEAR_RADIUS: u32 = 6u;
const GP_LATERAL: u32 = 7u;
const GP_CENTER_WEIGHT: u32 = 8u;
const GP_MISS_PENALTY: u32 = 9u;
const GP_MISS_RADIUS: u32 = 10u;
const GP_DETOUR: u32 = 11u;
const GP_CLEARANCE: u32 = 12u;
const GP_FREE_RADIUS: u32 = 13u;
const GP_FRAMES: u32 = 16u;

// The scalar parameters, loaded once per sample (buffer loads are slow on lavapipe).
struct GpParams {
    gates: u32,
    previous: u32,
    linear: bool,
    linear_weight: f32,
    q_near: f32,
    near_radius: f32,
    lateral: bool,
    center_weight: f32,
    miss_penalty: f32,
    miss_radius: f32,
    detour: bool,
    clearance: f32,
    free_radius: f32,
}

fn gp_params() -> GpParams {
    return GpParams(
        u32(objective_param(GP_GATES)),
        u32(objective_param(GP_PREVIOUS)),
        objective_param(GP_LINEAR) != 0.0,
        objective_param(GP_LINEAR_WEIGHT),
        objective_param(GP_Q_NEAR),
        objective_param(GP_NEAR_RADIUS),
        objective_param(GP_LATERAL) != 0.0,
        objective_param(GP_CENTER_WEIGHT),
        objective_param(GP_MISS_PENALTY),
        objective_param(GP_MISS_RADIUS),
        objective_param(GP_DETOUR) != 0.0,
        objective_param(GP_CLEARANCE),
        objective_param(GP_FREE_RADIUS),
    );
}

// Frames after the start target that a rollout holds, so that passing them loads nothing (a
// frame load per lane costs lavapipe a sixth of the rollout). A further pass is rare (three
// gates in one horizon); `objective_cost` then replays the sample from its stored positions with
// the same arithmetic and a frame load per pass.
struct ObjectiveCarry {
    p: GpParams,
    start: u32, // gates the quadrotor has passed
    passes: u32,
    frame: Frame, // the target
    next: Frame,  // the gate after the start target
    after: Frame, // and the one after that
    a: vec3f,
    sa: f32,
    potential_a: f32,
    cost: f32,
    replay: bool,
}

fn gp_frame(gp: GpParams, passes: u32) -> Frame {
    return load_objective_frame(GP_FRAMES + (passes % gp.gates) * FRAME_WORDS);
}

fn gp_potential(gp: GpParams, f: Frame, p: vec3f) -> f32 {
    var d: f32;
    if gp.detour {
        d = distance_from_front(f, p, gp.clearance);
    } else {
        d = distance(p, f.center);
    }
    if gp.linear {
        return gp.linear_weight * d;
    }
    return d * d;
}

fn gp_near_cost(gp: GpParams, f: Frame, p: vec3f) -> f32 {
    let q_near = gp.q_near;
    let r = gp.near_radius;
    let d = p - f.center;
    let d2 = dot(d, d);
    if q_near == 0.0 || d2 >= r * r {
        return 0.0;
    }
    if !gp.lateral {
        return q_near * d2;
    }
    let axial = dot(f.normal, d);
    if axial >= 0.0 {
        return 0.0;
    }
    return q_near * (1.0 - d2 / (r * r)) * (d2 - axial * axial);
}

// The temporal rule: a pass at step k switches only if the previous nominal was still in front
// of the gate at that step (no previous plan, or the rule off: always).
fn gp_registers(gp: GpParams, f: Frame, k: u32) -> bool {
    let n = gp.previous;
    if n == 0u {
        return true;
    }
    let base = GP_FRAMES + gp.gates * FRAME_WORDS + min(k, n - 1u) * 4u;
    let previous = vec3f(objective_param(base), objective_param(base + 1u), objective_param(base + 2u));
    return signed_distance(f, previous) < 0.0;
}

// The carry at position `p` with `passes` gates passed.
fn gp_carry(gp: GpParams, passes: u32, p: vec3f) -> ObjectiveCarry {
    let f = gp_frame(gp, passes);
    return ObjectiveCarry(
        gp, passes, passes, f, gp_frame(gp, passes + 1u), gp_frame(gp, passes + 2u),
        p, signed_distance(f, p), gp_potential(gp, f, p), 0.0, false,
    );
}

fn objective_start(x0: State) -> ObjectiveCarry {
    return gp_carry(gp_params(), u32(objective_param(GP_PASSED)), x0.p);
}

// The cost of moving from the carry's position to `b` at step k; `following` is the frame that
// becomes the target if the current one is passed.
fn gp_advance(c: ptr<function, ObjectiveCarry>, k: u32, b: vec3f, following: Frame) {
    let gp = (*c).p;
    let f = (*c).frame;
    var sb = signed_distance(f, b);
    var potential_b = gp_potential(gp, f, b);
    (*c).cost += potential_b - (*c).potential_a + gp_near_cost(gp, f, (*c).a);
    if ((*c).sa < 0.0) != (sb < 0.0) {
        let crossing = classify_signed(f, (*c).a, b, (*c).sa, sb);
        if crossing.kind == CROSS_THROUGH {
            // Within the free radius (held inside the opening) every pass is alike.
            let corner2 = corner_radius2(f);
            let offset2 = max(crossing.offset * crossing.offset, min(gp.free_radius * gp.free_radius, corner2));
            (*c).cost += gp.center_weight * (offset2 - corner2);
            if gp_registers(gp, f, k) {
                (*c).passes += 1u;
                (*c).frame = following;
                sb = signed_distance(following, b);
                potential_b = gp_potential(gp, following, b);
            }
        } else if (crossing.kind == CROSS_BESIDE && crossing.offset <= gp.miss_radius)
            || crossing.kind == CROSS_WRONG_WAY {
            (*c).cost += gp.miss_penalty;
        }
    }
    (*c).a = b;
    (*c).sa = sb;
    (*c).potential_a = potential_b;
}

fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32) {
    // Passes alternate between the two held frames, which is exact for one or two gates and for
    // the first two passes on any track.
    var following = (*c).after;
    if (((*c).passes - (*c).start) & 1u) == 0u {
        following = (*c).next;
    }
    gp_advance(c, k, x.p, following);
    // A third pass on a track of three or more gates took `next` instead of the gate beyond.
    (*c).replay = (*c).replay || ((*c).passes - (*c).start > 2u && (*c).p.gates > 2u);
}

fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32 {
    if !c.replay {
        return c.cost;
    }
    var r = gp_carry(c.p, c.start, path_position(0u));
    var following = r.next;
    for (var k = 1u; k <= steps; k++) {
        let passes = r.passes;
        gp_advance(&r, k, path_position(k), following);
        if r.passes != passes {
            following = gp_frame(r.p, r.passes + 1u);
        }
    }
    return r.cost;
}
