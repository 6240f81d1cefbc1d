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
    torque_gain: vec4f,  // angular acceleration per roll, pitch, yaw rotor sum; -
    gyro_gain: vec4f,    // (Jy-Jz)/Jx, (Jz-Jx)/Jy, (Jx-Jy)/Jz; -
    drag: vec4f,         // dx, dy, dz, -
    mass_gravity: vec4f, // 1/m, 2/m, -, g
    limits: vec4f,       // T_min, T_max, |dT/dt|_max, -
}

// Whether the model has drag (a pipeline constant: without it the kernels carry no rotations).
override HAS_DRAG: bool;

// The roll, pitch and yaw combinations of the rotor thrusts (Rust `rotor_sums`), from the
// pairwise sums `front` = T1 + T2 and `back` = T3 + T4.
fn rotor_moments(t: vec4f, front: f32, back: f32) -> vec3f {
    return vec3f(front - back, (t.y + t.z) - (t.x + t.w), (t.x + t.z) - (t.y + t.w));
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
    let front = s.t.x + s.t.y;
    let back = s.t.z + s.t.w;
    let thrust_sum = front + back;
    let collective = thrust_sum * m.mass_gravity.x;
    let twice = thrust_sum * m.mass_gravity.y;
    var acc = vec3f(
        twice * (qx * qz + qw * qy),
        twice * (qy * qz - qw * qx),
        (collective - twice * (qx * qx + qy * qy)) - m.mass_gravity.w,
    );
    if HAS_DRAG {
        let vb = rotate(vec4f(qw, -qx, -qy, -qz), s.v);
        acc = acc - rotate(s.q, m.drag.xyz * vb);
    }
    let h = 0.5 * s.w;
    let q_dot = vec4f(
        -(qx * h.x + qy * h.y + qz * h.z),
        qw * h.x + qy * h.z - qz * h.y,
        qw * h.y - qx * h.z + qz * h.x,
        qw * h.z + qx * h.y - qy * h.x,
    );
    let w = s.w;
    let w_dot = m.torque_gain.xyz * rotor_moments(s.t, front, back) + m.gyro_gain.xyz * vec3f(w.y * w.z, w.z * w.x, w.x * w.y);
    return State(s.v, acc, q_dot, w_dot, u);
}

// The rotor-thrust rates that act over a step of `h` from the thrusts `t`, and the thrusts they
// reach: rate-limited and kept inside the thrust bounds (the Rust `saturate_input`). It needs
// the thrusts alone, so the reductions replay a sample's acted inputs without its rollout.
struct Saturated {
    rate: vec4f,
    reached: vec4f,
}

fn saturate_input(m: Model, t: vec4f, u: vec4f, h: f32) -> Saturated {
    let inv_h = 1.0 / h;
    let rate = min(max(u, vec4f(-m.limits.z)), vec4f(m.limits.z));
    let reached = min(max(t + rate * h, vec4f(m.limits.x)), vec4f(m.limits.y));
    return Saturated((reached - t) * inv_h, reached);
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

// One RK4 step of `h` seconds with the input held; quaternion renormalised, thrusts the bounded
// values they reach (exact: thrust is linear in time).
fn rk4_step(m: Model, x: State, u_raw: vec4f, h: f32) -> Step {
    let sat = saturate_input(m, x.t, u_raw, h);
    let u = sat.rate;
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
    let inv_norm = 1.0 / sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    return Step(State(p, v, q * inv_norm, w, sat.reached), u);
}
