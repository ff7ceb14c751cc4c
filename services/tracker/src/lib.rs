//! egoradar tracker: constant-velocity Kalman multi-target tracking in `base_link`, with
//! per-detection polar-to-Cartesian measurement noise, chi-square gating, nearest-neighbour
//! (seed 000) or global-nearest-neighbour association, M-of-N confirmation, deletion after
//! misses, and ghost suppression by Doppler consistency with a static world and by power.
//! Tracks are rotated by the platform's turn, given or estimated from the tracks.
//!
//! ```
//! use egoradar_tracker::{Tracker, TrackerConfig, EgoMotion};
//! use egoradar_types::msg::{Detection, TRACK_CONFIRMED};
//!
//! let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
//! let d = Detection { range_m: 5.0, x_m: 5.0, radial_velocity_mps: -0.3, ..Default::default() };
//! let ego = EgoMotion { vx_mps: 0.3, ..Default::default() };
//! for k in 0..3u64 {
//!     let tracks = tracker.update(k * 100_000_000, &[d], Some(ego)).unwrap();
//!     let confirmed = tracks.iter().filter(|t| t.state == TRACK_CONFIRMED).count();
//!     assert_eq!(confirmed, if k == 2 { 1 } else { 0 });
//! }
//! ```

pub mod assoc;
pub mod config;
pub mod doppler;
pub mod kalman;
pub mod noise;
pub mod tracker;
pub mod turn;

pub use config::{Association, DopplerConfig, TrackerConfig, TrackerConfigError};
pub use doppler::{
    estimate_sensor_velocity, fit_ego_velocity, DopplerVelocity, EgoVelocityFit, RadialObservation,
};
pub use noise::{detection_noise, DetectionNoise};
pub use tracker::{
    doppler_residual, in_field_of_view, measurement_covariance, EgoMotion, EstimatedTurn,
    FrameStats, Tracker, TrackerError,
};
pub use turn::{estimate_turn, TurnSearchConfig};
