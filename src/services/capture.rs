//! capture: renders (simulator), reads (DCA1000 `.bin`, MCAP replay) or receives (the
//! DCA1000's raw UDP stream) raw ADC cubes and publishes them in place in shared memory,
//! with the radar configuration (latched) and the ground truth when there is one.

use super::replay::{replay, ReplayOptions};
use super::take_string;
use anyhow::{bail, Context, Result};
use egoradar_capture::dca1000::{open_capture, BinLayout, CaptureOptions};
use egoradar_capture::dca1000_udp::{
    Dca1000UdpReceiver, Frame, Stats as UdpStats, UdpReceiverConfig, MAX_PAYLOAD,
};
use egoradar_capture::ti_cfg::{load_cfg, CfgOptions, Device};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_node::{Counters, HealthReporter, Pacing, ProcessContext, TopicPublisher};
use egoradar_types::frames::{format_tum, tum_line, TumPose};
use egoradar_types::msg::{ComplexI16, CubeHeader, GroundTruthPose, StreamHeader};
use egoradar_types::msg::{FLAG_SATURATED, SAMPLE_FORMAT_COMPLEX, SAMPLE_FORMAT_REAL};
use egoradar_types::topics::{Cube, GroundTruth, RadarConfigTopic};
use egoradar_types::{AdcFormat, RadarConfig};
use iceoryx2::prelude::*;
use std::io::Write;
use std::net::ToSocketAddrs;
use std::time::{Duration, Instant};

/// A preset name, or a path to a radar configuration TOML file.
pub fn load_radar(spec: &str) -> Result<RadarConfig> {
    if egoradar_types::config::PRESET_NAMES.contains(&spec) {
        return Ok(RadarConfig::preset(spec)?);
    }
    let text = std::fs::read_to_string(spec).with_context(|| {
        format!(
            "radar `{spec}` is neither a preset ({}) nor a readable file",
            egoradar_types::config::PRESET_NAMES.join(", ")
        )
    })?;
    RadarConfig::from_toml(&text).with_context(|| format!("radar configuration {spec}"))
}

/// A parsed, validated capture section.
pub enum Settings {
    Simulator(Box<SimSettings>),
    /// Replay of a recording (`source = "mcap"`, `file = ...`).
    Mcap(ReplayOptions),
    /// A TI DCA1000 raw capture with the mmWave SDK `.cfg` that made it.
    Dca1000(Dca1000Settings),
    /// The DCA1000's live raw UDP data stream, shaped by the `.cfg` the radar runs.
    Dca1000Udp(Box<Dca1000UdpSettings>),
}

pub struct Dca1000Settings {
    bin: std::path::PathBuf,
    cfg: std::path::PathBuf,
    options: CaptureOptions,
    /// Optional ground truth (TUM), one pose per frame in order.
    ground_truth: Option<Vec<TumPose>>,
    realtime: bool,
}

/// The keys shared by the DCA1000 sources for what a `.cfg` does not carry.
const CFG_OPTION_KEYS: &str = "rf, device, max_range_m, mount, lanes";

/// What the `.cfg` does not say: `rf` (a preset or radar TOML whose name, maximum range,
/// mount and RF front end are taken, e.g. the `radar.toml` of `egoradar export-dca1000`),
/// then `device`, `max_range_m` and `mount` (a table of `x_m`, `y_m`, `height_m`,
/// `yaw_rad`) over it; and `lanes` (LVDS lanes, if not the device's default).
fn take_capture_options(section: &mut toml::Table) -> Result<CaptureOptions> {
    let mut cfg = match take_string(section, "rf")? {
        Some(spec) => CfgOptions::from_radar(
            &load_radar(&spec).with_context(|| format!("capture.rf = {spec:?}"))?,
        ),
        None => CfgOptions::default(),
    };
    if let Some(d) = take_string(section, "device")? {
        cfg.device = Some(Device::parse(&d).with_context(|| {
            format!("capture.device `{d}`: expected xwr14xx, xwr16xx or xwr18xx")
        })?);
    }
    if let Some(v) = section.remove("max_range_m") {
        let r = v
            .as_float()
            .or_else(|| v.as_integer().map(|i| i as f64))
            .filter(|r| r.is_finite() && *r > 0.0)
            .context("capture.max_range_m must be a positive number of metres")?;
        cfg.max_range_m = Some(r);
    }
    if let Some(v) = section.remove("mount") {
        let toml::Value::Table(t) = v else {
            bail!("capture.mount must be a table of x_m, y_m, height_m, yaw_rad");
        };
        for (k, v) in t {
            let x = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .filter(|x| x.is_finite())
                .with_context(|| format!("capture.mount.{k} must be a finite number"))?;
            match k.as_str() {
                "x_m" => cfg.mount.x_m = x,
                "y_m" => cfg.mount.y_m = x,
                "height_m" => cfg.mount.height_m = x,
                "yaw_rad" => cfg.mount.yaw_rad = x,
                other => {
                    bail!("capture.mount: unknown key `{other}` (x_m, y_m, height_m, yaw_rad)")
                }
            }
        }
    }
    let lanes = match section.remove("lanes") {
        None => None,
        Some(v) => Some(
            v.as_integer()
                .filter(|l| *l == 2 || *l == 4)
                .context("capture.lanes must be 2 or 4")? as usize,
        ),
    };
    Ok(CaptureOptions {
        cfg,
        lanes,
        ..CaptureOptions::default()
    })
}

