//! How commands show their work: a progress bar on stderr, and one result on stdout, as JSON or
//! as text; files a command writes into its output directory, atomically.

use std::io::Write;
use std::path::Path;

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::CliError;
use crate::fsutil;

/// A progress bar of `len` steps drawn with `template` (indicatif's), hidden when `quiet`.
pub(super) fn progress_bar(quiet: bool, len: u64, template: &str) -> Result<ProgressBar, CliError> {
    if quiet {
        return Ok(ProgressBar::hidden());
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(template)
            .map_err(CliError::failed)?
            .progress_chars("=> "),
    );
    Ok(bar)
}

/// Prints the command's result on stdout: `value` as one line of JSON when `json`, else `text`
/// as it is.
pub(super) fn print_result(
    json: bool,
    value: &impl Serialize,
    text: impl FnOnce() -> String,
) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    let written = if json {
        serde_json::to_writer(&mut out, value)
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out))
    } else {
        write!(out, "{}", text())
    };
    written.map_err(CliError::failed)
}

/// Writes `bytes` to the file `name` in `dir`, atomically.
pub(super) fn write_output(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), CliError> {
    let path = dir.join(name);
    fsutil::write_atomic(&path, bytes)
        .map_err(|e| CliError::Failed(anyhow::anyhow!("{}: {e}", path.display())))
}
