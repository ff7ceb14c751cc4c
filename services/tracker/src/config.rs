//! Tracker configuration: a serde struct (unknown fields refused), defaults that suit the
//! wheelchair preset, derivation of the measurement noise from a radar configuration, and
//! validation that names the offending field.

use crate::turn::TurnSearchConfig;
use egoradar_types::RadarConfig;
use serde::{Deserialize, Serialize};

/// How detections are assigned to tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Association {
    /// Greedy nearest neighbour (seed 000): the closest gated pair first, then the next.
    NearestNeighbour,
    /// Global nearest neighbour: the assignment of least total Mahalanobis cost
    /// (Hungarian algorithm per cluster of interacting tracks).
    GlobalNearestNeighbour,
}

/// Ghost suppression by Doppler consistency with a static world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DopplerConfig {
    pub enabled: bool,
    /// Standard deviation of a measured radial velocity whose SNR is unknown or low
    /// (resolution-limited), m/s. With `snr_scaling` it shrinks with SNR down to
    /// `sigma_floor_mps`.
    pub sigma_mps: f64,
    /// Least radial-velocity sigma of a strong detection: platform acceleration and
    /// vibration within a frame, m/s.
    pub sigma_floor_mps: f64,
    /// Standard deviation of an ego velocity given by the caller (odometry, a frame old),
    /// projected on a line of sight, m/s. An ego velocity estimated from the frame's own
    /// Doppler carries its covariance instead.
    pub ego_sigma_mps: f64,
    /// A detection is inconsistent when |residual| exceeds this many combined sigmas.
    pub gate_sigmas: f64,
    /// Half the Doppler ambiguity interval (the radar's maximum unambiguous speed), m/s;
    /// residuals are wrapped into ±this. Zero disables wrapping.
    pub unambiguous_velocity_mps: f64,
    /// When no ego-velocity is given (start-up), estimate the sensor's velocity from the
    /// detections' Doppler (robust fit of v_r = −v·u over the frame) and test against it.
    pub estimate_ego_when_unknown: bool,
    /// That estimate is used only if at least this fraction of the detections agree with it.
    pub min_inlier_fraction: f64,
}

impl Default for DopplerConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_mps: 0.05,
            sigma_floor_mps: 0.005,
            ego_sigma_mps: 0.05,
            gate_sigmas: 4.0,
            unambiguous_velocity_mps: 0.0,
            estimate_ego_when_unknown: true,
            min_inlier_fraction: 0.5,
        }
    }
}

