// WGSL twin of src/objective/gate_progress/ (mod.rs, cost_to_go.rs, time_to_go.rs): the
// reference-free gate-progress objective (paper eqs. 6-8) with temporally consistent gate
// switching and the Q_near term.
//
// Objective interface (every objective twin provides it; the rollout kernel calls it):
//   struct ObjectiveCarry                   what the cost carries from one step to the next
//   fn objective_start(x0: State) -> ObjectiveCarry
//   fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32)
//   fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32
//   struct ObjectiveParams                  its parameter block, read as `objective_block()`
// and reads its words with `objective_param(i)` (both written by `GateProgress::gpu_params`: the
// frames, one word per gate of handovers padded to a multiple of four, the previous nominal's
// positions, and with the cost-to-go its table (four words a row) and the prediction steps' start
// times); `objective_cost` may replay the sample from its positions `path_position(k)`, k ≤ steps.

// `GateProgressBlock` of src/objective/gate_progress/mod.rs, field for field.
struct ObjectiveParams {
    gates: u32,
    passed: u32,   // the quadrotor's target gate
    previous: u32, // the previous nominal's positions in the words (0: no temporal rule)
    linear_weight: f32,
    q_near: f32,
    near_radius: f32,
    center_weight: f32,
    miss_penalty: f32,
    miss_radius: f32,
    clearance: f32,
    free_radius: f32,
    time_weight: f32,
    time_accel: f32,
    time_aim: f32,
    ctg_weight: f32,
    ctg_accel: f32,
    ctg_gravity: f32,
    ctg_rows: u32, // the cost-to-go's table in the words, after the previous nominal (0: off)
    passes_left: u32, // the gates the race still has to pass (u32 max: no end)
    _pad1: u32,
}

// The modes, as pipeline constants (`GateProgress::gpu_constants`): lavapipe runs both sides of
// every branch, so a run-time switch would cost every step the arithmetic of the mode not chosen.
// Linear progress (else squared distance), the lateral Q_near (else the distance form), progress
// around the frame for states behind the gate (else the straight distance), the time-to-go of the
// horizon's last state (else none).
override GP_LINEAR: bool;
override GP_LATERAL: bool;
override GP_DETOUR: bool;
override GP_TIME: bool;
// The point-mass cost-to-go of the horizon's last state (src/objective/gate_progress/cost_to_go.rs).
override GP_CTG: bool;

// The scalar parameters, loaded once per sample (buffer loads are slow on lavapipe).
struct GpParams {
    gates: u32,
    previous: u32,
    linear_weight: f32,
    q_near: f32,
    near_radius: f32,
    center_weight: f32,
    miss_penalty: f32,
    miss_radius: f32,
    clearance: f32,
    free_radius: f32,
    time_weight: f32,
    time_accel: f32,
    time_aim: f32,
}

fn gp_params() -> GpParams {
    let o = objective_block();
    return GpParams(
        o.gates,
        o.previous,
        o.linear_weight,
        o.q_near,
        o.near_radius,
        o.center_weight,
        o.miss_penalty,
        o.miss_radius,
        o.clearance,
        o.free_radius,
        o.time_weight,
        o.time_accel,
        o.time_aim,
    );
}

// The gate objective needs only positions (and, with the time-to-go, the last velocity, which the
// step hook keeps), so it runs after the rollout, over the positions the rollout kept
// (`path_position`). Its steps are of
// two kinds: those that stay on one side of the target's plane (progress and Q_near only) and
// the few that change side (pass, miss, switch). A loop over the first kind stops at the second,
// so each sample classifies its crossings only: lavapipe leaves a loop once no lane goes on,
// while it would run a per-step branch's body, masked, at every step.
struct ObjectiveCarry {
    start: u32,    // the quadrotor's target gate (gates passed, modulo the gates)
    velocity: vec3f, // the last step's velocity, for the time-to-go
}

