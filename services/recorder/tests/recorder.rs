//! End-to-end tests of the recorder library: write, rotate, crash, read back.

use egoradar_recorder::*;
use egoradar_types::msg::{ComplexI16, CubeHeader, Detection, DetectionsHeader, StreamHeader};
use egoradar_types::topics::{Cube, Detections, RadarConfigTopic, Topic};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn run_metadata() -> BTreeMap<String, String> {
    [
        ("launch", "wheelchair_sim"),
        ("sensor", "radar0"),
        ("radar_config_id", "0x1234abcd"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// Deterministic noise, so tests need no RNG crate.
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// One message as the caller hands it over.
#[derive(Clone, Debug)]
struct Sent {
    topic: String,
    seq: u64,
    publish: u64,
    log: u64,
    header: Vec<u8>,
    elements: Vec<u8>,
}

fn cube(seq: u64, n: usize, noise: &mut Noise) -> (Vec<u8>, Vec<u8>) {
    let h = CubeHeader {
        stream: StreamHeader {
            seq,
            stamp_ns: 1_000 + seq * 100_000_000,
            capture_ns: 0,
            flags: 0,
            count: n as u32,
        },
        config_id: 0x1234abcd,
        n_samples: 16,
        n_rx: 4,
        ..Default::default()
    };
    let e: Vec<ComplexI16> = (0..n)
        .map(|_| {
            let v = noise.next();
            ComplexI16::new(v as i16 >> 4, (v >> 16) as i16 >> 4)
        })
        .collect();
    (
        header_bytes::<Cube>(&h).unwrap().to_vec(),
        element_bytes::<Cube>(&e).unwrap().to_vec(),
    )
}

fn detections(seq: u64, n: usize) -> (Vec<u8>, Vec<u8>) {
    let h = DetectionsHeader {
        stream: StreamHeader {
            seq,
            stamp_ns: 2_000 + seq * 100_000_000,
            capture_ns: 0,
            flags: 0,
            count: n as u32,
        },
        candidates: n as u32 + 3,
        _reserved: 0,
    };
    let e: Vec<Detection> = (0..n)
        .map(|i| Detection {
            range_m: i as f32 * 0.5,
            azimuth_rad: -0.1 * i as f32,
            snr_db: 12.5,
            ..Default::default()
        })
        .collect();
    (
        header_bytes::<Detections>(&h).unwrap().to_vec(),
        element_bytes::<Detections>(&e).unwrap().to_vec(),
    )
}

/// A mixed stream: a config message, then cubes of `cube_elems` samples and detections.
fn workload(frames: u64, cube_elems: usize) -> Vec<Sent> {
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let mut out = Vec::new();
    let toml = b"[radar]\nname = \"sim\"\n".to_vec();
    let ch = egoradar_types::msg::ConfigHeader {
        stream: StreamHeader {
            seq: 0,
            stamp_ns: 5,
            capture_ns: 0,
            flags: 0,
            count: toml.len() as u32,
        },
        config_id: 0x1234abcd,
    };
    out.push(Sent {
        topic: ChannelSpec::for_topic::<RadarConfigTopic>("radar0").topic,
        seq: 0,
        publish: 5,
        log: 10,
        header: header_bytes::<RadarConfigTopic>(&ch).unwrap().to_vec(),
        elements: toml,
    });
    for f in 0..frames {
        let (h, e) = cube(f, cube_elems, &mut noise);
        out.push(Sent {
            topic: "/egoradar/radar0/cube".into(),
            seq: f,
            publish: 1_000 + f * 100_000_000,
            log: 1_500 + f * 100_000_000,
            header: h,
            elements: e,
        });
        let (h, e) = detections(f, (f % 5) as usize);
        out.push(Sent {
            topic: "/egoradar/radar0/detections".into(),
            seq: f,
            publish: 2_000 + f * 100_000_000,
            log: 2_500 + f * 100_000_000,
            header: h,
            elements: e,
        });
    }
    out
}

fn specs() -> Vec<ChannelSpec> {
    vec![
        ChannelSpec::for_topic::<RadarConfigTopic>("radar0"),
        ChannelSpec::for_topic::<Cube>("radar0"),
        ChannelSpec::for_topic::<Detections>("radar0"),
    ]
}

fn record(dir: &Path, cfg: RecorderConfig, msgs: &[Sent]) -> Vec<PathBuf> {
    let mut r = Recorder::create(dir, cfg, run_metadata()).unwrap();
    let ids: BTreeMap<String, ChannelId> = specs()
        .iter()
        .map(|s| (s.topic.clone(), r.add_channel(s).unwrap()))
        .collect();
    for m in msgs {
        r.write(
            ids[&m.topic],
            m.seq,
            m.publish,
            m.log,
            &m.header,
            &m.elements,
        )
        .unwrap();
    }
    assert_eq!(r.stats().messages, msgs.len() as u64);
    r.finish().unwrap()
}

fn assert_same(got: &[RecordedMessage], sent: &[Sent]) {
    assert_eq!(got.len(), sent.len());
    for (g, s) in got.iter().zip(sent) {
        assert_eq!(g.topic, s.topic);
        assert_eq!(g.sequence, s.seq as u32);
        assert_eq!(g.publish_time, s.publish);
        assert_eq!(g.log_time, s.log);
        assert_eq!(g.data.len(), s.header.len() + s.elements.len());
        assert!(
            g.data[..s.header.len()] == s.header[..],
            "header bytes of {}",
            s.topic
        );
        assert!(
            g.data[s.header.len()..] == s.elements[..],
            "element bytes of {}",
            s.topic
        );
    }
}

/// These tests cover the raw layer (bytes, chunks, rotation, truncation) and count every
/// message of a file, so they record the raw channels only; tests/foxglove.rs records both
/// and checks that the raw channels are the same with the Foxglove channels beside them.
fn small_cfg() -> RecorderConfig {
    RecorderConfig {
        chunk_size_bytes: 64 * 1024,
        foxglove: false,
        ..Default::default()
    }
}

#[test]
fn round_trip_exact_bytes_times_and_metadata() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let dir = tempfile::tempdir().unwrap();
        let sent = workload(20, 2048);
        let files = record(
            dir.path(),
            RecorderConfig {
                compression,
                ..small_cfg()
            },
            &sent,
        );
        assert_eq!(files, [dir.path().join("recording.mcap")]);
        let rep = read_recording(&files[0]).unwrap();
        assert!(rep.complete, "{compression:?}: {:?}", rep.stopped_at);
        assert_eq!(rep.stopped_at, None);
        assert_same(&rep.messages, &sent);
        assert_eq!(rep.metadata_named(RUN_METADATA_NAME), Some(&run_metadata()));
        assert_eq!(
            rep.metadata_named(FILE_METADATA_NAME).unwrap()["file_index"],
            "0"
        );

        let cube = rep
            .messages
            .iter()
            .find(|m| m.topic.ends_with("/cube"))
            .unwrap();
        assert_eq!(
            cube.schema_name,
            "egoradar.CubeHeader.v2+egoradar.ComplexI16.v1"
        );
        let spec = ChannelSpec::from_channel_metadata(&cube.topic, &cube.channel_metadata).unwrap();
        assert_eq!(spec, ChannelSpec::for_topic::<Cube>("radar0"));
        assert_eq!(cube.channel_metadata["header_size"], "72");
        assert_eq!(cube.channel_metadata["element_align"], "2");
        let config = &rep.messages[0];
        assert_eq!(config.schema_name, "egoradar.ConfigHeader.v2+u8");

        let counts = count_by_topic(&rep.messages);
        assert_eq!(counts["/egoradar/radar0/cube"], 20);
        assert_eq!(counts["/egoradar/radar0/detections"], 20);
        assert_eq!(counts["/egoradar/radar0/config"], 1);
    }
}

#[test]
fn the_mcap_crate_reads_it_with_summary_and_indexes() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(30, 4096);
    let files = record(dir.path(), small_cfg(), &sent);
    let bytes = std::fs::read(&files[0]).unwrap();

    let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(msgs.len(), sent.len());
    for (m, s) in msgs.iter().zip(&sent) {
        assert_eq!(m.channel.topic, s.topic);
        assert_eq!(m.channel.message_encoding, RAW_ENCODING);
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, RAW_ENCODING);
        assert!(std::str::from_utf8(&schema.data).unwrap().starts_with('{'));
        assert_eq!(m.sequence, s.seq as u32);
        assert_eq!((m.publish_time, m.log_time), (s.publish, s.log));
        assert_eq!(m.data.len(), s.header.len() + s.elements.len());
    }

    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary present");
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, sent.len() as u64);
    assert_eq!(stats.channel_count, 3);
    // Detections and keypoints would share a schema; here three distinct ones.
    assert_eq!(stats.schema_count, 3);
    assert!(
        summary.chunk_indexes.len() > 1,
        "cubes exceed one 64 KiB chunk"
    );
    assert!(summary
        .chunk_indexes
        .iter()
        .all(|c| c.compression == "zstd"));
    let names: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    assert_eq!(names, [RUN_METADATA_NAME, FILE_METADATA_NAME]);
    let md = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(md.metadata, run_metadata());
    // The message index of a chunk points at real messages.
    let idx = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    let per_channel = summary.read_message_indexes(&bytes, idx).unwrap();
    assert!(per_channel.values().map(Vec::len).sum::<usize>() > 0);
}

