//! tracker: detections to confirmed Kalman tracks (seed 000). Its defaults come from the radar
//! (measurement noise from range and angle resolution); the launch section overrides them.
//! It keeps no checkpoint: a restarted tracker starts cold, with new track ids, which the
//! matcher meets with a fallback step, not a bad one.

use super::{overlay, RadarConfigWatch};
use anyhow::{Context, Result};
use egoradar_node::{
    run_service, Counters, Ending, Inputs, ProcessContext, Service, TopicPublisher, TopicSubscriber,
};
use egoradar_tracker::{Tracker, TrackerConfig};
use egoradar_types::msg::{Track, FLAG_INVALID};
use egoradar_types::topics::{Detections, Tracks};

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
    let mut tracking = Tracking {
        settings,
        radar_config: &radar_config,
        detections: &detections,
        tracks: TopicPublisher::new(&node, &ctx.sensor, ctx.pacing, 128)?,
        tracker: None,
        out: Vec::new(),
        skipped: 0,
        errors: 0,
        last_stamp: 0,
    };
    let inputs = Inputs::new().stream(&detections).optional(&radar_config);
    run_service(&ctx, &node, inputs, &mut tracking)?;
    Ok(())
}

struct Tracking<'a> {
    settings: Settings,
    radar_config: &'a RadarConfigWatch,
    detections: &'a TopicSubscriber<Detections>,
    tracks: TopicPublisher<Tracks>,
    tracker: Option<Tracker>,
    out: Vec<Track>,
    skipped: u64,
    errors: u64,
    last_stamp: u64,
}

impl Service for Tracking<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(radar) = self.radar_config.poll()? {
            let cfg = overlay(&TrackerConfig::from_radar(&radar), &self.settings.overrides)?;
            self.tracker = Some(Tracker::new(cfg)?);
        }
        let detections = self.detections;
        detections.drain(|h, dets| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            self.last_stamp = h.stream.stamp_ns;
            let Some(t) = self.tracker.as_mut() else {
                self.skipped += 1;
                return Ok(());
            };
            // A frame the DSP flagged is not evidence: predict only.
            let usable: &[_] = if h.stream.flags & FLAG_INVALID != 0 {
                &[]
            } else {
                dets
            };
            if let Err(e) = t.update_into(h.stream.stamp_ns, usable, None, &mut self.out) {
                self.errors += 1;
                tracing::warn!("frame {}: {e}", h.stream.seq);
                self.out.clear();
            }
            let flags = h.stream.flags;
            let turn = t.last_estimated_turn();
            let out = &self.out;
            self.tracks
                .publish_with(h.stream.stamp_ns, out.len(), |th, e| {
                    th.stream.flags = flags;
                    if let Some(t) = turn {
                        th.turn_rad = t.yaw_rad;
                        th.turn_since_stamp_ns = t.since_stamp_ns;
                        th.turn_support = t.support;
                    }
                    e.copy_from_slice(out);
                    Ok(())
                })
        })?;
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        self.tracks.end_of_stream(self.last_stamp)
    }
}

impl Counters for Tracking<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.tracks.counters(out);
        out.push(("detections.before_config".into(), self.skipped));
        out.push(("tracker.errors".into(), self.errors));
    }
}
