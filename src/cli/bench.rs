//! `bench`: the paper's comparison — every track × (solver, objective) × seed flown with `fly`'s
//! defaults — written as Table II, Table III, Fig. 5 and every run.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use super::CliError;
use super::args::{BatchAxes, backend_flag, cpu_name};
use super::batch::{
    batch_fly, batch_tracks, flag_names, fly_all, for_track, refuse_own_flags, without_flags,
};
use super::fly::MPPI_ONLY;
use super::output::write_output;
use crate::mppi::BackendChoice;
use crate::paper;
use crate::reference::Trajectory;
use crate::setup::knobs::{KnobFile, Knobs};
use crate::setup::shell_words;

#[derive(Args, Debug)]
pub(super) struct BenchArgs {
    #[command(flatten)]
    pub axes: BatchAxes,
    /// Directory for the tables, the figure and `results.json` (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// A settings file (`fly --config`) for the runs of the controller it tunes: those of its
    /// `objective` and `solver` keys, or every run when it names neither; the bench's own
    /// solver, objective, track and seed win over the file.
    #[arg(long, value_name = "FILE.ron")]
    pub config: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// `fly` flags every run shares, after `--` (e.g. `-- --thrust-max 10`); `{track}` in them
    /// stands for each run's track name (`--reference refs/{track}.csv`). The bench sets each
    /// run's track, seed, solver, objective and backend itself; the OCP runs are not given the
    /// flags only MPPI reads.
    #[arg(last = true, value_name = "FLY FLAGS")]
    pub fly: Vec<String>,
}

/// Flies every track × (solver, objective) × seed with `fly`'s defaults and the shared flags
/// after `--`, then writes the
/// paper's tables and figure. Each run is the `fly` command recorded with it in `results.json`.
pub(super) fn bench(args: &BenchArgs) -> Result<(), CliError> {
    // Every track must load and have a reference (tracking and contouring fly against it)
    // before anything flies: a bench does not stop half-way on a track it could not finish.
    // A `--reference` among the shared flags is checked with each run (`batch_fly`).
    let own_reference = flag_names(&args.fly).any(|name| name == "reference");
    let mut names = Vec::new();
    for (track, entry) in batch_tracks(&args.axes.tracks, &args.axes.seeds)?
        .into_iter()
        .zip(&args.axes.tracks)
    {
        if !own_reference && Trajectory::builtin(&track.name).is_none() {
            return Err(CliError::BadInput(format!(
                "--tracks {entry}: track '{}' has no shipped reference for the tracking and \
                 contouring runs; plan one with `mppi-racing plan` and give it after `--` as \
                 `--reference FILE.csv` (`{{track}}` in it stands for each track's name)",
                track.name
            )));
        }
        names.push(track.name);
    }
    refuse_own_flags(
        "bench",
        flag_names(&args.fly),
        &[
            "track",
            "seed",
            "solver",
            "objective",
            "backend",
            "json",
            "quiet",
        ],
        "the bench sets each run's track, seed, solver, objective and backend (it flies every \
         solver × objective) and writes its own output; choose the tracks, seeds and backend \
         with its --tracks, --seeds and --backend, and --quiet for no progress bar",
    )?;
    let tuned = match &args.config {
        Some(path) => Some((path, Knobs::load(path).map_err(CliError::bad)?)),
        None => None,
    };
    let mut settled = None;
    let commands = bench_commands(args, &names, tuned.as_ref())
        .into_iter()
        .map(|argv| batch_fly("bench", argv, &mut settled))
        .collect::<Result<Vec<_>, _>>()?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| CliError::BadInput(format!("--out {}: {e}", args.out.display())))?;
    // Only the shared flags set the thrust limit, so the first run's is every run's (the
    // tracks and seeds are not empty, so there is a first run).
    let thrust_max_n = commands[0].1.settings()?.quad.thrust_max_n;
    // One run at a time: Table III times the controllers' steps.
    let flown = fly_all(&commands, args.quiet, 1)?;
    let runs: Vec<paper::BenchRun> = flown
        .runs
        .into_iter()
        .map(|run| paper::BenchRun {
            command: run.command,
            settings: run.settings,
            plant: run.plant,
            report: run.report,
        })
        .collect();
    if !runs.is_empty() {
        write_bench_outputs(args, &names, &runs, thrust_max_n)?;
    }
    flown.ended
}

