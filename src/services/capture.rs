//! capture: renders (simulator), reads (DCA1000 `.bin`, MCAP replay) or receives (the
//! DCA1000's raw UDP stream) raw ADC cubes and publishes them in place in shared memory (or,
//! `source = "ti_uart"`, the TI demo's on-chip point cloud as detections: [`ti_uart`]),
//! with the radar configuration (latched) and the ground truth when there is one. The file,
//! UDP and simulator sources share one publish loop ([`publish_frames`]), which checkpoints
//! the next frame so that a restarted capture resumes where it stopped.

mod ti_uart;

use super::replay::{replay, ReplayOptions};
use super::take_string;
use anyhow::{bail, Context, Result};
use egoradar_capture::dca1000::{open_capture, BinLayout, CaptureOptions};
use egoradar_capture::dca1000_udp::{Dca1000UdpReceiver, UdpReceiverConfig, MAX_PAYLOAD};
use egoradar_capture::source::{
    FileSource, FrameSource, Next, Resumed, SimulatorSource, UdpSource, UdpSourceConfig,
};
use egoradar_capture::ti_cfg::{load_cfg, CfgOptions, Device};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_node::{Checkpoint, Counters, HealthReporter, Pacing, ProcessContext, TopicPublisher};
use egoradar_types::frames::{TumFile, TumPose};
use egoradar_types::msg::{CubeHeader, GroundTruthPose, StreamHeader};
use egoradar_types::topics::{Cube, GroundTruth, RadarConfigTopic};
use egoradar_types::RadarConfig;
use iceoryx2::prelude::*;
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
    /// The TI out-of-box demo's UART point cloud (serial device or recorded stream), published
    /// as detections.
    TiUart(Box<ti_uart::TiUartSettings>),
}

pub struct Dca1000Settings {
    bin: std::path::PathBuf,
    cfg: std::path::PathBuf,
    options: CaptureOptions,
    /// Optional ground truth (TUM), one pose per frame in order.
    ground_truth: Option<Vec<TumPose>>,
    realtime: bool,
}

/// What a `.cfg` does not say, shared by the DCA1000 sources: `rf` (a preset or radar TOML
/// whose name, maximum range, mount and RF front end are taken, e.g. the `radar.toml` of
/// `egoradar export-dca1000`), then `device`, `max_range_m` and `mount` over it; and `lanes`
/// (LVDS lanes, if not the device's default).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CfgKeys {
    rf: Option<String>,
    device: Option<String>,
    max_range_m: Option<f64>,
    mount: Option<MountKeys>,
    lanes: Option<usize>,
}

#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MountKeys {
    x_m: Option<f64>,
    y_m: Option<f64>,
    height_m: Option<f64>,
    yaw_rad: Option<f64>,
}

const CFG_KEYS: [&str; 5] = ["rf", "device", "max_range_m", "mount", "lanes"];

impl CfgKeys {
    /// Take the shared keys out of a source's section (the rest is the source's own).
    fn take(section: &mut toml::Table) -> Result<Self> {
        let mut keys = toml::Table::new();
        for k in CFG_KEYS {
            if let Some(v) = section.remove(k) {
                keys.insert(k.into(), v);
            }
        }
        keys.try_into().context("capture")
    }

    fn options(self) -> Result<CaptureOptions> {
        let mut cfg = match &self.rf {
            Some(spec) => CfgOptions::from_radar(
                &load_radar(spec).with_context(|| format!("capture.rf = {spec:?}"))?,
            ),
            None => CfgOptions::default(),
        };
        if let Some(d) = &self.device {
            cfg.device = Some(Device::parse(d).with_context(|| {
                format!("capture.device `{d}`: expected xwr14xx, xwr16xx or xwr18xx")
            })?);
        }
        if let Some(r) = self.max_range_m {
            if !(r.is_finite() && r > 0.0) {
                bail!("capture.max_range_m must be a positive number of metres, got {r}");
            }
            cfg.max_range_m = Some(r);
        }
        if let Some(m) = self.mount {
            for (field, value, slot) in [
                ("x_m", m.x_m, &mut cfg.mount.x_m),
                ("y_m", m.y_m, &mut cfg.mount.y_m),
                ("height_m", m.height_m, &mut cfg.mount.height_m),
                ("yaw_rad", m.yaw_rad, &mut cfg.mount.yaw_rad),
            ] {
                if let Some(x) = value {
                    if !x.is_finite() {
                        bail!("capture.mount.{field} must be a finite number, got {x}");
                    }
                    *slot = x;
                }
            }
        }
        if let Some(l) = self.lanes.filter(|l| *l != 2 && *l != 4) {
            bail!("capture.lanes must be 2 or 4, got {l}");
        }
        Ok(CaptureOptions {
            cfg,
            lanes: self.lanes,
            ..CaptureOptions::default()
        })
    }
}

