//! The TI mmWave SDK demo's UART point cloud end to end, each process its own, through the
//! real launcher: `egoradar export-ti-uart` of a simulated wheelchair run, then
//! `launch/ti-demo-uart.toml` (capture -> tracker -> ICP matcher -> evaluator, no DSP) on
//!
//! * the stream as exported: every frame's points reach the `detections` topic exactly as
//!   the library decodes and converts them, and the run's metrics are those of seed 000;
//! * the same frames re-sent with the demo's other TLVs (range profile, statistics), junk
//!   before the first packet, a corrupt length, bytes lost inside a packet and a lost magic
//!   word: the three damaged frames are counted, flagged and missing, nothing else;
//! * a pseudo-terminal standing in for the board's data port (`capture.device`): the
//!   trajectory of the file run, byte for byte.

mod common;

use common::{assert_ok, egoradar, launch, launch_file, logs};
use egoradar_capture::ti_uart::{
    encode_frame, to_detection, Bins, Decoder, DecoderConfig, EncodeHeader, Poll, TiFrame,
    SDK_VERSION_3_5, TLV_RANGE_PROFILE, TLV_STATS,
};
use egoradar_recorder::{decode_message_body, read_recording, RecordedMessage};
use egoradar_types::msg::{Detection, FLAG_GAP};
use egoradar_types::topics::Detections;
use egoradar_types::RadarConfig;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// 3 m at 1 km/h: 108 frames.
const FRAMES: usize = 108;

struct Export {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

fn export() -> Export {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ti");
    let out = egoradar()
        .arg("export-ti-uart")
        .arg(launch_file("wheelchair-1kmh.toml"))
        .arg("--out")
        .arg(&dir)
        .args(["--set", "capture.distance_m=3"])
        .output()
        .unwrap();
    assert_ok(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("{FRAMES} frames of wheelchair-79g")),
        "{stdout}"
    );
    assert!(stdout.contains("egoradar launch launch/ti-demo-uart.toml"));
    Export { _tmp: tmp, dir }
}

fn decode_all(stream: &[u8]) -> Vec<TiFrame> {
    let mut d = Decoder::new(DecoderConfig::default());
    let mut f = TiFrame::default();
    let mut frames = Vec::new();
    let mut rest = stream;
    loop {
        match d.poll(&mut f) {
            Poll::Frame => frames.push(f.clone()),
            Poll::Rejected(e) => panic!("{e}"),
            Poll::NeedMore if rest.is_empty() => break,
            Poll::NeedMore => {
                let n = d.push(rest);
                rest = &rest[n..];
            }
        }
    }
    assert!(d.finish().is_none());
    frames
}

fn run(dir: &Path, stream: &Path, extra: &[&str]) -> PathBuf {
    let run_dir = dir.join(format!(
        "run-{}",
        stream.file_stem().unwrap().to_string_lossy()
    ));
    let mut c = launch(launch_file("ti-demo-uart.toml"), &run_dir);
    c.args(["--set", &format!("capture.file={}", stream.display())]);
    for s in file_args(dir).iter().chain(
        extra
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .iter(),
    ) {
        c.args(["--set", s]);
    }
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        logs(&run_dir)
    );
    run_dir
}

