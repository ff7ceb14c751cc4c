//! Frame-to-frame ICP odometry: keeps the previous frame's points, runs ICP from the
//! constant-velocity prediction, converts the point-set motion to the platform step and
//! integrates it. The part of the matcher process that is not IPC.

use crate::icp::{
    icp, kabsch, IcpConfig, IcpConfigError, IcpInput, IcpResult, IcpStatus, Point, PointCovariances,
};
use crate::keyframe::{KeyframeChain, KeyframeConfig, KeyframeMeasurement};
use crate::odometry::{
    platform_step_from_point_transform, positive_finite, Odometry, OdometryConfig, OdometryOutput,
    StepEstimate, Twist,
};
use egoradar_tracker::EstimatedTurn;
use egoradar_types::msg::{
    Track, TracksHeader, ODOMETRY_ICP, TRACK_COASTING, TRACK_CONFIRMED, TRACK_TENTATIVE,
};
use egoradar_types::Se2;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Where ICP's correspondences come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Correspondence {
    /// Nearest neighbours (seed 000).
    NearestNeighbour,
    /// The same track id in both frames; nearest neighbours when too few ids persist (and
    /// for points without ids). The default: the tracker has already associated its
    /// detections, and P(R, θ) puts sidelobe and multipath tracks within centimetres of the
    /// pillars, where nearest neighbours mix them up.
    TrackIds,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatcherConfig {
    pub icp: IcpConfig,
    pub odometry: OdometryConfig,
    pub correspondence: Correspondence,
    /// Use coasting tracks (predicted, not measured this frame) as points too.
    pub include_coasting: bool,
    /// Start ICP from the constant-velocity prediction instead of the identity.
    pub constant_velocity_prior: bool,
    /// Until the first valid step, use tentative tracks too: confirmation takes M frames
    /// during which the platform already moves, and a step lost then is never recovered.
    pub bootstrap_with_tentative: bool,
    /// Match with the Mahalanobis cost of the tracks' position covariances (see
    /// [`crate::icp::PointCovariances`]): the tracker's noise model (SNR, range, azimuth)
    /// then decides how much each point counts and in which direction, not the count of
    /// points.
    pub weight_by_track_covariance: bool,
    /// Match against a keyframe too ([`crate::keyframe`]). The tracker's tracks are filtered
    /// states, so a pillar's position error in frame k is largely the same in frame k+1:
    /// chained steps add up the part that changes (track turnover, re-weighting) on every
    /// frame, the keyframe match once per keyframe.
    pub keyframe: KeyframeConfig,
    /// The tracker's own estimate of each frame's turn, a second measurement of the step's
    /// yaw.
    pub tracker_turn: TrackerTurnConfig,
}

/// How the tracker's estimate of a frame's turn ([`IcpOdometry::process_tracks`]'s `turn`)
/// enters the step. The tracker measures the turn from all its tracks' bearing changes before
/// it associates (its turn search), so it does not share ICP's failure: a step matched from a
/// few nearest-neighbour pairs that lands a few degrees off (on warehouse flight 3, three
/// steps 4–7° off on straights, ATE_yaw 6.6°). Its own error is small per frame (0.20° RMS,
/// none beyond 1° over flight 3) but biased (+6° over that flight's straights), so it counts
/// as 1° here: enough to refuse those steps, too little to pass its bias on. Measured with
/// `examples/odometry_turns.rs` on flights 1 / 2 / 3: odometry ATE_yaw 0.72 / 2.36 / 6.56°
/// without, 0.60 / 2.39 / 1.22° with it; σ 0.25° and a 5σ gate gave 1.22 / 2.10 / 2.50°.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerTurnConfig {
    pub enabled: bool,
    /// Standard deviation of the tracker's turn, degrees.
    pub sigma_deg: f64,
    /// An ICP step whose yaw differs from the turn by more than this many sigmas (of both)
    /// is matched again from the turn, and refused if it still disagrees.
    pub max_disagreement_sigma: f64,
    /// A turn fewer tracks voted for is not used (neither by ICP nor, in the fused
    /// odometry, as the prediction's yaw).
    pub min_support: u32,
}

impl Default for TrackerTurnConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_deg: 1.0,
            max_disagreement_sigma: 2.0,
            min_support: 0,
        }
    }
}

