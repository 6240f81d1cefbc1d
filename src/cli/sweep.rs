//! `sweep`: the same races flown at several values of `fly`'s flags (every combination × track ×
//! seed), one row per setting and track.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};

use super::CliError;
use super::args::{BatchAxes, positive_usize};
use super::batch::{
    FlyCommand, batch_fly, batch_tracks, flag_names, fly_all, for_track, refuse_own_flags,
};
use super::output::{print_result, write_output};
use crate::sweep::shard::{self, PlannedRun, Shard, SweepPlan};
use crate::sweep::{self, SweepRun, Vary};
use crate::track::Track;

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub(super) struct SweepArgs {
    #[command(subcommand)]
    pub merge: Option<SweepCommand>,
    /// A flag of `fly` and the values to fly it at, `NAME=V1,V2,…` (e.g. `mu=5,8,12`); repeat it
    /// to fly every combination. Without it the sweep flies `fly`'s defaults (and the flags after
    /// `--`) over the tracks and seeds.
    #[arg(long, value_name = "NAME=V1,V2,…")]
    pub vary: Vec<Vary>,
    #[command(flatten)]
    pub axes: BatchAxes,
    /// A settings file every run flies (`fly --config`); the swept values and the flags after
    /// `--` override its keys.
    #[arg(long, value_name = "FILE.ron")]
    pub config: Option<PathBuf>,
    /// Fly only the K-th of N slices of the run list (runs K, K + N, K + 2N, …): one per machine
    /// of a cluster, each with its own --out; `sweep merge` joins their directories.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// Runs flown at once, each on its share of the cores (the rows are the same as with 1).
    #[arg(long, default_value_t = 1, value_parser = positive_usize, allow_negative_numbers = true)]
    pub jobs: usize,
    /// Also write the table (`sweep.md`, `sweep.csv`), every run (`results.json`) and the plan
    /// (`plan.json`: every run of the sweep and the slice flown) here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the rows as one JSON object instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// `fly` flags every run shares, after `--` (e.g. `-- --objective tracking --backend cpu`);
    /// `{track}` in them, or in a swept value, stands for each run's track name.
    #[arg(last = true, value_name = "FLY FLAGS")]
    pub fly: Vec<String>,
}

#[derive(Subcommand, Debug)]
pub(super) enum SweepCommand {
    /// Join the --out directories of a sweep's shards (`sweep --shard K/N`) into the table, CSV
    /// and JSON that one machine flying the whole sweep would have written.
    Merge(MergeArgs),
}

#[derive(Args, Debug)]
pub(super) struct MergeArgs {
    /// The shards' --out directories (each holds `plan.json` and `results.json`).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Write the merged table, runs and plan here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the rows as one JSON object instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
}

/// The runs of a sweep, each its setting's label and its `fly` command line, checked (parsed,
/// and its track, reference and controller built on the CPU backend) before any flies: bad
/// input stops the sweep at once, not half-way. `--backend auto` is settled once and written
/// into each command, so the command reproduces the run.
pub(super) fn sweep_commands(args: &SweepArgs) -> Result<Vec<(String, FlyCommand)>, CliError> {
    let tracks = check_sweep_axes(args)?;
    let mut settled = None;
    let mut runs = Vec::new();
    for setting in sweep::settings(&args.vary) {
        for (entry, track) in args.axes.tracks.iter().zip(&tracks) {
            for seed in &args.axes.seeds {
                let mut argv: Vec<String> = ["fly", "--track", entry, "--seed", &seed.to_string()]
                    .map(str::to_owned)
                    .into();
                if let Some(config) = &args.config {
                    argv.extend(["--config".to_owned(), config.display().to_string()]);
                }
                argv.extend(for_track(&sweep::flags(&setting), &track.name));
                argv.extend(for_track(&args.fly, &track.name));
                let command = batch_fly("sweep", argv, &mut settled)?;
                runs.push((sweep::label(&setting), command));
            }
        }
    }
    Ok(runs)
}

/// The tracks of a sweep, loaded, after refusing empty or repeated tracks or seeds, and flags
/// that set a run's track or seed itself.
fn check_sweep_axes(args: &SweepArgs) -> Result<Vec<Track>, CliError> {
    let tracks = batch_tracks(&args.axes.tracks, &args.axes.seeds)?;
    refuse_own_flags(
        "sweep",
        args.vary
            .iter()
            .map(|v| v.flag.as_str())
            .chain(flag_names(&args.fly)),
        &["track", "seed", "json", "quiet"],
        "the sweep sets each run's track and seed and writes its own output; give them as its \
         --tracks and --seeds, and its --json and --quiet for the table as JSON and no \
         progress bar",
    )?;
    Ok(tracks)
}

