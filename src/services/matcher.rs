//! matcher: frame-to-frame odometry, integrated in `odom`, by the one driver over the method's
//! registrations ([`Method`]): `fused` (the default) predicts from Doppler and the tracker's
//! turn and registers with ICP and the grid search; `icp` (seed 000) matches the tracked
//! static points alone; `grid` (seed 001) scores candidate motions by the Pearson correlation
//! of the keypoints' range-azimuth ROIs alone. Publishes each step and the pose, and
//! writes the trajectory as TUM into the run directory. A restarted matcher continues from the
//! last pose it published (its checkpoint): the frames it missed are bridged at constant
//! velocity and flagged, and the TUM file is appended to.

use super::RadarConfigWatch;
use anyhow::{bail, Context, Result};
use egoradar_matcher::{
    Continuation, FusedOdometry, MeasuredTurn, Method, OdometryConfig, OdometryOutput,
    PoseCheckpoint, RadarFrame, Twist,
};
use egoradar_node::{
    run_service, Checkpoint, Counters, Ending, Input, Inputs, ProcessContext, Service,
    TopicPublisher, TopicSubscriber,
};
use egoradar_types::frames::{TumFile, TumPose};
use egoradar_types::msg::HasStream;
use egoradar_types::msg::{
    Detection, PoseStamped, RangeAzimuthHeader, Track, FLAG_INVALID, FRAME_ODOM,
};
use egoradar_types::topics::{
    Detections, Keypoints, Odometry, RangeAzimuth, Topic, Tracks, Trajectory,
};
use egoradar_types::Se2;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;

pub struct Settings {
    method: Method,
    output: String,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let method = super::take_string(&mut section, "method")?.unwrap_or_else(|| "fused".into());
    let output = super::take_string(&mut section, "trajectory_file")?
        .unwrap_or_else(|| "trajectory.tum".into());
    let method = match method.as_str() {
        "fused" => Method::Fused(section.try_into().context("matcher (fused) configuration")?),
        "icp" => Method::Icp(section.try_into().context("matcher (icp) configuration")?),
        "grid" => Method::Grid(section.try_into().context("matcher (grid) configuration")?),
        other => bail!(
            "matcher.method `{other}`: expected `fused` (the default), `icp` (seed 000) or `grid` (seed 001)"
        ),
    };
    // Bad settings are refused now, by name, not when the radar configuration arrives.
    method.driver(Se2::IDENTITY)?;
    Ok(Settings { method, output })
}

/// The pose stream: publishes each frame's step and pose, appends it to the TUM file, and
/// checkpoints it, so that a restarted matcher carries the trajectory on where it stopped.
struct PoseStream {
    odometry: TopicPublisher<Odometry>,
    trajectory: TopicPublisher<Trajectory>,
    tum: TumFile,
    checkpoint: Checkpoint,
    continuation: Continuation,
    /// What the checkpoint holds: the last pose published.
    last: Option<PoseCheckpoint>,
    /// Started from an earlier instance's checkpoint; or could not, and started afresh.
    resumed: bool,
    resume_failed: bool,
    invalid: u64,
    /// Frames older than the last pose published (a restart's stale input), skipped.
    stale: u64,
}

impl PoseStream {
    fn open(
        node: &Node<ipc::Service>,
        ctx: &ProcessContext,
        file: &str,
        odometry: &OdometryConfig,
    ) -> Result<Self> {
        let checkpoint = Checkpoint::new(&ctx.run_dir, &ctx.process);
        let (last, resume_failed) = match checkpoint.load::<PoseCheckpoint>() {
            Ok(cp) => (cp, false),
            Err(e) => {
                tracing::error!("cannot resume, starting a new trajectory at the origin: {e:#}");
                (None, true)
            }
        };
        let continuation = match &last {
            Some(cp) => {
                tracing::warn!(
                    "resuming after a restart from pose {} at {:.3} s ({:.3}, {:.3}, {:.2} deg)",
                    cp.poses,
                    cp.stamp_ns as f64 * 1e-9,
                    cp.pose[0],
                    cp.pose[1],
                    cp.pose[2].to_degrees()
                );
                Continuation::resume(odometry, cp)
            }
            None => Continuation::fresh(),
        };
        let path = ctx.run_dir.join(file);
        let tum = TumFile::open(&path, "odom", last.is_some())
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(Self {
            odometry: TopicPublisher::new(node, &ctx.sensor, ctx.pacing, 1)?,
            trajectory: TopicPublisher::new(node, &ctx.sensor, ctx.pacing, 1)?,
            tum,
            checkpoint,
            continuation,
            resumed: last.is_some(),
            resume_failed,
            last,
            invalid: 0,
            stale: 0,
        })
    }

