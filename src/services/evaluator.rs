//! evaluator: collects the ground truth and the estimated trajectory as they stream by and,
//! when both have ended, writes `metrics.json` and the plots into the run directory. With
//! loop-closure descriptors in the run it also scores them against the ground truth
//! (precision and recall of true revisits). It journals every message it takes into the run
//! directory, so a restarted evaluator scores the whole run, not only what came after.

use anyhow::{Context, Result};
use egoradar_eval::{evaluate_detailed, write_report, EvalOptions};
use egoradar_node::{
    run_service, Counters, Ending, Inputs, ProcessContext, Service, TopicSubscriber, STATE_DIR,
};
use egoradar_optimiser::{revisit_precision_recall, LoopDetectorConfig};
use egoradar_recorder::Journal;
use egoradar_types::frames::TumPose;
use egoradar_types::msg::{
    GroundTruthPose, PoseStamped, TrajectoryHeader, FLAG_INVALID, FRAME_MAP,
};
use egoradar_types::topics::{Descriptor, GroundTruth, LoopClosures, Trajectory};
use std::collections::{BTreeMap, BTreeSet};

pub struct Settings {
    options: EvalOptions,
    title: Option<String>,
    revisit: RevisitSettings,
}

/// What counts as a true revisit when the descriptors are scored: ground-truth poses within
/// this distance and yaw (the loop edges' check uses the same), and δ below the loop
/// detector's default threshold, frames at least its default `min_gap` apart. A launch file
/// that changes the optimiser's `loops` sets these too (`evaluator.revisit.threshold`); the
/// values used are written beside the score.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RevisitSettings {
    radius_m: f64,
    max_yaw_deg: f64,
    threshold: f32,
    min_gap: usize,
}

impl Default for RevisitSettings {
    fn default() -> Self {
        let loops = LoopDetectorConfig::default();
        Self {
            radius_m: 1.5,
            max_yaw_deg: 20.0,
            threshold: loops.threshold,
            min_gap: loops.min_gap,
        }
    }
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let title = super::take_string(&mut section, "title")?;
    let revisit = match section.remove("revisit") {
        Some(v) => v.try_into().context("evaluator configuration `revisit`")?,
        None => RevisitSettings::default(),
    };
    let options: EvalOptions = section.try_into().context("evaluator configuration")?;
    Ok(Settings {
        options,
        title,
        revisit,
    })
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("evaluator")?;
    let node = ctx.domain.node(&ctx.process)?;
    let gt_sub = TopicSubscriber::<GroundTruth>::new(&node, &ctx.sensor, ctx.pacing)?;
    let traj_sub = TopicSubscriber::<Trajectory>::new(&node, &ctx.sensor, ctx.pacing)?;
    let loops_sub = TopicSubscriber::<LoopClosures>::new(&node, &ctx.sensor, ctx.pacing)?;
    let desc_sub = TopicSubscriber::<Descriptor>::new(&node, &ctx.sensor, ctx.pacing)?;
    let mut collect = Collect {
        gt_sub: &gt_sub,
        traj_sub: &traj_sub,
        loops_sub: &loops_sub,
        desc_sub: &desc_sub,
        run: RunSoFar::resume(&ctx)?,
    };
    // Loop closures are optional (no optimiser in the seed-000 pipeline): not awaited.
    let inputs = Inputs::new()
        .stream(&gt_sub)
        .stream(&traj_sub)
        .optional(&loops_sub)
        .optional(&desc_sub);
    if run_service(&ctx, &node, inputs, &mut collect)? == Ending::Stopped {
        return Ok(());
    }
    evaluate(&ctx, settings, collect.run)
}

/// Journal tags: which input a record was.
const GROUND_TRUTH: u8 = 1;
const TRAJECTORY: u8 = 2;
const LOOPS: u8 = 3;
const DESCRIPTOR: u8 = 4;

/// Everything the evaluator has seen of the run, journalled as it comes
/// (`state/<process>.journal`) so a restarted evaluator has it all again.
struct RunSoFar {
    gt: BTreeMap<u64, TumPose>,
    // Keyed by stamp: a `map` trajectory republishes earlier poses after each loop closure,
    // and the newest value of each pose is the estimate. `odom` (matcher) and `map`
    // (optimiser, after loop closure) are kept apart.
    odom: BTreeMap<u64, TumPose>,
    map: BTreeMap<u64, TumPose>,
    /// Stamps of the `odom` poses whose step the matcher flagged invalid (by stamp, so a
    /// restart's republished pose is counted once).
    odom_invalid: BTreeSet<u64>,
    loop_closures: u64,
    descriptors: BTreeMap<u64, Vec<f32>>,
    journal: Journal,
}

