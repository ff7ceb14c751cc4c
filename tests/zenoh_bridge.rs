//! Poses off the machine (issue 14): a short wheelchair run with the Zenoh bridge turned on,
//! listening on a free loopback port. The Python example (`examples/zenoh_pose_listener.py`,
//! eclipse-zenoh from PyPI) connects to it as another process and must receive every pose of
//! the run's `trajectory.tum`, byte for byte once written as TUM; a Rust Zenoh peer the bridge
//! connects to checks the odometry and the end of stream.

mod common;

use common::{assert_ok, launch, launch_file, logs};
use egoradar_types::topics::{Odometry, Topic};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use zenoh::Wait;

const FRAMES: usize = 40;

fn python_has_zenoh() -> bool {
    Command::new("python3")
        .args(["-c", "import zenoh"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The pose lines of a TUM file (no comments).
fn tum_lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(str::to_string)
        .collect()
}

/// What the Rust peer received: (key, encoding, attachment, payload).
type Received = Arc<Mutex<Vec<(String, String, String, Vec<u8>)>>>;

#[test]
fn a_python_process_receives_the_poses_over_zenoh() {
    if !python_has_zenoh() {
        // CI installs it (.ci/run); there its absence is a failure, not a skip.
        assert!(
            std::env::var_os("CI").is_none(),
            "the Python zenoh module is not installed (pip install eclipse-zenoh)"
        );
        eprintln!("skipped: the Python zenoh module is not installed (pip install eclipse-zenoh)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let bridge_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let rust_endpoint = format!("tcp/127.0.0.1:{}", free_port());

    // The Rust peer listens; the bridge connects to it when it opens its session.
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", format!("[\"{rust_endpoint}\"]")),
        ("connect/endpoints", "[]".to_string()),
        ("scouting/multicast/enabled", "false".to_string()),
    ] {
        config.insert_json5(key, &value).unwrap();
    }
    let peer = zenoh::open(config).wait().unwrap();
    let received: Received = Arc::default();
    let sink = Arc::clone(&received);
    let _sub = peer
        .declare_subscriber("egoradar/radar0/odometry")
        .callback(move |s| {
            let attachment = s
                .attachment()
                .and_then(|a| a.try_to_string().ok().map(|t| t.into_owned()))
                .unwrap_or_default();
            sink.lock().unwrap().push((
                s.key_expr().to_string(),
                s.encoding().to_string(),
                attachment,
                s.payload().to_bytes().into_owned(),
            ));
        })
        .wait()
        .unwrap();

    // The Python subscriber connects to the bridge (retrying until it listens).
    let py_tum = tmp.path().join("zenoh.tum");
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/zenoh_pose_listener.py");
    let python = Command::new("python3")
        .arg(&example)
        .args(["--connect", &bridge_endpoint, "--quiet", "--timeout", "300"])
        .arg("--tum")
        .arg(&py_tum)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");

    let start = Instant::now();
    let out = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .args(["--set", "bridge.enabled=true"])
        .args(["--set", &format!("bridge.listen=[\"{bridge_endpoint}\"]")])
        .args(["--set", &format!("bridge.connect=[\"{rust_endpoint}\"]")])
        // The capture starts after the bridge is ready: once the Python subscriber is there.
        .args(["--set", "bridge.wait_for_subscribers_s=30"])
        .args(["--set", &format!("capture.max_frames={FRAMES}")])
        .output()
        .unwrap();
    let pipeline_s = start.elapsed().as_secs_f64();
    let py = python.wait_with_output().unwrap();
    let py_stdout = String::from_utf8_lossy(&py.stdout);
    let py_stderr = String::from_utf8_lossy(&py.stderr);
    assert_ok(&out);
    assert!(
        py.status.success(),
        "the Python subscriber failed: {}\n{py_stdout}\n{py_stderr}\n{}",
        py.status,
        logs(&run_dir)
    );
    eprintln!(
        "pipeline {pipeline_s:.1} s, Python done {:.1} s after the start; {}",
        start.elapsed().as_secs_f64(),
        py_stdout.lines().last().unwrap_or("")
    );

    // Every pose of the run, as the matcher wrote it, and the Python process got all of them.
    let expected = tum_lines(&run_dir.join("trajectory.tum"));
    assert_eq!(expected.len(), FRAMES, "{}", logs(&run_dir));
    let got = tum_lines(&py_tum);
    assert_eq!(
        got.len(),
        expected.len(),
        "Python received {} of {} poses\n{py_stdout}",
        got.len(),
        expected.len()
    );
    for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(g, e, "pose {i}");
    }
    assert!(
        py_stdout.contains("end of stream") && py_stdout.contains("0 messages missed"),
        "{py_stdout}"
    );

    // The Rust peer's odometry decodes with the layout the encoding and attachment name; its
    // poses are the trajectory's; the end of stream came through.
    let received = received.lock().unwrap();
    assert!(!received.is_empty(), "no odometry reached the Rust peer");
    let mut steps = Vec::new();
    let mut ended = false;
    for (key, encoding, attachment, payload) in received.iter() {
        assert_eq!(key, "egoradar/radar0/odometry");
        assert!(
            encoding.contains(Odometry::element_type_name()),
            "{encoding}"
        );
        let (h, e) = egoradar_bridge::decode::<Odometry>(encoding, attachment, payload)
            .unwrap_or_else(|err| panic!("{err}"));
        ended |= h.stream.is_end_of_stream();
        steps.extend(e);
    }
    assert!(
        ended,
        "the odometry's end of stream did not reach the Rust peer"
    );
    let trajectory = egoradar_types::frames::parse_tum(
        &std::fs::read_to_string(run_dir.join("trajectory.tum")).unwrap(),
    )
    .unwrap();
    for s in &steps {
        let p = trajectory
            .iter()
            // TUM stamps are seconds with 9 decimals, read back as f64.
            .find(|p| p.stamp_ns.abs_diff(s.to_stamp_ns) < 1_000)
            .unwrap_or_else(|| panic!("odometry step to {} has no pose", s.to_stamp_ns));
        assert!((p.x - s.x_m).abs() < 1e-6 && (p.y - s.y_m).abs() < 1e-6);
    }
    eprintln!("the Rust peer received {} odometry steps", steps.len());

    // The bridge reported what it sent, and exited at the end of stream like the other sinks.
    let summary = std::fs::read_to_string(run_dir.join("run_summary.json")).unwrap();
    assert!(summary.contains("\"bridge\""), "{summary}");
    let log = std::fs::read_to_string(run_dir.join("logs/bridge.log")).unwrap();
    assert!(log.contains("EndOfStream"), "{log}");
}
