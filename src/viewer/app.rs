//! The interactive window (eframe + egui): the race flown live on the GPU backend, drawn by the
//! scene renderer on the device eframe presents with, and a panel that retunes the optimiser
//! between control steps.
//!
//! One device: the [`GpuContext`] is created first, its device runs the MPPI kernels, and eframe
//! is handed the same instance / adapter / device / queue (`WgpuSetup::Existing`). The scene is
//! rendered into an offscreen texture that egui shows as an image, the pattern rerun's viewer
//! uses; the fan is pulled from the kernels' buffers by the vertex shader, never copied.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use eframe::egui;
use eframe::egui_wgpu;

use super::editor::{
    EditorAction, GateDrag, TrackEditor, default_path, dragged_gate, glam_vec2, pick_gate,
};
use super::{
    LiveRecording, RaceSetup, Trail, ViewerError, gpu_controller, reference_path, scene_lines,
};
use crate::controller::{Controller, SolverKind};
use crate::gpu::GpuContext;
use crate::model::{P, QuadParams, T};
use crate::mppi::{Mppi, MppiParams, NoiseSigma};
use crate::objective::{self, ObjectiveKind, ObjectiveParams};
use crate::ocp::{self, OcpSettings};
use crate::record::{self, Sink};
use crate::reference::Trajectory;
use crate::render::{Camera, OFFSCREEN_FORMAT, Offscreen, SceneRenderer};
use crate::sim::{self, RunReport, SimConfig, Simulation};
use crate::track::{Gate, GateFrame, Track};

