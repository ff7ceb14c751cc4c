//! `egoradar export-ti-uart LAUNCH --out DIR`: a simulated run of a launch file written as the
//! TI mmWave SDK out-of-box demo's UART stream. Each frame is rendered (raw ADC, as the
//! simulated run renders it), processed by the launch file's DSP (as the simulated run's
//! `dsp` process does, and as the demo's on-chip chain does on a board) and its detections
//! sent as the demo sends its point cloud: a TLV packet with the points in TI's sensor frame
//! (type 1: x right, y along boresight, z up, radial velocity) and their SNR and noise in
//! 0.1 dB (type 7). Written: `stream.bin` (the bytes of the data port), `radar.toml` (the
//! radar, for the tracker's noise model and the frame period) and `groundtruth.tum`; printed:
//! the command that runs `launch/ti-demo-uart.toml` on them.

use crate::export_cmd::simulated_capture;
use anyhow::{Context, Result};
use egoradar_capture::dca1000_export::exact_tum_line;
use egoradar_capture::ti_uart::{
    encode_frame, from_detection, EncodeHeader, TiPoint, PLATFORM_XWR18XX, SDK_VERSION_3_5,
};
use egoradar_capture::Simulator;
use egoradar_dsp::{DspConfig, Processor};
use egoradar_types::msg::ComplexI16;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The stream.
pub const STREAM_FILE: &str = "stream.bin";
/// The radar configuration.
pub const RADAR_FILE: &str = "radar.toml";
/// The ground truth, TUM.
pub const GROUND_TRUTH_FILE: &str = "groundtruth.tum";
/// The clock of the R4F that stamps `timeCpuCycles` on the xWR18xx demo, Hz.
pub const CPU_CLOCK_HZ: f64 = 200e6;

#[derive(clap::Args)]
pub struct ExportTiArgs {
    /// Launch file whose capture process simulates the run, e.g. launch/wheelchair-1kmh.toml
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
}

/// What was written.
pub struct TiExport {
    pub frames: usize,
    pub points: usize,
    pub bytes: u64,
}

/// Render, process and write every frame of `sim` into `stream` (and the ground truth).
pub fn write_stream(
    sim: &Simulator,
    dsp: &DspConfig,
    stream: &mut dyn Write,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<TiExport> {
    let radar = sim.radar();
    let mut processor = Processor::new(radar, dsp).context("dsp for this radar")?;
    let mut cube = vec![ComplexI16::default(); radar.samples_per_frame()];
    let mut points: Vec<TiPoint> = Vec::new();
    let mut packet = Vec::new();
    let total = sim.frame_count();
    let mut out = TiExport {
        frames: 0,
        points: 0,
        bytes: 0,
    };
    for k in 0..total {
        sim.render_frame(k, &mut cube)?;
        let frame = processor.process_samples(&cube);
        points.clear();
        points.extend(
            frame
                .detections
                .iter()
                .map(|d| from_detection(d, &radar.mount)),
        );
        packet.clear();
        let cycles = (sim.frame_stamp_ns(k) as f64 * 1e-9 * CPU_CLOCK_HZ) as u64;
        encode_frame(
            &EncodeHeader {
                version: SDK_VERSION_3_5,
                platform: PLATFORM_XWR18XX,
                // The demo counts frames from 1.
                frame_number: k as u32 + 1,
                time_cpu_cycles: cycles as u32,
                sub_frame_number: 0,
            },
            &points,
            true,
            &[],
            &mut packet,
        );
        stream.write_all(&packet)?;
        out.frames += 1;
        out.points += points.len();
        out.bytes += packet.len() as u64;
        progress(k + 1, total);
    }
    stream.flush()?;
    Ok(out)
}

pub fn export(args: &ExportTiArgs) -> Result<()> {
    let (launch, parts) = simulated_capture(&args.launch, &args.set, args.process.as_deref())?;
    // The launch file's DSP settings: the detections are those of its simulated run.
    let dsp: DspConfig = match launch.processes.iter().find(|p| p.service == "dsp") {
        Some(p) => p.config.clone().try_into().context("dsp configuration")?,
        None => DspConfig::default(),
    };
    let sim = Simulator::new(parts.radar, &parts.simulation).context("simulation settings")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let path = |f: &str| args.out.join(f);
    std::fs::write(path(RADAR_FILE), sim.radar().to_toml())
        .with_context(|| format!("writing {}", path(RADAR_FILE).display()))?;
    let mut gt = egoradar_types::frames::tum_header("odom");
    for p in sim.ground_truth_tum() {
        gt += &exact_tum_line(&p);
    }
    std::fs::write(path(GROUND_TRUTH_FILE), gt)
        .with_context(|| format!("writing {}", path(GROUND_TRUTH_FILE).display()))?;
    let file = std::fs::File::create(path(STREAM_FILE))
        .with_context(|| format!("creating {}", path(STREAM_FILE).display()))?;
    let mut stream = std::io::BufWriter::new(file);
    let total = sim.frame_count();
    tracing::info!(
        "exporting {total} frames of {} ({}) as the TI demo's UART stream to {}",
        launch.name,
        sim.radar().name,
        args.out.display()
    );
    let start = Instant::now();
    let mut last = Instant::now();
    let report = write_stream(&sim, &dsp, &mut stream, &mut |done, total| {
        if last.elapsed().as_secs_f64() >= 2.0 || done == total {
            last = Instant::now();
            tracing::info!(
                "frame {done}/{total} ({:.0} %, {:.1} s)",
                100.0 * done as f64 / total.max(1) as f64,
                start.elapsed().as_secs_f64()
            );
        }
    })
    .with_context(|| format!("writing {}", path(STREAM_FILE).display()))?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    println!(
        "{} frames of {} ({} points, {} bytes, {:.0} bytes/s at {} Hz: {:.0} % of a 921600-baud \
         port) in {}",
        report.frames,
        sim.radar().name,
        report.points,
        report.bytes,
        report.bytes as f64 / report.frames.max(1) as f64 * sim.radar().frame_rate_hz,
        sim.radar().frame_rate_hz,
        // 10 bits per byte on the wire (8N1).
        100.0 * report.bytes as f64 * 10.0 * sim.radar().frame_rate_hz
            / report.frames.max(1) as f64
            / 921_600.0,
        args.out.display()
    );
    println!("run it with:");
    println!(
        "  egoradar launch launch/ti-demo-uart.toml --set capture.file={} --set \
         capture.radar={} --set capture.ground_truth={}",
        abs(&path(STREAM_FILE)).display(),
        abs(&path(RADAR_FILE)).display(),
        abs(&path(GROUND_TRUTH_FILE)).display()
    );
    Ok(())
}
