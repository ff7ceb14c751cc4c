//! What a match returns: the step, its covariance and why it is (not) trustworthy.

use super::scan::Scan;
use crate::odometry::StepEstimate;
use egoradar_types::msg::ODOMETRY_GRID_SEARCH;
use egoradar_types::Se2;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// Why a result is (not) trustworthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridStatus {
    Ok,
    /// Fewer usable keypoints (inside the previous scan) than `min_keypoints`.
    TooFewKeypoints,
    /// The scans disagree on the radar mount.
    MountMismatch,
    /// No candidate kept enough ROI samples inside the current scan.
    NoOverlap,
    /// The best correlation is below `min_score`.
    LowScore,
    /// The coarse score surface has no distinct peak.
    Flat,
    /// A distant second peak scores nearly as well.
    Ambiguous,
    /// The best coarse candidate is on the edge of the search range: the true motion may
    /// lie outside it.
    AtSearchBoundary,
    /// The fine score surface is not curved downwards in every direction at its peak.
    PoorlyConstrained,
}

/// The outcome of one grid search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridResult {
    pub from_stamp_ns: u64,
    pub to_stamp_ns: u64,
    /// The platform's motion from the previous frame to the current one, in the previous
    /// frame's `base_link` (the best candidate, refined between grid points).
    pub step: Se2,
    /// Covariance of (dx, dy, dyaw). Finite; meaningful when valid.
    pub covariance: Matrix3<f64>,
    /// Pearson correlation at `step` (0 when nothing could be scored).
    pub score: f64,
    /// Best coarse score minus the median coarse score.
    pub contrast: f64,
    /// Best distinct local maximum of the coarse scores away from the peak (−1 if none).
    pub second_score: f64,
    pub keypoints_used: u32,
    /// ROI samples of the previous scan / of them inside the current scan at `step`.
    pub samples: u32,
    pub samples_overlapping: u32,
    pub candidates_scored: u32,
    /// Whether the sub-grid quadratic refinement was kept.
    pub refined: bool,
    pub status: GridStatus,
}

impl GridResult {
    pub fn is_valid(&self) -> bool {
        self.status == GridStatus::Ok
    }

    /// The estimate for [`Odometry::integrate`]; the residual is `1 − score`.
    pub fn step_estimate(&self) -> StepEstimate {
        StepEstimate {
            from_stamp_ns: self.from_stamp_ns,
            to_stamp_ns: self.to_stamp_ns,
            step: self.step,
            covariance: self.covariance,
            points_used: self.keypoints_used,
            residual: 1.0 - self.score,
            method: ODOMETRY_GRID_SEARCH,
            valid: self.is_valid(),
        }
    }

    pub(super) fn failed(prev: &Scan, curr: &Scan, initial: Se2, status: GridStatus) -> Self {
        GridResult {
            from_stamp_ns: prev.stamp_ns,
            to_stamp_ns: curr.stamp_ns,
            step: initial,
            covariance: Matrix3::identity(),
            score: 0.0,
            contrast: 0.0,
            second_score: -1.0,
            keypoints_used: 0,
            samples: 0,
            samples_overlapping: 0,
            candidates_scored: 0,
            refined: false,
            status,
        }
    }
}
