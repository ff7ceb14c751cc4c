//! `egoradar export-dca1000 LAUNCH --out DIR`: a simulated run of a launch file written as a
//! TI capture (`adc_data.bin` in the DCA1000 layout, the mmWave SDK `profile.cfg`,
//! `radar.toml` for what the `.cfg` does not carry, `groundtruth.tum`), and the command that
//! runs `launch/dca1000-file.toml` (or `dca1000-file-icp.toml` for a tracker + ICP pipeline)
//! on it.

use crate::services::capture;
use anyhow::{Context, Result};
use egoradar_capture::dca1000_export::{export_simulation, on_board, ExportOptions};
use egoradar_capture::ti_cfg::Device;
use egoradar_capture::Simulator;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Launch file whose capture process simulates the run, e.g. launch/uav-warehouse-1.toml
    launch: PathBuf,
    /// Output directory
    #[arg(long)]
    out: PathBuf,
    /// Override a value of the launch file, as `egoradar launch --set` (capture.max_frames=20)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// The capture process of the launch file (default: the one running the capture service)
    #[arg(long)]
    process: Option<String>,
    /// TI board: xwr14xx, xwr16xx or xwr18xx (default: the first that holds the radar's
    /// antennas, in that order but xwr18xx before xwr16xx)
    #[arg(long)]
    device: Option<String>,
    /// LVDS lanes (2 or 4) if not the device's default
    #[arg(long)]
    lanes: Option<usize>,
    /// Re-express the radar on this board's antennas first (xwr14xx, xwr16xx, xwr18xx): for
    /// a radar no TI board holds (wheelchair-79g); the export is then of a different array, to
    /// compare with a simulated run of DIR/radar.toml (`--set capture.radar=DIR/radar.toml`)
    #[arg(long, value_name = "DEVICE")]
    on_board: Option<String>,
}

fn parse_device(flag: &str, d: &str) -> Result<Device> {
    Device::parse(d).with_context(|| format!("{flag} `{d}`: expected xwr14xx, xwr16xx or xwr18xx"))
}

/// The launch file `path` (after `set`) and the simulator settings of its capture process:
/// `process`, or the one running the capture service. Refused when that process does not
/// simulate (nothing to export).
pub(crate) fn simulated_capture(
    path: &Path,
    set: &[String],
    process: Option<&str>,
) -> Result<(egoradar_launcher::LaunchFile, capture::SimulatorSection)> {
    let launch = egoradar_launcher::load_launch(path, set, crate::services::KNOWN_SERVICES)?;
    let process = match process {
        Some(name) => launch
            .process(name)
            .with_context(|| format!("{}: no process `{name}`", path.display()))?,
        None => launch
            .processes
            .iter()
            .find(|p| p.service == "capture")
            .with_context(|| format!("{}: no capture process", path.display()))?,
    };
    let parts = capture::simulator_section(process.config.clone()).with_context(|| {
        format!(
            "{}: process `{}`: only a simulated run can be exported",
            path.display(),
            process.name
        )
    })?;
    Ok((launch, parts))
}

pub fn export(args: &ExportArgs) -> Result<()> {
    let (launch, parts) = simulated_capture(&args.launch, &args.set, args.process.as_deref())?;
    let mut radar = parts.radar;
    let original = radar.name.clone();
    if let Some(d) = &args.on_board {
        radar = on_board(&radar, parse_device("--on-board", d)?)?;
    }
    let sim = Simulator::new(radar, &parts.simulation).context("simulation settings")?;
    let options = ExportOptions {
        device: match (&args.device, &args.on_board) {
            (Some(d), _) => Some(parse_device("--device", d)?),
            (None, Some(d)) => Some(parse_device("--on-board", d)?),
            (None, None) => None,
        },
        lanes: args.lanes,
    };
    let total = sim.frame_count();
    tracing::info!(
        "exporting {total} frames of {} ({}) to {}",
        launch.name,
        sim.radar().name,
        args.out.display()
    );
    let start = Instant::now();
    let mut last = Instant::now();
    let report = export_simulation(&sim, &args.out, &options, &mut |done, total| {
        if last.elapsed().as_secs_f64() >= 2.0 || done == total {
            last = Instant::now();
            tracing::info!(
                "frame {done}/{total} ({:.0} %, {:.1} s)",
                100.0 * done as f64 / total.max(1) as f64,
                start.elapsed().as_secs_f64()
            );
        }
    })
    .with_context(|| format!("exporting {} as a TI capture", args.launch.display()))?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    println!(
        "{} frames of {} on the {} ({} bytes per frame, {} frames with clipped samples) in {}",
        report.frames,
        sim.radar().name,
        report.device,
        report.frame_bytes,
        report.saturated_frames,
        args.out.display()
    );
    if args.on_board.is_some() {
        println!(
            "radar {original} re-expressed on the {} board as {}: its simulated twin is \
             egoradar launch {} --set capture.radar={}{}",
            report.device,
            sim.radar().name,
            args.launch.display(),
            abs(&report.radar).display(),
            args.set
                .iter()
                .map(|s| format!(" --set {s}"))
                .collect::<String>()
        );
    }
    // The DCA1000 twin of the launch file's pipeline: seed 001's with loop closure, or seed
    // 000's without (both run the tracker and the fused odometry by default).
    let dca_launch = if launch.processes.iter().any(|p| p.service == "optimiser") {
        "launch/dca1000-file.toml"
    } else {
        "launch/dca1000-file-icp.toml"
    };
    println!("run it with:");
    println!(
        "  egoradar launch {dca_launch} --set capture.file={} --set capture.cfg={} \
         --set capture.rf={} --set capture.ground_truth={}",
        abs(&report.bin).display(),
        abs(&report.cfg).display(),
        abs(&report.radar).display(),
        abs(&report.ground_truth).display()
    );
    Ok(())
}
