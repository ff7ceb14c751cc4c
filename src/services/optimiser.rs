//! optimiser: loop detection on the per-frame descriptors (δ = 1 − cos, runs on the
//! sub-diagonals, seed 001 §2.4), each candidate verified by matching the two frames' keypoints
//! (ICP; a poor match is rejected), and the SE(2) pose graph of odometry and loop edges,
//! re-optimised when loops arrive. Publishes the trajectory in `map` and the loop closures;
//! writes `trajectory.tum` (after loop closure) and `posegraph.g2o` at the end; the matcher
//! writes the odometry before loop closure. It journals what it takes (keypoints, odometry,
//! descriptors, the loops it accepted) into `state/<process>.journal`: a restarted optimiser
//! replays it into the same graph and loop history and goes on from there.

use anyhow::{Context, Result};
use egoradar_node::{
    run_service, Counters, Ending, Inputs, ProcessContext, Service, TopicPublisher,
    TopicSubscriber, STATE_DIR,
};
use egoradar_optimiser::verify::{verify, Verification, Verified};
use egoradar_optimiser::{
    LoopCandidate, LoopDetector, LoopDetectorConfig, Optimiser, OptimiserConfig,
};
use egoradar_recorder::{Journal, JournalRecord};
use egoradar_types::frames::format_tum;
use egoradar_types::msg::{
    DescriptorHeader, Detection, DetectionsHeader, LoopClosure, OdometryHeader, OdometryStep,
    PoseStamped, FLAG_INVALID, FRAME_MAP,
};
use egoradar_types::topics::{Descriptor, Keypoints, LoopClosures, Odometry, Trajectory};
use egoradar_types::Se2;
use serde::Deserialize;
use std::collections::HashMap;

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
    let journal_path = ctx
        .run_dir
        .join(STATE_DIR)
        .join(format!("{}.journal", ctx.process));
    let (journal, journalled) = Journal::open(&journal_path)?;
    let mut closing = LoopClosing {
        run_dir: ctx.run_dir.clone(),
        journal,
        odometry: &odometry,
        descriptors: &descriptors,
        keypoints: &keypoints,
        // Sized for the poses as they come; republishing the whole trajectory after a loop
        // closure grows the samples by powers of two as the run grows.
        trajectory: TopicPublisher::new(&node, &ctx.sensor, ctx.pacing, 256)?,
        loops_out: TopicPublisher::new(&node, &ctx.sensor, ctx.pacing, 1)?,
        detector: LoopDetector::new(settings.loops)?,
        graph: Optimiser::new(settings.graph),
        verification: settings.verification,
        points: HashMap::new(),
        pending_descriptors: Vec::new(),
        candidates: 0,
        rejected: 0,
        accepted: 0,
        last_stamp: 0,
    };
    if !journalled.is_empty() {
        let stamps = closing.replay(&journalled)?;
        keypoints.skip_until(stamps.keypoints);
        odometry.skip_until(stamps.odometry);
        descriptors.skip_until(stamps.descriptor);
    }
    let inputs = Inputs::new()
        .stream(&odometry)
        .optional(&descriptors)
        .optional(&keypoints);
    run_service(&ctx, &node, inputs, &mut closing)?;
    Ok(())
}

/// Journal tags: which input a record was.
const KEYPOINTS: u8 = 1;
const ODOMETRY: u8 = 2;
const DESCRIPTOR: u8 = 3;
const LOOP: u8 = 4;

/// The newest stamp replayed from the journal, per input.
#[derive(Default)]
struct Replayed {
    keypoints: u64,
    odometry: u64,
    descriptor: u64,
}

struct LoopClosing<'a> {
    run_dir: std::path::PathBuf,
    journal: Journal,
    odometry: &'a TopicSubscriber<Odometry>,
    descriptors: &'a TopicSubscriber<Descriptor>,
    keypoints: &'a TopicSubscriber<Keypoints>,
    trajectory: TopicPublisher<Trajectory>,
    loops_out: TopicPublisher<LoopClosures>,
    detector: LoopDetector,
    graph: Optimiser,
    verification: Verification,
    points: HashMap<u64, Vec<[f64; 2]>>,
    pending_descriptors: Vec<(u64, Vec<f32>)>,
    candidates: u64,
    rejected: u64,
    accepted: u64,
    last_stamp: u64,
}

