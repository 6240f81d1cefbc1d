// WGSL twin of src/mppi/noise.rs: counter-based Gaussian noise, a pure function of
// (seed, iteration, sample, step), bit-for-bit the same integer hash as the CPU backend.

fn pcg4d(v_in: vec4u) -> vec4u {
    var v = v_in * 1664525u + 1013904223u;
    v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
    v = v ^ (v >> vec4u(16u));
    v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
    return v;
}

// Uniform in (0, 1) from the top 24 bits.
fn unit(x: u32) -> f32 {
    return (f32(x >> 8u) + 0.5) * (1.0 / 16777216.0);
}

// The CPU's polynomial ln (exponent split + atanh series), so both backends draw the same normals.
fn ln_poly(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    var exponent = i32((bits >> 23u) & 0xffu) - 127;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    if m > 1.41421356 {
        m *= 0.5;
        exponent += 1;
    }
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = 2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (1.0 / 7.0))));
    return f32(exponent) * 0.693147181 + series;
}

// (cos a, sin a) for a in [-π, π] by the CPU's half-angle series.
fn cos_sin(a: f32) -> vec2f {
    let h = 0.5 * a;
    let h2 = h * h;
    let s = h * (1.0 - h2 * (1.0 / 6.0) * (1.0 - h2 * (1.0 / 20.0) * (1.0 - h2 * (1.0 / 42.0) * (1.0 - h2 * (1.0 / 72.0) * (1.0 - h2 * (1.0 / 110.0))))));
    let c = 1.0 - h2 * (1.0 / 2.0) * (1.0 - h2 * (1.0 / 12.0) * (1.0 - h2 * (1.0 / 30.0) * (1.0 - h2 * (1.0 / 56.0) * (1.0 - h2 * (1.0 / 90.0)))));
    return vec2f(1.0 - 2.0 * s * s, 2.0 * s * c);
}

// Four independent standard normals for `sample` at horizon step `step` of `iteration`.
fn normals(seed: u32, iteration: u32, sample: u32, step: u32) -> vec4f {
    let h = pcg4d(vec4u(sample, step, iteration, seed));
    let r0 = sqrt(-2.0 * ln_poly(unit(h.x)));
    let cs0 = cos_sin(6.28318531 * (unit(h.y) - 0.5));
    let r1 = sqrt(-2.0 * ln_poly(unit(h.z)));
    let cs1 = cos_sin(6.28318531 * (unit(h.w) - 0.5));
    return vec4f(r0 * cs0.x, r0 * cs0.y, r1 * cs1.x, r1 * cs1.y);
}
