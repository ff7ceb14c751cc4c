//! optimiser: loop detection on the per-frame descriptors (δ = 1 − cos, runs on the
//! sub-diagonals, seed 001 §2.4), each candidate verified by matching the two frames' keypoints
//! (ICP; a poor match is rejected), and the SE(2) pose graph of odometry and loop edges,
//! re-optimised when loops arrive. Publishes the trajectory in `map` and the loop closures;
//! writes `trajectory.tum` (after loop closure) and `posegraph.g2o` at the end; the matcher
//! writes the odometry before loop closure.

use anyhow::{Context, Result};
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber, Wakeup};
use egoradar_optimiser::verify::{verify, Verification, Verified};
use egoradar_optimiser::{
    LoopCandidate, LoopDetector, LoopDetectorConfig, Optimiser, OptimiserConfig,
};
use egoradar_types::frames::format_tum;
use egoradar_types::msg::{LoopClosure, PoseStamped, FLAG_INVALID, FRAME_MAP};
use egoradar_types::topics::{Descriptor, Keypoints, LoopClosures, Odometry, Trajectory};
use egoradar_types::Se2;
use serde::Deserialize;
use std::collections::HashMap;
use std::time::Duration;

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
    s.verification.validate().map_err(anyhow::Error::msg)?;
    Ok(s)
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
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[
        odometry.listener(),
        descriptors.listener(),
        keypoints.listener(),
    ])?;
    ctx.mark_ready()?;

    let mut detector = LoopDetector::new(settings.loops)?;
    let mut graph = Optimiser::new(settings.graph);
    let mut points: HashMap<u64, Vec<[f64; 2]>> = HashMap::new();
    let mut pending_descriptors: Vec<(u64, Vec<f32>)> = Vec::new();
    let (mut candidates, mut rejected, mut accepted, mut last_stamp) = (0u64, 0u64, 0u64, 0u64);
    let mut republish = false;
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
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
                let estimate = match (
                    graph.vertex_of(c.matched_stamp_ns),
                    graph.vertex_of(c.query_stamp_ns),
                ) {
                    (Some(a), Some(b)) => {
                        let v = &graph.graph().vertices;
                        v[a].pose.inverse().compose(&v[b].pose)
                    }
                    _ => Se2::IDENTITY,
                };
                match verify(older, newer, estimate, &settings.verification) {
                    Ok(Verified {
                        delta,
                        covariance,
                        residual_m: residual,
                        points: used,
                    }) => {
                        let lc = LoopClosure {
                            from_seq: c.matched as u64,
                            to_seq: c.query as u64,
                            from_stamp_ns: c.matched_stamp_ns,
                            to_stamp_ns: c.query_stamp_ns,
                            dx_m: delta.x,
                            dy_m: delta.y,
                            dyaw_rad: delta.yaw,
                            covariance,
                            score: 1.0 - residual / settings.verification.max_residual_m,
                        };
                        graph.add_loop(&lc)?;
                        loops_out.publish_copy(Default::default(), &[lc])?;
                        accepted += 1;
                        tracing::info!(
                            "loop {} -> {} (run {}, δ {:.3}) verified with {used} points: ({:.2}, {:.2}, {:.1}°), σ ({:.2} m, {:.2} m, {:.2}°)",
                            c.matched,
                            c.query,
                            c.run_length,
                            c.similarity,
                            delta.x,
                            delta.y,
                            delta.yaw.to_degrees(),
                            covariance[0].sqrt(),
                            covariance[4].sqrt(),
                            covariance[8].sqrt().to_degrees()
                        );
                        // Close it now, so the next candidate is checked against an
                        // estimate with this drift removed.
                        graph.optimise()?;
                        republish = true;
                    }
                    Err(why) => {
                        rejected += 1;
                        tracing::info!(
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
        if odometry.finished() || !running {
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
