//! matcher: frame-to-frame odometry, integrated in `odom`. Method `icp` (seed 000) matches the
//! tracked static points; method `grid` (seed 001) scores candidate motions by the Pearson
//! correlation of the keypoints' range-azimuth ROIs. Publishes each step and the pose, and
//! writes the trajectory as TUM into the run directory. A restarted matcher continues from the
//! last pose it published (its checkpoint): the frames it missed are bridged at constant
//! velocity and flagged, and the TUM file is appended to.

use super::RadarConfigWatch;
use anyhow::{bail, Context, Result};
use egoradar_matcher::{
    Continuation, FusedConfig, FusedFrame, FusedOdometry, GridOdometry, GridOdometryConfig,
    IcpOdometry, MatcherConfig, MeasuredTurn, OdometryConfig, OdometryOutput, PoseCheckpoint,
    Twist,
};
use egoradar_node::{
    run_service, Checkpoint, Counters, Ending, Inputs, ProcessContext, Service, TopicPublisher,
    TopicSubscriber,
};
use egoradar_types::frames::{TumFile, TumPose};
use egoradar_types::msg::{
    Detection, PoseStamped, RangeAzimuthHeader, Track, FLAG_INVALID, FRAME_ODOM,
};
use egoradar_types::topics::{Detections, Keypoints, Odometry, RangeAzimuth, Tracks, Trajectory};
use egoradar_types::Se2;
use iceoryx2::prelude::*;
use std::collections::{BTreeMap, VecDeque};

pub enum Method {
    Icp(MatcherConfig),
    Grid(GridOdometryConfig),
    Fused(Box<FusedConfig>),
}

pub struct Settings {
    method: Method,
    output: String,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let method = super::take_string(&mut section, "method")?.unwrap_or_else(|| "fused".into());
    let output = super::take_string(&mut section, "trajectory_file")?
        .unwrap_or_else(|| "trajectory.tum".into());
    let method = match method.as_str() {
        "icp" => {
            let config: MatcherConfig =
                section.try_into().context("matcher (icp) configuration")?;
            IcpOdometry::new(config.clone())?;
            Method::Icp(config)
        }
        "grid" => {
            let config: GridOdometryConfig =
                section.try_into().context("matcher (grid) configuration")?;
            GridOdometry::new(config.clone(), Se2::IDENTITY)?;
            Method::Grid(config)
        }
        "fused" => {
            let config: FusedConfig =
                section.try_into().context("matcher (fused) configuration")?;
            FusedOdometry::new(config.clone(), Se2::IDENTITY)?;
            Method::Fused(Box::new(config))
        }
        other => bail!(
            "matcher.method `{other}`: expected `fused` (the default), `icp` (seed 000) or `grid` (seed 001)"
        ),
    };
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
    match settings.method {
        Method::Icp(cfg) => run_icp(&ctx, &node, cfg, &settings.output),
        Method::Grid(cfg) => run_grid(&ctx, &node, cfg, &settings.output),
        Method::Fused(cfg) => run_fused(&ctx, &node, *cfg, &settings.output),
    }
}

/// Seed 000: tracks → ICP.
struct IcpMatching<'a> {
    tracks: &'a TopicSubscriber<Tracks>,
    icp: IcpOdometry,
    poses: PoseStream,
    errors: u64,
}

fn run_icp(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    cfg: MatcherConfig,
    file: &str,
) -> Result<()> {
    let tracks = TopicSubscriber::<Tracks>::new(node, &ctx.sensor, ctx.pacing)?;
    let mut matching = IcpMatching {
        tracks: &tracks,
        poses: PoseStream::open(node, ctx, file, &cfg.odometry)?,
        icp: IcpOdometry::new(cfg)?,
        errors: 0,
    };
    run_service(ctx, node, Inputs::new().stream(&tracks), &mut matching)?;
    Ok(())
}

