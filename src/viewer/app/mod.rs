//! The interactive window (eframe + egui): the race flown live on the GPU backend, drawn by the
//! scene renderer on the device eframe presents with, and a panel that retunes the optimiser
//! between control steps.
//!
//! One device: the [`GpuContext`] is created first, its device runs the MPPI kernels, and eframe
//! is handed the same instance / adapter / device / queue (`WgpuSetup::Existing`). The scene is
//! rendered into an offscreen texture that egui shows as an image, the pattern rerun's viewer
//! uses; the fan is pulled from the kernels' buffers by the vertex shader, never copied.
//!
//! One file per thing a person sees: the race and its controllers ([`race`]), each section of
//! the panel, the plots, the viewport and its camera, dragging gates, and the headless window.

mod disturbances;
mod drag;
mod headless;
mod lap_timer;
mod mppi_panel;
mod objective_panel;
mod plots;
mod race;
mod run_panel;
mod settings_panel;
mod viewport;

pub use headless::window_screenshot;

use std::sync::Arc;
use std::time::Instant;

use eframe::egui;
use eframe::egui_wgpu;

use drag::{MovingGate, glam_vec2};
use plots::Plots;
use race::reference_race;

use super::editor::{TrackEditor, default_path};
use super::{LiveRecording, RaceSetup, Trail, ViewerError, reference_path};
use crate::controller::{Controller, SolverKind};
use crate::gpu::GpuContext;
use crate::model::QuadParams;
use crate::mppi::{Mppi, MppiParams};
use crate::objective::{self, ObjectiveKind, ObjectiveParams};
use crate::reference::Trajectory;
use crate::render::{Camera, OFFSCREEN_FORMAT, Offscreen, SceneRenderer};
use crate::setup::knobs::Knobs;
use crate::setup::{self, Device};
use crate::sim::{self, RunReport, Simulation};
use crate::track::{Gate, GateFrame, Track};

/// Opens the window on `track`; returns when it is closed.
///
/// # Errors
/// No display, no GPU adapter, or eframe failed to start.
pub fn run(track: &Track, setup: RaceSetup) -> Result<(), ViewerError> {
    if std::env::var_os("DISPLAY").is_none() && std::env::var_os("WAYLAND_DISPLAY").is_none() {
        return Err(ViewerError::NoDisplay);
    }
    let ctx = GpuContext::new()?;
    let state = RaceApp::new(Arc::clone(&ctx), track, setup)?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 820.0])
            .with_title(format!("mppi-racing · {}", track.name)),
        renderer: eframe::Renderer::Wgpu,
        wgpu_options: egui_wgpu::WgpuConfiguration {
            wgpu_setup: shared_device(&ctx),
            ..Default::default()
        },
        ..Default::default()
    };
    eframe::run_native("mppi-racing", options, Box::new(|_| Ok(Box::new(state))))
        .map_err(|e| ViewerError::Window(e.to_string()))
}

/// eframe's (or a test harness's) wgpu setup that renders on `ctx`'s device: the one device the
/// MPPI kernels run on and the viewport texture is made on.
#[must_use]
pub fn shared_device(ctx: &GpuContext) -> egui_wgpu::WgpuSetup {
    egui_wgpu::WgpuSetup::Existing(egui_wgpu::WgpuSetupExisting {
        instance: ctx.instance.clone(),
        adapter: ctx.adapter.clone(),
        device: ctx.device.clone(),
        queue: ctx.queue.clone(),
    })
}

