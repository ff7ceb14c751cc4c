//! matcher: frame-to-frame odometry, integrated in `odom`. Method `icp` (seed 000) matches the
//! tracked static points; method `grid` (seed 001) scores candidate motions by the Pearson
//! correlation of the keypoints' range-azimuth ROIs. Publishes each step and the pose, and
//! writes the trajectory as TUM into the run directory.

use super::RadarConfigWatch;
use anyhow::{bail, Context, Result};
use egoradar_matcher::{
    GridOdometry, GridOdometryConfig, IcpOdometry, MatcherConfig, MeasuredTurn, OdometryOutput,
};
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber, Wakeup};
use egoradar_types::frames::{format_tum, tum_line, TumPose};
use egoradar_types::msg::{Detection, PoseStamped, RangeAzimuthHeader, FLAG_INVALID, FRAME_ODOM};
use egoradar_types::topics::{Keypoints, Odometry, RangeAzimuth, Tracks, Trajectory};
use egoradar_types::Se2;
use iceoryx2::prelude::*;
use std::collections::VecDeque;
use std::io::Write;
use std::time::Duration;

pub enum Method {
    Icp(MatcherConfig),
    Grid(GridOdometryConfig),
}

pub struct Settings {
    method: Method,
    output: String,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let method = super::take_string(&mut section, "method")?.unwrap_or_else(|| "icp".into());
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
        other => bail!("matcher.method `{other}`: expected `icp` (seed 000) or `grid` (seed 001)"),
    };
    Ok(Settings { method, output })
}

/// Publishes the steps and poses and appends them to the TUM file.
struct OdometryOut {
    odometry: TopicPublisher<Odometry>,
    trajectory: TopicPublisher<Trajectory>,
    tum: std::io::BufWriter<std::fs::File>,
    frames: u64,
    invalid: u64,
    last_stamp: u64,
}

impl OdometryOut {
    fn new(node: &Node<ipc::Service>, ctx: &ProcessContext, file: &str) -> Result<Self> {
        let path = ctx.run_dir.join(file);
        let mut tum = std::io::BufWriter::new(
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        );
        tum.write_all(format_tum(&[]).as_bytes())?;
        Ok(Self {
            odometry: TopicPublisher::new(node, &ctx.sensor, ctx.pacing, 1)?,
            trajectory: TopicPublisher::new(node, &ctx.sensor, ctx.pacing, 1)?,
            tum,
            frames: 0,
            invalid: 0,
            last_stamp: 0,
        })
    }