/// The `fly` command lines of a bench: every track × (solver, objective) × seed, those of the
/// controller that `tuned` (a settings file and its knobs) tunes flying it.
pub(super) fn bench_commands(
    args: &BenchArgs,
    names: &[String],
    tuned: Option<&(&PathBuf, Knobs)>,
) -> Vec<Vec<String>> {
    let backend = backend_flag(args.backend);
    let mut commands: Vec<Vec<String>> = Vec::new();
    for (track, name) in args.axes.tracks.iter().zip(names) {
        for (solver, objective) in paper::CONFIGURATIONS {
            let seeds = if solver == "ocp" {
                &args.axes.seeds[..1]
            } else {
                &args.axes.seeds[..]
            };
            for seed in seeds {
                let mut argv = vec!["fly", "--track", track, "--solver", solver];
                argv.extend(["--objective", objective]);
                let seed = seed.to_string();
                argv.extend(["--seed", &seed]);
                if solver == "mppi" {
                    argv.extend(["--backend", &backend]);
                }
                let mut argv: Vec<String> = argv.into_iter().map(str::to_owned).collect();
                if let Some((path, knobs)) = tuned
                    && knobs.tunes(solver, objective)
                {
                    argv.extend(["--config".to_owned(), path.display().to_string()]);
                }
                if solver == "mppi" {
                    argv.extend(for_track(&args.fly, name));
                } else {
                    argv.extend(for_track(&without_flags(&args.fly, &MPPI_ONLY), name));
                }
                commands.push(argv);
            }
        }
    }
    commands
}

/// Writes the tables, the figure (its limit line at four rotors of `thrust_max_n`) and
/// `results.json` of `runs` into `--out`, and prints the tables.
pub(super) fn write_bench_outputs(
    args: &BenchArgs,
    tracks: &[String],
    runs: &[paper::BenchRun],
    thrust_max_n: f64,
) -> Result<(), CliError> {
    let machine = format!(
        "{} ({} threads), {}",
        cpu_name(),
        rayon::current_num_threads(),
        std::env::consts::OS
    );
    let (mut table2_md, table2_csv) = paper::table2(runs, tracks);
    let mut table3_md = paper::table3(runs, &machine);
    if !args.fly.is_empty() {
        let flags = format!(
            "Every run with the `fly` flags `{}`.\n\n",
            shell_words(&args.fly)
        );
        table2_md.insert_str(0, &flags);
        table3_md.insert_str(0, &flags);
    }
    let write = |name: &str, bytes: &[u8]| write_output(&args.out, name, bytes);
    let results = serde_json::to_vec(runs).map_err(CliError::failed)?;
    write("results.json", &results)?;
    write("table2.md", table2_md.as_bytes())?;
    write("table2.csv", table2_csv.as_bytes())?;
    write("table3.md", table3_md.as_bytes())?;
    let split_s: Vec<_> = runs
        .iter()
        .map(|r| &r.report)
        .filter(|r| r.track == "split_s" && r.solver == "mppi" && r.seed == args.axes.seeds[0])
        .map(|r| {
            (
                r.objective.as_str(),
                r.series.time_s.as_slice(),
                r.series.total_thrust_n.as_slice(),
            )
        })
        .collect();
    if !split_s.is_empty() {
        let limit = 4.0 * thrust_max_n;
        let title = format!(
            "Total commanded thrust on Split-S (MPPI, seed {})",
            args.axes.seeds[0]
        );
        let (png, svg) = paper::thrust_figure(&split_s, limit, &title)
            .map_err(|e| CliError::Failed(anyhow::anyhow!("thrust figure: {e}")))?;
        write("thrust_split_s.png", &png)?;
        write("thrust_split_s.svg", svg.as_bytes())?;
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{table2_md}\n{table3_md}\n{} runs written to {}",
        runs.len(),
        args.out.display()
    )
    .map_err(|e| CliError::Failed(e.into()))
}
