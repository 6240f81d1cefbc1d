//! Randomized plants (`robustness --randomize N`): for each seed, `N` plants drawn uniformly from
//! ranges of every perturbation at once — mass, thrust, one weak rotor, motor lag, drag, wind,
//! gusts, torque, latency, command delay and sensor noise — as a drone of the field differs from
//! its model on a given day. The ranges are a RON file's (`--ranges FILE.ron`, every key
//! optional); the draws are a pure function of the seed, so a plant is named by its seed and
//! index and flies again from its `fly` flags.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Level, noise};

/// The ranges the randomized plants are drawn from, `[low, high]`, each uniformly and
/// independently. A RON file holds them as `Ranges(mass_scale: (0.9, 1.2), …)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Ranges", default, deny_unknown_fields)]
pub struct PlantRanges {
    /// Mass over the model's.
    pub mass_scale: (f64, f64),
    /// Every rotor's thrust over what is commanded.
    pub thrust_scale: (f64, f64),
    /// One rotor's further thrust factor (the rotor drawn too).
    pub weak_rotor: (f64, f64),
    /// Motor lag, ms.
    pub motor_lag_ms: (f64, f64),
    /// Drag as a multiple of D = (0.26, 0.28, 0.42) kg/s.
    pub drag_scale: (f64, f64),
    /// A steady horizontal wind, in units of the weight (its heading drawn too).
    pub wind_g: (f64, f64),
    /// Gusts, in units of the weight.
    pub gust_g: (f64, f64),
    /// A steady body torque's size, N·m (its axis drawn too).
    pub torque_nm: (f64, f64),
    /// Latency of the measured state, ms (drawn to whole ms, the plant's step).
    pub latency_ms: (f64, f64),
    /// Command delay, ms (drawn to whole ms).
    pub command_delay_ms: (f64, f64),
    /// Sensor noise, as a multiple of (0.02 m, 0.05 m/s, 0.01 rad, 0.05 rad/s).
    pub noise: (f64, f64),
}

impl Default for PlantRanges {
    /// Mass 0.8–1.3, thrust 0.8–1.1, one rotor 0.8–1.0, motor lag 10–50 ms, drag 0–2, wind
    /// 0–0.2 g, gusts 0–0.3 g, torque 0–0.02 N·m, latency 0–40 ms, command delay 0–20 ms, noise
    /// ×0–2.
    fn default() -> Self {
        Self {
            mass_scale: (0.8, 1.3),
            thrust_scale: (0.8, 1.1),
            weak_rotor: (0.8, 1.0),
            motor_lag_ms: (10.0, 50.0),
            drag_scale: (0.0, 2.0),
            wind_g: (0.0, 0.2),
            gust_g: (0.0, 0.3),
            torque_nm: (0.0, 0.02),
            latency_ms: (0.0, 40.0),
            command_delay_ms: (0.0, 20.0),
            noise: (0.0, 2.0),
        }
    }
}

/// Keys whose lower end must be positive (the others may start at zero).
const POSITIVE: [&str; 3] = ["mass_scale", "thrust_scale", "weak_rotor"];

impl PlantRanges {
    /// The ranges by key, in the file's order.
    fn by_key(&self) -> [(&'static str, (f64, f64)); 11] {
        [
            ("mass_scale", self.mass_scale),
            ("thrust_scale", self.thrust_scale),
            ("weak_rotor", self.weak_rotor),
            ("motor_lag_ms", self.motor_lag_ms),
            ("drag_scale", self.drag_scale),
            ("wind_g", self.wind_g),
            ("gust_g", self.gust_g),
            ("torque_nm", self.torque_nm),
            ("latency_ms", self.latency_ms),
            ("command_delay_ms", self.command_delay_ms),
            ("noise", self.noise),
        ]
    }

    /// Reads a ranges file, refusing bad syntax, unknown keys and empty or negative ranges with
    /// the file, the line and the key.
    ///
    /// # Errors
    /// What is wrong, as `FILE:LINE: key: reason`.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let ranges: Self = ron::from_str(&text)
            .map_err(|e| format!("{}:{}: {}", path.display(), e.position.line, e.code))?;
        for (key, (lo, hi)) in ranges.by_key() {
            let positive = POSITIVE.contains(&key);
            let bad = !(lo.is_finite() && hi.is_finite())
                || lo > hi
                || lo < 0.0
                || (positive && lo <= 0.0);
            if bad {
                let line = text
                    .lines()
                    .position(|l| l.trim_start().starts_with(key))
                    .map_or(0, |i| i + 1);
                let least = if positive { "above 0" } else { "at least 0" };
                return Err(format!(
                    "{}:{line}: {key}: ({lo}, {hi}) is not a range low ≤ high, {least}",
                    path.display()
                ));
            }
        }
        Ok(ranges)
    }

