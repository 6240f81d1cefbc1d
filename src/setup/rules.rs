//! The rule each bounded knob's value obeys, as clap value parsers: a flag on the command line
//! and a key of a settings file are checked by the same function, so they cannot disagree.

use crate::mppi::{DT_GROWTH_RULE, DT_RULE, MAX_DT_S};

/// A whole number of at least 1.
///
/// # Errors
/// `s` is not one, said in words.
pub fn positive_usize(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if v > 0 => Ok(v),
        Ok(_) => Err("must be at least 1".into()),
        Err(_) => Err(format!("must be a whole number of at least 1, got {s}")),
    }
}

fn parse_f64(s: &str, ok: impl Fn(f64) -> bool, what: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e: std::num::ParseFloatError| e.to_string())?;
    if v.is_finite() && ok(v) {
        Ok(v)
    } else {
        Err(format!("must be {what}, got {s}"))
    }
}

/// A finite number above 0.
///
/// # Errors
/// `s` is not one, said in words.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v > 0.0, "a positive number")
}

/// A number in (0, 1].
///
/// # Errors
/// `s` is not one, said in words.
pub fn fraction(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v > 0.0 && v <= 1.0, "a number in (0, 1]")
}

/// A finite number ≥ 0.
///
/// # Errors
/// `s` is not one, said in words.
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    parse_f64(s, |v| v >= 0.0, "a number ≥ 0")
}

/// A finite number ≥ 0, as `f32` (the noise σ).
///
/// # Errors
/// `s` is not one, said in words.
pub fn non_negative_f32(s: &str) -> Result<f32, String> {
    non_negative_f64(s).map(|v| v as f32)
}

/// Gates a cost-to-go looks ahead: a whole number from 0 (off) to 64 (far more than a horizon
/// ever reaches; each costs a segment of the per-step table).
///
/// # Errors
/// `s` is not one, said in words.
pub fn gates_ahead(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if v <= 64 => Ok(v),
        _ => Err(format!("must be a whole number from 0 to 64, got {s}")),
    }
}

/// A prediction step Δt, s: positive and at most [`MAX_DT_S`].
///
/// # Errors
/// `s` is not one, said in words.
pub fn prediction_step(s: &str) -> Result<f64, String> {
    let v = positive_f64(s).map_err(|_| format!("{DT_RULE}, got {s}"))?;
    if v <= MAX_DT_S {
        Ok(v)
    } else {
        Err(format!("{DT_RULE}, got {s}"))
    }
}

/// A prediction step's growth ratio: from 1 (uniform steps) to 1.5.
///
/// # Errors
/// `s` is not one, said in words.
pub fn dt_growth(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (1.0..=1.5).contains(&v) => Ok(v),
        _ => Err(format!("{DT_GROWTH_RULE}, got {s}")),
    }
}