/// `ground_truth = "FILE.tum"`: one pose per frame, in frame order.
fn read_ground_truth(path: Option<&std::path::Path>) -> Result<Option<Vec<TumPose>>> {
    path.map(|p| -> Result<Vec<TumPose>> {
        let text = std::fs::read_to_string(p)
            .with_context(|| format!("capture.ground_truth: reading {}", p.display()))?;
        egoradar_types::frames::parse_tum(&text)
            .with_context(|| format!("capture.ground_truth {}", p.display()))
    })
    .transpose()
}

/// Whether a source's own `pacing` asks for real time.
fn live_pacing(pacing: Option<&str>) -> Result<bool> {
    Ok(pacing.map(Pacing::parse).transpose()? == Some(Pacing::Live))
}

/// `source = "dca1000"`: a capture file and the `.cfg` that made it.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Dca1000Section {
    /// The DCA1000 `.bin` capture.
    file: std::path::PathBuf,
    /// The TI mmWave SDK `.cfg` of the capture.
    cfg: std::path::PathBuf,
    ground_truth: Option<std::path::PathBuf>,
    pacing: Option<String>,
}

fn parse_dca1000(mut section: toml::Table) -> Result<Dca1000Settings> {
    let options = CfgKeys::take(&mut section)?.options()?;
    let s: Dca1000Section = section.try_into().context("capture (source `dca1000`)")?;
    // Open once now so a bad file or .cfg is refused before anything starts.
    open_capture(&s.file, &s.cfg, &options)?;
    Ok(Dca1000Settings {
        ground_truth: read_ground_truth(s.ground_truth.as_deref())?,
        realtime: live_pacing(s.pacing.as_deref())?,
        bin: s.file,
        cfg: s.cfg,
        options,
    })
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

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
struct UdpSection {
    /// The TI mmWave SDK `.cfg` the radar runs.
    cfg: Option<std::path::PathBuf>,
    ground_truth: Option<std::path::PathBuf>,
    /// Live or lossless applies to the subscribers (the launcher passes it on); the stream
    /// itself always comes at the sensor's pace.
    pacing: Option<String>,
    bind: String,
    idle_timeout_s: f64,
    start_timeout_s: f64,
    max_frames: Option<u64>,
    window_frames: usize,
    packet_bytes: Option<usize>,
    queue_frames: usize,
    recv_buffer_bytes: usize,
}

impl Default for UdpSection {
    fn default() -> Self {
        Self {
            cfg: None,
            ground_truth: None,
            pacing: None,
            bind: DEFAULT_UDP_BIND.into(),
            idle_timeout_s: 2.0,
            start_timeout_s: 0.0,
            max_frames: None,
            window_frames: 2,
            packet_bytes: None,
            queue_frames: 32,
            recv_buffer_bytes: 8 << 20,
        }
    }
}

/// `capture.key` as seconds: finite, not negative.
fn seconds(key: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && (0.0..1e9).contains(&s)) {
        bail!("capture.{key} must be a non-negative number of seconds, got {s}");
    }
    Ok(Duration::from_secs_f64(s))
}