impl RunSoFar {
    /// Nothing taken yet, journaled to `journal`.
    fn empty(journal: Journal) -> Self {
        Self {
            gt: BTreeMap::new(),
            odom: BTreeMap::new(),
            map: BTreeMap::new(),
            odom_invalid: BTreeSet::new(),
            loop_closures: 0,
            descriptors: BTreeMap::new(),
            journal,
        }
    }

    fn resume(ctx: &ProcessContext) -> Result<Self> {
        let path = ctx
            .run_dir
            .join(STATE_DIR)
            .join(format!("{}.journal", ctx.process));
        let (journal, records) = Journal::open(&path)?;
        let mut run = Self::empty(journal);
        let bad = |e: String| anyhow::anyhow!("journal {}: {e}", path.display());
        for r in &records {
            match r.tag {
                GROUND_TRUTH => run.take_ground_truth(&r.decode::<GroundTruth>().map_err(bad)?.1),
                TRAJECTORY => {
                    let (h, poses) = r.decode::<Trajectory>().map_err(bad)?;
                    run.take_trajectory(&h, &poses)
                }
                LOOPS => {
                    run.loop_closures += r.decode::<LoopClosures>().map_err(bad)?.1.len() as u64
                }
                DESCRIPTOR => {
                    let (h, d) = r.decode::<Descriptor>().map_err(bad)?;
                    run.descriptors.insert(h.stream.stamp_ns, d);
                }
                other => anyhow::bail!("journal {}: unknown record tag {other}", path.display()),
            }
        }
        if !records.is_empty() {
            tracing::warn!(
                "resuming after a restart with {} ground-truth poses, {} odom and {} map poses",
                run.gt.len(),
                run.odom.len(),
                run.map.len()
            );
        }
        Ok(run)
    }

    fn take_ground_truth(&mut self, poses: &[GroundTruthPose]) {
        for g in poses {
            let pose = TumPose {
                stamp_ns: g.stamp_ns,
                x: g.x_m,
                y: g.y_m,
                z: g.z_m,
                yaw: g.yaw_rad,
            };
            self.gt.insert(pose.stamp_ns, pose);
        }
    }

    fn take_trajectory(&mut self, h: &TrajectoryHeader, poses: &[PoseStamped]) {
        let est = if h.frame == FRAME_MAP {
            &mut self.map
        } else {
            // The matcher publishes one pose per message, flagged as its step was.
            if h.stream.flags & FLAG_INVALID != 0 {
                self.odom_invalid.extend(poses.iter().map(|p| p.stamp_ns));
            }
            &mut self.odom
        };
        for p in poses {
            let pose = TumPose {
                stamp_ns: p.stamp_ns,
                x: p.x_m,
                y: p.y_m,
                z: 0.0,
                yaw: p.yaw_rad,
            };
            est.insert(p.stamp_ns, pose);
        }
    }
}

struct Collect<'a> {
    gt_sub: &'a TopicSubscriber<GroundTruth>,
    traj_sub: &'a TopicSubscriber<Trajectory>,
    loops_sub: &'a TopicSubscriber<LoopClosures>,
    desc_sub: &'a TopicSubscriber<Descriptor>,
    run: RunSoFar,
}

impl Service for Collect<'_> {
    fn on_wake(&mut self) -> Result<()> {
        let run = &mut self.run;
        self.gt_sub.drain(|h, poses| {
            if !h.stream.is_end_of_stream() {
                run.journal.append::<GroundTruth>(GROUND_TRUTH, h, poses)?;
                run.take_ground_truth(poses);
            }
            Ok(())
        })?;
        self.traj_sub.drain(|h, poses| {
            if !h.stream.is_end_of_stream() {
                run.journal.append::<Trajectory>(TRAJECTORY, h, poses)?;
                run.take_trajectory(h, poses);
            }
            Ok(())
        })?;
        self.loops_sub.drain(|h, l| {
            if !h.stream.is_end_of_stream() {
                run.journal.append::<LoopClosures>(LOOPS, h, l)?;
                run.loop_closures += l.len() as u64;
            }
            Ok(())
        })?;
        self.desc_sub.drain(|h, d| {
            if !h.stream.is_end_of_stream() && !d.is_empty() {
                run.journal.append::<Descriptor>(DESCRIPTOR, h, d)?;
                run.descriptors.insert(h.stream.stamp_ns, d.to_vec());
            }
            Ok(())
        })?;
        Ok(())
    }

    fn finish(&mut self, _why: Ending) -> Result<()> {
        Ok(())
    }
}

