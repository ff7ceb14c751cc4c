//! `source = "ti_uart"`: the TI mmWave SDK out-of-box demo's UART point cloud, from the
//! board's data port (`device`, `baud`) or a recorded stream (`file`), published straight on
//! the `detections` topic (no cubes, no DSP) with the radar configuration the tracker needs
//! (latched `config`: from the demo's `.cfg`, or a preset or radar TOML) and, for a recorded
//! run, its ground truth. A restarted capture of a file resumes at the frame after the last
//! one it published; a serial stream goes on with what the board sends.

use super::CfgKeys;
use super::{
    live_pacing, load_radar, publish_config, publish_ground_truth, read_ground_truth, seconds,
};
use anyhow::{bail, Context, Result};
use egoradar_capture::source::pose_of_frame;
use egoradar_capture::ti_cfg::load_cfg;
use egoradar_capture::ti_uart::source::{SerialConfig, TiNext, TiUartSource};
use egoradar_capture::ti_uart::{to_detection, Bins, DecoderConfig};
use egoradar_node::{Checkpoint, Counters, HealthReporter, ProcessContext, TopicPublisher};
use egoradar_types::frames::TumPose;
use egoradar_types::topics::{Detections, GroundTruth};
use egoradar_types::RadarConfig;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The data port's rate in TI's demo `.cfg`s and visualizer.
pub const DEFAULT_BAUD: u32 = 921_600;

pub struct TiUartSettings {
    input: InputSettings,
    radar: RadarConfig,
    ground_truth: Option<Vec<TumPose>>,
    realtime: bool,
    max_frames: Option<u64>,
    decoder: DecoderConfig,
}

