//! optimiser: loop detection on the per-frame descriptors (δ = 1 − cos, runs on the
//! sub-diagonals, seed 001 §2.4), each candidate verified by matching the two frames' keypoints
//! (ICP; a poor match is rejected), and the SE(2) pose graph of odometry and loop edges,
//! re-optimised when loops arrive. Publishes the trajectory in `map` and the loop closures;
//! writes `trajectory.tum` (after loop closure) and `posegraph.g2o` at the end; the matcher
//! writes the odometry before loop closure.

use anyhow::{Context, Result};
use egoradar_matcher::icp::{icp, IcpConfig};
use egoradar_matcher::odometry::platform_step_from_point_transform;
use egoradar_node::{HealthReporter, ProcessContext, TopicPublisher, TopicSubscriber, Wakeup};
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

/// How a loop candidate is verified.
///
/// A descriptor match only says two frames look alike. In aisles of shelving the views
/// repeat: the same aisle flown the other way, or the neighbouring aisle, look like a revisit
/// and ICP between the two keypoint sets happily reports a small offset for them. What tells
/// them apart is the estimate itself: dead reckoning plus the loops closed so far put the two
/// frames 180° or an aisle pitch apart, far beyond what the odometry can have drifted. So ICP
/// starts from the estimated relative pose, and the match is accepted only when it agrees
/// with the estimate within the drift the odometry can have accumulated.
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
    /// Start ICP from the two frames' relative pose in the current estimate (odometry and
    /// the loops closed so far) instead of the identity.
    pub initial_from_estimate: bool,
    /// A candidate whose estimated heading change exceeds this is not matched: the radar's
    /// field of view (±60° of useful gain on the IWR1443) cannot overlap much beyond it, deg.
    pub max_estimated_heading_change_deg: f64,
    /// Largest disagreement of the verified pose with the estimated one, in yaw (deg) and in
    /// translation (m): the odometry's drift between the two frames. The default allows ~3σ
    /// of the grid search's yaw random walk over a few hundred frames (0.25°/frame) and a
    /// translation drift below half the pitch at which shelving aisles repeat (3.5 m).
    pub max_yaw_disagreement_deg: f64,
    pub max_translation_disagreement_m: f64,
    /// Loop edge covariance: the ICP covariance times this factor (ICP's covariance assumes
    /// independent, correctly paired points; CFAR keypoints are neither) ...
    pub covariance_scale: f64,
    /// ... floored at these standard deviations, m and deg.
    pub min_sigma_m: f64,
    pub min_sigma_deg: f64,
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
            initial_from_estimate: true,
            max_estimated_heading_change_deg: 60.0,
            max_yaw_disagreement_deg: 15.0,
            max_translation_disagreement_m: 1.5,
            covariance_scale: 10.0,
            min_sigma_m: 0.05,
            min_sigma_deg: 0.5,
        }
    }
}

/// A verified loop: the newer frame's pose in the older frame's `base_link`, its covariance,
/// the ICP residual and the points used.
struct Verified {
    delta: Se2,
    covariance: [f64; 9],
    residual_m: f64,
    points: u32,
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

/// Match the keypoints of the older frame against the newer one, starting from `estimate`
/// (the newer frame's pose in the older frame's `base_link` as the graph has it now); the
/// verified pose and its covariance, or why not.
fn verify(
    older: &[[f64; 2]],
    newer: &[[f64; 2]],
    estimate: Se2,
    v: &Verification,
) -> Result<Verified, String> {
    if estimate.yaw.abs() > v.max_estimated_heading_change_deg.to_radians() {
        return Err(format!(
            "estimated heading change {:.0}°",
            estimate.yaw.to_degrees()
        ));
    }
    let initial = if v.initial_from_estimate {
        // ICP estimates the point transform, the inverse of the platform step.
        estimate.inverse()
    } else {
        Se2::IDENTITY
    };
    let r = icp(older, newer, initial, &v.icp);
    if !r.is_valid() {
        return Err(format!("{:?}", r.status));
    }
    if r.points_used < v.min_points || r.residual_rms_m > v.max_residual_m {
        return Err(format!(
            "{} points, residual {:.3} m",
            r.points_used, r.residual_rms_m
        ));
    }
    let (step, cov) = platform_step_from_point_transform(&r.transform, &r.covariance);
    if step.x.hypot(step.y) > v.max_offset_m {
        return Err(format!("offset {:.2} m", step.x.hypot(step.y)));
    }
    let off = estimate.inverse().compose(&step);
    if off.yaw.abs() > v.max_yaw_disagreement_deg.to_radians()
        || off.x.hypot(off.y) > v.max_translation_disagreement_m
    {
        return Err(format!(
            "disagrees with the estimate by ({:.2} m, {:.1}°)",
            off.x.hypot(off.y),
            off.yaw.to_degrees()
        ));
    }
    let mut c = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            c[3 * i + j] = cov[(i, j)] * v.covariance_scale;
        }
    }
    let floor = [
        v.min_sigma_m.powi(2),
        v.min_sigma_m.powi(2),
        v.min_sigma_deg.to_radians().powi(2),
    ];
    for (i, f) in floor.iter().enumerate() {
        if !(c[4 * i].is_finite() && c[4 * i] >= *f) {
            c[4 * i] = *f;
        }
    }
    if !c.iter().all(|x| x.is_finite()) {
        c = [floor[0], 0.0, 0.0, 0.0, floor[1], 0.0, 0.0, 0.0, floor[2]];
    }
    Ok(Verified {
        delta: step,
        covariance: c,
        residual_m: r.residual_rms_m,
        points: r.points_used,
    })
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
