//! The closed loop: plant (the shared model, RK4 at a fine step), controller at its own period,
//! referee, and the metrics of the run.

mod metrics;
mod referee;

pub use metrics::{RunReport, Series, percentile};
pub use referee::{CrashReason, Event, GatePass, Referee};

use std::ops::ControlFlow;
use std::time::Instant;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::controller::Controller;
use crate::model::{Input, QuadParams, State, T, V, position_of, rk4_step};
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
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            plant_dt_s: 0.001,
            control_period_s: 0.02,
            time_limit_per_lap_s: 20.0,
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
        Ok(())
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
    /// Measured state.
    pub state: &'a State<f64>,
    /// Input the controller chose.
    pub input: &'a Input<f64>,
    /// The controller, for its diagnostics (mutable: reading GPU samples back maps buffers).
    pub controller: &'a mut dyn Controller,
    /// Lap being flown (0-based).
    pub lap: u32,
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
    assert!(!track.gates.is_empty(), "a race needs gates");
    if let Err(e) = config.validate() {
        panic!("invalid simulation configuration: {e}");
    }
    let started = Instant::now();
    let model = quad.constants::<f64>();
    let mut referee = Referee::new(track.frames(), laps);
    let mut x = quad.hover_state(track.start.position, track.start.yaw_deg.to_radians());
    let steps_per_control = ((config.control_period_s / config.plant_dt_s).round() as u64).max(1);
    let progress_every = ((0.1 / config.plant_dt_s).round() as u64).max(1);
    let time_limit = config.time_limit_per_lap_s * f64::from(laps);
    let gates_total = track.gates.len() * laps as usize;

    let mut series = Series::default();
    let mut solve_s = Vec::new();
    let mut u = [0.0; 4];
    let mut step: u64 = 0;
    let mut interrupted = false;
    let mut failure = None;
    loop {
        let t = step as f64 * config.plant_dt_s;
        if referee.finished() || referee.crash().is_some() || t >= time_limit {
            break;
        }
        if step.is_multiple_of(steps_per_control) {
            u = match controller.step(t, &x) {
                Ok(u) => u,
                Err(e) => {
                    failure = Some(e.to_string());
                    break;
                }
            };
            let d = controller.diagnostics();
            solve_s.push(d.solve_s);
            series.push(t, &x, d);
            let lap = (referee.passes().len() / track.gates.len()) as u32;
            let view = StepView {
                time_s: t,
                state: &x,
                input: &u,
                controller: &mut *controller,
                lap,
            };
            if on_step(view).is_break() {
                interrupted = true;
                break;
            }
        }
        if step.is_multiple_of(progress_every) {
            on_progress(Progress {
                time_s: t,
                gates_passed: referee.passes().len(),
                gates_total,
            });
        }
        let (next, _) = rk4_step(&model, &x, &u, config.plant_dt_s);
        referee.observe(
            t,
            position_of(&x),
            t + config.plant_dt_s,
            position_of(&next),
        );
        x = next;
        step += 1;
    }
    on_progress(Progress {
        time_s: step as f64 * config.plant_dt_s,
        gates_passed: referee.passes().len(),
        gates_total,
    });
    let wall_s = started.elapsed().as_secs_f64();
    let mut report = RunReport::new(track, laps, controller, &referee, series, &solve_s, wall_s);
    if interrupted {
        report.end = "interrupted";
    }
    if failure.is_some() {
        report.end = "controller_failed";
        report.error = failure;
    }
    report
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
