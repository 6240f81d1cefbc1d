// WGSL twin of src/track/geometry.rs: gate frames and how a path segment crosses one.

struct Frame {
    center: vec3f,
    normal: vec3f,
    axis_w: vec3f,
    axis_h: vec3f,
    half_w: f32,
    half_h: f32,
    border: f32,
}

// Words per frame in a parameter buffer (`GateFrame::push_gpu_words` in Rust); a multiple of four,
// and frames start on a vec4, so that `load_frame` reads a frame as four vec4s.
const FRAME_WORDS: u32 = 16u;

// The Rust `Crossing` as a kind and an offset.
const CROSS_CLEAR: u32 = 0u;
const CROSS_THROUGH: u32 = 1u;
const CROSS_FRAME: u32 = 2u;
const CROSS_BESIDE: u32 = 3u;
const CROSS_WRONG_WAY: u32 = 4u;

struct Crossing {
    kind: u32,
    offset: f32,
}

fn signed_distance(f: Frame, p: vec3f) -> f32 {
    return dot(f.normal, p - f.center);
}

fn classify_signed(f: Frame, a: vec3f, b: vec3f, sa: f32, sb: f32) -> Crossing {
    let forward = sa < 0.0 && sb >= 0.0;
    let backward = sa >= 0.0 && sb < 0.0;
    if !forward && !backward {
        return Crossing(CROSS_CLEAR, 0.0);
    }
    let fraction = sa / (sa - sb);
    let d = a + (b - a) * fraction - f.center;
    let y = dot(f.axis_w, d);
    let z = dot(f.axis_h, d);
    let inside = abs(y) <= f.half_w && abs(z) <= f.half_h;
    let in_frame = abs(y) <= f.half_w + f.border && abs(z) <= f.half_h + f.border;
    let offset = sqrt(y * y + z * z);
    if inside {
        return Crossing(select(CROSS_WRONG_WAY, CROSS_THROUGH, forward), offset);
    }
    if in_frame {
        return Crossing(CROSS_FRAME, 0.0);
    }
    return Crossing(select(CROSS_CLEAR, CROSS_BESIDE, forward), offset);
}

fn corner_radius2(f: Frame) -> f32 {
    return f.half_w * f.half_w + f.half_h * f.half_h;
}

// Length of a path from `p` to the centre that reaches it from the front (around the frame
// when `p` is behind the gate).
fn distance_from_front(f: Frame, p: vec3f, clearance: f32) -> f32 {
    let behind = signed_distance(f, p);
    if behind <= 0.0 {
        return distance(p, f.center);
    }
    let d = p - f.center;
    let y = dot(f.axis_w, d);
    let z = dot(f.axis_h, d);
    let outer_w = f.half_w + f.border + clearance;
    let outer_h = f.half_h + f.border + clearance;
    let scale = max(abs(y) / outer_w, abs(z) / outer_h);
    if scale >= 1.0 {
        return behind + sqrt(y * y + z * z);
    }
    var ey = outer_w;
    var ez = 0.0;
    if scale > 1e-9 {
        ey = y / scale;
        ez = z / scale;
    }
    let dy = ey - y;
    let dz = ez - z;
    return sqrt(behind * behind + (dy * dy + dz * dz)) + sqrt(ey * ey + ez * ez);
}