/// `ground_truth = "FILE.tum"`: one pose per frame, in frame order.
fn take_ground_truth(section: &mut toml::Table) -> Result<Option<Vec<TumPose>>> {
    take_string(section, "ground_truth")?
        .map(|p| -> Result<Vec<TumPose>> {
            let text = std::fs::read_to_string(&p)
                .with_context(|| format!("capture.ground_truth: reading {p}"))?;
            egoradar_types::frames::parse_tum(&text)
                .with_context(|| format!("capture.ground_truth {p}"))
        })
        .transpose()
}

fn parse_dca1000(mut section: toml::Table) -> Result<Dca1000Settings> {
    let bin =
        take_string(&mut section, "file")?.context("capture.file: the DCA1000 .bin capture")?;
    let cfg = take_string(&mut section, "cfg")?
        .context("capture.cfg: the TI mmWave SDK .cfg of the capture")?;
    let ground_truth = take_ground_truth(&mut section)?;
    let options = take_capture_options(&mut section)?;
    let realtime = take_string(&mut section, "pacing")?
        .map(|p| Pacing::parse(&p))
        .transpose()?
        == Some(Pacing::Live);
    if let Some(k) = section.keys().next() {
        bail!(
            "capture: unknown key `{k}` for source `dca1000` (file, cfg, ground_truth, pacing, \
             {CFG_OPTION_KEYS})"
        );
    }
    // Open once now so a bad file or .cfg is refused before anything starts.
    open_capture(
        std::path::Path::new(&bin),
        std::path::Path::new(&cfg),
        &options,
    )?;
    Ok(Dca1000Settings {
        bin: bin.into(),
        cfg: cfg.into(),
        options,
        ground_truth,
        realtime,
    })
}

/// Stamp of frame `k`: the simulator's formula, so a capture exported from a simulated run
/// carries the same stamps as the run.
fn frame_stamp_ns(radar: &RadarConfig, k: u64) -> u64 {
    (k as f64 * 1e9 / radar.frame_rate_hz).round() as u64
}

/// Publishes frame `k`'s ground-truth pose (if the file has one) and writes it to
/// `groundtruth.tum`.
fn publish_ground_truth(
    poses: Option<&Vec<TumPose>>,
    file: Option<&mut GroundTruthFile>,
    publisher: &mut TopicPublisher<GroundTruth>,
    k: u64,
    stamp: u64,
) -> Result<()> {
    let (Some(gt), Some(file)) = (poses, file) else {
        return Ok(());
    };
    let Some(p) = gt.get(k as usize) else {
        return Ok(());
    };
    let pose = GroundTruthPose {
        stamp_ns: stamp,
        x_m: p.x,
        y_m: p.y,
        z_m: p.z,
        yaw_rad: p.yaw,
        ..Default::default()
    };
    publisher.publish_with(stamp, 1, |_, out| {
        out[0] = pose;
        Ok(())
    })?;
    file.write(&pose)
}

fn run_dca1000(settings: Dca1000Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    let mut cap = open_capture(&settings.bin, &settings.cfg, &settings.options)?;
    let radar = cap.radar.clone();
    let node = ctx.domain.node(&ctx.process)?;
    let mut cube =
        TopicPublisher::<Cube>::new(&node, &ctx.sensor, ctx.pacing, radar.samples_per_frame())?;
    let mut ground_truth = TopicPublisher::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let config = publish_config(&node, &ctx, &radar)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let mut gt_file = match &settings.ground_truth {
        Some(_) => Some(GroundTruthFile::create(&ctx)?),
        None => None,
    };
    ctx.mark_ready()?;
    tracing::info!(
        "reading {} ({} device, {})",
        settings.bin.display(),
        cap.device.name(),
        radar.name
    );
    let sample_format = cap.reader.layout().sample_format();
    let mut buffer = vec![ComplexI16::default(); radar.samples_per_frame()];
    let start = Instant::now();
    let mut k = 0u64;
    let mut failure = None;
    loop {
        if node.wait(Duration::ZERO).is_err() {
            break;
        }
        let frame = match cap.reader.read_frame(&mut buffer) {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                // Every complete frame before the damage has been published.
                failure = Some(e);
                break;
            }
        };
        let stamp = frame_stamp_ns(&radar, k);
        if settings.realtime {
            if let Some(wait) = Duration::from_nanos(stamp).checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        cube.publish_with(stamp, buffer.len(), |h, out| {
            out.copy_from_slice(&buffer);
            *h = cube_header(&radar, h.stream, sample_format);
            h.lost_samples = frame.lost_samples;
            h.stream.flags |= frame.flags();
            Ok(())
        })?;
        publish_ground_truth(
            settings.ground_truth.as_ref(),
            gt_file.as_mut(),
            &mut ground_truth,
            k,
            stamp,
        )?;
        config.update_connections();
        health.tick(
            &[&cube as &dyn Counters, &ground_truth],
            &[("frames", k + 1)],
        )?;
        k += 1;
    }
    let end = frame_stamp_ns(&radar, k);
    cube.end_of_stream(end)?;
    ground_truth.end_of_stream(end)?;
    if let Some(f) = gt_file.as_mut() {
        f.flush()?;
    }
    health.report(&[&cube as &dyn Counters, &ground_truth], &[("frames", k)])?;
    match failure {
        Some(e) => Err(anyhow::Error::from(e).context(format!("after {k} complete frames"))),
        None => {
            tracing::info!("published {k} frames from {}", settings.bin.display());
            Ok(())
        }
    }
}

