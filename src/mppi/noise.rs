//! Counter-based Gaussian noise for the MPPI samples.
//!
//! Every number is a pure function of (seed, iteration, sample, step), so runs are reproducible,
//! samples can be generated in any order or in parallel, and a GPU kernel can draw the same
//! numbers. Uniforms come from the `pcg4d` hash (Jarzynski & Olano, "Hash Functions for GPU
//! Rendering", JCGT 2020); normals from Box–Muller with polynomial `ln`/`sincos`, computed for
//! `LANES` samples at once in SIMD vectors.

use crate::model::simd::{F32, I32, U32};

use crate::model::Lanes;

/// The `pcg4d` hash of a 4-vector of counters, for `LANES` counters at once (the integer
/// operators of `U32` wrap, as the hash needs).
#[inline(always)]
fn pcg4d(mut v: [U32; 4]) -> [U32; 4] {
    for c in &mut v {
        *c = *c * U32::splat(1_664_525) + U32::splat(1_013_904_223);
    }
    mix(&mut v);
    for c in &mut v {
        *c ^= *c >> 16;
    }
    mix(&mut v);
    v
}

#[inline(always)]
fn mix(v: &mut [U32; 4]) {
    v[0] += v[1] * v[3];
    v[1] += v[2] * v[0];
    v[2] += v[0] * v[1];
    v[3] += v[1] * v[2];
}

/// Uniform in the open interval (0, 1) from the top 24 bits of each lane.
#[inline(always)]
fn unit(x: U32) -> F32 {
    let top: I32 = bytemuck::cast(x >> 8);
    (top.round_float() + F32::splat(0.5)) * F32::splat(1.0 / 16_777_216.0)
}

/// Natural log of `x > 0`, relative error below 1e-7 (exponent split + atanh series).
#[inline(always)]
fn ln(x: F32) -> F32 {
    let bits: I32 = bytemuck::cast(x);
    let exponent: I32 = ((bits >> 23u32) & I32::splat(0xff)) - I32::splat(127);
    let m: F32 = bytemuck::cast((bits & I32::splat(0x007f_ffff)) | I32::splat(0x3f80_0000));
    // m in [1, 2); fold it into [√½, √2) so the series converges fast.
    let high = m.simd_gt(F32::splat(std::f32::consts::SQRT_2));
    let m = high.select(m * F32::splat(0.5), m);
    let exponent = exponent.round_float() + high.select(F32::splat(1.0), F32::splat(0.0));
    let one = F32::splat(1.0);
    let t = (m - one) / (m + one);
    let t2 = t * t;
    let c = |v: f32| F32::splat(v);
    let series = c(2.0) * t * (one + t2 * (c(1.0 / 3.0) + t2 * (c(1.0 / 5.0) + t2 * c(1.0 / 7.0))));
    exponent * c(std::f32::consts::LN_2) + series
}

/// `(cos a, sin a)` for `a` in [−π, π], absolute error below 2e-6 (half-angle Taylor series;
/// products with reciprocals, since a vector division costs as much as the rest together).
#[inline(always)]
fn cos_sin(a: F32) -> (F32, F32) {
    let c = |v: f32| F32::splat(v);
    let one = c(1.0);
    let h = c(0.5) * a;
    let h2 = h * h;
    let s = h
        * (one
            - h2 * c(1.0 / 6.0)
                * (one
                    - h2 * c(1.0 / 20.0)
                        * (one
                            - h2 * c(1.0 / 42.0)
                                * (one - h2 * c(1.0 / 72.0) * (one - h2 * c(1.0 / 110.0))))));
    let co = one
        - h2 * c(1.0 / 2.0)
            * (one
                - h2 * c(1.0 / 12.0)
                    * (one
                        - h2 * c(1.0 / 30.0)
                            * (one - h2 * c(1.0 / 56.0) * (one - h2 * c(1.0 / 90.0)))));
    (one - c(2.0) * s * s, c(2.0) * s * co)
}

/// Four independent standard normals for each of `LANES` consecutive samples starting at
/// `first_sample`, at horizon step `step` of MPPI iteration `iteration`.
#[inline(always)]
#[must_use]
pub fn normals(seed: u32, iteration: u32, first_sample: u32, step: u32) -> [Lanes; 4] {
    let samples = U32::splat(first_sample) + U32::from_array(std::array::from_fn(|l| l as u32));
    let h = pcg4d([
        samples,
        U32::splat(step),
        U32::splat(iteration),
        U32::splat(seed),
    ]);
    let mut out = [Lanes::splat(0.0); 4];
    for pair in 0..2 {
        let r = (F32::splat(-2.0) * ln(unit(h[2 * pair]))).sqrt();
        let angle = F32::splat(std::f32::consts::TAU) * (unit(h[2 * pair + 1]) - F32::splat(0.5));
        let (c, s) = cos_sin(angle);
        out[2 * pair] = Lanes::from_array((r * c).to_array());
        out[2 * pair + 1] = Lanes::from_array((r * s).to_array());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::LANES;

    #[test]
    fn approximations_are_accurate() {
        for i in 1..1000 {
            let x = i as f32 / 1000.0;
            let ln_x = ln(F32::splat(x)).to_array()[0];
            assert!(
                (ln_x - x.ln()).abs() < 1e-6 * x.ln().abs().max(1.0),
                "ln {x}"
            );
            let a = std::f32::consts::PI * (2.0 * x - 1.0);
            let (c, s) = cos_sin(F32::splat(a));
            let (c, s) = (c.to_array()[0], s.to_array()[0]);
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
                    for v in lanes.to_array() {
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