impl Counters for Collect<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        out.push(("evaluator.ground_truth".into(), self.run.gt.len() as u64));
        out.push(("evaluator.odom".into(), self.run.odom.len() as u64));
        out.push(("evaluator.map".into(), self.run.map.len() as u64));
    }
}

/// Both streams have ended: score the run and write the report.
fn evaluate(ctx: &ProcessContext, settings: Settings, run: RunSoFar) -> Result<()> {
    let RunSoFar {
        gt,
        odom,
        map,
        odom_invalid,
        loop_closures,
        descriptors,
        ..
    } = run;
    let gt: Vec<TumPose> = gt.into_values().collect();
    if gt.is_empty() {
        // A real sensor has no ground truth: the trajectory is written, metrics are not.
        tracing::info!("no ground truth in this run: metrics.json is not written");
        return Ok(());
    }
    let has_map = !map.is_empty();
    let odom: Vec<TumPose> = odom.into_values().collect();
    let est: Vec<TumPose> = if has_map {
        map.into_values().collect()
    } else {
        odom.clone()
    };
    let mut evaluation =
        evaluate_detailed(&gt, &est, &settings.options).context("evaluating the run")?;
    // A ground-truth frame without an estimate is a frame lost somewhere in the pipeline.
    evaluation.metrics.frames_dropped = gt.len().saturating_sub(evaluation.metrics.frames) as u64;
    let title = settings.title.unwrap_or_else(|| {
        ctx.run_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    let report = write_report(&ctx.run_dir, &evaluation, &title)?;
    let mut json = serde_json::to_value(&evaluation.metrics)?;
    add_relative_metrics(&mut json, &evaluation.metrics, odom.len(), &odom_invalid);
    if let Some(score) = score_descriptors(&gt, &descriptors, &settings.revisit)? {
        tracing::info!("descriptor against ground truth: {score}");
        json["descriptor_revisit"] = score;
    }
    if has_map {
        // Seed 001's table: loop closures, and yaw ATE before (odometry) and after them.
        let before =
            evaluate_detailed(&gt, &odom, &settings.options).context("evaluating the odometry")?;
        json["loop_closures"] = loop_closures.into();
        json["ate_yaw_rmse_deg_odometry"] = before.metrics.ate_yaw_rmse_deg.into();
        json["ate_rmse_m_odometry"] = before.metrics.ate_rmse_m.into();
        json["ate_mean_m_odometry"] = before.metrics.ate_mean_m.into();
        egoradar_eval::plot_trajectory(
            &ctx.run_dir.join("trajectory_odometry.png"),
            &before.pairs.iter().map(|p| p.0).collect::<Vec<_>>(),
            &before.pairs.iter().map(|p| p.1).collect::<Vec<_>>(),
            &format!("{title}: odometry before loop closure"),
        )?;
    }
    std::fs::write(
        &report.metrics_json,
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    let m = &evaluation.metrics;
    tracing::info!(
        "{} frames: ATE mean {:.4} m, max {:.4} m, rmse {:.4} m; yaw rmse {:.3} deg -> {}",
        m.frames,
        m.ate_mean_m,
        m.ate_max_m,
        m.ate_rmse_m,
        m.ate_yaw_rmse_deg,
        report.metrics_json.display()
    );
    Ok(())
}

/// What the scenario table compares: the mean ATE as a percentage of the distance travelled
/// (the ground truth's path length), and the odometry's steps and the share flagged invalid
/// (every `odom` pose after the first is a step).
fn add_relative_metrics(
    json: &mut serde_json::Value,
    m: &egoradar_eval::Metrics,
    odom_poses: usize,
    invalid: &BTreeSet<u64>,
) {
    if m.path_length_m > 0.0 {
        json["ate_mean_pct_of_distance"] = (100.0 * m.ate_mean_m / m.path_length_m).into();
        json["ate_max_pct_of_distance"] = (100.0 * m.ate_max_m / m.path_length_m).into();
    }
    let steps = odom_poses.saturating_sub(1);
    json["odometry_steps"] = steps.into();
    json["odometry_invalid_steps"] = invalid.len().into();
    if steps > 0 {
        json["odometry_invalid_pct"] = (100.0 * invalid.len() as f64 / steps as f64).into();
    }
}

/// The descriptors of the frames that have a ground-truth pose, scored as revisit detectors;
/// `None` when the run has no descriptors. All pairs cost O(n²): a run longer than
/// `MAX_SCORED_FRAMES` is scored on every k-th frame (said in the result).
fn score_descriptors(
    gt: &[TumPose],
    descriptors: &BTreeMap<u64, Vec<f32>>,
    cfg: &RevisitSettings,
) -> Result<Option<serde_json::Value>> {
    const MAX_SCORED_FRAMES: usize = 4000;
    let by_stamp: BTreeMap<u64, &TumPose> = gt.iter().map(|p| (p.stamp_ns, p)).collect();
    let with_truth: Vec<(&Vec<f32>, &TumPose)> = descriptors
        .iter()
        .filter_map(|(stamp, d)| by_stamp.get(stamp).map(|p| (d, *p)))
        .collect();
    if with_truth.is_empty() {
        return Ok(None);
    }
    let stride = with_truth.len().div_ceil(MAX_SCORED_FRAMES);
    let (descs, poses): (Vec<&[f32]>, Vec<[f64; 3]>) = with_truth
        .iter()
        .step_by(stride)
        .map(|(d, p)| (d.as_slice(), [p.x, p.y, p.yaw]))
        .unzip();
    let score = revisit_precision_recall(
        &descs,
        &poses,
        cfg.threshold,
        cfg.min_gap.div_ceil(stride),
        cfg.radius_m,
        cfg.max_yaw_deg.to_radians(),
    )?;
    let mut json = serde_json::to_value(score)?;
    json["threshold"] = cfg.threshold.into();
    json["min_gap_frames"] = cfg.min_gap.into();
    json["radius_m"] = cfg.radius_m.into();
    json["max_yaw_deg"] = cfg.max_yaw_deg.into();
    json["frames_scored"] = descs.len().into();
    json["frame_stride"] = stride.into();
    Ok(Some(json))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_metrics_are_shares_of_the_distance_and_of_the_steps() {
        let m = egoradar_eval::Metrics {
            path_length_m: 20.0,
            ate_mean_m: 0.05,
            ate_max_m: 0.2,
            ..Default::default()
        };
        let mut json = serde_json::json!({});
        let invalid: BTreeSet<u64> = [5, 9].into_iter().collect();
        add_relative_metrics(&mut json, &m, 201, &invalid);
        assert!((json["ate_mean_pct_of_distance"].as_f64().unwrap() - 0.25).abs() < 1e-12);
        assert!((json["ate_max_pct_of_distance"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(json["odometry_steps"], 200);
        assert_eq!(json["odometry_invalid_steps"], 2);
        assert!((json["odometry_invalid_pct"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        // No distance, no percentage; no odometry, no share.
        let mut empty = serde_json::json!({});
        add_relative_metrics(
            &mut empty,
            &egoradar_eval::Metrics::default(),
            0,
            &BTreeSet::new(),
        );
        assert!(empty.get("ate_mean_pct_of_distance").is_none());
        assert!(empty.get("odometry_invalid_pct").is_none());
        assert_eq!(empty["odometry_steps"], 0);
    }

    #[test]
    fn invalid_steps_are_counted_once_per_stamp_from_the_odom_trajectory() {
        let dir = tempfile::tempdir().unwrap();
        let (journal, _) = Journal::open(&dir.path().join("e.journal")).unwrap();
        let mut run = RunSoFar::empty(journal);
        let pose = |stamp_ns| PoseStamped {
            stamp_ns,
            ..PoseStamped::default()
        };
        let mut h = TrajectoryHeader::default();
        run.take_trajectory(&h, &[pose(1)]);
        h.stream.flags = FLAG_INVALID;
        run.take_trajectory(&h, &[pose(2)]);
        // A restarted matcher republishes its last pose: still one invalid step.
        run.take_trajectory(&h, &[pose(2)]);
        // Loop-closed `map` poses are not odometry steps.
        h.frame = FRAME_MAP;
        run.take_trajectory(&h, &[pose(3)]);
        assert_eq!(run.odom.len(), 2);
        assert_eq!(run.odom_invalid.into_iter().collect::<Vec<_>>(), [2]);
    }
}
