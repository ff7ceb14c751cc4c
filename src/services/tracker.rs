//! tracker: detections to confirmed Kalman tracks (seed 000). Its defaults come from the radar
//! (measurement noise from range and angle resolution); the launch section overrides them.

use super::{overlay, RadarConfigWatch};
use anyhow::{Context, Result};
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber, Wakeup};
use egoradar_tracker::{Tracker, TrackerConfig};
use egoradar_types::msg::FLAG_INVALID;
use egoradar_types::topics::{Detections, Tracks};
use std::time::Duration;

pub struct Settings {
    overrides: toml::Table,
}

pub fn parse(section: toml::Table) -> Result<Settings> {
    // Checked against the plain defaults now; applied over the radar's defaults at run time.
    overlay::<TrackerConfig>(&TrackerConfig::default(), &section)
        .context("tracker configuration")?
        .validate()?;
    Ok(Settings { overrides: section })
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("tracker")?;
    let node = ctx.domain.node(&ctx.process)?;
    let radar_config = RadarConfigWatch::new(&node, &ctx)?;
    let detections = TopicSubscriber::<Detections>::new(&node, &ctx.sensor, ctx.pacing)?;
    let mut tracks = TopicPublisher::<Tracks>::new(&node, &ctx.sensor, ctx.pacing, 128)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[detections.listener(), radar_config.listener()])?;
    ctx.mark_ready()?;

    let mut tracker: Option<Tracker> = None;
    let mut out = Vec::new();
    let (mut skipped, mut errors, mut last_stamp) = (0u64, 0u64, 0u64);
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
        if let Some(radar) = radar_config.poll()? {
            let cfg = overlay(&TrackerConfig::from_radar(&radar), &settings.overrides)?;
            tracker = Some(Tracker::new(cfg)?);
        }
        detections.drain(|h, dets| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            last_stamp = h.stream.stamp_ns;
            let Some(t) = tracker.as_mut() else {
                skipped += 1;
                return Ok(());
            };
            // A frame the DSP flagged is not evidence: predict only.
            let usable: &[_] = if h.stream.flags & FLAG_INVALID != 0 {
                &[]
            } else {
                dets
            };
            match t.update_into(h.stream.stamp_ns, usable, None, &mut out) {
                Ok(_) => {}
                Err(e) => {
                    errors += 1;
                    tracing::warn!("frame {}: {e}", h.stream.seq);
                    out.clear();
                }
            }
            let flags = h.stream.flags;
            let turn = tracker.as_ref().and_then(|t| t.last_estimated_turn());
            tracks.publish_with(h.stream.stamp_ns, out.len(), |th, e| {
                th.stream.flags = flags;
                if let Some(t) = turn {
                    th.turn_rad = t.yaw_rad;
                    th.turn_since_stamp_ns = t.since_stamp_ns;
                    th.turn_support = t.support;
                }
                e.copy_from_slice(&out);
                Ok(())
            })?;
            Ok(())
        })?;
        let extra = [
            ("detections.before_config", skipped),
            ("tracker.errors", errors),
        ];
        health.tick(&[&detections, &tracks], &extra)?;
        if detections.finished() {
            tracks.end_of_stream(last_stamp)?;
            health.report(&[&detections, &tracks], &extra)?;
            return Ok(());
        }
        if !running {
            return Ok(());
        }
    }
}
