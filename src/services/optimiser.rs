//! optimiser: loop detection on the per-frame descriptors (δ = 1 − cos, runs on the
//! sub-diagonals, seed 001 §2.4), each candidate verified by matching the two frames' keypoints
//! (ICP; a poor match is rejected), and the SE(2) pose graph of odometry and loop edges,
//! re-optimised when loops arrive. Publishes the trajectory in `map` and the loop closures;
//! writes `trajectory.tum` (after loop closure) and `posegraph.g2o` at the end; the matcher
//! writes the odometry before loop closure.

use anyhow::{anyhow, Context, Result};
use egoradar_matcher::icp::{icp, IcpConfig};
use egoradar_matcher::odometry::platform_step_from_point_transform;
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber};
use egoradar_optimiser::{
    LoopCandidate, LoopDetector, LoopDetectorConfig, Optimiser, OptimiserConfig,
};
use egoradar_types::frames::format_tum;
use egoradar_types::msg::{LoopClosure, PoseStamped, FLAG_INVALID, FRAME_MAP};
use egoradar_types::topics::{Descriptor, Keypoints, LoopClosures, Odometry, Trajectory};
use egoradar_types::Se2;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Deserialize;
use std::collections::HashMap;
use std::time::Duration;

/// How a loop candidate is verified.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Verification {
    pub icp: IcpConfig,
    /// Fewest matched keypoints for a loop edge.
    pub min_points: u32,
    /// Largest RMS keypoint distance after matching, m.
    pub max_residual_m: f64,
    /// A revisit is a nearby place: a verified offset larger than this is rejected, m.
    pub max_offset_m: f64,
}

