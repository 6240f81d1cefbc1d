//! A sweep split across machines: `sweep --shard K/N` flies every N-th run of the sweep's run
//! list, starting at the K-th, and writes the plan it belongs to; `sweep merge` checks that the
//! shards cover one plan exactly once and joins their runs back in plan order, so the table, the
//! CSV and the JSON are those one machine would have written. Round-robin slices keep the shards
//! balanced: consecutive runs are the seeds of one track and setting, which take alike times.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::SweepRun;

/// The `K`-th of `N` slices of a run list (`K/N` on the command line, `K` from 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Shard {
    /// `K − 1`.
    index: usize,
    /// `N`.
    count: usize,
}

impl Shard {
    /// The whole run list: `1/1`.
    pub const WHOLE: Self = Self { index: 0, count: 1 };

    /// Whether run `i` (0-based, in plan order) is in this slice.
    #[must_use]
    pub fn contains(self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("expected K/N with 1 ≤ K ≤ N (e.g. 2/8), got '{s}'");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if k == 0 || k > n {
            return Err(bad());
        }
        Ok(Self {
            index: k - 1,
            count: n,
        })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index + 1, self.count)
    }
}

impl TryFrom<String> for Shard {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<Shard> for String {
    fn from(shard: Shard) -> Self {
        shard.to_string()
    }
}

/// A run of the plan: its setting's label and the command that flies it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlannedRun {
    /// The setting's label.
    pub setting: String,
    /// `mppi-racing fly …`.
    pub command: String,
}

/// What a sweep's `--out` directory holds beside its runs (`plan.json`): every run of the whole
/// sweep, in order, and which slice of them this directory flew.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepPlan {
    /// The slice flown.
    pub shard: Shard,
    /// Every run of the sweep, in plan order (`SweepRun::index` counts in it).
    pub runs: Vec<PlannedRun>,
}

/// The shards' plans and runs (`parts`, one per directory, named by `names`) joined into the
/// whole sweep's runs, in plan order.
///
/// # Errors
/// The shards belong to different sweeps, a run is in two of them, a run that a shard holds is
/// not the plan's, or runs are missing (named by their commands).
pub fn merge(parts: Vec<(String, SweepPlan, Vec<SweepRun>)>) -> Result<Vec<SweepRun>, String> {
    let Some((first_name, first_plan, _)) = parts.first() else {
        return Err("no shard to merge".to_owned());
    };
    let (first_name, plan) = (first_name.clone(), first_plan.runs.clone());
    let mut slots: Vec<Option<(String, SweepRun)>> = vec![None; plan.len()];
    for (name, part, runs) in parts {
        if part.runs != plan {
            return Err(format!(
                "{name} belongs to another sweep than {first_name} (their plans differ)"
            ));
        }
        for run in runs {
            let planned = plan.get(run.index).ok_or_else(|| {
                format!(
                    "{name}: run {} is not in the plan's {} runs",
                    run.index,
                    plan.len()
                )
            })?;
            if planned.command != run.command || planned.setting != run.setting {
                return Err(format!(
                    "{name}: run {} is `{}`, the plan's is `{}`",
                    run.index, run.command, planned.command
                ));
            }
            if let Some((other, _)) = &slots[run.index] {
                return Err(format!(
                    "run {} (`{}`) is in both {other} and {name}",
                    run.index, run.command
                ));
            }
            let index = run.index;
            slots[index] = Some((name.clone(), run));
        }
    }
    let missing: Vec<&str> = slots
        .iter()
        .zip(&plan)
        .filter(|(slot, _)| slot.is_none())
        .map(|(_, p)| p.command.as_str())
        .collect();
    if let Some(first) = missing.first() {
        return Err(format!(
            "{} of the plan's {} runs are in no shard (a shard not given, or one stopped \
             early), first `{first}`",
            missing.len(),
            plan.len()
        ));
    }
    Ok(slots.into_iter().flatten().map(|(_, run)| run).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::RunReport;

    fn plan(n: usize, shard: Shard) -> SweepPlan {
        SweepPlan {
            shard,
            runs: (0..n)
                .map(|i| PlannedRun {
                    setting: "defaults".into(),
                    command: format!("mppi-racing fly --seed {i}"),
                })
                .collect(),
        }
    }

    fn runs_of(plan: &SweepPlan) -> Vec<SweepRun> {
        (0..plan.runs.len())
            .filter(|&i| plan.shard.contains(i))
            .map(|i| SweepRun {
                index: i,
                setting: plan.runs[i].setting.clone(),
                command: plan.runs[i].command.clone(),
                settings: serde_json::Value::Null,
                plant: serde_json::Value::Null,
                report: RunReport {
                    seed: i as u64,
                    ..RunReport::default()
                },
            })
            .collect()
    }

    #[test]
    fn a_shard_reads_as_k_of_n_and_slices_round_robin() {
        let shard: Shard = "2/3".parse().unwrap();
        assert_eq!(shard.to_string(), "2/3");
        let slice: Vec<usize> = (0..7).filter(|&i| shard.contains(i)).collect();
        assert_eq!(slice, [1, 4]);
        for bad in ["0/3", "4/3", "3", "a/b", "1/0"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }

    #[test]
    fn shards_merge_back_into_plan_order_and_every_gap_or_overlap_is_refused() {
        let shards: Vec<_> = (1..=3)
            .map(|k| {
                let p = plan(7, format!("{k}/3").parse().unwrap());
                let runs = runs_of(&p);
                (format!("shard{k}"), p, runs)
            })
            .collect();
        let merged = merge(shards.clone()).unwrap();
        let seeds: Vec<u64> = merged.iter().map(|r| r.report.seed).collect();
        assert_eq!(seeds, [0, 1, 2, 3, 4, 5, 6]);
        let e = merge(shards[..2].to_vec()).unwrap_err();
        assert!(e.contains("2 of the plan's 7 runs are in no shard"), "{e}");
        let mut twice = shards.clone();
        twice.push(shards[0].clone());
        let e = merge(twice).unwrap_err();
        assert!(e.contains("is in both shard1 and shard1"), "{e}");
        let mut other = shards;
        other[1].1 = plan(8, other[1].1.shard);
        let e = merge(other).unwrap_err();
        assert!(e.contains("belongs to another sweep"), "{e}");
    }
}
