//! Helpers shared by the multi-process tests: the `egoradar` executable, launch files, run
//! directories and the test captures.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

pub fn egoradar() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_egoradar"));
    c.env("RUST_LOG", "info");
    // Keep the test's pipelines out of the machine-wide registry of running domains.
    c.env(
        "EGORADAR_REGISTRY_DIR",
        std::env::temp_dir().join("egoradar-test-registry"),
    );
    c
}

/// `egoradar launch FILE --run-dir DIR`, ready for more arguments, with a heartbeat watch of
/// 20 s: on a loaded CI machine a niced process can go 5 s without a report, and a pipeline
/// test is about what the pipeline writes, not about hang detection (the fault tests set the
/// launch file's 5 s again).
pub fn launch(file: impl AsRef<std::ffi::OsStr>, run_dir: impl AsRef<std::ffi::OsStr>) -> Command {
    let mut c = egoradar();
    c.arg("launch")
        .arg(file)
        .arg("--run-dir")
        .arg(run_dir)
        .args([
            "--set",
            &format!("launch.restart.heartbeat_timeout_s={LOADED_HEARTBEAT_TIMEOUT_S}"),
        ]);
    c
}

/// The heartbeat timeout [`launch`] sets.
pub const LOADED_HEARTBEAT_TIMEOUT_S: f64 = 20.0;

pub fn launch_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("launch")
        .join(name)
}

pub fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "egoradar failed: {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn logs(run_dir: &Path) -> String {
    let mut all = String::new();
    if let Ok(entries) = std::fs::read_dir(run_dir.join("logs")) {
        for e in entries.flatten() {
            all += &format!(
                "== {}\n{}\n",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap_or_default()
            );
        }
    }
    all
}

pub fn wait_for(path: &Path, timeout: Duration) {
    let start = Instant::now();
    while !path.exists() && start.elapsed() < timeout {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(path.exists(), "{} did not appear", path.display());
}

/// A DCA1000 capture in TI's layout (made from the simulator with the capture crate's writer,
/// whose reader is checked against ports of TI's own readers) and the .cfg that describes it.
pub fn write_dca1000_capture(dir: &Path, frames: usize) {
    use egoradar_capture::dca1000::{BinLayout, Dca1000Writer};
    use egoradar_capture::ti_cfg::{parse_cfg, write_cfg, CfgOptions, Device};
    use egoradar_capture::{SimulationConfig, Simulator};
    let preset = egoradar_types::RadarConfig::preset("iwr1443").unwrap();
    let text = write_cfg(&preset, Device::Xwr14xx).unwrap();
    let cfg = parse_cfg(&text, "profile.cfg").unwrap();
    let radar = cfg
        .to_radar_config(&CfgOptions {
            device: Some(Device::Xwr14xx),
            ..Default::default()
        })
        .unwrap();
    let mut sim_cfg = SimulationConfig::warehouse(1);
    sim_cfg.max_frames = Some(frames);
    let sim = Simulator::new(radar.clone(), &sim_cfg).unwrap();
    std::fs::write(dir.join("profile.cfg"), &text).unwrap();
    let layout = BinLayout::from_cfg(&cfg, Device::Xwr14xx, &radar).unwrap();
    let mut w = Dca1000Writer::create(&dir.join("adc_data.bin"), layout).unwrap();
    let mut cube = vec![egoradar_types::msg::ComplexI16::default(); radar.samples_per_frame()];
    for k in 0..sim.frame_count() {
        sim.render_frame(k, &mut cube).unwrap();
        w.write_frame(&cube).unwrap();
    }
    w.finish().unwrap();
    std::fs::write(
        dir.join("ground_truth.tum"),
        egoradar_types::frames::format_tum("odom", &sim.ground_truth_tum()),
    )
    .unwrap();
}

/// The pids of the running `egoradar service NAME --config RUN_DIR/config/NAME.toml` of a run
/// (one normally; none while the launcher restarts it).
pub fn service_pids(run_dir: &Path, name: &str) -> Vec<u32> {
    let mut configs = vec![run_dir.join("config").join(format!("{name}.toml"))];
    if let Ok(c) = run_dir.canonicalize() {
        configs.push(c.join("config").join(format!("{name}.toml")));
    }
    let configs: Vec<Vec<u8>> = configs
        .iter()
        .map(|c| c.to_string_lossy().into_owned().into_bytes())
        .collect();
    let mut pids = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for e in entries.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        if args.windows(4).any(|w| {
            w[0] == b"service"
                && w[1] == name.as_bytes()
                && w[2] == b"--config"
                && configs.iter().any(|c| c.as_slice() == w[3])
        }) {
            pids.push(pid);
        }
    }
    pids
}

/// Poses (non-comment lines) in a TUM file written so far: 0 while it does not exist.
pub fn tum_pose_count(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|t| {
            t.lines()
                .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
                .count()
        })
        .unwrap_or(0)
}

/// The last `lines` lines of a file (for failure messages).
pub fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}
