//! The closed loop: plant (the shared model, RK4 at a fine step, or a drone that differs from it:
//! [`plant`]), controller at its own period, referee, and the metrics of the run.

mod metrics;
pub mod plant;
mod race;
mod referee;

pub use metrics::{RunReport, Series, StepLog};
pub use plant::Plant;
pub use race::{check_flies, judge, race};
pub use referee::{CrashReason, Event, GatePass, Referee};

use plant::Perturbed;

use std::ops::ControlFlow;
use std::time::Instant;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::controller::Controller;
use crate::model::{Constants, Input, P, Q, QuadParams, State, T, V, W, position_of, rk4_step};
use crate::track::Track;

/// How the closed loop runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Plant integration step, s.
    pub plant_dt_s: f64,
    /// Controller period, s. 20 ms (50 Hz) by default: the rate the paper's real flights needed,
    /// and one that the CPU backend sustains in real time at M = 8192 on two cores.
    pub control_period_s: f64,
    /// Time after which an unfinished run is stopped, s per lap.
    pub time_limit_per_lap_s: f64,
    /// How the plant differs from the controllers' model (default: not at all).
    pub plant: Plant,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            plant_dt_s: 0.001,
            control_period_s: 0.02,
            time_limit_per_lap_s: 20.0,
            plant: Plant::default(),
        }
    }
}

impl SimConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// A sentence naming the field that is out of range.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.plant_dt_s) {
            return Err(format!("plant step {} s must be positive", self.plant_dt_s));
        }
        if !positive(self.time_limit_per_lap_s) {
            return Err(format!(
                "time limit {} s per lap must be positive",
                self.time_limit_per_lap_s
            ));
        }
        let ratio = self.control_period_s / self.plant_dt_s;
        if !positive(self.control_period_s) || ratio < 0.5 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(format!(
                "control period {} ms must be a positive whole multiple of the {} ms plant step",
                self.control_period_s * 1e3,
                self.plant_dt_s * 1e3
            ));
        }
        self.plant
            .validate(self.plant_dt_s)
            .map_err(|(field, message)| format!("plant {field}: {message}"))
    }
}

/// How far a run has got, for progress bars.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Simulated time, s.
    pub time_s: f64,
    /// Gates passed so far.
    pub gates_passed: usize,
    /// Gates in the whole race.
    pub gates_total: usize,
}

/// One control step as seen by observers (recording, live views).
pub struct StepView<'a> {
    /// Simulated time, s.
    pub time_s: f64,
    /// The plant's true state at the control step (on a perturbed plant not the late and noisy
    /// state the controller was given, [`Simulation::measured`]).
    pub state: &'a State<f64>,
    /// Input the controller chose.
    pub input: &'a Input<f64>,
    /// The controller, for its diagnostics (mutable: reading GPU samples back maps buffers).
    pub controller: &'a mut dyn Controller,
    /// Lap being flown (0-based).
    pub lap: u32,
}

/// A race in progress, advanced one control period at a time: by [`run`] in a loop, or by a
/// viewer once per frame.
pub struct Simulation {
    track: Track,
    laps: u32,
    config: SimConfig,
    model: Constants<f64>,
    referee: Referee,
    x: State<f64>,
    /// The input held since the last control step.
    u: Input<f64>,
    /// Plant steps taken.
    step: u64,
    steps_per_control: u64,
    progress_every: u64,
    time_limit_s: f64,
    series: Series,
    steps: StepLog,
    started: Instant,
    failure: Option<String>,
    /// The plant where it differs from the model (none for the model itself).
    perturbed: Option<Perturbed>,
    /// The controllers' model, which the plant perturbs.
    quad: QuadParams,
    /// The state the controller was given at the last control step (late or noisy on a
    /// perturbed plant).
    measured: State<f64>,
    /// Why the plant's state stopped being a state (non-finite, or flying off), and when.
    diverged: Option<String>,
}