impl Default for Verification {
    fn default() -> Self {
        Self {
            icp: IcpConfig {
                max_correspondence_distance_m: 0.6,
                ..IcpConfig::default()
            },
            min_points: 12,
            max_residual_m: 0.25,
            max_offset_m: 2.0,
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimiserSection {
    pub loops: LoopDetectorConfig,
    pub graph: OptimiserConfig,
    pub verification: Verification,
}

pub fn parse(section: toml::Table) -> Result<OptimiserSection> {
    let s: OptimiserSection = section.try_into().context("optimiser configuration")?;
    LoopDetector::new(s.loops)?;
    s.verification.icp.validate()?;
    Ok(s)
}

/// Match the keypoints of the older frame against the newer one; the newer frame's pose in
/// the older frame's `base_link`, or why not.
fn verify(
    older: &[[f64; 2]],
    newer: &[[f64; 2]],
    v: &Verification,
) -> Result<(Se2, f64, u32), String> {
    let r = icp(older, newer, Se2::IDENTITY, &v.icp);
    if !r.is_valid() {
        return Err(format!("{:?}", r.status));
    }
    if r.points_used < v.min_points || r.residual_rms_m > v.max_residual_m {
        return Err(format!(
            "{} points, residual {:.3} m",
            r.points_used, r.residual_rms_m
        ));
    }
    let (step, _) = platform_step_from_point_transform(&r.transform, &r.covariance);
    if step.x.hypot(step.y) > v.max_offset_m {
        return Err(format!("offset {:.2} m", step.x.hypot(step.y)));
    }
    Ok((step, r.residual_rms_m, r.points_used))
}

pub fn run(settings: OptimiserSection) -> Result<()> {
    let ctx = ProcessContext::from_env("optimiser")?;
    let node = ctx.domain.node(&ctx.process)?;
    let odometry = TopicSubscriber::<Odometry>::new(&node, &ctx.sensor, ctx.pacing)?;
    let descriptors = TopicSubscriber::<Descriptor>::new(&node, &ctx.sensor, ctx.pacing)?;
    let keypoints = TopicSubscriber::<Keypoints>::new(&node, &ctx.sensor, ctx.pacing)?;
    let mut trajectory = TopicPublisher::<Trajectory>::new(&node, &ctx.sensor, ctx.pacing, 4096)?;
    let mut loops_out = TopicPublisher::<LoopClosures>::new(&node, &ctx.sensor, ctx.pacing, 1)?;
    let mut health = HealthReporter::new(&node, &ctx)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("cannot create waitset: {e:?}"))?;
    let guards = [
        odometry.listener(),
        descriptors.listener(),
        keypoints.listener(),
    ]
    .map(|l| waitset.attach_notification(l));
    for g in &guards {
        g.as_ref().map_err(|e| anyhow!("waitset: {e:?}"))?;
    }
    ctx.mark_ready()?;

    let mut detector = LoopDetector::new(settings.loops)?;
    let mut graph = Optimiser::new(settings.graph);
    let mut points: HashMap<u64, Vec<[f64; 2]>> = HashMap::new();
    let mut pending_descriptors: Vec<(u64, Vec<f32>)> = Vec::new();
    let (mut candidates, mut rejected, mut accepted, mut last_stamp) = (0u64, 0u64, 0u64, 0u64);
    let mut republish = false;
    loop {
        let run = waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(1),
            )
            .map_err(|e| anyhow!("waitset: {e:?}"))?;
        keypoints.drain(|h, kps| {
            if !h.stream.is_end_of_stream() {
                points.insert(
                    h.stream.stamp_ns,
                    kps.iter().map(|k| [k.x_m as f64, k.y_m as f64]).collect(),
                );
            }
            Ok(())
        })?;
        odometry.drain(|h, steps| {
            for step in steps {
                graph.add_odometry(step)?;
                last_stamp = step.to_stamp_ns;
                let latest = graph.latest().unwrap_or_default();
                trajectory.publish_with(step.to_stamp_ns, 1, |th, e| {
                    th.frame = FRAME_MAP;
                    th.first_index = (graph.len() - 1) as u32;
                    th.stream.flags = h.stream.flags & FLAG_INVALID;
                    e[0] = latest;
                    Ok(())
                })?;
            }
            Ok(())
        })?;
        descriptors.drain(|h, d| {
            if !h.stream.is_end_of_stream() {
                pending_descriptors.push((h.stream.stamp_ns, d.to_vec()));
            }
            Ok(())
        })?;
        // A descriptor joins the history once its frame is in the graph, so loop edges always
        // find both poses.
        let ready = pending_descriptors
            .iter()
            .take_while(|(s, _)| graph.vertex_of(*s).is_some())
            .count();
        for (stamp, d) in pending_descriptors.drain(..ready) {
            let found: Vec<LoopCandidate> = match detector.push(stamp, &d) {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!("descriptor at {stamp}: {e}");
                    continue;
                }
            };
            for c in found {
                candidates += 1;
                let (Some(older), Some(newer)) = (
                    points.get(&c.matched_stamp_ns),
                    points.get(&c.query_stamp_ns),
                ) else {
                    rejected += 1;
                    continue;
                };
                match verify(older, newer, &settings.verification) {
                    Ok((delta, residual, used)) => {
                        let lc = LoopClosure {
                            from_seq: c.matched as u64,
                            to_seq: c.query as u64,
                            from_stamp_ns: c.matched_stamp_ns,
                            to_stamp_ns: c.query_stamp_ns,
                            dx_m: delta.x,
                            dy_m: delta.y,
                            dyaw_rad: delta.yaw,
                            covariance: [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1],
                            score: 1.0 - residual / settings.verification.max_residual_m,
                        };
                        graph.add_loop(&lc)?;
                        loops_out.publish_copy(Default::default(), &[lc])?;
                        accepted += 1;
                        tracing::info!(
                            "loop {} -> {} (run {}, δ {:.3}) verified with {used} points: ({:.2}, {:.2}, {:.1}°)",
                            c.matched,
                            c.query,
                            c.run_length,
                            c.similarity,
                            delta.x,
                            delta.y,
                            delta.yaw.to_degrees()
                        );
                    }
                    Err(why) => {
                        rejected += 1;
                        tracing::debug!(
                            "loop candidate {} -> {} rejected: {why}",
                            c.matched,
                            c.query
                        );
                    }
                }
            }
        }
        if graph.optimise_if_needed()?.is_some() {
            republish = true;
        }
        if republish {
            publish_full(&mut trajectory, &graph.trajectory(), last_stamp)?;
            republish = false;
        }
        let extra = [
            ("loops.candidates", candidates),
            ("loops.rejected", rejected),
            ("loops.accepted", accepted),
        ];
        health.tick(
            &[&odometry, &descriptors, &keypoints, &trajectory, &loops_out],
            &extra,
        )?;
        if odometry.finished()
            || matches!(
                run,
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
            )
        {
            graph.optimise()?;
            publish_full(&mut trajectory, &graph.trajectory(), last_stamp)?;
            let write = |name: &str, text: String| -> Result<()> {
                let p = ctx.run_dir.join(name);
                std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
            };
            write("trajectory.tum", format_tum(&graph.trajectory_tum()))?;
            write("posegraph.g2o", graph.to_g2o())?;
            trajectory.end_of_stream(last_stamp)?;
            loops_out.end_of_stream(last_stamp)?;
            health.report(
                &[&odometry, &descriptors, &keypoints, &trajectory, &loops_out],
                &extra,
            )?;
            tracing::info!("{} poses, {accepted} loop closures ({rejected} of {candidates} candidates rejected)", graph.len());
            return Ok(());
        }
    }
}

/// The whole trajectory in `map`, from index 0 (it replaces what subscribers had).
fn publish_full(
    out: &mut TopicPublisher<Trajectory>,
    poses: &[PoseStamped],
    stamp: u64,
) -> Result<()> {
    out.publish_with(stamp, poses.len(), |th, e| {
        th.frame = FRAME_MAP;
        th.first_index = 0;
        e.copy_from_slice(poses);
        Ok(())
    })
}
