//! TI DCA1000 sources end to end, each pipeline its own processes:
//!
//! * `launch/dca1000-udp.toml` with a sender on loopback that replays a capture as the
//!   DCA1000's raw UDP stream with injected loss (scattered packets, a whole frame),
//!   duplicates, reordering (within a frame, across frames, beyond the window), truncated
//!   and malformed datagrams: the run ends on the idle timeout, writes trajectory.tum and
//!   metrics.json, records every cube zero-filled and flagged exactly where bytes were lost,
//!   and reports the losses in its health counters, `capture_udp.json` and its log.
//! * `egoradar export-dca1000` of a simulated run, then `launch/dca1000-file.toml` on the
//!   export: the same int16 cubes, the byte-identical trajectory and the same metrics as the
//!   simulated run.

mod common;

use common::{assert_ok, egoradar, launch, launch_file, logs, wait_for};
use egoradar_capture::dca1000::BinLayout;
use egoradar_capture::dca1000_export::{cfg_for, export_simulation, ExportOptions};
use egoradar_capture::dca1000_udp::encode_packet;
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_recorder::{read_recording, RecordedMessage};
use egoradar_types::msg::{
    name32_str, ComplexI16, CubeHeader, HealthCounter, HealthHeader, FLAG_LOST_SAMPLES,
};
use egoradar_types::RadarConfig;
use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::ops::Range;
use std::path::Path;
use std::time::Duration;

const FRAMES: usize = 16;
/// Payload bytes per datagram: 384 datagrams per frame of the test radar.
const PAYLOAD: usize = 1024;

/// The iwr1443 with 32 loops (a 384 KiB frame on the xWR14xx's four LVDS channels).
fn udp_radar() -> RadarConfig {
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    r.chirp_loops = 32;
    r.name = "iwr1443-32-loops".into();
    r.validate().unwrap();
    r
}

fn warehouse(radar: RadarConfig, frames: usize) -> Simulator {
    let mut cfg = SimulationConfig::warehouse(1);
    cfg.max_frames = Some(frames);
    cfg.seed = 1;
    Simulator::new(radar, &cfg).unwrap()
}

/// What the sender sends, and what should come of it.
struct Plan {
    datagrams: Vec<Vec<u8>>,
    /// Stream byte ranges that never arrive in time.
    lost: Vec<Range<usize>>,
    packets_lost: u64,
    duplicates: u64,
    malformed: u64,
    late: u64,
    missing_frame: u64,
}

fn plan(stream: &[u8], frame_bytes: usize) -> Plan {
    assert_eq!(frame_bytes % PAYLOAD, 0);
    let per = frame_bytes / PAYLOAD; // datagrams per frame
    let n = stream.len() / PAYLOAD;
    let packet = |i: usize| {
        let mut d = Vec::new();
        encode_packet(
            i as u32 + 1,
            (i * PAYLOAD) as u64,
            &stream[i * PAYLOAD..(i + 1) * PAYLOAD],
            &mut d,
        );
        d
    };
    let range = |i: usize| i * PAYLOAD..(i + 1) * PAYLOAD;
    let dropped = [per + 10, 3 * per + 100, 3 * per + 101, 12 * per + per - 1];
    let missing_frame = 6;
    let truncated = [(4 * per + 50, 100usize), (9 * per + 200, 1)];
    let late = 13 * per + 5; // sent once frame 15 is arriving: frame 13 is gone by then
    let mut order: Vec<usize> = (0..n).collect();
    order.swap(7 * per + 20, 7 * per + 25); // within a frame
                                            // the last packet of frame 8 after the start of frame 9: inside the window
    let last8 = 9 * per - 1;
    order.retain(|&i| i != last8);
    let at = order.iter().position(|&i| i == 9 * per + 10).unwrap();
    order.insert(at + 1, last8);
    order.retain(|&i| i != late);
    let at = order.iter().position(|&i| i == 15 * per + 3).unwrap();
    order.insert(at + 1, late);

    let mut datagrams = Vec::new();
    let mut resend_later = Vec::new();
    for (sent, &i) in order.iter().enumerate() {
        if dropped.contains(&i) || i / per == missing_frame {
            continue;
        }
        if let Some(&(_, keep)) = truncated.iter().find(|(t, _)| *t == i) {
            datagrams.push(packet(i)[..10 + keep].to_vec());
            continue;
        }
        datagrams.push(packet(i));
        if i == 2 * per + 5 {
            datagrams.push(packet(i)); // duplicate at once
        }
        if i == 5 * per + 7 || i == 10 * per {
            resend_later.push((sent + 30, i)); // duplicate a little later
        }
        if i == 11 * per + 3 {
            datagrams.push(packet(i)[..6].to_vec()); // header cut short
            datagrams.push(packet(i)[..10].to_vec()); // no payload
        }
        while let Some(&(due, j)) = resend_later.first() {
            if due > sent {
                break;
            }
            datagrams.push(packet(j));
            resend_later.remove(0);
        }
    }
    let mut lost: Vec<Range<usize>> = dropped.iter().map(|&i| range(i)).collect();
    lost.push(missing_frame * frame_bytes..(missing_frame + 1) * frame_bytes);
    for (i, keep) in truncated {
        lost.push(range(i).start + keep..range(i).end);
    }
    lost.push(range(late));
    lost.sort_by_key(|r| r.start);
    Plan {
        datagrams,
        lost,
        packets_lost: (dropped.len() + per) as u64,
        duplicates: 3,
        malformed: 2,
        late: 1,
        missing_frame: missing_frame as u64,
    }
}