/// The host address the DCA1000 sends its data to is 192.168.33.30, port 4098 (TI's
/// defaults); any local address receives it, loopback included.
pub const DEFAULT_UDP_BIND: &str = "0.0.0.0:4098";

/// `source = "dca1000_udp"`: the DCA1000's live raw data stream.
pub struct Dca1000UdpSettings {
    cfg: std::path::PathBuf,
    options: CaptureOptions,
    ground_truth: Option<Vec<TumPose>>,
    bind: String,
    /// After the first packet: no packet for this long ends the stream.
    idle_timeout: Duration,
    /// Before the first packet: give up after this long (`None`: wait until stopped).
    start_timeout: Option<Duration>,
    max_frames: Option<u64>,
    window_frames: usize,
    packet_bytes: Option<usize>,
    queue_frames: usize,
    recv_buffer_bytes: usize,
}

fn take_seconds(section: &mut toml::Table, key: &str) -> Result<Option<Duration>> {
    section
        .remove(key)
        .map(|v| {
            v.as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .filter(|s| s.is_finite() && *s >= 0.0 && *s < 1e9)
                .map(Duration::from_secs_f64)
                .with_context(|| format!("capture.{key} must be a non-negative number of seconds"))
        })
        .transpose()
}

fn take_count(section: &mut toml::Table, key: &str, min: i64) -> Result<Option<i64>> {
    section
        .remove(key)
        .map(|v| {
            v.as_integer()
                .filter(|n| *n >= min)
                .with_context(|| format!("capture.{key} must be an integer of at least {min}"))
        })
        .transpose()
}

fn parse_dca1000_udp(mut section: toml::Table) -> Result<Dca1000UdpSettings> {
    let cfg = take_string(&mut section, "cfg")?
        .context("capture.cfg: the TI mmWave SDK .cfg the radar runs")?;
    let ground_truth = take_ground_truth(&mut section)?;
    let options = take_capture_options(&mut section)?;
    // Live or lossless applies to the subscribers (the launcher passes it on); the stream
    // itself always comes at the sensor's pace.
    if let Some(p) = take_string(&mut section, "pacing")? {
        Pacing::parse(&p)?;
    }
    let bind = take_string(&mut section, "bind")?.unwrap_or_else(|| DEFAULT_UDP_BIND.into());
    if bind
        .to_socket_addrs()
        .map(|mut a| a.next().is_none())
        .unwrap_or(true)
    {
        bail!("capture.bind `{bind}` is not an address:port (e.g. {DEFAULT_UDP_BIND})");
    }
    let idle_timeout =
        take_seconds(&mut section, "idle_timeout_s")?.unwrap_or(Duration::from_secs(2));
    if idle_timeout.is_zero() {
        bail!("capture.idle_timeout_s must be positive (it must exceed the frame period)");
    }
    let start_timeout = take_seconds(&mut section, "start_timeout_s")?.filter(|d| !d.is_zero());
    let max_frames = take_count(&mut section, "max_frames", 1)?.map(|n| n as u64);
    let window_frames = take_count(&mut section, "window_frames", 1)?.unwrap_or(2) as usize;
    // Each slot holds a whole frame (about 1.5 MB on an IWR1443): bounded so that a typo is an
    // error, not an allocation that takes the machine's memory.
    if window_frames > 64 {
        bail!("capture.window_frames = {window_frames}: at most 64 frames are reassembled at once");
    }
    let packet_bytes = take_count(&mut section, "packet_bytes", 1)?.map(|n| n as usize);
    if let Some(n) = packet_bytes.filter(|n| *n > MAX_PAYLOAD) {
        bail!("capture.packet_bytes = {n}: a DCA1000 packet carries at most {MAX_PAYLOAD} bytes");
    }
    let queue_frames = take_count(&mut section, "queue_frames", 1)?.unwrap_or(32) as usize;
    if queue_frames > 4096 {
        bail!(
            "capture.queue_frames = {queue_frames}: at most 4096 frames can wait for the pipeline"
        );
    }
    let recv_buffer_bytes =
        take_count(&mut section, "recv_buffer_bytes", 1)?.unwrap_or(8 << 20) as usize;
    if let Some(k) = section.keys().next() {
        bail!(
            "capture: unknown key `{k}` for source `dca1000_udp` (cfg, bind, ground_truth, \
             pacing, idle_timeout_s, start_timeout_s, max_frames, window_frames, packet_bytes, \
             queue_frames, recv_buffer_bytes, {CFG_OPTION_KEYS})"
        );
    }
    // Parse the .cfg now so a bad one is refused before anything starts.
    let settings = Dca1000UdpSettings {
        cfg: cfg.into(),
        options,
        ground_truth,
        bind,
        idle_timeout,
        start_timeout,
        max_frames,
        window_frames,
        packet_bytes,
        queue_frames,
        recv_buffer_bytes,
    };
    let (radar, layout) = udp_layout(&settings)?;
    let idle_floor = Duration::from_secs_f64(radar.frame_period_s());
    if settings.idle_timeout <= idle_floor {
        bail!(
            "capture.idle_timeout_s = {} s must exceed the frame period ({} s): the DCA1000 is \
             silent between frames",
            settings.idle_timeout.as_secs_f64(),
            idle_floor.as_secs_f64()
        );
    }
    tracing::debug!(frame_bytes = layout.frame_bytes(), "DCA1000 UDP layout");
    Ok(settings)
}

