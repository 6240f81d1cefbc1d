//! File-system helpers shared by everything that writes user files.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` so that readers see either the old file or the whole new one: the data
/// goes to a temporary file in the same directory, is flushed to disk, then renamed over `path`.
///
/// # Errors
/// Any I/O error; the original file is then untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = parent_dir(path);
    let name = path
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        // The temporary file is ours; removing it is best-effort clean-up after the real error.
        std::fs::remove_file(&tmp).ok();
    }
    result
}

/// The directory `path` would be created in (`.` for a bare file name).
#[must_use]
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Why a file could not be created at `path`, checked before any work that would end by writing
/// it: `path` is a directory, or its directory does not exist.
///
/// # Errors
/// The reason, in words.
pub fn check_creatable(path: &Path) -> Result<(), String> {
    if path.is_dir() {
        return Err("is a directory".into());
    }
    let dir = parent_dir(path);
    if dir.is_dir() {
        Ok(())
    } else {
        Err(format!("directory {} does not exist", dir.display()))
    }
}