fn parse_dca1000_udp(mut section: toml::Table) -> Result<Dca1000UdpSettings> {
    let options = CfgKeys::take(&mut section)?.options()?;
    let s: UdpSection = section
        .try_into()
        .context("capture (source `dca1000_udp`)")?;
    let cfg = s
        .cfg
        .context("capture.cfg: the TI mmWave SDK .cfg the radar runs")?;
    if let Some(p) = &s.pacing {
        Pacing::parse(p)?;
    }
    if s.bind
        .to_socket_addrs()
        .map(|mut a| a.next().is_none())
        .unwrap_or(true)
    {
        bail!(
            "capture.bind `{}` is not an address:port (e.g. {DEFAULT_UDP_BIND})",
            s.bind
        );
    }
    let idle_timeout = seconds("idle_timeout_s", s.idle_timeout_s)?;
    if idle_timeout.is_zero() {
        bail!("capture.idle_timeout_s must be positive (it must exceed the frame period)");
    }
    let start_timeout =
        Some(seconds("start_timeout_s", s.start_timeout_s)?).filter(|d| !d.is_zero());
    if s.max_frames == Some(0) {
        bail!("capture.max_frames must be at least 1");
    }
    // Each slot holds a whole frame (about 1.5 MB on an IWR1443): bounded so that a typo is an
    // error, not an allocation that takes the machine's memory.
    if !(1..=64).contains(&s.window_frames) {
        bail!(
            "capture.window_frames = {}: between 1 and 64 frames are reassembled at once",
            s.window_frames
        );
    }
    if let Some(n) = s.packet_bytes.filter(|n| *n == 0 || *n > MAX_PAYLOAD) {
        bail!("capture.packet_bytes = {n}: a DCA1000 packet carries 1 to {MAX_PAYLOAD} bytes");
    }
    if !(1..=4096).contains(&s.queue_frames) {
        bail!(
            "capture.queue_frames = {}: between 1 and 4096 frames can wait for the pipeline",
            s.queue_frames
        );
    }
    if s.recv_buffer_bytes == 0 {
        bail!("capture.recv_buffer_bytes must be at least 1");
    }
    // Parse the .cfg now so a bad one is refused before anything starts.
    let settings = Dca1000UdpSettings {
        cfg,
        options,
        ground_truth: read_ground_truth(s.ground_truth.as_deref())?,
        bind: s.bind,
        idle_timeout,
        start_timeout,
        max_frames: s.max_frames,
        window_frames: s.window_frames,
        packet_bytes: s.packet_bytes,
        queue_frames: s.queue_frames,
        recv_buffer_bytes: s.recv_buffer_bytes,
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

fn run_dca1000_udp(settings: Dca1000UdpSettings) -> Result<()> {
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
    tracing::info!(
        "receiving the DCA1000 stream on {local} ({} bytes per frame, {})",
        layout.frame_bytes(),
        radar.name
    );
    let cfg = UdpSourceConfig {
        idle_timeout: settings.idle_timeout,
        start_timeout: settings.start_timeout,
        max_frames: settings.max_frames,
        queue_frames: settings.queue_frames,
        bind: settings.bind.clone(),
    };
    let mut source = UdpSource::start(receiver, radar, layout, cfg, settings.ground_truth);
    // Ready once the socket is bound: a sender started after this loses nothing.
    let ctx = ProcessContext::from_env("capture")?;
    let ended = publish_frames(&ctx, &mut source, false)?;
    write_udp_summary(&ctx, &local, &ended.why, &ended.counters)?;
    ended.result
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
        "ti_uart" => ti_uart::parse_ti_uart(section).map(|s| Settings::TiUart(Box::new(s))),
        other => bail!(
            "capture.source `{other}`: expected `simulator`, `mcap`, `dca1000`, `dca1000_udp` \
             or `ti_uart`"
        ),
    }
}

/// `source = "mcap"`: a recording replayed into the pipeline.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct McapSection {
    /// The recording to replay.
    file: std::path::PathBuf,
    /// Recorded pace times this; live pacing replays at the recorded pace unless given.
    speed: Option<f64>,
    #[serde(default)]
    topics: Vec<String>,
    pacing: Option<String>,
}

