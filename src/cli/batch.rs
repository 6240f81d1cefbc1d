//! Many `fly`s in one command, as `bench` and `sweep` fly them: each run is a `fly` command line,
//! parsed and built before any flies (a bad flag stops the batch at once, not half-way), flown in
//! turn, and kept with the command that reproduces it.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use indicatif::ProgressBar;

use super::args::backend_flag;
use super::fly::{FlyArgs, fly_report, prepare_flight};
use super::output::progress_bar;
use super::{CliError, Command, interrupt_flag};
use crate::controller::SolverKind;
use crate::mppi::BackendChoice;
use crate::setup::knobs::{Knobs, PlantKnobs};
use crate::setup::shell_words;
use crate::sim::RunReport;
use crate::sweep;
use crate::track::Track;

/// A `fly` run: the command that reproduces it (`mppi-racing fly …`) and its parsed arguments.
pub(super) type FlyCommand = (String, FlyArgs);

/// A `fly` command line (`fly` and its arguments) parsed, with the command that reproduces it.
pub(super) fn parse_fly(argv: &[String]) -> Result<FlyCommand, clap::Error> {
    let parsed =
        super::parse(std::iter::once("mppi-racing").chain(argv.iter().map(String::as_str)))?;
    let Some(Command::Fly(fly_args)) = parsed.command else {
        unreachable!("the command line starts with `fly`");
    };
    Ok((shell_command(argv), *fly_args))
}

/// `mppi-racing` and `argv` as one line a POSIX shell runs as given.
pub(super) fn shell_command(argv: &[String]) -> String {
    format!("mppi-racing {}", shell_words(argv))
}

/// One run a batch flew: its place in the batch, the command that reproduces it, the knobs it
/// flew (every one, as `fly --config` reads them) and its report.
pub(super) struct FlownRun {
    pub index: usize,
    pub command: String,
    pub settings: serde_json::Value,
    pub plant: serde_json::Value,
    pub report: RunReport,
}

/// The runs `fly_all` flew, in the batch's order, and how it ended: `Ok` when every run flew or
/// Ctrl-C stopped it, the error of the first run that could not fly otherwise.
pub(super) struct Flown {
    pub runs: Vec<FlownRun>,
    pub ended: Result<(), CliError>,
}

/// Flies the parsed commands, `jobs` at a time, each job on its share of the cores (a rayon pool
/// of `cores / jobs` threads: a run's samples split over its pool, and a seed fixes the run
/// whatever the pool's size), with a progress bar over the runs unless `quiet`. A run that
/// cannot fly stops the runs not yet started, and Ctrl-C ends the runs in flight, which are left
/// out; either way the runs already flown are kept (and said on stderr), so the caller can
/// still write them. A run whose controller failed is kept, and named on stderr.
pub(super) fn fly_all(
    commands: &[FlyCommand],
    quiet: bool,
    jobs: usize,
) -> Result<Flown, CliError> {
    let bar = progress_bar(
        quiet,
        commands.len() as u64,
        "{msg}\n[{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})",
    )?;
    let stop = interrupt_flag();
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = (cores / jobs.max(1)).max(1);
    let next = AtomicUsize::new(0);
    let cannot_fly = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<FlownRun, CliError>>>> =
        Mutex::new((0..commands.len()).map(|_| None).collect());
    let worker = || -> Result<(), CliError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(CliError::failed)?;
        while !stop.load(Ordering::Relaxed) && !cannot_fly.load(Ordering::Relaxed) {
            let index = next.fetch_add(1, Ordering::Relaxed);
            let Some((command, fly_args)) = commands.get(index) else {
                break;
            };
            bar.set_message(command.clone());
            let flown = pool.install(|| fly_one(index, command, fly_args));
            if stop.load(Ordering::Relaxed) {
                break; // interrupted mid-run: left out
            }
            match &flown {
                Ok(run) => {
                    if let Some(e) = &run.report.error {
                        bar.suspend(|| eprintln!("warning: {command}: the controller failed: {e}"));
                    }
                    bar.inc(1);
                }
                Err(_) => cannot_fly.store(true, Ordering::Relaxed),
            }
            results.lock().expect("no worker panics")[index] = Some(flown);
        }
        Ok(())
    };
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs.clamp(1, commands.len().max(1)))
            .map(|_| scope.spawn(worker))
            .collect();
        workers
            .into_iter()
            .try_for_each(|w| w.join().expect("a batch worker panicked"))
    })?;
    bar.finish_and_clear();
    let mut runs = Vec::new();
    let mut ended = Ok(());
    for result in results
        .into_inner()
        .expect("no worker panics")
        .into_iter()
        .flatten()
    {
        match result {
            Ok(run) => runs.push(run),
            Err(e) if ended.is_ok() => ended = Err(e),
            Err(_) => {}
        }
    }
    if runs.len() < commands.len() {
        eprintln!(
            "note: stopped after {} of {} runs; the results cover those",
            runs.len(),
            commands.len()
        );
    }
    Ok(Flown { runs, ended })
}