#[test]
fn rotation_by_size_loses_and_duplicates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(40, 8192); // ~32 KiB cubes, ~1.3 MiB in all
    let limit = 200 * 1024;
    let cfg = RecorderConfig {
        compression: Compression::Lz4,
        chunk_size_bytes: 48 * 1024,
        split_size_bytes: Some(limit),
        ..small_cfg()
    };
    let files = record(dir.path(), cfg, &sent);
    assert!(files.len() >= 5, "{} files", files.len());
    for (i, f) in files.iter().enumerate() {
        assert_eq!(
            f.file_name().unwrap().to_str().unwrap(),
            format!("recording_{i:03}.mcap")
        );
    }
    let mut all = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let len = std::fs::metadata(f).unwrap().len();
        // The limit counts data; the summary section adds a little.
        assert!(len <= limit + 8 * 1024, "{} is {len} bytes", f.display());
        let rep = read_recording(f).unwrap();
        assert!(rep.complete);
        assert_eq!(rep.metadata_named(RUN_METADATA_NAME), Some(&run_metadata()));
        assert_eq!(
            rep.metadata_named(FILE_METADATA_NAME).unwrap()["file_index"],
            i.to_string()
        );
        // Each file defines every channel itself, used in it or not.
        let bytes = std::fs::read(f).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.channels.len(), 3);
        assert_eq!(summary.schemas.len(), 3);
        all.extend(rep.messages);
    }
    assert_same(&all, &sent);
}

