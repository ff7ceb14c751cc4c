//! Which odometry the matcher runs, as data: the fused default, or one seed's method alone
//! for comparison. Each builds the one driver ([`FusedOdometry`]) over its registrations and
//! says which topics its frames are made of.

use crate::fused::{FusedConfig, FusedError, FusedOdometry};
use crate::grid_search::{GridOdometry, GridOdometryConfig};
use crate::icp_odometry::{IcpOdometry, MatcherConfig};
use crate::odometry::OdometryConfig;
use egoradar_types::Se2;

#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// Doppler and the tracker's turn predict, ICP and the grid search register.
    Fused(Box<FusedConfig>),
    /// Seed 000: ICP on the tracked static points.
    Icp(MatcherConfig),
    /// Seed 001: the ROI-correlation grid search on the range-azimuth maps.
    Grid(GridOdometryConfig),
}

impl Method {
    /// The driver, `mount` the radar's pose in `base_link` (`RadarConfig::mount`; ICP alone
    /// does not use it). Refuses bad settings by name.
    pub fn driver(&self, mount: Se2) -> Result<FusedOdometry, FusedError> {
        Ok(match self {
            Method::Fused(cfg) => FusedOdometry::new((**cfg).clone(), mount)?,
            Method::Icp(cfg) => FusedOdometry::single(Box::new(IcpOdometry::new(cfg.clone())?)),
            Method::Grid(cfg) => {
                FusedOdometry::single(Box::new(GridOdometry::new(cfg.clone(), mount)?))
            }
        })
    }

    pub fn odometry(&self) -> &OdometryConfig {
        match self {
            Method::Fused(cfg) => &cfg.odometry,
            Method::Icp(cfg) => &cfg.odometry,
            Method::Grid(cfg) => &cfg.odometry,
        }
    }

    /// Which of the topics tracks, detections, range-azimuth maps and keypoints its frames
    /// are made of.
    pub fn topics(&self) -> [bool; 4] {
        match self {
            Method::Fused(cfg) => [true, true, cfg.grid_search, cfg.grid_search],
            Method::Icp(_) => [true, false, false, false],
            Method::Grid(_) => [false, false, true, true],
        }
    }

    /// Whether the driver needs the radar's mount (the grid search and Doppler do).
    pub fn needs_mount(&self) -> bool {
        !matches!(self, Method::Icp(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_method_takes_the_topics_its_registrations_match() {
        let fused = Method::Fused(Box::default());
        assert_eq!(fused.topics(), [true; 4]);
        let no_grid = Method::Fused(Box::new(FusedConfig {
            grid_search: false,
            ..FusedConfig::default()
        }));
        assert_eq!(no_grid.topics(), [true, true, false, false]);
        assert_eq!(
            Method::Icp(MatcherConfig::default()).topics(),
            [true, false, false, false]
        );
        assert_eq!(
            Method::Grid(GridOdometryConfig::default()).topics(),
            [false, false, true, true]
        );
        assert!(!Method::Icp(MatcherConfig::default()).needs_mount());
        for m in [fused, no_grid, Method::Grid(GridOdometryConfig::default())] {
            assert!(m.needs_mount());
            assert!(m.driver(Se2::IDENTITY).is_ok());
        }
    }

    #[test]
    fn bad_settings_are_refused_when_the_driver_is_built() {
        let mut icp = MatcherConfig::default();
        icp.keyframe.max_frames = 0;
        assert!(Method::Icp(icp).driver(Se2::IDENTITY).is_err());
        let fused = FusedConfig {
            max_prior_disagreement_sigma: -1.0,
            ..FusedConfig::default()
        };
        assert!(Method::Fused(Box::new(fused))
            .driver(Se2::IDENTITY)
            .is_err());
    }
}
