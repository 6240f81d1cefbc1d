//! The metrics of one run (paper Table II columns and more), as printed and as JSON.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{GatePass, Referee, speed, total_thrust};
use crate::controller::{Controller, Diagnostics};
use crate::model::{Q, STATE_DIM, State, W, position_of};
use crate::reference::Trajectory;
use crate::stats;
use crate::track::Track;
use glam::DVec3;

/// Time series sampled at every control step.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Series {
    /// Time, s.
    pub time_s: Vec<f64>,
    /// Total thrust of the rotors, N (the commanded thrust state).
    pub total_thrust_n: Vec<f64>,
    /// Speed, m/s.
    pub speed_m_s: Vec<f64>,
    /// Position, m.
    pub position_m: Vec<[f64; 3]>,
    /// Angle between body z and world z, degrees.
    pub tilt_deg: Vec<f64>,
    /// Body-rate magnitude, rad/s.
    pub body_rate_rad_s: Vec<f64>,
    /// Lowest sampled cost.
    pub min_cost: Vec<f64>,
    /// Effective sample size.
    pub effective_samples: Vec<f64>,
    /// Wall time of the controller's step, ms.
    pub solve_ms: Vec<f64>,
}

impl Series {
    /// Appends one control step.
    pub fn push(&mut self, t: f64, x: &State<f64>, d: &Diagnostics) {
        self.time_s.push(t);
        self.total_thrust_n.push(total_thrust(x));
        self.speed_m_s.push(speed(x));
        self.position_m.push(position_of(x).to_array());
        // z of the body z-axis in the world: 1 − 2(qx² + qy²).
        let up = 1.0 - 2.0 * (x[Q + 1] * x[Q + 1] + x[Q + 2] * x[Q + 2]);
        self.tilt_deg.push(up.clamp(-1.0, 1.0).acos().to_degrees());
        self.body_rate_rad_s
            .push((x[W] * x[W] + x[W + 1] * x[W + 1] + x[W + 2] * x[W + 2]).sqrt());
        self.min_cost.push(d.min_cost);
        self.effective_samples.push(d.effective_samples);
        self.solve_ms.push(d.solve_s * 1e3);
    }
}

/// What every control step's inner solver reported, for the run's solver statistics (the step
/// times are in the [`Series`]).
#[derive(Clone, Debug, Default)]
pub struct StepLog {
    /// Inner-solver iterations of each step (the OCP's interior-point iterations).
    pub iterations: Vec<usize>,
    /// How many steps ended in each solver status (empty for MPPI).
    pub statuses: BTreeMap<&'static str, usize>,
}

impl StepLog {
    /// Records one step's diagnostics.
    pub fn push(&mut self, d: &Diagnostics) {
        self.iterations.push(d.solver_iterations);
        if let Some(status) = d.solver_status {
            *self.statuses.entry(status).or_default() += 1;
        }
    }
}

