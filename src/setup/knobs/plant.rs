//! The plant's knobs — how the simulated drone differs from the controllers' model, what
//! disturbs it and how late its state arrives ([`crate::sim::Plant`]) — as `fly`'s flags and as a
//! plant file (`--plant FILE.ron`), with the same names; a flag overrides the file's key.

use clap::Args;
use serde::{Deserialize, Serialize};

use super::file::{KnobError, KnobFile};
use crate::setup::rules::{non_negative_f64, positive_f64};
use crate::sim::{Plant, SimConfig};

/// The plant's knobs, each `None` where the model's value holds (no perturbation). A plant file
/// holds them as `Plant(mass_scale: 1.15, …)` or unnamed, `(mass_scale: 1.15, …)`.
#[derive(Args, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Plant", deny_unknown_fields)]
pub struct PlantKnobs {
    /// Plant: mass over the model's (the controllers are not told) [default: 1].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub mass_scale: Option<f64>,
    /// Plant: inertia over the model's [default: 1].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub inertia_scale: Option<f64>,
    /// Plant: thrust each rotor produces over what is commanded [default: 1].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub thrust_scale: Option<f64>,
    /// Plant: a further thrust factor per rotor, four comma-separated (one weak motor:
    /// 1,1,0.8,1) [default: 1,1,1,1].
    #[arg(long, value_delimiter = ',', value_parser = positive_f64, allow_negative_numbers = true)]
    pub rotor_scale: Option<Vec<f64>>,
    /// Plant: time constant of the lag from commanded to produced thrust, ms (5" racing motors:
    /// about 30) [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub motor_lag_ms: Option<f64>,
    /// Plant: body drag as a multiple of D = (0.26, 0.28, 0.42) kg/s [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub drag_scale: Option<f64>,
    /// Plant: a steady external force, x,y,z in units of the weight (world frame)
    /// [default: 0,0,0].
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub wind_g: Option<Vec<f64>>,
    /// Plant: gusts of this horizontal force, in units of the weight, at times and in directions
    /// drawn from the seed [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub gust_g: Option<f64>,
    /// Plant: how long each gust blows, s [default: 0.5].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub gust_duration_s: Option<f64>,
    /// Plant: mean time between gusts, s [default: 2].
    #[arg(long, value_parser = positive_f64, allow_negative_numbers = true)]
    pub gust_interval_s: Option<f64>,
    /// Plant: a steady external torque, x,y,z in the body frame, N·m [default: 0,0,0].
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub torque_nm: Option<Vec<f64>>,
    /// Plant: age of the state the controller is given, ms [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub latency_ms: Option<f64>,
    /// Plant: time from a control step to its input acting, ms [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub command_delay_ms: Option<f64>,
    /// Plant: σ of the noise on the measured position, m [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub noise_position_m: Option<f64>,
    /// Plant: σ of the noise on the measured velocity, m/s [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub noise_velocity_m_s: Option<f64>,
    /// Plant: σ of the noise on the measured attitude, about each body axis, rad [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub noise_attitude_rad: Option<f64>,
    /// Plant: σ of the noise on the measured body rates, rad/s [default: 0].
    #[arg(long, value_parser = non_negative_f64, allow_negative_numbers = true)]
    pub noise_body_rate_rad_s: Option<f64>,
}

impl KnobFile for PlantKnobs {
    const HEADER: &'static str =
        "mppi-racing plant: `fly --plant FILE.ron` (a flag on the command line overrides a key)";
    const REPORT_KEY: &'static str = "plant";

    fn check(&self) -> Result<(), KnobError> {
        self.plant(0).map(drop)
    }
}

impl PlantKnobs {
    /// Every knob of `plant`, set (what reports carry).
    #[must_use]
    pub fn from_plant(plant: &Plant) -> Self {
        Self {
            mass_scale: Some(plant.mass_scale),
            inertia_scale: Some(plant.inertia_scale),
            thrust_scale: Some(plant.thrust_scale),
            rotor_scale: Some(plant.rotor_scale.to_vec()),
            motor_lag_ms: Some(plant.motor_lag_ms),
            drag_scale: Some(plant.drag_scale),
            wind_g: Some(plant.wind_g.to_vec()),
            gust_g: Some(plant.gust_g),
            gust_duration_s: Some(plant.gust_duration_s),
            gust_interval_s: Some(plant.gust_interval_s),
            torque_nm: Some(plant.torque_nm.to_vec()),
            latency_ms: Some(plant.latency_ms),
            command_delay_ms: Some(plant.command_delay_ms),
            noise_position_m: Some(plant.noise_position_m),
            noise_velocity_m_s: Some(plant.noise_velocity_m_s),
            noise_attitude_rad: Some(plant.noise_attitude_rad),
            noise_body_rate_rad_s: Some(plant.noise_body_rate_rad_s),
        }
    }

    /// The plant these knobs describe, its draws seeded by `seed` (the race's).
    ///
    /// # Errors
    /// A knob out of range (a vector of the wrong length, a latency that is not a whole number
    /// of plant steps), named.
    pub fn plant(&self, seed: u64) -> Result<Plant, KnobError> {
        let d = Plant::default();
        let vector =
            |key: &str, v: &Option<Vec<f64>>, default: &[f64]| -> Result<Vec<f64>, KnobError> {
                let v = v.clone().unwrap_or_else(|| default.to_vec());
                if v.len() == default.len() {
                    Ok(v)
                } else {
                    Err(KnobError::new(
                        key,
                        format!("needs {} numbers, got {}", default.len(), v.len()),
                    ))
                }
            };
        let array = |v: Vec<f64>| -> [f64; 3] { [v[0], v[1], v[2]] };
        let rotor = vector("rotor_scale", &self.rotor_scale, &d.rotor_scale)?;
        let plant = Plant {
            mass_scale: self.mass_scale.unwrap_or(d.mass_scale),
            inertia_scale: self.inertia_scale.unwrap_or(d.inertia_scale),
            thrust_scale: self.thrust_scale.unwrap_or(d.thrust_scale),
            rotor_scale: [rotor[0], rotor[1], rotor[2], rotor[3]],
            motor_lag_ms: self.motor_lag_ms.unwrap_or(d.motor_lag_ms),
            drag_scale: self.drag_scale.unwrap_or(d.drag_scale),
            wind_g: array(vector("wind_g", &self.wind_g, &d.wind_g)?),
            gust_g: self.gust_g.unwrap_or(d.gust_g),
            gust_duration_s: self.gust_duration_s.unwrap_or(d.gust_duration_s),
            gust_interval_s: self.gust_interval_s.unwrap_or(d.gust_interval_s),
            torque_nm: array(vector("torque_nm", &self.torque_nm, &d.torque_nm)?),
            latency_ms: self.latency_ms.unwrap_or(d.latency_ms),
            command_delay_ms: self.command_delay_ms.unwrap_or(d.command_delay_ms),
            noise_position_m: self.noise_position_m.unwrap_or(d.noise_position_m),
            noise_velocity_m_s: self.noise_velocity_m_s.unwrap_or(d.noise_velocity_m_s),
            noise_attitude_rad: self.noise_attitude_rad.unwrap_or(d.noise_attitude_rad),
            noise_body_rate_rad_s: self
                .noise_body_rate_rad_s
                .unwrap_or(d.noise_body_rate_rad_s),
            seed,
        };
        plant
            .validate(SimConfig::default().plant_dt_s)
            .map_err(|(key, message)| KnobError::new(key, message))?;
        Ok(plant)
    }
}
