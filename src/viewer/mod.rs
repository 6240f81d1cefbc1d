//! The race viewer: what a frame shows, assembled from the simulation; `gui --screenshot`, which
//! flies a race on the GPU backend and renders it offscreen with the same device; and the
//! interactive window ([`app`]).

pub mod app;
pub mod editor;

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;

use glam::DVec3;

use crate::controller::{Controller, Diagnostics, SolverKind};
use crate::gpu::{GpuContext, GpuError};
use crate::model::{QuadParams, State, position_of};
use crate::objective::ObjectiveKind;
use crate::record::{self, RecordError, Recorder, Sink};
use crate::reference::Trajectory;
use crate::render::{Camera, Offscreen, SceneLines, SceneRenderer, write_png};
use crate::setup::{self, Device, RaceSettings, SetupError};
use crate::sim::{self, RunReport, Simulation, StepView};
use crate::track::{GateFrame, Track};

/// Speed at which the trail turns fully red, m/s.
const TRAIL_TOP_SPEED: f64 = 20.0;

/// The flown path so far, with the speed at each point.
#[derive(Clone, Debug, Default)]
pub struct Trail {
    /// Positions at the control steps.
    pub points: Vec<DVec3>,
    /// Speeds there, m/s.
    pub speeds: Vec<f64>,
}

impl Trail {
    /// Adds the state of a control step.
    pub fn push(&mut self, x: &State<f64>) {
        self.points.push(position_of(x));
        self.speeds.push(sim::speed(x));
    }
}

/// The line geometry of one frame: floor, gates (the controller's target highlighted), the
/// objective's reference path if it has one, trail, predicted path and drone.
#[must_use]
pub fn scene_lines(
    frames: &[GateFrame],
    quad: &QuadParams,
    x: &State<f64>,
    diagnostics: &Diagnostics,
    trail: &Trail,
    reference: &[DVec3],
) -> SceneLines {
    let mut lines = SceneLines::new();
    let (lo, hi) = frames.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), f| (lo.min(f.center), hi.max(f.center)),
    );
    lines.grid(lo - DVec3::splat(3.0), hi + DVec3::splat(3.0));
    for (i, frame) in frames.iter().enumerate() {
        lines.gate(frame, diagnostics.target_gate == Some(i));
    }
    lines.reference(reference);
    lines.trail(&trail.points, &trail.speeds, TRAIL_TOP_SPEED);
    lines.predicted(&diagnostics.predicted);
    lines.drone(x, quad);
    lines
}

/// The reference path drawn while `objective` flies: the reference's positions if it follows one.
#[must_use]
pub fn reference_path(reference: Option<&Trajectory>, objective: ObjectiveKind) -> Vec<DVec3> {
    match reference {
        Some(r) if objective.needs_reference() => r.positions(),
        _ => Vec::new(),
    }
}

/// The window's Record toggle: a [`Recorder`] fed from a [`Simulation`] stepped by hand, logging
/// exactly what `fly --record` logs.
pub struct LiveRecording {
    recorder: Recorder,
}

impl LiveRecording {
    /// Opens `sink` and logs the scene and `settings`, what flies `track` on `backend`.
    ///
    /// # Errors
    /// The sink cannot be opened (unwritable file, unreachable viewer).
    pub fn start(
        sink: &Sink,
        track: &Track,
        settings: &RaceSettings,
        backend: &str,
    ) -> Result<Self, RecordError> {
        let mut recorder = Recorder::open(sink, record::DEFAULT_BEST_SAMPLES)?;
        let metadata = setup::metadata_markdown(
            "mppi-racing run (interactive)",
            track,
            track.laps,
            backend,
            settings,
        );
        recorder.log_setup(track, &settings.quad, &metadata);
        Ok(Self { recorder })
    }

    /// Logs the control step `sim` has just taken with `controller`.
    pub fn log(&mut self, sim: &Simulation, controller: &mut dyn Controller) {
        self.recorder.log_step(&mut StepView {
            time_s: sim.time_s(),
            state: sim.state(),
            input: sim.input(),
            controller,
            lap: sim.lap(),
        });
    }

    /// Logs the run's metrics (`report`, the race's so far) and closes the recording.
    ///
    /// # Errors
    /// Logging or flushing failed.
    pub fn stop(self, report: &RunReport) -> Result<(), RecordError> {
        self.recorder.finish(report)
    }
}

/// What a viewer race flies — its settings (`gui`'s knobs or `--config`), the reference its
/// tracking and contouring follow — and how densely it draws the fan (`--fan-stride`).
#[derive(Clone, Debug)]
pub struct RaceSetup {
    /// The solver, the objective and its weights, MPPI's parameters, the quadrotor and the
    /// control period the race starts with.
    pub settings: RaceSettings,
    /// The time-optimal reference (the one given with `--reference`, else the track's shipped
    /// one), if there is one that flies the track.
    pub reference: Option<Arc<Trajectory>>,
    /// The file `reference` was read from, when one was given (`gui --reference`), for the
    /// window's Copy as command.
    pub reference_file: Option<std::path::PathBuf>,
    /// Every `fan_stride`-th sampled trajectory is drawn (1: all M).
    pub fan_stride: u32,
}

impl RaceSetup {
    /// The default settings and `track`'s shipped reference, if it has one.
    #[must_use]
    pub fn shipped(track: &Track) -> Self {
        Self::for_settings(track, RaceSettings::default())
    }

