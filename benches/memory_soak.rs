//! Memory over a 10-minute simulated run: every process reports its private resident memory
//! (RssAnon + RssFile: shared memory excluded) on the health topic each second; the recorder
//! writes those reports to MCAP; this reads them back and prints, per process, the resident
//! memory after warm-up and at the end, and the growth (target < 5 %).
//!
//! `cargo bench --bench memory_soak` (release). 10 min at 1 km/h is 166.7 m and 6000 frames at
//! 10 Hz, run lossless (as fast as the slowest subscriber allows), cubes recorded too.

use egoradar_recorder::read_recording;
use egoradar_types::msg::{name32_str, HealthHeader};
use std::collections::BTreeMap;
use std::process::Command;

fn main() {
    let minutes: f64 = std::env::var("SOAK_MINUTES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("soak");
    let distance = minutes * 60.0 / 3.6;
    let launch =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/wheelchair-1kmh.toml");
    let started = std::time::Instant::now();
    let status = Command::new(env!("CARGO_BIN_EXE_egoradar"))
        .arg("launch")
        .arg(&launch)
        .arg("--run-dir")
        .arg(&run_dir)
        .arg("--set")
        .arg(format!("capture.distance_m={distance}"))
        .env("RUST_LOG", "warn")
        .status()
        .unwrap();
    assert!(status.success(), "the soak run failed");
    let wall = started.elapsed().as_secs_f64();

    let report = read_recording(&run_dir.join("recording.mcap")).unwrap();
    let mut series: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
    let mut frames = 0;
    for m in &report.messages {
        if m.topic.ends_with("/cube") {
            frames += 1;
        }
        if m.topic.ends_with("/health") && m.data.len() >= size_of::<HealthHeader>() {
            // SAFETY: the message starts with the exact bytes of a HealthHeader (raw channel);
            // read_unaligned copies them out of the unaligned Vec.
            let h: HealthHeader = unsafe { std::ptr::read_unaligned(m.data.as_ptr().cast()) };
            series
                .entry(name32_str(&h.process).to_string())
                .or_default()
                .push((m.log_time, h.rss_private_bytes));
        }
    }
    println!("memory soak: {frames} simulated frames ({minutes} min of sensor time) in {wall:.0} s of wall time");
    println!(
        "{:<10} {:>8} {:>16} {:>14} {:>14} {:>9}",
        "process", "reports", "after warm-up", "at the end", "peak", "growth"
    );
    for (process, points) in &series {
        // Warm-up: the first tenth of the run (buffers sized, writer pool filled).
        let warm = points[points.len() / 10].1 as f64;
        let end = points.last().unwrap().1 as f64;
        let at = |f: f64| points[((points.len() - 1) as f64 * f) as usize].1 as f64 / 1048576.0;
        println!(
            "{:<10} {:>8} {:>12.1} MiB {:>6.1} MiB {:>6.1} MiB {:>6.1} MiB {:>10.1} MiB {:>8.2}%",
            process,
            points.len(),
            warm / 1048576.0,
            at(0.25),
            at(0.5),
            at(0.75),
            end / 1048576.0,
            100.0 * (end - warm) / warm
        );
    }
}
