//! MPPI parameters (paper Table I) and their validation.

use serde::{Deserialize, Serialize};

use crate::model::LANES;
use crate::objective::StepGrid;

/// Standard deviations of the sampling noise, N/s, in the collective / roll / pitch / yaw basis.
///
/// Independent per-rotor noise mostly produces torque (three of its four directions), which
/// tumbles the drone long before it explores useful thrust; drawing collective and differential
/// noise separately lets the collective explore widely while attitude noise stays small.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseSigma {
    /// Same rate on all four rotors.
    pub collective: f32,
    /// Roll-producing differential rate.
    pub roll: f32,
    /// Pitch-producing differential rate.
    pub pitch: f32,
    /// Yaw-producing differential rate.
    pub yaw: f32,
}

impl Default for NoiseSigma {
    fn default() -> Self {
        Self::new(20.0, 3.0)
    }
}

impl NoiseSigma {
    /// `collective` on the collective rate, `differential` on each of roll, pitch and yaw.
    #[must_use]
    pub fn new(collective: f32, differential: f32) -> Self {
        Self {
            collective,
            roll: differential,
            pitch: differential,
            yaw: differential,
        }
    }

    /// `[collective, roll, pitch, yaw]`.
    #[must_use]
    pub fn as_array(&self) -> [f32; 4] {
        [self.collective, self.roll, self.pitch, self.yaw]
    }
}

/// The longest prediction step Δt, s. One RK4 step of the rollouts is accurate only while it is
/// short against the attitude dynamics: at the body rates of a race (10 rad/s) the drone turns by
/// a radian in 0.1 s, and beyond that a rollout no longer predicts where the drone goes.
pub const MAX_DT_S: f64 = 0.1;

/// What [`MAX_DT_S`] asks of Δt, in words.
pub const DT_RULE: &str = "must be a positive number of seconds, at most 0.1 (one RK4 step must resolve the attitude dynamics)";

/// What [`MppiParams::dt_growth`] must be, in words.
pub const DT_GROWTH_RULE: &str =
    "must be a number in 1..=1.5 (the ratio of each prediction step to the one before)";

/// Parameters of the sampling optimiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MppiParams {
    /// Number of sampled input sequences `M`.
    pub samples: usize,
    /// Prediction steps `K`.
    pub horizon: usize,
    /// Prediction step `Δt`, s.
    pub dt_s: f64,
    /// Softmax temperature `λ`, in the objective's cost units.
    pub lambda: f64,
    /// Sampling noise.
    pub sigma: NoiseSigma,
    /// Seed of the noise.
    pub seed: u64,
    /// Steps each noise draw is held for (1: white noise).
    pub noise_hold_steps: usize,
    /// Iterations per control step, each sampling around the previous one's result from the
    /// same measured state (1: the paper's single update per step).
    pub iterations: usize,
    /// Ratio of each prediction step to the one before (1: the paper's uniform steps). Above 1
    /// the steps grow geometrically from `Δt`, so the same `K` sampled inputs see further ahead
    /// while the first steps, which act, stay fine.
    pub dt_growth: f64,
    /// Factor on σ from each iteration of a control step to the next (1: the same noise every
    /// iteration): below 1 the later iterations refine around the earlier ones' result, as the
    /// annealed iterations of DIAL-MPC do.
    pub sigma_decay: f64,
    /// Seconds of horizon per m/s of the drone's speed (0: off): above `K · Δt` the steps
    /// grow geometrically so that the plan reaches as far ahead as braking from that speed
    /// takes, while K, and so the sampled dimensions, stay the same. Excludes `dt_growth`.
    pub horizon_per_speed_s: f64,
    /// Longest horizon [`MppiParams::horizon_per_speed_s`] may stretch to, s.
    pub horizon_max_s: f64,
}

impl Default for MppiParams {
    fn default() -> Self {
        Self {
            samples: 8192,
            horizon: 20,
            dt_s: 0.03,
            lambda: 1.0,
            sigma: NoiseSigma::default(),
            seed: 1,
            noise_hold_steps: 1,
            iterations: 2,
            dt_growth: 1.0,
            sigma_decay: 1.0,
            horizon_per_speed_s: 0.0,
            horizon_max_s: 1.1,
        }
    }
}

/// A parameter outside its valid range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} = {value}: {reason}")]
pub struct ParamError {
    /// The parameter.
    pub name: &'static str,
    /// Its value as given.
    pub value: String,
    /// What it must be.
    pub reason: &'static str,
}

