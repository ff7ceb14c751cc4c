//! End to end over separate processes: `egoradar launch` starts capture and recorder as their
//! own processes, they talk through iceoryx2, and the MCAP left behind is checked.

mod common;

use common::{assert_ok, egoradar, launch, launch_file, logs, wait_for, write_dca1000_capture};
use egoradar_recorder::{count_by_topic, read_recording};
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn wheelchair_launch_records_one_cube_per_frame_and_the_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let out = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .args(["--set", "capture.max_frames=12"])
        .output()
        .unwrap();
    assert_ok(&out);
    let report = read_recording(&run_dir.join("recording.mcap")).unwrap();
    assert!(report.complete, "closed cleanly: {:?}", report.stopped_at);
    let counts = count_by_topic(&report.messages);
    assert_eq!(
        counts.get("/egoradar/radar0/cube"),
        Some(&12),
        "{counts:?}\n{}",
        logs(&run_dir)
    );
    assert_eq!(counts.get("/egoradar/radar0/ground_truth"), Some(&12));
    assert_eq!(counts.get("/egoradar/radar0/config"), Some(&1));
    assert!(counts.get("/egoradar/radar0/health").copied().unwrap_or(0) >= 2);
    // Every cube is the full 256 x 32 x 12 complex int16 frame behind its header.
    let cube = report
        .messages
        .iter()
        .find(|m| m.topic == "/egoradar/radar0/cube")
        .unwrap();
    assert_eq!(
        cube.data.len(),
        std::mem::size_of::<egoradar_types::msg::CubeHeader>() + 256 * 32 * 12 * 4
    );
    check_range_doppler(&report.messages, 12);
    let gt = std::fs::read_to_string(run_dir.join("groundtruth.tum")).unwrap();
    let poses = egoradar_types::frames::parse_tum(&gt).unwrap();
    assert_eq!(poses.len(), 12);
    // 1 km/h for 11 frame periods at 10 Hz.
    let dx = poses[11].x - poses[0].x;
    assert!((dx - 11.0 * 0.1 / 3.6).abs() < 1e-3, "moved {dx} m");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run_summary.json")).unwrap())
            .unwrap();
    assert!(summary.to_string().contains("recorder"), "{summary}");
}

/// The dsp process published one range-Doppler map per cube (and the recorder drew each one
/// for Foxglove), and what it published is exactly the map the DSP library makes of that
/// recorded cube, fftshifted: 256 range bins x 32 Doppler bins, zero velocity at column 16.
fn check_range_doppler(messages: &[egoradar_recorder::RecordedMessage], frames: usize) {
    use egoradar_dsp::{DspConfig, Processor};
    use egoradar_recorder::decode_message;
    use egoradar_types::topics::{Cube, RadarConfigTopic, RangeDoppler, Topic};
    let on = |topic: &str| -> Vec<&egoradar_recorder::RecordedMessage> {
        messages.iter().filter(|m| m.topic == topic).collect()
    };
    let split = |m: &egoradar_recorder::RecordedMessage, header: usize| {
        let (h, e) = m.data.split_at(header);
        (h.to_vec(), e.to_vec())
    };
    let maps = on("/egoradar/radar0/range_doppler");
    assert_eq!(maps.len(), frames);
    assert_eq!(on("/foxglove/radar0/range_doppler/image").len(), frames);
    let config = on("/egoradar/radar0/config")[0];
    let (h, e) = split(config, size_of::<<RadarConfigTopic as Topic>::Header>());
    let (_, text) = decode_message::<RadarConfigTopic>(&h, &e).unwrap();
    let radar =
        egoradar_types::RadarConfig::from_toml(std::str::from_utf8(&text).unwrap()).unwrap();
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    let mut mine = vec![0.0f32; p.n_range() * p.n_doppler()];
    for m in [maps[0], maps[frames / 2], maps[frames - 1]] {
        let header = size_of::<<RangeDoppler as Topic>::Header>();
        assert_eq!(m.data.len(), header + 256 * 32 * 4);
        let (h, e) = split(m, header);
        let (rh, map) = decode_message::<RangeDoppler>(&h, &e).unwrap();
        assert_eq!((rh.n_range, rh.n_doppler, rh.n_channels), (256, 32, 12));
        assert_eq!(rh.stream.count as usize, map.len());
        let v = radar.velocity_resolution_mps();
        assert!((rh.doppler_bin_mps as f64 - v).abs() < 1e-6 * v);
        assert!((rh.doppler_first_mps as f64 + 16.0 * v).abs() < 1e-5);
        let cube = on("/egoradar/radar0/cube")
            .into_iter()
            .find(|c| c.publish_time == m.publish_time)
            .expect("the cube of this map");
        let (ch, ce) = split(cube, size_of::<<Cube as Topic>::Header>());
        let (cube_header, samples) = decode_message::<Cube>(&ch, &ce).unwrap();
        p.process(&cube_header, &samples);
        // The stream part is the publisher's (its seq and count) over the cube's stamp and the
        // frame's flags; the rest is the processor's header.
        assert_eq!(rh, p.range_doppler_header(rh.stream));
        assert_eq!(rh.stream.stamp_ns, cube_header.stream.stamp_ns);
        assert_eq!(rh.stream.flags, p.output().stream.flags);
        p.range_doppler_shifted_into(&mut mine);
        assert!(map == mine, "map of the frame at {} ns", m.publish_time);
    }
}

