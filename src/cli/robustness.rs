//! `robustness`: every controller on a drone that differs from its model — each perturbation of
//! the grid alone at each level, then the realistic plant, or (`--randomize N`) N plants a seed
//! with every perturbation at once — written as `robustness.md` / `.csv`, `robustness.png` and
//! every run (`results.json`).

use std::path::PathBuf;

use clap::Args;

use super::CliError;
use super::args::{backend_flag, positive_usize};
use super::batch::{batch_fly, batch_tracks, fly_all, for_track};
use super::output::{print_result, write_output};
use crate::mppi::BackendChoice;
use crate::robustness::{self, Level, PlantRanges, RobustnessRun};

#[derive(Args, Debug)]
pub(super) struct RobustnessArgs {
    /// Tracks to fly, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "circle,figure8,split_s")]
    pub tracks: Vec<String>,
    /// Seeds, comma-separated: each cell flies every track once per seed (the seed also draws
    /// the gusts and the sensor noise).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    pub seeds: Vec<u64>,
    /// Laps of each run.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub laps: u32,
    /// Only these perturbations, comma-separated (`mass`, `thrust`, `weak rotor`, `motor lag`,
    /// `drag`, `gusts`, `torque`, `latency`, `command delay`, `noise`, `realistic`; the
    /// unperturbed plant is always flown).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Instead of the grid, fly N plants per seed, each with every perturbation at once, drawn
    /// from `--ranges` (one row per controller over them all; the unperturbed plant is flown too).
    #[arg(long, value_name = "N", value_parser = positive_usize, conflicts_with = "only")]
    pub randomize: Option<usize>,
    /// The ranges `--randomize` draws from, a RON file: `Ranges(mass_scale: (0.8, 1.3), …)`
    /// (every key optional; defaults: mass 0.8–1.3, thrust 0.8–1.1, one rotor 0.8–1.0, motor lag
    /// 10–50 ms, drag 0–2, wind 0–0.2 g, gusts 0–0.3 g, torque 0–0.02 N·m, latency 0–40 ms,
    /// command delay 0–20 ms, noise ×0–2).
    #[arg(long, value_name = "FILE.ron", requires = "randomize")]
    pub ranges: Option<PathBuf>,
    /// Runs flown at once, each on its share of the cores [default: the cores].
    #[arg(long, value_parser = positive_usize, allow_negative_numbers = true)]
    pub jobs: Option<usize>,
    /// Where MPPI runs (`auto`: a hardware GPU if there is one, otherwise the CPU).
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Directory for the table, the CSV, the figure and `results.json` (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the rows as one JSON object instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// `fly` flags every run shares, after `--` (the OCP's without the flags only MPPI reads).
    #[arg(last = true, value_name = "FLY FLAGS")]
    pub fly: Vec<String>,
}

/// Flies the grid (or the randomized plants) and writes its report.
pub(super) fn robustness(args: &RobustnessArgs) -> Result<(), CliError> {
    let tracks = batch_tracks(&args.tracks, &args.seeds)?;
    let cells = match args.randomize {
        Some(n) => randomized_cells(args, n)?,
        None => grid_cells(args)?,
    };
    let backend = backend_flag(args.backend);
    let mut settled = None;
    let mut levels = Vec::new();
    let mut commands = Vec::new();
    for (level, seeds) in &cells {
        for (solver, objective) in robustness::CONTROLLERS {
            for (entry, track) in args.tracks.iter().zip(&tracks) {
                for seed in seeds {
                    let seed = seed.to_string();
                    let laps = args.laps.to_string();
                    let mut argv: Vec<String> = [
                        "fly",
                        "--track",
                        entry,
                        "--solver",
                        solver,
                        "--objective",
                        objective,
                        "--seed",
                        &seed,
                        "--laps",
                        &laps,
                    ]
                    .map(str::to_owned)
                    .into();
                    if solver == "mppi" {
                        argv.extend(["--backend".to_owned(), backend.clone()]);
                    }
                    argv.extend(level.flags.iter().cloned());
                    let shared = if solver == "mppi" {
                        args.fly.clone()
                    } else {
                        super::batch::without_flags(&args.fly, &super::fly::MPPI_ONLY)
                    };
                    argv.extend(for_track(&shared, &track.name));
                    commands.push(batch_fly("robustness", argv, &mut settled)?);
                    levels.push(level.clone());
                }
            }
        }
    }

    std::fs::create_dir_all(&args.out)
        .map_err(|e| CliError::BadInput(format!("--out {}: {e}", args.out.display())))?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let flown = fly_all(&commands, args.quiet, args.jobs.unwrap_or(cores))?;
    let runs: Vec<RobustnessRun> = flown
        .runs
        .into_iter()
        .map(|run| RobustnessRun {
            level: levels[run.index].clone(),
            command: run.command,
            report: run.report,
        })
        .collect();
    let rows = robustness::summarise(&runs);
    let table = robustness::markdown(&rows);
    print_result(args.json, &serde_json::json!({ "rows": rows }), || {
        table.clone()
    })?;
    write_output(&args.out, "robustness.md", table.as_bytes())?;
    write_output(
        &args.out,
        "robustness.csv",
        robustness::csv(&rows).as_bytes(),
    )?;
    let results = serde_json::to_vec(&runs).map_err(CliError::failed)?;
    write_output(&args.out, "results.json", &results)?;
    let png = robustness::figure(&rows).map_err(|e| CliError::failed(anyhow::anyhow!(e)))?;
    write_output(&args.out, "robustness.png", &png)?;
    flown.ended
}

/// The grid's cells (those `--only` keeps, and the unperturbed plant), each flown at every seed.
fn grid_cells(args: &RobustnessArgs) -> Result<Vec<(Level, Vec<u64>)>, CliError> {
    let grid: Vec<Level> = robustness::default_grid()
        .into_iter()
        .filter(|l| {
            args.only.is_empty()
                || l.perturbation == "none"
                || args.only.iter().any(|o| o == l.perturbation)
        })
        .collect();
    if let Some(unknown) = args
        .only
        .iter()
        .find(|o| !grid.iter().any(|l| l.perturbation == o.as_str()))
    {
        return Err(CliError::BadInput(format!(
            "--only: no perturbation '{unknown}'"
        )));
    }
    Ok(grid
        .into_iter()
        .map(|level| (level, args.seeds.clone()))
        .collect())
}

/// The unperturbed plant at every seed, then `n` randomized plants of each seed at that seed.
fn randomized_cells(args: &RobustnessArgs, n: usize) -> Result<Vec<(Level, Vec<u64>)>, CliError> {
    let ranges = match &args.ranges {
        Some(path) => PlantRanges::load(path).map_err(CliError::BadInput)?,
        None => PlantRanges::default(),
    };
    let none = robustness::default_grid()
        .into_iter()
        .filter(|l| l.perturbation == "none")
        .map(|level| (level, args.seeds.clone()));
    let label = format!("{n} per seed");
    let drawn = args.seeds.iter().flat_map(|&seed| {
        ranges
            .draw(n, seed, &label)
            .into_iter()
            .map(move |level| (level, vec![seed]))
    });
    Ok(none.chain(drawn).collect())
}
