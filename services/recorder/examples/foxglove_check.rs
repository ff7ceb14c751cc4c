//! Decode every Foxglove message of recordings with the protobuf type its schema names, and
//! print, per channel, the schema, the message count and the first message's frame id. Exits
//! non-zero if a message does not decode or a schema is not one of Foxglove's.
//!
//! cargo run -p egoradar-recorder --example foxglove_check -- REC.mcap [MORE.mcap ...]

use foxglove::messages as fg;
use prost::Message;
use std::collections::BTreeMap;

/// Decode `data` as the schema `name`; the frame id if the type has one.
fn decode(name: &str, data: &[u8]) -> Result<String, String> {
    fn d<M: Message + Default>(data: &[u8]) -> Result<M, String> {
        M::decode(data).map_err(|e| e.to_string())
    }
    Ok(match name {
        "foxglove.PointCloud" => d::<fg::PointCloud>(data)?.frame_id,
        "foxglove.SceneUpdate" => d::<fg::SceneUpdate>(data)?
            .entities
            .first()
            .map(|e| e.frame_id.clone())
            .unwrap_or_default(),
        "foxglove.RawImage" => d::<fg::RawImage>(data)?.frame_id,
        "foxglove.Grid" => d::<fg::Grid>(data)?.frame_id,
        "foxglove.PoseInFrame" => d::<fg::PoseInFrame>(data)?.frame_id,
        "foxglove.PosesInFrame" => d::<fg::PosesInFrame>(data)?.frame_id,
        "foxglove.FrameTransform" => {
            let t = d::<fg::FrameTransform>(data)?;
            format!("{} -> {}", t.parent_frame_id, t.child_frame_id)
        }
        "foxglove.Log" => d::<fg::Log>(data)?.name,
        other => return Err(format!("not a schema this recorder writes: {other}")),
    })
}

fn main() {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    if paths.is_empty() {
        eprintln!("usage: foxglove_check REC.mcap [MORE.mcap ...]");
        std::process::exit(2);
    }
    let mut failed = false;
    for path in &paths {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                eprintln!("{path}: {e}");
                failed = true;
                continue;
            }
        };
        let stream = match mcap::MessageStream::new(&bytes) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{path}: {e}");
                failed = true;
                continue;
            }
        };
        // topic -> (schema, count, first frame id, frame ids seen)
        let mut seen: BTreeMap<String, (String, u64, String)> = BTreeMap::new();
        let mut raw = 0u64;
        for m in stream {
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("{path}: stopped reading: {e}");
                    failed = true;
                    break;
                }
            };
            if !m.channel.topic.starts_with("/foxglove/") {
                raw += 1;
                continue;
            }
            let schema = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            match decode(&schema, &m.data) {
                Ok(frame) => {
                    let e = seen
                        .entry(m.channel.topic.clone())
                        .or_insert_with(|| (schema.clone(), 0, frame));
                    e.1 += 1;
                }
                Err(e) => {
                    eprintln!("{path}: {} message {}: {e}", m.channel.topic, m.sequence);
                    failed = true;
                }
            }
        }
        println!("{path}: {raw} raw messages; Foxglove channels:");
        for (topic, (schema, n, frame)) in &seen {
            println!("  {topic:<40} {schema:<24} {n:>6}  {frame}");
        }
    }
    if failed {
        std::process::exit(1);
    }
}