/// For each frame: the cube it decodes to with the lost bytes zeroed, and the samples touched
/// (counted with an all-ones marker stream zeroed the same way, independently of the
/// library's own count).
fn expected(
    layout: &BinLayout,
    stream: &[u8],
    lost: &[Range<usize>],
) -> Vec<(Vec<ComplexI16>, u32)> {
    let mut zeroed = stream.to_vec();
    let mut one = Vec::new();
    layout
        .encode(&vec![ComplexI16::new(1, 1); layout.cube_len()], &mut one)
        .unwrap();
    let mut marker = one.repeat(FRAMES);
    for r in lost {
        zeroed[r.clone()].fill(0);
        marker[r.clone()].fill(0);
    }
    let fb = layout.frame_bytes();
    (0..FRAMES)
        .map(|k| {
            let mut cube = vec![ComplexI16::default(); layout.cube_len()];
            layout.decode(&zeroed[k * fb..][..fb], &mut cube).unwrap();
            let mut m = vec![ComplexI16::default(); layout.cube_len()];
            layout.decode(&marker[k * fb..][..fb], &mut m).unwrap();
            let n = m.iter().filter(|v| v.re == 0 || v.im == 0).count() as u32;
            (cube, n)
        })
        .collect()
}

fn read_struct<T: Copy>(data: &[u8]) -> T {
    assert!(data.len() >= std::mem::size_of::<T>());
    // SAFETY: repr(C) plain-old-data message types, length checked.
    unsafe { std::ptr::read_unaligned(data.as_ptr() as *const T) }
}

fn cube_samples(m: &RecordedMessage) -> (CubeHeader, Vec<ComplexI16>) {
    let h: CubeHeader = read_struct(&m.data);
    let body = &m.data[std::mem::size_of::<CubeHeader>()..];
    let samples = body
        .chunks_exact(4)
        .map(|c| {
            ComplexI16::new(
                i16::from_le_bytes([c[0], c[1]]),
                i16::from_le_bytes([c[2], c[3]]),
            )
        })
        .collect();
    (h, samples)
}

/// The last health report of `process` in a recording, as counter name -> value.
fn last_health(messages: &[RecordedMessage], process: &str) -> BTreeMap<String, u64> {
    let mut last = BTreeMap::new();
    for m in messages.iter().filter(|m| m.topic.ends_with("/health")) {
        let h: HealthHeader = read_struct(&m.data);
        if name32_str(&h.process) != process {
            continue;
        }
        let at = std::mem::size_of::<HealthHeader>();
        let size = std::mem::size_of::<HealthCounter>();
        last = (0..h.stream.count as usize)
            .map(|i| {
                let c: HealthCounter = read_struct(&m.data[at + i * size..]);
                (name32_str(&c.name).to_string(), c.value)
            })
            .collect();
    }
    last
}

