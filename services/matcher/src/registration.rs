//! The registration interface: what the odometry driver ([`crate::fused`]) asks of a
//! matcher. ICP on the tracked static points ([`IcpOdometry`], seed 000) and the grid search
//! on the range-azimuth maps ([`GridOdometry`], seed 001) implement it. Each measures the
//! platform's step from the last frame to this one from its own view of the scene, against
//! its own keyframe, started from the step the driver predicts, and integrates its own
//! odometry (which is what a seed's method publishes on its own).
//!
//! A step has two halves so the driver can take the cheap one on the pose's latency path
//! and leave the search for after the pose is out: [`Registration::stage`] loads the frame,
//! [`Registration::register`] matches it.

use crate::fused::FusedError;
use crate::grid_search::GridOdometry;
use crate::icp_odometry::{IcpOdometry, MeasuredTurn};
use crate::odometry::{Odometry, OdometryOutput};
use egoradar_types::msg::{Detection, RangeAzimuthHeader, Track};
use egoradar_types::Se2;

/// One radar frame's inputs, whatever measures the step from them: the tracker's tracks and
/// turn (ICP), the detections (their Doppler gives the ego-velocity), the range-azimuth map
/// and keypoints (the grid search; `map` is `None` when the frame has none).
#[derive(Debug, Clone, Copy)]
pub struct RadarFrame<'a> {
    pub stamp_ns: u64,
    pub tracks: &'a [Track],
    pub turn: Option<MeasuredTurn>,
    pub detections: &'a [Detection],
    pub map: Option<(&'a RangeAzimuthHeader, &'a [f32])>,
    pub keypoints: &'a [Detection],
}

/// What a registration's step already has fused in, so the driver does not count it twice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Takes {
    /// The tracker's turn.
    pub turn: bool,
    /// The Doppler ego-velocity.
    pub doppler: bool,
}

pub trait Registration: Send {
    /// Its name in logs and counters.
    fn name(&self) -> &'static str;
    /// What its steps have fused in.
    fn takes(&self) -> Takes;
    /// Load what it matches from `frame`, the cheap half of a step. `Ok(false)`: the frame
    /// has nothing for it. An error refuses the frame and leaves the state as it was.
    fn stage(&mut self, frame: &RadarFrame) -> Result<bool, FusedError>;
    /// Match the staged frame against the last, the search started from `start` (the
    /// platform step since the last frame; `None`: its own constant-velocity prediction),
    /// through its keyframe into its own odometry. `None`: its first frame, or nothing staged.
    fn register(&mut self, start: Option<Se2>) -> Result<Option<OdometryOutput>, FusedError>;
    /// Its own integrated odometry.
    fn odometry(&self) -> &Odometry;
    /// Its counters (keyframes taken, ...).
    fn counters(&self) -> Vec<(&'static str, u64)>;
}

impl Registration for IcpOdometry {
    fn name(&self) -> &'static str {
        "icp"
    }
    fn takes(&self) -> Takes {
        Takes {
            turn: self.config().tracker_turn.enabled,
            doppler: false,
        }
    }
    fn stage(&mut self, frame: &RadarFrame) -> Result<bool, FusedError> {
        self.stage_tracks(frame.stamp_ns, frame.tracks, frame.turn);
        Ok(true)
    }
    fn register(&mut self, start: Option<Se2>) -> Result<Option<OdometryOutput>, FusedError> {
        Ok(self.match_staged(start)?.map(|o| o.odometry))
    }
    fn odometry(&self) -> &Odometry {
        IcpOdometry::odometry(self)
    }
    fn counters(&self) -> Vec<(&'static str, u64)> {
        vec![("keyframes", self.keyframes())]
    }
}

impl Registration for GridOdometry {
    fn name(&self) -> &'static str {
        "grid"
    }
    fn takes(&self) -> Takes {
        Takes {
            turn: false,
            doppler: self.config().doppler.enabled,
        }
    }
    fn stage(&mut self, frame: &RadarFrame) -> Result<bool, FusedError> {
        let Some((header, power)) = frame.map else {
            return Ok(false);
        };
        GridOdometry::stage(self, header, power, frame.keypoints)?;
        Ok(true)
    }
    fn register(&mut self, start: Option<Se2>) -> Result<Option<OdometryOutput>, FusedError> {
        Ok(self.match_staged(start)?.map(|o| o.odometry))
    }
    fn odometry(&self) -> &Odometry {
        GridOdometry::odometry(self)
    }
    fn counters(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("keyframes", self.keyframes()),
            ("doppler_fused", self.doppler_fused()),
        ]
    }
}
