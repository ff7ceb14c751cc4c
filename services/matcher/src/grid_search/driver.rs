//! Frame-to-frame driver: keyframes, Doppler fusion, odometry integration.

use super::config::{GridConfigError, GridSearchConfig};
use super::result::GridResult;
use super::scan::{Scan, ScanError};
use super::search::GridMatcher;
use crate::doppler::{doppler_velocity, fuse_doppler, DopplerConfig, RadarVelocity};
use crate::keyframe::{KeyframeChain, KeyframeConfig, KeyframeMeasurement};
use crate::odometry::{Odometry, OdometryConfig, OdometryOutput, Twist};
use egoradar_types::msg::{Detection, RangeAzimuthHeader};
use egoradar_types::Se2;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridOdometryConfig {
    pub grid: GridSearchConfig,
    pub odometry: OdometryConfig,
    /// Centre the search on the constant-velocity prediction instead of the identity.
    pub constant_velocity_prior: bool,
    /// Fuse the ego-velocity measured by the keypoints' Doppler into each step.
    pub doppler: DopplerConfig,
    /// Match each frame against a keyframe too ([`crate::keyframe`]), with the fine grid
    /// only, around the pose the frame-to-frame steps predict. Fields left out take
    /// [`grid_keyframe_default`]'s values, not ICP's.
    #[serde(deserialize_with = "grid_keyframe")]
    pub keyframe: KeyframeConfig,
}

/// A `[keyframe]` table onto [`grid_keyframe_default`].
fn grid_keyframe<'de, D: serde::Deserializer<'de>>(d: D) -> Result<KeyframeConfig, D::Error> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Given {
        enabled: Option<bool>,
        max_frames: Option<u32>,
        min_shared_fraction: Option<f64>,
        max_disagreement_sigma: Option<f64>,
        max_rotation_deg: Option<f64>,
    }
    let g = Given::deserialize(d)?;
    let mut k = grid_keyframe_default();
    k.enabled = g.enabled.unwrap_or(k.enabled);
    k.max_frames = g.max_frames.unwrap_or(k.max_frames);
    k.min_shared_fraction = g.min_shared_fraction.unwrap_or(k.min_shared_fraction);
    k.max_disagreement_sigma = g.max_disagreement_sigma.unwrap_or(k.max_disagreement_sigma);
    k.max_rotation_deg = g.max_rotation_deg.unwrap_or(k.max_rotation_deg);
    Ok(k)
}

/// The grid search's keyframe defaults: the scene a radar map shows changes faster than
/// the set of tracked pillars, so keyframes are replaced sooner than ICP's, and once the
/// pose has turned 4° from them. Matched across a wider turn, the keyframe's overlap lies at the edge of
/// the field of view and the turns came out short (×0.989 on warehouse flight 2, against
/// ×0.995 frame to frame), which cost more than the keyframes saved on the straights; with
/// the limit they keep both (README, "Where the yaw error comes from";
/// `examples/odometry_turns.rs` measures it).
pub fn grid_keyframe_default() -> KeyframeConfig {
    KeyframeConfig {
        enabled: true,
        max_frames: 20,
        min_shared_fraction: 0.7,
        max_disagreement_sigma: 5.0,
        max_rotation_deg: 4.0,
    }
}

