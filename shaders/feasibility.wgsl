// WGSL twin of src/objective/feasibility.rs: costs every objective shares (body rates beyond the
// limit, the ground, crashes into the frames of the gates this iteration's rollouts can reach).
// Parameters written by `Feasibility::gpu_params`; the scalars are loaded once per sample into
// the carry, so the step loop touches no buffer (on lavapipe every load is a bounds-checked gather).

const FE_RATE_MAX: u32 = 0u;
const FE_RATE_WEIGHT: u32 = 1u;
const FE_GROUND_MARGIN: u32 = 2u;
const FE_GROUND_WEIGHT: u32 = 3u;
const FE_CRASH_PENALTY: u32 = 4u;
const FE_NEARBY: u32 = 5u;
const FE_FRAMES: u32 = 8u;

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
    return FeasibilityCarry(
        0.0,
        false,
        feasibility_param(FE_RATE_MAX),
        feasibility_param(FE_RATE_WEIGHT),
        feasibility_param(FE_GROUND_MARGIN),
        feasibility_param(FE_GROUND_WEIGHT),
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
    let nearby = u32(feasibility_param(FE_NEARBY));
    for (var g = 0u; g < nearby; g++) {
        let f = load_feasibility_frame(FE_FRAMES + g * FRAME_WORDS);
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
    return select(c.cost, c.cost + feasibility_param(FE_CRASH_PENALTY), crashed);
}