impl Service for LoopClosing<'_> {
    fn on_wake(&mut self) -> Result<()> {
        let (keypoints, odometry, descriptors) = (self.keypoints, self.odometry, self.descriptors);
        keypoints.drain(|h, kps| {
            if !h.stream.is_end_of_stream() {
                self.journal.append::<Keypoints>(KEYPOINTS, h, kps)?;
                self.take_keypoints(h, kps);
            }
            Ok(())
        })?;
        odometry.drain(|h, steps| {
            if !h.stream.is_end_of_stream() {
                self.journal.append::<Odometry>(ODOMETRY, h, steps)?;
            }
            self.take_odometry(h, steps, true)
        })?;
        descriptors.drain(|h, d| {
            if !h.stream.is_end_of_stream() {
                self.journal.append::<Descriptor>(DESCRIPTOR, h, d)?;
                self.take_descriptor(h, d);
            }
            Ok(())
        })?;
        let mut republish = self.close_loops(true)?;
        if self.graph.optimise_if_needed()?.is_some() {
            republish = true;
        }
        if republish {
            publish_full(
                &mut self.trajectory,
                &self.graph.trajectory(),
                self.last_stamp,
            )?;
        }
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        self.graph.optimise()?;
        publish_full(
            &mut self.trajectory,
            &self.graph.trajectory(),
            self.last_stamp,
        )?;
        let write = |name: &str, text: String| -> Result<()> {
            let p = self.run_dir.join(name);
            std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
        };
        write(
            "trajectory.tum",
            format_tum("map", &self.graph.trajectory_tum()),
        )?;
        write("posegraph.g2o", self.graph.to_g2o())?;
        self.trajectory.end_of_stream(self.last_stamp)?;
        self.loops_out.end_of_stream(self.last_stamp)?;
        tracing::info!(
            "{} poses, {} loop closures ({} of {} candidates rejected)",
            self.graph.len(),
            self.accepted,
            self.rejected,
            self.candidates
        );
        Ok(())
    }
}

