//! The race the window flies and the controllers it can hot-swap mid-race: one control step, the
//! report, the Record toggle, a change of solver, objective or backend, and a new race.

use super::{Plots, RaceApp};
use crate::controller::{Controller, SolverKind};
use crate::model::T;
use crate::mppi::{BackendChoice, Mppi, MppiParams};
use crate::objective::{self, ObjectiveKind, ObjectiveParams};
use crate::record::{self, Sink};
use crate::reference::Trajectory;
use crate::render::Camera;
use crate::setup::{self, Device, RaceSettings};
use crate::sim::{self, RunReport, SimConfig, Simulation};
use crate::track::Track;
use crate::viewer::{LiveRecording, Trail, ViewerError, reference_path};

impl RaceApp {
    /// Flies one control period, unless the race is over.
    pub(super) fn step(&mut self) {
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
        let plant = self.sim.plant();
        if plant.latency_ms > 0.0 || plant.noise_velocity_m_s > 0.0 || plant.noise_position_m > 0.0
        {
            self.plots
                .push("measured speed (m/s)", t, sim::speed(self.sim.measured()));
        }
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
    pub(super) fn race_report(&self) -> RunReport {
        let mut report = self.sim.report(self.active(), false);
        report.seed = self.mppi.params().seed;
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
    pub(super) fn toggle_recording(&mut self) {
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
            &self.settings(),
            self.active().backend(),
        ) {
            Ok(recording) => self.recording = Some(recording),
            Err(e) => self.refused = Some(e.to_string()),
        }
    }

    /// What flies now, as settings: the solver, the objective and its weights, MPPI's parameters,
    /// the quadrotor and the control period (what the Record toggle writes down).
    #[must_use]
    pub fn settings(&self) -> RaceSettings {
        RaceSettings {
            solver: self.solver(),
            objective: self.objective,
            objective_params: self.objective_params.clone(),
            mppi: self.mppi.params().clone(),
            quad: self.quad.clone(),
            sim: SimConfig {
                control_period_s: self.sim.control_period_s(),
                plant: self.sim.plant().clone(),
                ..SimConfig::default()
            },
        }
    }

    /// A controller for `kind` with `params`, continuing the race where it is (the gates already
    /// passed count), on the running MPPI parameters (with `kind`'s own sampling — noise,
    /// iterations, annealing and steps, [`setup::sampling_defaults`] — unless the panel's σ
    /// sliders were moved).
    pub(super) fn controller(
        &self,
        kind: ObjectiveKind,
        params: &ObjectiveParams,
    ) -> Result<Mppi, ViewerError> {
        let mut mppi = self.mppi.params().clone();
        if !self.noise_tuned {
            setup::sampling_defaults(kind, &mut mppi);
        }
        self.controller_with(kind, params, mppi)
    }

    /// MPPI for `kind` with `params` and `mppi`'s parameters, continuing the race where it is, on
    /// the backend the panel chose.
    fn controller_with(
        &self,
        kind: ObjectiveKind,
        params: &ObjectiveParams,
        mppi: MppiParams,
    ) -> Result<Mppi, ViewerError> {
        if kind == ObjectiveKind::Contouring && mppi.grows() {
            return Err(ViewerError::Input(setup::GROWING_STEPS_RULE.into()));
        }
        let objective = objective::build(
            kind,
            params,
            &self.track,
            self.reference.clone(),
            self.sim.progress().gates_passed,
        )
        .map_err(ViewerError::Input)?;
        let device = if self.on_cpu {
            Device::Choice(BackendChoice::Cpu)
        } else {
            Device::Shared(&self.ctx)
        };
        Ok(setup::mppi(
            &self.track,
            &self.quad,
            mppi,
            objective,
            device,
        )?)
    }

    /// The controller flying: the OCP when chosen, otherwise MPPI.
    pub(super) fn active(&self) -> &dyn Controller {
        match &self.ocp {
            Some(ocp) => ocp.as_ref(),
            None => &self.mppi,
        }
    }

    /// The OCP for `kind` with `params`, on MPPI's horizon and step.
    pub(super) fn ocp_controller(
        &self,
        kind: ObjectiveKind,
        params: &ObjectiveParams,
    ) -> Result<Box<dyn Controller>, ViewerError> {
        Ok(setup::ocp(
            kind,
            params,
            &self.quad,
            self.reference.clone(),
            self.mppi.params(),
        )?)
    }

    /// Switches to `solver` and `kind` with `params` from the next control step on, MPPI
    /// warm-started from the running plan; on failure (the OCP cannot fly the gate objective) the
    /// running controller stays.
    pub(super) fn apply_objective(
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

    /// Races the editor's track from its start. The reference stays only if it still flies the
    /// edited track (the referee checks it); otherwise the reference-based objectives wait for a
    /// replan and the race falls back to gate progress.
    pub(super) fn fly_edited_track(&mut self) {
        self.track = self.editor.track.clone();
        self.frames = self.track.frames();
        let race = self
            .reference
            .as_deref()
            .and_then(|r| reference_race(r, &self.track));
        let flies = race.is_some();
        self.reference_passes = race.unwrap_or_default();
        if !flies {
            (self.reference, self.reference_file) = (None, None);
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
    pub(super) fn reset(&mut self) -> Result<(), ViewerError> {
        // A new race keeps the control period and the plant the panel set.
        self.restart(&self.settings())
    }

    /// A new race from the start, flown as `settings` say (the window's Load settings…), on the
    /// backend the panel chose.
    ///
    /// # Errors
    /// The settings cannot fly this track (an objective that needs a reference there is none
    /// for, the OCP on gate progress), or a controller cannot be built; the race goes on as it
    /// was.
    pub fn fly_settings(&mut self, settings: &RaceSettings) -> Result<(), ViewerError> {
        self.restart(settings)?;
        self.noise_tuned = !setup::samples_by_default(settings.objective, &settings.mppi);
        Ok(())
    }

    /// [`RaceApp::fly_settings`] without touching the noise rule (`reset` keeps it).
    fn restart(&mut self, settings: &RaceSettings) -> Result<(), ViewerError> {
        // The controllers are built for the new race (they count its gates passed); if one
        // cannot be built, the old race and quadrotor go on.
        let race = Simulation::new(&self.track, self.track.laps, &settings.quad, &settings.sim);
        let old_sim = std::mem::replace(&mut self.sim, race);
        let old_quad = std::mem::replace(&mut self.quad, settings.quad.clone());
        let built = self
            .controller_with(
                settings.objective,
                &settings.objective_params,
                settings.mppi.clone(),
            )
            .and_then(|mppi| {
                let ocp = match settings.solver {
                    SolverKind::Ocp => Some(setup::ocp(
                        settings.objective,
                        &settings.objective_params,
                        &settings.quad,
                        self.reference.clone(),
                        &settings.mppi,
                    )?),
                    SolverKind::Mppi => None,
                };
                Ok((mppi, ocp))
            });
        let (mppi, ocp) = match built {
            Ok(built) => built,
            Err(e) => {
                (self.sim, self.quad) = (old_sim, old_quad);
                return Err(e);
            }
        };
        if self.recording.is_some() {
            self.toggle_recording(); // a recording holds one race
        }
        self.edited = mppi.params().clone();
        (self.mppi, self.ocp) = (mppi, ocp);
        (self.objective, self.objective_params) =
            (settings.objective, settings.objective_params.clone());
        self.reference_points = reference_path(self.reference.as_deref(), self.objective);
        self.trail = Trail::default();
        self.plots = Plots::default();
        self.report = None;
        Ok(())
    }
}

/// Where `reference` passes the gates of a race on `track`, or `None` if it does not fly it.
pub(super) fn reference_race(reference: &Trajectory, track: &Track) -> Option<Vec<sim::GatePass>> {
    sim::race(
        reference,
        track,
        track.laps,
        std::path::Path::new("reference"),
    )
    .ok()
}
