//! Race tracks: gates, the start pose, and their RON files.
//!
//! Tracks live in `tracks/*.ron`; the shipped ones are also embedded in the binary so their names
//! resolve from any directory. Loading validates every field and reports the file, line and field
//! of a problem; saving is atomic and round-trips.

mod geometry;

pub use geometry::{Crossing, GateFrame, LaneFrame, MISS_RADIUS_M};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::fsutil;

/// Width of a gate's solid frame around its opening when a file does not say, m.
pub const DEFAULT_BORDER_M: f64 = 0.2;

/// The tracks shipped in `tracks/` and embedded in the binary: (name, RON text). The paper's
/// three come first; the rest are the evaluation set ([`EVALUATION`]).
pub const BUILTIN: [(&str, &str); 9] = [
    ("circle", include_str!("../../tracks/circle.ron")),
    ("figure8", include_str!("../../tracks/figure8.ron")),
    ("split_s", include_str!("../../tracks/split_s.ron")),
    ("hairpin", include_str!("../../tracks/hairpin.ron")),
    ("oval", include_str!("../../tracks/oval.ron")),
    ("dive", include_str!("../../tracks/dive.ron")),
    ("slalom", include_str!("../../tracks/slalom.ron")),
    ("arena", include_str!("../../tracks/arena.ron")),
    ("ladder", include_str!("../../tracks/ladder.ron")),
];

/// The paper's tracks, on which the controllers' defaults are tuned.
pub const TUNING: [&str; 3] = ["circle", "figure8", "split_s"];

/// The evaluation set: tracks no default was ever tuned on, flown to check that what was tuned
/// on [`TUNING`] holds elsewhere.
pub const EVALUATION: [&str; 6] = ["hairpin", "oval", "dive", "slalom", "arena", "ladder"];

/// A race track: an ordered loop of gates flown `laps` times from `start`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Track", deny_unknown_fields)]
pub struct Track {
    /// Short name, used in reports.
    pub name: String,
    /// Laps of a race on this track.
    pub laps: u32,
    /// Where the quadrotor starts, hovering.
    pub start: Pose,
    /// The gates in race order.
    pub gates: Vec<Gate>,
}

/// A position with a heading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Pose", deny_unknown_fields)]
pub struct Pose {
    /// World position, m (z up).
    pub position: [f64; 3],
    /// Heading about world z, degrees.
    pub yaw_deg: f64,
}

/// A square or rectangular gate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename = "Gate", deny_unknown_fields)]
pub struct Gate {
    /// Centre of the opening, m.
    pub position: [f64; 3],
    /// Rotation of the traversal direction about world z, degrees (0: fly along +x).
    pub yaw_deg: f64,
    /// Rotation about the gate's width axis, degrees.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pitch_deg: f64,
    /// Rotation about the traversal direction, degrees.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub roll_deg: f64,
    /// Inner opening (width, height), m.
    pub size: [f64; 2],
    /// Width of the solid frame around the opening, m.
    #[serde(default = "default_border", skip_serializing_if = "is_default_border")]
    pub border_m: f64,
}

#[expect(
    clippy::trivially_copy_pass_by_ref,
    reason = "serde's skip_serializing_if passes a reference"
)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}
fn default_border() -> f64 {
    DEFAULT_BORDER_M
}
#[expect(
    clippy::trivially_copy_pass_by_ref,
    reason = "serde's skip_serializing_if passes a reference"
)]
fn is_default_border(x: &f64) -> bool {
    *x == DEFAULT_BORDER_M
}

impl Gate {
    /// An upright square gate of side `size_m` facing +x at `position`.
    #[must_use]
    pub fn new(position: [f64; 3], size_m: f64) -> Self {
        Self {
            position,
            yaw_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            size: [size_m, size_m],
            border_m: DEFAULT_BORDER_M,
        }
    }
}