/// The platform's turn measured apart from ICP (by the tracker), from the frame stamped
/// `since_stamp_ns` to the current one. Used only when that frame is the one ICP matches
/// from: after a missed frame the turn covers less than the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredTurn {
    pub since_stamp_ns: u64,
    /// Counter-clockwise positive, rad.
    pub yaw_rad: f64,
    /// Tracks whose bearing change voted for it.
    pub support: u32,
}

impl MeasuredTurn {
    /// The turn a tracks message carries, if the tracker measured one.
    pub fn of(header: &TracksHeader) -> Option<Self> {
        header
            .measured_turn()
            .map(|(since_stamp_ns, yaw_rad)| Self {
                since_stamp_ns,
                yaw_rad,
                support: header.turn_support,
            })
    }
}

impl From<EstimatedTurn> for MeasuredTurn {
    fn from(t: EstimatedTurn) -> Self {
        Self {
            since_stamp_ns: t.since_stamp_ns,
            yaw_rad: t.yaw_rad,
            support: t.support,
        }
    }
}

impl TrackerTurnConfig {
    /// The offending field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        positive_finite("sigma_deg", self.sigma_deg)?;
        positive_finite("max_disagreement_sigma", self.max_disagreement_sigma)
    }

    /// Whether ICP uses `turn`: enabled, and [`Self::measured`].
    pub fn usable(&self, turn: &MeasuredTurn) -> bool {
        self.enabled && self.measured(turn)
    }

    /// Whether `turn` measures the step at all: finite, with enough support (the fused
    /// prediction takes such a turn whether or not ICP does).
    pub fn measured(&self, turn: &MeasuredTurn) -> bool {
        turn.yaw_rad.is_finite() && turn.support >= self.min_support
    }

    /// The step's yaw combined with the measured `turn` (rad): the one-dimensional Kalman
    /// update of (dx, dy, dyaw) by a direct measurement of dyaw. `None` when the two disagree
    /// beyond the gate.
    pub fn fuse(&self, step: Se2, cov: &Matrix3<f64>, turn: f64) -> Option<(Se2, Matrix3<f64>)> {
        let r = self.sigma_deg.to_radians().powi(2);
        let s = cov[(2, 2)] + r;
        let d = egoradar_types::frames::wrap_angle(turn - step.yaw);
        if !(s > 0.0 && d * d <= self.max_disagreement_sigma.powi(2) * s) {
            return None;
        }
        let k = cov.column(2) / s;
        let fused = Se2::new(
            step.x + k[0] * d,
            step.y + k[1] * d,
            egoradar_types::frames::wrap_angle(step.yaw + k[2] * d),
        );
        let p = cov - k * cov.row(2);
        Some((fused, (p + p.transpose()) * 0.5))
    }
}