fn file_args(dir: &Path) -> Vec<String> {
    vec![
        format!("capture.radar={}", dir.join("radar.toml").display()),
        format!(
            "capture.ground_truth={}",
            dir.join("groundtruth.tum").display()
        ),
    ]
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn detections(run_dir: &Path) -> Vec<(egoradar_types::msg::DetectionsHeader, Vec<Detection>)> {
    let rec = read_recording(&run_dir.join("recording.mcap")).unwrap();
    rec.messages
        .iter()
        .filter(|m: &&RecordedMessage| m.topic == "/egoradar/radar0/detections")
        .map(|m| decode_message_body::<Detections>(&m.data).unwrap())
        .filter(|(h, _)| !h.stream.is_end_of_stream())
        .collect()
}

fn same_f32(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits()
}

#[test]
fn a_simulated_run_sent_as_the_ti_demo_s_uart_stream_runs_end_to_end() {
    let ex = export();
    let stream_path = ex.dir.join("stream.bin");
    let stream = std::fs::read(&stream_path).unwrap();
    let frames = decode_all(&stream);
    assert_eq!(frames.len(), FRAMES);
    assert!(frames.iter().all(|f| f.side_info && !f.points.is_empty()));
    let radar =
        RadarConfig::from_toml(&std::fs::read_to_string(ex.dir.join("radar.toml")).unwrap())
            .unwrap();

    // 1. The stream as exported.
    let clean = run(&ex.dir, &stream_path, &[]);
    let m = json(&clean.join("metrics.json"));
    eprintln!("clean stream: {m}");
    assert_eq!(m["frames"], FRAMES as u64, "{m}");
    assert_eq!(m["est_poses"], FRAMES as u64, "{m}");
    // Seed 000 reports a mean error of 1.36 cm at 1 km/h.
    assert!(m["ate_mean_m"].as_f64().unwrap() < 0.03, "{m}");
    assert!(m["ate_yaw_rmse_deg"].as_f64().unwrap() < 0.5, "{m}");
    let summary = json(&clean.join("capture_ti_uart.json"));
    assert_eq!(summary["frames"], FRAMES as u64, "{summary}");
    assert_eq!(summary["ti_uart.bytes"], stream.len() as u64);
    for k in [
        "ti_uart.corrupt",
        "ti_uart.resyncs",
        "ti_uart.frames_missing",
    ] {
        assert_eq!(summary[k], 0, "{k}: {summary}");
    }
    // Every frame's points on the topic, converted as the library converts them, stamped at
    // its frame number.
    let published = detections(&clean);
    assert_eq!(published.len(), FRAMES);
    let bins = Bins::of(&radar);
    for (k, ((h, dets), f)) in published.iter().zip(&frames).enumerate() {
        assert_eq!(h.stream.stamp_ns, (k as f64 * 1e8).round() as u64);
        assert_eq!(h.stream.flags, 0);
        assert_eq!(h.candidates, f.header.num_detected_obj);
        assert_eq!(dets.len(), f.points.len());
        for (d, p) in dets.iter().zip(&f.points) {
            let want = to_detection(p, &radar.mount, &bins);
            assert!(
                same_f32(d.x_m, want.x_m)
                    && same_f32(d.y_m, want.y_m)
                    && same_f32(d.snr_db, want.snr_db),
                "frame {k}: {d:?} vs {want:?}"
            );
        }
    }

    // 2. The demo's other TLVs, junk, and three damaged frames.
    let mut damaged = b"\r\nmmwDemo:/>".to_vec(); // the CLI prompt on the wrong port
    let (corrupt_length, lost_bytes, lost_magic) = (20usize, 50usize, 80usize);
    let mut packet = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let profile: Vec<u8> = (0..256u32)
            .flat_map(|i| ((i * 37 + k as u32) as u16).to_le_bytes())
            .collect();
        let stats = [k as u8; 24];
        packet.clear();
        encode_frame(
            &EncodeHeader {
                version: SDK_VERSION_3_5,
                platform: f.header.platform,
                frame_number: f.header.frame_number,
                time_cpu_cycles: f.header.time_cpu_cycles,
                sub_frame_number: 0,
            },
            &f.points,
            true,
            &[(TLV_RANGE_PROFILE, &profile), (TLV_STATS, &stats)],
            &mut packet,
        );
        if k == corrupt_length {
            packet[13] ^= 0x10; // totalPacketLen + 4096
        }
        if k == lost_bytes {
            packet.drain(100..140);
        }
        if k == lost_magic {
            packet[2] = 0;
        }
        damaged.extend_from_slice(&packet);
    }
    let damaged_path = ex.dir.join("damaged.bin");
    std::fs::write(&damaged_path, &damaged).unwrap();
    let hurt = run(&ex.dir, &damaged_path, &[]);
    let s = json(&hurt.join("capture_ti_uart.json"));
    eprintln!("damaged stream: {s}");
    assert_eq!(s["frames"], FRAMES as u64 - 3, "{s}");
    assert_eq!(s["ti_uart.frames_missing"], 3, "{s}");
    assert_eq!(s["ti_uart.corrupt"], 2, "{s}");
    // The junk, and after each of the three frames.
    assert_eq!(s["ti_uart.resyncs"], 4, "{s}");
    assert_eq!(s["ti_uart.skipped_tlvs"], 2 * (FRAMES as u64 - 3), "{s}");
    let published = detections(&hurt);
    assert_eq!(published.len(), FRAMES - 3);
    let gaps: Vec<u64> = published
        .iter()
        .filter(|(h, _)| h.stream.flags & FLAG_GAP != 0)
        .map(|(h, _)| h.stream.stamp_ns / 100_000_000)
        .collect();
    assert_eq!(
        gaps,
        [
            corrupt_length as u64 + 1,
            lost_bytes as u64 + 1,
            lost_magic as u64 + 1
        ]
    );
    let m2 = json(&hurt.join("metrics.json"));
    eprintln!("damaged stream: {m2}");
    assert_eq!(m2["est_poses"], FRAMES as u64 - 3, "{m2}");
    assert!(m2["ate_mean_m"].as_f64().unwrap() < 0.05, "{m2}");
    let log = std::fs::read_to_string(hurt.join("logs").join("capture.log")).unwrap();
    assert!(log.contains("frame 21: the TLVs end at byte"), "{log}");

    // 3. The board's data port: a pseudo-terminal sends the stream as a UART would.
    use serialport::SerialPort;
    use std::io::Write;
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let device = slave.name().unwrap();
    drop(slave);
    let run_dir = ex.dir.join("run-serial");
    let mut c = launch(launch_file("ti-demo-uart.toml"), &run_dir);
    c.args(["--set", &format!("capture.device={device}")])
        .args([
            "--set",
            "capture.baud=921600",
            "--set",
            "capture.idle_timeout_s=1.0",
        ]);
    for s in file_args(&ex.dir) {
        c.args(["--set", &s]);
    }
    let mut child = c
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The capture opens the device, sets it raw, then logs its start.
    let start = Instant::now();
    let capture_log = run_dir.join("logs").join("capture.log");
    while !std::fs::read_to_string(&capture_log)
        .unwrap_or_default()
        .contains("TI demo UART stream from")
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{}",
            logs(&run_dir)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // At twice 921600 baud's pace, in writes of 1 KiB.
    for chunk in stream.chunks(1024) {
        master.write_all(chunk).unwrap();
        std::thread::sleep(Duration::from_micros(5_500));
    }
    master.flush().unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "{}",
            logs(&run_dir)
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    drop(master);
    assert!(status.success(), "{}", logs(&run_dir));
    let s = json(&run_dir.join("capture_ti_uart.json"));
    eprintln!("serial: {s}");
    assert_eq!(s["frames"], FRAMES as u64, "{s}");
    assert_eq!(s["ti_uart.serial_bytes"], stream.len() as u64, "{s}");
    assert_eq!(s["ti_uart.serial_dropped_bytes"], 0, "{s}");
    assert!(
        s["end"].as_str().unwrap().contains("no byte for 1 s"),
        "{s}"
    );
    assert_eq!(
        std::fs::read_to_string(run_dir.join("trajectory.tum")).unwrap(),
        std::fs::read_to_string(clean.join("trajectory.tum")).unwrap(),
        "the serial run's trajectory is the file run's"
    );
}