impl Service for IcpMatching<'_> {
    fn on_wake(&mut self) -> Result<()> {
        let tracks = self.tracks;
        tracks.drain(|h, ts| {
            if h.stream.is_end_of_stream() || !self.poses.wants(h.stream.stamp_ns) {
                return Ok(());
            }
            let turn = h
                .measured_turn()
                .map(|(since_stamp_ns, yaw_rad)| MeasuredTurn {
                    since_stamp_ns,
                    yaw_rad,
                });
            match self.icp.process_tracks(h.stream.stamp_ns, ts, turn) {
                Ok(step) => self.poses.frame(
                    h.stream.stamp_ns,
                    step.as_ref().map(|s| &s.odometry),
                    self.icp.twist(),
                ),
                Err(e) => {
                    self.errors += 1;
                    tracing::warn!("frame {}: {e}", h.stream.seq);
                    Ok(())
                }
            }
        })?;
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        self.poses.finish()
    }
}

impl Counters for IcpMatching<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.poses.counters(out);
        out.push(("matcher.errors".into(), self.errors));
    }
}

/// Seed 001: range-azimuth maps and keypoints → grid search. The DSP publishes a frame's map
/// and keypoints on two topics: they are paired by stamp.
struct GridMatching<'a> {
    radar_config: &'a RadarConfigWatch,
    maps: &'a TopicSubscriber<RangeAzimuth>,
    keypoints: &'a TopicSubscriber<Keypoints>,
    cfg: GridOdometryConfig,
    grid: Option<GridOdometry>,
    poses: PoseStream,
    pending_maps: VecDeque<(RangeAzimuthHeader, Vec<f32>)>,
    pending_keypoints: VecDeque<(u64, Vec<Detection>)>,
    spare: Vec<Vec<f32>>,
    errors: u64,
    unpaired: u64,
}

fn run_grid(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    cfg: GridOdometryConfig,
    file: &str,
) -> Result<()> {
    let radar_config = RadarConfigWatch::new(node, ctx)?;
    let maps = TopicSubscriber::<RangeAzimuth>::new(node, &ctx.sensor, ctx.pacing)?;
    let keypoints = TopicSubscriber::<Keypoints>::new(node, &ctx.sensor, ctx.pacing)?;
    let mut matching = GridMatching {
        radar_config: &radar_config,
        maps: &maps,
        keypoints: &keypoints,
        poses: PoseStream::open(node, ctx, file, &cfg.odometry)?,
        cfg,
        grid: None,
        pending_maps: VecDeque::new(),
        pending_keypoints: VecDeque::new(),
        spare: Vec::new(),
        errors: 0,
        unpaired: 0,
    };
    let inputs = Inputs::new()
        .stream(&maps)
        .stream(&keypoints)
        .optional(&radar_config);
    run_service(ctx, node, inputs, &mut matching)?;
    Ok(())
}

impl Service for GridMatching<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(radar) = self.radar_config.poll()? {
            let m = radar.mount;
            self.grid = Some(GridOdometry::new(
                self.cfg.clone(),
                Se2::new(m.x_m, m.y_m, m.yaw_rad),
            )?);
        }
        let (maps, keypoints) = (self.maps, self.keypoints);
        maps.drain(|h, power| {
            if !h.stream.is_end_of_stream() {
                let mut buf = self.spare.pop().unwrap_or_default();
                buf.clear();
                buf.extend_from_slice(power);
                self.pending_maps.push_back((*h, buf));
            }
            Ok(())
        })?;
        keypoints.drain(|h, kps| {
            if !h.stream.is_end_of_stream() {
                self.pending_keypoints
                    .push_back((h.stream.stamp_ns, kps.to_vec()));
            }
            Ok(())
        })?;
        while let (Some((mh, _)), Some((ks, _))) =
            (self.pending_maps.front(), self.pending_keypoints.front())
        {
            let (ms, ks) = (mh.stream.stamp_ns, *ks);
            if ms < ks {
                self.unpaired += 1;
                if let Some((_, b)) = self.pending_maps.pop_front() {
                    self.spare.push(b);
                }
                continue;
            }
            if ks < ms {
                self.unpaired += 1;
                self.pending_keypoints.pop_front();
                continue;
            }
            let (mh, power) = self.pending_maps.pop_front().expect("front exists");
            let (_, kps) = self.pending_keypoints.pop_front().expect("front exists");
            if !self.poses.wants(ms) {
                self.spare.push(power);
                continue;
            }
            let Some(g) = self.grid.as_mut() else {
                self.unpaired += 1;
                self.spare.push(power);
                continue;
            };
            match g.process(&mh, &power, &kps) {
                Ok(step) => {
                    let twist = g.twist();
                    self.poses
                        .frame(ms, step.as_ref().map(|s| &s.odometry), twist)?
                }
                Err(e) => {
                    self.errors += 1;
                    tracing::warn!("frame {}: {e}", mh.stream.seq);
                }
            }
            self.spare.push(power);
        }
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        let (keyframes, doppler_fused) = self.library_counts();
        tracing::info!(
            "{} errors, {keyframes} keyframes, {doppler_fused} steps with Doppler",
            self.errors
        );
        self.poses.finish()
    }
}

