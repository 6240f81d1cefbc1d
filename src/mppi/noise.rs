//! Counter-based Gaussian noise for the MPPI samples.
//!
//! Every number is a pure function of (seed, iteration, sample, step), so runs are reproducible,
//! samples can be generated in any order or in parallel, and a GPU kernel can draw the same
//! numbers. Uniforms come from the `pcg4d` hash (Jarzynski & Olano, "Hash Functions for GPU
//! Rendering", JCGT 2020); normals from Box–Muller with polynomial `ln`/`sincos`, written over
//! lane arrays so that LLVM vectorises them.

use crate::model::{LANES, Lanes};

/// The `pcg4d` hash of a 4-vector of counters.
#[inline(always)]
#[must_use]
pub fn pcg4d(mut v: [u32; 4]) -> [u32; 4] {
    for c in &mut v {
        *c = c.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
    }
    mix(&mut v);
    for c in &mut v {
        *c ^= *c >> 16;
    }
    mix(&mut v);
    v
}

#[inline(always)]
fn mix(v: &mut [u32; 4]) {
    v[0] = v[0].wrapping_add(v[1].wrapping_mul(v[3]));
    v[1] = v[1].wrapping_add(v[2].wrapping_mul(v[0]));
    v[2] = v[2].wrapping_add(v[0].wrapping_mul(v[1]));
    v[3] = v[3].wrapping_add(v[1].wrapping_mul(v[2]));
}

/// Uniform in the open interval (0, 1) from the top 24 bits of `x`.
#[inline(always)]
fn unit(x: u32) -> f32 {
    ((x >> 8) as f32 + 0.5) * (1.0 / 16_777_216.0)
}

/// Natural log of `x > 0`, relative error below 1e-7 (exponent split + atanh series).
#[inline(always)]
fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut exponent = ((bits >> 23) & 0xff) as u8 as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // in [1, 2)
    if m > std::f32::consts::SQRT_2 {
        m *= 0.5;
        exponent += 1;
    }
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = 2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (1.0 / 7.0))));
    exponent as f32 * std::f32::consts::LN_2 + series
}

/// `(cos a, sin a)` for `a` in [−π, π], absolute error below 2e-6 (half-angle Taylor series).
#[inline(always)]
fn cos_sin(a: f32) -> (f32, f32) {
    let h = 0.5 * a;
    let h2 = h * h;
    let s = h
        * (1.0
            - h2 / 6.0
                * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0 * (1.0 - h2 / 72.0 * (1.0 - h2 / 110.0)))));
    let c = 1.0
        - h2 / 2.0 * (1.0 - h2 / 12.0 * (1.0 - h2 / 30.0 * (1.0 - h2 / 56.0 * (1.0 - h2 / 90.0))));
    (1.0 - 2.0 * s * s, 2.0 * s * c)
}

/// Four independent standard normals for each of `LANES` consecutive samples starting at
/// `first_sample`, at horizon step `step` of MPPI iteration `iteration`.
#[inline(always)]
#[must_use]
pub fn normals(seed: u32, iteration: u32, first_sample: u32, step: u32) -> [Lanes; 4] {
    let mut out = [Lanes::splat(0.0); 4];
    for l in 0..LANES {
        let h = pcg4d([first_sample + l as u32, step, iteration, seed]);
        for pair in 0..2 {
            let r = (-2.0 * ln(unit(h[2 * pair]))).sqrt();
            let angle = std::f32::consts::TAU * (unit(h[2 * pair + 1]) - 0.5);
            let (c, s) = cos_sin(angle);
            out[2 * pair].0[l] = r * c;
            out[2 * pair + 1].0[l] = r * s;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn approximations_are_accurate() {
        for i in 1..1000 {
            let x = i as f32 / 1000.0;
            assert!(
                (ln(x) - x.ln()).abs() < 1e-6 * x.ln().abs().max(1.0),
                "ln {x}"
            );
            let a = std::f32::consts::PI * (2.0 * x - 1.0);
            let (c, s) = cos_sin(a);
            assert!(
                (c - a.cos()).abs() < 2e-6 && (s - a.sin()).abs() < 2e-6,
                "sincos {a}"
            );
        }
    }

    #[test]
    fn normals_have_unit_moments_and_are_reproducible() {
        let (mut sum, mut sq, mut quart, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for step in 0..50 {
            for block in 0..200 {
                for lanes in normals(7, 3, block * LANES as u32, step) {
                    for v in lanes.0 {
                        let v = f64::from(v);
                        sum += v;
                        sq += v * v;
                        quart += v * v * v * v;
                        n += 1.0;
                    }
                }
            }
        }
        let mean = sum / n;
        let var = sq / n - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        assert!((quart / n - 3.0).abs() < 0.1, "kurtosis {}", quart / n);
        assert_eq!(normals(1, 2, 3, 4), normals(1, 2, 3, 4));
        assert_ne!(normals(1, 2, 3, 4), normals(2, 2, 3, 4));
    }
}