/// Flies every setting of the swept flags × track × seed (or the slice `--shard` names) and
/// prints one row per setting and track (with `--out`, also writes the table, every run and the
/// plan). A run that cannot fly ends the sweep with its error after the table of the runs before
/// it. With `merge`, joins shards instead.
pub(super) fn sweep(args: &SweepArgs) -> Result<(), CliError> {
    if let Some(SweepCommand::Merge(merge)) = &args.merge {
        return merge_shards(merge);
    }
    let planned = sweep_commands(args)?;
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let plan = SweepPlan {
        shard,
        runs: planned
            .iter()
            .map(|(setting, (command, _))| PlannedRun {
                setting: setting.clone(),
                command: command.clone(),
            })
            .collect(),
    };
    let (indices, commands): (Vec<usize>, Vec<FlyCommand>) = planned
        .into_iter()
        .enumerate()
        .filter(|(i, _)| shard.contains(*i))
        .map(|(i, (_, command))| (i, command))
        .unzip();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| CliError::BadInput(format!("--out {}: {e}", dir.display())))?;
    }
    let flown = fly_all(&commands, args.quiet, args.jobs)?;
    let runs: Vec<SweepRun> = flown
        .runs
        .into_iter()
        .map(|run| {
            let index = indices[run.index];
            SweepRun {
                index,
                setting: plan.runs[index].setting.clone(),
                command: run.command,
                settings: run.settings,
                plant: run.plant,
                report: run.report,
            }
        })
        .collect();
    report_sweep(&plan, &runs, args.json, args.out.as_deref())?;
    flown.ended
}

/// `sweep merge`: the shards' directories read, checked to cover one plan exactly once, and
/// joined as the whole sweep's table (and files, with `--out`).
fn merge_shards(args: &MergeArgs) -> Result<(), CliError> {
    let mut parts = Vec::new();
    for dir in &args.dirs {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read(&path)
                .map_err(|e| CliError::BadInput(format!("{}: {e}", path.display())))
                .map(|bytes| (path, bytes))
        };
        let parse_err = |path: &Path, e: serde_json::Error| {
            CliError::BadInput(format!("{}: {e}", path.display()))
        };
        let (path, bytes) = read("plan.json")?;
        let plan: SweepPlan = serde_json::from_slice(&bytes).map_err(|e| parse_err(&path, e))?;
        let (path, bytes) = read("results.json")?;
        let runs: Vec<SweepRun> =
            serde_json::from_slice(&bytes).map_err(|e| parse_err(&path, e))?;
        parts.push((dir.display().to_string(), plan, runs));
    }
    let plan = SweepPlan {
        shard: Shard::WHOLE,
        runs: parts[0].1.runs.clone(),
    };
    let runs = shard::merge(parts).map_err(|e| CliError::BadInput(format!("sweep merge: {e}")))?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| CliError::BadInput(format!("--out {}: {e}", dir.display())))?;
    }
    report_sweep(&plan, &runs, args.json, args.out.as_deref())
}

/// Prints the rows of `runs` (a sweep, or its shard, of `plan`) and, with `out`, writes the
/// table, the CSV, the runs and the plan there.
fn report_sweep(
    plan: &SweepPlan,
    runs: &[SweepRun],
    json: bool,
    out: Option<&Path>,
) -> Result<(), CliError> {
    let rows = sweep::summarise(runs);
    let table = sweep::markdown(&rows);
    // Printed before the files are written: a full disk at the end of a long sweep does not
    // take the table with it.
    print_result(json, &serde_json::json!({ "rows": rows }), || table.clone())?;
    if let Some(dir) = out {
        let results = serde_json::to_vec(&runs).map_err(CliError::failed)?;
        write_output(dir, "results.json", &results)?;
        write_output(dir, "sweep.md", table.as_bytes())?;
        write_output(dir, "sweep.csv", sweep::csv(&rows).as_bytes())?;
        let plan = serde_json::to_vec_pretty(plan).map_err(CliError::failed)?;
        write_output(dir, "plan.json", &plan)?;
    }
    Ok(())
}
