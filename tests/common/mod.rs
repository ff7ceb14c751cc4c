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

/// `egoradar launch FILE --run-dir DIR`, ready for more arguments.
pub fn launch(file: impl AsRef<std::ffi::OsStr>, run_dir: impl AsRef<std::ffi::OsStr>) -> Command {
    let mut c = egoradar();
    c.arg("launch").arg(file).arg("--run-dir").arg(run_dir);
    c
}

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
        egoradar_types::frames::format_tum(&sim.ground_truth_tum()),
    )
    .unwrap();
}
