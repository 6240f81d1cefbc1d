//! A set of knobs as a file: the RON (or report JSON) form of a struct whose fields are flags,
//! read with the line and key of a refusal, written atomically, and turned back into flags. The
//! race's knobs ([`super::Knobs`]) and the plant's ([`super::PlantKnobs`]) are both such sets.

use std::ffi::OsString;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// A knob whose value cannot make a race: the knob (its flag's name without dashes, with `_`)
/// and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct KnobError {
    /// The knob, as a settings file's key.
    pub key: String,
    /// What is wrong with its value.
    pub message: String,
}

impl KnobError {
    /// The knob named as the flag that sets it: `--q-near: …`.
    #[must_use]
    pub fn as_flag(&self) -> String {
        format!("--{}: {}", self.key.replace('_', "-"), self.message)
    }

    /// `key`'s value is wrong as `message` says.
    pub(super) fn new(key: &str, message: impl Into<String>) -> Self {
        Self {
            key: key.to_owned(),
            message: message.into(),
        }
    }
}

/// Why a settings file could not be read: its path and line, and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The file system's error.
        source: std::io::Error,
    },
    /// The file is not a settings file: a syntax error, an unknown key, a value of the wrong
    /// type, or a value its knob refuses.
    #[error("{path}:{line}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when it cannot be told).
        line: usize,
        /// What is wrong, naming the key where there is one.
        message: String,
    },
}

/// A struct of optional knobs that is both a clap argument group and a serde struct with the
/// same field names: a file of it, its flags, and the two overlaid.
pub trait KnobFile: Args + Serialize + DeserializeOwned {
    /// The comment a written file starts with (what reads it).
    const HEADER: &'static str;
    /// The key of a report's JSON that holds these knobs.
    const REPORT_KEY: &'static str;

    /// Checks what the flags' parsers cannot: the knobs together (e.g. rotors that lift the
    /// drone), naming the key.
    ///
    /// # Errors
    /// The first knob whose value cannot fly.
    fn check(&self) -> Result<(), KnobError>;

    /// The file at `path` (when one is given) under the flags `flags`: what a command flies from
    /// `--config` or `--plant` and its command line.
    ///
    /// # Errors
    /// As [`KnobFile::load`].
    fn under(flags: &Self, path: Option<&Path>) -> Result<Self, SettingsError>
    where
        Self: Clone,
    {
        match path {
            Some(path) => Ok(Self::load(path)?.overlaid(flags)),
            None => Ok(flags.clone()),
        }
    }

    /// These knobs with every one that `over` sets in its place: a settings file (`self`)
    /// under the flags of a command line (`over`).
    #[must_use]
    fn overlaid(&self, over: &Self) -> Self {
        let mut merged = self.values();
        merged.extend(over.values());
        serde_json::from_value(serde_json::Value::Object(merged.into_iter().collect()))
            .expect("knobs read back from their own values")
    }

    /// The knobs as a command of their own (the flags alone, for their order and their parsers).
    #[must_use]
    fn flags() -> clap::Command {
        Self::augment_args(clap::Command::new("knobs"))
    }

    /// The knobs that are set, as `(key, JSON value)` in declaration order.
    fn values(&self) -> Vec<(String, serde_json::Value)> {
        let serde_json::Value::Object(map) =
            serde_json::to_value(self).expect("knobs serialise to JSON")
        else {
            unreachable!("a struct serialises to an object")
        };
        let order: Vec<String> = Self::flags()
            .get_arguments()
            .map(|a| a.get_id().to_string())
            .collect();
        let mut set: Vec<_> = map.into_iter().filter(|(_, v)| !v.is_null()).collect();
        set.sort_by_key(|(k, _)| order.iter().position(|o| o == k));
        set
    }

    /// The knobs that are set as `fly` flags, `--name value` each: with a track, the command
    /// line that flies the same race (the window's Copy as command).
    #[must_use]
    fn args(&self) -> Vec<String> {
        self.values()
            .into_iter()
            .flat_map(|(key, value)| [format!("--{}", key.replace('_', "-")), flag_value(&value)])
            .collect()
    }

    /// The knobs that are set as a settings file: RON, one `key: value` a line.
    #[must_use]
    fn to_ron(&self) -> String {
        let mut lines = String::new();
        for (key, value) in self.values() {
            let value = match &value {
                serde_json::Value::String(name) => name.clone(),
                other => other.to_string(),
            };
            let _ = writeln!(lines, "    {key}: {value},");
        }
        format!("// {}\n(\n{lines})\n", Self::HEADER)
    }

