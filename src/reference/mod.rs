//! Reference trajectories: the time-optimal planner that makes them, the time-indexed
//! [`Trajectory`] with its CSV file format, and the arc-length path the contouring objective follows.
//!
//! The shipped references (`tracks/<name>_ref.csv`, three laps each, made by `mppi-racing plan`)
//! are embedded in the binary like the tracks, so `fly --objective tracking` needs no file.

mod path;
mod planner;

pub use path::ArcPath;
pub use planner::{
    Plan, PlanError, PlanProblem, PlanProgress, PlanSettings, Ramp, WARM_START_REACH_M, plan,
    plan_from,
};

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::DVec3;

use crate::fsutil;
use crate::model::{INPUT_DIM, Input, Q, STATE_DIM, State, T, V, position_of};

/// The CSV header: time, the 17 state components, the 4 inputs.
pub const CSV_HEADER: &str = "t,px,py,pz,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz,T1,T2,T3,T4,dT1,dT2,dT3,dT4";

/// The references shipped in `tracks/`, by track name.
pub const BUILTIN: [(&str, &str); 9] = [
    ("circle", include_str!("../../tracks/circle_ref.csv")),
    ("figure8", include_str!("../../tracks/figure8_ref.csv")),
    ("split_s", include_str!("../../tracks/split_s_ref.csv")),
    ("hairpin", include_str!("../../tracks/hairpin_ref.csv")),
    ("oval", include_str!("../../tracks/oval_ref.csv")),
    ("dive", include_str!("../../tracks/dive_ref.csv")),
    ("slalom", include_str!("../../tracks/slalom_ref.csv")),
    ("arena", include_str!("../../tracks/arena_ref.csv")),
    ("ladder", include_str!("../../tracks/ladder_ref.csv")),
];

/// One time sample: the state and the input held from it to the next sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Time from the start, s.
    pub t: f64,
    /// State at `t`.
    pub x: State<f64>,
    /// Input from `t` on (rotor-thrust rates, N/s).
    pub u: Input<f64>,
}

/// A time-parameterised full-state trajectory, samples in increasing time.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// The samples.
    pub samples: Vec<Sample>,
}

/// A reference file that cannot be used, with where the problem is.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A line or field of the file is malformed.
    #[error("{path}:{line}: {field}: {message}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The column name, or `header`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The trajectory does not fly the track it is meant for.
    #[error("{path}: not a reference for track '{track}' ({laps} laps): {message}")]
    WrongTrack {
        /// The file.
        path: PathBuf,
        /// The track.
        track: String,
        /// Laps of the race.
        laps: u32,
        /// What the referee saw.
        message: String,
    },
}

impl Trajectory {
    /// The trajectory through `states` (time, state) in increasing time (checked in debug
    /// builds), each sample's input the thrust rates that carry its thrusts to the next sample's
    /// (the last holds them): a flight's control steps in the form of a reference.
    #[must_use]
    pub fn from_states(states: &[(f64, State<f64>)]) -> Self {
        let samples = states
            .iter()
            .enumerate()
            .map(|(i, &(t, x))| {
                let u = states
                    .get(i + 1)
                    .map_or([0.0; INPUT_DIM], |&(next_t, next)| {
                        debug_assert!(next_t > t, "states in increasing time");
                        std::array::from_fn(|r| (next[T + r] - x[T + r]) / (next_t - t))
                    });
                Sample { t, x, u }
            })
            .collect();
        Self { samples }
    }

    /// Duration from the first to the last sample, s.
    #[must_use]
    pub fn duration_s(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }

    /// The state at time `t`, interpolated: position by cubic Hermite on the velocities (exact to
    /// the third order of the flown motion), the rest linearly, the quaternion renormalised.
    /// Before the start it holds the first state. After the end it flies on at the last
    /// interval's acceleration (the rest held), as the drone would with its last attitude and
    /// thrusts: a reference ends just past the finish gate at full speed, and a tracker told to
    /// stop at its last point would brake before the finish.
    #[must_use]
    pub fn state_at(&self, t: f64) -> State<f64> {
        let s = &self.samples;
        let i = s.partition_point(|a| a.t <= t);
        if i == 0 {
            return s[0].x;
        }
        if i == s.len() {
            let end = &s[s.len() - 1];
            let (mut x, after) = (end.x, t - end.t);
            // The last interval's acceleration (none for a single sample).
            let accel: [f64; 3] = match s.len().checked_sub(2).map(|j| &s[j]) {
                Some(b) if end.t > b.t => {
                    std::array::from_fn(|j| (end.x[V + j] - b.x[V + j]) / (end.t - b.t))
                }
                _ => [0.0; 3],
            };
            for (j, a) in accel.into_iter().enumerate() {
                x[j] += (end.x[V + j] + 0.5 * a * after) * after;
                x[V + j] += a * after;
            }
            return x;
        }
        let (a, b) = (&s[i - 1], &s[i]);
        let h = b.t - a.t;
        let f = (t - a.t) / h;
        let mut x: State<f64> = std::array::from_fn(|j| a.x[j] + f * (b.x[j] - a.x[j]));
        let (h00, h10, h01, h11) = (
            2.0 * f * f * f - 3.0 * f * f + 1.0,
            f * f * f - 2.0 * f * f + f,
            -2.0 * f * f * f + 3.0 * f * f,
            f * f * f - f * f,
        );
        for j in 0..3 {
            x[j] = h00 * a.x[j] + h10 * h * a.x[V + j] + h01 * b.x[j] + h11 * h * b.x[V + j];
        }
        let norm = x[Q..Q + 4].iter().map(|v| v * v).sum::<f64>().sqrt();
        for v in &mut x[Q..Q + 4] {
            *v /= norm;
        }
        x
    }