/// Everything a run reports; `--json` prints it as one object (and `sweep merge` reads it back).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[cfg_attr(test, derive(Default))]
pub struct RunReport {
    /// Track name.
    pub track: String,
    /// Objective name.
    pub objective: String,
    /// Solver name.
    pub solver: String,
    /// Where the solver ran.
    pub backend: String,
    /// What it ran on: the GPU adapter, or the CPU's threads.
    pub adapter: String,
    /// Seed of the run (filled in by the caller that knows it).
    pub seed: u64,
    /// Laps of the race.
    pub laps: u32,
    /// Laps fully flown.
    pub laps_completed: u32,
    /// Every gate of every lap passed.
    pub finished: bool,
    /// The run ended in a crash.
    pub crashed: bool,
    /// What the crash was.
    pub crash_reason: Option<String>,
    /// How the run ended: `finished`, `crashed`, `timeout`, `interrupted`, `controller_failed`
    /// or `diverged`.
    pub end: String,
    /// Why the controller failed, or what diverged and when, when the run ended so.
    pub error: Option<String>,
    /// Gates flown through.
    pub gates_passed: usize,
    /// Crossings of a target gate's plane beside its opening.
    pub gates_missed: usize,
    /// Start to the last gate of the last lap, s (only for finished runs).
    pub flight_time_s: Option<f64>,
    /// Time of each completed lap, s.
    pub lap_times_s: Vec<f64>,
    /// Mean over gate passes of the flown path's closest approach to the gate centre, m.
    pub waypoint_dist_mean_m: Option<f64>,
    /// Largest of those closest approaches, m.
    pub waypoint_dist_max_m: Option<f64>,
    /// Median controller step time, ms.
    pub solve_ms_median: f64,
    /// 99th-percentile controller step time, ms.
    pub solve_ms_p99: f64,
    /// Steps per solver status (the OCP's QP: `solved`, `max_iterations`, …); empty for MPPI.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub solver_status: BTreeMap<String, usize>,
    /// Median inner-solver iterations per step (the OCP's interior-point iterations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solver_iterations_median: Option<f64>,
    /// Wall time of the whole simulation, s.
    pub sim_wall_s: f64,
    /// Highest speed, m/s.
    pub max_speed_m_s: f64,
    /// The reference's race time on this track, s, when one is given.
    pub reference_time_s: Option<f64>,
    /// Flight time over reference time.
    pub time_ratio: Option<f64>,
    /// When the reference passes each gate the run passed (the same order as `passes`), s;
    /// present when a reference is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_pass_times_s: Option<Vec<f64>>,
    /// Root mean square of the position error to the reference at equal times, m (tracking).
    pub tracking_rmse_m: Option<f64>,
    /// Standard deviation of that position error over the flight, m (tracking).
    pub tracking_rmse_std_m: Option<f64>,
    /// Each gate pass.
    pub passes: Vec<GatePass>,
    /// The flight's fingerprint ([`fingerprint`]): equal for two runs that flew the same race
    /// bit for bit (empty in a report written before it existed).
    #[serde(default)]
    pub fingerprint: String,
    /// The simulated time and the plant's state when the run ended (not in the JSON).
    #[serde(skip, default = "no_final_state")]
    pub final_state: (f64, State<f64>),
    /// Per-control-step series (thrust over time, speed, optimiser diagnostics).
    pub series: Series,
}

/// A report read back from JSON carries no final state (it is not written).
fn no_final_state() -> (f64, State<f64>) {
    (0.0, [0.0; crate::model::STATE_DIM])
}

/// A 64-bit FNV-1a digest, in hex, of a flight's gate passes and time series as the JSON report
/// writes them (shortest round-trip decimals, so every bit of every value counts), less the
/// steps' wall times (`solve_ms`), which no two runs share. Two runs flew the same race, bit for
/// bit, when their fingerprints are equal: another machine, thread count or lane width must not
/// change it (`tools/flight-fingerprint.sh`).
#[must_use]
pub fn fingerprint(passes: &[GatePass], series: &Series) -> String {
    let flown = Series {
        solve_ms: Vec::new(),
        ..series.clone()
    };
    let json = serde_json::to_vec(&(passes, &flown)).expect("numbers and strings serialise");
    let digest = json.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    format!("{digest:016x}")
}

impl RunReport {
    /// Adds the comparison with a reference that passes the gates as `reference_passes` (its
    /// race, [`race`](super::race)): its race time, the time ratio, its time at each of the run's
    /// passes; with `tracking`, also the position error to it at equal times over the flight.
    pub fn compare_with_reference(
        &mut self,
        reference: &Trajectory,
        reference_passes: &[GatePass],
        tracking: bool,
    ) {
        let reference_time_s = reference_passes.last().map_or(0.0, |p| p.time_s);
        self.reference_time_s = Some(reference_time_s);
        self.time_ratio = self.flight_time_s.map(|t| t / reference_time_s);
        // Both races pass the gates in the same order, so the i-th passes match.
        self.reference_pass_times_s = Some(
            reference_passes
                .iter()
                .take(self.passes.len())
                .map(|p| p.time_s)
                .collect(),
        );
        if !tracking || self.series.time_s.is_empty() {
            return;
        }
        let end = self.flight_time_s.unwrap_or(f64::INFINITY);
        let errors: Vec<f64> = self
            .series
            .time_s
            .iter()
            .zip(&self.series.position_m)
            .filter(|(t, _)| **t <= end)
            .map(|(&t, p)| position_of(&reference.state_at(t)).distance(DVec3::from_array(*p)))
            .collect();
        let n = errors.len().max(1) as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let mean_square = errors.iter().map(|e| e * e).sum::<f64>() / n;
        self.tracking_rmse_m = Some(mean_square.sqrt());
        self.tracking_rmse_std_m = Some((mean_square - mean * mean).max(0.0).sqrt());
    }