/// The radar of the `.cfg` and the layout of its frames in the stream.
fn udp_layout(s: &Dca1000UdpSettings) -> Result<(RadarConfig, BinLayout)> {
    let (parsed, radar) = load_cfg(&s.cfg, &s.options.cfg)?;
    let device = parsed.device(s.options.cfg.device);
    let mut layout = BinLayout::from_cfg(&parsed, device, &radar)?;
    if let Some(l) = s.options.lanes {
        layout = layout.with_lanes(l)?;
    }
    Ok((radar, layout))
}

/// Why the receive thread stopped.
enum StreamEnd {
    /// No packet for the idle timeout.
    Idle,
    /// Asked to stop (signal, frame count reached).
    Stopped,
}

/// The receive side of the UDP source: the socket drained as fast as packets come (so the
/// kernel buffer never fills because the pipeline is busy), frames handed over through a
/// bounded queue; frames that find the queue full are dropped and counted.
fn receive_loop(
    mut receiver: Dca1000UdpReceiver,
    settings: &Dca1000UdpSettings,
    queue: std::sync::mpsc::SyncSender<Frame>,
    shared: &UdpShared,
) -> Result<StreamEnd> {
    use std::sync::atomic::Ordering::Relaxed;
    use std::sync::mpsc::TrySendError;
    let started = Instant::now();
    let poll = Duration::from_millis(50);
    loop {
        if shared.stop.load(Relaxed) {
            return Ok(StreamEnd::Stopped);
        }
        let frame = receiver.try_next_frame(poll)?;
        *shared.stats.lock().unwrap_or_else(|e| e.into_inner()) = receiver.stats();
        shared.foreign.store(receiver.foreign_datagrams(), Relaxed);
        match frame {
            Some(f) => match queue.try_send(f) {
                Ok(()) => {}
                Err(TrySendError::Full(f)) => {
                    let n = shared.dropped.fetch_add(1, Relaxed) + 1;
                    if n == 1 {
                        tracing::warn!(
                            frame = f.index,
                            queue = settings.queue_frames,
                            "the pipeline fell {} frames behind the DCA1000: dropping frames \
                             (counted in udp.frames_dropped)",
                            settings.queue_frames
                        );
                    }
                    receiver.recycle(f);
                }
                Err(TrySendError::Disconnected(_)) => return Ok(StreamEnd::Stopped),
            },
            None => match receiver.idle_for() {
                None => {
                    if let Some(t) = settings.start_timeout {
                        if started.elapsed() >= t {
                            bail!(
                                "no DCA1000 packet on {} within capture.start_timeout_s = {} s \
                                 (is the DCA1000 streaming to this address? TI's host default \
                                 is 192.168.33.30:4098)",
                                settings.bind,
                                t.as_secs_f64()
                            );
                        }
                    }
                }
                Some(idle) if idle >= settings.idle_timeout => {
                    receiver.finish();
                    while let Some(f) = receiver.try_next_frame(Duration::ZERO)? {
                        if queue.send(f).is_err() {
                            break;
                        }
                    }
                    *shared.stats.lock().unwrap_or_else(|e| e.into_inner()) = receiver.stats();
                    shared.foreign.store(receiver.foreign_datagrams(), Relaxed);
                    shared.foreign.store(receiver.foreign_datagrams(), Relaxed);
                    return Ok(StreamEnd::Idle);
                }
                Some(_) => {}
            },
        }
    }
}

