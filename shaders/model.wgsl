// WGSL twin of src/model/mod.rs: the quadrotor dynamics (paper eq. 2) and the RK4 step.
// Written operation for operation like the Rust model so that CPU and GPU rollouts agree to
// rounding; the parity tests in tests/gpu.rs hold them to it.

// State of one quadrotor: the Rust layout [p, v, q, ω, T] as named vectors.
struct State {
    p: vec3f,
    v: vec3f,
    q: vec4f, // (w, x, y, z) in (.x, .y, .z, .w)
    w: vec3f,
    t: vec4f,
}

// Model constants as the Rust `Constants<f32>` holds them (converted from f64 on the host).
struct Model {
    inertia: vec4f,     // jx, jy, jz, -
    inv_inertia: vec4f, // 1/jx, 1/jy, 1/jz, -
    drag: vec4f,        // dx, dy, dz, 1 if any drag else 0
    mass_arm: vec4f,    // 1/m, arm/√2, c_τ, g
    limits: vec4f,      // T_min, T_max, |dT/dt|_max, -
}

fn torques(m: Model, t: vec4f) -> vec3f {
    return vec3f(
        m.mass_arm.y * (t.x + t.y - t.z - t.w),
        m.mass_arm.y * (-t.x + t.y + t.z - t.w),
        m.mass_arm.z * (t.x - t.y + t.z - t.w),
    );
}

// Rotates body vector `b` into the world by the unit quaternion `q` = (w, x, y, z).
fn rotate(q: vec4f, b: vec3f) -> vec3f {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let t = vec3f(
        2.0 * (y * b.z - z * b.y),
        2.0 * (z * b.x - x * b.z),
        2.0 * (x * b.y - y * b.x),
    );
    return vec3f(
        b.x + w * t.x + (y * t.z - z * t.y),
        b.y + w * t.y + (z * t.x - x * t.z),
        b.z + w * t.z + (x * t.y - y * t.x),
    );
}

fn derivative(m: Model, s: State, u: vec4f) -> State {
    let qw = s.q.x; let qx = s.q.y; let qy = s.q.z; let qz = s.q.w;
    let collective = (s.t.x + s.t.y + s.t.z + s.t.w) * m.mass_arm.x;
    let z_axis = vec3f(
        2.0 * (qx * qz + qw * qy),
        2.0 * (qy * qz - qw * qx),
        1.0 - 2.0 * (qx * qx + qy * qy),
    );
    var acc = vec3f(z_axis.x * collective, z_axis.y * collective, z_axis.z * collective - m.mass_arm.w);
    if m.drag.w != 0.0 {
        let vb = rotate(vec4f(qw, -qx, -qy, -qz), s.v);
        acc = acc - rotate(s.q, m.drag.xyz * vb);
    }
    let w = s.w;
    let q_dot = vec4f(
        0.5 * (-qx * w.x - qy * w.y - qz * w.z),
        0.5 * (qw * w.x + qy * w.z - qz * w.y),
        0.5 * (qw * w.y - qx * w.z + qz * w.x),
        0.5 * (qw * w.z + qx * w.y - qy * w.x),
    );
    let tau = torques(m, s.t);
    let jw = m.inertia.xyz * w;
    let gyro = vec3f(w.y * jw.z - w.z * jw.y, w.z * jw.x - w.x * jw.z, w.x * jw.y - w.y * jw.x);
    return State(s.v, acc, q_dot, m.inv_inertia.xyz * (tau - gyro), u);
}

// The rotor-thrust rates that act over a step of `h`: rate-limited and kept inside the thrust
// bounds (the Rust `saturate_input`).
fn saturate_input(m: Model, s: State, u: vec4f, h: f32) -> vec4f {
    let inv_h = 1.0 / h;
    let rate = min(max(u, vec4f(-m.limits.z)), vec4f(m.limits.z));
    let reached = min(max(s.t + rate * h, vec4f(m.limits.x)), vec4f(m.limits.y));
    return (reached - s.t) * inv_h;
}

fn axpy(s: State, k: State, h: f32) -> State {
    return State(s.p + h * k.p, s.v + h * k.v, s.q + h * k.q, s.w + h * k.w, s.t + h * k.t);
}

// Combines the four RK4 slopes: x + h/6 (k1 + 2 (k2 + k3) + k4), component by component.
fn rk4_combine(x: vec4f, k1: vec4f, k2: vec4f, k3: vec4f, k4: vec4f, sixth: f32) -> vec4f {
    return x + sixth * (k1 + 2.0 * (k2 + k3) + k4);
}

struct Step {
    next: State,
    acted: vec4f,
}

// One RK4 step of `h` seconds with the input held; quaternion renormalised, thrusts clamped.
fn rk4_step(m: Model, x: State, u_raw: vec4f, h: f32) -> Step {
    let u = saturate_input(m, x, u_raw, h);
    let half = h * 0.5;
    let k1 = derivative(m, x, u);
    let k2 = derivative(m, axpy(x, k1, half), u);
    let k3 = derivative(m, axpy(x, k2, half), u);
    let k4 = derivative(m, axpy(x, k3, h), u);
    let sixth = h / 6.0;
    let p = rk4_combine(vec4f(x.p, 0.0), vec4f(k1.p, 0.0), vec4f(k2.p, 0.0), vec4f(k3.p, 0.0), vec4f(k4.p, 0.0), sixth).xyz;
    let v = rk4_combine(vec4f(x.v, 0.0), vec4f(k1.v, 0.0), vec4f(k2.v, 0.0), vec4f(k3.v, 0.0), vec4f(k4.v, 0.0), sixth).xyz;
    let q = rk4_combine(x.q, k1.q, k2.q, k3.q, k4.q, sixth);
    let w = rk4_combine(vec4f(x.w, 0.0), vec4f(k1.w, 0.0), vec4f(k2.w, 0.0), vec4f(k3.w, 0.0), vec4f(k4.w, 0.0), sixth).xyz;
    let t = rk4_combine(x.t, k1.t, k2.t, k3.t, k4.t, sixth);
    let inv_norm = 1.0 / sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    let thrust = min(max(t, vec4f(m.limits.x)), vec4f(m.limits.y));
    return Step(State(p, v, q * inv_norm, w, thrust), u);
}