impl MppiParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// The first parameter out of range.
    pub fn validate(&self) -> Result<(), ParamError> {
        let err = |name, value: String, reason| {
            Err(ParamError {
                name,
                value,
                reason,
            })
        };
        if self.samples == 0 || self.samples > 1 << 22 {
            return err(
                "samples",
                self.samples.to_string(),
                "must be in 1..=4194304",
            );
        }
        if self.horizon == 0 || self.horizon > 1000 {
            return err("horizon", self.horizon.to_string(), "must be in 1..=1000");
        }
        if self.noise_hold_steps == 0 {
            return err("noise_hold_steps", "0".into(), "must be at least 1");
        }
        if self.iterations == 0 || self.iterations > 64 {
            return err(
                "iterations",
                self.iterations.to_string(),
                "must be in 1..=64",
            );
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= MAX_DT_S) {
            return err("dt", self.dt_s.to_string(), DT_RULE);
        }
        if !(self.dt_growth.is_finite() && (1.0..=1.5).contains(&self.dt_growth)) {
            return err("dt_growth", self.dt_growth.to_string(), DT_GROWTH_RULE);
        }
        let fixed = StepGrid {
            dt_s: self.dt_s,
            growth: self.dt_growth,
            horizon: self.horizon,
        };
        if self.horizon_per_speed_s > 0.0 && !fixed.is_uniform() {
            return err(
                "dt_growth",
                self.dt_growth.to_string(),
                "a fixed growth and a horizon stretched with the speed exclude each other: set the stretch to 0 (--horizon-per-speed 0, or horizon_per_speed: 0.0 in a file) to fix the growth",
            );
        }
        if fixed.dt(self.horizon - 1) > MAX_DT_S * (1.0 + 1e-9) {
            return err(
                "dt_growth",
                self.dt_growth.to_string(),
                "grows the last step beyond 0.1 s (one RK4 step must resolve the attitude dynamics): lower it, Δt or K",
            );
        }
        if !(self.horizon_per_speed_s.is_finite() && self.horizon_per_speed_s >= 0.0) {
            return err(
                "horizon_per_speed",
                self.horizon_per_speed_s.to_string(),
                "must be a number ≥ 0 (seconds of horizon per m/s)",
            );
        }
        if !(self.horizon_max_s.is_finite() && self.horizon_max_s > 0.0) {
            return err(
                "horizon_max",
                self.horizon_max_s.to_string(),
                "must be a positive number of seconds",
            );
        }
        if !(self.sigma_decay > 0.0 && self.sigma_decay <= 1.0) {
            return err(
                "sigma_decay",
                self.sigma_decay.to_string(),
                "must be a number in (0, 1]",
            );
        }
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return err(
                "lambda",
                self.lambda.to_string(),
                "must be a positive number",
            );
        }
        if !self
            .sigma
            .as_array()
            .iter()
            .all(|s| s.is_finite() && *s >= 0.0)
        {
            return err(
                "sigma",
                format!("{:?}", self.sigma),
                "must be finite and ≥ 0",
            );
        }
        Ok(())
    }

    /// The prediction steps of a control step at which the drone flies at `speed_m_s`: with
    /// [`MppiParams::horizon_per_speed_s`] set, steps growing so that the horizon lasts that
    /// long per m/s of speed (between `K · Δt` and [`MppiParams::horizon_max_s`], no step over
    /// [`MAX_DT_S`]); otherwise steps growing by [`MppiParams::dt_growth`].
    #[must_use]
    pub fn grid(&self, speed_m_s: f64) -> StepGrid {
        let fixed = StepGrid {
            dt_s: self.dt_s,
            growth: self.dt_growth,
            horizon: self.horizon,
        };
        if self.horizon_per_speed_s <= 0.0 {
            return fixed;
        }
        let uniform = self.dt_s * self.horizon as f64;
        let want = (self.horizon_per_speed_s * speed_m_s).min(self.horizon_max_s);
        if want <= uniform || self.horizon < 2 {
            return StepGrid {
                growth: 1.0,
                ..fixed
            };
        }
        // The horizon's length grows monotonically with the ratio: bisection, 40 halvings of
        // [1, 1.5] (far below any f32 step's resolution).
        let (mut lo, mut hi) = (1.0f64, 1.5f64);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let grid = StepGrid {
                growth: mid,
                ..fixed
            };
            if grid.length_s() > want {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        // No step longer than one RK4 step resolves: a short K stretches only so far.
        let longest = (MAX_DT_S / self.dt_s).powf(1.0 / (self.horizon - 1) as f64);
        StepGrid {
            growth: lo.min(longest.max(1.0)),
            ..fixed
        }
    }

    /// Whether the prediction steps may grow (a fixed growth, or a horizon stretched with the
    /// speed): the objectives that integrate over uniform steps (contouring) refuse them.
    #[must_use]
    pub fn grows(&self) -> bool {
        !self.grid(0.0).is_uniform() || self.horizon_per_speed_s > 0.0
    }

    /// Samples rounded up to whole lane blocks (the extra samples are rolled out but unweighted).
    #[must_use]
    pub fn padded_samples(&self) -> usize {
        self.samples.div_ceil(LANES) * LANES
    }

    /// The seed mixed down to the 32 bits the noise hash takes (splitmix64's finaliser, so
    /// that distinct seeds differ in every bit rather than folding onto each other).
    #[must_use]
    pub fn seed_u32(&self) -> u32 {
        let mut z = self.seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        (z ^ (z >> 31)) as u32
    }
}