#[test]
fn bad_ti_uart_settings_are_refused_before_anything_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let stream = tmp.path().join("s.bin");
    std::fs::write(&stream, b"").unwrap();
    let file = format!("capture.file={}", stream.display());
    let cases: [(&[&str], &str); 6] = [
        (&["capture.radar=wheelchair-79g"], "give capture.file"),
        (&[&file], "give the radar as capture.radar"),
        (
            &[
                &file,
                "capture.radar=wheelchair-79g",
                "capture.device=/dev/ttyUSB1",
            ],
            "not both",
        ),
        (
            &[&file, "capture.radar=wheelchair-79g", "capture.baud=921600"],
            "capture.baud goes with",
        ),
        (
            &[
                "capture.device=/dev/ttyUSB1",
                "capture.radar=wheelchair-79g",
                "capture.idle_timeout_s=0.05",
            ],
            "must exceed the frame period",
        ),
        (
            &[&file, "capture.radar=wheelchair-79g", "capture.parity=odd"],
            "unknown field",
        ),
    ];
    for (sets, expected) in cases {
        let run_dir = tmp.path().join("run");
        let mut c = launch(launch_file("ti-demo-uart.toml"), &run_dir);
        for s in sets {
            c.args(["--set", s]);
        }
        let out = c.output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{sets:?} was accepted");
        assert!(stderr.contains(expected), "{sets:?}: {stderr}");
        assert!(
            !run_dir.join("recording.mcap").exists(),
            "{sets:?}: nothing started"
        );
    }
}