/// Cubes among a recording's messages.
fn cube_count(messages: &[egoradar_recorder::RecordedMessage]) -> usize {
    count_by_topic(messages)
        .get("/egoradar/radar0/cube")
        .copied()
        .unwrap_or(0)
}

#[test]
fn a_recorder_killed_mid_run_is_restarted_and_its_cut_file_reads_to_the_last_chunk() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    // 10 s of frames: a restart that takes seconds on a loaded machine still finds the capture
    // running.
    let child = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .args([
            "--set",
            "capture.max_frames=100",
            "--set",
            "capture.pacing=live",
            "--set",
            "recorder.flush_interval_s=0.3",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The recorder writes its pid into its ready file; wait until its file holds 5 cubes.
    let ready = run_dir.join("run").join("recorder.ready");
    let recorded_cubes =
        || read_recording(&run_dir.join("recording.mcap")).map_or(0, |r| cube_count(&r.messages));
    let start = Instant::now();
    while !(ready.exists() && recorded_cubes() >= 5) && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let pid: i32 = std::fs::read_to_string(&ready)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_ok(&out);

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run_summary.json")).unwrap())
            .unwrap();
    let text = summary.to_string();
    assert!(
        text.contains("\"restarts\":1"),
        "the recorder was restarted once: {summary:#}"
    );

    let cut = read_recording(&run_dir.join("recording.mcap")).unwrap();
    assert!(!cut.complete, "the killed recorder's file has no summary");
    let cut_cubes = cube_count(&cut.messages);
    assert!(
        cut_cubes >= 5,
        "the cut file reads up to its last chunk: {cut_cubes} cubes\n{}",
        logs(&run_dir)
    );
    let resumed = read_recording(&run_dir.join("recording_001.mcap")).unwrap();
    assert!(resumed.complete);
    let resumed_cubes = cube_count(&resumed.messages);
    assert!(
        resumed_cubes > 0,
        "the restarted recorder went on recording"
    );
    assert!(cut_cubes + resumed_cubes <= 100);
}

#[test]
fn a_bad_launch_file_is_refused_naming_the_line() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        "[launch]\nname = \"bad\"\n\n[process.capture]\nservice = \"captur\"\n",
    )
    .unwrap();
    let out = launch(&bad, tmp.path().join("r")).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("captur") && err.contains("bad.toml:5:"),
        "names the file and line 5: {err}"
    );

    std::fs::write(&bad, "[launch]\nname = \"bad\"\nsensor = radar0\n").unwrap();
    let out = launch(&bad, tmp.path().join("r")).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml:3:"),
        "names the file and line 3: {err}"
    );
}

