//! `sweep`: the same races flown at several values of `fly`'s flags (every combination × track ×
//! seed), one row per setting and track.

use std::path::PathBuf;

use clap::Args;

use super::CliError;
use super::args::BatchAxes;
use super::batch::{
    FlyCommand, batch_fly, batch_tracks, flag_names, fly_all, for_track, refuse_own_flags,
};
use super::output::{print_result, write_output};
use crate::sweep::{self, SweepRun, Vary};
use crate::track::Track;

#[derive(Args, Debug)]
pub(super) struct SweepArgs {
    /// A flag of `fly` and the values to fly it at, `NAME=V1,V2,…` (e.g. `mu=5,8,12`); repeat it
    /// to fly every combination. Without it the sweep flies `fly`'s defaults (and the flags after
    /// `--`) over the tracks and seeds.
    #[arg(long, value_name = "NAME=V1,V2,…")]
    pub vary: Vec<Vary>,
    #[command(flatten)]
    pub axes: BatchAxes,
    /// Also write the table (`sweep.md`, `sweep.csv`) and every run (`results.json`) here.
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

/// Flies every setting of the swept flags × track × seed and prints one row per setting and
/// track (with `--out`, also writes the table and every run). A run that cannot fly ends the
/// sweep with its error after the table of the runs before it.
pub(super) fn sweep(args: &SweepArgs) -> Result<(), CliError> {
    let (settings, commands): (Vec<String>, Vec<FlyCommand>) =
        sweep_commands(args)?.into_iter().unzip();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| CliError::BadInput(format!("--out {}: {e}", dir.display())))?;
    }
    let flown = fly_all(&commands, args.quiet)?;
    let runs: Vec<SweepRun> = flown
        .runs
        .into_iter()
        .zip(settings)
        .map(|(run, setting)| SweepRun {
            setting,
            command: run.command,
            settings: run.settings,
            report: run.report,
        })
        .collect();
    let rows = sweep::summarise(&runs);
    let table = sweep::markdown(&rows);
    // Printed before the files are written: a full disk at the end of a long sweep does not
    // take the table with it.
    print_result(args.json, &serde_json::json!({ "rows": rows }), || {
        table.clone()
    })?;
    if let Some(dir) = &args.out {
        let results = serde_json::to_vec(&runs).map_err(CliError::failed)?;
        write_output(dir, "results.json", &results)?;
        write_output(dir, "sweep.md", table.as_bytes())?;
        write_output(dir, "sweep.csv", sweep::csv(&rows).as_bytes())?;
    }
    flown.ended
}