/// State the receive thread shares with the publishing side.
#[derive(Default)]
struct UdpShared {
    stop: std::sync::atomic::AtomicBool,
    dropped: std::sync::atomic::AtomicU64,
    /// Datagrams from another sender than the board, dropped.
    foreign: std::sync::atomic::AtomicU64,
    stats: std::sync::Mutex<UdpStats>,
}

/// The counters of the UDP source, for health and the end-of-run summary.
fn udp_counters(
    stats: &UdpStats,
    dropped: u64,
    foreign: u64,
    published: &UdpPublished,
) -> Vec<(&'static str, u64)> {
    vec![
        ("frames", published.frames),
        ("frames_lost_samples", published.frames_lost_samples),
        ("lost_samples", published.lost_samples),
        ("udp.packets", stats.packets),
        ("udp.packets_lost", stats.packets_lost),
        ("udp.duplicates", stats.duplicates),
        ("udp.reordered", stats.reordered),
        ("udp.late", stats.late),
        ("udp.malformed", stats.malformed),
        ("udp.bytes_lost", stats.bytes_lost),
        ("udp.frames_complete", stats.frames_complete),
        ("udp.frames_incomplete", stats.frames_incomplete),
        ("udp.frames_missing", stats.frames_missing),
        ("udp.frames_dropped", dropped),
        ("udp.foreign_datagrams", foreign),
    ]
}

#[derive(Default)]
struct UdpPublished {
    frames: u64,
    frames_lost_samples: u64,
    lost_samples: u64,
}

