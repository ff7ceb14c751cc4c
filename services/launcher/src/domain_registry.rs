//! Registry of running pipelines: one JSON file per iceoryx2 domain, so that
//! tools (a viewer, `egoradar ps`, a replay) can find what is running and two
//! launchers never share a domain.
//!
//! Files live in `$EGORADAR_REGISTRY_DIR`, or `/tmp/egoradar/domains`.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use nix::errno::Errno;
use nix::sys::signal::kill;
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};

/// Environment variable overriding the registry directory.
pub const REGISTRY_DIR_ENV: &str = "EGORADAR_REGISTRY_DIR";
/// Registry directory when the variable is not set.
pub const DEFAULT_REGISTRY_DIR: &str = "/tmp/egoradar/domains";

/// One running pipeline.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DomainEntry {
    pub domain: String,
    /// The launcher's pid.
    pub pid: u32,
    /// `[launch] name`.
    pub launch: String,
    pub sensor: String,
    pub run_dir: PathBuf,
    /// RFC 3339 UTC.
    pub started_at: String,
}

/// The registry directory: `$EGORADAR_REGISTRY_DIR` or the default.
pub fn registry_dir() -> PathBuf {
    match std::env::var_os(REGISTRY_DIR_ENV) {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => PathBuf::from(DEFAULT_REGISTRY_DIR),
    }
}

/// Is a domain name usable as an iceoryx2 prefix and as a file name?
pub fn valid_domain(domain: &str) -> bool {
    !domain.is_empty()
        && domain.len() <= 100
        && !domain.starts_with('.')
        && domain
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// Whether a process with this pid exists (EPERM means it does, owned by someone else).
pub fn pid_alive(pid: u32) -> bool {
    let Ok(raw) = i32::try_from(pid) else {
        return false;
    };
    if raw <= 0 {
        return false;
    }
    matches!(kill(Pid::from_raw(raw), None), Ok(()) | Err(Errno::EPERM))
}

/// Removes the registry file when dropped.
#[derive(Debug)]
pub struct Registration {
    path: PathBuf,
}

impl Registration {
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Registration {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// Why a domain could not be registered.
#[derive(Debug)]
pub enum RegisterError {
    /// Another live launcher holds this domain.
    InUse(Box<DomainEntry>),
    Io(io::Error),
}

/// Writes `<dir>/<domain>.json`. A file left by a dead launcher is replaced; one
/// held by a live launcher (other than this process) is refused.
pub fn register(dir: &Path, entry: &DomainEntry) -> Result<Registration, RegisterError> {
    if !valid_domain(&entry.domain) {
        return Err(RegisterError::Io(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("invalid domain name `{}`", entry.domain),
        )));
    }
    fs::create_dir_all(dir).map_err(RegisterError::Io)?;
    let path = dir.join(format!("{}.json", entry.domain));
    if let Some(existing) = read_entry(&path) {
        if existing.pid != entry.pid && pid_alive(existing.pid) {
            return Err(RegisterError::InUse(Box::new(existing)));
        }
    }
    let json =
        serde_json::to_string_pretty(entry).map_err(|e| RegisterError::Io(io::Error::other(e)))?;
    // Write then rename, so readers never see half a file.
    let tmp = dir.join(format!(".{}.{}.tmp", entry.domain, std::process::id()));
    fs::write(&tmp, json).map_err(RegisterError::Io)?;
    fs::rename(&tmp, &path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        RegisterError::Io(e)
    })?;
    Ok(Registration { path })
}

fn read_entry(path: &Path) -> Option<DomainEntry> {
    let text = fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

/// Live pipelines registered in [`registry_dir`]; stale files are removed.
pub fn list_live_domains() -> Vec<DomainEntry> {
    list_live_domains_in(&registry_dir())
}

/// Live pipelines registered in `dir`, sorted by domain; files whose launcher
/// is gone are removed. Unreadable files are skipped.
pub fn list_live_domains_in(dir: &Path) -> Vec<DomainEntry> {
    let Ok(read) = fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut live = Vec::new();
    for entry in read.flatten() {
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some("json") {
            continue;
        }
        let Some(e) = read_entry(&path) else {
            tracing::debug!(file = %path.display(), "skipping unreadable domain registry file");
            continue;
        };
        if pid_alive(e.pid) {
            live.push(e);
        } else {
            tracing::debug!(domain = %e.domain, pid = e.pid, "removing stale domain registry file");
            let _ = fs::remove_file(&path);
        }
    }
    live.sort_by(|a, b| a.domain.cmp(&b.domain));
    live
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(domain: &str, pid: u32) -> DomainEntry {
        DomainEntry {
            domain: domain.to_owned(),
            pid,
            launch: "test".to_owned(),
            sensor: "radar0".to_owned(),
            run_dir: PathBuf::from("/tmp/run"),
            started_at: "2024-01-01T00:00:00Z".to_owned(),
        }
    }

    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    #[test]
    fn register_list_and_remove() {
        let dir = tempfile::tempdir().unwrap();
        let me = std::process::id();
        let reg = register(dir.path(), &entry("egoradar-a", me)).unwrap();
        assert!(reg.path().exists());
        let live = list_live_domains_in(dir.path());
        assert_eq!(live, vec![entry("egoradar-a", me)]);
        drop(reg);
        assert!(list_live_domains_in(dir.path()).is_empty());
    }

    #[test]
    fn stale_entries_are_removed_and_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let dead = dead_pid();
        let stale = dir.path().join("egoradar-b.json");
        fs::write(
            &stale,
            serde_json::to_string(&entry("egoradar-b", dead)).unwrap(),
        )
        .unwrap();
        assert!(list_live_domains_in(dir.path()).is_empty());
        assert!(!stale.exists());

        // A dead holder does not block registration.
        fs::write(
            &stale,
            serde_json::to_string(&entry("egoradar-b", dead)).unwrap(),
        )
        .unwrap();
        let _reg = register(dir.path(), &entry("egoradar-b", std::process::id())).unwrap();
        assert_eq!(list_live_domains_in(dir.path()).len(), 1);
    }

    #[test]
    fn live_holder_blocks_registration() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("sleep")
            .arg("5")
            .spawn()
            .unwrap();
        fs::write(
            dir.path().join("egoradar-c.json"),
            serde_json::to_string(&entry("egoradar-c", child.id())).unwrap(),
        )
        .unwrap();
        let r = register(dir.path(), &entry("egoradar-c", std::process::id()));
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(matches!(r, Err(RegisterError::InUse(e)) if e.pid == child.id()));
    }

    #[test]
    fn domain_names() {
        assert!(valid_domain("egoradar-test_1.x"));
        assert!(!valid_domain(""));
        assert!(!valid_domain("a/b"));
        assert!(!valid_domain(".hidden"));
    }
}
