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
use egoradar_optimiser::{kind_name, ClosureConfig, LoopCloser};
use egoradar_recorder::{Journal, JournalRecord};
use egoradar_types::frames::format_tum;
use egoradar_types::msg::{
    DescriptorHeader, Detection, DetectionsHeader, OdometryHeader, OdometryStep, PoseStamped,
    FLAG_INVALID, FRAME_MAP,
};
use egoradar_types::topics::{Descriptor, Keypoints, LoopClosures, Odometry, Trajectory};

/// The optimiser's section: `loops` (seed 001's rule), `verification` (its ICP check),
/// `place` (the place detector, both directions, and its registration), `graph`.
pub type OptimiserSection = ClosureConfig;

pub fn parse(section: toml::Table) -> Result<OptimiserSection> {
    let s: OptimiserSection = section.try_into().context("optimiser configuration")?;
    s.validate()?;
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
        closer: LoopCloser::new(settings)?,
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
    closer: LoopCloser,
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
        if self.closer.graph_mut().optimise_if_needed()?.is_some() {
            republish = true;
        }
        if republish {
            publish_full(
                &mut self.trajectory,
                &self.closer.graph().trajectory(),
                self.last_stamp,
            )?;
        }
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        // Close what earlier wakes left waiting.
        while self.closer.pending() > 0 {
            let before = self.closer.pending();
            self.close_loops(true)?;
            if self.closer.pending() == before {
                break;
            }
        }
        self.closer.graph_mut().optimise()?;
        publish_full(
            &mut self.trajectory,
            &self.closer.graph().trajectory(),
            self.last_stamp,
        )?;
        let write = |name: &str, text: String| -> Result<()> {
            let p = self.run_dir.join(name);
            std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
        };
        write(
            "trajectory.tum",
            format_tum("map", &self.closer.graph().trajectory_tum()),
        )?;
        write("posegraph.g2o", self.closer.graph().to_g2o())?;
        self.trajectory.end_of_stream(self.last_stamp)?;
        self.loops_out.end_of_stream(self.last_stamp)?;
        let c = self.closer.counts();
        tracing::info!(
            "{} poses, {} loop closures; seed rule: {} of {} candidates accepted; places: {} of {} candidates accepted ({} in reverse, {} registered)",
            self.closer.graph().len(),
            self.accepted,
            c.seed_accepted,
            c.seed_candidates,
            c.place_accepted,
            c.place_candidates,
            c.reverse_accepted,
            c.place_registered
        );
        Ok(())
    }
}

impl LoopClosing<'_> {
    fn take_keypoints(&mut self, h: &DetectionsHeader, kps: &[Detection]) {
        self.closer.add_keypoints(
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
            self.closer.add_odometry(step)?;
            self.last_stamp = step.to_stamp_ns;
            if !publish {
                continue;
            }
            let latest = self.closer.graph().latest().unwrap_or_default();
            let index = (self.closer.graph().len() - 1) as u32;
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
        self.closer.add_descriptor(h.stream.stamp_ns, d.to_vec());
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
                        self.closer.add_loop(lc)?;
                        self.accepted += 1;
                    }
                }
                other => anyhow::bail!("journal: unknown record tag {other}"),
            }
            self.close_loops(false)?;
        }
        self.closer.graph_mut().optimise()?;
        publish_full(
            &mut self.trajectory,
            &self.closer.graph().trajectory(),
            self.last_stamp,
        )?;
        tracing::warn!(
            "resumed after a restart: {} poses and {} loop closures from the journal",
            self.closer.graph().len(),
            self.accepted
        );
        Ok(stamps)
    }

    /// Offer the descriptors whose frames are in the graph to the loop detectors and, when
    /// `verify` (not in a replay, whose loops are in the journal), verify their candidates and
    /// add the true ones to the graph (journalled and published). Returns whether the graph
    /// was closed.
    fn close_loops(&mut self, verify_candidates: bool) -> Result<bool> {
        let accepted = self.closer.close(verify_candidates)?;
        for note in &self.closer.notes {
            tracing::info!("{note}");
        }
        for a in &accepted {
            let lc = a.closure;
            let mut header = egoradar_types::msg::LoopClosureHeader::default();
            header.stream.stamp_ns = lc.to_stamp_ns;
            self.journal.append::<LoopClosures>(LOOP, &header, &[lc])?;
            self.loops_out.publish_copy(header, &[lc])?;
            self.accepted += 1;
            tracing::info!(
                "loop closure {} -> {} ({}, run {})",
                lc.from_seq,
                lc.to_seq,
                kind_name(a.kind),
                a.run_length
            );
        }
        Ok(!accepted.is_empty())
    }
}

impl Counters for LoopClosing<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.trajectory.counters(out);
        self.loops_out.counters(out);
        let c = self.closer.counts();
        let candidates = c.seed_candidates + c.place_candidates;
        out.push(("loops.candidates".into(), candidates));
        out.push((
            "loops.rejected".into(),
            candidates.saturating_sub(c.seed_accepted + c.place_accepted),
        ));
        out.push(("loops.accepted".into(), self.accepted));
        out.push(("loops.place_accepted".into(), c.place_accepted));
        out.push(("loops.reverse_accepted".into(), c.reverse_accepted));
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