/// Flies run `index` of a batch, `command` parsed as `fly_args`.
fn fly_one(index: usize, command: &str, fly_args: &FlyArgs) -> Result<FlownRun, CliError> {
    let settings = fly_args.settings()?;
    let report = fly_report(fly_args, &ProgressBar::hidden())?;
    Ok(FlownRun {
        index,
        command: command.to_owned(),
        settings: serde_json::to_value(Knobs::from_settings(&settings))
            .map_err(CliError::failed)?,
        plant: serde_json::to_value(PlantKnobs::from_plant(&settings.sim.plant))
            .map_err(CliError::failed)?,
        report,
    })
}

/// The `fly` command line `argv` of a batch (bench or sweep) made ready before anything flies:
/// parsed and built on the CPU, so a bad flag, value, track, reference or parameter is refused
/// at once (exit code 2, the command named), with `--backend auto` settled once for the whole
/// batch (`settled`) and written into the command that reproduces the run. A recording is one
/// flight's, so a batch refuses it.
pub(super) fn batch_fly(
    batch: &str,
    mut argv: Vec<String>,
    settled: &mut Option<BackendChoice>,
) -> Result<FlyCommand, CliError> {
    let shown = shell_command(&argv);
    let bad = |m: &str| CliError::BadInput(format!("{batch}: `{shown}`: {m}"));
    let clap_bad = |e: clap::Error| {
        let message = e.to_string();
        let first = message.lines().next().unwrap_or_default();
        bad(first.trim_start_matches("error: "))
    };
    let (_, fly_args) = parse_fly(&argv).map_err(clap_bad)?;
    if fly_args.record.any() || fly_args.trajectory.is_some() {
        return Err(bad(
            "--record, --spawn-viewer and --trajectory record one flight; fly it on its own",
        ));
    }
    if fly_args.backend == BackendChoice::Auto && fly_args.settings()?.solver == SolverKind::Mppi {
        let backend = *settled.get_or_insert_with(settle_auto);
        set_backend(&mut argv, backend);
    }
    let (command, fly_args) = parse_fly(&argv).map_err(clap_bad)?;
    prepare_flight(&fly_args, BackendChoice::Cpu).map_err(|e| match e {
        CliError::BadInput(m) => CliError::BadInput(format!("{batch}: `{command}`: {m}")),
        other @ CliError::Failed(_) => other,
    })?;
    Ok((command, fly_args))
}

/// Refuses the `fly` flags among `names` (without their dashes) that a batch sets for each run
/// itself (`own`), saying where they go instead (`hint`).
pub(super) fn refuse_own_flags<'a>(
    batch: &str,
    names: impl IntoIterator<Item = &'a str>,
    own: &[&str],
    hint: &str,
) -> Result<(), CliError> {
    match names.into_iter().find(|name| own.contains(name)) {
        Some(name) => Err(CliError::BadInput(format!("{batch}: --{name}: {hint}"))),
        None => Ok(()),
    }
}

/// The names (without dashes or `=value`) of the flags among the `fly` arguments `argv`.
pub(super) fn flag_names(argv: &[String]) -> impl Iterator<Item = &str> {
    argv.iter().filter_map(|a| {
        let name = a.strip_prefix("--")?;
        Some(name.split_once('=').map_or(name, |(n, _)| n))
    })
}