    /// Assembles the report at the end of a run.
    #[must_use]
    pub fn new(
        track: &Track,
        laps: u32,
        controller: &dyn Controller,
        referee: &Referee,
        series: Series,
        steps: &StepLog,
        sim_wall_s: f64,
    ) -> Self {
        let passes = referee.passes().to_vec();
        let per_lap = track.gates.len();
        let lap_ends: Vec<f64> = passes
            .chunks_exact(per_lap)
            .map(|lap| lap[per_lap - 1].time_s)
            .collect();
        let lap_times_s = lap_ends
            .iter()
            .scan(0.0, |prev, &end| {
                let lap = end - *prev;
                *prev = end;
                Some(lap)
            })
            .collect();
        let closest: Vec<f64> = passes.iter().map(|p| p.closest_m).collect();
        let fingerprint = fingerprint(&passes, &series);
        let finished = referee.finished();
        let crash = referee.crash();
        let iterations = steps.iterations.iter().map(|&i| i as f64);
        Self {
            track: track.name.clone(),
            objective: controller.objective().to_owned(),
            solver: controller.solver().to_owned(),
            backend: controller.backend().to_owned(),
            adapter: controller.adapter(),
            seed: 0,
            laps,
            laps_completed: lap_ends.len() as u32,
            finished,
            crashed: crash.is_some(),
            crash_reason: crash.map(|c| c.to_string()),
            end: if finished {
                "finished"
            } else if crash.is_some() {
                "crashed"
            } else {
                "timeout"
            }
            .to_owned(),
            error: None,
            gates_passed: passes.len(),
            gates_missed: referee.misses(),
            flight_time_s: if finished {
                passes.last().map(|p| p.time_s)
            } else {
                None
            },
            lap_times_s,
            waypoint_dist_mean_m: stats::mean(closest.iter().copied()),
            waypoint_dist_max_m: closest.iter().copied().reduce(f64::max),
            solve_ms_median: stats::median(series.solve_ms.iter().copied()).unwrap_or(0.0),
            solve_ms_p99: stats::percentile(series.solve_ms.iter().copied(), 0.99).unwrap_or(0.0),
            solver_status: steps
                .statuses
                .iter()
                .map(|(&status, &n)| (status.to_owned(), n))
                .collect(),
            solver_iterations_median: (!steps.statuses.is_empty())
                .then(|| stats::median(iterations).unwrap_or(0.0)),
            sim_wall_s,
            max_speed_m_s: series.speed_m_s.iter().copied().fold(0.0, f64::max),
            reference_time_s: None,
            time_ratio: None,
            reference_pass_times_s: None,
            tracking_rmse_m: None,
            tracking_rmse_std_m: None,
            passes,
            fingerprint,
            final_state: (0.0, [0.0; STATE_DIM]),
            series,
        }
    }

    /// A few human-readable lines.
    #[must_use]
    pub fn summary(&self) -> String {
        let opt =
            |v: Option<f64>, unit: &str| v.map_or("–".to_owned(), |v| format!("{v:.3} {unit}"));
        let laps: Vec<String> = self.lap_times_s.iter().map(|t| format!("{t:.2}")).collect();
        [
            format!(
                "{} · {} / {} ({}) · seed {}",
                self.track, self.objective, self.solver, self.backend, self.seed
            ),
            format!(
                "  {}: {}/{} laps, {} gates passed, {} missed{}",
                self.end,
                self.laps_completed,
                self.laps,
                self.gates_passed,
                self.gates_missed,
                self.crash_reason
                    .as_ref()
                    .or(self.error.as_ref())
                    .map_or(String::new(), |r| format!(" — {r}")),
            ),
            format!(
                "  flight time {} (laps {}), top speed {:.1} m/s",
                opt(self.flight_time_s, "s"),
                if laps.is_empty() {
                    "–".into()
                } else {
                    laps.join(" / ")
                },
                self.max_speed_m_s
            ),
            format!(
                "  waypoint distance mean {} max {}",
                opt(self.waypoint_dist_mean_m, "m"),
                opt(self.waypoint_dist_max_m, "m")
            ),
        ]
        .into_iter()
        .chain(self.reference_lines())
        .chain([format!(
            "  solve time median {:.2} ms, p99 {:.2} ms; simulated in {:.1} s wall",
            self.solve_ms_median, self.solve_ms_p99, self.sim_wall_s
        )])
        .collect::<Vec<_>>()
        .join("\n")
    }

    /// How much longer than the reference each leg took, s: leg `i` runs from pass `i − 1` (the
    /// start for the first) to pass `i`. Empty without a reference.
    #[must_use]
    pub fn leg_losses_s(&self) -> Vec<f64> {
        let run: Vec<f64> = self.passes.iter().map(|p| p.time_s).collect();
        leg_losses(
            &run,
            self.reference_pass_times_s.as_deref().unwrap_or_default(),
        )
    }

