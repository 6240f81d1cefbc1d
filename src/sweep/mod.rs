//! Parameter sweeps: the same flights at several values of `fly`'s flags, summarised per setting
//! and track (`mppi-racing sweep`). Tuning a controller means comparing settings over seeds and
//! tracks at once; a sweep flies every combination and reports each one's spread (finished runs,
//! time ratio, waypoint distance, tracking RMSE, step time) in one table. A sweep too large for
//! one machine is flown in slices and joined again ([`shard`]).

pub mod shard;

use std::fmt::Write as _;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::sim::RunReport;
use crate::stats::{Spread, mean};

/// One swept flag of `fly` and its values, written `NAME=V1,V2,…` on the command line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Vary {
    /// The long flag without its dashes, e.g. `mu` for `--mu`.
    pub flag: String,
    /// Its values, in the order given.
    pub values: Vec<String>,
}

impl FromStr for Vary {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (flag, values) = s.split_once('=').ok_or_else(|| {
            format!("expected NAME=V1,V2,… (a flag of `fly` and its values), got '{s}'")
        })?;
        let flag = flag.trim().trim_start_matches("--");
        if flag.is_empty() || !flag.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
            return Err(format!("'{flag}' is not the name of a flag of `fly`"));
        }
        let values: Vec<String> = values.split(',').map(|v| v.trim().to_owned()).collect();
        if values.iter().any(String::is_empty) {
            return Err(format!("--{flag}: an empty value in '{s}'"));
        }
        if let Some(v) = first_repeat(&values) {
            return Err(format!("--{flag}: {v} is given twice"));
        }
        Ok(Self {
            flag: flag.to_owned(),
            values,
        })
    }
}

/// The first item of `items` that an earlier one equals (a repeated value, seed or track would
/// fly the same runs twice and merge their rows).
pub fn first_repeat<T: PartialEq>(items: &[T]) -> Option<&T> {
    items
        .iter()
        .enumerate()
        .find_map(|(i, v)| items[..i].contains(v).then_some(v))
}

/// A setting: one value for each swept flag, as `(flag, value)`.
pub type Setting = Vec<(String, String)>;

/// Every combination of the swept values, the first flag varying slowest (no flag: the one
/// empty setting, the defaults).
#[must_use]
pub fn settings(varies: &[Vary]) -> Vec<Setting> {
    varies.iter().fold(vec![Vec::new()], |combinations, vary| {
        combinations
            .iter()
            .flat_map(|prefix| {
                vary.values.iter().map(move |value| {
                    let mut setting = prefix.clone();
                    setting.push((vary.flag.clone(), value.clone()));
                    setting
                })
            })
            .collect()
    })
}

/// A setting as its table label, e.g. `mu=5 lambda=1` (`defaults` for the empty one).
#[must_use]
pub fn label(setting: &[(String, String)]) -> String {
    if setting.is_empty() {
        return "defaults".to_owned();
    }
    let pairs: Vec<String> = setting.iter().map(|(f, v)| format!("{f}={v}")).collect();
    pairs.join(" ")
}

/// The flags that put `setting` on a `fly` command line, each `--flag=value` (one word, so a
/// value that begins with `-` is not read as a flag).
#[must_use]
pub fn flags(setting: &[(String, String)]) -> Vec<String> {
    setting.iter().map(|(f, v)| format!("--{f}={v}")).collect()
}

/// One flight of a sweep.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SweepRun {
    /// Its place in the sweep's run list (the plan: every setting × track × seed, in order).
    pub index: usize,
    /// The setting's label ([`label`]).
    pub setting: String,
    /// `mppi-racing fly …`, the command that reproduces the run.
    pub command: String,
    /// Every knob it flew, as a settings file holds them (`setup::knobs::Knobs`): `fly --config`
    /// reads them back from this file.
    pub settings: serde_json::Value,
    /// The plant it flew (`setup::knobs::PlantKnobs`; `fly --plant` reads it back).
    #[serde(default)]
    pub plant: serde_json::Value,
    /// What it measured.
    pub report: RunReport,
}