/// The whole tracker configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    pub association: Association,
    /// Chi-square gate on the squared Mahalanobis distance (2 dof: 9.21 is 99 %).
    pub gate_chi2: f64,
    /// Range standard deviation of one detection whose SNR is unknown or low: a uniform
    /// spread over one resolution cell, c/2B/√12, m.
    pub range_sigma_m: f64,
    /// Azimuth standard deviation at boresight of such a detection (beamwidth/√12), rad; it
    /// grows as 1/cos(azimuth).
    pub azimuth_sigma_rad: f64,
    /// Scale the range, azimuth and Doppler sigmas of each detection by its SNR as the
    /// Cramér–Rao bound, σ = cell·√6/(2π√SNR), between the floors below and the values
    /// above (see [`crate::noise`]).
    pub snr_scaling: bool,
    /// Least range sigma of a strong detection: peak-interpolation bias of the windowed
    /// range FFT and range migration within a frame, about a tenth of a cell, m.
    pub range_sigma_floor_m: f64,
    /// Least azimuth sigma of a strong detection: array phase calibration and angle-grid
    /// interpolation, about a hundredth of the beamwidth, rad.
    pub azimuth_sigma_floor_rad: f64,
    /// Floor on cos(azimuth) in that growth, so the edge of the field of view stays finite.
    pub azimuth_cos_floor: f64,
    /// Field of view: detections farther than this from boresight (|azimuth|, radar frame)
    /// are not used at all. Beyond ±60° the beam of a uniform row is more than twice as wide
    /// as at boresight, the angle estimate is pulled towards endfire by the edge of the scan
    /// (measured: 0.1–0.2 rad past 75°) and beamformer artefacts pile up at ±90°, rad.
    pub max_abs_azimuth_rad: f64,
    /// Floor on each Cartesian measurement sigma, m (keeps S invertible at zero range).
    pub min_position_sigma_m: f64,
    /// White-acceleration process noise (discrete white noise acceleration), m/s². Seen from
    /// the platform a static point moves with it, so this is the platform's acceleration:
    /// 0.3 m/s² RMS for a powered wheelchair driven steadily.
    pub accel_sigma_mps2: f64,
    /// Velocity sigma of a new track when no ego-velocity is known, m/s.
    pub initial_velocity_sigma_mps: f64,
    /// Velocity sigma of a new track initialised from the static-world prediction, m/s.
    pub initial_static_velocity_sigma_mps: f64,
    /// Confirmation: M hits ...
    pub confirm_hits: u32,
    /// ... in the last N frames.
    pub confirm_window: u32,
    /// A confirmed track is deleted after more than this many consecutive misses.
    pub max_misses: u32,
    /// Detections weaker than this may update tracks but never start one (ghosts are weak).
    pub min_birth_power_db: f64,
    /// Report confirmed tracks that missed this frame (state COASTING) as well.
    pub report_coasting: bool,
    /// Report tentative tracks as well (state TENTATIVE). Consumers filter by `state`; the
    /// ICP matcher uses them only to bootstrap its first step, before anything is confirmed.
    pub report_tentative: bool,
    /// A gap between frames longer than this resets all tracks, s.
    pub max_gap_s: f64,
    /// Weight of the newest detection in a track's power average.
    pub power_smoothing: f64,
    /// Update tracks with their detection's radial velocity as well (extended Kalman
    /// update): the Doppler measures the radial part of a track's velocity to mm/s, which
    /// positions alone give to cm/s.
    pub range_rate_update: bool,
    /// Sensor position in `base_link` (lines of sight start here), m.
    pub sensor_x_m: f64,
    pub sensor_y_m: f64,
    /// Rotate every track's position by the platform's yaw change (from the ego-motion) after
    /// the constant-velocity prediction. A static point seen from a turning platform moves on an
    /// arc, which a constant-velocity model in `base_link` follows only with a large process
    /// noise (a drone turning at 20 °/s sweeps a shelf 5 m away sideways by 1.7 m/s); rotated
    /// explicitly, a static point's velocity state is minus the platform's translation velocity
    /// in `base_link`, which stays constant through the turn.
    pub ego_rotation: bool,
    /// When no ego-motion is given (the tracker process runs before the matcher), estimate
    /// each frame's turn from the tracks themselves ([`crate::turn`]) and rotate by it.
    pub turn_search: TurnSearchConfig,
    pub doppler: DopplerConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            association: Association::NearestNeighbour,
            gate_chi2: 9.21,
            range_sigma_m: 0.0127,
            azimuth_sigma_rad: 0.048,
            snr_scaling: true,
            range_sigma_floor_m: 0.0044,
            azimuth_sigma_floor_rad: 0.0017,
            azimuth_cos_floor: 0.25,
            max_abs_azimuth_rad: std::f64::consts::FRAC_PI_3,
            min_position_sigma_m: 0.001,
            accel_sigma_mps2: 0.3,
            initial_velocity_sigma_mps: 2.0,
            initial_static_velocity_sigma_mps: 0.3,
            confirm_hits: 3,
            confirm_window: 5,
            max_misses: 3,
            min_birth_power_db: f64::NEG_INFINITY,
            report_coasting: false,
            report_tentative: true,
            max_gap_s: 1.0,
            power_smoothing: 0.3,
            range_rate_update: true,
            sensor_x_m: 0.0,
            sensor_y_m: 0.0,
            ego_rotation: true,
            turn_search: TurnSearchConfig::default(),
            doppler: DopplerConfig::default(),
        }
    }
}

/// A refused tracker configuration: the field and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tracker configuration field `{field}`: {reason}")]
pub struct TrackerConfigError {
    pub field: &'static str,
    pub reason: String,
}

