//! Re-run the optimiser's loop closing on a run's recording (its keypoints, odometry and
//! descriptors), with changed settings, and score it against the ground truth: odometry and
//! loop-closed ATE_yaw, loops by detector, precision and recall. A warehouse flight re-runs in
//! seconds instead of re-simulating the radar.
//!
//! ```text
//! cargo run --release --example loop_closure_offline -- RUN_DIR [--export FILE] [--quiet] [--truth] [key=value ...]
//! ```
//! Each accepted edge is printed with its error against the ground truth; `--truth` also
//! prints the true relative pose of every rejected place candidate next to why it was
//! rejected.
//! `key=value` are TOML lines of the optimiser's section (`place.min_score=0.4`,
//! `loops.min_run=50`). `--export FILE` writes the inputs as the compact sequence text that
//! `egoradar_optimiser::offline` replays (the tests' data).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use egoradar_optimiser::offline::{format_sequence, ground_truth, kind_name, replay, Record};
use egoradar_optimiser::ClosureConfig;
use egoradar_recorder::{read_recording_with, RecordedMessage, TypedReader};
use egoradar_types::topics::{
    parse_service_name, Descriptor, GroundTruth, Keypoints, Odometry, Topic,
};
use egoradar_types::Se2;

fn add(reader: &mut TypedReader, m: &RecordedMessage, out: &mut Vec<Record>) -> Result<(), String> {
    let Some((_, topic)) = parse_service_name(m.topic.trim_start_matches('/')) else {
        return Ok(());
    };
    match topic {
        t if t == Keypoints::NAME => {
            if let Some((h, k)) = reader.decode::<Keypoints>(m)? {
                if !h.stream.is_end_of_stream() {
                    let pts = k.iter().map(|k| [k.x_m as f64, k.y_m as f64]).collect();
                    out.push(Record::Keypoints(h.stream.stamp_ns, pts));
                }
            }
        }
        t if t == Odometry::NAME => {
            if let Some((h, steps)) = reader.decode::<Odometry>(m)? {
                if !h.stream.is_end_of_stream() {
                    out.extend(steps.into_iter().map(Record::Odometry));
                }
            }
        }
        t if t == Descriptor::NAME => {
            if let Some((h, d)) = reader.decode::<Descriptor>(m)? {
                if !h.stream.is_end_of_stream() {
                    out.push(Record::Descriptor(h.stream.stamp_ns, d));
                }
            }
        }
        t if t == GroundTruth::NAME => {
            if let Some((h, g)) = reader.decode::<GroundTruth>(m)? {
                if !h.stream.is_end_of_stream() {
                    for p in g {
                        out.push(Record::GroundTruth(
                            p.stamp_ns,
                            Se2::new(p.x_m, p.y_m, p.yaw_rad),
                        ));
                    }
                }
            }
        }
        _ => {}
    }
    Ok(())
}

fn main() -> Result<()> {
    let usage =
        "usage: loop_closure_offline RUN_DIR [--export FILE] [--quiet] [--truth] [key=value ...]";
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().context(usage)?);
    let (mut export, mut quiet, mut settings) = (None, false, Vec::new());
    let mut truth_of_candidates = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--export" => export = Some(PathBuf::from(args.next().context(usage)?)),
            "--quiet" => quiet = true,
            "--truth" => truth_of_candidates = true,
            _ => settings.push(a),
        }
    }
    // The run's own optimiser section, with the overrides on top.
    let mut table: toml::Table = match std::fs::read_to_string(dir.join("config/optimiser.toml")) {
        Ok(text) => text.parse().context("config/optimiser.toml")?,
        Err(_) => toml::Table::new(),
    };
    for s in &settings {
        let (k, v) = s.split_once('=').context(usage)?;
        let value = format!("v = {v}")
            .parse::<toml::Table>()
            .with_context(|| format!("value of {k}"))?
            .remove("v")
            .context("no value")?;
        let parts: Vec<&str> = k.split('.').collect();
        let mut t = &mut table;
        for p in &parts[..parts.len() - 1] {
            t = t
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .context("not a table")?;
        }
        t.insert(parts[parts.len() - 1].to_string(), value);
    }
    let cfg: ClosureConfig = toml::Value::Table(table)
        .try_into()
        .context("optimiser settings")?;
    let mut records = Vec::new();
    let mut failure = None;
    let recording = dir.join("recording.mcap");
    let mut reader = TypedReader::default();
    read_recording_with(&recording, |m| {
        if let Err(e) = add(&mut reader, &m, &mut records) {
            failure.get_or_insert(e);
        }
    })?;
    if let Some(f) = failure {
        bail!("{}: {f}", recording.display());
    }
    if let Some(path) = export {
        std::fs::write(&path, format_sequence(&records))?;
        eprintln!("{} records -> {}", records.len(), path.display());
    }
    let r = replay(&records, &cfg)?;
    if !quiet {
        let truth = ground_truth(&records);
        for n in &r.notes {
            println!("{n}");
        }
        if truth_of_candidates {
            for n in &r.notes {
                let Some(rest) = n.strip_prefix("place candidate ") else {
                    continue;
                };
                let mut it = rest.split_whitespace();
                let (Some(m), _, Some(q)) = (it.next(), it.next(), it.next()) else {
                    continue;
                };
                let (Ok(m), Ok(q)) = (m.parse::<usize>(), q.parse::<usize>()) else {
                    continue;
                };
                let (Some(a), Some(b)) = (
                    r.stamps.get(m).and_then(|s| truth.get(s)),
                    r.stamps.get(q).and_then(|s| truth.get(s)),
                ) else {
                    continue;
                };
                let t = a.inverse().compose(b);
                println!(
                    "truth {m} -> {q}: ({:.2}, {:.2}, {:.1}°) | {}",
                    t.x,
                    t.y,
                    t.yaw.to_degrees(),
                    &rest[rest.find("rejected").unwrap_or(0)..]
                );
            }
        }
        for l in &r.loops {
            let c = &l.closure;
            // The edge's error against the ground-truth relative pose of its two frames.
            let error = match (truth.get(&c.from_stamp_ns), truth.get(&c.to_stamp_ns)) {
                (Some(a), Some(b)) => {
                    let e = a
                        .inverse()
                        .compose(b)
                        .inverse()
                        .compose(&Se2::new(c.dx_m, c.dy_m, c.dyaw_rad));
                    format!(", error {:.2} m {:.2}°", e.x.hypot(e.y), e.yaw.to_degrees())
                }
                _ => String::new(),
            };
            println!(
                "{:8} {:5} -> {:5} run {:3}: ({:.2}, {:.2}, {:.1}°){error}",
                kind_name(l.kind),
                c.from_seq,
                c.to_seq,
                l.run_length,
                c.dx_m,
                c.dy_m,
                c.dyaw_rad.to_degrees()
            );
        }
    }
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}
