//! dsp: raw cubes to the range-azimuth spectrum, the range-Doppler map (Doppler fftshifted,
//! negative velocity first), CFAR keypoints, peak detections and the loop-closure descriptor.
//! The processor is (re)built whenever the radar configuration changes; a cube that arrives
//! before any configuration is counted and skipped.

use super::RadarConfigWatch;
use anyhow::{Context, Result};
use egoradar_dsp::{DspConfig, Processor};
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber, Wakeup};
use egoradar_types::msg::DESCRIPTOR_RANGE_HISTOGRAM;
use egoradar_types::topics::{Cube, Descriptor, Detections, Keypoints, RangeAzimuth, RangeDoppler};
use std::time::Duration;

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
    let mut range_azimuth =
        TopicPublisher::<RangeAzimuth>::new(&node, &ctx.sensor, ctx.pacing, 256 * 181)?;
    // 256 range bins x 128 loops (IWR1443); a larger map grows the publisher once.
    let mut range_doppler =
        TopicPublisher::<RangeDoppler>::new(&node, &ctx.sensor, ctx.pacing, 256 * 128)?;
    let mut detections = TopicPublisher::<Detections>::new(&node, &ctx.sensor, ctx.pacing, 128)?;
    let mut keypoints = TopicPublisher::<Keypoints>::new(&node, &ctx.sensor, ctx.pacing, 128)?;
    let mut descriptor = TopicPublisher::<Descriptor>::new(&node, &ctx.sensor, ctx.pacing, 64)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[cubes.listener(), radar_config.listener()])?;
    ctx.mark_ready()?;

    let mut processor: Option<Processor> = None;
    let mut without_config = 0u64;
    let mut last_stamp = 0;
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
        if let Some(radar) = radar_config.poll()? {
            tracing::info!(
                "radar configuration {} ({:016x}): building the processor",
                radar.name,
                radar.id()
            );
            processor =
                Some(Processor::new(&radar, &settings.config).context("dsp for this radar")?);
        }
        cubes.drain(|h, samples| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            let Some(p) = processor.as_mut() else {
                without_config += 1;
                return Ok(());
            };
            let stream = p.process(h, samples).stream;
            let stamp = h.stream.stamp_ns;
            last_stamp = stamp;
            let flags = stream.flags;
            let ra_header = p.range_azimuth_header(stream);
            let out = p.output();
            range_azimuth.publish_with(stamp, out.range_azimuth.len(), |rh, e| {
                *rh = ra_header;
                e.copy_from_slice(&out.range_azimuth);
                Ok(())
            })?;
            // Written in place into the loaned payload, fftshifted on the way: no allocation.
            let rd_header = p.range_doppler_header(stream);
            range_doppler.publish_with(stamp, out.range_doppler.len(), |rh, e| {
                *rh = rd_header;
                p.range_doppler_shifted_into(e);
                Ok(())
            })?;
            detections.publish_with(stamp, out.detections.len(), |dh, e| {
                dh.stream.flags = flags;
                dh.candidates = out.detection_candidates as u32;
                e.copy_from_slice(&out.detections);
                Ok(())
            })?;
            keypoints.publish_with(stamp, out.keypoints.len(), |kh, e| {
                kh.stream.flags = flags;
                kh.candidates = out.keypoint_candidates as u32;
                e.copy_from_slice(&out.keypoints);
                Ok(())
            })?;
            descriptor.publish_with(stamp, out.descriptor.len(), |dh, e| {
                dh.stream.flags = flags;
                dh.kind = DESCRIPTOR_RANGE_HISTOGRAM;
                e.copy_from_slice(&out.descriptor);
                Ok(())
            })?;
            Ok(())
        })?;
        let dsp_counters: Vec<(&str, u64)> = processor
            .as_ref()
            .map(|p| p.health().counters().to_vec())
            .unwrap_or_default();
        let mut extra = vec![("cube.without_config", without_config)];
        extra.extend(dsp_counters);
        health.tick(
            &[
                &cubes,
                &range_azimuth,
                &range_doppler,
                &detections,
                &keypoints,
                &descriptor,
            ],
            &extra,
        )?;
        if cubes.finished() {
            range_azimuth.end_of_stream(last_stamp)?;
            range_doppler.end_of_stream(last_stamp)?;
            detections.end_of_stream(last_stamp)?;
            keypoints.end_of_stream(last_stamp)?;
            descriptor.end_of_stream(last_stamp)?;
            health.report(
                &[
                    &cubes,
                    &range_azimuth,
                    &range_doppler,
                    &detections,
                    &keypoints,
                    &descriptor,
                ],
                &extra,
            )?;
            tracing::info!(
                "end of stream after {} cubes",
                cubes.received().saturating_sub(1)
            );
            return Ok(());
        }
        if !running {
            tracing::info!("stop requested");
            return Ok(());
        }
    }
}