/// A track file that cannot be used, with where the problem is.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not valid RON for a track.
    #[error("{path}:{line}:{column}: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line of the problem.
        line: usize,
        /// 1-based column of the problem.
        column: usize,
        /// What the parser expected or found.
        message: String,
    },
    /// A field has a value the track cannot have.
    #[error("{path}:{line}: {field}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line where the offending item starts (0 if unknown).
        line: usize,
        /// The field, e.g. `gates[2].size`.
        field: String,
        /// Why the value is refused.
        message: String,
    },
    /// Neither a file nor a built-in track has this name.
    #[error(
        "unknown track '{name}': no file {tried} and no built-in track of that name (built-in: {known})"
    )]
    Unknown {
        /// What was asked for.
        name: String,
        /// The path that was tried.
        tried: String,
        /// The built-in names.
        known: String,
    },
}

impl Track {
    /// Parses and validates RON `text`; `path` names the source in errors.
    ///
    /// # Errors
    /// [`TrackError::Syntax`] or [`TrackError::Invalid`] naming the line and field.
    pub fn from_ron(text: &str, path: &Path) -> Result<Self, TrackError> {
        let track: Self = ron::from_str(text).map_err(|e| TrackError::Syntax {
            path: path.to_owned(),
            line: e.position.line,
            column: e.position.col,
            message: e.code.to_string(),
        })?;
        track
            .validate()
            .map_err(|(field, item, message)| TrackError::Invalid {
                path: path.to_owned(),
                line: locate(text, &field, item),
                field,
                message,
            })?;
        Ok(track)
    }