fn parse_replay(section: toml::Table) -> Result<ReplayOptions> {
    let s: McapSection = section.try_into().context("capture (source `mcap`)")?;
    if let Some(v) = s.speed.filter(|v| !(v.is_finite() && *v > 0.0)) {
        bail!("capture.speed must be a positive number, got {v}");
    }
    let speed = s.speed.or(live_pacing(s.pacing.as_deref())?.then_some(1.0));
    if !s.file.is_file() {
        bail!("capture.file: {} is not a readable file", s.file.display());
    }
    Ok(ReplayOptions {
        file: s.file,
        topics: s.topics,
        remap: Vec::new(),
        speed,
        progress: false,
        checkpoint: None,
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
    let sim =
        Simulator::new(parts.radar, &parts.simulation).context("capture simulation settings")?;
    Ok(SimSettings {
        realtime: parts.realtime,
        sim,
    })
}

pub fn run(settings: Settings) -> Result<()> {
    match settings {
        Settings::Simulator(s) => run_simulator(*s),
        Settings::Dca1000(s) => run_dca1000(s),
        Settings::Dca1000Udp(s) => run_dca1000_udp(*s),
        Settings::TiUart(s) => ti_uart::run_ti_uart(*s),
        Settings::Mcap(mut opts) => {
            let ctx = ProcessContext::from_env("capture")?;
            let node = ctx.domain.node(&ctx.process)?;
            opts.checkpoint = Some(Checkpoint::new(&ctx.run_dir, &ctx.process));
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
/// Publish one frame's ground truth and append it to `groundtruth.tum`, which is opened at
/// the first pose (appended to after a restart, `resumed`).
pub(super) fn publish_ground_truth(
    topic: &mut TopicPublisher<GroundTruth>,
    file: &mut Option<TumFile>,
    ctx: &ProcessContext,
    resumed: bool,
    gt: GroundTruthPose,
) -> Result<()> {
    topic.publish_with(gt.stamp_ns, 1, |_, out| {
        out[0] = gt;
        Ok(())
    })?;
    let file = match file {
        Some(f) => f,
        None => {
            let path = ctx.run_dir.join("groundtruth.tum");
            file.insert(
                TumFile::open(&path, "odom", resumed)
                    .with_context(|| format!("opening {}", path.display()))?,
            )
        }
    };
    file.write(&TumPose {
        stamp_ns: gt.stamp_ns,
        x: gt.x_m,
        y: gt.y_m,
        z: gt.z_m,
        yaw: gt.yaw_rad,
    })?;
    Ok(())
}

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

/// Where a restarted capture goes on: the frame after the last one it published.
#[derive(serde::Serialize, serde::Deserialize)]
struct CaptureCheckpoint {
    next_frame: u64,
}

/// How a source's stream ended.
struct Ended {
    why: String,
    counters: Vec<(&'static str, u64)>,
    /// A source that failed part-way (a damaged file) fails the process, after every frame
    /// before the damage has been published and the stream ended.
    result: Result<()>,
}

/// The one publish loop of every frame source: each frame is written by the source straight
/// into the loaned shared memory, held to real time if asked (`realtime`), published with its
/// ground truth (topic and `groundtruth.tum`), and checkpointed, so a restarted capture resumes
/// at the next frame instead of starting the run again.
fn publish_frames(
    ctx: &ProcessContext,
    source: &mut dyn FrameSource,
    realtime: bool,
) -> Result<Ended> {
    let radar = source.radar().clone();
    let node = ctx.domain.node(&ctx.process)?;
    let samples = radar.samples_per_frame();
    let mut cube = TopicPublisher::<Cube>::new(&node, &ctx.sensor, ctx.pacing, samples)?;
    let mut ground_truth = TopicPublisher::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let config = publish_config(&node, ctx, &radar)?;
    let mut health = HealthReporter::new(&node, ctx)?;
    let checkpoint = Checkpoint::new(&ctx.run_dir, &ctx.process);
    let mut resume_failed = false;
    let resumed = match checkpoint.load::<CaptureCheckpoint>() {
        Ok(Some(cp)) => match source.resume_at(cp.next_frame)? {
            Resumed::At(k) => {
                tracing::warn!("resuming after a restart at frame {k}");
                true
            }
            Resumed::Live => {
                tracing::warn!(
                    "restarted: a live stream goes on with what the sensor sends now (frames \
                     after {} were lost)",
                    cp.next_frame
                );
                true
            }
        },
        Ok(None) => false,
        Err(e) => {
            tracing::error!("cannot resume, starting the stream again: {e:#}");
            resume_failed = true;
            false
        }
    };
    let resume_counters = [
        ("capture.resumed", u64::from(resumed)),
        ("capture.resume_failed", u64::from(resume_failed)),
    ];
    let mut gt_file = None;
    let sample_format = source.sample_format();
    ctx.mark_ready()?;
    tracing::info!(
        "{} ({samples} samples per frame), {}",
        radar.name,
        if realtime {
            "real-time"
        } else {
            "as fast as the pipeline takes it"
        }
    );
    let start = Instant::now();
    let first_stamp = source.next_stamp_ns().unwrap_or(0);
    let mut result = Ok(());
    let mut counters = Vec::new();
    loop {
        if node.wait(Duration::ZERO).is_err() {
            tracing::info!("stop requested");
            break;
        }
        if let Some(stamp) = source.next_stamp_ns().filter(|_| realtime) {
            let due = Duration::from_nanos(stamp.saturating_sub(first_stamp));
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let mut next = Next::NotYet;
        let sent = cube.publish_if(0, samples, |h, out| {
            next = source.next_frame(out)?;
            let Next::Frame(f) = next else {
                return Ok(false);
            };
            *h = cube_header(&radar, h.stream, sample_format);
            h.stream.stamp_ns = f.stamp_ns;
            h.stream.flags |= f.flags;
            h.lost_samples = f.lost_samples;
            h.saturated_samples = f.saturated_samples;
            Ok(true)
        });
        if let Err(e) = sent {
            result = Err(e);
            break;
        }
        match next {
            Next::Frame(f) => {
                if let Some(gt) = source.ground_truth(f.index) {
                    publish_ground_truth(&mut ground_truth, &mut gt_file, ctx, resumed, gt)?;
                }
                checkpoint.save(&CaptureCheckpoint {
                    next_frame: f.index + 1,
                })?;
            }
            Next::End => break,
            Next::NotYet => {}
        }
        config.update_connections();
        counters.clear();
        source.counters(&mut counters);
        counters.extend(resume_counters);
        health.tick(&[&cube as &dyn Counters, &ground_truth], &counters)?;
    }
    // The final counters go out before the end of stream, while the recorder still listens.
    counters.clear();
    source.counters(&mut counters);
    counters.extend(resume_counters);
    health.report(&[&cube as &dyn Counters, &ground_truth], &counters)?;
    let end = source.end_stamp_ns();
    cube.end_of_stream(end)?;
    ground_truth.end_of_stream(end)?;
    let why = match source.close() {
        Ok(why) => why,
        Err(e) => {
            let why = format!("source error: {e:#}");
            result = result.and(Err(anyhow::Error::from(e)));
            why
        }
    };
    tracing::info!(
        "{why}: published {} frames in {:.1} s ({} deliveries dropped)",
        cube.sent().saturating_sub(1),
        start.elapsed().as_secs_f64(),
        cube.dropped()
    );
    Ok(Ended {
        why,
        counters,
        result,
    })
}

fn run_simulator(settings: SimSettings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    // The pacing reaches every process through the launcher's environment; here it only
    // decides whether to hold frames to real time.
    let realtime = settings.realtime.unwrap_or(ctx.pacing == Pacing::Live);
    let mut source = SimulatorSource::new(settings.sim);
    publish_frames(&ctx, &mut source, realtime)?.result
}

fn run_dca1000(settings: Dca1000Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    let capture = open_capture(&settings.bin, &settings.cfg, &settings.options)?;
    tracing::info!(
        "reading {} ({} device, {})",
        settings.bin.display(),
        capture.device.name(),
        capture.radar.name
    );
    let mut source = FileSource::new(capture, settings.ground_truth);
    let ended = publish_frames(&ctx, &mut source, settings.realtime)?;
    let frames =
        source.capture().reader.offset() / source.capture().reader.layout().frame_bytes() as u64;
    ended.result.with_context(|| {
        format!(
            "after {frames} complete frames of {}",
            settings.bin.display()
        )
    })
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