#[test]
fn a_capture_killed_mid_stream_resumes_at_the_frame_after_its_checkpoint() {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    let ex = export();
    let run_dir = ex.dir.join("run-killed");
    let mut c = launch(launch_file("ti-demo-uart.toml"), &run_dir);
    c.args([
        "--set",
        &format!("capture.file={}", ex.dir.join("stream.bin").display()),
        "--set",
        "capture.pacing=live",
    ]);
    for s in file_args(&ex.dir) {
        c.args(["--set", &s]);
    }
    let mut child = c
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Real time: frame 30 is three seconds in.
    let start = Instant::now();
    let checkpoint = run_dir.join("state").join("capture.json");
    loop {
        let next = std::fs::read_to_string(&checkpoint)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["next_frame"].as_u64())
            .unwrap_or(0);
        if next >= 30 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{}",
            logs(&run_dir)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pids = common::service_pids(&run_dir, "capture");
    assert_eq!(pids.len(), 1, "{pids:?}");
    kill(Pid::from_raw(pids[0] as i32), Signal::SIGKILL).unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "{}",
            logs(&run_dir)
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "{}", logs(&run_dir));
    let summary = json(&run_dir.join("run_summary.json"));
    let capture = summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "capture")
        .unwrap();
    assert_eq!(capture["restarts"], 1, "{capture}");
    let s = json(&run_dir.join("capture_ti_uart.json"));
    assert_eq!(s["capture.resumed"], 1, "{s}");
    // The restarted capture published the rest of the stream, from the frame after the one
    // checkpointed: the ground truth of every frame is there, once (a frame published but not
    // yet checkpointed when the kill came would be there twice).
    let gt = std::fs::read_to_string(run_dir.join("groundtruth.tum")).unwrap();
    let stamps: Vec<&str> = gt
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').next().unwrap())
        .collect();
    let mut unique = stamps.clone();
    unique.dedup();
    assert_eq!(unique.len(), FRAMES, "{gt}");
    assert!(stamps.len() <= FRAMES + 1, "{gt}");
    let m = json(&run_dir.join("metrics.json"));
    eprintln!("killed and resumed: {m}");
    assert!(m["est_poses"].as_u64().unwrap() >= FRAMES as u64 - 2, "{m}");
    assert!(m["ate_mean_m"].as_f64().unwrap() < 0.05, "{m}");
}
