//! egoradar matcher: frame-to-frame odometry from radar point sets.
//!
//! - [`icp`]: point-to-point ICP as seed 000 steps 1–7 (k-d tree, SVD with the reflection case,
//!   maximum correspondence distance, trimming and Huber/Cauchy weighting, known
//!   correspondences from track ids, covariance, degeneracy checks);
//! - [`odometry`]: the platform step as the inverse of the static points' motion, SE(2)
//!   integration with covariance, constant-velocity fallback for invalid steps;
//! - [`icp_odometry`]: the per-frame driver the matcher process wires to its topics;
//! - [`grid_search`]: seed 001's ROI-correlation grid search and its per-frame driver,
//!   feeding the same [`odometry::Odometry`] integrator;
//! - [`keyframe`]: the relative-pose filter both drivers use to match against a keyframe;
//! - [`doppler`]: the ego-velocity from the detections' radial velocities (REVE), and its
//!   fusion into a step;
//! - [`method`]: the fused default or a seed's method, as data: the driver it builds, the
//!   topics it takes;
//! - [`registration`]: the interface ICP and the grid search implement for the driver;
//! - [`fused`]: the one odometry driver, and the default recipe: Doppler and the tracker's turn
//!   predict, ICP and the grid search register from the prediction, what agrees is fused and
//!   integrated (or one registration alone, a seed's method).

pub mod doppler;
pub mod fused;
pub mod grid_search;
pub mod icp;
pub mod icp_odometry;
pub mod keyframe;
pub mod method;
pub mod odometry;
pub mod registration;

pub use doppler::{doppler_velocity, DopplerConfig, RadarVelocity};
pub use fused::{FusedConfig, FusedCounts, FusedError, FusedOdometry, FusedOutput, StepSources};
pub use grid_search::{
    match_scans, GridMatchOutput, GridMatcher, GridOdometry, GridOdometryConfig, GridResult,
    GridSearchConfig, GridStatus, Scan, ScanGeometry,
};
pub use icp::{IcpConfig, IcpResult, IcpStatus, NeighbourSearch, Point, RobustKernel};
pub use icp_odometry::{
    Correspondence, IcpOdometry, MatchOutput, MatcherConfig, MatcherError, MeasuredTurn,
    TrackerTurnConfig,
};
pub use keyframe::KeyframeConfig;
pub use method::Method;
pub use odometry::{
    Continuation, Odometry, OdometryConfig, OdometryOutput, PoseCheckpoint, StepEstimate, Twist,
};
pub use registration::{RadarFrame, Registration, Takes};