impl Simulation {
    /// The quadrotor hovering at `track`'s start, ready for its first control step.
    ///
    /// # Panics
    /// If `track` has no gates or `config` fails [`SimConfig::validate`] (loaded tracks and the
    /// CLI's configurations always pass).
    #[must_use]
    pub fn new(track: &Track, laps: u32, quad: &QuadParams, config: &SimConfig) -> Self {
        assert!(!track.gates.is_empty(), "a race needs gates");
        if let Err(e) = config.validate() {
            panic!("invalid simulation configuration: {e}");
        }
        let x = quad.hover_state(track.start.position, track.start.yaw_deg.to_radians());
        let time_limit_s = config.time_limit_per_lap_s * f64::from(laps);
        Self {
            track: track.clone(),
            laps,
            config: config.clone(),
            model: quad.constants::<f64>(),
            referee: Referee::new(track.frames(), laps),
            perturbed: Perturbed::new(&config.plant, quad, &x, time_limit_s),
            quad: quad.clone(),
            measured: x,
            diverged: None,
            x,
            u: [0.0; 4],
            step: 0,
            steps_per_control: steps_per_control(config),
            progress_every: ((0.1 / config.plant_dt_s).round() as u64).max(1),
            time_limit_s,
            series: Series::default(),
            steps: StepLog::default(),
            started: Instant::now(),
            failure: None,
        }
    }

    /// The controller period from the next control step on (the viewer's control-period field).
    ///
    /// # Errors
    /// A period that is not a positive whole multiple of the plant step; the old one stays.
    pub fn set_control_period(&mut self, period_s: f64) -> Result<(), String> {
        let config = SimConfig {
            control_period_s: period_s,
            ..self.config.clone()
        };
        config.validate()?;
        self.steps_per_control = steps_per_control(&config);
        self.config = config;
        Ok(())
    }

    /// The controller period, s.
    #[must_use]
    pub fn control_period_s(&self) -> f64 {
        self.config.control_period_s
    }