#[test]
fn a_radar_configuration_that_breaks_physics_is_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let preset = egoradar_types::RadarConfig::preset("wheelchair-79g").unwrap();
    let mut broken = preset.clone();
    broken.bandwidth_hz = -3.4e9;
    let path = tmp.path().join("radar.toml");
    std::fs::write(&path, broken.to_toml()).unwrap();
    let out = launch(launch_file("wheelchair-1kmh.toml"), tmp.path().join("r"))
        .arg("--set")
        .arg(format!("capture.radar={}", path.display()))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bandwidth_hz"), "{err}");
    assert!(
        !tmp.path().join("r").join("recording.mcap").exists(),
        "nothing was started"
    );
}

#[test]
fn sigterm_stops_the_pipeline_cleanly_and_the_recording_is_closed() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let child = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .args(["--set", "capture.pacing=live"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for(
        &run_dir.join("run").join("capture.ready"),
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_millis(1500));
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(128 + 15),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = read_recording(&run_dir.join("recording.mcap")).unwrap();
    assert!(
        report.complete,
        "the recorder closed its file on the way out"
    );
    let cubes = cube_count(&report.messages);
    assert!(
        (5..360).contains(&cubes),
        "{cubes} cubes in about 1.5 s of real time"
    );
}

#[test]
fn topic_tools_see_a_running_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let registry = tmp.path().join("registry");
    let run_dir = tmp.path().join("run");
    let mut child = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .env("EGORADAR_REGISTRY_DIR", &registry)
        .args([
            "--set",
            "capture.pacing=live",
            "--set",
            "capture.max_frames=60",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_for(
        &run_dir.join("run").join("capture.ready"),
        Duration::from_secs(60),
    );
    let tool = |args: &[&str]| {
        let out = egoradar()
            .env("EGORADAR_REGISTRY_DIR", &registry)
            .arg("topics")
            .args(args)
            .output()
            .unwrap();
        assert_ok(&out);
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let list = tool(&["list"]);
    assert!(
        list.contains("egoradar/radar0/cube") && list.contains("egoradar.CubeHeader.v2"),
        "{list}"
    );
    let echo = tool(&["echo", "ground_truth", "--count", "2"]);
    assert_eq!(
        echo.matches("--- egoradar/radar0/ground_truth").count(),
        2,
        "{echo}"
    );
    assert!(echo.contains("GroundTruthPose"), "{echo}");
    let hz = tool(&["hz", "cube", "--duration", "2"]);
    let rate: f64 = hz
        .lines()
        .filter_map(|l| l.strip_prefix("average rate: "))
        .filter_map(|r| r.trim_end_matches(" Hz").parse().ok())
        .next_back()
        .unwrap_or_else(|| panic!("no rate in {hz}"));
    assert!(
        (rate - 10.0).abs() < 2.0,
        "the simulated radar runs at 10 Hz, measured {rate}"
    );
    // The age of each pose as it arrives, from its radar frame's capture: positive, and well
    // under a second even on two busy cores.
    let delay = tool(&["delay", "egoradar/radar0/trajectory", "--count", "5"]);
    let ages: Vec<f64> = delay
        .lines()
        .filter_map(|l| l.split(" age=").nth(1)?.strip_suffix(" ms")?.parse().ok())
        .collect();
    assert_eq!(ages.len(), 5, "{delay}");
    assert!(ages.iter().all(|&a| a > 0.0 && a < 1000.0), "{delay}");
    assert!(delay.contains("average delay: "), "{delay}");
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn a_recording_replayed_into_a_second_pipeline_gives_the_identical_trajectory() {
    let tmp = tempfile::tempdir().unwrap();
    let live = tmp.path().join("live");
    // Raw channels only: this test is about the replay, and on two busy cores (the other
    // pipeline tests run beside it) the Foxglove conversion of every range-Doppler and
    // range-azimuth image slowed the recorder enough to miss a ground-truth message once.
    let out = launch(launch_file("wheelchair-1kmh.toml"), &live)
        .args(["--set", "capture.max_frames=40"])
        .args(["--set", "recorder.foxglove=false"])
        .output()
        .unwrap();
    assert_ok(&out);
    let replayed = tmp.path().join("replayed");
    let out = launch(launch_file("replay.toml"), &replayed)
        .arg("--set")
        .arg(format!(
            "replay.file={}",
            live.join("recording.mcap").display()
        ))
        .output()
        .unwrap();
    assert_ok(&out);
    let a = std::fs::read(live.join("trajectory.tum")).unwrap();
    let b = std::fs::read(replayed.join("trajectory.tum")).unwrap();
    assert_eq!(
        a.iter().filter(|&&c| c == b'\n').count(),
        42,
        "two header lines (frame, columns) + 40 poses"
    );
    assert!(a == b, "byte-identical trajectory.tum\n{}", logs(&replayed));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(replayed.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["frames"], 40);
    assert!(replayed.join("trajectory.png").exists() && replayed.join("errors.png").exists());

    // A recording cut off mid-write replays what it can and says where it stopped.
    let data = std::fs::read(live.join("recording.mcap")).unwrap();
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &data[..data.len() * 2 / 3]).unwrap();
    let out = egoradar()
        .args([
            "replay",
            "--max",
            "--domain",
            &format!("egtcut{}_", std::process::id()),
        ])
        .arg(&cut)
        .output()
        .unwrap();
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("stops being readable at byte"), "{text}");
}

#[test]
fn a_dca1000_capture_runs_through_the_seed_001_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    write_dca1000_capture(tmp.path(), 12);
    let run = |name: &str, with_gt: bool| {
        let run_dir = tmp.path().join(name);
        let mut cmd = launch(launch_file("dca1000-file.toml"), &run_dir);
        cmd.arg("--set")
            .arg(format!(
                "capture.file={}",
                tmp.path().join("adc_data.bin").display()
            ))
            .arg("--set")
            .arg(format!(
                "capture.cfg={}",
                tmp.path().join("profile.cfg").display()
            ));
        if with_gt {
            cmd.arg("--set").arg(format!(
                "capture.ground_truth={}",
                tmp.path().join("ground_truth.tum").display()
            ));
        }
        assert_ok(&cmd.output().unwrap());
        run_dir
    };
    let with_gt = run("with_gt", true);
    let traj = std::fs::read_to_string(with_gt.join("trajectory.tum")).unwrap();
    assert_eq!(
        egoradar_types::frames::parse_tum(&traj).unwrap().len(),
        12,
        "{}",
        logs(&with_gt)
    );
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(with_gt.join("metrics.json")).unwrap())
            .unwrap();
    assert_eq!(metrics["frames"], 12);
    // 11 steps at about 0.7 m/s and 5 Hz: a loose bound that still catches a broken chain.
    assert!(metrics["ate_max_m"].as_f64().unwrap() < 0.5, "{metrics}");

    let without_gt = run("without_gt", false);
    assert!(without_gt.join("trajectory.tum").exists());
    assert!(
        !without_gt.join("metrics.json").exists(),
        "no ground truth, no metrics"
    );

    // A truncated capture is refused after its complete frames, naming the byte offset.
    let bin = std::fs::read(tmp.path().join("adc_data.bin")).unwrap();
    std::fs::write(tmp.path().join("adc_data.bin"), &bin[..bin.len() - 1000]).unwrap();
    let out = launch(launch_file("dca1000-file.toml"), tmp.path().join("cut"))
        .arg("--set")
        .arg(format!(
            "capture.file={}",
            tmp.path().join("adc_data.bin").display()
        ))
        .arg("--set")
        .arg(format!(
            "capture.cfg={}",
            tmp.path().join("profile.cfg").display()
        ))
        .output()
        .unwrap();
    let text = logs(&tmp.path().join("cut")) + &String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("offset") || text.contains("byte"), "{text}");
}
