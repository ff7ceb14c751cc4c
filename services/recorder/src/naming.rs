//! Output file names: `<base>.mcap` for a single unsplit file in a fresh directory, otherwise
//! `<base>_NNN.mcap` numbered after the highest existing one. Files are created with
//! `create_new`, so an existing file is never overwritten, even by a racing recorder.

use std::fs::{File, OpenOptions};
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

/// Create the next output file in `dir`.
pub(crate) fn create_next(
    dir: &Path,
    base: &str,
    splitting: bool,
) -> std::io::Result<(PathBuf, File)> {
    std::fs::create_dir_all(dir)?;
    if !splitting {
        let plain = dir.join(format!("{base}.mcap"));
        // The plain name counts as index 000, so a second run goes on at 001.
        if let Some(f) = try_create(&plain)? {
            return Ok((plain, f));
        }
    }
    let first = next_index(dir, base)?;
    // Bounded: each failure means a file appeared under our feet; give up after many.
    for index in first..first.saturating_add(10_000) {
        let path = dir.join(format!("{base}_{index:03}.mcap"));
        if let Some(f) = try_create(&path)? {
            return Ok((path, f));
        }
    }
    Err(std::io::Error::new(
        ErrorKind::AlreadyExists,
        format!("no free `{base}_NNN.mcap` name in {}", dir.display()),
    ))
}

fn try_create(path: &Path) -> std::io::Result<Option<File>> {
    match OpenOptions::new().write(true).create_new(true).open(path) {
        Ok(f) => Ok(Some(f)),
        Err(e) if e.kind() == ErrorKind::AlreadyExists => Ok(None),
        Err(e) => Err(e),
    }
}

/// One past the highest index in use (`<base>.mcap` counts as 0); 0 in an empty directory.
/// Gaps are not refilled, so names sort in recording order.
fn next_index(dir: &Path, base: &str) -> std::io::Result<u64> {
    let mut next = 0u64;
    for entry in std::fs::read_dir(dir)? {
        let name = entry?.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(stem) = name.strip_suffix(".mcap") else {
            continue;
        };
        let used = if stem == base {
            Some(0)
        } else {
            stem.strip_prefix(base)
                .and_then(|r| r.strip_prefix('_'))
                .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|d| d.parse::<u64>().ok())
        };
        if let Some(i) = used {
            next = next.max(i.saturating_add(1));
        }
    }
    Ok(next)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name(p: &Path) -> &str {
        p.file_name().unwrap().to_str().unwrap()
    }

    #[test]
    fn plain_then_numbered_and_never_overwrites() {
        let d = tempfile::tempdir().unwrap();
        let (a, _) = create_next(d.path(), "recording", false).unwrap();
        std::fs::write(&a, b"keep").unwrap();
        let (b, _) = create_next(d.path(), "recording", false).unwrap();
        let (c, _) = create_next(d.path(), "recording", true).unwrap();
        assert_eq!(
            [name(&a), name(&b), name(&c)],
            ["recording.mcap", "recording_001.mcap", "recording_002.mcap"]
        );
        assert_eq!(std::fs::read(&a).unwrap(), b"keep");
    }

    #[test]
    fn splitting_starts_at_000_and_ignores_other_names() {
        let d = tempfile::tempdir().unwrap();
        for other in [
            "other_007.mcap",
            "recording_x.mcap",
            "recording_005.txt",
            "recordingz_9.mcap",
        ] {
            std::fs::write(d.path().join(other), b"").unwrap();
        }
        let (a, _) = create_next(d.path(), "recording", true).unwrap();
        assert_eq!(name(&a), "recording_000.mcap");
        std::fs::write(d.path().join("recording_041.mcap"), b"").unwrap();
        let (b, _) = create_next(d.path(), "recording", false).unwrap();
        assert_eq!(name(&b), "recording.mcap");
        let (c, _) = create_next(d.path(), "recording", false).unwrap();
        assert_eq!(name(&c), "recording_042.mcap");
    }
}