/// Opens the window on `track`; returns when it is closed.
///
/// # Errors
/// No display, no GPU adapter, or eframe failed to start.
pub fn run(track: &Track, setup: RaceSetup, params: MppiParams) -> Result<(), ViewerError> {
    if std::env::var_os("DISPLAY").is_none() && std::env::var_os("WAYLAND_DISPLAY").is_none() {
        return Err(ViewerError::NoDisplay);
    }
    let ctx = GpuContext::new()?;
    let state = RaceApp::new(Arc::clone(&ctx), track, setup, params)?;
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

/// How near a click must land to a gate's drawn centre to pick it, points.
const PICK_RADIUS_PX: f32 = 30.0;

/// Control steps kept in the live plots (10 s at 50 Hz).
const PLOT_STEPS: usize = 500;

/// The live plots' series, the last [`PLOT_STEPS`] control steps.
#[derive(Default)]
struct Plots {
    /// Per series name, its (time, value) points.
    series: Vec<(&'static str, VecDeque<[f64; 2]>)>,
}

impl Plots {
    fn push(&mut self, name: &'static str, t: f64, value: f64) {
        let index = self
            .series
            .iter()
            .position(|(n, _)| *n == name)
            .unwrap_or_else(|| {
                self.series.push((name, VecDeque::new()));
                self.series.len() - 1
            });
        let points = &mut self.series[index].1;
        if points.len() == PLOT_STEPS {
            points.pop_front();
        }
        points.push_back([t, value]);
    }

    /// One plot of the named series.
    fn show(&self, ui: &mut egui::Ui, id: &str, names: &[&str], height: f32) {
        egui_plot::Plot::new(id)
            .height(height)
            .legend(egui_plot::Legend::default())
            .allow_scroll(false)
            .show(ui, |plot| {
                for (name, points) in self.series.iter().filter(|(n, _)| names.contains(n)) {
                    let points: Vec<[f64; 2]> = points.iter().copied().collect();
                    plot.line(egui_plot::Line::new(*name, points));
                }
            });
    }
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
    /// Whether the σ sliders were moved; until then σ is the flying objective's default.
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
}

/// A gate that follows a drag in the viewport.
#[derive(Clone, Debug)]
struct MovingGate {
    /// Its index in the edited track.
    gate: usize,
    how: GateDrag,
    /// Where the pointer was (viewport pixels) when the gate was `start`, seen through `camera`
    /// in a viewport at `rect`: where the drag began, or where any of these last changed (a
    /// modifier pressed or released, a panel resized, the camera reset by a new race).
    from: egui::Vec2,
    start: Gate,
    camera: Camera,
    rect: egui::Rect,
}

impl RaceApp {
    /// The window's state for a race on `track` by `setup`'s quadrotor, flown by MPPI with
    /// `params` on `ctx`, the device eframe must render with (the viewport's texture lives on it).
    ///
    /// # Errors
    /// The GPU backend or the renderer could not be built on `ctx`.
    pub fn new(
        ctx: Arc<GpuContext>,
        track: &Track,
        setup: RaceSetup,
        params: MppiParams,
    ) -> Result<Self, ViewerError> {
        let RaceSetup { quad, reference } = setup;
        let objective_params = ObjectiveParams::default();
        let objective = objective::build(
            ObjectiveKind::Gate,
            &objective_params,
            track.frames(),
            None,
            0,
        )
        .map_err(ViewerError::Input)?;
        let mppi = gpu_controller(&ctx, track, &quad, params.clone(), objective)?;
        let reference_passes = reference
            .as_deref()
            .and_then(|r| reference_race(r, track))
            .unwrap_or_default();
        Ok(Self {
            objective: ObjectiveKind::Gate,
            objective_params,
            ocp: None,
            on_cpu: false,
            pending_objective: None,
            objective_refused: None,
            reference_points: Vec::new(),
            reference,
            reference_passes,
            renderer: SceneRenderer::new(Arc::clone(&ctx), OFFSCREEN_FORMAT)?,
            sim: Simulation::new(track, track.laps, &quad, &SimConfig::default()),
            frames: track.frames(),
            camera: Camera::framing(track),
            follow: false,
            plots: Plots::default(),
            track: track.clone(),
            quad,
            mppi,
            trail: Trail::default(),
            edited: params,
            noise_tuned: false,
            refused: None,
            playing: true,
            steps_per_frame: 1,
            fan_stride: 4,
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
            ctx,
        })
    }

    /// Flies one control period, unless the race is over.
    fn step(&mut self) {
        if self.sim.over() {
            return;
        }
        let controller: &mut dyn Controller = match &mut self.ocp {
            Some(ocp) => ocp.as_mut(),
            None => &mut self.mppi,
        };
        self.sim.control(controller);
        if let Some(recording) = &mut self.recording {
            recording.log(&self.sim, controller);
        }
        let (t, x, d) = (
            self.sim.time_s(),
            self.sim.state(),
            controller.diagnostics(),
        );
        self.plots.push("speed (m/s)", t, sim::speed(x));
        self.plots.push("total thrust (N)", t, sim::total_thrust(x));
        for (r, name) in ["T1", "T2", "T3", "T4"].into_iter().enumerate() {
            self.plots.push(name, t, x[T + r]);
        }
        self.plots.push("solver step (ms)", t, d.solve_s * 1e3);
        self.plots.push("min cost", t, d.min_cost);
        self.plots.push("effective samples", t, d.effective_samples);
        self.trail.push(self.sim.state());
        self.sim.advance(&mut |_| {});
    }

    /// The race's report so far, compared with the reference when the race has one.
    fn race_report(&self) -> RunReport {
        let mut report = self.sim.report(self.active(), false);
        if let Some(reference) = self
            .reference
            .as_deref()
            .filter(|_| !self.reference_passes.is_empty())
        {
            let tracking = self.objective == ObjectiveKind::Tracking;
            report.compare_with_reference(reference, &self.reference_passes, tracking);
        }
        report
    }

    /// The Record toggle: starts or stops recording.
    fn toggle_recording(&mut self) {
        self.refused = None;
        if let Some(recording) = self.recording.take() {
            if let Err(e) = recording.stop(&self.race_report()) {
                self.refused = Some(e.to_string());
            }
            return;
        }
        let sink = if self.record_to.trim().is_empty() {
            Sink::Viewer(record::DEFAULT_VIEWER_URL.to_owned())
        } else {
            Sink::File(self.record_to.trim().into())
        };
        match LiveRecording::start(
            &sink,
            &self.track,
            &self.quad,
            self.mppi.params(),
            self.mppi.backend(),
        ) {
            Ok(recording) => self.recording = Some(recording),
            Err(e) => self.refused = Some(e.to_string()),
        }
    }

    /// A controller for `kind` with `params`, continuing the race where it is (the gates already
    /// passed count), on the running MPPI parameters (with `kind`'s default noise unless the
    /// panel's σ sliders were moved).
    fn controller(
        &self,
        kind: ObjectiveKind,
        params: &ObjectiveParams,
    ) -> Result<Mppi, ViewerError> {
        let objective = objective::build(
            kind,
            params,
            self.track.frames(),
            self.reference.clone(),
            self.sim.progress().gates_passed,
        )
        .map_err(ViewerError::Input)?;
        let mut params = self.mppi.params().clone();
        if !self.noise_tuned {
            params.sigma = NoiseSigma::default_for(kind);
        }
        if self.on_cpu {
            return Mppi::for_track(&self.track, &self.quad, params, objective)
                .map_err(|e| ViewerError::Input(e.to_string()));
        }
        gpu_controller(&self.ctx, &self.track, &self.quad, params, objective)
    }

    /// The controller flying: the OCP when chosen, otherwise MPPI.
    fn active(&self) -> &dyn Controller {
        match &self.ocp {
            Some(ocp) => ocp.as_ref(),
            None => &self.mppi,
        }
    }

    /// The OCP for `kind` with `params`, on MPPI's horizon and step.
    fn ocp_controller(
        &self,
        kind: ObjectiveKind,
        params: &ObjectiveParams,
    ) -> Result<Box<dyn Controller>, ViewerError> {
        let settings = OcpSettings {
            horizon: self.mppi.params().horizon,
            dt_s: self.mppi.params().dt_s,
            ..OcpSettings::default()
        };
        ocp::build(kind, params, &self.quad, self.reference.clone(), settings)
            .map_err(ViewerError::Input)
    }

    /// Switches to `solver` and `kind` with `params` from the next control step on, MPPI
    /// warm-started from the running plan; on failure (the OCP cannot fly the gate objective) the
    /// running controller stays.
    fn apply_objective(
        &mut self,
        solver: SolverKind,
        kind: ObjectiveKind,
        params: ObjectiveParams,
    ) {
        let built = match solver {
            SolverKind::Ocp => self.ocp_controller(kind, &params).map(Some),
            SolverKind::Mppi => self.controller(kind, &params).map(|mut mppi| {
                // From MPPI, its running plan, unless a reference-based objective takes over
                // another's (it starts from its reference's inputs, its feed-forward); from the
                // OCP, MPPI's plan is stale (it idled), so the new one starts afresh.
                if self.ocp.is_none() && (kind == self.objective || !kind.needs_reference()) {
                    mppi.continue_plan(&self.mppi);
                }
                self.edited.sigma = mppi.params().sigma;
                self.mppi = mppi;
                None
            }),
        };
        match built {
            Ok(ocp) => {
                self.ocp = ocp;
                self.reference_points = reference_path(self.reference.as_deref(), kind);
                (self.objective, self.objective_params) = (kind, params);
                self.objective_refused = None;
            }
            Err(e) => self.objective_refused = Some(e.to_string()),
        }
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

    /// Races the editor's track from its start. The reference stays only if it still flies the
    /// edited track (the referee checks it); otherwise the reference-based objectives wait for a
    /// replan and the race falls back to gate progress.
    fn fly_edited_track(&mut self) {
        self.track = self.editor.track.clone();
        self.frames = self.track.frames();
        let race = self
            .reference
            .as_deref()
            .and_then(|r| reference_race(r, &self.track));
        let flies = race.is_some();
        self.reference_passes = race.unwrap_or_default();
        if !flies {
            self.reference = None;
            if self.objective.needs_reference() {
                (self.objective, self.ocp) = (ObjectiveKind::Gate, None);
            }
        }
        self.reference_points = reference_path(self.reference.as_deref(), self.objective);
        self.camera = Camera::framing(&self.track);
        if let Err(e) = self.reset() {
            self.refused = Some(e.to_string());
        }
    }

    /// Starts the race again with the current parameters.
    fn reset(&mut self) -> Result<(), ViewerError> {
        if self.recording.is_some() {
            self.toggle_recording(); // a recording holds one race
        }
        // A new race keeps the control period the panel set.
        let config = SimConfig {
            control_period_s: self.sim.control_period_s(),
            ..SimConfig::default()
        };
        let race = Simulation::new(&self.track, self.track.laps, &self.quad, &config);
        let old = std::mem::replace(&mut self.sim, race);
        // The controllers for the new race; if one cannot be built, the old race goes on.
        let built = self
            .controller(self.objective, &self.objective_params)
            .and_then(|mppi| {
                let ocp = match self.ocp {
                    Some(_) => Some(self.ocp_controller(self.objective, &self.objective_params)?),
                    None => None,
                };
                Ok((mppi, ocp))
            });
        match built {
            Ok((mppi, ocp)) => {
                self.edited.sigma = mppi.params().sigma;
                (self.mppi, self.ocp) = (mppi, ocp);
            }
            Err(e) => {
                self.sim = old;
                return Err(e);
            }
        }
        self.trail = Trail::default();
        self.plots = Plots::default();
        self.report = None;
        Ok(())
    }

    fn panel(&mut self, ui: &mut egui::Ui) {
        ui.heading("mppi-racing");
        ui.label(format!(
            "{} · lap {} · t = {:.2} s · {}/{} gates",
            self.track.name,
            self.sim.lap() + 1,
            self.sim.time_s(),
            self.sim.progress().gates_passed,
            self.sim.progress().gates_total
        ));
        ui.horizontal(|ui| {
            if ui
                .button(if self.playing { "Pause" } else { "Play" })
                .clicked()
            {
                self.playing = !self.playing;
            }
            if ui.button("Step").clicked() {
                self.step();
            }
            if ui.button("Reset").clicked()
                && let Err(e) = self.reset()
            {
                self.refused = Some(e.to_string());
            }
        });
        ui.add(egui::Slider::new(&mut self.steps_per_frame, 1..=10).text("control steps / frame"));
        let mut period_ms = self.sim.control_period_s() * 1e3;
        if ui
            .add(
                egui::Slider::new(&mut period_ms, 1.0..=50.0)
                    .step_by(1.0)
                    .text("control period (ms)"),
            )
            .changed()
        {
            self.refused = self.sim.set_control_period(period_ms * 1e-3).err();
        }
        ui.horizontal(|ui| {
            let label = if self.recording.is_some() {
                "Stop recording"
            } else {
                "Record"
            };
            if ui.button(label).clicked() {
                self.toggle_recording();
            }
            ui.add_enabled(
                self.recording.is_none(),
                egui::TextEdit::singleline(&mut self.record_to)
                    .hint_text("file.rrd, or empty: the Rerun viewer"),
            );
        });
        ui.separator();
        self.objective_panel(ui);
        ui.separator();
        self.mppi_panel(ui);
        ui.add(egui::Slider::new(&mut self.fan_stride, 1..=64).text("draw every n-th sample"));
        ui.checkbox(&mut self.follow, "camera follows the drone");
        ui.separator();
        self.status(ui);
        ui.separator();
        egui::CollapsingHeader::new("Track editor")
            .open(std::mem::take(&mut self.open_editor).then_some(true))
            .show(ui, |ui| {
                match self.editor.ui(ui, &self.quad, self.reference.as_ref()) {
                    EditorAction::None => {}
                    EditorAction::Fly => self.fly_edited_track(),
                    EditorAction::Reference(trajectory) => {
                        self.reference = Some(Arc::new(*trajectory));
                        self.fly_edited_track();
                        if self.reference.is_none() {
                            self.editor.message = Some(
                                "the track changed during the replan: its reference does not fly \
                             the edit; replan again"
                                    .to_owned(),
                            );
                        }
                    }
                }
            });
        ui.separator();
        self.lap_timer(ui);
        if let Some(report) = &self.report {
            ui.separator();
            ui.monospace(report.summary());
        }
    }

    /// What the flying controller reports: solver, where it runs, step and frame time, and its
    /// solver's own figures (the QP's status, or MPPI's cost and effective sample size).
    fn status(&self, ui: &mut egui::Ui) {
        let active = self.active();
        let d = active.diagnostics();
        ui.label(format!(
            "{} on {} ({})",
            active.solver(),
            active.backend(),
            active.adapter()
        ));
        ui.label(format!(
            "{} step {:.2} ms · frame {:.1} ms",
            active.solver(),
            d.solve_s * 1e3,
            self.frame_ms
        ));
        match d.solver_status {
            Some(status) => ui.label(format!(
                "QP {status} in {} iterations · cost {:.2}",
                d.solver_iterations, d.min_cost
            )),
            None => ui.label(format!(
                "min cost {:.2} · effective samples {:.1}",
                d.min_cost, d.effective_samples
            )),
        };
    }

    /// MPPI's backend and parameters, applied at the next control step when valid (refused with
    /// the reason).
    fn mppi_panel(&mut self, ui: &mut egui::Ui) {
        let mut on_cpu = self.on_cpu;
        egui::ComboBox::from_label("MPPI backend")
            .selected_text(if on_cpu {
                "CPU (lanes + rayon)"
            } else {
                "GPU (shared device)"
            })
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut on_cpu, false, "GPU (shared device)");
                ui.selectable_value(&mut on_cpu, true, "CPU (lanes + rayon)");
            });
        if on_cpu != self.on_cpu {
            // Rebuilt on the other backend, warm-started from the running plan (it flies at the
            // next control step, or when the solver menu returns to MPPI).
            self.on_cpu = on_cpu;
            match self.controller(self.objective, &self.objective_params) {
                Ok(mut mppi) => {
                    mppi.continue_plan(&self.mppi);
                    self.edited.sigma = mppi.params().sigma;
                    self.mppi = mppi;
                }
                Err(e) => {
                    self.on_cpu = !on_cpu;
                    self.refused = Some(e.to_string());
                }
            }
        }
        ui.label("MPPI (applied at the next control step)");
        let mut edited = self.edited.clone();
        ui.add(
            egui::Slider::new(&mut edited.lambda, 0.01..=100.0)
                .logarithmic(true)
                .text("λ"),
        );
        ui.add(
            egui::Slider::new(&mut edited.sigma.collective, 0.0..=60.0).text("σ collective (N/s)"),
        );
        ui.add(egui::Slider::new(&mut edited.sigma.roll, 0.0..=15.0).text("σ roll (N/s)"));
        ui.add(egui::Slider::new(&mut edited.sigma.pitch, 0.0..=15.0).text("σ pitch (N/s)"));
        ui.add(egui::Slider::new(&mut edited.sigma.yaw, 0.0..=15.0).text("σ yaw (N/s)"));
        ui.add(
            egui::Slider::new(&mut edited.samples, 256..=32768)
                .logarithmic(true)
                .text("samples M"),
        );
        ui.add(egui::Slider::new(&mut edited.horizon, 5..=60).text("horizon K"));
        ui.add(egui::Slider::new(&mut edited.dt_s, 0.005..=0.1).text("Δt (s)"));
        ui.add(egui::Slider::new(&mut edited.iterations, 1..=8).text("iterations per step"));
        if edited != self.edited {
            self.noise_tuned |= edited.sigma != self.edited.sigma;
            self.edited = edited;
            self.refused = self
                .mppi
                .set_params(self.edited.clone())
                .err()
                .map(|e| e.to_string());
        }
        if let Some(reason) = &self.refused {
            ui.colored_label(egui::Color32::LIGHT_RED, format!("refused: {reason}"));
        }
    }

    /// The objective menu and its weights; a change rebuilds the controller mid-race.
    fn objective_panel(&mut self, ui: &mut egui::Ui) {
        let (mut solver, mut kind, mut p) = self
            .pending_objective
            .clone()
            .unwrap_or_else(|| (self.solver(), self.objective, self.objective_params.clone()));
        let was = solver;
        egui::ComboBox::from_label("solver")
            .selected_text(match solver {
                SolverKind::Mppi => "MPPI (sampling)",
                SolverKind::Ocp => "OCP (SQP-RTI, CPU)",
            })
            .show_ui(ui, |ui| {
                ui.selectable_value(&mut solver, SolverKind::Mppi, "MPPI (sampling)");
                ui.selectable_value(&mut solver, SolverKind::Ocp, "OCP (SQP-RTI, CPU)");
            });
        if solver != was {
            // Each solver starts from its own defaults of the weights in which they differ.
            ocp::set_solver_weights(&mut p, solver);
        }
        egui::ComboBox::from_label("objective")
            .selected_text(kind.name())
            .show_ui(ui, |ui| {
                for k in ObjectiveKind::ALL {
                    let enabled = !k.needs_reference() || self.reference.is_some();
                    ui.add_enabled_ui(enabled, |ui| ui.selectable_value(&mut kind, k, k.name()));
                }
            });
        match kind {
            ObjectiveKind::Gate => {
                ui.add(egui::Slider::new(&mut p.gate.q_near, 0.0..=200.0).text("Q_near"));
                ui.add(
                    egui::Slider::new(&mut p.gate.near_threshold_m, 0.1..=5.0)
                        .text("Q_near threshold (m)"),
                );
                ui.add(
                    egui::Slider::new(&mut p.gate.time_weight, 0.0..=100.0)
                        .text("time-to-go (per s)"),
                )
                .on_hover_text(
                    "Charges the horizon's last state the time a point mass needs from it to \
                     its target gate (0: off)",
                );
            }
            ObjectiveKind::Tracking => {
                ui.add(
                    egui::Slider::new(&mut p.tracking.position, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("Q position"),
                );
                ui.add(
                    egui::Slider::new(&mut p.tracking.velocity, 0.0..=100.0)
                        .logarithmic(true)
                        .text("Q velocity"),
                );
                ui.add(
                    egui::Slider::new(&mut p.tracking.attitude, 0.0..=500.0)
                        .logarithmic(true)
                        .text("Q attitude"),
                );
            }
            ObjectiveKind::Contouring => {
                ui.add(
                    egui::Slider::new(&mut p.contouring.progress, 0.0..=50.0).text("μ progress"),
                );
                ui.add(
                    egui::Slider::new(&mut p.contouring.contour, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("q_c contour"),
                );
                ui.add(
                    egui::Slider::new(&mut p.contouring.lag, 0.0..=2000.0)
                        .logarithmic(true)
                        .text("q_l lag"),
                );
            }
        }
        self.pending_objective =
            (solver != self.solver() || kind != self.objective || p != self.objective_params)
                .then_some((solver, kind, p));
        if ui.input(|i| !i.pointer.any_down())
            && let Some((solver, kind, p)) = self.pending_objective.take()
        {
            self.apply_objective(solver, kind, p);
        }
        if let Some(reason) = &self.objective_refused {
            ui.colored_label(egui::Color32::LIGHT_RED, format!("refused: {reason}"));
        }
    }

    /// Lap times and gate splits of the race so far, and how far behind the reference each lap's
    /// last pass is when the race has one.
    fn lap_timer(&self, ui: &mut egui::Ui) {
        let gates = self.track.gates.len();
        let passes = self.sim.passes();
        let gap = |pass: usize| {
            self.reference_passes
                .get(pass)
                .map(|r| format!("{:+.2}", passes[pass].time_s - r.time_s))
        };
        egui::Grid::new("lap timer").striped(true).show(ui, |ui| {
            ui.label("lap");
            ui.label("time (s)");
            ui.label("gate splits (s)");
            if !self.reference_passes.is_empty() {
                ui.label("gap (s)").on_hover_text(
                    "how far behind the reference the lap's last gate pass is (negative: ahead)",
                );
            }
            ui.end_row();
            let mut lap_start = 0.0;
            let mut rows: Vec<&[sim::GatePass]> = passes.chunks(gates).collect();
            // A lap just begun has no pass yet but is timed already.
            if passes.len().is_multiple_of(gates) && !self.sim.over() {
                rows.push(&[]);
            }
            for (lap, chunk) in rows.into_iter().enumerate() {
                let mut previous = lap_start;
                let splits: Vec<String> = chunk
                    .iter()
                    .map(|p| {
                        let split = p.time_s - previous;
                        previous = p.time_s;
                        format!("{split:.2}")
                    })
                    .collect();
                ui.label(format!("{}", lap + 1));
                if chunk.len() == gates {
                    ui.label(format!("{:.2}", previous - lap_start));
                    lap_start = previous;
                } else {
                    ui.label(format!("{:.2}…", self.sim.time_s() - lap_start));
                }
                ui.label(splits.join(" "));
                if !self.reference_passes.is_empty() {
                    let last = chunk.last().map(|_| lap * gates + chunk.len() - 1);
                    ui.label(last.and_then(gap).unwrap_or_default());
                }
                ui.end_row();
            }
        });
    }

    fn plots(&self, ui: &mut egui::Ui) {
        ui.columns(4, |columns| {
            let height = 150.0;
            self.plots
                .show(&mut columns[0], "speed", &["speed (m/s)"], height);
            self.plots.show(
                &mut columns[1],
                "thrust",
                &["total thrust (N)", "T1", "T2", "T3", "T4"],
                height,
            );
            self.plots
                .show(&mut columns[2], "solve", &["solver step (ms)"], height);
            self.plots.show(
                &mut columns[3],
                "optimizer",
                &["min cost", "effective samples"],
                height,
            );
        });
    }

    /// The viewport's pointer: a click picks a gate for the editor, a drag that starts on a gate
    /// moves it over the ground (Ctrl: up and down; Alt: turns it); other drags orbit, right-,
    /// middle- or shift-drag pans, scroll zooms; the follow camera keeps the drone at the centre.
    fn camera_input(&mut self, ui: &egui::Ui, response: &egui::Response) {
        let size = response.rect.size();
        let pick = |camera: &Camera, gates: &[Gate], pointer: egui::Pos2| {
            pick_gate(
                camera,
                gates,
                size,
                pointer - response.rect.min,
                PICK_RADIUS_PX,
            )
        };
        // A click on a gate selects it in the track editor (and opens it).
        if response.clicked()
            && let Some(pointer) = response.interact_pointer_pos()
            && let Some(i) = pick(&self.camera, &self.editor.track.gates, pointer)
        {
            self.editor.selected = Some(i);
            self.open_editor = true;
        }
        let (modifiers, press_origin) = ui.input(|i| (i.modifiers, i.pointer.press_origin()));
        let how = if modifiers.command {
            GateDrag::Height
        } else if modifiers.alt {
            GateDrag::Turn
        } else {
            GateDrag::Ground
        };
        if response.drag_started_by(egui::PointerButton::Primary)
            && !modifiers.shift
            && let Some(origin) = press_origin
            && let Some(gate) = pick(&self.camera, &self.editor.track.gates, origin)
        {
            self.gate_drag = Some(MovingGate {
                gate,
                how,
                from: origin - response.rect.min,
                start: self.editor.track.gates[gate].clone(),
                camera: self.camera,
                rect: response.rect,
            });
            self.editor.selected = Some(gate);
        }
        if let Some(moving) = &mut self.gate_drag
            && let Some(pointer) = response.interact_pointer_pos()
            && let Some(gate) = self.editor.track.gates.get_mut(moving.gate)
        {
            let to = pointer - response.rect.min;
            if (moving.how, moving.camera, moving.rect) != (how, self.camera, response.rect) {
                // Go on from here: the pointer's old position means nothing in the new view.
                *moving = MovingGate {
                    how,
                    from: to,
                    start: gate.clone(),
                    camera: self.camera,
                    rect: response.rect,
                    ..*moving
                };
            }
            if let Some(moved) =
                dragged_gate(&self.camera, size, moving.from, to, &moving.start, how)
            {
                *gate = moved;
            }
            if !response.drag_stopped() {
                return;
            }
        }
        if !response.dragged() && self.gate_drag.take().is_some() {
            // Opened once the drag is over, so that the panel does not widen under it.
            self.open_editor = true;
        }
        if self.follow {
            let x = self.sim.state();
            self.camera.target = glam::Vec3::new(x[P] as f32, x[P + 1] as f32, x[P + 2] as f32);
        }
        let drag = response.drag_delta();
        let panning = response.dragged_by(egui::PointerButton::Secondary)
            || response.dragged_by(egui::PointerButton::Middle)
            || ui.input(|i| i.modifiers.shift);
        if panning {
            // Pan: move the target in the ground plane, along the view's right and forward
            // directions, by the drag scaled with the distance (a pixel is about the same
            // ground distance at any zoom).
            self.follow = false;
            let scale = 0.0015 * self.camera.distance;
            let (sin, cos) = self.camera.yaw.sin_cos();
            let right = glam::Vec3::new(-sin, cos, 0.0);
            let forward = glam::Vec3::new(-cos, -sin, 0.0);
            self.camera.target += scale * (-drag.x * right + drag.y * forward);
        } else {
            self.camera.yaw -= 0.01 * drag.x;
            self.camera.pitch = (self.camera.pitch + 0.01 * drag.y).clamp(0.05, 1.5);
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            self.camera.distance = (self.camera.distance * (-0.002 * scroll).exp()).max(1.0);
        }
    }

    fn viewport(&mut self, ui: &mut egui::Ui, render_state: Option<&egui_wgpu::RenderState>) {
        let size = ui.available_size();
        let response = ui.allocate_rect(
            egui::Rect::from_min_size(ui.cursor().min, size),
            egui::Sense::click_and_drag(),
        );
        self.viewport_rect = response.rect;
        self.camera_input(ui, &response);
        let Some(render_state) = render_state else {
            return;
        };
        let ppp = ui.ctx().pixels_per_point();
        let pixels = (
            ((size.x * ppp) as u32).max(16),
            ((size.y * ppp) as u32).max(16),
        );
        if self.target.as_ref().is_none_or(|(t, _)| t.size() != pixels) {
            let offscreen = Offscreen::new(&self.ctx, pixels.0, pixels.1);
            let mut egui_renderer = render_state.renderer.write();
            let id = match self.target.take() {
                Some((_, id)) => {
                    egui_renderer.update_egui_texture_from_wgpu_texture(
                        &self.ctx.device,
                        offscreen.view(),
                        eframe::wgpu::FilterMode::Linear,
                        id,
                    );
                    id
                }
                None => egui_renderer.register_native_texture(
                    &self.ctx.device,
                    offscreen.view(),
                    eframe::wgpu::FilterMode::Linear,
                ),
            };
            self.target = Some((offscreen, id));
        }
        let Some((offscreen, id)) = &self.target else {
            return;
        };
        // While the editor holds a valid change, its gates are drawn: the edit is seen at once.
        let preview;
        let frames = if self.editor.track != self.track && self.editor.problem().is_none() {
            preview = self.editor.track.frames();
            &preview
        } else {
            &self.frames
        };
        let lines = scene_lines(
            frames,
            &self.quad,
            self.sim.state(),
            self.active().diagnostics(),
            &self.trail,
            &self.reference_points,
        );
        // The fan is MPPI's sampled trajectories; the OCP samples none.
        let fan = if self.ocp.is_some() {
            None
        } else {
            self.mppi.fan().map(|f| (f, self.fan_stride))
        };
        let mut encoder =
            self.ctx
                .device
                .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
                    label: Some("viewport"),
                });
        self.renderer.draw(
            &mut encoder,
            offscreen.view(),
            offscreen.size(),
            &self.camera,
            &lines,
            fan,
        );
        self.ctx.queue.submit([encoder.finish()]);
        ui.put(
            response.rect,
            egui::Image::new(egui::load::SizedTexture::new(*id, size)),
        );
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
        egui::Panel::bottom("plots").show(ui, |ui| self.plots(ui));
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

/// Where `reference` passes the gates of a race on `track`, or `None` if it does not fly it.
fn reference_race(reference: &Trajectory, track: &Track) -> Option<Vec<sim::GatePass>> {
    let path = std::path::Path::new("reference");
    sim::race(reference, track, track.laps, path).ok()
}

/// Whether no edit is under way: no pointer button held (a drag is one undo step) and no field
/// being typed in (nor a typed number).
fn editing_settled(ui: &egui::Ui) -> bool {
    !ui.input(|i| i.pointer.any_down()) && !ui.ctx().text_edit_focused()
}

/// Renders `frames` frames of the whole window (panel, plots, viewport with the fan) headless at
/// `size` on the shared device and writes the last one to `path` as a PNG: `gui --screenshot
/// --window`. Returns the mean wall time per frame, ms: building and submitting it (one frame's
/// GPU work overlaps the next one's building).
///
/// # Errors
/// No GPU adapter, the renderer or the readback failed, or the file cannot be written.
pub fn window_screenshot(
    track: &Track,
    setup: RaceSetup,
    params: MppiParams,
    frames: usize,
    size: (u32, u32),
    path: &std::path::Path,
) -> Result<f64, ViewerError> {
    let ctx = GpuContext::new()?;
    let mut app = RaceApp::new(Arc::clone(&ctx), track, setup, params)?;
    // What eframe would hold: the egui renderer on our device, drawing into an offscreen target.
    let render_state = egui_wgpu::RenderState {
        adapter: ctx.adapter.clone(),
        available_adapters: Vec::new(),
        instance: ctx.instance.clone(),
        device: ctx.device.clone(),
        queue: ctx.queue.clone(),
        target_format: OFFSCREEN_FORMAT,
        renderer: Arc::new(egui::mutex::RwLock::new(egui_wgpu::Renderer::new(
            &ctx.device,
            OFFSCREEN_FORMAT,
            egui_wgpu::RendererOptions::default(),
        ))),
    };
    let target = Offscreen::new(&ctx, size.0, size.1);
    let egui_ctx = egui::Context::default();
    let screen = egui_wgpu::ScreenDescriptor {
        size_in_pixels: [size.0, size.1],
        pixels_per_point: 1.0,
    };
    let started = Instant::now();
    for _ in 0..frames.max(1) {
        let input = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(
                egui::Pos2::ZERO,
                egui::vec2(size.0 as f32, size.1 as f32),
            )),
            ..Default::default()
        };
        let output = egui_ctx.run_ui(input, |ui| app.frame_ui(ui, Some(&render_state)));
        let primitives = egui_ctx.tessellate(output.shapes, output.pixels_per_point);
        let mut renderer = render_state.renderer.write();
        for (id, deltas) in &output.textures_delta.set {
            for delta in deltas {
                renderer.update_texture(&ctx.device, &ctx.queue, *id, delta);
            }
        }
        let mut frame_encoder =
            ctx.device
                .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
                    label: Some("window screenshot"),
                });
        let callbacks = renderer.update_buffers(
            &ctx.device,
            &ctx.queue,
            &mut frame_encoder,
            &primitives,
            &screen,
        );
        {
            let mut pass = frame_encoder
                .begin_render_pass(&eframe::wgpu::RenderPassDescriptor {
                    label: Some("egui"),
                    color_attachments: &[Some(eframe::wgpu::RenderPassColorAttachment {
                        view: target.view(),
                        resolve_target: None,
                        depth_slice: None,
                        ops: eframe::wgpu::Operations {
                            load: eframe::wgpu::LoadOp::Clear(eframe::wgpu::Color::BLACK),
                            store: eframe::wgpu::StoreOp::Store,
                        },
                    })],
                    ..Default::default()
                })
                .forget_lifetime();
            renderer.render(&mut pass, &primitives, &screen);
        }
        for id in &output.textures_delta.free {
            renderer.free_texture(id);
        }
        ctx.queue
            .submit(callbacks.into_iter().chain([frame_encoder.finish()]));
    }
    let frame_ms = started.elapsed().as_secs_f64() * 1e3 / frames.max(1) as f64;
    let readback = ctx
        .device
        .create_command_encoder(&eframe::wgpu::CommandEncoderDescriptor {
            label: Some("window screenshot readback"),
        });
    let pixels = target.read(&ctx, readback)?;
    crate::render::write_png(path, size, &pixels).map_err(|source| ViewerError::Write {
        path: path.display().to_string(),
        source,
    })?;
    Ok(frame_ms)
}
