//! Errors of the launcher: every launch-file error says where it comes from.

use std::fmt;
use std::io;
use std::path::PathBuf;
use std::sync::Arc;

/// Where a piece of the effective launch description was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// 1-based line and column in the launch file.
    File { line: usize, column: usize },
    /// Written on the command line by this `--set` argument.
    Override(Box<str>),
    /// Nowhere in particular (a default, or the file as a whole).
    Unknown,
}

/// A file name plus an [`Origin`] inside it; displays as `file:line:col`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    /// Shared: every error of one file names the same file.
    pub file: Arc<str>,
    pub origin: Origin,
}

impl Location {
    /// The 1-based line in the launch file, if the thing came from the file.
    pub fn line(&self) -> Option<usize> {
        match self.origin {
            Origin::File { line, .. } => Some(line),
            _ => None,
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.origin {
            Origin::File { line, column } => write!(f, "{}:{line}:{column}", self.file),
            Origin::Override(arg) => write!(f, "{} (--set {arg})", self.file),
            Origin::Unknown => write!(f, "{}", self.file),
        }
    }
}

/// Everything that can go wrong loading a launch file or running it.
///
/// Failures *of the pipeline* (a process that keeps crashing, one that never
/// becomes ready) are not errors: they are reported in
/// [`crate::RunOutcome`] after everything has been stopped and the summary
/// written. `LaunchError` is for a launch file that cannot be used and for a run
/// that cannot be set up at all.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("cannot read launch file {}: {source}", path.display())]
    Read { path: PathBuf, source: io::Error },

    #[error("{at}: TOML syntax error: {message}")]
    Syntax { at: Location, message: String },

    #[error("{at}: missing [launch] table (it needs at least `name = \"...\"`)")]
    MissingLaunchTable { at: Location },

    #[error("{at}: missing required field `{field}`")]
    MissingField { at: Location, field: String },

    #[error("{at}: unknown key `{key}` in {table} (expected one of: {})", expected.join(", "))]
    UnknownKey {
        at: Location,
        table: String,
        key: String,
        expected: Vec<String>,
    },

    #[error("{at}: invalid value for `{field}`: {message}")]
    InvalidValue {
        at: Location,
        field: String,
        message: String,
    },

    #[error("{at}: no processes: add at least one [process.<name>] table")]
    NoProcesses { at: Location },

    #[error(
        "{at}: process `{process}` uses unknown service `{service}` (known services: {})",
        known.join(", ")
    )]
    UnknownService {
        at: Location,
        process: String,
        service: String,
        known: Vec<String>,
    },

    #[error(
        "{at}: process `{process}` starts after `{dependency}`, which is not a process of this launch file (processes: {})",
        known.join(", ")
    )]
    UnknownDependency {
        at: Location,
        process: String,
        dependency: String,
        known: Vec<String>,
    },

    #[error(
        "{at}: dependency cycle in `after`: {} (each process starts after the next one)",
        cycle.join(" -> ")
    )]
    DependencyCycle { at: Location, cycle: Vec<String> },

    #[error("malformed --set `{arg}`: {message}")]
    BadOverride { arg: String, message: String },

    #[error(
        "--set `{arg}`: no process named `{process}` in {file} (processes: {})",
        known.join(", ")
    )]
    OverrideUnknownProcess {
        arg: String,
        file: String,
        process: String,
        known: Vec<String>,
    },

    #[error("invalid domain `{domain}`: {message}")]
    InvalidDomain { domain: String, message: String },

    #[error(
        "domain `{domain}` is already used by a running launcher (pid {pid}, run directory {})",
        run_dir.display()
    )]
    DomainInUse {
        domain: String,
        pid: u32,
        run_dir: PathBuf,
    },

    #[error("{context}: {source}")]
    Io { context: String, source: io::Error },
}

impl LaunchError {
    /// The location in the launch file, for errors that have one.
    pub fn location(&self) -> Option<&Location> {
        match self {
            LaunchError::Syntax { at, .. }
            | LaunchError::MissingLaunchTable { at }
            | LaunchError::MissingField { at, .. }
            | LaunchError::UnknownKey { at, .. }
            | LaunchError::InvalidValue { at, .. }
            | LaunchError::NoProcesses { at }
            | LaunchError::UnknownService { at, .. }
            | LaunchError::UnknownDependency { at, .. }
            | LaunchError::DependencyCycle { at, .. } => Some(at),
            _ => None,
        }
    }

    pub(crate) fn io(context: impl Into<String>, source: io::Error) -> Self {
        LaunchError::Io {
            context: context.into(),
            source,
        }
    }
}