    /// Reads a track file.
    ///
    /// # Errors
    /// Unreadable, malformed or invalid files, with their path.
    pub fn load(path: &Path) -> Result<Self, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_ron(&text, path)
    }

    /// Resolves `name_or_path`: an existing file, else `tracks/<name>.ron` in the working
    /// directory, else a built-in track of that name.
    ///
    /// # Errors
    /// [`TrackError::Unknown`] when nothing matches, or the file's own errors.
    pub fn resolve(name_or_path: &str) -> Result<Self, TrackError> {
        let as_path = Path::new(name_or_path);
        let looks_like_path = name_or_path.contains(['/', '\\'])
            || as_path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("ron"));
        if looks_like_path || as_path.is_file() {
            return Self::load(as_path);
        }
        let local = Path::new("tracks").join(format!("{name_or_path}.ron"));
        if local.is_file() {
            return Self::load(&local);
        }
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_ron(text, Path::new(&format!("<built-in {name}>")));
        }
        Err(TrackError::Unknown {
            name: name_or_path.to_owned(),
            tried: local.display().to_string(),
            known: BUILTIN.map(|(n, _)| n).join(", "),
        })
    }

    /// The track as pretty RON text, as written by [`Track::save`].
    ///
    /// # Panics
    /// Never: a `Track` always serialises.
    #[must_use]
    pub fn to_ron(&self) -> String {
        let config = ron::ser::PrettyConfig::new()
            .struct_names(true)
            .depth_limit(3);
        ron::ser::to_string_pretty(self, config).expect("a Track always serialises")
    }

    /// Writes the track to `path` atomically (temporary file, then rename).
    ///
    /// # Errors
    /// [`TrackError::Invalid`] if the track would not load back, or the file system's error.
    pub fn save(&self, path: &Path) -> Result<(), TrackError> {
        self.validate()
            .map_err(|(field, _, message)| TrackError::Invalid {
                path: path.to_owned(),
                line: 0,
                field,
                message,
            })?;
        fsutil::write_atomic(path, self.to_ron().as_bytes()).map_err(|source| TrackError::Io {
            path: path.to_owned(),
            source,
        })
    }

    /// The gates placed in the world.
    #[must_use]
    pub fn frames(&self) -> Vec<GateFrame> {
        self.gates.iter().map(GateFrame::new).collect()
    }

    /// What is wrong with the track, as `field: reason` (the first problem), or `None` when it
    /// would save and load back: what an editor shows while the track is being changed.
    #[must_use]
    pub fn problem(&self) -> Option<String> {
        self.validate()
            .err()
            .map(|(field, _, message)| format!("{field}: {message}"))
    }

    /// Checks every field. On failure returns (field path, index of the gate or 0, reason).
    fn validate(&self) -> Result<(), (String, usize, String)> {
        let bad =
            |field: String, item: usize, message: &str| Err((field, item, message.to_owned()));
        if self.laps < 1 {
            return bad("laps".into(), 0, "a race needs at least 1 lap");
        }
        if self.gates.len() < 2 {
            return bad("gates".into(), 0, "a track needs at least 2 gates");
        }
        if !finite(&self.start.position) || !self.start.yaw_deg.is_finite() {
            return bad(
                "start".into(),
                0,
                "position and yaw_deg must be finite numbers",
            );
        }
        for (i, g) in self.gates.iter().enumerate() {
            if !finite(&g.position) {
                return bad(format!("gates[{i}].position"), i, "must be finite numbers");
            }
            let angles = [
                ("yaw_deg", g.yaw_deg),
                ("pitch_deg", g.pitch_deg),
                ("roll_deg", g.roll_deg),
            ];
            if let Some((name, _)) = angles.iter().find(|(_, a)| !a.is_finite()) {
                return bad(format!("gates[{i}].{name}"), i, "must be a finite number");
            }
            if !finite(&g.size) || g.size.iter().any(|&s| s <= 0.0) {
                let msg = format!("width and height must be positive, got {:?}", g.size);
                return bad(format!("gates[{i}].size"), i, &msg);
            }
            if !g.border_m.is_finite() || g.border_m < 0.0 {
                return bad(format!("gates[{i}].border_m"), i, "must be ≥ 0");
            }
        }
        Ok(())
    }
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// Best-effort 1-based line of `field` in `text`: the `item`-th `Gate(` for gate fields, else the
/// first line naming the field.
fn locate(text: &str, field: &str, item: usize) -> usize {
    let (needle, nth) = if field.starts_with("gates[") {
        ("Gate(", item)
    } else {
        (field, 0)
    };
    text.lines()
        .enumerate()
        .filter(|(_, line)| line.contains(needle))
        .nth(nth)
        .map_or(0, |(i, _)| i + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_tracks_load_with_their_gate_counts() {
        let counts = [
            ("circle", 6),
            ("figure8", 6),
            ("split_s", 7),
            ("hairpin", 6),
            ("oval", 8),
            ("dive", 8),
            ("slalom", 8),
        ];
        for (name, n) in counts {
            let t = Track::resolve(name).unwrap();
            assert_eq!(t.gates.len(), n, "{name}");
            assert_eq!(t.laps, 3);
        }
    }

    #[test]
    fn save_round_trips() {
        let mut t = Track::resolve("split_s").unwrap();
        t.gates[2].pitch_deg = 12.5;
        t.gates[3].border_m = 0.35;
        let dir = std::env::temp_dir().join(format!("mppi-track-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("edited.ron");
        t.save(&path).unwrap();
        assert_eq!(Track::load(&path).unwrap(), t);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn syntax_errors_name_line_and_column() {
        let text = "Track(\n  name: \"x\",\n  laps: 3,\n  start: Pose(position: (0, 0, 1), yaw_deg: 0.0),\n  gates: [Gate(position: (1.0, 0.0), yaw_deg: 0.0, size: (1.0, 1.0))],\n)";
        let err = Track::from_ron(text, Path::new("bad.ron"))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("bad.ron:5:"), "{err}");
    }

    #[test]
    fn invalid_values_name_the_field_and_line() {
        let base = BUILTIN[0].1;
        let nan = base.replacen("size: (1.5, 1.5)", "size: (NaN, 1.5)", 3);
        let err = Track::from_ron(&nan, Path::new("t.ron"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("gates[0].size"), "{err}");
        let line = base.lines().position(|l| l.contains("Gate(")).unwrap() + 1;
        assert!(err.starts_with(&format!("t.ron:{line}:")), "{err}");

        let neg = base.replacen("size: (1.5, 1.5)", "size: (-1.5, 1.5)", 1);
        let err = Track::from_ron(&neg, Path::new("t.ron"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("gates[0].size") && err.contains("positive"),
            "{err}"
        );

        let laps = base.replacen("laps: 3", "laps: 0", 1);
        assert!(
            Track::from_ron(&laps, Path::new("t.ron"))
                .unwrap_err()
                .to_string()
                .contains("laps")
        );
    }

    #[test]
    fn unknown_names_list_the_builtins() {
        let err = Track::resolve("monaco").unwrap_err().to_string();
        assert!(err.contains("monaco") && err.contains("split_s"), "{err}");
    }
}