    /// `settings` on `track`, with the track's shipped reference, if it has one.
    #[must_use]
    pub fn for_settings(track: &Track, settings: RaceSettings) -> Self {
        Self {
            settings,
            reference: Trajectory::builtin(&track.name).map(Arc::new),
            reference_file: None,
            fan_stride: 4,
        }
    }
}

/// What `gui --screenshot` renders.
#[derive(Clone, Debug)]
pub struct ScreenshotRequest {
    /// Control steps flown (and frames rendered) before the picture is taken.
    pub frames: usize,
    /// Image size, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The settings flown (MPPI on the GPU: its solver is not read), the reference and the fan's
    /// stride.
    pub setup: RaceSetup,
}

/// What the screenshot showed, for the command's report.
#[derive(Clone, Debug)]
pub struct ScreenshotReport {
    /// The adapter that ran the kernels and drew the frames.
    pub adapter: String,
    /// Frames rendered.
    pub frames: usize,
    /// Sampled trajectories drawn in the last frame.
    pub fan_paths: u32,
    /// Median wall time of a frame (MPPI iteration + rendering), ms.
    pub frame_ms_median: f64,
}

/// Flies `track` on the GPU backend for `request.frames` control steps, rendering every step
/// offscreen on the same device, and writes the last frame to `path` as a PNG.
///
/// # Errors
/// No adapter, a GPU fault, or the file cannot be written.
pub fn screenshot(
    track: &Track,
    request: &ScreenshotRequest,
    path: &Path,
) -> Result<ScreenshotReport, ViewerError> {
    let ctx = GpuContext::new()?;
    let RaceSetup {
        settings,
        reference,
        fan_stride,
        ..
    } = request.setup.clone();
    let settings = RaceSettings {
        solver: SolverKind::Mppi,
        ..settings
    };
    let quad = settings.quad.clone();
    let frames = track.frames();
    let reference_points = reference_path(reference.as_deref(), settings.objective);
    let mut mppi = setup::controller(&settings, track, reference, Device::Shared(&ctx), 0)?;
    let mut renderer = SceneRenderer::new(Arc::clone(&ctx), crate::render::OFFSCREEN_FORMAT)?;
    let target = Offscreen::new(&ctx, request.width, request.height);
    let camera = Camera::framing(track);
    let mut trail = Trail::default();
    let mut frame_ms = Vec::new();
    let mut pixels = None;
    let mut failure = None;
    let mut last_step = std::time::Instant::now();
    sim::run(
        track,
        track.laps,
        &quad,
        &mut *mppi,
        &settings.sim,
        &mut |_| {},
        &mut |view| {
            trail.push(view.state);
            let lines = scene_lines(
                &frames,
                &quad,
                view.state,
                view.controller.diagnostics(),
                &trail,
                &reference_points,
            );
            let fan = view.controller.fan().map(|f| (f, fan_stride));
            let done = trail.points.len() >= request.frames;
            let submitted = draw_frame(&ctx, &mut renderer, &target, &camera, &lines, fan, done)
                .map(|read| {
                    if read.is_some() {
                        pixels = read;
                    }
                });
            frame_ms.push(last_step.elapsed().as_secs_f64() * 1e3);
            last_step = std::time::Instant::now();
            if let Err(e) = submitted {
                failure = Some(e);
                return ControlFlow::Break(());
            }
            if done {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    );
    if let Some(e) = failure {
        return Err(e.into());
    }
    let pixels = pixels.ok_or_else(|| {
        ViewerError::Input(format!(
            "the race ended after {} control steps, before frame {}",
            trail.points.len(),
            request.frames
        ))
    })?;
    write_png(path, target.size(), &pixels).map_err(|source| ViewerError::Write {
        path: path.display().to_string(),
        source,
    })?;
    Ok(ScreenshotReport {
        adapter: ctx.adapter_name(),
        frames: trail.points.len(),
        fan_paths: settings.mppi.samples.div_ceil(fan_stride.max(1) as usize) as u32,
        frame_ms_median: crate::stats::median(frame_ms).unwrap_or(0.0),
    })
}

/// Draws one frame of `lines` and the `fan` seen by `camera` into `target` and submits it;
/// returns its pixels when `read` (the last frame).
fn draw_frame(
    ctx: &GpuContext,
    renderer: &mut SceneRenderer,
    target: &Offscreen,
    camera: &Camera,
    lines: &SceneLines,
    fan: Option<(crate::gpu::FanSource<'_>, u32)>,
    read: bool,
) -> Result<Option<Vec<u8>>, GpuError> {
    let mut encoder = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("frame"),
        });
    renderer.draw(
        &mut encoder,
        target.view(),
        target.size(),
        camera,
        lines,
        fan,
    );
    if read {
        return target.read(ctx, encoder).map(Some);
    }
    ctx.queue.submit([encoder.finish()]);
    Ok(None)
}

/// Why the viewer (window or screenshot) could not run.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// Neither `DISPLAY` nor `WAYLAND_DISPLAY` is set.
    #[error(
        "no display (DISPLAY and WAYLAND_DISPLAY are unset): use `mppi-racing fly` to fly headless, or `gui --screenshot out.png` to render offscreen"
    )]
    NoDisplay,
    /// No adapter or a GPU fault.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The request cannot be met (parameters out of range, too many frames).
    #[error("{0}")]
    Input(String),
    /// The image could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// eframe could not open the window.
    #[error("cannot open the window: {0}")]
    Window(String),
}

impl From<SetupError> for ViewerError {
    fn from(e: SetupError) -> Self {
        match e {
            SetupError::Input(m) => Self::Input(m),
            SetupError::Gpu(e) => Self::Gpu(e),
        }
    }
}