#[test]
fn rotation_by_duration_uses_receive_time() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(25, 256); // frames 0.1 s apart
    let cfg = RecorderConfig {
        split_duration_s: Some(1.0),
        ..small_cfg()
    };
    let files = record(dir.path(), cfg, &sent);
    assert_eq!(files.len(), 3);
    let mut all = Vec::new();
    for f in &files {
        let rep = read_recording(f).unwrap();
        let first = rep.messages.first().unwrap().log_time;
        let last = rep.messages.last().unwrap().log_time;
        assert!(last - first < 1_000_000_000);
        all.extend(rep.messages);
    }
    assert_same(&all, &sent);
}

#[test]
fn naming_never_overwrites() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(2, 64);
    let a = record(dir.path(), small_cfg(), &sent);
    let before = std::fs::read(&a[0]).unwrap();
    let b = record(dir.path(), small_cfg(), &sent[..1]);
    assert_eq!(a, [dir.path().join("recording.mcap")]);
    assert_eq!(b, [dir.path().join("recording_001.mcap")]);
    assert_eq!(std::fs::read(&a[0]).unwrap(), before);
    let split = RecorderConfig {
        split_size_bytes: Some(1 << 30),
        ..small_cfg()
    };
    let c = record(dir.path(), split, &sent);
    assert_eq!(c, [dir.path().join("recording_002.mcap")]);
    assert_eq!(read_recording(&b[0]).unwrap().messages.len(), 1);
}

/// Messages in each chunk of a finished file, with the chunk's end offset.
fn chunk_ends(bytes: &[u8]) -> Vec<(u64, usize)> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|c| {
            let n = summary
                .stream_chunk(bytes, c)
                .unwrap()
                .filter(|m| m.is_ok())
                .count();
            (c.chunk_start_offset + c.chunk_length, n)
        })
        .collect()
}