/// One setting on one track, over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    /// The setting's label.
    pub setting: String,
    /// Track name.
    pub track: String,
    /// Runs flown.
    pub runs: usize,
    /// Runs that passed every gate of every lap.
    pub finished: usize,
    /// Runs that crashed.
    pub crashed: usize,
    /// Misses (target planes crossed beside the opening) over all runs.
    pub gates_missed: usize,
    /// Flight time over the reference's race time, finished runs.
    pub time_ratio: Option<Spread>,
    /// Flight time, s, finished runs.
    pub flight_time_s: Option<Spread>,
    /// Mean over the runs of their mean waypoint distance, m.
    pub waypoint_dist_mean_m: Option<f64>,
    /// Largest waypoint distance of any run, m.
    pub waypoint_dist_max_m: Option<f64>,
    /// Tracking RMSE to the reference, m, finished runs (tracking only).
    pub tracking_rmse_m: Option<Spread>,
    /// Median over the runs of their median control-step time, ms.
    pub solve_ms_median: Option<f64>,
    /// The leg that lost the most time to the reference, in the median over the finished runs.
    pub worst_leg: Option<WorstLeg>,
}

/// A leg of the race (from the previous gate pass, or the start, to a gate) and the time it
/// lost to the reference.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct WorstLeg {
    /// The gate the leg ends at.
    pub gate: usize,
    /// Its lap (0-based).
    pub lap: u32,
    /// The median over the runs of the time it lost, s.
    pub loss_s: f64,
}

impl WorstLeg {
    /// The leg with the largest median loss over `reports` (finished runs of one race, compared
    /// with one reference); `None` without a reference or a run.
    fn of<'a>(reports: impl Iterator<Item = &'a RunReport>) -> Option<Self> {
        let reports: Vec<&RunReport> = reports.collect();
        let losses: Vec<Vec<f64>> = reports.iter().map(|r| r.leg_losses_s()).collect();
        let legs = losses.iter().map(Vec::len).min()?;
        (0..legs)
            .filter_map(|i| {
                let median = Spread::of(losses.iter().map(|l| l[i]))?.median;
                let pass = &reports[0].passes[i];
                Some(Self {
                    gate: pass.gate,
                    lap: pass.lap,
                    loss_s: median,
                })
            })
            .max_by(|a, b| a.loss_s.total_cmp(&b.loss_s))
    }
}

/// The rows of `runs`, one per setting and track, in the order they first appear.
#[must_use]
pub fn summarise(runs: &[SweepRun]) -> Vec<SweepRow> {
    let mut keys: Vec<(&str, &str)> = Vec::new();
    for run in runs {
        let key = (run.setting.as_str(), run.report.track.as_str());
        if !keys.contains(&key) {
            keys.push(key);
        }
    }
    keys.into_iter()
        .map(|(setting, track)| {
            let reports: Vec<&RunReport> = runs
                .iter()
                .filter(|r| r.setting == setting && r.report.track == track)
                .map(|r| &r.report)
                .collect();
            let finished = || reports.iter().filter(|r| r.finished);
            SweepRow {
                setting: setting.to_owned(),
                track: track.to_owned(),
                runs: reports.len(),
                finished: finished().count(),
                crashed: reports.iter().filter(|r| r.crashed).count(),
                gates_missed: reports.iter().map(|r| r.gates_missed).sum(),
                time_ratio: Spread::of(finished().filter_map(|r| r.time_ratio)),
                flight_time_s: Spread::of(finished().filter_map(|r| r.flight_time_s)),
                waypoint_dist_mean_m: mean(reports.iter().filter_map(|r| r.waypoint_dist_mean_m)),
                waypoint_dist_max_m: reports
                    .iter()
                    .filter_map(|r| r.waypoint_dist_max_m)
                    .reduce(f64::max),
                tracking_rmse_m: Spread::of(finished().filter_map(|r| r.tracking_rmse_m)),
                solve_ms_median: Spread::of(reports.iter().map(|r| r.solve_ms_median))
                    .map(|s| s.median),
                worst_leg: WorstLeg::of(finished().copied()),
            }
        })
        .collect()
}

/// A spread as `median (min–max)`, one value when they agree to the digits shown, `–` without
/// any.
fn spread_cell(s: Option<Spread>, decimals: usize) -> String {
    let Some(s) = s else {
        return "–".to_owned();
    };
    let [median, min, max] = [s.median, s.min, s.max].map(|v| format!("{v:.decimals$}"));
    if min == max {
        median
    } else {
        format!("{median} ({min}–{max})")
    }
}

fn value_cell(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.decimals$}"))
}