    /// One frame's result: a step, or `None` when the matcher had nothing to match it against
    /// (its first frame: the origin of `odom`, or after a restart the bridged gap).
    fn frame(
        &mut self,
        stamp: u64,
        out: Option<&OdometryOutput>,
        twist: Option<Twist>,
    ) -> Result<()> {
        let placed = match out {
            Some(o) => Some(self.continuation.place(o)),
            None => self.continuation.first_frame(stamp),
        };
        if self.last.is_some_and(|l| stamp <= l.stamp_ns) {
            // Published before the restart (the resumed matcher takes its last frame back from
            // the history to match the next one against).
            self.stale += 1;
            return Ok(());
        }
        let pose = match &placed {
            Some(o) => {
                if o.flags & FLAG_INVALID != 0 {
                    self.invalid += 1;
                }
                self.odometry.publish_with(stamp, 1, |oh, e| {
                    oh.stream.flags = o.flags;
                    e[0] = o.step;
                    Ok(())
                })?;
                let mut cov = [0.0; 9];
                cov.copy_from_slice(o.pose_covariance.transpose().as_slice());
                PoseStamped {
                    stamp_ns: stamp,
                    x_m: o.pose.x,
                    y_m: o.pose.y,
                    yaw_rad: o.pose.yaw,
                    covariance: cov,
                }
            }
            None => PoseStamped {
                stamp_ns: stamp,
                ..PoseStamped::default()
            },
        };
        let index = self.last.map_or(0, |l| l.poses);
        let flags = placed.map_or(0, |o| o.flags);
        self.trajectory.publish_with(stamp, 1, |th, e| {
            th.stream.flags = flags;
            th.frame = FRAME_ODOM;
            th.first_index = index as u32;
            e[0] = pose;
            Ok(())
        })?;
        self.tum.write(&TumPose {
            stamp_ns: stamp,
            x: pose.x_m,
            y: pose.y_m,
            z: 0.0,
            yaw: pose.yaw_rad,
        })?;
        let cp = PoseCheckpoint {
            stamp_ns: stamp,
            pose: [pose.x_m, pose.y_m, pose.yaw_rad],
            covariance: pose.covariance,
            twist: twist
                .map(|t| [t.vx_mps, t.vy_mps, t.yaw_rate_rps])
                .or(self.last.and_then(|l| l.twist)),
            poses: index + 1,
        };
        self.checkpoint.save(&cp)?;
        self.last = Some(cp);
        Ok(())
    }

    /// Whether the matcher should take a frame: not one older than the last pose published
    /// before a restart (the one at that pose it takes, to match the next against).
    fn wants(&self, stamp: u64) -> bool {
        self.last.is_none_or(|l| stamp >= l.stamp_ns)
    }

    fn poses(&self) -> u64 {
        self.last.map_or(0, |l| l.poses)
    }

    fn finish(&mut self) -> Result<()> {
        let stamp = self.last.map_or(0, |l| l.stamp_ns);
        self.odometry.end_of_stream(stamp)?;
        self.trajectory.end_of_stream(stamp)?;
        tracing::info!("{} poses ({} invalid steps)", self.poses(), self.invalid);
        Ok(())
    }
}

