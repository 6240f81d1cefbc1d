//! The simulated drone where it differs from the model its controllers plan with, and what
//! disturbs and delays it: heavier or lighter, weaker or slower motors (a thrust scale, one weak
//! rotor, a first-order lag between commanded and produced thrust), aerodynamic drag, wind,
//! gusts and a torque, and a state that arrives late, noisy, with the command acting late. The
//! controllers are not told. [`Plant::default`] is the model itself, and then the loop runs the
//! model's own RK4 step, bit for bit.
//!
//! The grid of levels follows Sun et al., "A comparative study of nonlinear MPC and
//! differential-flatness-based control for quadrotor agile flight" (T-RO 2022): mass and thrust
//! ±30 %, drag +50 / 100 %, external forces and torques, latencies of 10–50 ms.

use std::collections::VecDeque;

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::model::{
    Constants, GRAVITY, Input, P, Q, QuadParams, STATE_DIM, State, T, V, W, derivative,
    saturate_input,
};

/// Body drag of a 5" racing quadrotor, kg/s (Faessler et al., RA-L 2018, as Sun et al. use it):
/// the plant's drag is `−R D Rᵀ v` with `D` this times [`Plant::drag_scale`].
pub const RACING_DRAG_KG_S: [f64; 3] = [0.26, 0.28, 0.42];

/// How the plant differs from the model, each a factor or a size (the defaults: none).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Plant {
    /// Mass over the model's.
    pub mass_scale: f64,
    /// Inertia over the model's (every axis).
    pub inertia_scale: f64,
    /// Thrust each rotor produces over what is commanded (every rotor).
    pub thrust_scale: f64,
    /// A further factor per rotor (one weak motor: `[1, 1, 0.8, 1]`).
    pub rotor_scale: [f64; 4],
    /// Time constant of the first-order lag from commanded to produced thrust, ms (0: none; a
    /// 5" racing motor is about 30 ms).
    pub motor_lag_ms: f64,
    /// Body drag, as a multiple of [`RACING_DRAG_KG_S`] (0: none, the model's).
    pub drag_scale: f64,
    /// A steady external force (wind), in units of the model's weight, world frame.
    pub wind_g: [f64; 3],
    /// Gusts: a horizontal force of this size, in units of the weight, each in a direction and at
    /// a time drawn from the seed (0: none).
    pub gust_g: f64,
    /// How long each gust blows, s.
    pub gust_duration_s: f64,
    /// Mean time between gusts' starts, s.
    pub gust_interval_s: f64,
    /// A steady external torque, body frame, N·m.
    pub torque_nm: [f64; 3],
    /// Age of the state the controller is given, ms (a whole number of plant steps).
    pub latency_ms: f64,
    /// Time from a control step to its input acting, ms.
    pub command_delay_ms: f64,
    /// Standard deviation of the noise on the measured position, m.
    pub noise_position_m: f64,
    /// … on the measured velocity, m/s.
    pub noise_velocity_m_s: f64,
    /// … on the measured attitude (a rotation about each body axis), rad.
    pub noise_attitude_rad: f64,
    /// … on the measured body rates, rad/s.
    pub noise_body_rate_rad_s: f64,
    /// Seed of the gusts and the noise (a race sets it from its own seed).
    pub seed: u64,
}

impl Default for Plant {
    fn default() -> Self {
        Self {
            mass_scale: 1.0,
            inertia_scale: 1.0,
            thrust_scale: 1.0,
            rotor_scale: [1.0; 4],
            motor_lag_ms: 0.0,
            drag_scale: 0.0,
            wind_g: [0.0; 3],
            gust_g: 0.0,
            gust_duration_s: 0.5,
            gust_interval_s: 2.0,
            torque_nm: [0.0; 3],
            latency_ms: 0.0,
            command_delay_ms: 0.0,
            noise_position_m: 0.0,
            noise_velocity_m_s: 0.0,
            noise_attitude_rad: 0.0,
            noise_body_rate_rad_s: 0.0,
            seed: 0,
        }
    }
}

impl Plant {
    /// Whether this is the model itself (the seed aside).
    #[must_use]
    pub fn is_model(&self) -> bool {
        *self
            == Self {
                seed: self.seed,
                ..Self::default()
            }
    }