impl Default for GridOdometryConfig {
    fn default() -> Self {
        Self {
            grid: GridSearchConfig::default(),
            odometry: OdometryConfig::default(),
            constant_velocity_prior: true,
            doppler: DopplerConfig::default(),
            keyframe: grid_keyframe_default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error(transparent)]
    Config(#[from] GridConfigError),
    #[error("odometry configuration field `{0}`: {1}")]
    Odometry(&'static str, String),
    #[error("keyframe configuration field `{0}`: {1}")]
    Keyframe(&'static str, String),
    #[error("configuration field `{0}`: {1}")]
    Doppler(&'static str, String),
    #[error(transparent)]
    Scan(#[from] ScanError),
    #[error("frame time went backwards: {now_ns} ns after {last_ns} ns")]
    TimeWentBackwards { last_ns: u64, now_ns: u64 },
}

/// One step's result: what to publish, and the search's own result for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridMatchOutput {
    pub odometry: OdometryOutput,
    pub grid: GridResult,
}

/// The grid-search matcher's state between frames. A frame whose map is refused (malformed,
/// flagged invalid) returns an error and leaves the state untouched, so the next good frame
/// is matched against the last good one over the longer interval.
#[derive(Debug, Clone)]
pub struct GridOdometry {
    cfg: GridOdometryConfig,
    matcher: GridMatcher,
    odo: Odometry,
    mount: Se2,
    prev: Option<Scan>,
    spare: Option<Scan>,
    prev_keypoints: Vec<Detection>,
    /// A frame loaded by [`GridOdometry::stage`], not yet matched, and its keypoints.
    staged: Option<Scan>,
    staged_keypoints: Vec<Detection>,
    /// Doppler velocity of the previous frame (radar frame), when it had one.
    prev_velocity: Option<RadarVelocity>,
    doppler_fused: u64,
    keyframes: KeyframeChain<GridKeyframe>,
}

/// A scan later frames are matched against, and its keypoints.
#[derive(Debug, Clone)]
struct GridKeyframe {
    scan: Scan,
    keypoints: Vec<Detection>,
}

impl GridOdometry {
    /// `mount`: the radar's pose in `base_link` (`RadarConfig::mount`).
    pub fn new(cfg: GridOdometryConfig, mount: Se2) -> Result<Self, GridError> {
        cfg.odometry
            .validate()
            .map_err(|(f, r)| GridError::Odometry(f, r))?;
        cfg.keyframe
            .validate()
            .map_err(|(f, r)| GridError::Keyframe(f, r))?;
        cfg.doppler
            .validate()
            .map_err(|(f, r)| GridError::Doppler(f, r))?;
        if !(mount.x.is_finite() && mount.y.is_finite() && mount.yaw.is_finite()) {
            return Err(ScanError::Geometry {
                field: "mount",
                reason: "must be finite".into(),
            }
            .into());
        }
        let matcher = GridMatcher::new(cfg.grid.clone())?;
        let odo = Odometry::new(cfg.odometry.clone());
        Ok(Self {
            cfg,
            matcher,
            odo,
            mount,
            prev: None,
            spare: None,
            prev_keypoints: Vec::new(),
            staged: None,
            staged_keypoints: Vec::new(),
            prev_velocity: None,
            doppler_fused: 0,
            keyframes: KeyframeChain::default(),
        })
    }

    pub fn config(&self) -> &GridOdometryConfig {
        &self.cfg
    }
    pub fn odometry(&self) -> &Odometry {
        &self.odo
    }
    pub fn twist(&self) -> Option<Twist> {
        self.odo.twist()
    }
    /// Steps that had the Doppler velocity fused in.
    pub fn doppler_fused(&self) -> u64 {
        self.doppler_fused
    }
    /// Keyframes taken so far.
    pub fn keyframes(&self) -> u64 {
        self.keyframes.taken()
    }

    /// One frame: its range-azimuth map and keypoints. `None` for the first frame.
    pub fn process(
        &mut self,
        header: &RangeAzimuthHeader,
        power: &[f32],
        keypoints: &[Detection],
    ) -> Result<Option<GridMatchOutput>, GridError> {
        self.process_from(header, power, keypoints, None)
    }

    /// [`Self::process`], the search centred on `prior` (the platform step from the last
    /// frame, e.g. a measured motion) instead of the constant-velocity prediction.
    pub fn process_from(
        &mut self,
        header: &RangeAzimuthHeader,
        power: &[f32],
        keypoints: &[Detection],
        prior: Option<Se2>,
    ) -> Result<Option<GridMatchOutput>, GridError> {
        self.stage(header, power, keypoints)?;
        self.match_staged(prior)
    }

    /// Load a frame (its map into a scan buffer, its keypoints) for [`Self::match_staged`]:
    /// the cheap half of [`Self::process_from`], so that a caller can match it later, e.g.
    /// after it has published what it did not need the match for. A frame staged and not
    /// matched is replaced by the next one staged.
    pub fn stage(
        &mut self,
        header: &RangeAzimuthHeader,
        power: &[f32],
        keypoints: &[Detection],
    ) -> Result<(), GridError> {
        let stamp = header.stream.stamp_ns;
        if let Some(prev) = &self.prev {
            if stamp < prev.stamp_ns {
                return Err(GridError::TimeWentBackwards {
                    last_ns: prev.stamp_ns,
                    now_ns: stamp,
                });
            }
        }
        // Load into the spare scan: steady state reuses its buffers.
        let spare = self.staged.take().or_else(|| self.spare.take());
        let curr = match spare {
            Some(mut s) => match s.load_message(header, power, self.mount, &self.cfg.grid) {
                Ok(()) => s,
                Err(e) => {
                    self.spare = Some(s);
                    return Err(e.into());
                }
            },
            None => Scan::from_message(header, power, self.mount, &self.cfg.grid)?,
        };
        self.staged = Some(curr);
        self.staged_keypoints.clear();
        self.staged_keypoints.extend_from_slice(keypoints);
        Ok(())
    }

    /// Match the staged frame against the last one (see [`Self::process_from`]); `None` for
    /// the first frame or when nothing is staged.
    pub fn match_staged(
        &mut self,
        prior: Option<Se2>,
    ) -> Result<Option<GridMatchOutput>, GridError> {
        let Some(curr) = self.staged.take() else {
            return Ok(None);
        };
        let keypoints = std::mem::take(&mut self.staged_keypoints);
        let velocity = if self.cfg.doppler.enabled {
            doppler_velocity(&keypoints, &self.cfg.doppler)
        } else {
            None
        };
        let Some(prev) = self.prev.take() else {
            self.prev = Some(curr);
            self.prev_keypoints.clear();
            self.prev_keypoints.extend_from_slice(&keypoints);
            self.prev_velocity = velocity;
            self.staged_keypoints = keypoints;
            return Ok(None);
        };
        let dt = (curr.stamp_ns - prev.stamp_ns) as f64 * 1e-9;
        let initial = match prior {
            Some(p) => p,
            None if self.cfg.constant_velocity_prior => self.odo.predict_step(dt),
            None => Se2::IDENTITY,
        };
        let mut grid = self
            .matcher
            .match_scans(&prev, &self.prev_keypoints, &curr, initial);
        if let (Some(pv), Some(cv)) = (&self.prev_velocity, &velocity) {
            if grid.is_valid()
                && fuse_doppler(
                    &mut grid.step,
                    &mut grid.covariance,
                    &self.mount,
                    pv,
                    cv,
                    dt,
                    &self.cfg.doppler,
                )
            {
                self.doppler_fused += 1;
            }
        }
        if !grid.is_valid() {
            tracing::debug!(status = ?grid.status, score = grid.score, keypoints = grid.keypoints_used, "grid-search step invalid, constant-velocity fallback");
        }
        let mut estimate = grid.step_estimate();
        if !grid.is_valid() {
            self.keyframes.reset();
        } else if self.cfg.keyframe.enabled {
            estimate.step = self.keyframe_step(&curr, &keypoints, grid.step, &grid.covariance);
        }
        let odometry = self.odo.integrate(&estimate);
        self.spare = Some(prev);
        self.prev = Some(curr);
        self.prev_keypoints.clear();
        self.prev_keypoints.extend_from_slice(&keypoints);
        self.prev_velocity = velocity;
        self.staged_keypoints = keypoints;
        Ok(Some(GridMatchOutput { odometry, grid }))
    }

    /// The step to `curr`: the frame-to-frame `step` (covariance `cov`) fused with the fine
    /// match of `curr` against the keyframe, predicted by the steps since it. Replaces the
    /// keyframe when it is too old, too little of it is still in view, or its match failed
    /// or disagreed.
    fn keyframe_step(
        &mut self,
        curr: &Scan,
        keypoints: &[Detection],
        step: Se2,
        cov: &Matrix3<f64>,
    ) -> Se2 {
        let matcher = &mut self.matcher;
        let measure = |kf: &GridKeyframe, predicted: Se2| {
            let m = matcher.refine_scans(&kf.scan, &kf.keypoints, curr, predicted);
            m.is_valid().then(|| KeyframeMeasurement {
                rel: m.step,
                cov: m.covariance,
                shared_fraction: m.samples_overlapping as f64 / m.samples.max(1) as f64,
            })
        };
        let load = |old: Option<GridKeyframe>| match old {
            Some(mut kf) => {
                kf.scan.clone_from(curr);
                kf.keypoints.clear();
                kf.keypoints.extend_from_slice(keypoints);
                kf
            }
            None => GridKeyframe {
                scan: curr.clone(),
                keypoints: keypoints.to_vec(),
            },
        };
        self.keyframes
            .step(&self.cfg.keyframe, step, cov, measure, load)
    }
}
