//! The argument groups several commands share, declared once and flattened into each
//! (`#[command(flatten)]`), and the value parsers that give every bounded flag its rule.

use std::path::Path;

use clap::{Args, ValueEnum};

use super::CliError;
use crate::fsutil;
use crate::model::QuadParams;
use crate::mppi::BackendChoice;
pub(super) use crate::setup::rules::{fraction, non_negative_f64, positive_f64, positive_usize};

/// `--track`, of `fly`, `plan` and `gui`.
#[derive(Args, Debug, Clone)]
pub(super) struct TrackArg {
    /// Track: a built-in name (`circle`, `figure8`, `split_s`), `tracks/<name>.ron`, or a path.
    #[arg(long, default_value = "split_s")]
    pub track: String,
}

/// The rotors' limits, of `fly`, `plan` and `gui`.
#[derive(Args, Debug, Clone)]
pub(super) struct RotorArgs {
    /// Highest rotor thrust, N (plan a reference on the limits the controller flies with).
    #[arg(long, default_value_t = QuadParams::default().thrust_max_n, value_parser = positive_f64, allow_negative_numbers = true)]
    pub thrust_max: f64,
    /// Largest rotor-thrust rate, N/s.
    #[arg(long, default_value_t = QuadParams::default().thrust_rate_max_n_per_s, value_parser = positive_f64, allow_negative_numbers = true)]
    pub thrust_rate_max: f64,
}

impl RotorArgs {
    /// The quadrotor with these rotors, refused when they cannot lift it.
    pub fn quad(&self) -> Result<QuadParams, CliError> {
        let quad = QuadParams {
            thrust_max_n: self.thrust_max,
            thrust_rate_max_n_per_s: self.thrust_rate_max,
            ..QuadParams::default()
        };
        quad.check_lift()
            .map_err(|e| CliError::BadInput(format!("--thrust-max: {e}")))?;
        Ok(quad)
    }
}

/// `--samples`, of `fly`, `gui` and `bench-solver`.
#[derive(Args, Debug, Clone)]
pub(super) struct SamplesArg {
    /// Number of samples M.
    #[arg(long, default_value_t = 8192, value_parser = positive_usize, allow_negative_numbers = true)]
    pub samples: usize,
}

/// The tracks and seeds a batch (`bench`, `sweep`) flies.
#[derive(Args, Debug, Clone)]
pub(super) struct BatchAxes {
    /// Tracks to fly, comma-separated (built-in names, `tracks/<name>.ron`, or paths).
    #[arg(long, value_delimiter = ',', default_value = "circle,figure8,split_s")]
    pub tracks: Vec<String>,
    /// Seeds, comma-separated: each run flies once per seed (the OCP samples nothing, so a bench
    /// flies it once, with the first seed).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub seeds: Vec<u64>,
}

/// Refuses an output file `path` (given with `flag`) that could not be created, before the work
/// that would write it.
pub(super) fn check_output(flag: &str, path: &Path) -> Result<(), CliError> {
    fsutil::check_creatable(path)
        .map_err(|reason| CliError::BadInput(format!("{flag} {}: {reason}", path.display())))
}

/// `backend` as the value of `fly --backend` (the name clap parses it from).
pub(super) fn backend_flag(backend: BackendChoice) -> String {
    backend
        .to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default()
}

/// The processor's name from `/proc/cpuinfo`, or `cpu` where there is none.
pub(super) fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_owned())
        })
        .unwrap_or_else(|| "cpu".to_owned())
}