    /// Checks every field: `(field, what is wrong)` for the first out of range.
    ///
    /// # Errors
    /// A scale that is not positive, a size or time that is negative or not finite, a latency
    /// that is not a whole number of `plant_dt_s` steps.
    pub fn validate(&self, plant_dt_s: f64) -> Result<(), (&'static str, String)> {
        let finite = |v: f64| v.is_finite();
        let positive = [
            ("mass_scale", self.mass_scale),
            ("inertia_scale", self.inertia_scale),
            ("thrust_scale", self.thrust_scale),
            ("gust_duration_s", self.gust_duration_s),
            ("gust_interval_s", self.gust_interval_s),
        ];
        for (field, v) in positive {
            if !(finite(v) && v > 0.0) {
                return Err((field, format!("must be a positive number, got {v}")));
            }
        }
        if let Some(v) = self
            .rotor_scale
            .iter()
            .find(|v| !(finite(**v) && **v > 0.0))
        {
            return Err(("rotor_scale", format!("each must be positive, got {v}")));
        }
        let non_negative = [
            ("motor_lag_ms", self.motor_lag_ms),
            ("drag_scale", self.drag_scale),
            ("gust_g", self.gust_g),
            ("latency_ms", self.latency_ms),
            ("command_delay_ms", self.command_delay_ms),
            ("noise_position_m", self.noise_position_m),
            ("noise_velocity_m_s", self.noise_velocity_m_s),
            ("noise_attitude_rad", self.noise_attitude_rad),
            ("noise_body_rate_rad_s", self.noise_body_rate_rad_s),
        ];
        for (field, v) in non_negative {
            if !(finite(v) && v >= 0.0) {
                return Err((field, format!("must be a number ≥ 0, got {v}")));
            }
        }
        for (field, v) in [("wind_g", self.wind_g), ("torque_nm", self.torque_nm)] {
            if !v.iter().all(|c| finite(*c)) {
                return Err((field, format!("must be finite, got {v:?}")));
            }
        }
        for (field, ms) in [
            ("latency_ms", self.latency_ms),
            ("command_delay_ms", self.command_delay_ms),
        ] {
            let steps = ms * 1e-3 / plant_dt_s;
            if (steps - steps.round()).abs() > 1e-6 {
                return Err((
                    field,
                    format!(
                        "{ms} ms is not a whole number of {} ms plant steps",
                        plant_dt_s * 1e3
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The quadrotor the plant is: `model` heavier or lighter, its inertia scaled, with drag.
    #[must_use]
    pub fn quad(&self, model: &QuadParams) -> QuadParams {
        let mass_kg = model.mass_kg * self.mass_scale;
        QuadParams {
            mass_kg,
            inertia: model.inertia.map(|j| j * self.inertia_scale),
            drag: std::array::from_fn(|i| {
                model.drag[i] + self.drag_scale * RACING_DRAG_KG_S[i] / mass_kg
            }),
            ..model.clone()
        }
    }
}

/// The plant's own state beside the model's: the produced thrusts, the gusts ahead, the recent
/// states (for the latency), the inputs waiting to act (for the command delay) and the noise's
/// generator. Only a perturbed plant has one.
pub(super) struct Perturbed {
    plant: Plant,
    model: Constants<f64>,
    mass_kg: f64,
    inertia: [f64; 3],
    /// Thrust each rotor produces, N (follows the commanded thrust with the motor lag).
    produced: [f64; 4],
    /// `(start, end, force)` of every gust of the race, in time order.
    gusts: Vec<(f64, f64, DVec3)>,
    /// `(time, true state)` over the last `latency` (oldest first).
    history: VecDeque<(f64, State<f64>)>,
    /// `(time it acts, input)` of the commands not yet acting (oldest first).
    commands: VecDeque<(f64, Input<f64>)>,
    /// The input acting now.
    acting: Input<f64>,
    /// The sensor noise's generator (the gusts are drawn from their own when the plant is made).
    rng: ChaCha8Rng,
}

impl Perturbed {
    /// The plant `plant` of the model `quad`, starting from `x0`, for a race of at most
    /// `duration_s`; `None` for the model itself.
    pub(super) fn new(
        plant: &Plant,
        quad: &QuadParams,
        x0: &State<f64>,
        duration_s: f64,
    ) -> Option<Self> {
        if plant.is_model() {
            return None;
        }
        let real = plant.quad(quad);
        // One stream each for the gusts and the sensor noise: a plant with gusts and one without
        // see the same noise. `ChaCha8`'s stream is fixed by its seed on every platform.
        let mut gust_rng = ChaCha8Rng::seed_from_u64(plant.seed);
        gust_rng.set_stream(GUST_STREAM);
        let mut rng = ChaCha8Rng::seed_from_u64(plant.seed);
        rng.set_stream(NOISE_STREAM);
        let mut gusts = Vec::new();
        // Gusts arrive as a Poisson process (exponential times between them).
        let arrivals = Exp::new(1.0 / plant.gust_interval_s)
            .ok()
            .filter(|_| plant.gust_g > 0.0 && plant.gust_interval_s > 0.0);
        if let Some(between) = arrivals {
            let weight = quad.mass_kg * GRAVITY;
            let mut t = 0.0;
            loop {
                t += between.sample(&mut gust_rng);
                if t >= duration_s {
                    break;
                }
                let heading = std::f64::consts::TAU * gust_rng.random::<f64>();
                let force = DVec3::new(heading.cos(), heading.sin(), 0.0) * plant.gust_g * weight;
                gusts.push((t, t + plant.gust_duration_s, force));
            }
        }
        Some(Self {
            plant: plant.clone(),
            model: real.constants(),
            mass_kg: real.mass_kg,
            inertia: real.inertia,
            produced: std::array::from_fn(|i| x0[T + i]),
            gusts,
            history: VecDeque::new(),
            commands: VecDeque::new(),
            acting: [0.0; 4],
            rng,
        })
    }

    /// The external force at time `t`, N (wind and the gusts blowing).
    pub(super) fn force(&self, t: f64) -> DVec3 {
        let weight = self.mass_kg / self.plant.mass_scale * GRAVITY;
        let wind = DVec3::from(self.plant.wind_g) * weight;
        self.gusts
            .iter()
            .filter(|(start, end, _)| (*start..*end).contains(&t))
            .fold(wind, |f, (_, _, gust)| f + *gust)
    }

    /// A control step at `t` chose `u`: it acts after the command delay.
    pub(super) fn command(&mut self, t: f64, u: Input<f64>) {
        self.commands
            .push_back((t + self.plant.command_delay_ms * 1e-3, u));
    }

    /// One plant step of `h` s from `x` at `t`: the input acting then, the produced thrusts
    /// (scaled, lagging), the external force and torque. Returns the next state.
    pub(super) fn step(&mut self, t: f64, x: &State<f64>, h: f64) -> State<f64> {
        while let Some(&(at, u)) = self.commands.front() {
            if at > t + 1e-9 {
                break;
            }
            self.acting = u;
            self.commands.pop_front();
        }
        let (u, reached) = saturate_input(&self.model, x, &self.acting, h);
        let scale: [f64; 4] =
            std::array::from_fn(|i| self.plant.thrust_scale * self.plant.rotor_scale[i]);
        let tau = self.plant.motor_lag_ms * 1e-3;
        let torque = self.plant.torque_nm;
        // The augmented state: the model's, then the four produced thrusts.
        let f = |s: &[f64; STATE_DIM + 4], t: f64| -> [f64; STATE_DIM + 4] {
            let mut acting: State<f64> = std::array::from_fn(|i| s[i]);
            for r in 0..4 {
                let produced = if tau > 0.0 {
                    s[STATE_DIM + r]
                } else {
                    s[T + r]
                };
                acting[T + r] = scale[r] * produced;
            }
            let dx = derivative(&self.model, &acting, &u);
            let force = self.force(t) / self.mass_kg;
            let mut ds = [0.0; STATE_DIM + 4];
            ds[..STATE_DIM].copy_from_slice(&dx);
            for i in 0..3 {
                ds[V + i] += force[i];
                ds[W + i] += torque[i] / self.inertia[i];
            }
            if tau > 0.0 {
                for r in 0..4 {
                    ds[STATE_DIM + r] = (s[T + r] - s[STATE_DIM + r]) / tau;
                }
            }
            ds
        };
        let mut s = [0.0; STATE_DIM + 4];
        s[..STATE_DIM].copy_from_slice(x);
        s[STATE_DIM..].copy_from_slice(&self.produced);
        let next = rk4(f, &s, t, h);
        self.produced = std::array::from_fn(|r| next[STATE_DIM + r]);
        let mut x1: State<f64> = std::array::from_fn(|i| next[i]);
        let norm = x1[Q..Q + 4].iter().map(|q| q * q).sum::<f64>().sqrt();
        for q in &mut x1[Q..Q + 4] {
            *q /= norm;
        }
        x1[T..T + 4].copy_from_slice(&reached);
        x1
    }

    /// Remembers the true state `x` at `t`, for the latency.
    pub(super) fn observe(&mut self, t: f64, x: &State<f64>) {
        let latency = self.plant.latency_ms * 1e-3;
        if latency <= 0.0 {
            return;
        }
        self.history.push_back((t, *x));
        while self.history.len() > 1 && self.history[1].0 <= t - latency + 1e-9 {
            self.history.pop_front();
        }
    }

    /// What the controller is given at `t` for the true state `x`: the state `latency` ago
    /// (its rotor thrusts, the controller's own commands, current), with the sensor noise.
    pub(super) fn measure(&mut self, x: &State<f64>) -> State<f64> {
        let mut m = match self.history.front() {
            Some((_, old)) => *old,
            None => *x,
        };
        m[T..T + 4].copy_from_slice(&x[T..T + 4]);
        let p = &self.plant;
        for (start, sigma) in [
            (P, p.noise_position_m),
            (V, p.noise_velocity_m_s),
            (W, p.noise_body_rate_rad_s),
        ] {
            if sigma > 0.0 {
                for value in &mut m[start..start + 3] {
                    *value += sigma * self.rng.sample::<f64, _>(StandardNormal);
                }
            }
        }
        if p.noise_attitude_rad > 0.0 {
            // q ⊗ (1, δ/2): a small rotation about the body axes, renormalised.
            let d: [f64; 3] = std::array::from_fn(|_| {
                0.5 * p.noise_attitude_rad * self.rng.sample::<f64, _>(StandardNormal)
            });
            let [w, x, y, z] = [m[Q], m[Q + 1], m[Q + 2], m[Q + 3]];
            let q = [
                w - x * d[0] - y * d[1] - z * d[2],
                x + w * d[0] + y * d[2] - z * d[1],
                y + w * d[1] + z * d[0] - x * d[2],
                z + w * d[2] + x * d[1] - y * d[0],
            ];
            let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            for (i, c) in q.iter().enumerate() {
                m[Q + i] = c / norm;
            }
        }
        m
    }
}

/// One classical RK4 step of `h` from `s` at `t` for `ṡ = f(s, t)`.
fn rk4<const N: usize>(
    f: impl Fn(&[f64; N], f64) -> [f64; N],
    s: &[f64; N],
    t: f64,
    h: f64,
) -> [f64; N] {
    let along = |k: &[f64; N], a: f64| -> [f64; N] { std::array::from_fn(|i| s[i] + a * k[i]) };
    let k1 = f(s, t);
    let k2 = f(&along(&k1, h / 2.0), t + h / 2.0);
    let k3 = f(&along(&k2, h / 2.0), t + h / 2.0);
    let k4 = f(&along(&k3, h), t + h);
    std::array::from_fn(|i| s[i] + h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]))
}

/// The `ChaCha8` stream the gust times and headings are drawn from.
const GUST_STREAM: u64 = 1;
/// The `ChaCha8` stream the sensor noise is drawn from.
const NOISE_STREAM: u64 = 2;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rk4_step;

    fn hover() -> (QuadParams, State<f64>) {
        let quad = QuadParams::default();
        let x = quad.hover_state([0.0, 0.0, 2.0], 0.0);
        (quad, x)
    }

    #[test]
    fn the_model_itself_has_no_perturbed_plant() {
        let (quad, x) = hover();
        let plant = Plant {
            seed: 7,
            ..Plant::default()
        };
        assert!(Perturbed::new(&plant, &quad, &x, 10.0).is_none());
    }

    #[test]
    fn a_perturbation_of_nothing_steps_as_the_model_does() {
        // A zero latency with noise 0 and a wind of 0 is the model; a tiny lag is close to it.
        let (quad, x) = hover();
        let plant = Plant {
            command_delay_ms: 0.0,
            wind_g: [0.0, 0.0, 0.0],
            motor_lag_ms: 0.0,
            thrust_scale: 1.0 + 1e-12,
            ..Plant::default()
        };
        let mut p = Perturbed::new(&plant, &quad, &x, 1.0).unwrap();
        let u = [1.0, -1.0, 2.0, 0.5];
        p.command(0.0, u);
        let ours = p.step(0.0, &x, 0.001);
        let (model, _) = rk4_step(&quad.constants(), &x, &u, 0.001);
        for i in 0..STATE_DIM {
            assert!(
                (ours[i] - model[i]).abs() < 1e-9,
                "{i}: {} vs {}",
                ours[i],
                model[i]
            );
        }
    }

    #[test]
    fn a_heavier_drone_sinks_at_the_model_hover_thrust() {
        let (quad, mut x) = hover();
        let plant = Plant {
            mass_scale: 1.2,
            ..Plant::default()
        };
        let mut p = Perturbed::new(&plant, &quad, &x, 1.0).unwrap();
        p.command(0.0, [0.0; 4]);
        for k in 0..100 {
            x = p.step(f64::from(k) * 0.001, &x, 0.001);
        }
        // 1/1.2 of g up against g down: a net 1.63 m/s² down for 0.1 s.
        let expected = -(1.0 - 1.0 / 1.2) * GRAVITY * 0.1;
        assert!(
            (x[V + 2] - expected).abs() < 1e-6,
            "{} vs {expected}",
            x[V + 2]
        );
    }

    #[test]
    fn the_motor_lag_and_the_command_delay_hold_the_thrust_back() {
        let (quad, x0) = hover();
        let lagging = Plant {
            motor_lag_ms: 30.0,
            ..Plant::default()
        };
        let delayed = Plant {
            command_delay_ms: 20.0,
            ..Plant::default()
        };
        let climb = |plant: &Plant| {
            let mut p = Perturbed::new(plant, &quad, &x0, 1.0).unwrap();
            p.command(0.0, [20.0; 4]);
            let mut x = x0;
            for k in 0..50 {
                x = p.step(f64::from(k) * 0.001, &x, 0.001);
            }
            x[V + 2]
        };
        let model = (0..50).fold(x0, |x, _| {
            rk4_step(&quad.constants(), &x, &[20.0; 4], 0.001).0
        });
        let free = model[V + 2];
        assert!(
            climb(&lagging) < 0.5 * free,
            "{} vs {free}",
            climb(&lagging)
        );
        assert!(
            climb(&delayed) < 0.5 * free,
            "{} vs {free}",
            climb(&delayed)
        );
    }

    #[test]
    fn gusts_and_noise_are_drawn_from_the_seed() {
        let (quad, x) = hover();
        let plant = |seed| Plant {
            gust_g: 0.4,
            noise_position_m: 0.05,
            seed,
            ..Plant::default()
        };
        let draw = |seed| {
            let mut p = Perturbed::new(&plant(seed), &quad, &x, 20.0).unwrap();
            (p.gusts.clone(), p.measure(&x))
        };
        assert_eq!(draw(1), draw(1));
        assert!((draw(1).1[P] - draw(2).1[P]).abs() > 1e-6);
        let (gusts, _) = draw(1);
        assert!(gusts.len() >= 4, "{} gusts in 20 s", gusts.len());
        let weight = quad.mass_kg * GRAVITY;
        for (start, end, force) in gusts {
            assert!((end - start - 0.5).abs() < 1e-12);
            assert!((force.length() - 0.4 * weight).abs() < 1e-9 && force.z == 0.0);
        }
    }

    #[test]
    fn the_latency_gives_the_state_of_its_age() {
        let (quad, x0) = hover();
        let plant = Plant {
            latency_ms: 10.0,
            ..Plant::default()
        };
        let mut p = Perturbed::new(&plant, &quad, &x0, 1.0).unwrap();
        for k in 0..30 {
            let mut x = x0;
            x[P] = f64::from(k);
            p.observe(f64::from(k) * 0.001, &x);
        }
        let mut now = x0;
        now[P] = 29.0;
        assert!((p.measure(&now)[P] - 19.0).abs() < 1e-12);
    }

    #[test]
    fn out_of_range_fields_are_named() {
        let bad = |plant: Plant| plant.validate(0.001).unwrap_err().0;
        assert_eq!(
            bad(Plant {
                mass_scale: 0.0,
                ..Plant::default()
            }),
            "mass_scale"
        );
        assert_eq!(
            bad(Plant {
                rotor_scale: [1.0, -1.0, 1.0, 1.0],
                ..Plant::default()
            }),
            "rotor_scale"
        );
        assert_eq!(
            bad(Plant {
                latency_ms: 0.5,
                ..Plant::default()
            }),
            "latency_ms"
        );
        assert_eq!(
            bad(Plant {
                gust_g: f64::NAN,
                ..Plant::default()
            }),
            "gust_g"
        );
        assert!(Plant::default().validate(0.001).is_ok());
    }
}
