//! Checkpoints: the small state a process needs to resume after a restart (the capture's next
//! frame, the matcher's last published pose), written into the run directory as JSON and
//! replaced atomically (write a temporary file, rename), so a crash mid-write leaves the
//! previous checkpoint whole.

use anyhow::{Context, Result};
use serde::{de::DeserializeOwned, Serialize};
use std::path::{Path, PathBuf};

/// Where a run's checkpoints live, one file per process.
pub const STATE_DIR: &str = "state";

/// One process's checkpoint file, `<run_dir>/state/<process>.json`.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    path: PathBuf,
    tmp: PathBuf,
}

impl Checkpoint {
    pub fn new(run_dir: &Path, process: &str) -> Self {
        let dir = run_dir.join(STATE_DIR);
        Self {
            path: dir.join(format!("{process}.json")),
            tmp: dir.join(format!(".{process}.json.tmp")),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The state an earlier instance of this process saved in this run, if any. A checkpoint
    /// that does not parse is an error (the caller says it cannot resume), not a silent
    /// fresh start.
    pub fn load<T: DeserializeOwned>(&self) -> Result<Option<T>> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("reading {}", self.path.display())),
        };
        serde_json::from_str(&text)
            .map(Some)
            .with_context(|| format!("checkpoint {} does not parse", self.path.display()))
    }

    /// Replace the checkpoint with `state`.
    pub fn save<T: Serialize>(&self, state: &T) -> Result<()> {
        let text = serde_json::to_string(state).context("serialising a checkpoint")?;
        if let Some(dir) = self.path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&self.tmp, text)
            .with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path)
            .with_context(|| format!("replacing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct State {
        next_frame: u64,
        pose: [f64; 3],
    }

    #[test]
    fn a_saved_state_loads_back_and_a_missing_one_is_none() {
        let dir = tempfile::tempdir().unwrap();
        let cp = Checkpoint::new(dir.path(), "capture");
        assert_eq!(cp.load::<State>().unwrap(), None);
        let s = State {
            next_frame: 42,
            pose: [1.5, -2.0, 0.25],
        };
        cp.save(&s).unwrap();
        cp.save(&State {
            next_frame: 43,
            ..s
        })
        .unwrap();
        assert_eq!(cp.load::<State>().unwrap().unwrap().next_frame, 43);
        assert!(cp.path().ends_with("state/capture.json"));
    }

    #[test]
    fn a_damaged_checkpoint_is_an_error_not_a_fresh_start() {
        let dir = tempfile::tempdir().unwrap();
        let cp = Checkpoint::new(dir.path(), "matcher");
        std::fs::create_dir_all(dir.path().join(STATE_DIR)).unwrap();
        std::fs::write(cp.path(), "{\"next_frame\": 4").unwrap();
        let err = cp.load::<State>().unwrap_err();
        assert!(format!("{err:#}").contains("does not parse"), "{err:#}");
    }
}