/// The rows as a Markdown table.
#[must_use]
pub fn markdown(rows: &[SweepRow]) -> String {
    let mut md = String::from(
        "| setting | track | finished | time ratio | flight time (s) | waypoint mean / max (m) \
         | tracking RMSE (m) | missed | crashed | step median (ms) | worst leg (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    // A `|` in a setting or a track name would end its cell.
    let cell = |text: &str| text.replace('|', "\\|");
    for r in rows {
        let _ = writeln!(
            md,
            "| {} | {} | {}/{} | {} | {} | {} / {} | {} | {} | {} | {} | {} |",
            cell(&r.setting),
            cell(&r.track),
            r.finished,
            r.runs,
            spread_cell(r.time_ratio, 3),
            spread_cell(r.flight_time_s, 2),
            value_cell(r.waypoint_dist_mean_m, 3),
            value_cell(r.waypoint_dist_max_m, 3),
            spread_cell(r.tracking_rmse_m, 3),
            r.gates_missed,
            r.crashed,
            value_cell(r.solve_ms_median, 2),
            r.worst_leg.map_or("–".to_owned(), |w| format!(
                "to gate {}, lap {}: {:+.2}",
                w.gate,
                w.lap + 1,
                w.loss_s
            )),
        );
    }
    md
}

/// The rows as CSV (empty fields where a value is missing).
#[must_use]
pub fn csv(rows: &[SweepRow]) -> String {
    let mut csv = String::from(
        "setting,track,runs,finished,crashed,gates_missed,\
         time_ratio_min,time_ratio_median,time_ratio_max,\
         flight_time_min_s,flight_time_median_s,flight_time_max_s,\
         waypoint_dist_mean_m,waypoint_dist_max_m,\
         tracking_rmse_min_m,tracking_rmse_median_m,tracking_rmse_max_m,solve_ms_median,\
         worst_leg_gate,worst_leg_lap,worst_leg_loss_s\n",
    );
    let value = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    let spread = |s: Option<Spread>| {
        [s.map(|s| s.min), s.map(|s| s.median), s.map(|s| s.max)]
            .map(value)
            .join(",")
    };
    for r in rows {
        let _ = writeln!(
            csv,
            "\"{}\",\"{}\",{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.setting.replace('"', "\"\""),
            r.track.replace('"', "\"\""),
            r.runs,
            r.finished,
            r.crashed,
            r.gates_missed,
            spread(r.time_ratio),
            spread(r.flight_time_s),
            value(r.waypoint_dist_mean_m),
            value(r.waypoint_dist_max_m),
            spread(r.tracking_rmse_m),
            value(r.solve_ms_median),
            r.worst_leg.map(|w| w.gate.to_string()).unwrap_or_default(),
            r.worst_leg.map(|w| w.lap.to_string()).unwrap_or_default(),
            value(r.worst_leg.map(|w| w.loss_s)),
        );
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vary_names_a_flag_and_its_values() {
        let v: Vary = "mu=5, 8,12".parse().unwrap();
        assert_eq!(v.flag, "mu");
        assert_eq!(v.values, ["5", "8", "12"]);
        assert_eq!("--q-near=0".parse::<Vary>().unwrap().flag, "q-near");
        for bad in ["mu", "=5", "mu=", "mu=5,,8", "m u=1", "mu=5,8,5"] {
            assert!(bad.parse::<Vary>().is_err(), "{bad} was accepted");
        }
    }

    #[test]
    fn settings_are_every_combination_first_flag_slowest() {
        let varies = ["mu=5,8".parse().unwrap(), "lambda=1,3,10".parse().unwrap()];
        let all = settings(&varies);
        let labels: Vec<String> = all.iter().map(|s| label(s)).collect();
        assert_eq!(
            labels,
            [
                "mu=5 lambda=1",
                "mu=5 lambda=3",
                "mu=5 lambda=10",
                "mu=8 lambda=1",
                "mu=8 lambda=3",
                "mu=8 lambda=10"
            ]
        );
        assert_eq!(flags(&all[4]), ["--mu=8", "--lambda=3"]);
        assert_eq!(settings(&[]), [Vec::<(String, String)>::new()]);
        assert_eq!(label(&[]), "defaults");
    }

    /// A run on `track` (its time ratio set even when it did not finish, which a real report
    /// never has, to show that the summary leaves it out).
    fn report(track: &str, finished: bool, ratio: f64, solve_ms: f64) -> RunReport {
        RunReport {
            track: track.to_owned(),
            finished,
            crashed: !finished,
            time_ratio: Some(ratio),
            flight_time_s: finished.then_some(ratio * 10.0),
            waypoint_dist_mean_m: Some(0.2 + ratio / 10.0),
            waypoint_dist_max_m: Some(ratio / 2.0),
            solve_ms_median: solve_ms,
            ..RunReport::default()
        }
    }

    #[test]
    fn a_row_spreads_over_the_finished_runs_of_one_setting_and_track() {
        let run = |setting: &str, report| SweepRun {
            index: 0,
            setting: setting.to_owned(),
            command: String::new(),
            settings: serde_json::Value::Null,
            plant: serde_json::Value::Null,
            report,
        };
        let runs = [
            run("mu=5", report("circle", true, 1.10, 3.0)),
            run("mu=5", report("circle", true, 1.04, 4.0)),
            run("mu=5", report("circle", false, 2.00, 5.0)),
            run("mu=5", report("split_s", true, 1.30, 6.0)),
            run("mu=8", report("circle", true, 1.02, 2.0)),
            run("name=a|b", report("circle", true, 1.02, 2.0)),
        ];
        let rows = summarise(&runs);
        let keys: Vec<(&str, &str)> = rows
            .iter()
            .map(|r| (r.setting.as_str(), r.track.as_str()))
            .collect();
        assert_eq!(
            keys,
            [
                ("mu=5", "circle"),
                ("mu=5", "split_s"),
                ("mu=8", "circle"),
                ("name=a|b", "circle")
            ]
        );
        let circle = &rows[0];
        assert_eq!((circle.runs, circle.finished, circle.crashed), (3, 2, 1));
        // The run that did not finish counts for the waypoints and step times, not for the ratio.
        let ratio = circle.time_ratio.unwrap();
        assert_eq!((ratio.min, ratio.max), (1.04, 1.10));
        assert!((ratio.median - 1.07).abs() < 1e-12);
        assert_eq!(circle.waypoint_dist_max_m, Some(1.0));
        assert_eq!(circle.solve_ms_median, Some(4.0));
        assert!(circle.tracking_rmse_m.is_none());
        let md = markdown(&rows);
        assert!(
            md.contains("| mu=5 | circle | 2/3 | 1.070 (1.040–1.100) |"),
            "{md}"
        );
        assert!(md.contains("| mu=8 | circle | 1/1 | 1.020 |"), "{md}");
        assert!(md.contains("| name=a\\|b | circle |"), "{md}");
        let csv = csv(&rows);
        assert_eq!(csv.lines().count(), 5);
        assert!(csv.contains("\"mu=5\",\"circle\",3,2,1,0,1.040000,1.070000,1.100000"));
        // Without a reference no leg is the worst.
        assert!(rows.iter().all(|r| r.worst_leg.is_none()));
        assert!(md.contains("| 4.00 | – |"), "{md}");
    }

    #[test]
    fn the_worst_leg_is_the_one_with_the_largest_median_loss() {
        use crate::sim::GatePass;
        // Two gates, one lap; the reference passes them at 1 and 2 s.
        let flown = |times: [f64; 2]| {
            let passes = times
                .iter()
                .enumerate()
                .map(|(gate, &time_s)| GatePass {
                    gate,
                    lap: 0,
                    time_s,
                    offset_m: 0.0,
                    closest_m: 0.0,
                })
                .collect();
            SweepRun {
                index: 0,
                setting: "s".into(),
                command: String::new(),
                settings: serde_json::Value::Null,
                plant: serde_json::Value::Null,
                report: RunReport {
                    track: "t".into(),
                    finished: true,
                    passes,
                    reference_pass_times_s: Some(vec![1.0, 2.0]),
                    ..RunReport::default()
                },
            }
        };
        // One run loses 0.5 s on its first leg, the other two on their second: the second leg's
        // median loss (0.2 s) is the larger one.
        let runs = [flown([1.5, 2.5]), flown([1.0, 2.2]), flown([1.0, 2.3])];
        let worst = summarise(&runs)[0].worst_leg.unwrap();
        assert_eq!((worst.gate, worst.lap), (1, 0));
        assert!((worst.loss_s - 0.2).abs() < 1e-12, "{worst:?}");
        let rows = summarise(&runs);
        assert!(markdown(&rows).contains("| to gate 1, lap 1: +0.20 |"));
        assert!(
            csv(&rows)
                .lines()
                .nth(1)
                .unwrap()
                .ends_with(",1,0,0.200000")
        );
    }
}