impl GridMatching<'_> {
    fn library_counts(&self) -> (u64, u64) {
        self.grid
            .as_ref()
            .map_or((0, 0), |g| (g.keyframes(), g.doppler_fused()))
    }
}

impl Counters for GridMatching<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        let (keyframes, doppler_fused) = self.library_counts();
        self.poses.counters(out);
        out.push(("matcher.errors".into(), self.errors));
        out.push(("matcher.unpaired".into(), self.unpaired));
        out.push(("matcher.keyframes".into(), keyframes));
        out.push(("matcher.doppler_fused".into(), doppler_fused));
    }
}

/// The default: tracks, detections, maps and keypoints → the fused odometry. The four topics
/// of a frame are paired by stamp; a frame is matched once every topic has delivered it or
/// a later frame (streams arrive in order, so what is missing then is lost), with what it has.
struct FusedMatching<'a> {
    radar_config: &'a RadarConfigWatch,
    tracks: &'a TopicSubscriber<Tracks>,
    detections: &'a TopicSubscriber<Detections>,
    maps: &'a TopicSubscriber<RangeAzimuth>,
    keypoints: &'a TopicSubscriber<Keypoints>,
    cfg: FusedConfig,
    fused: Option<FusedOdometry>,
    poses: PoseStream,
    pending: BTreeMap<u64, PendingFrame>,
    /// The newest stamp each topic delivered: tracks, detections, maps, keypoints.
    newest: [Option<u64>; 4],
    errors: u64,
    incomplete: u64,
}

/// Frames held for their missing topics, at most: twice the 64 messages of history a
/// restarted tracker or DSP can fill a gap from, so a stall or restart loses nothing.
const MAX_PENDING_FRAMES: usize = 128;

#[derive(Default)]
struct PendingFrame {
    tracks: Option<(Vec<Track>, Option<MeasuredTurn>)>,
    detections: Option<Vec<Detection>>,
    map: Option<(RangeAzimuthHeader, Vec<f32>)>,
    keypoints: Option<Vec<Detection>>,
}

impl PendingFrame {
    fn complete(&self, grid: bool) -> bool {
        self.tracks.is_some()
            && self.detections.is_some()
            && (!grid || (self.map.is_some() && self.keypoints.is_some()))
    }
}

fn run_fused(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    cfg: FusedConfig,
    file: &str,
) -> Result<()> {
    let radar_config = RadarConfigWatch::new(node, ctx)?;
    let tracks = TopicSubscriber::<Tracks>::new(node, &ctx.sensor, ctx.pacing)?;
    let detections = TopicSubscriber::<Detections>::new(node, &ctx.sensor, ctx.pacing)?;
    let maps = TopicSubscriber::<RangeAzimuth>::new(node, &ctx.sensor, ctx.pacing)?;
    let keypoints = TopicSubscriber::<Keypoints>::new(node, &ctx.sensor, ctx.pacing)?;
    let mut matching = FusedMatching {
        radar_config: &radar_config,
        tracks: &tracks,
        detections: &detections,
        maps: &maps,
        keypoints: &keypoints,
        poses: PoseStream::open(node, ctx, file, &cfg.odometry)?,
        cfg,
        fused: None,
        pending: BTreeMap::new(),
        newest: [None; 4],
        errors: 0,
        incomplete: 0,
    };
    let mut inputs = Inputs::new().stream(&tracks).stream(&detections);
    if matching.cfg.grid_search {
        inputs = inputs.stream(&maps).stream(&keypoints);
    }
    run_service(ctx, node, inputs.optional(&radar_config), &mut matching)?;
    Ok(())
}