    /// The input averaged over `[t0, t1]` (each sample's input is held until the next sample),
    /// which moves the thrusts over that span as the trajectory does; zero outside its time
    /// span (the thrusts held), so a window across its end averages in zeros for the part past
    /// it.
    #[must_use]
    pub fn mean_input(&self, t0: f64, t1: f64) -> Input<f64> {
        let mut sum = [0.0; INPUT_DIM];
        if t1 <= t0 {
            return sum;
        }
        let first = self
            .samples
            .partition_point(|a| a.t <= t0)
            .saturating_sub(1);
        for pair in self.samples[first..].windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            if a.t >= t1 {
                break;
            }
            let overlap = b.t.min(t1) - a.t.max(t0);
            if overlap > 0.0 {
                for (s, u) in sum.iter_mut().zip(a.u) {
                    *s += u * overlap;
                }
            }
        }
        sum.map(|s| s / (t1 - t0))
    }

    /// Positions of every sample, for drawing and for the arc-length path.
    #[must_use]
    pub fn positions(&self) -> Vec<DVec3> {
        self.samples.iter().map(|s| position_of(&s.x)).collect()
    }

    /// The CSV text: [`CSV_HEADER`], then one line per sample.
    #[must_use]
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(self.samples.len() * 260);
        out.push_str(CSV_HEADER);
        out.push('\n');
        for s in &self.samples {
            write!(out, "{:.6}", s.t).expect("writing to a String");
            for v in s.x.iter().chain(&s.u) {
                write!(out, ",{v:.9}").expect("writing to a String");
            }
            out.push('\n');
        }
        out
    }

    /// Writes the CSV atomically.
    ///
    /// # Errors
    /// [`ReferenceError::Io`].
    pub fn save(&self, path: &Path) -> Result<(), ReferenceError> {
        fsutil::write_atomic(path, self.to_csv().as_bytes()).map_err(|source| ReferenceError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Parses CSV `text`; `path` names the source in errors.
    ///
    /// # Errors
    /// [`ReferenceError::Malformed`] naming the line and column of the first problem.
    pub fn from_csv(text: &str, path: &Path) -> Result<Self, ReferenceError> {
        let bad = |line: usize, field: &str, message: String| ReferenceError::Malformed {
            path: path.to_path_buf(),
            line,
            field: field.to_string(),
            message,
        };
        let columns: Vec<&str> = CSV_HEADER.split(',').collect();
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((header_index, header)) = lines.next() else {
            return Err(bad(1, "header", "the file is empty".into()));
        };
        let found: Vec<&str> = header.split(',').map(str::trim).collect();
        if found != columns {
            return Err(bad(
                header_index + 1,
                "header",
                format!("expected `{CSV_HEADER}`, found `{header}`"),
            ));
        }
        let mut samples: Vec<Sample> = Vec::new();
        for (i, line) in lines {
            let n = i + 1;
            let values: Vec<&str> = line.split(',').collect();
            if values.len() != columns.len() {
                return Err(bad(
                    n,
                    "row",
                    format!("{} values, expected {}", values.len(), columns.len()),
                ));
            }
            let mut row = [0.0; 1 + STATE_DIM + INPUT_DIM];
            for ((slot, text), name) in row.iter_mut().zip(&values).zip(&columns) {
                *slot = text
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        bad(n, name, format!("`{}` is not a finite number", text.trim()))
                    })?;
            }
            let t = row[0];
            // Time 0 is the race start: the tracking objective reads the reference at race time.
            if samples.is_empty() && t != 0.0 {
                return Err(bad(
                    n,
                    "t",
                    format!("the first sample must be at t = 0, found {t}"),
                ));
            }
            if let Some(prev) = samples.last()
                && t <= prev.t
            {
                return Err(bad(
                    n,
                    "t",
                    format!("time {t} does not increase (previous {})", prev.t),
                ));
            }
            let q_norm = row[1 + Q..1 + Q + 4]
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt();
            if (q_norm - 1.0).abs() > 1e-3 {
                return Err(bad(
                    n,
                    "qw",
                    format!("quaternion norm {q_norm:.4}, expected 1"),
                ));
            }
            samples.push(Sample {
                t,
                x: std::array::from_fn(|j| row[1 + j]),
                u: std::array::from_fn(|j| row[1 + STATE_DIM + j]),
            });
        }
        if samples.len() < 2 {
            return Err(bad(
                1,
                "row",
                "a reference needs at least two samples".into(),
            ));
        }
        Ok(Self { samples })
    }

    /// Reads a reference CSV file.
    ///
    /// # Errors
    /// [`ReferenceError::Io`] or [`ReferenceError::Malformed`].
    pub fn load(path: &Path) -> Result<Self, ReferenceError> {
        let text = std::fs::read_to_string(path).map_err(|source| ReferenceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_csv(&text, path)
    }

    /// The shipped reference of a built-in track, if it has one.
    ///
    /// # Panics
    /// Never for the shipped files (a test parses them all).
    #[must_use]
    pub fn builtin(track: &str) -> Option<Self> {
        BUILTIN
            .iter()
            .find(|(name, _)| *name == track)
            .map(|(name, text)| {
                Self::from_csv(text, Path::new(&format!("tracks/{name}_ref.csv")))
                    .expect("shipped references parse (tested)")
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_inputs_move_the_thrusts_as_the_reference_does() {
        let reference = Trajectory::builtin("circle").unwrap();
        // Windows of the MPPI step, which do not line up with the reference's samples.
        // (The file's times have 1 µs steps, its thrusts and rates 1e-9: a few 1e-5 N apart.)
        let dt = 0.03;
        for k in 0..200 {
            let t = k as f64 * dt;
            let u = reference.mean_input(t, t + dt);
            let (from, to) = (reference.state_at(t), reference.state_at(t + dt));
            for i in 0..4 {
                let reached = from[T + i] + u[i] * dt;
                assert!((reached - to[T + i]).abs() < 1e-4, "{t} s, rotor {i}");
            }
        }
        // Past the end the thrusts are held.
        let end = reference.duration_s();
        let zero = |u: Input<f64>| u.iter().all(|&v| v == 0.0);
        assert!(zero(reference.mean_input(end, end + 1.0)));
        assert!(zero(reference.mean_input(1.0, 1.0)));
    }

    #[test]
    fn past_its_end_a_reference_flies_on_at_its_last_acceleration() {
        let reference = Trajectory::builtin("split_s").unwrap();
        let [.., before, end] = reference.samples.as_slice() else {
            panic!("a reference has samples");
        };
        let later = reference.state_at(end.t + 0.5);
        for j in 0..3 {
            let accel = (end.x[V + j] - before.x[V + j]) / (end.t - before.t);
            let p = end.x[j] + 0.5 * end.x[V + j] + 0.125 * accel;
            assert!((later[j] - p).abs() < 1e-12);
            assert!((later[V + j] - (end.x[V + j] + 0.5 * accel)).abs() < 1e-12);
        }
        assert_eq!(later[V + 3..], end.x[V + 3..]);
        // Before the start it holds the first state.
        let first = reference.samples[0].x.map(f64::to_bits);
        assert_eq!(reference.state_at(-1.0).map(f64::to_bits), first);
    }
}