/// The window's state: the race, its controller, and what the panel edits. `run` opens it in a
/// window; tests drive it headless (`egui_kittest`) through the same `eframe::App`.
#[expect(
    clippy::struct_excessive_bools,
    reason = "independent switches of the window (playing, follow, CPU backend, open editor)"
)]
pub struct RaceApp {
    ctx: Arc<GpuContext>,
    track: Track,
    frames: Vec<GateFrame>,
    quad: QuadParams,
    sim: Simulation,
    mppi: Mppi,
    /// The OCP flying instead of MPPI, when the solver menu chose it (MPPI then idles, keeping
    /// its parameters and plan for a switch back).
    ocp: Option<Box<dyn Controller>>,
    /// MPPI runs on the CPU backend instead of the shared device (the fan, which is drawn from
    /// the GPU's rollout buffer, is then not shown).
    on_cpu: bool,
    trail: Trail,
    /// The parameters being edited; applied at the next control step when valid.
    edited: MppiParams,
    /// Whether the sampling sliders (σ, iterations, σ's decay, the horizon's stretch) were moved;
    /// until then the sampling is the flying objective's own ([`setup::sampling_defaults`]).
    noise_tuned: bool,
    /// The objective flying, and every objective's parameters.
    objective: ObjectiveKind,
    objective_params: ObjectiveParams,
    /// The panel's choice of solver, objective and weights, applied when the pointer is released
    /// (a slider drag rebuilds once).
    pending_objective: Option<(SolverKind, ObjectiveKind, ObjectiveParams)>,
    /// Why the last objective change was refused.
    objective_refused: Option<String>,
    /// The reference the race started with (given or shipped) or the editor's last replan, for
    /// the reference-based objectives; none once an edit makes it miss the track.
    reference: Option<Arc<Trajectory>>,
    /// Its positions, drawn while a reference-based objective flies.
    reference_points: Vec<glam::DVec3>,
    /// Where it passes the gates of the race (empty without one), for the lap timer's gap.
    reference_passes: Vec<sim::GatePass>,
    /// Why the last edit was refused.
    refused: Option<String>,
    playing: bool,
    steps_per_frame: u32,
    fan_stride: u32,
    camera: Camera,
    /// Keep the camera's target on the drone.
    follow: bool,
    plots: Plots,
    renderer: SceneRenderer,
    target: Option<(Offscreen, egui::TextureId)>,
    report: Option<RunReport>,
    /// The Record toggle's recording, while on.
    recording: Option<LiveRecording>,
    /// Where the toggle records: an `.rrd` path, or empty for the viewer at Rerun's default address.
    record_to: String,
    frame_ms: f64,
    last_frame: Instant,
    /// The track editor (its track is drawn while it differs from the one raced and is valid).
    editor: TrackEditor,
    /// A gate was picked in the viewport: open the editor's section at the next frame.
    open_editor: bool,
    /// The gate a drag in the viewport is moving.
    gate_drag: Option<MovingGate>,
    /// Where the viewport was in the last frame, points.
    viewport_rect: egui::Rect,
    /// The settings file the panel saves to and loads from.
    settings_path: String,
    /// The knobs as last saved or loaded (or as the race started): the settings are unsaved
    /// while the race's differ.
    settings_saved: Knobs,
    /// The last save's, load's or copy's outcome.
    settings_message: Option<String>,
    /// The reference file given on the command line, while the race follows it (a replan is
    /// not on disk), for Copy as command.
    reference_file: Option<std::path::PathBuf>,
    /// The Push button's change of velocity, m/s.
    push_m_s: f64,
    /// Pushes so far (each turns the next one's direction).
    pushes: u32,
}

impl RaceApp {
    /// The window's state for a race on `track` flown as `setup`'s settings say (MPPI on `ctx`,
    /// the device eframe must render with: the viewport's texture lives on it; or the OCP).
    ///
    /// # Errors
    /// The settings cannot fly the track, or the GPU backend or the renderer could not be built
    /// on `ctx`.
    pub fn new(ctx: Arc<GpuContext>, track: &Track, setup: RaceSetup) -> Result<Self, ViewerError> {
        let RaceSetup {
            settings,
            reference,
            reference_file,
            fan_stride,
        } = setup;
        let (kind, quad, params) = (
            settings.objective,
            settings.quad.clone(),
            settings.mppi.clone(),
        );
        let objective_params = settings.objective_params.clone();
        let objective = objective::build(kind, &objective_params, track, reference.clone(), 0)
            .map_err(ViewerError::Input)?;
        let mppi = setup::mppi(
            track,
            &quad,
            params.clone(),
            objective,
            Device::Shared(&ctx),
        )?;
        let ocp = match settings.solver {
            SolverKind::Ocp => Some(setup::ocp(
                kind,
                &objective_params,
                &quad,
                reference.clone(),
                &params,
            )?),
            SolverKind::Mppi => None,
        };
        let reference_passes = reference
            .as_deref()
            .and_then(|r| reference_race(r, track))
            .unwrap_or_default();
        Ok(Self {
            objective: kind,
            objective_params,
            ocp,
            on_cpu: false,
            pending_objective: None,
            objective_refused: None,
            reference_points: reference_path(reference.as_deref(), kind),
            reference,
            reference_passes,
            renderer: SceneRenderer::new(Arc::clone(&ctx), OFFSCREEN_FORMAT)?,
            sim: Simulation::new(track, track.laps, &quad, &settings.sim),
            frames: track.frames(),
            camera: Camera::framing(track),
            follow: false,
            plots: Plots::default(),
            track: track.clone(),
            quad,
            mppi,
            trail: Trail::default(),
            noise_tuned: !setup::samples_by_default(kind, &params),
            edited: params,
            refused: None,
            playing: true,
            steps_per_frame: 1,
            fan_stride,
            target: None,
            report: None,
            recording: None,
            record_to: String::from("mppi-racing.rrd"),
            frame_ms: 0.0,
            last_frame: Instant::now(),
            editor: TrackEditor::new(track, default_path(track).to_string_lossy()),
            open_editor: false,
            gate_drag: None,
            viewport_rect: egui::Rect::NOTHING,
            settings_path: String::from("settings.ron"),
            settings_saved: Knobs::from_settings(&settings),
            settings_message: None,
            reference_file,
            push_m_s: 3.0,
            pushes: 0,
            ctx,
        })
    }