    /// `n` plants for `seed`, each a [`Level`] of the perturbation `randomized` (all of one
    /// seed in one row of the table, `label`), its flags those of `fly`.
    #[must_use]
    pub fn draw(&self, n: usize, seed: u64, label: &str) -> Vec<Level> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(RANDOMIZED_STREAM);
        (0..n)
            .map(|_| Level {
                perturbation: "randomized",
                label: label.to_owned(),
                value: 0.0,
                flags: self.plant_flags(&mut rng),
            })
            .collect()
    }

    /// One plant's `fly` flags.
    fn plant_flags(&self, rng: &mut ChaCha8Rng) -> Vec<String> {
        let mut draw = |(lo, hi): (f64, f64)| lo + (hi - lo) * rng.random::<f64>();
        let mass = draw(self.mass_scale);
        let thrust = draw(self.thrust_scale);
        let weak = draw(self.weak_rotor);
        let lag = draw(self.motor_lag_ms);
        let drag = draw(self.drag_scale);
        let wind = draw(self.wind_g);
        let gusts = draw(self.gust_g);
        let torque = draw(self.torque_nm);
        let latency = draw(self.latency_ms);
        let delay = draw(self.command_delay_ms);
        let noise_k = draw(self.noise);
        let rotor = rng.random_range(0..4);
        let heading = std::f64::consts::TAU * rng.random::<f64>();
        // A uniformly drawn axis: z uniform in [−1, 1], its azimuth uniform.
        let (z, azimuth) = (
            2.0 * rng.random::<f64>() - 1.0,
            std::f64::consts::TAU * rng.random::<f64>(),
        );
        let r = (1.0 - z * z).sqrt();
        let axis = [r * azimuth.cos(), r * azimuth.sin(), z];
        let rotors: Vec<String> = (0..4)
            .map(|i| format!("{:.4}", if i == rotor { weak } else { 1.0 }))
            .collect();
        let mut flags: Vec<String> = [
            ("mass-scale", format!("{mass:.4}")),
            ("thrust-scale", format!("{thrust:.4}")),
            ("rotor-scale", rotors.join(",")),
            ("motor-lag-ms", format!("{lag:.2}")),
            ("drag-scale", format!("{drag:.4}")),
            (
                "wind-g",
                format!("{:.4},{:.4},0", wind * heading.cos(), wind * heading.sin()),
            ),
            ("gust-g", format!("{gusts:.4}")),
            (
                "torque-nm",
                axis.map(|a| format!("{:.5}", torque * a)).join(","),
            ),
            // Whole milliseconds: the plant steps at 1 ms.
            ("latency-ms", format!("{:.0}", latency.round())),
            ("command-delay-ms", format!("{:.0}", delay.round())),
        ]
        .into_iter()
        // `--flag=value`: a vector whose first component is negative is not taken for a flag.
        .map(|(flag, value)| format!("--{flag}={value}"))
        .collect();
        flags.extend(noise(noise_k));
        flags
    }
}

/// The `ChaCha8` stream the randomized plants are drawn from (the plant's own gusts and noise
/// draw from theirs, `sim::plant`).
const RANDOMIZED_STREAM: u64 = 3;

#[cfg(test)]
mod tests {
    use super::*;

    /// The value `flag=` sets in `flags`.
    fn value<'a>(flags: &'a [String], flag: &str) -> &'a str {
        flags
            .iter()
            .find_map(|f| f.strip_prefix(&format!("{flag}=")))
            .expect(flag)
    }

    #[test]
    fn plants_are_drawn_within_the_ranges_and_fixed_by_the_seed() {
        let ranges = PlantRanges::default();
        let plants = ranges.draw(200, 7, "200 plants");
        assert_eq!(plants, ranges.draw(200, 7, "200 plants"));
        assert_ne!(plants, ranges.draw(200, 8, "200 plants"));
        let mut masses = Vec::new();
        for p in &plants {
            let mass: f64 = value(&p.flags, "--mass-scale").parse().unwrap();
            assert!((0.8..=1.3).contains(&mass), "{mass}");
            masses.push(mass);
            let rotors: Vec<f64> = value(&p.flags, "--rotor-scale")
                .split(',')
                .map(|r| r.parse().unwrap())
                .collect();
            assert_eq!(rotors.len(), 4);
            assert!(
                rotors.iter().filter(|&&r| r < 1.0).count() <= 1,
                "{rotors:?}"
            );
            assert!(rotors.iter().all(|r| (0.8..=1.0).contains(r)));
            let torque: Vec<f64> = value(&p.flags, "--torque-nm")
                .split(',')
                .map(|t| t.parse().unwrap())
                .collect();
            let size = torque.iter().map(|t| t * t).sum::<f64>().sqrt();
            assert!(size <= 0.02 + 1e-4, "{size}");
            let latency: f64 = value(&p.flags, "--latency-ms").parse().unwrap();
            assert!((0.0..=40.0).contains(&latency));
        }
        // Spread over the range, not stuck at one end.
        let low = masses.iter().filter(|&&m| m < 1.05).count();
        assert!((60..140).contains(&low), "{low} of 200 below the middle");
    }

    #[test]
    fn a_ranges_file_sets_some_keys_and_bad_ones_are_refused_with_line_and_key() {
        let dir = std::env::temp_dir().join(format!("mppi-ranges-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.ron");
        std::fs::write(&path, "Ranges(\n    mass_scale: (1.0, 1.2),\n)\n").unwrap();
        let ranges = PlantRanges::load(&path).unwrap();
        assert_eq!(ranges.mass_scale, (1.0, 1.2));
        assert_eq!(ranges.latency_ms, PlantRanges::default().latency_ms);
        for (text, needle) in [
            ("(\n    mass_scale: (1.2, 1.0),\n)\n", "r.ron:2: mass_scale"),
            (
                "(\n    thrust_scale: (0.0, 1.0),\n)\n",
                "r.ron:2: thrust_scale",
            ),
            (
                "(\n    latency_ms: (-5.0, 10.0),\n)\n",
                "r.ron:2: latency_ms",
            ),
            ("(\n    mass: (1.0, 1.1),\n)\n", "r.ron:2:"),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = PlantRanges::load(&path).unwrap_err();
            assert!(e.contains(needle), "{needle:?} not in {e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