    /// Writes [`Knobs::to_ron`] to `path` atomically (a temporary file renamed over it).
    ///
    /// # Errors
    /// The file system's error, with the path.
    fn save(&self, path: &Path) -> Result<(), SettingsError> {
        crate::fsutil::write_atomic(path, self.to_ron().as_bytes()).map_err(|source| {
            SettingsError::Io {
                path: path.to_owned(),
                source,
            }
        })
    }

    /// Reads a file of these knobs: RON (`(lambda: 2.0, objective: gate)`), or the JSON of a
    /// report (`fly --json`, a sweep's or a bench's run), whose [`KnobFile::REPORT_KEY`] it takes. Every value is
    /// checked by its flag's parser, and the race they describe is built once to check the rest.
    ///
    /// # Errors
    /// [`SettingsError::Io`] for an unreadable file; [`SettingsError::Invalid`] naming the line
    /// and the key for bad syntax, an unknown key, a value of the wrong type or out of range.
    fn load(path: &Path) -> Result<Self, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// [`Knobs::load`] of the file `path` that holds `text`.
    ///
    /// # Errors
    /// As [`Knobs::load`].
    fn parse(text: &str, path: &Path) -> Result<Self, SettingsError> {
        let invalid = |line: usize, message: String| SettingsError::Invalid {
            path: path.to_owned(),
            line,
            message,
        };
        let knobs: Self = if path.extension().is_some_and(|e| e == "json") {
            let value: serde_json::Value =
                serde_json::from_str(text).map_err(|e| invalid(e.line(), e.to_string()))?;
            let settings = value.get(Self::REPORT_KEY).cloned().unwrap_or(value);
            serde_json::from_value(settings).map_err(|e| {
                let message = e.to_string();
                let line = key_in(&message).map_or(0, |key| line_of(text, key));
                invalid(line, message)
            })?
        } else {
            ron::Options::default()
                .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
                .from_str(text)
                .map_err(|e| {
                    let line = e.position.line;
                    let key = key_on_line(text, line);
                    let message = match key {
                        Some(key) => format!("{key}: {}", e.code),
                        None => e.code.to_string(),
                    };
                    invalid(line, message)
                })?
        };
        knobs
            .check_values()
            .and_then(|()| knobs.check())
            .map_err(|e| invalid(line_of(text, &e.key), e.to_string()))?;
        Ok(knobs)
    }

    /// Runs every value that is set through its flag's own parser (the range rules).
    ///
    /// # Errors
    /// The first value its parser refuses, with the parser's reason.
    fn check_values(&self) -> Result<(), KnobError> {
        let command = Self::flags().no_binary_name(true);
        for (key, value) in self.values() {
            let flag = format!("--{}", key.replace('_', "-"));
            let argv = [OsString::from(flag), OsString::from(flag_value(&value))];
            if let Err(e) = command.clone().try_get_matches_from(argv) {
                let message = e.to_string();
                let first = message.lines().next().unwrap_or_default();
                return Err(KnobError::new(&key, first.trim_start_matches("error: ")));
            }
        }
        Ok(())
    }
}

/// A knob's value as its flag takes it: an enum's name with dashes (`same_step` → `same-step`),
/// a number or a boolean as written.
pub(super) fn flag_value(value: &serde_json::Value) -> String {
    match value {
        serde_json::Value::Array(items) => {
            items.iter().map(flag_value).collect::<Vec<_>>().join(",")
        }
        serde_json::Value::String(name) => name.replace('_', "-"),
        other => other.to_string(),
    }
}

/// The 1-based line where `key` is first given (`key:` or `"key":`), 0 if nowhere.
fn line_of(text: &str, key: &str) -> usize {
    text.lines()
        .position(|line| key_on(line).contains(&key))
        .map_or(0, |i| i + 1)
}

/// The keys given on `line` (each word followed by `:`).
fn key_on(line: &str) -> Vec<&str> {
    let is_word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    let mut keys = Vec::new();
    let mut rest = line;
    while let Some(colon) = rest.find(':') {
        let before = rest[..colon].trim_end().trim_end_matches('"');
        let start = before.rfind(|c: char| !is_word(c)).map_or(0, |i| i + 1);
        if start < before.len() {
            keys.push(&before[start..]);
        }
        rest = &rest[colon + 1..];
    }
    keys
}

/// The key given on 1-based `line` of `text`, if one is.
fn key_on_line(text: &str, line: usize) -> Option<&str> {
    let line = text.lines().nth(line.checked_sub(1)?)?;
    key_on(line).into_iter().next()
}

/// The key a serde message names in backquotes (``unknown field `lamda` ``), if any.
fn key_in(message: &str) -> Option<&str> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(&message[start..start + len])
}