#[test]
fn truncated_files_read_up_to_the_last_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(12, 512);
    let cfg = RecorderConfig {
        flush_interval_s: 0.0, // every message is its own chunk, as after a busy second
        ..small_cfg()
    };
    let files = record(dir.path(), cfg, &sent);
    let bytes = std::fs::read(&files[0]).unwrap();
    let ends = chunk_ends(&bytes);
    assert_eq!(ends.iter().map(|e| e.1).sum::<usize>(), sent.len());

    let cut_path = dir.path().join("cut.mcap");
    let mut last_count = 0;
    // Every offset through the first chunks, then a stride through the rest.
    let offsets: Vec<usize> = (0..400).chain((400..bytes.len()).step_by(17)).collect();
    for cut in offsets {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let rep = read_recording(&cut_path).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let expected: usize = ends
            .iter()
            .filter(|(end, _)| *end <= cut as u64)
            .map(|e| e.1)
            .sum();
        assert_eq!(rep.messages.len(), expected, "cut at {cut}");
        assert_same(&rep.messages, &sent[..expected]);
        assert!(!rep.complete, "cut at {cut}");
        let (at, why) = rep
            .stopped_at
            .clone()
            .unwrap_or_else(|| panic!("cut at {cut}: no stop"));
        assert!(at <= cut as u64 && !why.is_empty());
        assert!(rep.messages.len() >= last_count);
        last_count = rep.messages.len();
    }
    let whole = read_recording(&files[0]).unwrap();
    assert!(whole.complete);
}

#[test]
fn a_writer_that_never_finishes_keeps_its_flushed_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(10, 1024);
    let cfg = RecorderConfig {
        chunk_size_bytes: 1 << 24,
        flush_interval_s: 3600.0,
        ..small_cfg()
    };
    let mut r = Recorder::create(dir.path(), cfg, run_metadata()).unwrap();
    let ids: BTreeMap<String, ChannelId> = specs()
        .iter()
        .map(|s| (s.topic.clone(), r.add_channel(s).unwrap()))
        .collect();
    let (flushed, pending) = sent.split_at(11);
    for m in flushed {
        r.write(
            ids[&m.topic],
            m.seq,
            m.publish,
            m.log,
            &m.header,
            &m.elements,
        )
        .unwrap();
    }
    r.flush().unwrap();
    for m in pending {
        r.write(
            ids[&m.topic],
            m.seq,
            m.publish,
            m.log,
            &m.header,
            &m.elements,
        )
        .unwrap();
    }
    let path = r.files()[0].clone();
    // As a SIGKILL would: no finish, no drop, the open chunk only in memory.
    std::mem::forget(r);
    let rep = read_recording(&path).unwrap();
    assert_same(&rep.messages, flushed);
    assert!(!rep.complete);
    assert!(rep.stopped_at.is_some());
    assert_eq!(rep.metadata_named(RUN_METADATA_NAME), Some(&run_metadata()));
}

#[test]
fn a_dropped_recorder_closes_its_file() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(3, 64);
    let mut r = Recorder::create(dir.path(), small_cfg(), run_metadata()).unwrap();
    let ids: Vec<ChannelId> = specs().iter().map(|s| r.add_channel(s).unwrap()).collect();
    for m in &sent {
        let i = specs().iter().position(|s| s.topic == m.topic).unwrap();
        r.write(ids[i], m.seq, m.publish, m.log, &m.header, &m.elements)
            .unwrap();
    }
    let path = r.files()[0].clone();
    drop(r);
    let rep = read_recording(&path).unwrap();
    assert!(rep.complete);
    assert_same(&rep.messages, &sent);
}

#[test]
fn damaged_and_foreign_files_give_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.mcap");
    let mut noise = Noise(7);
    let garbage: Vec<u8> = (0..10_000).map(|_| noise.next() as u8).collect();
    std::fs::write(&p, &garbage).unwrap();
    assert!(matches!(
        read_recording(&p),
        Err(RecorderError::NotMcap { .. })
    ));
    let err = read_recording(&dir.path().join("missing.mcap")).unwrap_err();
    assert!(err.to_string().contains("missing.mcap"), "{err}");

    std::fs::write(&p, b"").unwrap();
    let rep = read_recording(&p).unwrap();
    assert!(rep.messages.is_empty() && !rep.complete && rep.stopped_at.is_some());

    // Valid magic, then noise.
    let mut bad = mcap::MAGIC.to_vec();
    bad.extend_from_slice(&garbage);
    std::fs::write(&p, &bad).unwrap();
    match read_recording(&p) {
        Err(RecorderError::NotMcap { .. }) => {}
        Ok(rep) => assert!(rep.messages.is_empty() && !rep.complete),
        Err(e) => panic!("unexpected {e}"),
    }

    // Flipped bytes anywhere in a real recording: never a panic, never a wrong message.
    let sent = workload(6, 256);
    let cfg = RecorderConfig {
        flush_interval_s: 0.0,
        ..small_cfg()
    };
    let files = record(&dir.path().join("rec"), cfg, &sent);
    let bytes = std::fs::read(&files[0]).unwrap();
    let mut skipped_some = false;
    for at in (8..bytes.len()).step_by(13) {
        let mut b = bytes.clone();
        b[at] ^= 0x5a;
        std::fs::write(&p, &b).unwrap();
        if let Ok(rep) = read_recording(&p) {
            skipped_some |= !rep.skipped_chunks.is_empty();
            for m in &rep.messages {
                let s = sent
                    .iter()
                    .find(|s| s.topic == m.topic && s.seq as u32 == m.sequence);
                if let Some(s) = s {
                    if s.log == m.log_time && s.publish == m.publish_time {
                        assert_eq!(
                            m.data.len(),
                            s.header.len() + s.elements.len(),
                            "flip at {at}"
                        );
                    }
                }
            }
        }
    }
    assert!(skipped_some, "a flipped chunk byte is caught by its CRC");
}