    /// Simulated time, s.
    #[must_use]
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.config.plant_dt_s
    }

    /// The quadrotor's state.
    #[must_use]
    pub fn state(&self) -> &State<f64> {
        &self.x
    }

    /// The input the controller chose last.
    #[must_use]
    pub fn input(&self) -> &Input<f64> {
        &self.u
    }

    /// The gates passed so far, in order (the lap timer's splits).
    #[must_use]
    pub fn passes(&self) -> &[GatePass] {
        self.referee.passes()
    }

    /// Lap being flown (0-based).
    #[must_use]
    pub fn lap(&self) -> u32 {
        (self.referee.passes().len() / self.track.gates.len()) as u32
    }

    /// How far the race has got.
    #[must_use]
    pub fn progress(&self) -> Progress {
        Progress {
            time_s: self.time_s(),
            gates_passed: self.referee.passes().len(),
            gates_total: self.track.gates.len() * self.laps as usize,
        }
    }

    /// The race is over: finished, crashed, out of time, its controller failed, or its state
    /// diverged.
    #[must_use]
    pub fn over(&self) -> bool {
        self.referee.finished()
            || self.referee.crash().is_some()
            || self.time_s() >= self.time_limit_s
            || self.failure.is_some()
            || self.diverged.is_some()
    }

    /// The plant flying (how it differs from the model).
    #[must_use]
    pub fn plant(&self) -> &Plant {
        &self.config.plant
    }

    /// Flies `plant` from now on (the window's Disturbances panel): the produced thrusts start
    /// at the commanded ones, the gusts are drawn anew from its seed.
    ///
    /// # Errors
    /// A field out of range ([`Plant::validate`]), named; the old plant stays.
    pub fn set_plant(&mut self, plant: Plant) -> Result<(), String> {
        plant
            .validate(self.config.plant_dt_s)
            .map_err(|(field, message)| format!("{field}: {message}"))?;
        self.perturbed = Perturbed::new(&plant, &self.quad, &self.x, self.time_limit_s);
        self.config.plant = plant;
        Ok(())
    }

    /// A push: the velocity changes by `dv` at once (an impulse of `m · dv`).
    pub fn push(&mut self, dv: DVec3) {
        for i in 0..3 {
            self.x[V + i] += dv[i];
        }
    }

    /// The external force on the drone now (wind and gusts), N.
    #[must_use]
    pub fn external_force(&self) -> DVec3 {
        self.perturbed
            .as_ref()
            .map_or(DVec3::ZERO, |p| p.force(self.time_s()))
    }

    /// The state the controller was given at the last control step: the true state, or on a
    /// perturbed plant the late and noisy one it measured.
    #[must_use]
    pub fn measured(&self) -> &State<f64> {
        &self.measured
    }

    /// Runs `controller` on the current state and records what it reports. A controller error
    /// ends the race (it is reported as `controller_failed`).
    pub fn control(&mut self, controller: &mut dyn Controller) {
        let t = self.time_s();
        self.measured = match &mut self.perturbed {
            Some(plant) => {
                plant.observe(t, &self.x);
                plant.measure(&self.x)
            }
            None => self.x,
        };
        match controller.step(t, &self.measured) {
            Ok(u) => {
                self.u = u;
                if let Some(plant) = &mut self.perturbed {
                    plant.command(t, u);
                }
            }
            Err(e) => {
                self.failure = Some(e.to_string());
                return;
            }
        }
        let d = controller.diagnostics();
        self.steps.push(d);
        self.series.push(self.time_s(), &self.x, d);
    }

    /// Integrates the plant over one control period with the held input, the referee judging
    /// every plant step; stops early when the race ends.
    pub fn advance(&mut self, on_progress: &mut dyn FnMut(Progress)) {
        for i in 0..self.steps_per_control {
            if i > 0 && self.over() {
                return;
            }
            if self.step.is_multiple_of(self.progress_every) {
                on_progress(self.progress());
            }
            let t = self.time_s();
            let dt = self.config.plant_dt_s;
            let next = match &mut self.perturbed {
                None => rk4_step(&self.model, &self.x, &self.u, dt).0,
                Some(plant) => {
                    plant.observe(t, &self.x);
                    plant.step(t, &self.x, dt)
                }
            };
            if let Some(what) = divergence(&next) {
                self.diverged = Some(format!("the state diverged at t = {:.3} s: {what}", t + dt));
                return;
            }
            self.referee.observe(
                t,
                position_of(&self.x),
                t + self.config.plant_dt_s,
                position_of(&next),
            );
            self.x = next;
            self.step += 1;
        }
    }

    /// The track being raced.
    #[must_use]
    pub fn track(&self) -> &Track {
        &self.track
    }

    /// The run's report; `interrupted` when an observer stopped it.
    #[must_use]
    pub fn report(&self, controller: &dyn Controller, interrupted: bool) -> RunReport {
        let wall_s = self.started.elapsed().as_secs_f64();
        let mut report = RunReport::new(
            &self.track,
            self.laps,
            controller,
            &self.referee,
            self.series.clone(),
            &self.steps,
            wall_s,
        );
        report.final_state = (self.time_s(), self.x);
        if interrupted {
            "interrupted".clone_into(&mut report.end);
        }
        if self.failure.is_some() {
            "controller_failed".clone_into(&mut report.end);
            report.error.clone_from(&self.failure);
        }
        if self.diverged.is_some() {
            "diverged".clone_into(&mut report.end);
            report.error.clone_from(&self.diverged);
        }
        report
    }
}