/// `v` must be positive and finite; the error names `field`.
pub(crate) fn positive_finite(field: &'static str, v: f64) -> Result<(), TrackerConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(TrackerConfigError {
            field,
            reason: format!("must be positive and finite, got {v}"),
        })
    }
}

/// A quantisation-like spread: a value uniform over one resolution cell has σ = cell/√12.
const SIGMA_PER_RESOLUTION: f64 = 0.288_675_134_594_812_9;
/// Floors on the SNR-scaled sigmas, as fractions of the resolution cell (see the fields).
const RANGE_FLOOR_PER_CELL: f64 = 0.1;
const AZIMUTH_FLOOR_PER_CELL: f64 = 0.01;
const DOPPLER_FLOOR_PER_CELL: f64 = 0.03;

impl TrackerConfig {
    /// Defaults with the measurement noise and Doppler wrap derived from a radar.
    pub fn from_radar(radar: &RadarConfig) -> Self {
        let mut c = Self {
            range_sigma_m: radar.range_resolution_m() * SIGMA_PER_RESOLUTION,
            range_sigma_floor_m: radar.range_resolution_m() * RANGE_FLOOR_PER_CELL,
            sensor_x_m: radar.mount.x_m,
            sensor_y_m: radar.mount.y_m,
            ..Self::default()
        };
        if let Some(res) = azimuth_resolution_rad(radar) {
            c.azimuth_sigma_rad = res * SIGMA_PER_RESOLUTION;
            c.azimuth_sigma_floor_rad = res * AZIMUTH_FLOOR_PER_CELL;
        }
        c.doppler.unambiguous_velocity_mps = radar.max_velocity_mps();
        c.doppler.sigma_mps = (radar.velocity_resolution_mps() * SIGMA_PER_RESOLUTION).max(0.01);
        c.doppler.sigma_floor_mps = radar.velocity_resolution_mps() * DOPPLER_FLOOR_PER_CELL;
        c
    }

    /// Refuse values that would make the filter meaningless, naming the field.
    pub fn validate(&self) -> Result<(), TrackerConfigError> {
        let pos = positive_finite;
        pos("gate_chi2", self.gate_chi2)?;
        if self.gate_chi2 > 1e4 {
            // The assignment solver works in scaled integers; keep its sums far from overflow.
            return Err(TrackerConfigError {
                field: "gate_chi2",
                reason: format!("{} is not a gate (at most 1e4)", self.gate_chi2),
            });
        }
        pos("range_sigma_m", self.range_sigma_m)?;
        pos("azimuth_sigma_rad", self.azimuth_sigma_rad)?;
        pos("min_position_sigma_m", self.min_position_sigma_m)?;
        pos("accel_sigma_mps2", self.accel_sigma_mps2)?;
        pos(
            "initial_velocity_sigma_mps",
            self.initial_velocity_sigma_mps,
        )?;
        pos(
            "initial_static_velocity_sigma_mps",
            self.initial_static_velocity_sigma_mps,
        )?;
        pos("max_gap_s", self.max_gap_s)?;
        pos("max_abs_azimuth_rad", self.max_abs_azimuth_rad)?;
        pos("doppler.sigma_mps", self.doppler.sigma_mps)?;
        pos("range_sigma_floor_m", self.range_sigma_floor_m)?;
        pos("azimuth_sigma_floor_rad", self.azimuth_sigma_floor_rad)?;
        pos("doppler.sigma_floor_mps", self.doppler.sigma_floor_mps)?;
        pos("doppler.gate_sigmas", self.doppler.gate_sigmas)?;
        if !(0.0..=1.0).contains(&self.doppler.min_inlier_fraction) {
            return Err(TrackerConfigError {
                field: "doppler.min_inlier_fraction",
                reason: "must be in [0, 1]".into(),
            });
        }
        if !(self.azimuth_cos_floor > 0.0 && self.azimuth_cos_floor <= 1.0) {
            return Err(TrackerConfigError {
                field: "azimuth_cos_floor",
                reason: "must be in (0, 1]".into(),
            });
        }
        if !(self.doppler.ego_sigma_mps.is_finite() && self.doppler.ego_sigma_mps >= 0.0) {
            return Err(TrackerConfigError {
                field: "doppler.ego_sigma_mps",
                reason: "must be finite and not negative".into(),
            });
        }
        if !(self.doppler.unambiguous_velocity_mps.is_finite()
            && self.doppler.unambiguous_velocity_mps >= 0.0)
        {
            return Err(TrackerConfigError {
                field: "doppler.unambiguous_velocity_mps",
                reason: "must be finite and not negative (0 disables wrapping)".into(),
            });
        }
        self.turn_search.validate()?;
        if !(1..=32).contains(&self.confirm_window) {
            return Err(TrackerConfigError {
                field: "confirm_window",
                reason: "must be 1 to 32 frames".into(),
            });
        }
        if self.confirm_hits == 0 || self.confirm_hits > self.confirm_window {
            return Err(TrackerConfigError {
                field: "confirm_hits",
                reason: format!(
                    "must be 1 to confirm_window ({}), got {}",
                    self.confirm_window, self.confirm_hits
                ),
            });
        }
        if !(self.power_smoothing > 0.0 && self.power_smoothing <= 1.0) {
            return Err(TrackerConfigError {
                field: "power_smoothing",
                reason: "must be in (0, 1]".into(),
            });
        }
        if self.min_birth_power_db.is_nan() {
            return Err(TrackerConfigError {
                field: "min_birth_power_db",
                reason: "must not be NaN".into(),
            });
        }
        if !self.sensor_x_m.is_finite() || !self.sensor_y_m.is_finite() {
            return Err(TrackerConfigError {
                field: "sensor_x_m",
                reason: "sensor position must be finite".into(),
            });
        }
        Ok(())
    }
}

