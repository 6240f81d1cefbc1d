// WGSL twin of src/objective/feasibility.rs: costs every objective shares (body rates beyond the
// limit, the ground, crashes into the frames of the gates this iteration's rollouts can reach).
// Parameters written by `Feasibility::gpu_params`: the block `feasibility_block()`, whose
// scalars are loaded once per sample into the carry, so the step loop touches no buffer (on
// lavapipe every load is a bounds-checked gather), and the nearby frames in the words.

// `FeasibilityBlock` of src/objective/feasibility.rs, field for field.
struct FeasibilityParams {
    rate_max: f32,
    rate_weight: f32,
    ground_margin: f32,
    ground_weight: f32,
    crash_penalty: f32,
    nearby: u32, // frames in the words
    _pad0: u32,
    _pad1: u32,
}

struct FeasibilityCarry {
    cost: f32,
    crashed: bool,
    rate_max: f32,
    rate_weight: f32,
    ground_margin: f32,
    ground_weight: f32,
    // Bounding box of the path so far: frames whose bounding sphere misses it cannot be hit.
    lo: vec3f,
    hi: vec3f,
}

fn feasibility_start(x0: State) -> FeasibilityCarry {
    let f = feasibility_block();
    return FeasibilityCarry(
        0.0,
        false,
        f.rate_max,
        f.rate_weight,
        f.ground_margin,
        f.ground_weight,
        x0.p,
        x0.p,
    );
}

fn feasibility_step(c: ptr<function, FeasibilityCarry>, x: State) {
    let excess = max(abs(x.w) - vec3f((*c).rate_max), vec3f(0.0));
    let weight = (*c).rate_weight;
    (*c).cost += weight * (excess.x * excess.x) + weight * (excess.y * excess.y) + weight * (excess.z * excess.z);
    let below = max((*c).ground_margin - x.p.z, 0.0);
    (*c).cost += (*c).ground_weight * below * below;
    (*c).crashed = (*c).crashed || x.p.z < 0.0;
    (*c).lo = min((*c).lo, x.p);
    (*c).hi = max((*c).hi, x.p);
}

// The total, after the frame checks of the gates near the path: the rollout's positions are read
// back (`path_position`, this thread's own) only for gates whose bounding sphere meets the
// path's box, as the CPU does.
fn feasibility_cost(c: FeasibilityCarry, steps: u32) -> f32 {
    var crashed = c.crashed;
    let nearby = feasibility_block().nearby;
    for (var g = 0u; g < nearby; g++) {
        let f = load_feasibility_frame(g * FRAME_WORDS);
        let outer_w = f.half_w + f.border;
        let outer_h = f.half_h + f.border;
        let to_box = clamp(f.center, c.lo, c.hi) - f.center;
        if dot(to_box, to_box) > outer_w * outer_w + outer_h * outer_h {
            continue;
        }
        var a = path_position(0u);
        var sa = signed_distance(f, a);
        for (var k = 1u; k <= steps; k++) {
            let b = path_position(k);
            let sb = signed_distance(f, b);
            if (sa < 0.0) != (sb < 0.0) && classify_signed(f, a, b, sa, sb).kind == CROSS_FRAME {
                crashed = true;
            }
            a = b;
            sa = sb;
        }
    }
    return select(c.cost, c.cost + feasibility_block().crash_penalty, crashed);
}