/// One MCAP record: opcode, u64 length, body.
fn mcap_record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![opcode];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

/// An MCAP string: u32 length, bytes.
fn mcap_string(s: &str) -> Vec<u8> {
    let mut b = (s.len() as u32).to_le_bytes().to_vec();
    b.extend_from_slice(s.as_bytes());
    b
}

/// The 30-byte file of the fuzzer's finding: the magic, then a header record whose profile
/// string says it is 0xFFFFFFAB bytes long (the mcap crate reserved that much, 4 GiB, before
/// it found the bytes missing).
fn header_claiming_4_gib() -> Vec<u8> {
    let mut body = 0xFFFF_FFABu32.to_le_bytes().to_vec();
    body.extend_from_slice(b"egoradar\0");
    let mut file = mcap::MAGIC.to_vec();
    file.extend(mcap_record(mcap::records::op::HEADER, &body));
    assert_eq!(file.len(), 30);
    file
}

#[test]
fn declared_lengths_past_their_record_are_refused_before_parsing() {
    use mcap::records::op;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.mcap");

    std::fs::write(&p, header_claiming_4_gib()).unwrap();
    let err = read_recording(&p).unwrap_err();
    assert!(matches!(err, RecorderError::NotMcap { .. }), "{err}");
    assert!(
        err.to_string().contains("profile: 4294967211 bytes needed"),
        "{err}"
    );

    let mut header = mcap_string("");
    header.extend(mcap_string("test"));
    let with_header = |records: &[Vec<u8>]| {
        let mut file = mcap::MAGIC.to_vec();
        file.extend(mcap_record(op::HEADER, &header));
        for r in records {
            file.extend_from_slice(r);
        }
        file
    };

    // A channel whose metadata value claims more than the record holds: left out.
    let mut channel = [1u16.to_le_bytes(), 0u16.to_le_bytes()].concat();
    channel.extend(mcap_string("/t"));
    channel.extend(mcap_string("egoradar-raw"));
    let mut map = mcap_string("k");
    map.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    channel.extend((map.len() as u32).to_le_bytes());
    channel.extend(map);
    let mut message = [1u16.to_le_bytes().as_slice(), &0u32.to_le_bytes()].concat();
    message.extend_from_slice(&[0; 16]);
    message.extend_from_slice(b"payload");
    std::fs::write(
        &p,
        with_header(&[
            mcap_record(op::CHANNEL, &channel),
            mcap_record(op::MESSAGE, &message),
        ]),
    )
    .unwrap();
    let rep = read_recording(&p).unwrap();
    assert!(rep.messages.is_empty() && !rep.complete);
    assert_eq!(rep.orphan_messages, 1);

    // An attachment that ends right after its data length (the crate's slice of its data and
    // CRC would start past its end): left out, no panic.
    let mut attachment = vec![0u8; 16];
    attachment.extend(mcap_string("a"));
    attachment.extend(mcap_string("b"));
    attachment.extend_from_slice(&0u64.to_le_bytes());
    std::fs::write(&p, with_header(&[mcap_record(op::ATTACHMENT, &attachment)])).unwrap();
    let rep = read_recording(&p).unwrap();
    assert!(rep.messages.is_empty() && !rep.complete);

    // A sound chunk frame whose schema inside claims a 4 GiB name: the chunk is skipped.
    let mut schema = 1u16.to_le_bytes().to_vec();
    schema.extend_from_slice(&0xFFFF_FF00u32.to_le_bytes());
    let records = mcap_record(op::SCHEMA, &schema);
    let mut chunk = [0u64.to_le_bytes(), 0u64.to_le_bytes()].concat();
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
    chunk.extend(mcap_string(""));
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
    chunk.extend(records);
    std::fs::write(&p, with_header(&[mcap_record(op::CHUNK, &chunk)])).unwrap();
    let rep = read_recording(&p).unwrap();
    assert_eq!(rep.skipped_chunks.len(), 1, "{:?}", rep.skipped_chunks);
    assert!(
        rep.skipped_chunks[0]
            .1
            .contains("name: 4294967040 bytes needed"),
        "{:?}",
        rep.skipped_chunks
    );
}