impl Counters for PoseStream {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.odometry.counters(out);
        self.trajectory.counters(out);
        out.push(("odometry.invalid_steps".into(), self.invalid));
        out.push(("matcher.stale_frames".into(), self.stale));
        out.push(("matcher.resumed".into(), self.resumed.into()));
        out.push(("matcher.resume_failed".into(), self.resume_failed.into()));
    }
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("matcher")?;
    let node = ctx.domain.node(&ctx.process)?;
    let topics = settings.method.topics();
    let radar_config = RadarConfigWatch::new(&node, &ctx)?;
    let tracks = subscribe::<Tracks>(&node, &ctx, topics[0])?;
    let detections = subscribe::<Detections>(&node, &ctx, topics[1])?;
    let maps = subscribe::<RangeAzimuth>(&node, &ctx, topics[2])?;
    let keypoints = subscribe::<Keypoints>(&node, &ctx, topics[3])?;
    let driver = match settings.method.needs_mount() {
        false => Some(settings.method.driver(Se2::IDENTITY)?),
        // Held until the radar configuration (the mount) arrives.
        true => None,
    };
    let mut matching = Matching {
        radar_config: &radar_config,
        tracks: tracks.as_ref(),
        detections: detections.as_ref(),
        maps: maps.as_ref(),
        keypoints: keypoints.as_ref(),
        poses: PoseStream::open(&node, &ctx, &settings.output, settings.method.odometry())?,
        method: settings.method,
        topics,
        driver,
        pending: BTreeMap::new(),
        newest: [None; 4],
        errors: 0,
        incomplete: 0,
        spare_maps: Vec::new(),
    };
    let mut inputs = Inputs::new();
    for input in [
        tracks.as_ref().map(|t| t as &dyn Input),
        detections.as_ref().map(|t| t as &dyn Input),
        maps.as_ref().map(|t| t as &dyn Input),
        keypoints.as_ref().map(|t| t as &dyn Input),
    ]
    .into_iter()
    .flatten()
    {
        inputs = inputs.stream(input);
    }
    run_service(&ctx, &node, inputs.optional(&radar_config), &mut matching)?;
    Ok(())
}

fn subscribe<T: Topic>(
    node: &Node<ipc::Service>,
    ctx: &ProcessContext,
    wanted: bool,
) -> Result<Option<TopicSubscriber<T>>> {
    wanted
        .then(|| TopicSubscriber::new(node, &ctx.sensor, ctx.pacing))
        .transpose()
}

/// The method's topics → the odometry driver → the pose stream. The topics of a frame are
/// paired by stamp; a frame is matched once every topic has delivered it or a later frame
/// (streams arrive in order, so what is missing then is lost), with what it has.
struct Matching<'a> {
    radar_config: &'a RadarConfigWatch,
    tracks: Option<&'a TopicSubscriber<Tracks>>,
    detections: Option<&'a TopicSubscriber<Detections>>,
    maps: Option<&'a TopicSubscriber<RangeAzimuth>>,
    keypoints: Option<&'a TopicSubscriber<Keypoints>>,
    method: Method,
    /// Which of tracks, detections, maps, keypoints it takes.
    topics: [bool; 4],
    driver: Option<FusedOdometry>,
    poses: PoseStream,
    pending: BTreeMap<u64, PendingFrame>,
    /// The newest stamp each topic delivered: tracks, detections, maps, keypoints.
    newest: [Option<u64>; 4],
    errors: u64,
    incomplete: u64,
    /// Map buffers of matched frames, for the next ones.
    spare_maps: Vec<Vec<f32>>,
}

/// Frames held for their missing topics, at most: twice the 64 messages of history a
/// restarted tracker or DSP can fill a gap from, so a stall or restart loses nothing.
const MAX_PENDING_FRAMES: usize = 128;

/// Map buffers kept for reuse, at most.
const MAX_SPARE_MAPS: usize = 4;

#[derive(Default)]
struct PendingFrame {
    tracks: Option<(Vec<Track>, Option<MeasuredTurn>)>,
    detections: Option<Vec<Detection>>,
    map: Option<(RangeAzimuthHeader, Vec<f32>)>,
    keypoints: Option<Vec<Detection>>,
}

impl PendingFrame {
    /// Every topic in `topics` has delivered it.
    fn complete(&self, topics: [bool; 4]) -> bool {
        let has = [
            self.tracks.is_some(),
            self.detections.is_some(),
            self.map.is_some(),
            self.keypoints.is_some(),
        ];
        topics.iter().zip(has).all(|(&wanted, has)| !wanted || has)
    }
}

/// Every message of `sub` (when subscribed) into its frame's slot, and the newest stamp.
fn take<T: Topic>(
    sub: Option<&TopicSubscriber<T>>,
    pending: &mut BTreeMap<u64, PendingFrame>,
    newest: &mut Option<u64>,
    mut put: impl FnMut(&mut PendingFrame, &T::Header, &[T::Element]),
) -> Result<()> {
    let Some(sub) = sub else { return Ok(()) };
    sub.drain(|h, elements| {
        let stream = h.stream();
        if !stream.is_end_of_stream() {
            put(pending.entry(stream.stamp_ns).or_default(), h, elements);
            *newest = Some(stream.stamp_ns);
        }
        Ok(())
    })?;
    Ok(())
}