fn run_dca1000_udp(settings: Dca1000UdpSettings) -> Result<()> {
    use std::sync::atomic::Ordering::Relaxed;
    let ctx = ProcessContext::from_env("capture")?;
    let (radar, layout) = udp_layout(&settings)?;
    let mut rcfg = UdpReceiverConfig::new(layout.frame_bytes());
    rcfg.idle_timeout = settings.idle_timeout;
    rcfg.recv_buffer_bytes = settings.recv_buffer_bytes;
    rcfg.reassembler.window_frames = settings.window_frames;
    rcfg.reassembler.packet_payload = settings.packet_bytes;
    let receiver = Dca1000UdpReceiver::bind(settings.bind.as_str(), rcfg).with_context(|| {
        format!(
            "capture.bind = {:?}: cannot receive the DCA1000 stream there (TI's host default \
             is 192.168.33.30:4098: give this host that address, or bind 0.0.0.0:4098)",
            settings.bind
        )
    })?;
    let local = receiver
        .local_addr()
        .map_or_else(|| settings.bind.clone(), |a| a.to_string());
    let node = ctx.domain.node(&ctx.process)?;
    let mut cube =
        TopicPublisher::<Cube>::new(&node, &ctx.sensor, ctx.pacing, radar.samples_per_frame())?;
    let mut ground_truth = TopicPublisher::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let config = publish_config(&node, &ctx, &radar)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let mut gt_file = match &settings.ground_truth {
        Some(_) => Some(GroundTruthFile::create(&ctx)?),
        None => None,
    };
    let shared = UdpShared::default();
    let (tx, rx) = std::sync::mpsc::sync_channel::<Frame>(settings.queue_frames);
    // Ready once the socket is bound: a sender started after this loses nothing.
    ctx.mark_ready()?;
    tracing::info!(
        "receiving the DCA1000 stream on {local} ({} bytes per frame, {})",
        layout.frame_bytes(),
        radar.name
    );
    let sample_format = layout.sample_format();
    let mut published = UdpPublished::default();
    let mut last_index = None;
    let (end, publish_result) = std::thread::scope(|scope| {
        let shared = &shared;
        let settings = &settings;
        let receiving = scope.spawn(move || receive_loop(receiver, settings, tx, shared));
        let mut publish = || -> Result<()> {
            loop {
                if node.wait(Duration::ZERO).is_err() {
                    tracing::info!("stop requested after {} frames", published.frames);
                    return Ok(());
                }
                match rx.recv_timeout(Duration::from_millis(100)) {
                    Ok(frame) => {
                        let stamp = frame_stamp_ns(&radar, frame.index);
                        let mut lost = 0;
                        cube.publish_with(stamp, radar.samples_per_frame(), |h, out| {
                            lost = frame.decode(&layout, out)?;
                            *h = cube_header(&radar, h.stream, sample_format);
                            h.lost_samples = lost;
                            h.stream.flags |= frame.flags();
                            Ok(())
                        })?;
                        published.frames += 1;
                        published.lost_samples += lost as u64;
                        if lost > 0 {
                            published.frames_lost_samples += 1;
                            tracing::warn!(
                                frame = frame.index,
                                lost_samples = lost,
                                lost_bytes = frame.lost_bytes(),
                                "frame published with zero-filled samples (flag lost_samples)"
                            );
                        }
                        last_index = Some(frame.index);
                        publish_ground_truth(
                            settings.ground_truth.as_ref(),
                            gt_file.as_mut(),
                            &mut ground_truth,
                            frame.index,
                            stamp,
                        )?;
                        if settings.max_frames.is_some_and(|m| published.frames >= m) {
                            tracing::info!("capture.max_frames = {} reached", published.frames);
                            return Ok(());
                        }
                    }
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                    Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
                }
                config.update_connections();
                let stats = *shared.stats.lock().unwrap_or_else(|e| e.into_inner());
                let extra = udp_counters(
                    &stats,
                    shared.dropped.load(Relaxed),
                    shared.foreign.load(Relaxed),
                    &published,
                );
                health.tick(&[&cube as &dyn Counters, &ground_truth], &extra)?;
            }
        };
        let result = publish();
        shared.stop.store(true, Relaxed);
        drop(rx);
        let end = receiving
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the DCA1000 receive thread panicked")));
        (end, result)
    });
    // The final counters go out before the end of stream, while the recorder still listens.
    let stats = *shared.stats.lock().unwrap_or_else(|e| e.into_inner());
    let dropped = shared.dropped.load(Relaxed);
    let counters = udp_counters(&stats, dropped, shared.foreign.load(Relaxed), &published);
    health.report(&[&cube as &dyn Counters, &ground_truth], &counters)?;
    let end_stamp = last_index.map_or(0, |k| frame_stamp_ns(&radar, k + 1));
    cube.end_of_stream(end_stamp)?;
    ground_truth.end_of_stream(end_stamp)?;
    if let Some(f) = gt_file.as_mut() {
        f.flush()?;
    }
    let why = match &end {
        Ok(StreamEnd::Idle) => format!("no packet for {} s", settings.idle_timeout.as_secs_f64()),
        Ok(StreamEnd::Stopped) => "stopped".to_string(),
        Err(e) => format!("receive error: {e:#}"),
    };
    write_udp_summary(&ctx, &local, &why, &counters)?;
    tracing::info!(
        "DCA1000 UDP stream ended ({why}): {} frames published ({} complete, {} with lost \
         samples, {} lost entirely, {} dropped behind the pipeline); packets: {} received, {} \
         lost, {} duplicate, {} reordered, {} late, {} malformed; {} bytes zero-filled",
        published.frames,
        stats.frames_complete,
        stats.frames_incomplete,
        stats.frames_missing,
        dropped,
        stats.packets,
        stats.packets_lost,
        stats.duplicates,
        stats.reordered,
        stats.late,
        stats.malformed,
        stats.bytes_lost
    );
    publish_result?;
    end.map(drop)
}