/// 33 kB: a zstd chunk of 1 GiB, the most the reader decompresses: a record of opcode 0
/// with a one-byte body, then 119 million empty ones (zeros).
fn chunk_of_1_gib_zeros() -> Vec<u8> {
    use std::io::Write;
    let size = 1u64 << 30;
    let mut z = zstd::stream::write::Encoder::new(Vec::new(), 1).unwrap();
    let mut piece = vec![0u8; 1 << 20];
    piece[..10].copy_from_slice(&mcap_record(0, &[0]));
    for _ in 0..size / piece.len() as u64 {
        z.write_all(&piece).unwrap();
        piece[..10].fill(0);
    }
    let z = z.finish().unwrap();
    let mut chunk = [0u64.to_le_bytes(), 0u64.to_le_bytes(), size.to_le_bytes()].concat();
    chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
    chunk.extend(mcap_string("zstd"));
    chunk.extend_from_slice(&(z.len() as u64).to_le_bytes());
    chunk.extend(z);
    let mut header = mcap_string("");
    header.extend(mcap_string("test"));
    let mut file = mcap::MAGIC.to_vec();
    file.extend(mcap_record(mcap::records::op::HEADER, &header));
    file.extend(mcap_record(mcap::records::op::CHUNK, &chunk));
    file
}

/// The fuzzer's second finding: a chunk index whose message index offsets (10-byte entries)
/// declare 8 bytes. The crate reads a whole entry, 2 bytes past them, so it takes the
/// compression string's length from the next fields: 0xFFFF0000 here, reserved before it finds
/// the bytes missing.
fn chunk_index_with_a_short_offsets_map() -> Vec<u8> {
    let mut index = vec![0u8; 8 * 4];
    index.extend_from_slice(&8u32.to_le_bytes());
    index.extend_from_slice(&[0; 8]); // "offsets"
    index.extend_from_slice(&0u64.to_le_bytes()); // message index length
    index.extend(mcap_string("")); // compression
    index.extend_from_slice(&0xFFFFu64.to_le_bytes()); // compressed size
    index.extend_from_slice(&0u64.to_le_bytes()); // uncompressed size
    let mut header = mcap_string("");
    header.extend(mcap_string("test"));
    let mut file = mcap::MAGIC.to_vec();
    file.extend(mcap_record(mcap::records::op::HEADER, &header));
    file.extend(mcap_record(mcap::records::op::CHUNK_INDEX, &index));
    file
}

