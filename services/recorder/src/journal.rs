//! A process's journal: the messages it took, in the order it took them, appended to a file
//! as they come, so that a restarted process replays them into the same code and has the
//! state it had (the optimiser's pose graph, its loop detector's history). Each record is a
//! tag, the body length and the message's exact bytes (header then elements, as in the raw
//! MCAP channels); a record cut short by a crash ends the journal, nothing before it is lost.

use crate::channel::{decode_message_body, message_bytes};
use crate::RecorderError;
use egoradar_types::topics::Topic;
use std::io::{Read, Write};
use std::path::Path;

/// Bodies larger than this are not a journal's: the file is damaged.
const MAX_BODY: usize = 256 << 20;

/// One journalled message: its tag (which input it was) and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JournalRecord {
    pub tag: u8,
    pub body: Vec<u8>,
}

impl JournalRecord {
    /// The message, if it is one of topic `T`.
    pub fn decode<T: Topic>(&self) -> Result<(T::Header, Vec<T::Element>), String> {
        decode_message_body::<T>(&self.body)
    }
}

/// An append-only journal file.
pub struct Journal {
    file: std::fs::File,
    path: std::path::PathBuf,
    scratch: Vec<u8>,
}

impl Journal {
    /// Open (or create) the journal at `path` and read back what an earlier instance wrote.
    /// A torn last record (the crash came mid-write) is cut off, so appending goes on from
    /// the last whole record.
    pub fn open(path: &Path) -> Result<(Self, Vec<JournalRecord>), RecorderError> {
        let io = |e: std::io::Error| RecorderError::Io {
            path: path.to_path_buf(),
            source: e,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let (records, whole) = parse(&bytes);
        if whole < bytes.len() {
            tracing::warn!(
                "journal {}: {} bytes of a torn last record dropped",
                path.display(),
                bytes.len() - whole
            );
            file.set_len(whole as u64).map_err(io)?;
        }
        Ok((
            Self {
                file,
                path: path.to_path_buf(),
                scratch: Vec::new(),
            },
            records,
        ))
    }

    /// Append one message of topic `T` under `tag`, written through to the file.
    pub fn append<T: Topic>(
        &mut self,
        tag: u8,
        header: &T::Header,
        elements: &[T::Element],
    ) -> Result<(), RecorderError> {
        let body = message_bytes::<T>(header, elements)?;
        self.scratch.clear();
        self.scratch.push(tag);
        self.scratch
            .extend_from_slice(&(body.len() as u32).to_le_bytes());
        self.scratch.extend_from_slice(&body);
        // One write: a crash leaves a whole record or a torn last one, never a torn middle.
        self.file
            .write_all(&self.scratch)
            .map_err(|e| RecorderError::Io {
                path: self.path.clone(),
                source: e,
            })
    }
}

/// The whole records of `bytes`, and how many bytes they span.
fn parse(bytes: &[u8]) -> (Vec<JournalRecord>, usize) {
    let mut records = Vec::new();
    let mut at = 0;
    while let Some(head) = bytes.get(at..at + 5) {
        let len = u32::from_le_bytes([head[1], head[2], head[3], head[4]]) as usize;
        if len > MAX_BODY {
            break;
        }
        let Some(body) = bytes.get(at + 5..at + 5 + len) else {
            break;
        };
        records.push(JournalRecord {
            tag: head[0],
            body: body.to_vec(),
        });
        at += 5 + len;
    }
    (records, at)
}

#[cfg(test)]
mod tests {
    use super::*;
    use egoradar_types::msg::{OdometryHeader, OdometryStep};
    use egoradar_types::topics::Odometry;

    fn step(k: u64) -> OdometryStep {
        OdometryStep {
            from_stamp_ns: k,
            to_stamp_ns: k + 1,
            dx_m: k as f64 * 0.1,
            ..OdometryStep::default()
        }
    }

    #[test]
    fn a_reopened_journal_gives_back_every_message_and_appends_after_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state/optimiser.journal");
        let (mut j, old) = Journal::open(&path).unwrap();
        assert!(old.is_empty());
        for k in 0..3 {
            let mut h = OdometryHeader::default();
            h.stream.stamp_ns = k + 1;
            j.append::<Odometry>(7, &h, &[step(k)]).unwrap();
        }
        drop(j);
        let (mut j, old) = Journal::open(&path).unwrap();
        assert_eq!(old.len(), 3);
        let (h, steps) = old[2].decode::<Odometry>().unwrap();
        assert_eq!((old[2].tag, h.stream.stamp_ns), (7, 3));
        assert_eq!(steps, vec![step(2)]);
        j.append::<Odometry>(8, &OdometryHeader::default(), &[])
            .unwrap();
        drop(j);
        assert_eq!(Journal::open(&path).unwrap().1.len(), 4);
    }

    #[test]
    fn a_record_torn_by_a_crash_is_cut_off_and_the_rest_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j");
        let (mut j, _) = Journal::open(&path).unwrap();
        j.append::<Odometry>(1, &OdometryHeader::default(), &[step(0)])
            .unwrap();
        drop(j);
        let whole = std::fs::metadata(&path).unwrap().len();
        // Half of a second record.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(&[1, 200, 0, 0, 0, 9, 9]).unwrap();
        drop(f);
        let (mut j, old) = Journal::open(&path).unwrap();
        assert_eq!(old.len(), 1);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), whole);
        j.append::<Odometry>(2, &OdometryHeader::default(), &[step(1)])
            .unwrap();
        drop(j);
        let (_, old) = Journal::open(&path).unwrap();
        assert_eq!(old.iter().map(|r| r.tag).collect::<Vec<_>>(), vec![1, 2]);
    }
}