impl Matching<'_> {
    fn take_inputs(&mut self) -> Result<()> {
        let (pending, [tracks, detections, maps, keypoints]) =
            (&mut self.pending, &mut self.newest);
        take(self.tracks, pending, tracks, |p, h, ts| {
            p.tracks = Some((ts.to_vec(), MeasuredTurn::of(h)));
        })?;
        take(self.detections, pending, detections, |p, _, ds| {
            p.detections = Some(ds.to_vec())
        })?;
        let spare = &mut self.spare_maps;
        take(self.maps, pending, maps, |p, h, power| {
            let mut buffer = spare.pop().unwrap_or_default();
            buffer.clear();
            buffer.extend_from_slice(power);
            p.map = Some((*h, buffer));
        })?;
        take(self.keypoints, pending, keypoints, |p, _, kps| {
            p.keypoints = Some(kps.to_vec())
        })
    }

    /// Match the frames that are ready (all of them at the end of the streams).
    fn match_ready(&mut self, all: bool) -> Result<()> {
        if self.driver.is_none() && !all {
            return Ok(());
        }
        loop {
            // A topic that delivers nothing (its publisher gone for good) must not hold every
            // frame back: past the backlog the oldest is matched with what it has.
            let backlog = self.pending.len() > MAX_PENDING_FRAMES;
            let Some(entry) = self.pending.first_entry() else {
                break;
            };
            let stamp = *entry.key();
            // Every topic has delivered this frame or a later one.
            let passed = self
                .newest
                .iter()
                .zip(self.topics)
                .all(|(n, wanted)| !wanted || n.is_some_and(|n| n >= stamp));
            let complete = entry.get().complete(self.topics);
            if !(all || backlog || complete || passed) {
                break;
            }
            let mut frame = entry.remove();
            let map = frame.map.take();
            if self.poses.wants(stamp) {
                self.match_frame(stamp, frame, map.as_ref(), complete)?;
            }
            // Maps are the big input: their buffers are reused.
            if let Some((_, buffer)) = map.filter(|_| self.spare_maps.len() < MAX_SPARE_MAPS) {
                self.spare_maps.push(buffer);
            }
        }
        Ok(())
    }

    fn match_frame(
        &mut self,
        stamp: u64,
        frame: PendingFrame,
        map: Option<&(RangeAzimuthHeader, Vec<f32>)>,
        complete: bool,
    ) -> Result<()> {
        let Some(driver) = self.driver.as_mut() else {
            return Ok(());
        };
        if !complete {
            self.incomplete += 1;
        }
        let (tracks, turn) = frame.tracks.unwrap_or_default();
        let detections = frame.detections.unwrap_or_default();
        let keypoints = frame.keypoints.unwrap_or_default();
        let input = RadarFrame {
            stamp_ns: stamp,
            tracks: &tracks,
            turn,
            detections: &detections,
            map: map.map(|(h, p)| (h, p.as_slice())),
            keypoints: &keypoints,
        };
        match driver.process(&input) {
            Ok(step) => {
                let twist = driver.twist();
                self.poses
                    .frame(stamp, step.as_ref().map(|s| &s.odometry), twist)?;
                // What a registration left for after the pose, off the pose's path.
                driver.catch_up();
            }
            Err(e) => {
                self.errors += 1;
                tracing::warn!("frame at {stamp} ns: {e}");
            }
        }
        Ok(())
    }
}

impl Service for Matching<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(radar) = self.radar_config.poll()? {
            if self.method.needs_mount() {
                let m = radar.mount;
                self.driver = Some(self.method.driver(Se2::new(m.x_m, m.y_m, m.yaw_rad))?);
            }
        }
        self.take_inputs()?;
        self.match_ready(false)
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        self.take_inputs()?;
        self.match_ready(true)?;
        if let Some(d) = &self.driver {
            tracing::info!("{} errors, {:?}", self.errors, d.counters());
        }
        self.poses.finish()
    }
}

impl Counters for Matching<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.poses.counters(out);
        out.push(("matcher.errors".into(), self.errors));
        out.push(("matcher.incomplete_frames".into(), self.incomplete));
        if let Some(d) = &self.driver {
            out.extend(
                d.counters()
                    .into_iter()
                    .map(|(k, n)| (format!("matcher.{k}"), n)),
            );
        }
    }
}
