//! `--record`: a run streamed to a Rerun viewer or written to an `.rrd` file.
//!
//! Entities (all in metres, world frame z up), on a `sim_time` duration timeline and a `step`
//! sequence (one per control step):
//! - `world/gates/<i>` (static): each gate's opening and outer frame as line loops, labelled;
//!   `world/start` (static): the start position;
//! - `world/drone`: the body pose (`Transform3D`), with a static X-frame body and rotors below it;
//! - `world/trail`: the flown path so far (updated every 10 steps and at the end); `world/predicted`: the optimal predicted trajectory;
//!   `world/samples`: the N lowest-cost sampled trajectories of the iteration, best brightest;
//! - `plots/speed_m_s`; `plots/thrust_n` (series: total, rotor 1..4); `plots/solve_ms`;
//!   `plots/optimizer` (series: minimum cost, effective sample size); `race` (series: target
//!   gate, lap);
//! - `run/metadata` (static): track, objective, solver, seed and parameters; `run/result`: the
//!   final metrics.

use std::net::{TcpStream, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

use rerun::{
    Color, LineStrips3D, Points3D, Quaternion, RecordingStream, Scalars, SeriesLines, TextDocument,
    Transform3D,
};

use crate::model::{Q, QuadParams, T, position_of};
use crate::sim::{RunReport, StepView, speed, total_thrust};
use crate::track::Track;

/// Where a recording goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Sink {
    /// An `.rrd` file.
    File(PathBuf),
    /// A running viewer at this gRPC URL (`rerun+http://host:port/proxy`).
    Viewer(String),
    /// A viewer started for this run (`rerun` must be on `PATH`).
    Spawn,
}

/// Control steps between two updates of the logged trail.
const TRAIL_EVERY_STEPS: i64 = 10;

/// The URL a stock viewer listens on.
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Sampled trajectories logged per MPPI iteration unless asked otherwise (the lowest-cost ones).
pub const DEFAULT_BEST_SAMPLES: usize = 64;

/// Why a recording could not start.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The `.rrd` file cannot be created.
    #[error("cannot write recording {path}: {reason}")]
    Unwritable {
        /// The file asked for.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// Nothing listens at the viewer's address.
    #[error(
        "no Rerun viewer reachable at {url} ({reason}); start one with `rerun` \
         (pip install rerun-sdk==0.36.3), pass --spawn-viewer, or record to a file with --record out.rrd"
    )]
    Unreachable {
        /// The URL tried.
        url: String,
        /// What the connection attempt said.
        reason: String,
    },
    /// Buffered data could not be written out at the end.
    #[error("recording could not be flushed: {0}")]
    Flush(String),
    /// The Rerun SDK refused.
    #[error("rerun: {0}")]
    Rerun(#[from] rerun::RecordingStreamError),
}

/// A run being recorded.
pub struct Recorder {
    rec: RecordingStream,
    best_samples: usize,
    trail: Vec<[f32; 3]>,
    step: i64,
    /// The first logging error, reported once at the end instead of on every step.
    first_error: Option<rerun::RecordingStreamError>,
}

impl Recorder {
    /// Opens `sink`; a file is created (and a viewer's address probed) before anything flies.
    ///
    /// # Errors
    /// [`RecordError`] naming the file or address.
    pub fn open(sink: &Sink, best_samples: usize) -> Result<Self, RecordError> {
        let builder = rerun::RecordingStreamBuilder::new("mppi-racing");
        let rec = match sink {
            Sink::File(path) => {
                check_writable(path)?;
                builder.save(path).map_err(|e| RecordError::Unwritable {
                    path: path.clone(),
                    reason: e.to_string(),
                })?
            }
            Sink::Viewer(url) => {
                probe(url)?;
                builder.connect_grpc_opts(url.clone())?
            }
            Sink::Spawn => builder.spawn()?,
        };
        Ok(Self {
            rec,
            best_samples,
            trail: Vec::new(),
            step: 0,
            first_error: None,
        })
    }

    fn keep<E: Into<rerun::RecordingStreamError>>(&mut self, result: Result<(), E>) {
        if let Err(e) = result
            && self.first_error.is_none()
        {
            self.first_error = Some(e.into());
        }
    }