/// `capture_udp.json` in the run directory: the stream's final counters.
fn write_udp_summary(
    ctx: &ProcessContext,
    local: &str,
    why: &str,
    counters: &[(&str, u64)],
) -> Result<()> {
    let mut m = serde_json::Map::new();
    m.insert("bind".into(), local.into());
    m.insert("end".into(), why.into());
    for (k, v) in counters {
        m.insert((*k).into(), (*v).into());
    }
    std::fs::create_dir_all(&ctx.run_dir)?;
    let path = ctx.run_dir.join("capture_udp.json");
    std::fs::write(&path, serde_json::to_string_pretty(&m)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

pub struct SimSettings {
    radar: RadarConfig,
    /// Hold frames to their real time (live) instead of as fast as subscribers allow.
    realtime: Option<bool>,
    sim: Simulator,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let source = take_string(&mut section, "source")?.unwrap_or_else(|| "simulator".into());
    match source.as_str() {
        "simulator" => parse_simulator(section).map(|s| Settings::Simulator(Box::new(s))),
        "mcap" => parse_replay(section).map(Settings::Mcap),
        "dca1000" => parse_dca1000(section).map(Settings::Dca1000),
        "dca1000_udp" => parse_dca1000_udp(section).map(|s| Settings::Dca1000Udp(Box::new(s))),
        other => bail!(
            "capture.source `{other}`: expected `simulator`, `mcap`, `dca1000` or `dca1000_udp`"
        ),
    }
}

fn parse_replay(mut section: toml::Table) -> Result<ReplayOptions> {
    let file =
        take_string(&mut section, "file")?.context("capture.file: the recording to replay")?;
    let speed = match section.remove("speed") {
        None => None,
        Some(v) => Some(
            v.as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .filter(|s| *s > 0.0)
                .context("capture.speed must be a positive number")?,
        ),
    };
    // Live pacing replays at the recorded pace unless a speed is given.
    let live = take_string(&mut section, "pacing")?
        .map(|p| Pacing::parse(&p))
        .transpose()?
        == Some(Pacing::Live);
    let speed = speed.or(live.then_some(1.0));
    let topics = match section.remove("topics") {
        None => Vec::new(),
        Some(v) => v
            .as_array()
            .context("capture.topics must be an array of topic names")?
            .iter()
            .map(|t| {
                t.as_str()
                    .map(str::to_string)
                    .context("capture.topics must list strings")
            })
            .collect::<Result<_>>()?,
    };
    if let Some(k) = section.keys().next() {
        bail!("capture: unknown key `{k}` for source `mcap` (file, speed, topics, pacing)");
    }
    if !std::path::Path::new(&file).is_file() {
        bail!("capture.file: {file} is not a readable file");
    }
    Ok(ReplayOptions {
        file: file.into(),
        topics,
        remap: Vec::new(),
        speed,
        progress: false,
    })
}

/// What a simulator capture section describes: the radar, whether frames are held to their
/// real time (`pacing`; `None`: the pipeline's), and the simulated run.
pub struct SimulatorSection {
    pub radar: RadarConfig,
    pub realtime: Option<bool>,
    pub simulation: SimulationConfig,
}

/// The simulator settings of a capture section whose `source` is `simulator` (or absent).
pub fn simulator_section(mut section: toml::Table) -> Result<SimulatorSection> {
    let source = take_string(&mut section, "source")?.unwrap_or_else(|| "simulator".into());
    if source != "simulator" {
        bail!("capture.source is `{source}`, not `simulator`");
    }
    let radar_spec = take_string(&mut section, "radar")?.unwrap_or_else(|| "wheelchair-79g".into());
    let radar =
        load_radar(&radar_spec).with_context(|| format!("capture.radar = {radar_spec:?}"))?;
    let realtime = take_string(&mut section, "pacing")?
        .map(|p| Pacing::parse(&p).map(|p| p == Pacing::Live))
        .transpose()
        .context("capture.pacing")?;
    let simulation: SimulationConfig = section.try_into().context("capture simulation settings")?;
    Ok(SimulatorSection {
        radar,
        realtime,
        simulation,
    })
}

fn parse_simulator(section: toml::Table) -> Result<SimSettings> {
    let parts = simulator_section(section)?;
    let sim = Simulator::new(parts.radar.clone(), &parts.simulation)
        .context("capture simulation settings")?;
    Ok(SimSettings {
        radar: parts.radar,
        realtime: parts.realtime,
        sim,
    })
}

pub fn run(settings: Settings) -> Result<()> {
    match settings {
        Settings::Simulator(s) => run_simulator(*s),
        Settings::Dca1000(s) => run_dca1000(s),
        Settings::Dca1000Udp(s) => run_dca1000_udp(*s),
        Settings::Mcap(opts) => {
            let ctx = ProcessContext::from_env("capture")?;
            let node = ctx.domain.node(&ctx.process)?;
            ctx.mark_ready()?;
            let stats = replay(&ctx, &node, &opts)?;
            tracing::info!(
                "replayed {} messages from {}: {:?}",
                stats.messages,
                opts.file.display(),
                stats.per_topic
            );
            Ok(())
        }
    }
}

/// Publish the radar configuration on its latched topic; keep the publisher to refresh late
/// joiners' history (`update_connections`).
fn publish_config(
    node: &Node<ipc::Service>,
    ctx: &ProcessContext,
    radar: &RadarConfig,
) -> Result<TopicPublisher<RadarConfigTopic>> {
    let text = radar.to_toml();
    let mut config =
        TopicPublisher::<RadarConfigTopic>::new(node, &ctx.sensor, Pacing::Live, text.len())?;
    let id = radar.id();
    config.publish_with(0, text.len(), |h, out| {
        h.config_id = id;
        out.copy_from_slice(text.as_bytes());
        Ok(())
    })?;
    Ok(config)
}

/// The cube header of a frame shaped by `radar`.
fn cube_header(radar: &RadarConfig, stream: StreamHeader, sample_format: u32) -> CubeHeader {
    CubeHeader {
        stream,
        config_id: radar.id(),
        n_samples: radar.adc_samples as u32,
        n_loops: radar.chirp_loops as u32,
        n_tx: radar.n_tx() as u32,
        n_rx: radar.n_rx() as u32,
        sample_format,
        ..CubeHeader::default()
    }
}

/// `groundtruth.tum` in the run directory, written as frames go by.
struct GroundTruthFile(std::io::BufWriter<std::fs::File>);

impl GroundTruthFile {
    fn create(ctx: &ProcessContext) -> Result<Self> {
        std::fs::create_dir_all(&ctx.run_dir)?;
        let path = ctx.run_dir.join("groundtruth.tum");
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        );
        f.write_all(format_tum(&[]).as_bytes())?;
        Ok(Self(f))
    }
    fn write(&mut self, gt: &GroundTruthPose) -> Result<()> {
        let pose = TumPose {
            stamp_ns: gt.stamp_ns,
            x: gt.x_m,
            y: gt.y_m,
            z: gt.z_m,
            yaw: gt.yaw_rad,
        };
        Ok(self.0.write_all(tum_line(&pose).as_bytes())?)
    }
    fn flush(&mut self) -> Result<()> {
        Ok(self.0.flush()?)
    }
}

fn run_simulator(settings: SimSettings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    let SimSettings {
        radar,
        realtime,
        sim,
    } = settings;
    // The pacing reaches every process through the launcher's environment; here it only
    // decides whether to hold frames to real time.
    let realtime = realtime.unwrap_or(ctx.pacing == Pacing::Live);
    let node = ctx.domain.node(&ctx.process)?;
    let mut cube =
        TopicPublisher::<Cube>::new(&node, &ctx.sensor, ctx.pacing, radar.samples_per_frame())?;
    let mut ground_truth = TopicPublisher::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let config = publish_config(&node, &ctx, &radar)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let mut gt_file = GroundTruthFile::create(&ctx)?;
    ctx.mark_ready()?;

    let frames = sim.frame_count();
    tracing::info!(
        "simulating {frames} frames of {} ({} samples per frame), {} pacing",
        radar.name,
        radar.samples_per_frame(),
        if realtime { "real-time" } else { "lossless" }
    );
    let sample_format = match radar.adc_format {
        AdcFormat::Complex => SAMPLE_FORMAT_COMPLEX,
        AdcFormat::Real => SAMPLE_FORMAT_REAL,
    };
    let start = Instant::now();
    let mut saturated_frames = 0u64;
    for k in 0..frames {
        if node.wait(Duration::ZERO).is_err() {
            tracing::info!("stop requested after {k} frames");
            break;
        }
        let stamp = sim.frame_stamp_ns(k);
        if realtime {
            if let Some(wait) = Duration::from_nanos(stamp).checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        // Rendered in place, in the loaned shared memory.
        cube.publish_with(stamp, radar.samples_per_frame(), |h, out| {
            let stats = sim.render_frame(k, out)?;
            *h = cube_header(&radar, h.stream, sample_format);
            h.saturated_samples = stats.saturated_samples;
            if stats.saturated_samples > 0 {
                h.stream.flags |= FLAG_SATURATED;
                saturated_frames += 1;
            }
            Ok(())
        })?;
        let gt = sim.ground_truth(k);
        ground_truth.publish_with(gt.stamp_ns, 1, |_, out| {
            out[0] = gt;
            Ok(())
        })?;
        gt_file.write(&gt)?;
        config.update_connections();
        let extra = [
            ("frames", k as u64 + 1),
            ("frames_saturated", saturated_frames),
        ];
        health.tick(&[&cube as &dyn Counters, &ground_truth], &extra)?;
    }
    gt_file.flush()?;
    let end = sim.frame_stamp_ns(frames);
    cube.end_of_stream(end)?;
    ground_truth.end_of_stream(end)?;
    let extra = [
        ("frames", cube.sent().saturating_sub(1)),
        ("frames_saturated", saturated_frames),
    ];
    health.report(&[&cube as &dyn Counters, &ground_truth], &extra)?;
    tracing::info!(
        "published {} frames in {:.1} s ({} deliveries dropped)",
        cube.sent().saturating_sub(1),
        start.elapsed().as_secs_f64(),
        cube.dropped()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        text.parse().unwrap()
    }

    #[test]
    fn a_simulator_section_gives_its_radar_pacing_and_run_and_nothing_else_passes() {
        let parts = simulator_section(table(
            "radar = \"iwr1443\"\npacing = \"live\"\nscene = \"warehouse\"\nflight = 2",
        ))
        .unwrap();
        assert_eq!(
            parts.radar.name,
            RadarConfig::preset("iwr1443").unwrap().name
        );
        assert_eq!(parts.realtime, Some(true));
        // No source is a simulation of the default radar, paced by the pipeline.
        let default = simulator_section(table("scene = \"pillars\"")).unwrap();
        assert_eq!(default.realtime, None);
        let err = simulator_section(table("source = \"mcap\"\nfile = \"x.mcap\""))
            .err()
            .unwrap();
        assert!(err.to_string().contains("`mcap`, not `simulator`"), "{err}");
        assert!(simulator_section(table("scene = \"pillars\"\nradar = \"no-such\"")).is_err());
        assert!(simulator_section(table("")).is_err(), "no scene");
        assert!(simulator_section(table("scene = \"pillars\"\nradar = 3")).is_err());
    }
}