/// Under a 2 GB address-space limit (`ulimit -v 2000000`) hostile files read as they do
/// without one: the 30-byte header claiming 4 GiB gives its clear error, the chunk index
/// whose shifted fields claim 4 GiB is left out, and the chunk of 1 GiB zeros reads in about
/// 1 GiB (its decompressed buffer does not double to 2 GiB, its records are not all kept
/// parsed). The test runs itself again in a child shell with the limit.
#[test]
fn hostile_files_read_under_a_2_gb_memory_limit() {
    const CHILD_DIR: &str = "EGORADAR_RECORDER_TEST_UNDER_ULIMIT";
    if let Some(dir) = std::env::var_os(CHILD_DIR) {
        let dir = Path::new(&dir);
        let err = read_recording(&dir.join("header.mcap")).unwrap_err();
        println!("header: {err}");
        let rep = read_recording(&dir.join("chunk_index.mcap")).unwrap();
        println!("chunk index: stopped at {:?}", rep.stopped_at);
        let rep = read_recording(&dir.join("zeros.mcap")).unwrap();
        println!(
            "zeros: {} messages, {} chunks skipped",
            rep.messages.len(),
            rep.skipped_chunks.len()
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("header.mcap"), header_claiming_4_gib()).unwrap();
    std::fs::write(
        dir.path().join("chunk_index.mcap"),
        chunk_index_with_a_short_offsets_map(),
    )
    .unwrap();
    std::fs::write(dir.path().join("zeros.mcap"), chunk_of_1_gib_zeros()).unwrap();
    let name = "hostile_files_read_under_a_2_gb_memory_limit";
    let out = std::process::Command::new("sh")
        .args(["-c", "ulimit -v 2000000 && exec \"$@\"", "sh"])
        .arg(std::env::current_exe().unwrap())
        .args([name, "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_DIR, dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}\n{stdout}\n{stderr}", out.status);
    assert!(
        stdout.contains("header: ") && stdout.contains("not an MCAP file"),
        "{stdout}"
    );
    assert!(stdout.contains("chunk index: stopped at Some"), "{stdout}");
    assert!(
        stdout.contains("zeros: 0 messages, 0 chunks skipped"),
        "{stdout}"
    );
}

#[test]
fn bad_messages_and_channels_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = Recorder::create(dir.path(), small_cfg(), BTreeMap::new()).unwrap();
    let cube = r
        .add_channel(&ChannelSpec::for_topic::<Cube>("radar0"))
        .unwrap();
    assert_eq!(
        r.add_channel(&ChannelSpec::for_topic::<Cube>("radar0"))
            .unwrap(),
        cube
    );
    let mut other = ChannelSpec::for_topic::<Cube>("radar0");
    other.header_size = 80;
    assert!(matches!(
        r.add_channel(&other),
        Err(RecorderError::BadChannel { .. })
    ));
    let e = r.write(cube, 0, 0, 0, &[0; 71], &[0; 8]).unwrap_err();
    assert!(matches!(e, RecorderError::BadMessage { .. }), "{e}");
    assert!(e.to_string().contains("recording.mcap"), "{e}");
    assert!(r.write(cube, 0, 0, 0, &[0; 72], &[0; 6]).is_err());
    r.write(cube, 0, 0, 0, &[0; 72], &[]).unwrap();
    let bogus = {
        let mut r2 = Recorder::create(&dir.path().join("b"), small_cfg(), BTreeMap::new()).unwrap();
        r2.add_channel(&ChannelSpec::for_topic::<Cube>("a"))
            .unwrap();
        r2.add_channel(&ChannelSpec::for_topic::<Cube>("b"))
            .unwrap()
    };
    assert!(matches!(
        r.write(bogus, 0, 0, 0, &[0; 72], &[]),
        Err(RecorderError::UnknownChannel { .. })
    ));
    assert!(Recorder::create(
        dir.path(),
        RecorderConfig {
            zstd_level: 0,
            ..small_cfg()
        },
        BTreeMap::new()
    )
    .is_err());
    let files = r.finish().unwrap();
    assert_eq!(read_recording(&files[0]).unwrap().messages.len(), 1);
}

#[test]
fn recorder_thread_lossless_and_lossy() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(30, 4096);
    let mut t = RecorderThread::spawn(dir.path(), small_cfg(), run_metadata(), 4).unwrap();
    let ids: BTreeMap<String, ChannelId> = specs()
        .iter()
        .map(|s| (s.topic.clone(), t.add_channel(s).unwrap()))
        .collect();
    for m in &sent {
        t.write_blocking(
            ids[&m.topic],
            m.seq,
            m.publish,
            m.log,
            &m.header,
            &m.elements,
        )
        .unwrap();
    }
    t.flush().unwrap();
    assert_eq!(t.stats().messages, sent.len() as u64);
    assert!(t
        .write(ids["/egoradar/radar0/cube"], 0, 0, 0, &[0; 3], &[])
        .is_err());
    let files = t.finish().unwrap();
    let rep = read_recording(&files[0]).unwrap();
    assert!(rep.complete);
    assert_same(&rep.messages, &sent);

    // A burst into a queue of one: some are dropped and counted, none block, the rest land.
    let dir = tempfile::tempdir().unwrap();
    let mut t = RecorderThread::spawn(dir.path(), small_cfg(), run_metadata(), 1).unwrap();
    let cube = t
        .add_channel(&ChannelSpec::for_topic::<Cube>("radar0"))
        .unwrap();
    let (h, e) = cube_bytes(256 * 1024);
    let mut refused = 0u64;
    for i in 0..200u64 {
        match t.write(cube, i, i, i, &h, &e) {
            Ok(()) => {}
            Err(RecorderError::QueueFull { .. }) => refused += 1,
            Err(e) => panic!("{e}"),
        }
    }
    t.flush().unwrap();
    let stats = t.stats();
    assert_eq!(stats.queue_full_drops, refused);
    assert_eq!(stats.messages + refused, 200);
    assert!(
        refused > 0,
        "a 1-deep queue must overflow on a 50 MiB burst"
    );
    let files = t.finish().unwrap();
    let rep = read_recording(&files[0]).unwrap();
    assert_eq!(rep.messages.len() as u64, stats.messages);
    let seqs: Vec<u32> = rep.messages.iter().map(|m| m.sequence).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "kept messages stay in order"
    );
}