impl Default for MatcherConfig {
    fn default() -> Self {
        Self {
            icp: IcpConfig::default(),
            odometry: OdometryConfig::default(),
            correspondence: Correspondence::TrackIds,
            include_coasting: false,
            constant_velocity_prior: true,
            bootstrap_with_tentative: true,
            weight_by_track_covariance: true,
            keyframe: KeyframeConfig::default(),
            tracker_turn: TrackerTurnConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MatcherError {
    #[error(transparent)]
    Icp(#[from] IcpConfigError),
    #[error("odometry configuration field `{0}`: {1}")]
    Odometry(&'static str, String),
    #[error("keyframe configuration field `{0}`: {1}")]
    Keyframe(&'static str, String),
    #[error("tracker_turn configuration field `{0}`: {1}")]
    TrackerTurn(&'static str, String),
    #[error("frame time went backwards: {now_ns} ns after {last_ns} ns")]
    TimeWentBackwards { last_ns: u64, now_ns: u64 },
}

#[derive(Debug, Clone, Default)]
struct Frame {
    stamp_ns: u64,
    points: Vec<Point>,
    ids: Vec<u32>,
    /// Position covariance of each point, m² (empty: unknown, Euclidean ICP).
    var: Vec<nalgebra::Matrix2<f64>>,
}

/// One step's result: what to publish, and the raw ICP result for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchOutput {
    pub odometry: OdometryOutput,
    pub icp: IcpResult,
    /// Whether track-id correspondences were used for this step.
    pub used_track_ids: bool,
}

/// (index in `from`, index in `to`) of the track ids both frames hold.
fn shared_ids(from: &Frame, to: &Frame) -> Vec<(usize, usize)> {
    let index: HashMap<u32, usize> = from
        .ids
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, i))
        .collect();
    to.ids
        .iter()
        .enumerate()
        .filter_map(|(j, id)| index.get(id).map(|&i| (i, j)))
        .collect()
}

/// The rigid transform of the points of the tracks `from` and `to` share (by id), fitted in
/// closed form: what the tracker's association says, independent of any prediction.
fn kabsch_of_shared_tracks(from: &Frame, to: &Frame) -> Option<Se2> {
    if from.ids.is_empty() || to.ids.is_empty() {
        return None;
    }
    let (src, dst): (Vec<Point>, Vec<Point>) = shared_ids(from, to)
        .into_iter()
        .map(|(i, j)| (from.points[i], to.points[j]))
        .unzip();
    kabsch(&src, &dst, None)
}

/// The ICP matcher's state between frames.
#[derive(Debug, Clone)]
pub struct IcpOdometry {
    cfg: MatcherConfig,
    prev: Option<Frame>,
    odo: Odometry,
    scratch: Frame,
    /// A frame loaded by [`IcpOdometry::stage_tracks`], not yet matched, and its turn.
    staged: Option<(Frame, Option<MeasuredTurn>)>,
    /// Poses are kept relative to the keyframe; the platform's pose in `odom` is the
    /// integrator's, which composes the chosen steps.
    keyframes: KeyframeChain<Frame>,
}

impl IcpOdometry {
    pub fn new(cfg: MatcherConfig) -> Result<Self, MatcherError> {
        cfg.icp.validate()?;
        cfg.odometry
            .validate()
            .map_err(|(f, r)| MatcherError::Odometry(f, r))?;
        cfg.keyframe
            .validate()
            .map_err(|(f, r)| MatcherError::Keyframe(f, r))?;
        cfg.tracker_turn
            .validate()
            .map_err(|(f, r)| MatcherError::TrackerTurn(f, r))?;
        let odo = Odometry::new(cfg.odometry.clone());
        Ok(Self {
            cfg,
            prev: None,
            odo,
            scratch: Frame::default(),
            staged: None,
            keyframes: KeyframeChain::default(),
        })
    }

    pub fn config(&self) -> &MatcherConfig {
        &self.cfg
    }

    pub fn odometry(&self) -> &Odometry {
        &self.odo
    }

    /// The latest ego velocity estimate (for the tracker's Doppler test).
    pub fn twist(&self) -> Option<Twist> {
        self.odo.twist()
    }

    /// One frame of tracks, and the platform's turn if the tracker measured it. `None` for the
    /// first frame (nothing to match against yet).
    pub fn process_tracks(
        &mut self,
        stamp_ns: u64,
        tracks: &[Track],
        turn: Option<MeasuredTurn>,
    ) -> Result<Option<MatchOutput>, MatcherError> {
        self.stage_tracks(stamp_ns, tracks, turn);
        self.match_staged(None)
    }

    /// Load a frame's usable tracks for [`Self::match_staged`] (the registration interface's
    /// cheap half, [`crate::registration`]). A frame staged and not matched is replaced by
    /// the next one staged.
    pub fn stage_tracks(&mut self, stamp_ns: u64, tracks: &[Track], turn: Option<MeasuredTurn>) {
        let mut frame = self
            .staged
            .take()
            .map(|(f, _)| f)
            .unwrap_or_else(|| std::mem::take(&mut self.scratch));
        frame.points.clear();
        frame.ids.clear();
        frame.var.clear();
        let bootstrapping = self.cfg.bootstrap_with_tentative && self.odo.twist().is_none();
        for t in tracks {
            let usable = t.state == TRACK_CONFIRMED
                || (self.cfg.include_coasting && t.state == TRACK_COASTING)
                || (bootstrapping && t.state == TRACK_TENTATIVE);
            if usable {
                frame.points.push([t.x_m as f64, t.y_m as f64]);
                frame.ids.push(t.id);
                let c = &t.covariance;
                frame.var.push(nalgebra::Matrix2::new(
                    c[0] as f64,
                    c[1] as f64,
                    c[4] as f64,
                    c[5] as f64,
                ));
            }
        }
        frame.stamp_ns = stamp_ns;
        self.staged = Some((frame, turn));
    }

    /// Match the staged frame against the last one, ICP started from `prior` (the platform
    /// step from the last frame, e.g. a measured motion; `None`: the constant-velocity
    /// prediction); `None` for the first frame or when nothing is staged.
    pub fn match_staged(
        &mut self,
        prior: Option<Se2>,
    ) -> Result<Option<MatchOutput>, MatcherError> {
        match self.staged.take() {
            Some((frame, turn)) => self.process_frame(frame, turn, prior),
            None => Ok(None),
        }
    }

    /// One frame of bare points (ids, if given, must be as many as the points).
    pub fn process_points(
        &mut self,
        stamp_ns: u64,
        points: &[Point],
        ids: Option<&[u32]>,
    ) -> Result<Option<MatchOutput>, MatcherError> {
        let mut frame = std::mem::take(&mut self.scratch);
        frame.stamp_ns = stamp_ns;
        frame.points.clear();
        frame.points.extend_from_slice(points);
        frame.ids.clear();
        frame.var.clear();
        if let Some(ids) = ids.filter(|ids| ids.len() == points.len()) {
            frame.ids.extend_from_slice(ids);
        }
        self.process_frame(frame, None, None)
    }

    fn process_frame(
        &mut self,
        frame: Frame,
        turn: Option<MeasuredTurn>,
        prior: Option<Se2>,
    ) -> Result<Option<MatchOutput>, MatcherError> {
        let Some(prev) = self.prev.take() else {
            self.prev = Some(frame);
            return Ok(None);
        };
        if frame.stamp_ns < prev.stamp_ns {
            let err = MatcherError::TimeWentBackwards {
                last_ns: prev.stamp_ns,
                now_ns: frame.stamp_ns,
            };
            self.scratch = frame;
            self.prev = Some(prev);
            return Err(err);
        }
        let dt = (frame.stamp_ns - prev.stamp_ns) as f64 * 1e-9;
        // Static points move by the inverse of the platform step.
        let predicted = match prior {
            Some(p) => p,
            None if self.cfg.constant_velocity_prior => self.odo.predict_step(dt),
            None => Se2::IDENTITY,
        };
        let turn = turn
            .filter(|t| self.cfg.tracker_turn.usable(t) && t.since_stamp_ns == prev.stamp_ns)
            .map(|t| t.yaw_rad);
        let platform_step =
            |r: &IcpResult| platform_step_from_point_transform(&r.transform, &r.covariance);
        // A step is taken when ICP converged and, if the tracker measured the turn, agrees
        // with it (then it comes out fused with it).
        let accepted = |r: &IcpResult| {
            if !r.is_valid() {
                return None;
            }
            let (step, cov) = platform_step(r);
            match turn {
                Some(t) => self.cfg.tracker_turn.fuse(step, &cov, t),
                None => Some((step, cov)),
            }
        };
        let (mut result, mut used_track_ids) =
            match_frames(&self.cfg, &prev, &frame, predicted.inverse());
        let mut taken = accepted(&result);
        if taken.is_none() {
            // A match started a turn away from the truth fails, or lands in another minimum:
            // the prediction carries on the last step's turn when a turn has just ended, and
            // has none when one begins (on the simulated drone the fallback then repeated the
            // wrong turn for ten frames). Try again from the tracker's turn, from the
            // closed-form fit of the shared tracks, then without a turn.
            let retries = [
                turn.map(|t| Se2::new(predicted.x, predicted.y, t).inverse()),
                kabsch_of_shared_tracks(&prev, &frame),
                (predicted.yaw != 0.0).then(|| Se2::new(predicted.x, predicted.y, 0.0).inverse()),
            ];
            for start in retries.into_iter().flatten() {
                let (retry, ids) = match_frames(&self.cfg, &prev, &frame, start);
                if let Some(t) = accepted(&retry) {
                    (result, used_track_ids, taken) = (retry, ids, Some(t));
                    break;
                }
            }
            if taken.is_none() && result.is_valid() {
                result.status = IcpStatus::DisagreesWithTurn;
            }
        }
        if result.status != IcpStatus::Ok {
            tracing::debug!(status = ?result.status, points = frame.points.len(), "ICP step invalid, constant-velocity fallback");
        }
        let (mut step, cov) = taken.unwrap_or_else(|| platform_step(&result));
        if !result.is_valid() {
            self.keyframes.reset();
        } else if self.cfg.keyframe.enabled {
            step = self.keyframe_step(&frame, step, &cov);
        }
        let out = self.odo.integrate(&StepEstimate {
            from_stamp_ns: prev.stamp_ns,
            to_stamp_ns: frame.stamp_ns,
            step,
            covariance: cov,
            points_used: result.points_used,
            residual: result.residual_rms_m,
            method: ODOMETRY_ICP,
            valid: result.is_valid(),
        });
        self.scratch = prev;
        self.prev = Some(frame);
        Ok(Some(MatchOutput {
            odometry: out,
            icp: result,
            used_track_ids,
        }))
    }

    /// The step to `frame`: the frame-to-frame `step` (covariance `cov`) fused with the
    /// match against the keyframe. The pose relative to the keyframe is a small Kalman
    /// filter: predicted by the frame-to-frame steps (precise from one frame to the next, but
    /// a random walk), updated by the keyframe match (noisier per frame, but it does not
    /// accumulate). Taking the keyframe match alone measured better on the simulated
    /// wheelchair runs but twice worse at 6 km/h in the synthetic corridor of
    /// `tests/pipeline.rs`, where keyframes change every few metres and each change locks
    /// in one frame's noise; the blend is the better of the two on both. Replaces the
    /// keyframe when it is too old, shares too few tracks with `frame`, or its match failed
    /// or disagreed.
    fn keyframe_step(&mut self, frame: &Frame, step: Se2, cov: &Matrix3<f64>) -> Se2 {
        let cfg = &self.cfg;
        let measure = |kf: &Frame, predicted: Se2| {
            // Static points move by the inverse of the keyframe-to-now platform motion.
            let (result, _) = match_frames(cfg, kf, frame, predicted.inverse());
            result.is_valid().then(|| {
                let (rel, cov) =
                    platform_step_from_point_transform(&result.transform, &result.covariance);
                let shared = if frame.ids.is_empty() || kf.ids.is_empty() {
                    frame.points.len()
                } else {
                    shared_ids(kf, frame).len()
                };
                KeyframeMeasurement {
                    rel,
                    cov,
                    shared_fraction: shared as f64 / frame.points.len().max(1) as f64,
                }
            })
        };
        let load = |old: Option<Frame>| {
            let mut kf = old.unwrap_or_default();
            kf.clone_from(frame);
            kf
        };
        self.keyframes.step(&cfg.keyframe, step, cov, measure, load)
    }

    /// Keyframes taken so far.
    pub fn keyframes(&self) -> u64 {
        self.keyframes.taken()
    }
}

/// ICP from `from` to `to` (track-id pairs when configured and enough ids persist, else
/// nearest neighbours); whether track ids were used.
fn match_frames(cfg: &MatcherConfig, from: &Frame, to: &Frame, initial: Se2) -> (IcpResult, bool) {
    // Unusable covariances (not positive definite) fall back to Euclidean ICP inside.
    let weighted = cfg.weight_by_track_covariance
        && !from.var.is_empty()
        && from.var.len() == from.points.len()
        && to.var.len() == to.points.len();
    let variances = weighted.then_some(PointCovariances {
        prev: &from.var,
        curr: &to.var,
    });
    let input = IcpInput::new(&from.points, &to.points).with_covariances(variances);
    if cfg.correspondence == Correspondence::TrackIds && !from.ids.is_empty() {
        let pairs = shared_ids(from, to);
        if pairs.len() >= cfg.icp.min_points {
            return (icp(&input.with_pairs(&pairs), initial, &cfg.icp), true);
        }
    }
    (icp(&input, initial, &cfg.icp), false)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A static scene seen from a platform driving 0.1 m per frame; `ids` name the points.
    fn frame_points(scene: &[Point], k: u32) -> Vec<Point> {
        let inv = Se2::new(0.1 * k as f64, 0.0, 0.0).inverse();
        scene.iter().map(|p| inv.transform_point(*p)).collect()
    }

    fn scene() -> Vec<Point> {
        (0..12)
            .map(|i| {
                [
                    2.0 + 0.7 * i as f64,
                    if i % 2 == 0 {
                        1.5
                    } else {
                        -1.2 - 0.1 * i as f64
                    },
                ]
            })
            .collect()
    }

    #[test]
    fn a_turn_too_few_tracks_voted_for_is_not_used() {
        let cfg = TrackerTurnConfig {
            min_support: 5,
            ..TrackerTurnConfig::default()
        };
        let turn = |support, yaw_rad| MeasuredTurn {
            since_stamp_ns: 0,
            yaw_rad,
            support,
        };
        assert!(cfg.usable(&turn(5, 0.1)));
        assert!(!cfg.usable(&turn(4, 0.1)));
        assert!(!cfg.usable(&turn(9, f64::NAN)));
        let off = TrackerTurnConfig {
            enabled: false,
            ..cfg
        };
        assert!(!off.usable(&turn(9, 0.1)));
        // The default takes every turn the tracker measured.
        assert!(TrackerTurnConfig::default().usable(&turn(1, 0.1)));
    }

    #[test]
    fn a_turn_that_ends_or_begins_is_matched_without_the_predictions_turn() {
        // Points 6–16 m ahead; the platform turns 6° a frame for five frames, then flies
        // straight, then turns again: at each change the constant-velocity prediction is a
        // whole turn step off, which puts the far points beyond the correspondence distance.
        let scene: Vec<Point> = (0..14)
            .map(|i| [6.0 + 0.75 * i as f64, if i % 2 == 0 { 2.0 } else { -2.5 }])
            .collect();
        let ids: Vec<u32> = (0..14).collect();
        let mut m = IcpOdometry::new(MatcherConfig::default()).unwrap();
        let turn = |k: u32| {
            if (3..8).contains(&k) || k >= 12 {
                6f64.to_radians()
            } else {
                0.0
            }
        };
        let mut pose = Se2::IDENTITY;
        for k in 0..16u32 {
            if k > 0 {
                pose = pose.compose(&Se2::new(0.1, 0.0, turn(k)));
            }
            let inv = pose.inverse();
            let pts: Vec<Point> = scene.iter().map(|p| inv.transform_point(*p)).collect();
            let out = m
                .process_points(k as u64 * 100_000_000, &pts, Some(&ids))
                .unwrap();
            if let Some(out) = out {
                assert!(out.icp.is_valid(), "frame {k}: {:?}", out.icp.status);
                let p = out.odometry.pose;
                assert!(
                    (p.yaw - pose.yaw).abs().to_degrees() < 0.01,
                    "frame {k}: yaw {}° against {}°",
                    p.yaw.to_degrees(),
                    pose.yaw.to_degrees()
                );
            }
        }
    }

    #[test]
    fn a_keyframe_is_kept_while_its_tracks_persist_and_replaced_when_they_are_gone() {
        let scene = scene();
        let mut m = IcpOdometry::new(MatcherConfig::default()).unwrap();
        let ids: Vec<u32> = (0..12).collect();
        for k in 0..6 {
            m.process_points(k as u64 * 100_000_000, &frame_points(&scene, k), Some(&ids))
                .unwrap();
        }
        assert_eq!(m.keyframes(), 1, "one keyframe while every track persists");
        // The tracker renumbers everything (e.g. after a restart): nothing is shared.
        let renumbered: Vec<u32> = (100..112).collect();
        let out = m
            .process_points(600_000_000, &frame_points(&scene, 6), Some(&renumbered))
            .unwrap()
            .unwrap();
        assert_eq!(m.keyframes(), 2);
        assert!(
            (out.odometry.pose.x - 0.6).abs() < 1e-6,
            "{:?}",
            out.odometry.pose
        );
        assert!(out.odometry.pose.y.abs() < 1e-6);
    }

    #[test]
    fn keyframe_settings_that_make_no_sense_are_refused_by_name() {
        for (cfg, field) in [
            (
                KeyframeConfig {
                    max_frames: 0,
                    ..KeyframeConfig::default()
                },
                "max_frames",
            ),
            (
                KeyframeConfig {
                    min_shared_fraction: 1.5,
                    ..KeyframeConfig::default()
                },
                "min_shared_fraction",
            ),
            (
                KeyframeConfig {
                    max_disagreement_sigma: f64::NAN,
                    ..KeyframeConfig::default()
                },
                "max_disagreement_sigma",
            ),
        ] {
            let err = IcpOdometry::new(MatcherConfig {
                keyframe: cfg,
                ..MatcherConfig::default()
            })
            .unwrap_err();
            assert!(
                matches!(err, MatcherError::Keyframe(f, _) if f == field),
                "{err}"
            );
        }
    }
}