impl LoopClosing<'_> {
    fn take_keypoints(&mut self, h: &DetectionsHeader, kps: &[Detection]) {
        self.points.insert(
            h.stream.stamp_ns,
            kps.iter().map(|k| [k.x_m as f64, k.y_m as f64]).collect(),
        );
    }

    /// Odometry steps into the graph; `publish`: each new pose on the trajectory too.
    fn take_odometry(
        &mut self,
        h: &OdometryHeader,
        steps: &[OdometryStep],
        publish: bool,
    ) -> Result<()> {
        for step in steps {
            self.graph.add_odometry(step)?;
            self.last_stamp = step.to_stamp_ns;
            if !publish {
                continue;
            }
            let latest = self.graph.latest().unwrap_or_default();
            let index = (self.graph.len() - 1) as u32;
            self.trajectory.publish_with(step.to_stamp_ns, 1, |th, e| {
                th.frame = FRAME_MAP;
                th.first_index = index;
                th.stream.flags = h.stream.flags & FLAG_INVALID;
                e[0] = latest;
                Ok(())
            })?;
        }
        Ok(())
    }

    fn take_descriptor(&mut self, h: &DescriptorHeader, d: &[f32]) {
        self.pending_descriptors
            .push((h.stream.stamp_ns, d.to_vec()));
    }

    /// Rebuild the graph and the loop history from the journal of an earlier instance: the
    /// same inputs in the same order, and the loops it accepted (not verified again). Ends
    /// with the graph optimised and the whole trajectory republished.
    fn replay(&mut self, records: &[JournalRecord]) -> Result<Replayed> {
        let mut stamps = Replayed::default();
        let bad = |what: &str, e: String| anyhow::anyhow!("journal: a {what} record: {e}");
        for r in records {
            match r.tag {
                KEYPOINTS => {
                    let (h, kps) = r.decode::<Keypoints>().map_err(|e| bad("keypoints", e))?;
                    stamps.keypoints = h.stream.stamp_ns;
                    self.take_keypoints(&h, &kps);
                }
                ODOMETRY => {
                    let (h, steps) = r.decode::<Odometry>().map_err(|e| bad("odometry", e))?;
                    stamps.odometry = h.stream.stamp_ns;
                    self.take_odometry(&h, &steps, false)?;
                }
                DESCRIPTOR => {
                    let (h, d) = r.decode::<Descriptor>().map_err(|e| bad("descriptor", e))?;
                    stamps.descriptor = h.stream.stamp_ns;
                    self.take_descriptor(&h, &d);
                }
                LOOP => {
                    let (_, lcs) = r.decode::<LoopClosures>().map_err(|e| bad("loop", e))?;
                    for lc in &lcs {
                        self.graph.add_loop(lc)?;
                        self.accepted += 1;
                    }
                }
                other => anyhow::bail!("journal: unknown record tag {other}"),
            }
            self.close_loops(false)?;
        }
        self.graph.optimise()?;
        publish_full(
            &mut self.trajectory,
            &self.graph.trajectory(),
            self.last_stamp,
        )?;
        tracing::warn!(
            "resumed after a restart: {} poses and {} loop closures from the journal",
            self.graph.len(),
            self.accepted
        );
        Ok(stamps)
    }

    /// Offer the descriptors whose frames are in the graph to the loop detector and, when
    /// `verify` (not in a replay, whose loops are in the journal), verify its candidates and
    /// add the true ones to the graph. Returns whether the graph was closed.
    fn close_loops(&mut self, verify_candidates: bool) -> Result<bool> {
        // A descriptor joins the history once its frame is in the graph, so loop edges always
        // find both poses.
        let ready = self
            .pending_descriptors
            .iter()
            .take_while(|(s, _)| self.graph.vertex_of(*s).is_some())
            .count();
        let mut closed = false;
        let ready: Vec<_> = self.pending_descriptors.drain(..ready).collect();
        for (stamp, d) in ready {
            let found: Vec<LoopCandidate> = match self.detector.push(stamp, &d) {
                Ok(c) if verify_candidates => c,
                Ok(_) => continue,
                Err(e) => {
                    tracing::warn!("descriptor at {stamp}: {e}");
                    continue;
                }
            };
            for c in found {
                self.candidates += 1;
                let (Some(older), Some(newer)) = (
                    self.points.get(&c.matched_stamp_ns),
                    self.points.get(&c.query_stamp_ns),
                ) else {
                    self.rejected += 1;
                    continue;
                };
                let estimate = match (
                    self.graph.vertex_of(c.matched_stamp_ns),
                    self.graph.vertex_of(c.query_stamp_ns),
                ) {
                    (Some(a), Some(b)) => {
                        let v = &self.graph.graph().vertices;
                        v[a].pose.inverse().compose(&v[b].pose)
                    }
                    _ => Se2::IDENTITY,
                };
                match verify(older, newer, estimate, &self.verification) {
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
                            score: 1.0 - residual / self.verification.max_residual_m,
                        };
                        self.graph.add_loop(&lc)?;
                        let mut header = egoradar_types::msg::LoopClosureHeader::default();
                        header.stream.stamp_ns = lc.to_stamp_ns;
                        self.journal.append::<LoopClosures>(LOOP, &header, &[lc])?;
                        self.loops_out.publish_copy(header, &[lc])?;
                        self.accepted += 1;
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
                        self.graph.optimise()?;
                        closed = true;
                    }
                    Err(why) => {
                        self.rejected += 1;
                        tracing::info!(
                            "loop candidate {} -> {} rejected: {why}",
                            c.matched,
                            c.query
                        );
                    }
                }
            }
        }
        Ok(closed)
    }
}

impl Counters for LoopClosing<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.trajectory.counters(out);
        self.loops_out.counters(out);
        out.push(("loops.candidates".into(), self.candidates));
        out.push(("loops.rejected".into(), self.rejected));
        out.push(("loops.accepted".into(), self.accepted));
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