/// UDP datagrams the kernel dropped for full receive buffers, machine-wide (diagnostics).
fn udp_rcvbuf_errors() -> Option<u64> {
    let snmp = std::fs::read_to_string("/proc/net/snmp").ok()?;
    let mut lines = snmp.lines().filter(|l| l.starts_with("Udp:"));
    let names: Vec<&str> = lines.next()?.split_whitespace().collect();
    let values: Vec<&str> = lines.next()?.split_whitespace().collect();
    let i = names.iter().position(|n| *n == "RcvbufErrors")?;
    values.get(i)?.parse().ok()
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_dca1000_udp_stream_with_loss_duplicates_reordering_and_truncation_runs_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = warehouse(udp_radar(), FRAMES);
    let cap = tmp.path().join("capture");
    export_simulation(&sim, &cap, &ExportOptions::default(), &mut |_, _| {}).unwrap();
    let (_, _, layout) = cfg_for(&sim, &ExportOptions::default()).unwrap();
    let stream = std::fs::read(cap.join("adc_data.bin")).unwrap();
    assert_eq!(stream.len(), FRAMES * layout.frame_bytes());
    let plan = plan(&stream, layout.frame_bytes());
    let want = expected(&layout, &stream, &plan.lost);

    let run_dir = tmp.path().join("run");
    let port = free_udp_port();
    let set = |k: &str, v: &Path| format!("capture.{k}={}", v.display());
    let child = launch(launch_file("dca1000-udp.toml"), &run_dir)
        .arg("--set")
        .arg(set("cfg", &cap.join("profile.cfg")))
        .arg("--set")
        .arg(set("rf", &cap.join("radar.toml")))
        .arg("--set")
        .arg(set("ground_truth", &cap.join("groundtruth.tum")))
        .args([
            "--set",
            &format!("capture.bind=127.0.0.1:{port}"),
            "--set",
            "capture.idle_timeout_s=1.5",
            "--set",
            "capture.start_timeout_s=120",
            "--set",
            "capture.pacing=lossless",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The capture is ready once its socket is bound; it starts last.
    wait_for(
        &run_dir.join("run").join("capture.ready"),
        Duration::from_secs(300),
    );
    let kernel_drops_before = udp_rcvbuf_errors();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    for (i, d) in plan.datagrams.iter().enumerate() {
        socket.send_to(d, ("127.0.0.1", port)).unwrap();
        if i % 32 == 31 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let out = child.wait_with_output().unwrap();
    let kernel_drops = udp_rcvbuf_errors()
        .zip(kernel_drops_before)
        .map(|(a, b)| a - b);
    let context = format!(
        "kernel UDP receive-buffer drops during the test: {kernel_drops:?}\n{}",
        logs(&run_dir)
    );
    assert!(
        out.status.success(),
        "{}\n{context}",
        String::from_utf8_lossy(&out.stderr)
    );

    // What the capture counted.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("capture_udp.json")).unwrap())
            .unwrap();
    let n = |k: &str| {
        summary[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k} in {summary}"))
    };
    let lossy = want.iter().filter(|w| w.1 > 0).count() as u64 - 1; // the missing frame is not emitted
    assert_eq!(
        n("udp.packets_lost"),
        plan.packets_lost,
        "{summary}\n{context}"
    );
    assert_eq!(n("udp.duplicates"), plan.duplicates, "{summary}");
    assert_eq!(n("udp.malformed"), plan.malformed, "{summary}");
    assert_eq!(n("udp.late"), plan.late, "{summary}");
    assert_eq!(n("udp.frames_missing"), 1, "{summary}");
    assert_eq!(n("udp.frames_incomplete"), lossy, "{summary}");
    assert_eq!(
        n("udp.frames_complete"),
        FRAMES as u64 - 1 - lossy,
        "{summary}"
    );
    assert_eq!(n("udp.frames_dropped"), 0, "{summary}");
    assert!(n("udp.reordered") >= 3, "{summary}");
    let lost_in_emitted: u64 = plan
        .lost
        .iter()
        .filter(|r| r.start / layout.frame_bytes() != plan.missing_frame as usize)
        .map(|r| r.len() as u64)
        .sum();
    assert_eq!(n("udp.bytes_lost"), lost_in_emitted, "{summary}");
    assert_eq!(n("frames"), FRAMES as u64 - 1, "{summary}");
    assert_eq!(n("frames_lost_samples"), lossy, "{summary}");
    let lost_samples: u64 = want
        .iter()
        .enumerate()
        .filter(|(k, _)| *k as u64 != plan.missing_frame)
        .map(|(_, w)| w.1 as u64)
        .sum();
    assert_eq!(n("lost_samples"), lost_samples, "{summary}");
    assert!(
        summary["end"].as_str().unwrap().contains("no packet"),
        "{summary}"
    );
    let log = std::fs::read_to_string(run_dir.join("logs").join("capture.log")).unwrap();
    assert!(
        log.contains(&format!("{} lost", plan.packets_lost))
            && log.contains("DCA1000 UDP stream ended"),
        "{log}"
    );

    // Every cube recorded, zero-filled and flagged exactly where its bytes were lost.
    let report = read_recording(&run_dir.join("recording.mcap")).unwrap();
    assert!(report.complete);
    let cubes: Vec<_> = report
        .messages
        .iter()
        .filter(|m| m.topic == "/egoradar/radar0/cube")
        .map(cube_samples)
        .filter(|(h, _)| !h.stream.is_end_of_stream())
        .collect();
    assert_eq!(cubes.len(), FRAMES - 1, "{context}");
    let period_ns = 200_000_000u64;
    let mut seen = Vec::new();
    for (h, samples) in &cubes {
        assert_eq!(h.stream.stamp_ns % period_ns, 0);
        let k = (h.stream.stamp_ns / period_ns) as usize;
        seen.push(k);
        let (cube, lost) = &want[k];
        assert_eq!(h.lost_samples, *lost, "frame {k}");
        assert_eq!(
            h.stream.flags & FLAG_LOST_SAMPLES != 0,
            *lost > 0,
            "frame {k}"
        );
        assert!(
            samples == cube,
            "frame {k}: the stream's samples, zero-filled where lost"
        );
    }
    let mut all: Vec<usize> = (0..FRAMES).collect();
    all.retain(|&k| k as u64 != plan.missing_frame);
    assert_eq!(seen, all, "frames in order, the missing one absent");

    // The capture's health counters say the same.
    let health = last_health(&report.messages, "capture");
    assert_eq!(
        health.get("udp.packets_lost"),
        Some(&plan.packets_lost),
        "{health:?}"
    );
    assert_eq!(health.get("udp.frames_missing"), Some(&1), "{health:?}");
    assert_eq!(
        health.get("frames_lost_samples"),
        Some(&lossy),
        "{health:?}"
    );

    // And the pipeline made a trajectory of every frame it got, evaluated against the truth.
    let traj = std::fs::read_to_string(run_dir.join("trajectory.tum")).unwrap();
    assert_eq!(
        egoradar_types::frames::parse_tum(&traj).unwrap().len(),
        FRAMES - 1,
        "{context}"
    );
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["frames"], FRAMES as u64 - 1, "{metrics}");
    assert!(metrics["ate_max_m"].as_f64().unwrap() < 0.5, "{metrics}");
}

#[test]
fn bad_udp_settings_are_refused_before_anything_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = warehouse(udp_radar(), 1);
    let cap = tmp.path().join("capture");
    export_simulation(&sim, &cap, &ExportOptions::default(), &mut |_, _| {}).unwrap();
    let refuse = |extra: &[&str]| {
        let run_dir = tmp.path().join("refused");
        let out = launch(launch_file("dca1000-udp.toml"), &run_dir)
            .arg("--set")
            .arg(format!("capture.cfg={}", cap.join("profile.cfg").display()))
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success());
        assert!(!run_dir.join("recording.mcap").exists(), "nothing started");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let e = refuse(&["--set", "capture.idle_timeout_s=0.1"]);
    assert!(
        e.contains("idle_timeout_s") && e.contains("frame period"),
        "{e}"
    );
    let e = refuse(&["--set", "capture.bind=nowhere"]);
    assert!(e.contains("capture.bind"), "{e}");
    let e = refuse(&["--set", "capture.packet_bytes=9000"]);
    assert!(e.contains("packet_bytes") && e.contains("1456"), "{e}");
    let e = refuse(&["--set", "capture.window=3"]);
    assert!(e.contains("unknown field `window`"), "{e}");
    // A .cfg that breaks is refused naming its line.
    let cfg = std::fs::read_to_string(cap.join("profile.cfg")).unwrap();
    let line = cfg.lines().position(|l| l.starts_with("frameCfg")).unwrap() + 1;
    std::fs::write(
        cap.join("profile.cfg"),
        cfg.replace("frameCfg 0 2 32", "frameCfg 0 2 x"),
    )
    .unwrap();
    let e = refuse(&[]);
    assert!(
        e.contains(&format!(":{line}")) || e.contains(&format!("line {line}")),
        "{e}"
    );
}

/// Export `sim_launch`'s simulated run (12 frames) with `export_args`, run the simulation
/// (of the exported `radar.toml` when `twin_of_export`) and `dca_launch` on the export, and
/// check the two runs saw the same cubes and made the same `files` and metrics.
fn assert_exported_run_is_identical(
    sim_launch: &str,
    dca_launch: &str,
    export_args: &[&str],
    twin_of_export: bool,
    files: &[&str],
) {
    let tmp = tempfile::tempdir().unwrap();
    let frames = "capture.max_frames=12";
    let export = tmp.path().join("export");
    let out = egoradar()
        .arg("export-dca1000")
        .arg(launch_file(sim_launch))
        .arg("--out")
        .arg(&export)
        .args(["--set", frames])
        .args(export_args)
        .output()
        .unwrap();
    assert_ok(&out);
    let printed = String::from_utf8_lossy(&out.stdout);
    assert!(
        printed.contains("12 frames of ") && printed.contains(&format!("launch/{dca_launch} ")),
        "{printed}"
    );

    let simulated = tmp.path().join("simulated");
    let mut sim = launch(launch_file(sim_launch), &simulated);
    sim.args(["--set", frames]);
    if twin_of_export {
        sim.arg("--set").arg(format!(
            "capture.radar={}",
            export.join("radar.toml").display()
        ));
    }
    assert_ok(&sim.output().unwrap());

    let from_capture = tmp.path().join("from_capture");
    let set = |k: &str, f: &str| format!("capture.{k}={}", export.join(f).display());
    let out = launch(launch_file(dca_launch), &from_capture)
        .args(["--set", &set("file", "adc_data.bin")])
        .args(["--set", &set("cfg", "profile.cfg")])
        .args(["--set", &set("rf", "radar.toml")])
        .args(["--set", &set("ground_truth", "groundtruth.tum")])
        .output()
        .unwrap();
    assert_ok(&out);

    // The same int16 samples reached the DSP, under the same configuration.
    let cubes = |dir: &Path| -> Vec<(u64, u64, Vec<u8>)> {
        read_recording(&dir.join("recording.mcap"))
            .unwrap()
            .messages
            .into_iter()
            .filter(|m| m.topic == "/egoradar/radar0/cube")
            .map(|m| {
                let h: CubeHeader = read_struct(&m.data);
                let at = std::mem::size_of::<CubeHeader>();
                (h.stream.stamp_ns, h.config_id, m.data[at..].to_vec())
            })
            .collect()
    };
    let (a, b) = (cubes(&simulated), cubes(&from_capture));
    assert_eq!(a.iter().filter(|c| !c.2.is_empty()).count(), 12, "12 cubes");
    assert!(a == b, "identical stamps, configuration ids and samples");

    for file in files {
        let x = std::fs::read(simulated.join(file)).unwrap();
        let y = std::fs::read(from_capture.join(file)).unwrap();
        assert!(x == y, "{file} byte-identical\n{}", logs(&from_capture));
    }
    let metrics = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap()
    };
    let (ma, mb) = (metrics(&simulated), metrics(&from_capture));
    assert_eq!(ma["frames"], 12);
    let (oa, ob) = (ma.as_object().unwrap(), mb.as_object().unwrap());
    assert_eq!(oa.keys().collect::<Vec<_>>(), ob.keys().collect::<Vec<_>>());
    for (k, va) in oa {
        let vb = &ob[k];
        match (va.as_f64(), vb.as_f64()) {
            // The ground truth went through a TUM file (yaw as a quaternion): 1e-12 of slack.
            (Some(x), Some(y)) => {
                assert!((x - y).abs() <= 1e-12 * x.abs().max(1.0), "{k}: {x} vs {y}")
            }
            _ => assert_eq!(va, vb, "{k}"),
        }
    }
}

/// The seed-001 pipeline on the simulated warehouse flight (the iwr1443 is an xWR14xx as it
/// is), and on the same run exported as a TI capture: the same cubes, trajectory and metrics.
#[test]
fn an_exported_simulated_run_processes_to_the_identical_trajectory() {
    assert_exported_run_is_identical(
        "uav-warehouse-1.toml",
        "dca1000-file.toml",
        &[],
        false,
        &[
            "trajectory.tum",
            "trajectory_odometry.tum",
            "groundtruth.tum",
        ],
    );
}

/// Seed 000's tracker + ICP on the wheelchair run with its radar re-expressed on the xWR18xx
/// board (the 79 GHz preset's 12-element row is on no TI board), simulated and exported.
#[test]
fn the_wheelchair_run_on_a_ti_board_processes_to_the_identical_trajectory_from_its_capture() {
    assert_exported_run_is_identical(
        "wheelchair-1kmh.toml",
        "dca1000-file-icp.toml",
        &["--on-board", "xwr18xx"],
        true,
        &["trajectory.tum", "groundtruth.tum"],
    );
}