    /// Logs the static scene (gates, start, drone body) and the run's metadata.
    pub fn log_setup(&mut self, track: &Track, quad: &QuadParams, metadata_markdown: &str) {
        for (i, frame) in track.frames().iter().enumerate() {
            let loops = [frame.corners(false), frame.corners(true)].map(|c| {
                let mut strip: Vec<[f32; 3]> = c.iter().map(|p| p.as_vec3().to_array()).collect();
                strip.push(strip[0]);
                strip
            });
            let gate = LineStrips3D::new(loops)
                .with_colors([Color::from_rgb(255, 140, 0), Color::from_rgb(120, 120, 120)])
                .with_radii([0.03, 0.05])
                .with_labels([format!("gate {i}"), String::new()]);
            let r = self.rec.log_static(format!("world/gates/{i}"), &gate);
            self.keep(r);
        }
        let start = Points3D::new([track.start.position.map(|v| v as f32)])
            .with_labels(["start"])
            .with_radii([0.1]);
        let r = self.rec.log_static("world/start", &start);
        self.keep(r);
        // X frame: arms on the diagonals, rotors at their ends (body frame, so the pose moves it).
        let a = (quad.arm_m / std::f64::consts::SQRT_2) as f32;
        // Rotor i at the corner whose torque signs match the rotor sums in `model::derivative`:
        // 1 front-left, 2 rear-left, 3 rear-right, 4 front-right (body x forward, y left).
        let rotors = [[a, a, 0.0], [-a, a, 0.0], [-a, -a, 0.0], [a, -a, 0.0]];
        let arms = LineStrips3D::new([[rotors[0], rotors[2]], [rotors[1], rotors[3]]])
            .with_radii([0.015])
            .with_colors([Color::from_rgb(40, 40, 40)]);
        let r = self.rec.log_static("world/drone/body", &arms);
        self.keep(r);
        let (front, rear) = (Color::from_rgb(220, 40, 40), Color::from_rgb(40, 120, 220));
        let discs = Points3D::new(rotors)
            .with_radii([0.06])
            .with_colors([front, rear, rear, front]);
        let r = self.rec.log_static("world/drone/rotors", &discs);
        self.keep(r);
        let series: [(&str, &[&str]); 3] = [
            (
                "plots/thrust_n",
                &["total", "rotor 1", "rotor 2", "rotor 3", "rotor 4"],
            ),
            ("plots/optimizer", &["min cost", "effective samples"]),
            ("race", &["target gate", "lap"]),
        ];
        for (path, names) in series {
            let lines = SeriesLines::new().with_names(names.iter().copied());
            let r = self.rec.log_static(path, &lines);
            self.keep(r);
        }
        let r = self.rec.log_static(
            "run/metadata",
            &TextDocument::from_markdown(metadata_markdown),
        );
        self.keep(r);
    }

    /// Logs one control step.
    pub fn log_step(&mut self, view: &mut StepView<'_>) {
        let x = view.state;
        self.rec
            .set_time("sim_time", Duration::from_secs_f64(view.time_s.max(0.0)));
        self.rec.set_time_sequence("step", self.step);
        self.step += 1;

        let position = position_of(x).as_vec3().to_array();
        let q = Quaternion::from_wxyz([
            x[Q] as f32,
            x[Q + 1] as f32,
            x[Q + 2] as f32,
            x[Q + 3] as f32,
        ]);
        let r = self.rec.log(
            "world/drone",
            &Transform3D::from_translation_rotation(position, q),
        );
        self.keep(r);
        self.trail.push(position);
        // The whole trail is one strip; re-logged every few steps (not every step) so that the
        // file grows linearly rather than quadratically with the flight.
        if self.step % TRAIL_EVERY_STEPS == 1 {
            self.log_trail();
        }

        // Read before the diagnostics are borrowed: on the GPU this maps the sample buffers.
        let samples = view.controller.sampled_paths(self.best_samples);
        let d = view.controller.diagnostics();
        let predicted: Vec<[f32; 3]> = d.predicted.iter().map(|p| p.as_vec3().to_array()).collect();
        let r = self.rec.log(
            "world/predicted",
            &LineStrips3D::new([predicted])
                .with_radii([0.025])
                .with_colors([Color::from_rgb(50, 205, 50)]),
        );
        self.keep(r);
        if !samples.is_empty() {
            let n = samples.len() as f32;
            let colors: Vec<Color> = (0..samples.len())
                .map(|rank| {
                    let bright = 1.0 - 0.8 * rank as f32 / n;
                    Color::from_unmultiplied_rgba(
                        255,
                        (200.0 * bright) as u8,
                        0,
                        (40.0 + 160.0 * bright) as u8,
                    )
                })
                .collect();
            let strips = samples.iter().map(|(_, path)| {
                path.iter()
                    .map(|p| p.as_vec3().to_array())
                    .collect::<Vec<_>>()
            });
            let r = self.rec.log(
                "world/samples",
                &LineStrips3D::new(strips)
                    .with_colors(colors)
                    .with_radii([0.005]),
            );
            self.keep(r);
        }

        // Series that share a unit share an entity, so the viewer draws them in one plot.
        let thrust = [total_thrust(x), x[T], x[T + 1], x[T + 2], x[T + 3]];
        let gate = d.target_gate.map_or(-1.0, |g| g as f64);
        let scalars: [(&str, &[f64]); 5] = [
            ("plots/speed_m_s", &[speed(x)]),
            ("plots/thrust_n", &thrust),
            ("plots/solve_ms", &[d.solve_s * 1e3]),
            ("plots/optimizer", &[d.min_cost, d.effective_samples]),
            ("race", &[gate, f64::from(view.lap)]),
        ];
        for (path, values) in scalars {
            let r = self.rec.log(path, &Scalars::new(values.iter().copied()));
            self.keep(r);
        }
    }