/// Rayleigh-like azimuth resolution λ / D of the virtual array at boresight, rad, where D
/// is the azimuth aperture plus one element spacing (an N-element array of pitch d spans Nd).
pub fn azimuth_resolution_rad(radar: &RadarConfig) -> Option<f64> {
    let va = radar.virtual_array();
    let mut ys: Vec<f64> = radar
        .azimuth_elements()
        .iter()
        .map(|&i| va[i].position.y_m)
        .collect();
    ys.sort_by(f64::total_cmp);
    ys.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    if ys.len() < 2 {
        return None;
    }
    let pitch = ys
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    let aperture = ys[ys.len() - 1] - ys[0] + pitch;
    let res = radar.wavelength_m() / aperture;
    (res.is_finite() && res > 0.0).then_some(res)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radar_derivation_is_physical() {
        let radar = RadarConfig::preset("wheelchair-79g").unwrap();
        let c = TrackerConfig::from_radar(&radar);
        c.validate().unwrap();
        // c / 2B = 4.4 cm, σ ≈ 1.3 cm.
        assert!(
            (c.range_sigma_m - 0.0127).abs() < 1e-3,
            "{}",
            c.range_sigma_m
        );
        let res = azimuth_resolution_rad(&radar).unwrap();
        assert!(res > 0.05 && res < 0.5, "{res}");
        assert!(c.doppler.unambiguous_velocity_mps > 1.0);
    }

    #[test]
    fn unknown_fields_and_bad_values_are_refused() {
        let err = toml::from_str::<TrackerConfig>("gate_chi3 = 9.0").unwrap_err();
        assert!(err.to_string().contains("gate_chi3"), "{err}");
        let c: TrackerConfig = toml::from_str(
            "association = \"global_nearest_neighbour\"\n[doppler]\nenabled = false",
        )
        .unwrap();
        assert_eq!(c.association, Association::GlobalNearestNeighbour);
        assert!(!c.doppler.enabled);
        let bad = TrackerConfig {
            confirm_hits: 6,
            ..TrackerConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "confirm_hits");
        let bad = TrackerConfig {
            gate_chi2: f64::NAN,
            ..TrackerConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "gate_chi2");
    }
}