    /// The parameters of the running MPPI controller (what the panel's sliders change).
    #[must_use]
    pub fn mppi_params(&self) -> &MppiParams {
        self.mppi.params()
    }

    /// The weights of the running objective (what the objective panel's sliders change).
    #[must_use]
    pub fn objective_params(&self) -> &ObjectiveParams {
        &self.objective_params
    }

    /// The simulated time of the race, s.
    #[must_use]
    pub fn race_time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// The drone's true state (the plant's, not what the controller measured).
    #[must_use]
    pub fn drone_state(&self) -> &crate::model::State<f64> {
        self.sim.state()
    }

    /// The plant flying (the Disturbances panel's perturbations).
    #[must_use]
    pub fn plant(&self) -> &sim::Plant {
        self.sim.plant()
    }

    /// Whether the race has ended (finished, crashed, timed out, its controller failed or its
    /// state diverged).
    #[must_use]
    pub fn race_over(&self) -> bool {
        self.sim.over()
    }

    /// The gates passed so far in the race.
    #[must_use]
    pub fn passes(&self) -> &[sim::GatePass] {
        self.sim.passes()
    }

    /// The quadrotor the race flies (the plant's and the controllers').
    #[must_use]
    pub fn quad(&self) -> &QuadParams {
        &self.quad
    }

    /// The reference the reference-based objectives follow, if any.
    #[must_use]
    pub fn reference(&self) -> Option<&Trajectory> {
        self.reference.as_deref()
    }

    /// Gate `i` of the track being edited.
    #[must_use]
    pub fn edited_gate(&self, i: usize) -> Option<&Gate> {
        self.editor.track.gates.get(i)
    }

    /// Where the window drew gate `i` of the track being edited in its last frame, points.
    #[must_use]
    pub fn gate_on_screen(&self, i: usize) -> Option<egui::Pos2> {
        let rect = self.viewport_rect;
        let gate = self.editor.track.gates.get(i)?;
        let at = self.camera.project(
            glam_vec2(rect.size()),
            glam::DVec3::from(gate.position).as_vec3(),
        )?;
        Some(rect.min + egui::vec2(at.x, at.y))
    }

    /// The solver flying.
    #[must_use]
    pub fn solver(&self) -> SolverKind {
        if self.ocp.is_some() {
            SolverKind::Ocp
        } else {
            SolverKind::Mppi
        }
    }
}

impl eframe::App for RaceApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        self.frame_ui(ui, frame.wgpu_render_state());
    }
}

impl RaceApp {
    /// One frame of the window: fly the frame's control steps, then the panel, the plots and the
    /// viewport (rendered with `render_state`'s egui renderer, on the shared device).
    fn frame_ui(&mut self, ui: &mut egui::Ui, render_state: Option<&egui_wgpu::RenderState>) {
        self.frame_ms = self.last_frame.elapsed().as_secs_f64() * 1e3;
        self.last_frame = Instant::now();
        if self.playing {
            for _ in 0..self.steps_per_frame {
                self.step();
            }
            ui.ctx().request_repaint();
        }
        if self.sim.over() && self.report.is_none() {
            self.report = Some(self.race_report());
            self.playing = false;
            if self.recording.is_some() {
                self.toggle_recording(); // the race is over: close the file
            }
        }
        self.editor_keys(ui);
        egui::Panel::left("tuning")
            .default_size(300.0)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.panel(ui));
            });
        egui::Panel::bottom("plots").show(ui, |ui| self.plots_ui(ui));
        egui::CentralPanel::no_frame().show(ui, |ui| self.viewport(ui, render_state));
        if editing_settled(ui) {
            self.editor.settle();
        }
    }

    /// The editor's undo and redo shortcuts, unless a field being typed in has the keyboard (it
    /// keeps Ctrl+Z for its own text).
    fn editor_keys(&mut self, ui: &egui::Ui) {
        if !editing_settled(ui) {
            return;
        }
        let (redo, undo) = ui.input_mut(|i| {
            let command_shift = egui::Modifiers::COMMAND | egui::Modifiers::SHIFT;
            let redo = i.consume_key(command_shift, egui::Key::Z)
                || i.consume_key(egui::Modifiers::COMMAND, egui::Key::Y);
            (redo, i.consume_key(egui::Modifiers::COMMAND, egui::Key::Z))
        });
        if redo {
            self.editor.redo();
        } else if undo {
            self.editor.undo();
        }
    }
}

/// Whether no edit is under way: no pointer button held (a drag is one undo step) and no field
/// being typed in (nor a typed number).
fn editing_settled(ui: &egui::Ui) -> bool {
    !ui.input(|i| i.pointer.any_down()) && !ui.ctx().text_edit_focused()
}
