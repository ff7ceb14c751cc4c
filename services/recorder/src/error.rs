//! The recorder's one error type. Every variant that touches the disk names the path.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// A configuration field is out of range.
    #[error("recorder config: `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: MCAP: {source}", path.display())]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    /// The file is not MCAP at all (bad magic, or no valid header record).
    #[error("{}: not an MCAP file: {reason}", path.display())]
    NotMcap { path: PathBuf, reason: String },
    /// A channel spec was refused (e.g. a topic added twice with different layouts).
    #[error("{}: channel `{topic}`: {reason}", path.display())]
    BadChannel {
        path: PathBuf,
        topic: String,
        reason: String,
    },
    /// A message does not fit its channel's layout.
    #[error("{}: message on `{topic}`: {reason}", path.display())]
    BadMessage {
        path: PathBuf,
        topic: String,
        reason: String,
    },
    #[error("{}: unknown channel id {id}", path.display())]
    UnknownChannel { path: PathBuf, id: u32 },
    /// A type without a verified padding-free layout; its bytes cannot be taken safely.
    #[error("type `{type_name}` ({size} bytes) has no verified padding-free layout")]
    UnverifiedLayout { type_name: String, size: usize },
    /// The writer thread's queue was full: the message was dropped and counted.
    #[error("{}: recorder queue full, message dropped", path.display())]
    QueueFull { path: PathBuf },
    /// The writer thread has stopped (after an error, or during shutdown).
    #[error("{}: recorder writer thread stopped: {reason}", path.display())]
    WriterStopped { path: PathBuf, reason: String },
}

impl RecorderError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn mcap(path: impl Into<PathBuf>, source: mcap::McapError) -> Self {
        Self::Mcap {
            path: path.into(),
            source,
        }
    }
}