    /// The summary's comparison with the reference: its race time and the time ratio, and the
    /// legs (from the previous pass, or the start, to a gate) that lost the most time against it.
    fn reference_lines(&self) -> Vec<String> {
        const SHOWN: usize = 3;
        let Some(reference_time_s) = self.reference_time_s else {
            return Vec::new();
        };
        let mut losses: Vec<(usize, f64)> = self
            .leg_losses_s()
            .into_iter()
            .enumerate()
            // A leg that lost less than the printed 0.01 s is not worth naming.
            .filter(|&(_, loss)| loss >= 0.005)
            .collect();
        losses.sort_by(|a, b| b.1.total_cmp(&a.1));
        let legs: Vec<String> = losses
            .iter()
            .take(SHOWN)
            .map(|&(i, loss)| {
                let pass = &self.passes[i];
                format!("gate {} of lap {} (+{loss:.2} s)", pass.gate, pass.lap + 1)
            })
            .collect();
        let ratio = self
            .time_ratio
            .map_or("–".to_owned(), |r| format!("{r:.3}"));
        let mut lines = vec![format!(
            "  reference {reference_time_s:.3} s, time ratio {ratio}"
        )];
        if !legs.is_empty() {
            lines.push(format!(
                "  most time lost on the legs to {}",
                legs.join(", ")
            ));
        }
        lines
    }
}

/// How much longer than the reference each leg took, s: leg `i` runs from pass `i − 1` (the
/// start for the first) to pass `i`, and `run` and `reference` are the two races' pass times
/// (the shorter one sets how many legs compare).
fn leg_losses(run: &[f64], reference: &[f64]) -> Vec<f64> {
    let legs = |times: &[f64]| -> Vec<f64> {
        let starts = std::iter::once(0.0).chain(times.iter().copied());
        times
            .iter()
            .zip(starts)
            .map(|(end, start)| end - start)
            .collect()
    };
    legs(run)
        .iter()
        .zip(legs(reference))
        .map(|(flown, planned)| flown - planned)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pass(gate: usize, lap: u32, time_s: f64) -> GatePass {
        GatePass {
            gate,
            lap,
            time_s,
            offset_m: 0.0,
            closest_m: 0.0,
        }
    }

    #[test]
    fn each_leg_is_charged_what_it_lost_against_the_reference() {
        // The run loses 0.3 s on its second leg and wins 0.1 s back on its third; the
        // reference's fourth pass has no leg of the run to compare with.
        let losses = leg_losses(&[1.0, 2.3, 3.2], &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(losses.len(), 3);
        for (got, want) in losses.iter().zip([0.0, 0.3, -0.1]) {
            assert!((got - want).abs() < 1e-12, "{losses:?}");
        }
    }

    #[test]
    fn the_summary_names_the_legs_that_lost_the_most_against_the_reference() {
        let reference = Trajectory::builtin("circle").unwrap();
        let planned = [
            pass(0, 0, 1.0),
            pass(1, 0, 2.0),
            pass(0, 1, 3.0),
            pass(1, 1, 4.0),
        ];
        let flown = vec![
            pass(0, 0, 1.1),
            pass(1, 0, 2.6),
            pass(0, 1, 3.5),
            pass(1, 1, 4.4),
        ];
        let mut report = RunReport {
            passes: flown.clone(),
            flight_time_s: Some(4.4),
            ..RunReport::default()
        };
        report.compare_with_reference(&reference, &planned, false);
        assert_eq!(
            report.reference_pass_times_s.as_deref(),
            Some(&[1.0, 2.0, 3.0, 4.0][..])
        );
        assert!(
            report.summary().contains(
                "  reference 4.000 s, time ratio 1.100\n  most time lost on the legs to gate 1 of lap 1 \
                 (+0.50 s), gate 0 of lap 1 (+0.10 s)\n"
            ),
            "{}",
            report.summary()
        );
        // A run that did not finish compares the legs it flew, and has no time ratio.
        let mut unfinished = RunReport {
            passes: flown[..2].to_vec(),
            ..RunReport::default()
        };
        unfinished.compare_with_reference(&reference, &planned, false);
        assert_eq!(
            unfinished.reference_pass_times_s.clone().unwrap(),
            [1.0, 2.0]
        );
        assert!(
            unfinished.summary().contains(
                "time ratio –\n  most time lost on the legs to gate 1 of lap 1 (+0.50 s), gate 0"
            ),
            "{}",
            unfinished.summary()
        );
    }
}