/// Flies `laps` laps of `track` with `controller` and returns the run's report.
///
/// `on_progress` is called about ten times per simulated second; `on_step` after every control
/// step, and may stop the run early (it then ends as `interrupted`).
///
/// # Panics
/// If `track` has no gates or `config` fails [`SimConfig::validate`] (loaded tracks and the CLI's
/// configurations always pass).
pub fn run(
    track: &Track,
    laps: u32,
    quad: &QuadParams,
    controller: &mut dyn Controller,
    config: &SimConfig,
    on_progress: &mut dyn FnMut(Progress),
    on_step: &mut dyn FnMut(StepView<'_>) -> ControlFlow<()>,
) -> RunReport {
    let mut sim = Simulation::new(track, laps, quad, config);
    let mut interrupted = false;
    while !sim.over() {
        sim.control(controller);
        if sim.over() {
            break; // the controller failed
        }
        let view = StepView {
            time_s: sim.time_s(),
            state: &sim.x,
            input: &sim.u,
            controller: &mut *controller,
            lap: sim.lap(),
        };
        if on_step(view).is_break() {
            interrupted = true;
            break;
        }
        sim.advance(on_progress);
    }
    on_progress(sim.progress());
    sim.report(controller, interrupted)
}

/// What makes `x` no longer a state to fly on: a component that is not finite, or a speed or
/// body rate far past anything a quadrotor reaches (the integration has blown up), named.
fn divergence(x: &State<f64>) -> Option<String> {
    let quantities = [
        ("position", P, 3, 1e4, "m"),
        ("velocity", V, 3, 1e3, "m/s"),
        ("attitude", Q, 4, 2.0, ""),
        ("body rate", W, 3, 1e3, "rad/s"),
        ("rotor thrust", T, 4, 1e4, "N"),
    ];
    quantities
        .into_iter()
        .find_map(|(name, start, len, bound, unit)| {
            let v = &x[start..start + len];
            let size = v.iter().map(|c| c * c).sum::<f64>().sqrt();
            (!size.is_finite() || size > bound)
                .then(|| format!("{name} {v:?} {unit}").trim_end().to_owned())
        })
}

/// Plant steps per control period.
fn steps_per_control(config: &SimConfig) -> u64 {
    ((config.control_period_s / config.plant_dt_s).round() as u64).max(1)
}

/// Speed of a state, m/s.
#[must_use]
pub fn speed(x: &State<f64>) -> f64 {
    DVec3::new(x[V], x[V + 1], x[V + 2]).length()
}

/// Sum of the rotor thrusts of a state, N.
#[must_use]
pub fn total_thrust(x: &State<f64>) -> f64 {
    x[T..T + 4].iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{ControlError, Diagnostics};

    /// A controller that holds every rotor's thrust where it is.
    struct Hold(Diagnostics);

    impl Controller for Hold {
        fn step(&mut self, _: f64, _: &State<f64>) -> Result<Input<f64>, ControlError> {
            Ok([0.0; 4])
        }
        fn diagnostics(&self) -> &Diagnostics {
            &self.0
        }
        fn solver(&self) -> &'static str {
            "hold"
        }
        fn objective(&self) -> &'static str {
            "none"
        }
        fn backend(&self) -> &'static str {
            "cpu"
        }
    }

    #[test]
    fn a_state_that_blows_up_ends_the_run_as_diverged_naming_it() {
        let mut x = QuadParams::default().hover_state([0.0, 0.0, 2.0], 0.0);
        assert_eq!(divergence(&x), None);
        x[W + 1] = f64::NAN;
        assert!(divergence(&x).unwrap().starts_with("body rate"));
        x[W + 1] = 0.0;
        x[V] = 5e3;
        assert!(divergence(&x).unwrap().starts_with("velocity"));
        // A torque no drone survives spins the body past any rate within the first steps.
        let track = Track::resolve("circle").unwrap();
        let config = SimConfig {
            plant: Plant {
                torque_nm: [1e3, 0.0, 0.0],
                ..Plant::default()
            },
            ..SimConfig::default()
        };
        let quad = QuadParams::default();
        let report = run(
            &track,
            1,
            &quad,
            &mut Hold(Diagnostics::default()),
            &config,
            &mut |_| {},
            &mut |_| ControlFlow::Continue(()),
        );
        assert_eq!(report.end, "diverged");
        let error = report.error.unwrap();
        assert!(error.contains("body rate"), "{error}");
        assert!(serde_json::to_string(&report.series).is_ok());
    }
}
