//! matcher: frame-to-frame odometry. Method `icp` (seed 000) matches the tracked static
//! points; the platform step is the inverse of the point-set motion, integrated in `odom`.
//! Publishes each step and the pose, and writes `trajectory.tum` into the run directory.

use anyhow::{anyhow, bail, Context, Result};
use egoradar_matcher::{IcpOdometry, MatcherConfig};
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber};
use egoradar_types::frames::{format_tum, tum_line, TumPose};
use egoradar_types::msg::{PoseStamped, FLAG_INVALID, FRAME_ODOM};
use egoradar_types::topics::{Odometry, Tracks, Trajectory};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::io::Write;
use std::time::Duration;

pub struct Settings {
    config: MatcherConfig,
    output: String,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let method = super::take_string(&mut section, "method")?.unwrap_or_else(|| "icp".into());
    if method != "icp" {
        bail!("matcher.method `{method}`: this build has `icp`");
    }
    let output = super::take_string(&mut section, "trajectory_file")?
        .unwrap_or_else(|| "trajectory.tum".into());
    let config: MatcherConfig = section.try_into().context("matcher configuration")?;
    IcpOdometry::new(config.clone())?;
    Ok(Settings { config, output })
}

fn pose_msg(stamp_ns: u64, x: f64, y: f64, yaw: f64, cov: [f64; 9]) -> PoseStamped {
    PoseStamped {
        stamp_ns,
        x_m: x,
        y_m: y,
        yaw_rad: yaw,
        covariance: cov,
    }
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("matcher")?;
    let node = ctx.domain.node(&ctx.process)?;
    let tracks = TopicSubscriber::<Tracks>::new(&node, &ctx.sensor, ctx.pacing)?;
    let mut odometry = TopicPublisher::<Odometry>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let mut trajectory = TopicPublisher::<Trajectory>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("cannot create waitset: {e:?}"))?;
    let _g = waitset
        .attach_notification(tracks.listener())
        .map_err(|e| anyhow!("waitset: {e:?}"))?;
    let path = ctx.run_dir.join(&settings.output);
    let mut tum = std::io::BufWriter::new(
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
    );
    tum.write_all(format_tum(&[]).as_bytes())?;
    ctx.mark_ready()?;

    let mut icp = IcpOdometry::new(settings.config)?;
    let (mut frames, mut invalid, mut errors, mut last_stamp) = (0u64, 0u64, 0u64, 0u64);
    loop {
        let run = waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(1),
            )
            .map_err(|e| anyhow!("waitset: {e:?}"))?;
        tracks.drain(|h, ts| {
            if h.stream.is_end_of_stream() {
                return Ok(());
            }
            let stamp = h.stream.stamp_ns;
            last_stamp = stamp;
            let pose = match icp.process_tracks(stamp, ts) {
                Ok(Some(out)) => {
                    let o = out.odometry;
                    if o.flags & FLAG_INVALID != 0 {
                        invalid += 1;
                    }
                    odometry.publish_with(stamp, 1, |oh, e| {
                        oh.stream.flags = o.flags;
                        e[0] = o.step;
                        Ok(())
                    })?;
                    let mut cov = [0.0; 9];
                    cov.copy_from_slice(o.pose_covariance.transpose().as_slice());
                    pose_msg(stamp, o.pose.x, o.pose.y, o.pose.yaw, cov)
                }
                // The first frame defines the origin of `odom`.
                Ok(None) => pose_msg(stamp, 0.0, 0.0, 0.0, [0.0; 9]),
                Err(e) => {
                    errors += 1;
                    tracing::warn!("frame {}: {e}", h.stream.seq);
                    return Ok(());
                }
            };
            frames += 1;
            trajectory.publish_with(stamp, 1, |th, e| {
                th.frame = FRAME_ODOM;
                th.first_index = (frames - 1) as u32;
                e[0] = pose;
                Ok(())
            })?;
            tum.write_all(
                tum_line(&TumPose {
                    stamp_ns: stamp,
                    x: pose.x_m,
                    y: pose.y_m,
                    z: 0.0,
                    yaw: pose.yaw_rad,
                })
                .as_bytes(),
            )?;
            Ok(())
        })?;
        let extra = [
            ("odometry.invalid_steps", invalid),
            ("matcher.errors", errors),
        ];
        health.tick(&[&tracks, &odometry, &trajectory], &extra)?;
        if tracks.finished()
            || matches!(
                run,
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
            )
        {
            tum.flush()?;
            odometry.end_of_stream(last_stamp)?;
            trajectory.end_of_stream(last_stamp)?;
            health.report(&[&tracks, &odometry, &trajectory], &extra)?;
            tracing::info!(
                "{frames} poses written to {} ({invalid} invalid steps)",
                path.display()
            );
            return Ok(());
        }
    }
}