// The progress bookkeeping of one sample.
struct Progress {
    p: GpParams,
    passes: u32,      // the sample's target: `start` plus the gates it passed (modulo the gates)
    frame: Frame,     // the target
    following: Frame, // the gate after it
    handover: f32,    // what a switch away from the target charges (`GateProgress::handover`)
    a: vec3f,
    sa: f32,
    potential_a: f32,
    cost: f32,
}

fn gp_frame(gp: GpParams, passes: u32) -> Frame {
    return load_objective_frame((passes % gp.gates) * FRAME_WORDS);
}

// The handovers follow the frames, one word per gate, padded to a multiple of four.
fn gp_handover(gp: GpParams, passes: u32) -> f32 {
    return objective_param(gp.gates * FRAME_WORDS + passes % gp.gates);
}

fn gp_potential(gp: GpParams, f: Frame, p: vec3f) -> f32 {
    if GP_DETOUR {
        return gp_potential_of(gp, distance_from_front(f, p, gp.clearance));
    }
    return gp_potential_of(gp, distance(p, f.center));
}

// The potential of a progress distance `d`.
fn gp_potential_of(gp: GpParams, d: f32) -> f32 {
    if GP_LINEAR {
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
    if !GP_LATERAL {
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
    let handovers = (gp.gates + 3u) & ~3u;
    let base = gp.gates * FRAME_WORDS + handovers + min(k, n - 1u) * 4u;
    let previous = vec3f(objective_param(base), objective_param(base + 1u), objective_param(base + 2u));
    return signed_distance(f, previous) < 0.0;
}

// `GateProgress::reach`: the least time in which a point mass offset `d` from a target and moving
// at `v`, accelerating at up to `a`, reaches it (the first root of f(t) = |d + v t|² - (a t² / 2)²,
// bracketed by the first of GP_TIME_STEPS trial times 0.0125 (j + 1)² s with f <= 0, the trial
// times stopping at f's first minimum, found by Newton steps, if f dips to zero there; bisected GP_TIME_BISECTIONS times
// and interpolated; the last trial time if none), and the velocity it arrives with.
struct Reach {
    time: f32,
    arrival: vec3f,
}

const GP_TIME_STEPS: u32 = 18u;
const GP_TIME_BISECTIONS: u32 = 8u;
const GP_TIME_NEWTON_STEPS: u32 = 4u;

fn gp_reach_gap(half_a: f32, d: vec3f, v: vec3f, t: f32) -> f32 {
    let e = d + v * t;
    let r = half_a * t * t;
    return dot(e, e) - r * r;
}

// f' after the closest approach `closest`: 2|v|²(t - closest) - a²t³.
fn gp_reach_slope(vv: f32, closest: f32, accel: f32, t: f32) -> f32 {
    return 2.0 * vv * (t - closest) - accel * accel * t * t * t;
}

fn gp_reach(gp: GpParams, d: vec3f, v: vec3f) -> Reach {
    let accel = gp.time_accel;
    let half_a = 0.5 * accel;
    let f0 = dot(d, d);
    let vv = dot(v, v);
    let dv = dot(d, v);
    let approaching = dv < 0.0;
    // The closest approach, and f's first minimum at or after it.
    let closest = select(0.0, -dv / max(vv, 1e-12), approaching);
    let top = sqrt(2.0 / 3.0 * vv) / accel;
    let turns = closest < top && 0.0 < gp_reach_slope(vv, closest, accel, top) && approaching;
    // Newton from `closest` up to f's first minimum (f' rises and is concave up to `top`).
    var minimum = closest;
    for (var i = 0u; i < GP_TIME_NEWTON_STEPS; i++) {
        let curvature = 2.0 * vv - (3.0 * accel * accel) * minimum * minimum;
        let step = gp_reach_slope(vv, closest, accel, minimum) / max(curvature, 1e-12);
        minimum = select(closest, minimum - step, turns);
    }
    let dips = gp_reach_gap(half_a, d, v, minimum) <= 0.0 && approaching;
    let limit = select(3.40282347e38, minimum, dips);
    let there = f0 <= 0.0;
    var found = there;
    var t_prev = 0.0;
    var f_prev = f0;
    var f_lo = f0;
    var f_hi = f0;
    var lo = 0.0;
    var hi = 0.0;
    for (var j = 0u; j < GP_TIME_STEPS && !found; j++) {
        let t = min(0.0125 * f32((j + 1u) * (j + 1u)), limit);
        let ft = gp_reach_gap(half_a, d, v, t);
        // At the minimum the root is below, whatever the rounding of f there.
        if ft <= 0.0 || limit <= t {
            lo = t_prev;
            hi = t;
            f_lo = f_prev;
            f_hi = ft;
            found = true;
        }
        t_prev = t;
        f_prev = ft;
    }
    for (var i = 0u; i < GP_TIME_BISECTIONS; i++) {
        let mid = 0.5 * (lo + hi);
        let f_mid = gp_reach_gap(half_a, d, v, mid);
        let below = f_mid <= 0.0;
        hi = select(hi, mid, below);
        f_hi = select(f_hi, f_mid, below);
        lo = select(mid, lo, below);
        f_lo = select(f_mid, f_lo, below);
    }
    var span = f_lo - f_hi;
    span = select(span, 1.0, span <= 0.0);
    let root = lo + (hi - lo) * f_lo / span;
    let cap = 0.0125 * f32(GP_TIME_STEPS * GP_TIME_STEPS);
    let time = select(select(cap, root, found), 0.0, there);
    // The acceleration that reaches the target at `time`, toward where the unaccelerated path
    // would be (none if that is the target).
    let e = d + v * time;
    let miss = dot(e, e);
    let pull = select(accel * time / sqrt(max(miss, 1e-12)), 0.0, miss < 1e-12);
    return Reach(time, v - pull * e);
}

// `GateProgress::time_to_go`: first to the point on the axis `time_aim` in front of the centre
// (closer in, at the state's own distance in front; behind the gate, the centre), then on to the
// centre.
fn gp_time_to_go(gp: GpParams, f: Frame, p: vec3f, v: vec3f) -> f32 {
    let d = p - f.center;
    let aim = -min(max(-dot(f.normal, d), 0.0), gp.time_aim) * f.normal;
    let first = gp_reach(gp, d - aim, v);
    return first.time + gp_reach(gp, aim, first.arrival).time;
}

// `point_mass::axis_time`: a double integrator `d` short of its target at `v0`, to arrive at `v1`
// with its acceleration in [-down, up], bang-bang in the quicker valid order.
fn pm_axis_time(d: f32, v0: f32, v1: f32, up: f32, down: f32) -> f32 {
    let tol = 1e-3 * (1.0 + abs(v0) + abs(v1));
    let k = 0.5 / up + 0.5 / down;
    let r_up = (d + 0.5 * (v0 * v0) / up + 0.5 * (v1 * v1) / down) / k;
    let s_up = sqrt(max(r_up, 0.0));
    let floor = max(v0, v1) - tol;
    let vm_up = select(s_up, -s_up, floor <= -s_up);
    let t_up = select(3.40282347e38, max(vm_up - v0, 0.0) / up + max(vm_up - v1, 0.0) / down,
        0.0 <= r_up && floor <= vm_up);
    let r_down = (-d + 0.5 * (v0 * v0) / down + 0.5 * (v1 * v1) / up) / k;
    let s_down = sqrt(max(r_down, 0.0));
    let ceiling = min(v0, v1) + tol;
    let vm_down = select(-s_down, s_down, s_down <= ceiling);
    let t_down = select(3.40282347e38, max(v0 - vm_down, 0.0) / down + max(v1 - vm_down, 0.0) / up,
        0.0 <= r_down && vm_down <= ceiling);
    return min(t_up, t_down);
}

fn pm_dot(a: vec3f, b: vec3f) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

// `point_mass::SHARES`: the thrust's share along the segment and across it.
const PM_SHARES = array<vec3f, 4>(
    vec3f(0.905, 0.302, 0.302),
    vec3f(0.302, 0.905, 0.302),
    vec3f(0.302, 0.302, 0.905),
    vec3f(0.577, 0.577, 0.577),
);

// `point_mass::time_to_state`: from p0 at v0 to p1 at v1, in the segment's frame, the least over
// the shares of the slowest axis.
fn pm_time_to_state(p0: vec3f, v0: vec3f, p1: vec3f, v1: vec3f, thrust: f32, g: f32) -> f32 {
    let d = p1 - p0;
    let length = sqrt(pm_dot(d, d));
    let inv = 1.0 / max(length, 1e-4);
    let e1 = select(d * inv, vec3f(1.0, 0.0, 0.0), length < 1e-4);
    let across = sqrt(e1.x * e1.x + e1.y * e1.y);
    let inv2 = 1.0 / max(across, 1e-4);
    let e2 = select(vec3f(-e1.y * inv2, e1.x * inv2, 0.0), vec3f(0.0, 1.0, 0.0), across < 1e-4);
    let e3 = vec3f(e1.y * e2.z - e1.z * e2.y, e1.z * e2.x - e1.x * e2.z, e1.x * e2.y - e1.y * e2.x);
    let axes = array<vec3f, 3>(e1, e2, e3);
    let dist = vec3f(length, 0.0, 0.0);
    var best = 3.40282347e38;
    for (var s = 0u; s < 4u; s++) {
        let share = PM_SHARES[s];
        var slowest = 0.0;
        for (var i = 0u; i < 3u; i++) {
            let e = axes[i];
            let bound = share[i] * thrust;
            let up = max(bound - g * e.z, 0.5);
            let down = max(bound + g * e.z, 0.5);
            slowest = max(slowest, pm_axis_time(dist[i], pm_dot(v0, e), pm_dot(v1, e), up, down));
        }
        best = min(best, slowest);
    }
    return best;
}

// `GateProgress::cost_to_go`: the sample's target `passes - start` gates past the race's, its
// row of the table (velocity through the gate, time from it on) after the previous nominal.
fn gp_cost_to_go(gp: GpParams, start: u32, passes: u32, p: vec3f, v: vec3f) -> f32 {
    let o = objective_block();
    let j = min(passes - start, o.ctg_rows - 1u);
    let handovers = (gp.gates + 3u) & ~3u;
    let base = gp.gates * FRAME_WORDS + handovers + gp.previous * 4u + j * 4u;
    let through = vec3f(objective_param(base), objective_param(base + 1u), objective_param(base + 2u));
    let gate = gp_frame(gp, start + j).center;
    let time = pm_time_to_state(p, v, gate, through, o.ctg_accel, o.ctg_gravity);
    return o.ctg_weight * (time + objective_param(base + 3u));
}

// `GateProgress::evaluate_lanes`'s `finish_s`: a sample that finishes the race between steps
// k - 1 and k (signed distances `sa` and `sb`) is charged the time it finishes before the
// horizon's end; the step times follow the cost-to-go's table.
fn gp_finish_cost(gp: GpParams, k: u32, sa: f32, sb: f32, steps: u32) -> f32 {
    if !GP_CTG {
        return 0.0;
    }
    let o = objective_block();
    let handovers = (gp.gates + 3u) & ~3u;
    let base = gp.gates * FRAME_WORDS + handovers + gp.previous * 4u + o.ctg_rows * 4u;
    let t0 = objective_param(base + k - 1u);
    let t1 = objective_param(base + k);
    let at = t0 + sa / (sa - sb) * (t1 - t0);
    return o.ctg_weight * (at - objective_param(base + steps));
}

fn objective_start(x0: State) -> ObjectiveCarry {
    return ObjectiveCarry(objective_block().passed, x0.v);
}

fn objective_step(c: ptr<function, ObjectiveCarry>, k: u32, x: State, u: vec4f, aux: f32) {
    if GP_TIME || GP_CTG {
        (*c).velocity = x.v;
    }
}

// Moves the bookkeeping to `b` (`sb` and `potential_b`: its signed distance from the target after
// the step and its potential toward it), adding `events`.
fn gp_move(r: ptr<function, Progress>, b: vec3f, sb: f32, potential_b: f32, events: f32) {
    (*r).cost += events + (potential_b - (*r).potential_a);
    (*r).a = b;
    (*r).sa = sb;
    (*r).potential_a = potential_b;
}

// A step to `b` at step k that changes side of the target's plane (`sb` from it).
fn gp_cross(r: ptr<function, Progress>, k: u32, b: vec3f, sb: f32) {
    let gp = (*r).p;
    let f = (*r).frame;
    var events = gp_near_cost(gp, f, (*r).a);
    var goal = f;
    let crossing = classify_signed(f, (*r).a, b, (*r).sa, sb);
    if crossing.kind == CROSS_THROUGH {
        // Within the free radius (held inside the opening) every pass is alike.
        let corner2 = corner_radius2(f);
        let offset2 = max(crossing.offset * crossing.offset, min(gp.free_radius * gp.free_radius, corner2));
        events += gp.center_weight * (offset2 - corner2);
        if gp_registers(gp, f, k) {
            events += (*r).handover;
            goal = (*r).following;
            (*r).frame = goal;
            (*r).passes += 1u;
            (*r).following = gp_frame(gp, (*r).passes + 1u);
            (*r).handover = gp_handover(gp, (*r).passes);
        }
    } else if (crossing.kind == CROSS_BESIDE && crossing.offset <= gp.miss_radius)
        || crossing.kind == CROSS_WRONG_WAY {
        events += gp.miss_penalty;
    }
    gp_move(r, b, signed_distance(goal, b), gp_potential(gp, goal, b), events);
}

fn objective_cost(c: ObjectiveCarry, steps: u32) -> f32 {
    let gp = gp_params();
    // After the race's last gate nothing is charged (`GateProgress::evaluate_lanes`).
    let left = objective_block().passes_left;
    if left == 0u {
        return 0.0;
    }
    let a = path_position(0u);
    let f = gp_frame(gp, c.start);
    var r = Progress(
        gp, c.start, f, gp_frame(gp, c.start + 1u), gp_handover(gp, c.start),
        a, signed_distance(f, a), gp_potential(gp, f, a), 0.0,
    );
    var k = 1u;
    loop {
        // The steps on one side of the target's plane, up to the next change of side: in front
        // of it (nearly always) progress is the straight distance, behind it the way around the
        // frame. Two loops, so that the detour's arithmetic runs only while some lane needs it.
        var b = vec3f(0.0);
        var sb = 0.0;
        loop {
            if k > steps || r.sa >= 0.0 {
                break;
            }
            b = path_position(k);
            sb = signed_distance(r.frame, b);
            if sb >= 0.0 {
                break;
            }
            let straight = gp_potential_of(gp, distance(b, r.frame.center));
            gp_move(&r, b, sb, straight, gp_near_cost(gp, r.frame, r.a));
            k++;
        }
        loop {
            if k > steps || r.sa < 0.0 {
                break;
            }
            b = path_position(k);
            sb = signed_distance(r.frame, b);
            if sb < 0.0 {
                break;
            }
            gp_move(&r, b, sb, gp_potential(gp, r.frame, b), gp_near_cost(gp, r.frame, r.a));
            k++;
        }
        if k > steps {
            break;
        }
        let sa = r.sa;
        gp_cross(&r, k, b, sb);
        if r.passes - c.start >= left {
            return r.cost + gp_finish_cost(gp, k, sa, sb, steps);
        }
        k++;
    }
    if GP_TIME {
        r.cost += gp.time_weight * gp_time_to_go(gp, r.frame, r.a, c.velocity);
    }
    if GP_CTG {
        r.cost += gp_cost_to_go(gp, c.start, r.passes, r.a, c.velocity);
    }
    return r.cost;
}