enum InputSettings {
    File(PathBuf),
    Serial(SerialConfig),
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
struct TiUartSection {
    /// A recorded stream (the bytes of the data port).
    file: Option<PathBuf>,
    /// The board's data port, e.g. /dev/ttyUSB1 (the XDS110's second, "auxiliary" port).
    device: Option<PathBuf>,
    baud: Option<u32>,
    /// The radar: a preset or radar TOML ...
    radar: Option<String>,
    /// ... or the demo's `.cfg` (with `rf`, `board`, `max_range_m`, `mount` for what it does
    /// not carry).
    cfg: Option<PathBuf>,
    /// The TI family of the `.cfg` (xwr14xx, xwr16xx, xwr18xx), if its comments and
    /// channels do not tell.
    board: Option<String>,
    ground_truth: Option<PathBuf>,
    pacing: Option<String>,
    max_frames: Option<u64>,
    idle_timeout_s: f64,
    start_timeout_s: f64,
    queue_chunks: usize,
    max_packet_bytes: usize,
}

impl Default for TiUartSection {
    fn default() -> Self {
        Self {
            file: None,
            device: None,
            baud: None,
            radar: None,
            cfg: None,
            board: None,
            ground_truth: None,
            pacing: None,
            max_frames: None,
            idle_timeout_s: 2.0,
            start_timeout_s: 0.0,
            queue_chunks: 64,
            max_packet_bytes: DecoderConfig::default().max_packet_bytes,
        }
    }
}

pub fn parse_ti_uart(mut section: toml::Table) -> Result<TiUartSettings> {
    // `device` is the serial device here; the .cfg's TI family is `board`.
    let device = section.remove("device");
    let board = section.remove("board");
    let mut keys = CfgKeys::take(&mut section)?;
    if let Some(v) = device {
        section.insert("device".into(), v);
    }
    if let Some(v) = board {
        section.insert("board".into(), v);
    }
    let s: TiUartSection = section.try_into().context("capture (source `ti_uart`)")?;
    keys.device = s.board.clone();
    let radar = match (&s.radar, &s.cfg) {
        (Some(spec), None) => {
            if keys.rf.is_some() || keys.device.is_some() || keys.mount.is_some() {
                bail!("capture.rf, board and mount go with capture.cfg; a radar TOML has them");
            }
            load_radar(spec).with_context(|| format!("capture.radar = {spec:?}"))?
        }
        (None, Some(cfg)) => {
            let options = keys.options()?;
            load_cfg(cfg, &options.cfg)?.1
        }
        _ => bail!(
            "capture (source `ti_uart`): give the radar as capture.radar (a preset or radar \
             TOML) or capture.cfg (the demo's .cfg): one of them, the tracker's noise model \
             and the frame stamps come from it"
        ),
    };
    if let Some(v) = s.max_frames.filter(|v| *v == 0) {
        bail!("capture.max_frames must be at least 1, got {v}");
    }
    if !(1024..=(16 << 20)).contains(&s.max_packet_bytes) {
        bail!(
            "capture.max_packet_bytes = {}: between 1024 and 16 MiB",
            s.max_packet_bytes
        );
    }
    let input = match (s.file, s.device) {
        (Some(file), None) => {
            if s.baud.is_some() {
                bail!("capture.baud goes with capture.device, not a recorded capture.file");
            }
            if !file.is_file() {
                bail!("capture.file: {} is not a readable file", file.display());
            }
            InputSettings::File(file)
        }
        (None, Some(device)) => {
            let baud = s.baud.unwrap_or(DEFAULT_BAUD);
            if !(1200..=12_000_000).contains(&baud) {
                bail!("capture.baud = {baud}: not a UART rate (the demo's data port: 921600)");
            }
            let idle_timeout = seconds("idle_timeout_s", s.idle_timeout_s)?;
            if idle_timeout.as_secs_f64() <= radar.frame_period_s() {
                bail!(
                    "capture.idle_timeout_s = {} s must exceed the frame period ({} s): the \
                     board is silent between frames",
                    s.idle_timeout_s,
                    radar.frame_period_s()
                );
            }
            if !(1..=4096).contains(&s.queue_chunks) {
                bail!(
                    "capture.queue_chunks = {}: between 1 and 4096 chunks of 4 KiB",
                    s.queue_chunks
                );
            }
            InputSettings::Serial(SerialConfig {
                device,
                baud,
                idle_timeout,
                start_timeout: Some(seconds("start_timeout_s", s.start_timeout_s)?)
                    .filter(|d| !d.is_zero()),
                queue_chunks: s.queue_chunks,
            })
        }
        _ => bail!(
            "capture (source `ti_uart`): give capture.file (a recorded stream) or \
             capture.device (the board's data port, e.g. /dev/ttyUSB1), not both"
        ),
    };
    Ok(TiUartSettings {
        input,
        radar,
        ground_truth: read_ground_truth(s.ground_truth.as_deref())?,
        realtime: live_pacing(s.pacing.as_deref())?,
        max_frames: s.max_frames,
        decoder: DecoderConfig {
            max_packet_bytes: s.max_packet_bytes,
            ..DecoderConfig::default()
        },
    })
}

/// Where a restarted capture goes on: the frame after the last one it published (the other
/// sources' checkpoint), and that frame's number, with which a live stream goes on forward.
#[derive(serde::Serialize, serde::Deserialize)]
struct TiCheckpoint {
    next_frame: u64,
    #[serde(default)]
    frame_number: Option<u32>,
}

pub fn run_ti_uart(settings: TiUartSettings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    let radar = settings.radar;
    let node = ctx.domain.node(&ctx.process)?;
    let mut detections = TopicPublisher::<Detections>::new(&node, &ctx.sensor, ctx.pacing, 128)?;
    let mut ground_truth = TopicPublisher::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let config = publish_config(&node, &ctx, &radar)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let mut source = match &settings.input {
        InputSettings::File(path) => {
            TiUartSource::open_file(path, settings.decoder, radar.frame_rate_hz)?
        }
        // Opened before ready: a board started after that loses nothing.
        InputSettings::Serial(cfg) => {
            TiUartSource::open_serial(cfg.clone(), settings.decoder, radar.frame_rate_hz)?
        }
    }
    .with_max_frames(settings.max_frames);
    let what = match &settings.input {
        InputSettings::File(p) => p.display().to_string(),
        InputSettings::Serial(c) => format!("{} at {} baud", c.device.display(), c.baud),
    };
    let checkpoint = Checkpoint::new(&ctx.run_dir, &ctx.process);
    let mut resumed = false;
    match checkpoint.load::<TiCheckpoint>() {
        Ok(Some(cp)) => {
            resumed = true;
            if source.resume_at(cp.next_frame, cp.frame_number) {
                tracing::warn!("resuming after a restart at frame {}", cp.next_frame);
            } else {
                tracing::warn!(
                    "restarted: the serial stream goes on with what the board sends now \
                     (frames after {} were lost)",
                    cp.next_frame
                );
            }
        }
        Ok(None) => {}
        Err(e) => tracing::error!("cannot resume, starting the stream again: {e:#}"),
    }
    let realtime = settings.realtime && !source.is_live();
    let bins = Bins::of(&radar);
    let mount = radar.mount;
    ctx.mark_ready()?;
    tracing::info!(
        "TI demo UART stream from {what} ({}, {} Hz frames){}",
        radar.name,
        radar.frame_rate_hz,
        if realtime { ", real-time" } else { "" }
    );
    let start = Instant::now();
    let mut first_stamp = None;
    let mut gt_file = None;
    let mut counters = Vec::new();
    let mut result = Ok(());
    let extra = [("capture.resumed", u64::from(resumed))];
    loop {
        if node.wait(Duration::ZERO).is_err() {
            tracing::info!("stop requested");
            break;
        }
        let next = match source.next_frame() {
            Ok(n) => n,
            Err(e) => {
                result = Err(anyhow::Error::from(e).context(format!("reading {what}")));
                break;
            }
        };
        match next {
            TiNext::Frame(meta) => {
                if realtime {
                    let first = *first_stamp.get_or_insert(meta.stamp_ns);
                    let due = Duration::from_nanos(meta.stamp_ns.saturating_sub(first));
                    if let Some(wait) = due.checked_sub(start.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let frame = source.frame();
                let n = frame.points.len();
                detections.publish_with(meta.stamp_ns, n, |h, out| {
                    h.stream.flags = meta.flags;
                    h.candidates = frame.header.num_detected_obj;
                    for (o, p) in out.iter_mut().zip(&frame.points) {
                        *o = to_detection(p, &mount, &bins);
                    }
                    Ok(())
                })?;
                let gt = pose_of_frame(settings.ground_truth.as_deref(), meta.index, meta.stamp_ns);
                if let Some(gt) = gt {
                    publish_ground_truth(&mut ground_truth, &mut gt_file, &ctx, resumed, gt)?;
                }
                checkpoint.save(&TiCheckpoint {
                    next_frame: meta.index + 1,
                    frame_number: source.last_frame_number(),
                })?;
            }
            TiNext::NotYet => {}
            TiNext::End => break,
        }
        config.update_connections();
        counters.clear();
        source.counters(&mut counters);
        counters.extend(extra);
        health.tick(&[&detections as &dyn Counters, &ground_truth], &counters)?;
    }
    counters.clear();
    source.counters(&mut counters);
    counters.extend(extra);
    health.report(&[&detections as &dyn Counters, &ground_truth], &counters)?;
    let end = source.end_stamp_ns();
    detections.end_of_stream(end)?;
    ground_truth.end_of_stream(end)?;
    let why = match source.close() {
        Ok(why) => why,
        Err(e) => {
            let why = format!("source error: {e:#}");
            result = result.and(Err(anyhow::Error::from(e)));
            why
        }
    };
    let s = *source.stats();
    tracing::info!(
        "{why}: published {} frames in {:.1} s; {} bytes, {} points, {} resyncs ({} bytes \
         skipped), {} corrupt, {} unsupported, {} truncated, {} TLVs skipped",
        detections.sent().saturating_sub(1),
        start.elapsed().as_secs_f64(),
        s.bytes,
        s.points,
        s.resyncs,
        s.skipped_bytes,
        s.corrupt,
        s.unsupported,
        s.truncated,
        s.skipped_tlvs
    );
    write_summary(&ctx, &what, &why, &counters)?;
    result
}

/// `capture_ti_uart.json` in the run directory: the stream's final counters.
fn write_summary(
    ctx: &ProcessContext,
    input: &str,
    why: &str,
    counters: &[(&str, u64)],
) -> Result<()> {
    let mut m = serde_json::Map::new();
    m.insert("input".into(), input.into());
    m.insert("end".into(), why.into());
    for (k, v) in counters {
        m.insert((*k).into(), (*v).into());
    }
    std::fs::create_dir_all(&ctx.run_dir)?;
    let path = ctx.run_dir.join("capture_ti_uart.json");
    std::fs::write(&path, serde_json::to_string_pretty(&m)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        text.parse().unwrap()
    }

    const DEMO_CFG: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/services/capture/tests/data/xwr18xx_profile_3d.cfg"
    );

    #[test]
    fn a_board_section_takes_the_demo_cfg_and_the_serial_device() {
        let s = parse_ti_uart(table(&format!(
            "device = \"/dev/ttyUSB1\"\ncfg = \"{DEMO_CFG}\"\nboard = \"xwr18xx\"\n\
             mount = {{ height_m = 0.5 }}\nstart_timeout_s = 3.0"
        )))
        .unwrap();
        // frameCfg 0 2 16 0 100: 100 ms frames.
        assert!((s.radar.frame_rate_hz - 10.0).abs() < 1e-12);
        assert_eq!(s.radar.mount.height_m, 0.5);
        let InputSettings::Serial(c) = &s.input else {
            panic!("a serial input");
        };
        assert_eq!(c.device, PathBuf::from("/dev/ttyUSB1"));
        assert_eq!(c.baud, DEFAULT_BAUD);
        assert_eq!(c.start_timeout, Some(Duration::from_secs(3)));
        assert!(!s.realtime);
        // The board family must be one.
        let err = parse_ti_uart(table(&format!(
            "device = \"/dev/ttyUSB1\"\ncfg = \"{DEMO_CFG}\"\nboard = \"xwr99xx\""
        )))
        .err()
        .unwrap();
        assert!(format!("{err:#}").contains("xwr99xx"), "{err:#}");
        // Both radars, or a .cfg's keys with a radar TOML, are refused.
        for text in [
            format!("device = \"/dev/x\"\ncfg = \"{DEMO_CFG}\"\nradar = \"iwr1443\""),
            "device = \"/dev/x\"\nradar = \"iwr1443\"\nboard = \"xwr18xx\"".to_string(),
            "device = \"/dev/x\"\nradar = \"iwr1443\"\nbaud = 300".to_string(),
            "device = \"/dev/x\"\nradar = \"iwr1443\"\nmax_packet_bytes = 10".to_string(),
        ] {
            assert!(parse_ti_uart(table(&text)).is_err(), "{text}");
        }
    }
}