/// The tracks of a bench or a sweep, loaded, after refusing empty or repeated tracks or seeds
/// (their runs would merge into one cell or row).
pub(super) fn batch_tracks(tracks: &[String], seeds: &[u64]) -> Result<Vec<Track>, CliError> {
    if seeds.is_empty() || tracks.is_empty() {
        return Err(CliError::BadInput(
            "--tracks and --seeds need at least one value".to_owned(),
        ));
    }
    if let Some(seed) = sweep::first_repeat(seeds) {
        return Err(CliError::BadInput(format!(
            "--seeds: {seed} is given twice"
        )));
    }
    let mut loaded: Vec<(Track, &str)> = Vec::new();
    for entry in tracks {
        let track =
            Track::resolve(entry).map_err(|e| CliError::BadInput(format!("--tracks: {e}")))?;
        if let Some((_, other)) = loaded.iter().find(|(t, _)| t.name == track.name) {
            return Err(CliError::BadInput(format!(
                "--tracks: {other} and {entry} are both the track '{}'",
                track.name
            )));
        }
        loaded.push((track, entry));
    }
    Ok(loaded.into_iter().map(|(track, _)| track).collect())
}

/// The `fly` arguments `argv` of one run of a batch on the track `name`: `{track}` in any of
/// them stands for the track's name (`--reference refs/{track}.csv` gives each track its own).
pub(super) fn for_track(argv: &[String], name: &str) -> Vec<String> {
    argv.iter().map(|a| a.replace("{track}", name)).collect()
}

/// Sets `--backend` on the `fly` command line `argv` to `backend`: in place of `auto`, or added.
pub(super) fn set_backend(argv: &mut Vec<String>, backend: BackendChoice) {
    let name = backend_flag(backend);
    if let Some(i) = argv.iter().position(|a| a == "--backend") {
        if let Some(value) = argv.get_mut(i + 1) {
            *value = name;
        }
    } else if let Some(a) = argv.iter_mut().find(|a| a.starts_with("--backend=")) {
        *a = format!("--backend={name}");
    } else {
        argv.extend(["--backend".to_owned(), name]);
    }
}

/// What `--backend auto` stands for in a bench or a sweep (`batch_fly` asks once per batch), with
/// one notice when it is the CPU: a hardware GPU if there is one, otherwise the CPU.
pub(super) fn settle_auto() -> BackendChoice {
    match crate::gpu::GpuContext::new() {
        Ok(ctx) if !ctx.is_software() => BackendChoice::Gpu,
        Ok(ctx) => {
            eprintln!(
                "note: only the software adapter {} exists; MPPI runs on the CPU backend",
                ctx.adapter_name()
            );
            BackendChoice::Cpu
        }
        Err(e) => {
            eprintln!("note: {e}; MPPI runs on the CPU backend");
            BackendChoice::Cpu
        }
    }
}

/// The `fly` arguments `argv` less the flags named by clap's `ids` (each with its value, given
/// as `--name value` or `--name=value`): what a run of a batch that does not read them is given.
pub(super) fn without_flags(argv: &[String], ids: &[&str]) -> Vec<String> {
    let named = |a: &str| {
        let name = a.strip_prefix("--")?;
        let (name, inline) = name
            .split_once('=')
            .map_or((name, false), |(n, _)| (n, true));
        ids.contains(&name.replace('-', "_").as_str())
            .then_some(inline)
    };
    let mut kept = Vec::new();
    let mut words = argv.iter();
    while let Some(a) = words.next() {
        match named(a) {
            Some(true) => {}
            Some(false) => {
                words.next();
            }
            None => kept.push(a.clone()),
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_command_quotes_the_words_a_shell_would_split() {
        let argv = ["fly", "--reference", "my ref.csv", "--mu=8", "it's", ""].map(str::to_owned);
        assert_eq!(
            shell_command(&argv),
            r"mppi-racing fly --reference 'my ref.csv' --mu=8 'it'\''s' ''"
        );
    }

    #[test]
    fn flags_a_run_does_not_read_are_left_out_with_their_values() {
        let argv = [
            "--samples",
            "4096",
            "--mu=8",
            "--lambda=2",
            "--thrust-max",
            "10",
        ]
        .map(str::to_owned);
        assert_eq!(
            without_flags(&argv, &["samples", "lambda"]),
            ["--mu=8", "--thrust-max", "10"]
        );
    }
}