impl FusedMatching<'_> {
    fn take_inputs(&mut self) -> Result<()> {
        let (pending, newest) = (&mut self.pending, &mut self.newest);
        self.tracks.drain(|h, ts| {
            let stamp = h.stream.stamp_ns;
            if !h.stream.is_end_of_stream() {
                let turn = h
                    .measured_turn()
                    .map(|(since_stamp_ns, yaw_rad)| MeasuredTurn {
                        since_stamp_ns,
                        yaw_rad,
                    });
                pending.entry(stamp).or_default().tracks = Some((ts.to_vec(), turn));
                newest[0] = Some(stamp);
            }
            Ok(())
        })?;
        self.detections.drain(|h, ds| {
            let stamp = h.stream.stamp_ns;
            if !h.stream.is_end_of_stream() {
                pending.entry(stamp).or_default().detections = Some(ds.to_vec());
                newest[1] = Some(stamp);
            }
            Ok(())
        })?;
        if self.cfg.grid_search {
            self.maps.drain(|h, power| {
                let stamp = h.stream.stamp_ns;
                if !h.stream.is_end_of_stream() {
                    pending.entry(stamp).or_default().map = Some((*h, power.to_vec()));
                    newest[2] = Some(stamp);
                }
                Ok(())
            })?;
            self.keypoints.drain(|h, kps| {
                let stamp = h.stream.stamp_ns;
                if !h.stream.is_end_of_stream() {
                    pending.entry(stamp).or_default().keypoints = Some(kps.to_vec());
                    newest[3] = Some(stamp);
                }
                Ok(())
            })?;
        }
        Ok(())
    }

    /// Match the frames that are ready (all of them at the end of the streams).
    fn match_ready(&mut self, all: bool) -> Result<()> {
        let grid = self.cfg.grid_search;
        let topics = if grid { 4 } else { 2 };
        if self.fused.is_none() && !all {
            // Held until the radar configuration (the mount) arrives.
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
            let passed = self.newest[..topics]
                .iter()
                .all(|n| n.is_some_and(|n| n >= stamp));
            if !(all || backlog || entry.get().complete(grid) || passed) {
                break;
            }
            let frame = entry.remove();
            if self.fused.is_none() || !self.poses.wants(stamp) {
                continue;
            }
            if !frame.complete(grid) {
                self.incomplete += 1;
            }
            let Some((tracks, turn)) = frame.tracks else {
                continue;
            };
            let detections = frame.detections.unwrap_or_default();
            let keypoints = frame.keypoints.unwrap_or_default();
            let input = FusedFrame {
                stamp_ns: stamp,
                tracks: &tracks,
                turn,
                detections: &detections,
                map: frame.map.as_ref().map(|(h, p)| (h, p.as_slice())),
                keypoints: &keypoints,
            };
            let Some(fused) = self.fused.as_mut() else {
                continue;
            };
            match fused.process(&input) {
                Ok(step) => {
                    let twist = fused.twist();
                    self.poses
                        .frame(stamp, step.as_ref().map(|s| &s.odometry), twist)?;
                    // The grid search's match of a frame ICP measured, off the pose's path.
                    fused.catch_up();
                }
                Err(e) => {
                    self.errors += 1;
                    tracing::warn!("frame at {stamp} ns: {e}");
                }
            }
        }
        Ok(())
    }
}

impl Service for FusedMatching<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(radar) = self.radar_config.poll()? {
            let m = radar.mount;
            self.fused = Some(FusedOdometry::new(
                self.cfg.clone(),
                Se2::new(m.x_m, m.y_m, m.yaw_rad),
            )?);
        }
        self.take_inputs()?;
        self.match_ready(false)
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        self.take_inputs()?;
        self.match_ready(true)?;
        if let Some(f) = &self.fused {
            tracing::info!("{} errors, steps by source: {:?}", self.errors, f.counts());
        }
        self.poses.finish()
    }
}

impl Counters for FusedMatching<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.poses.counters(out);
        out.push(("matcher.errors".into(), self.errors));
        out.push(("matcher.incomplete_frames".into(), self.incomplete));
        if let Some(f) = &self.fused {
            let c = f.counts();
            out.push(("matcher.steps_icp_and_grid".into(), c.icp_and_grid));
            out.push(("matcher.steps_icp".into(), c.icp));
            out.push(("matcher.steps_grid".into(), c.grid));
            out.push(("matcher.steps_doppler_turn".into(), c.prediction));
            out.push(("matcher.steps_fallback".into(), c.fallback));
            out.push(("matcher.registrations_refused".into(), c.refused));
        }
    }
}
