//! Frame-to-frame ICP odometry: keeps the previous frame's points, runs ICP from the
//! constant-velocity prediction, converts the point-set motion to the platform step and
//! integrates it. The part of the matcher process that is not IPC.

use crate::icp::{
    icp_weighted, icp_with_pairs_weighted, IcpConfig, IcpConfigError, IcpResult, IcpStatus, Point,
    PointCovariances,
};
use crate::odometry::{
    platform_step_from_point_transform, Odometry, OdometryConfig, OdometryOutput, StepEstimate,
    Twist,
};
use egoradar_types::msg::{Track, ODOMETRY_ICP, TRACK_COASTING, TRACK_CONFIRMED, TRACK_TENTATIVE};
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
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MatcherError {
    #[error(transparent)]
    Icp(#[from] IcpConfigError),
    #[error("odometry configuration field `{0}`: {1}")]
    Odometry(&'static str, String),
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

/// The ICP matcher's state between frames.
#[derive(Debug, Clone)]
pub struct IcpOdometry {
    cfg: MatcherConfig,
    prev: Option<Frame>,
    odo: Odometry,
    scratch: Frame,
}

impl IcpOdometry {
    pub fn new(cfg: MatcherConfig) -> Result<Self, MatcherError> {
        cfg.icp.validate()?;
        cfg.odometry
            .validate()
            .map_err(|(f, r)| MatcherError::Odometry(f, r))?;
        let odo = Odometry::new(cfg.odometry.clone());
        Ok(Self {
            cfg,
            prev: None,
            odo,
            scratch: Frame::default(),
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

    /// One frame of tracks. `None` for the first frame (nothing to match against yet).
    pub fn process_tracks(
        &mut self,
        stamp_ns: u64,
        tracks: &[Track],
    ) -> Result<Option<MatchOutput>, MatcherError> {
        let mut frame = std::mem::take(&mut self.scratch);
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
        self.process_frame(frame)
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
        self.process_frame(frame)
    }

    fn process_frame(&mut self, frame: Frame) -> Result<Option<MatchOutput>, MatcherError> {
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
        let initial = if self.cfg.constant_velocity_prior {
            self.odo.predict_step(dt).inverse()
        } else {
            egoradar_types::Se2::IDENTITY
        };

        // Unusable covariances (not positive definite) fall back to Euclidean ICP inside.
        let weighted = self.cfg.weight_by_track_covariance
            && !prev.var.is_empty()
            && prev.var.len() == prev.points.len()
            && frame.var.len() == frame.points.len();
        let variances = weighted.then_some(PointCovariances {
            prev: &prev.var,
            curr: &frame.var,
        });
        let mut used_track_ids = false;
        let mut result = None;
        if self.cfg.correspondence == Correspondence::TrackIds && !prev.ids.is_empty() {
            let index: HashMap<u32, usize> = prev
                .ids
                .iter()
                .enumerate()
                .map(|(i, &id)| (id, i))
                .collect();
            let pairs: Vec<(usize, usize)> = frame
                .ids
                .iter()
                .enumerate()
                .filter_map(|(j, id)| index.get(id).map(|&i| (i, j)))
                .collect();
            if pairs.len() >= self.cfg.icp.min_points {
                used_track_ids = true;
                result = Some(icp_with_pairs_weighted(
                    &prev.points,
                    &frame.points,
                    &pairs,
                    variances,
                    initial,
                    &self.cfg.icp,
                ));
            }
        }
        let result = result.unwrap_or_else(|| {
            icp_weighted(
                &prev.points,
                &frame.points,
                variances,
                initial,
                &self.cfg.icp,
            )
        });
        if result.status != IcpStatus::Ok {
            tracing::debug!(status = ?result.status, points = frame.points.len(), "ICP step invalid, constant-velocity fallback");
        }
        let (step, cov) = platform_step_from_point_transform(&result.transform, &result.covariance);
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
}
