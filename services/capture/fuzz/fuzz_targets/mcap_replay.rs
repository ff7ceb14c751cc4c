//! Arbitrary bytes as a recording, through the lenient MCAP reader that replay and the
//! capture's `mcap` source use: it must report where a damaged file stops, never panic.
#![no_main]

use egoradar_recorder::read_recording_with;
use libfuzzer_sys::fuzz_target;
use std::io::Write;

fuzz_target!(|data: &[u8]| {
    // The reader takes a path (recordings are files); one scratch file per fuzzing process.
    let path = std::env::temp_dir().join(format!("egoradar-fuzz-{}.mcap", std::process::id()));
    let Ok(mut f) = std::fs::File::create(&path) else {
        return;
    };
    if f.write_all(data).is_err() {
        return;
    }
    drop(f);
    let mut bytes = 0usize;
    if let Ok(report) = read_recording_with(&path, |m| bytes += m.data.len()) {
        if let Some((offset, _)) = report.stopped_at {
            assert!(
                offset <= data.len() as u64,
                "stopped past the end of the file"
            );
        }
        assert!(
            bytes <= data.len() * 64,
            "more message bytes than any compression could hold"
        );
    }
});