#[test]
fn recorder_thread_flushes_on_its_own_while_idle() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = RecorderConfig {
        flush_interval_s: 0.05,
        ..small_cfg()
    };
    let mut t = RecorderThread::spawn(dir.path(), cfg, run_metadata(), 8).unwrap();
    let cube = t
        .add_channel(&ChannelSpec::for_topic::<Cube>("radar0"))
        .unwrap();
    let (h, e) = cube_bytes(100);
    t.write(cube, 0, 1, 2, &h, &e).unwrap();
    let path = dir.path().join("recording.mcap");
    wait_until("idle chunk never flushed", || {
        read_recording(&path).unwrap().messages.len() == 1
    });
    drop(t); // finishes the file
    assert!(read_recording(&path).unwrap().complete);
}

/// A frame's messages wait for its pose before they are compressed, at most
/// `hold_for_pose_ms`; an older frame's go at once; nothing is held before the first pose, and
/// closing the recording writes what is held.
#[test]
fn recorder_thread_holds_a_frame_until_its_pose_is_recorded() {
    let written = |t: &RecorderThread| t.stats().messages;
    let wait_for = |t: &RecorderThread, n: u64| wait_until("never written", || written(t) >= n);
    let (h, e) = cube_bytes(1000);
    let dir = tempfile::tempdir().unwrap();
    let cfg = RecorderConfig {
        hold_for_pose_ms: 400.0,
        ..small_cfg()
    };
    let mut t = RecorderThread::spawn(dir.path(), cfg, run_metadata(), 8).unwrap();
    let cube = t
        .add_channel(&ChannelSpec::for_topic::<Cube>("radar0"))
        .unwrap();
    // No pose yet: nothing waits.
    t.write(cube, 0, 100, 1, &h, &e).unwrap();
    t.flush().unwrap();
    assert_eq!(written(&t), 1);

    // Frame 200's cube waits for frame 200's pose.
    t.pose_recorded(100);
    let queued = std::time::Instant::now();
    t.write(cube, 1, 200, 2, &h, &e).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(50));
    if queued.elapsed() < std::time::Duration::from_millis(400) {
        assert_eq!(written(&t), 1, "frame 200 was written before its pose");
    }
    t.pose_recorded(200);
    wait_for(&t, 2);

    // A pose that never comes: written once the hold is over, not before.
    let queued = std::time::Instant::now();
    t.write(cube, 2, 300, 3, &h, &e).unwrap();
    wait_for(&t, 3);
    assert!(queued.elapsed() >= std::time::Duration::from_millis(400));

    // Held when the recording closes: written all the same, in order.
    t.write(cube, 3, 400, 4, &h, &e).unwrap();
    let files = t.finish().unwrap();
    let rep = read_recording(&files[0]).unwrap();
    assert!(rep.complete);
    let seqs: Vec<u32> = rep.messages.iter().map(|m| m.sequence).collect();
    assert_eq!(seqs, [0, 1, 2, 3]);
}

/// Poll `done` until it holds; fail with `what` after 10 s.
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !done() {
        assert!(std::time::Instant::now() < deadline, "{what}");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

fn cube_bytes(n: usize) -> (Vec<u8>, Vec<u8>) {
    let mut noise = Noise(3);
    let (h, e) = cube(0, n, &mut noise);
    assert_eq!(h.len(), core::mem::size_of::<<Cube as Topic>::Header>());
    (h, e)
}

/// Cross-check with the official Python reader when it is installed (`pip install mcap
/// zstandard lz4`); skipped, with a note, when it is not.
#[test]
fn the_python_mcap_reader_agrees() {
    let have = std::process::Command::new("python3")
        .args(["-c", "import mcap, zstandard, lz4"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        eprintln!("skipped: python3 with the `mcap` package is not installed");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(10, 1024);
    let mut paths = Vec::new();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let sub = dir.path().join(format!("{compression:?}"));
        paths.extend(record(
            &sub,
            RecorderConfig {
                compression,
                ..small_cfg()
            },
            &sent,
        ));
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_with_python_mcap.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .args(&paths)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), 9, "{stdout}");
    for l in &lines {
        let count: usize = l.rsplit('\t').next().unwrap().parse().unwrap();
        assert_eq!(count, if l.contains("/config") { 1 } else { 10 }, "{l}");
    }
    assert!(
        stdout.contains("\"launch\": \"wheelchair_sim\""),
        "{stdout}"
    );
}
