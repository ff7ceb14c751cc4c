//! capture: renders (or, later, reads) raw ADC cubes and publishes them in place in shared
//! memory, with the radar configuration (latched) and, in simulation, the ground truth.

use super::replay::{replay, ReplayOptions};
use super::take_string;
use anyhow::{bail, Context, Result};
use egoradar_capture::dca1000::{open_capture, CaptureOptions};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_node::{Counters, HealthReporter, Pacing, ProcessContext, TopicPublisher};
use egoradar_types::frames::{format_tum, tum_line, TumPose};
use egoradar_types::msg::{ComplexI16, CubeHeader, GroundTruthPose, StreamHeader};
use egoradar_types::msg::{FLAG_SATURATED, SAMPLE_FORMAT_COMPLEX, SAMPLE_FORMAT_REAL};
use egoradar_types::topics::{Cube, GroundTruth, RadarConfigTopic};
use egoradar_types::{AdcFormat, RadarConfig};
use iceoryx2::prelude::*;
use std::io::Write;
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
}

pub struct Dca1000Settings {
    bin: std::path::PathBuf,
    cfg: std::path::PathBuf,
    /// Optional ground truth (TUM), one pose per frame in order.
    ground_truth: Option<Vec<TumPose>>,
    realtime: bool,
}

fn parse_dca1000(mut section: toml::Table) -> Result<Dca1000Settings> {
    let bin =
        take_string(&mut section, "file")?.context("capture.file: the DCA1000 .bin capture")?;
    let cfg = take_string(&mut section, "cfg")?
        .context("capture.cfg: the TI mmWave SDK .cfg of the capture")?;
    let ground_truth = take_string(&mut section, "ground_truth")?
        .map(|p| -> Result<Vec<TumPose>> {
            let text = std::fs::read_to_string(&p)
                .with_context(|| format!("capture.ground_truth: reading {p}"))?;
            egoradar_types::frames::parse_tum(&text)
                .with_context(|| format!("capture.ground_truth {p}"))
        })
        .transpose()?;
    let realtime = take_string(&mut section, "pacing")?
        .map(|p| Pacing::parse(&p))
        .transpose()?
        == Some(Pacing::Live);
    if let Some(k) = section.keys().next() {
        bail!("capture: unknown key `{k}` for source `dca1000` (file, cfg, ground_truth, pacing)");
    }
    // Open once now so a bad file or .cfg is refused before anything starts.
    open_capture(
        std::path::Path::new(&bin),
        std::path::Path::new(&cfg),
        &CaptureOptions::default(),
    )?;
    Ok(Dca1000Settings {
        bin: bin.into(),
        cfg: cfg.into(),
        ground_truth,
        realtime,
    })
}

fn run_dca1000(settings: Dca1000Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("capture")?;
    let mut cap = open_capture(&settings.bin, &settings.cfg, &CaptureOptions::default())?;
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
        let stamp = (k as f64 * radar.frame_period_s() * 1e9).round() as u64;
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
        if let (Some(gt), Some(file)) = (&settings.ground_truth, gt_file.as_mut()) {
            if let Some(p) = gt.get(k as usize) {
                let pose = GroundTruthPose {
                    stamp_ns: stamp,
                    x_m: p.x,
                    y_m: p.y,
                    z_m: p.z,
                    yaw_rad: p.yaw,
                    ..Default::default()
                };
                ground_truth.publish_with(stamp, 1, |_, out| {
                    out[0] = pose;
                    Ok(())
                })?;
                file.write(&pose)?;
            }
        }
        config.update_connections();
        health.tick(
            &[&cube as &dyn Counters, &ground_truth],
            &[("frames", k + 1)],
        )?;
        k += 1;
    }
    let end = (k as f64 * radar.frame_period_s() * 1e9).round() as u64;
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
        other => bail!("capture.source `{other}`: expected `simulator`, `mcap` or `dca1000`"),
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
    })
}

fn parse_simulator(mut section: toml::Table) -> Result<SimSettings> {
    let radar_spec = take_string(&mut section, "radar")?.unwrap_or_else(|| "wheelchair-79g".into());
    let radar =
        load_radar(&radar_spec).with_context(|| format!("capture.radar = {radar_spec:?}"))?;
    let realtime = take_string(&mut section, "pacing")?
        .map(|p| Pacing::parse(&p).map(|p| p == Pacing::Live))
        .transpose()
        .context("capture.pacing")?;
    let sim_config: SimulationConfig = section.try_into().context("capture simulation settings")?;
    let sim = Simulator::new(radar.clone(), &sim_config).context("capture simulation settings")?;
    Ok(SimSettings {
        radar,
        realtime,
        sim,
    })
}

pub fn run(settings: Settings) -> Result<()> {
    match settings {
        Settings::Simulator(s) => run_simulator(*s),
        Settings::Dca1000(s) => run_dca1000(s),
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
