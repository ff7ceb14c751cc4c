//! dsp: raw cubes to the range-azimuth spectrum, the range-Doppler map (Doppler fftshifted,
//! negative velocity first), CFAR keypoints, peak detections and the loop-closure descriptor.
//! The processor is (re)built whenever the radar configuration changes; a cube that arrives
//! before any configuration is counted and skipped. It keeps no state between frames: a
//! restarted DSP rebuilds its processor from the configuration its watch kept in the checkpoint
//! (or, without one, from the latched configuration).

use super::RadarConfigWatch;
use anyhow::{Context, Result};
use egoradar_dsp::{DspConfig, Processor};
use egoradar_node::{
    run_service, Counters, Ending, Inputs, ProcessContext, Service, TopicPublisher, TopicSubscriber,
};
use egoradar_types::msg::DESCRIPTOR_RANGE_HISTOGRAM;
use egoradar_types::topics::{Cube, Descriptor, Detections, Keypoints, RangeAzimuth, RangeDoppler};
use egoradar_types::RadarConfig;
use std::time::{Duration, Instant};

pub struct Settings {
    config: DspConfig,
}

pub fn parse(section: toml::Table) -> Result<Settings> {
    let config: DspConfig = section.try_into().context("dsp configuration")?;
    Ok(Settings { config })
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("dsp")?;
    let node = ctx.domain.node(&ctx.process)?;
    let radar_config = RadarConfigWatch::new(&node, &ctx)?;
    let cubes = TopicSubscriber::<Cube>::new(&node, &ctx.sensor, ctx.pacing)?;
    let (sensor, pacing) = (&ctx.sensor, ctx.pacing);
    let mut dsp = Dsp {
        settings,
        radar_config: &radar_config,
        cubes: &cubes,
        range_azimuth: TopicPublisher::new(&node, sensor, pacing, 256 * 181)?,
        // 256 range bins x 128 loops (IWR1443); a larger map grows the publisher once.
        range_doppler: TopicPublisher::new(&node, sensor, pacing, 256 * 128)?,
        detections: TopicPublisher::new(&node, sensor, pacing, 128)?,
        keypoints: TopicPublisher::new(&node, sensor, pacing, 128)?,
        descriptor: TopicPublisher::new(&node, sensor, pacing, 64)?,
        processor: None,
        without_config: 0,
        last_stamp: 0,
    };
    let inputs = Inputs::new().stream(&cubes).optional(&radar_config);
    run_service(&ctx, &node, inputs, &mut dsp)?;
    Ok(())
}

struct Dsp<'a> {
    settings: Settings,
    radar_config: &'a RadarConfigWatch,
    cubes: &'a TopicSubscriber<Cube>,
    range_azimuth: TopicPublisher<RangeAzimuth>,
    range_doppler: TopicPublisher<RangeDoppler>,
    detections: TopicPublisher<Detections>,
    keypoints: TopicPublisher<Keypoints>,
    descriptor: TopicPublisher<Descriptor>,
    processor: Option<Processor>,
    without_config: u64,
    last_stamp: u64,
}

impl Dsp<'_> {
    /// A new radar configuration, if one arrived. A restarted DSP normally resumes with the
    /// configuration its watch checkpointed; one that has none (killed before its first) can
    /// be handed the cubes' history before the capture refreshes the latched configuration
    /// (it does so once a frame), so without a processor it waits for the configuration a
    /// while rather than skip the cubes that are the restart's gap.
    fn radar_config_for_waiting_cubes(&self) -> Result<Option<RadarConfig>> {
        let newest = self.radar_config.poll()?;
        if newest.is_some() || self.processor.is_some() || !self.cubes.has_samples()? {
            return Ok(newest);
        }
        let deadline = Instant::now() + CONFIG_WAIT;
        while Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
            if let Some(radar) = self.radar_config.poll()? {
                return Ok(Some(radar));
            }
        }
        Ok(None)
    }
}

/// How long cubes wait for their radar configuration: several frame periods of the capture.
const CONFIG_WAIT: Duration = Duration::from_secs(1);

impl Service for Dsp<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(radar) = self.radar_config_for_waiting_cubes()? {
            tracing::info!(
                "radar configuration {} ({:016x}): building the processor",
                radar.name,
                radar.id()
            );
            self.processor =
                Some(Processor::new(&radar, &self.settings.config).context("dsp for this radar")?);
        }
        let cubes = self.cubes;
        cubes.drain(|h, samples| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            let Some(p) = self.processor.as_mut() else {
                self.without_config += 1;
                return Ok(());
            };
            let stream = p.process(h, samples).stream;
            let stamp = h.stream.stamp_ns;
            self.last_stamp = stamp;
            let flags = stream.flags;
            let ra_header = p.range_azimuth_header(stream);
            let out = p.output();
            self.range_azimuth
                .publish_with(stamp, out.range_azimuth.len(), |rh, e| {
                    *rh = ra_header;
                    e.copy_from_slice(&out.range_azimuth);
                    Ok(())
                })?;
            // Written in place into the loaned payload, fftshifted on the way: no allocation.
            let rd_header = p.range_doppler_header(stream);
            self.range_doppler
                .publish_with(stamp, out.range_doppler.len(), |rh, e| {
                    *rh = rd_header;
                    p.range_doppler_shifted_into(e);
                    Ok(())
                })?;
            self.detections
                .publish_with(stamp, out.detections.len(), |dh, e| {
                    dh.stream.flags = flags;
                    dh.candidates = out.detection_candidates as u32;
                    e.copy_from_slice(&out.detections);
                    Ok(())
                })?;
            self.keypoints
                .publish_with(stamp, out.keypoints.len(), |kh, e| {
                    kh.stream.flags = flags;
                    kh.candidates = out.keypoint_candidates as u32;
                    e.copy_from_slice(&out.keypoints);
                    Ok(())
                })?;
            self.descriptor
                .publish_with(stamp, out.descriptor.len(), |dh, e| {
                    dh.stream.flags = flags;
                    dh.kind = DESCRIPTOR_RANGE_HISTOGRAM;
                    e.copy_from_slice(&out.descriptor);
                    Ok(())
                })?;
            Ok(())
        })?;
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        let stamp = self.last_stamp;
        self.range_azimuth.end_of_stream(stamp)?;
        self.range_doppler.end_of_stream(stamp)?;
        self.detections.end_of_stream(stamp)?;
        self.keypoints.end_of_stream(stamp)?;
        self.descriptor.end_of_stream(stamp)?;
        tracing::info!(
            "end of stream after {} cubes",
            self.cubes.received().saturating_sub(1)
        );
        Ok(())
    }
}

impl Counters for Dsp<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.range_azimuth.counters(out);
        self.range_doppler.counters(out);
        self.detections.counters(out);
        self.keypoints.counters(out);
        self.descriptor.counters(out);
        out.push(("cube.without_config".into(), self.without_config));
        if let Some(p) = &self.processor {
            out.extend(
                p.health()
                    .counters()
                    .iter()
                    .map(|(k, v)| (k.to_string(), *v)),
            );
        }
    }
}