    fn log_trail(&mut self) {
        let trail = LineStrips3D::new([self.trail.clone()])
            .with_radii([0.02])
            .with_colors([Color::from_rgb(30, 144, 255)]);
        let r = self.rec.log("world/trail", &trail);
        self.keep(r);
    }

    /// Logs the final metrics, flushes and closes the recording.
    ///
    /// # Errors
    /// The first error met while logging or flushing.
    pub fn finish(mut self, report: &RunReport) -> Result<(), RecordError> {
        self.log_trail();
        // How far behind the reference each gate pass is, at the pass's time (on the sim-time
        // timeline only: a pass falls between control steps).
        if let Some(planned) = &report.reference_pass_times_s {
            self.rec.disable_timeline("step");
            let lines = SeriesLines::new().with_names(["behind the reference at the pass"]);
            let r = self.rec.log_static("plots/gap_to_reference_s", &lines);
            self.keep(r);
            for (pass, reference) in report.passes.iter().zip(planned) {
                self.rec
                    .set_time("sim_time", Duration::from_secs_f64(pass.time_s));
                let r = self.rec.log(
                    "plots/gap_to_reference_s",
                    &Scalars::new([pass.time_s - reference]),
                );
                self.keep(r);
            }
        }
        let summary = format!("```\n{}\n```", report.summary());
        let r = self
            .rec
            .log_static("run/result", &TextDocument::from_markdown(summary));
        self.keep(r);
        let flushed = self.rec.flush_blocking();
        if let Err(e) = flushed
            && self.first_error.is_none()
        {
            return Err(RecordError::Flush(e.to_string()));
        }
        // Dropping the last handle writes the file's footer.
        drop(self.rec);
        self.first_error.map_or(Ok(()), |e| Err(e.into()))
    }
}

/// Fails early for a file that cannot be created, without leaving one behind.
fn check_writable(path: &Path) -> Result<(), RecordError> {
    crate::fsutil::check_creatable(path).map_err(|reason| RecordError::Unwritable {
        path: path.to_owned(),
        reason,
    })
}

/// Checks that something accepts TCP connections at the viewer URL's host and port. The SDK
/// itself connects lazily and would buffer, then block, with no viewer there.
fn probe(url: &str) -> Result<(), RecordError> {
    let unreachable = |reason: String| RecordError::Unreachable {
        url: url.to_owned(),
        reason,
    };
    let authority = url
        .split_once("://")
        .map_or(url, |(_, rest)| rest)
        .split('/')
        .next()
        .unwrap_or_default();
    let addrs: Vec<_> = authority
        .to_socket_addrs()
        .map_err(|e| unreachable(format!("cannot resolve '{authority}': {e}")))?
        .collect();
    let mut last = String::from("no address");
    for addr in addrs {
        match TcpStream::connect_timeout(&addr, Duration::from_millis(500)) {
            Ok(_) => return Ok(()),
            Err(e) => last = e.to_string(),
        }
    }
    Err(unreachable(last))
}