    /// One frame's result: a step (or `None` for the first frame, the origin of `odom`).
    fn frame(&mut self, stamp: u64, out: Option<&OdometryOutput>) -> Result<()> {
        let pose = match out {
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
        self.frames += 1;
        self.last_stamp = stamp;
        let index = (self.frames - 1) as u32;
        self.trajectory.publish_with(stamp, 1, |th, e| {
            th.frame = FRAME_ODOM;
            th.first_index = index;
            e[0] = pose;
            Ok(())
        })?;
        let line = tum_line(&TumPose {
            stamp_ns: stamp,
            x: pose.x_m,
            y: pose.y_m,
            z: 0.0,
            yaw: pose.yaw_rad,
        });
        self.tum.write_all(line.as_bytes())?;
        Ok(())
    }

    fn finish(&mut self) -> Result<()> {
        self.tum.flush()?;
        self.odometry.end_of_stream(self.last_stamp)?;
        self.trajectory.end_of_stream(self.last_stamp)?;
        Ok(())
    }
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("matcher")?;
    let node = ctx.domain.node(&ctx.process)?;
    match settings.method {
        Method::Icp(cfg) => run_icp(&ctx, &node, cfg, &settings.output),
        Method::Grid(cfg) => run_grid(&ctx, &node, cfg, &settings.output),
    }
}

fn run_icp(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    cfg: MatcherConfig,
    file: &str,
) -> Result<()> {
    let tracks = TopicSubscriber::<Tracks>::new(node, &ctx.sensor, ctx.pacing)?;
    let mut out = OdometryOut::new(node, ctx, file)?;
    let mut health = HealthReporter::new(node, ctx)?;
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[tracks.listener()])?;
    ctx.mark_ready()?;
    let mut icp = IcpOdometry::new(cfg)?;
    let mut errors = 0u64;
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
        tracks.drain(|h, ts| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            let turn = h
                .measured_turn()
                .map(|(since_stamp_ns, yaw_rad)| MeasuredTurn {
                    since_stamp_ns,
                    yaw_rad,
                });
            match icp.process_tracks(h.stream.stamp_ns, ts, turn) {
                Ok(step) => out.frame(h.stream.stamp_ns, step.as_ref().map(|s| &s.odometry)),
                Err(e) => {
                    errors += 1;
                    tracing::warn!("frame {}: {e}", h.stream.seq);
                    Ok(())
                }
            }
        })?;
        let extra = [
            ("odometry.invalid_steps", out.invalid),
            ("matcher.errors", errors),
        ];
        health.tick(&[&tracks, &out.odometry, &out.trajectory], &extra)?;
        if tracks.finished() || !running {
            out.finish()?;
            health.report(&[&tracks, &out.odometry, &out.trajectory], &extra)?;
            tracing::info!("{} poses ({} invalid steps)", out.frames, out.invalid);
            return Ok(());
        }
    }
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
    let mut out = OdometryOut::new(node, ctx, file)?;
    let mut health = HealthReporter::new(node, ctx)?;
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[
        radar_config.listener(),
        maps.listener(),
        keypoints.listener(),
    ])?;
    ctx.mark_ready()?;
    let mut grid: Option<GridOdometry> = None;
    // The DSP publishes a frame's map and keypoints on two topics: pair them by stamp.
    let mut pending_maps: VecDeque<(RangeAzimuthHeader, Vec<f32>)> = VecDeque::new();
    let mut pending_keypoints: VecDeque<(u64, Vec<Detection>)> = VecDeque::new();
    let mut spare: Vec<Vec<f32>> = Vec::new();
    let (mut errors, mut unpaired) = (0u64, 0u64);
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
        if let Some(radar) = radar_config.poll()? {
            let m = radar.mount;
            grid = Some(GridOdometry::new(
                cfg.clone(),
                Se2::new(m.x_m, m.y_m, m.yaw_rad),
            )?);
        }
        maps.drain(|h, power| {
            if !h.stream.is_end_of_stream() {
                let mut buf = spare.pop().unwrap_or_default();
                buf.clear();
                buf.extend_from_slice(power);
                pending_maps.push_back((*h, buf));
            }
            Ok(())
        })?;
        keypoints.drain(|h, kps| {
            if !h.stream.is_end_of_stream() {
                pending_keypoints.push_back((h.stream.stamp_ns, kps.to_vec()));
            }
            Ok(())
        })?;
        while let (Some((mh, _)), Some((ks, _))) = (pending_maps.front(), pending_keypoints.front())
        {
            let (ms, ks) = (mh.stream.stamp_ns, *ks);
            if ms < ks {
                unpaired += 1;
                if let Some((_, b)) = pending_maps.pop_front() {
                    spare.push(b);
                }
                continue;
            }
            if ks < ms {
                unpaired += 1;
                pending_keypoints.pop_front();
                continue;
            }
            let (mh, power) = pending_maps.pop_front().expect("front exists");
            let (_, kps) = pending_keypoints.pop_front().expect("front exists");
            let Some(g) = grid.as_mut() else {
                unpaired += 1;
                spare.push(power);
                continue;
            };
            match g.process(&mh, &power, &kps) {
                Ok(step) => out.frame(ms, step.as_ref().map(|s| &s.odometry))?,
                Err(e) => {
                    errors += 1;
                    tracing::warn!("frame {}: {e}", mh.stream.seq);
                }
            }
            spare.push(power);
        }
        let (keyframes, doppler_fused) = grid
            .as_ref()
            .map_or((0, 0), |g| (g.keyframes(), g.doppler_fused()));
        let extra = [
            ("odometry.invalid_steps", out.invalid),
            ("matcher.errors", errors),
            ("matcher.unpaired", unpaired),
            ("matcher.keyframes", keyframes),
            ("matcher.doppler_fused", doppler_fused),
        ];
        health.tick(&[&maps, &keypoints, &out.odometry, &out.trajectory], &extra)?;
        if (maps.finished() && keypoints.finished()) || !running {
            out.finish()?;
            health.report(&[&maps, &keypoints, &out.odometry, &out.trajectory], &extra)?;
            tracing::info!(
                "{} poses ({} invalid steps, {errors} errors, {keyframes} keyframes, {doppler_fused} with Doppler)",
                out.frames,
                out.invalid
            );
            return Ok(());
        }
    }
}
