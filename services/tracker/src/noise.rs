//! Per-detection measurement noise. A peak's range, azimuth and radial velocity are
//! frequency estimates (range, spatial and Doppler FFT axes), and their spread shrinks with
//! the signal-to-noise ratio as the Cramér–Rao bound of a single tone in white noise:
//!
//! σ = cell · √6 / (2π · √SNR)      (equivalently cell / (k·√(2·SNR)), k = π/√3)
//!
//! where `cell` is the resolution of that axis (c/2B, λ/D, λ/2T_frame) and SNR the peak's
//! power over the noise it was detected against (`Detection::snr_db`, linear here). The bound
//! is clamped between a floor (what a strong return still shows: peak-interpolation bias,
//! range migration within a frame, array calibration) and the resolution-limited σ = cell/√12
//! of a detection whose SNR is unknown or too low for the bound to mean anything. A
//! beamformer sidelobe or a Capon loading-floor peak is weak, so it gets a wide covariance
//! and a wide Doppler gate instead of pulling tracks and the matcher as much as a pillar.

use crate::config::TrackerConfig;
use egoradar_types::msg::Detection;

/// √12 · √6 / (2π): the Cramér–Rao σ at SNR = 1 relative to the σ = cell/√12 of a uniform
/// spread over one resolution cell.
pub const CRB_OVER_UNIFORM: f64 = 1.350_474_474_235_659_1;

/// Standard deviations of one detection's measured quantities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectionNoise {
    pub range_m: f64,
    /// At boresight; the covariance widens it off boresight.
    pub azimuth_rad: f64,
    pub radial_velocity_mps: f64,
}

/// Factor (≤ 1) that the SNR scales the resolution-limited σ by: the Cramér–Rao ratio
/// `CRB_OVER_UNIFORM / √SNR`, at most 1. An unknown SNR (NaN or −∞) gives 1; +∞ (a DSP that
/// saw no noise) gives 0, and the floor decides.
pub fn snr_factor(snr_db: f32) -> f64 {
    let snr_db = snr_db as f64;
    if snr_db.is_nan() || snr_db == f64::NEG_INFINITY {
        return 1.0;
    }
    if snr_db == f64::INFINITY {
        return 0.0;
    }
    let snr = 10f64.powf(snr_db / 10.0);
    (CRB_OVER_UNIFORM / snr.sqrt()).min(1.0)
}

/// σ = clamp(cap · factor, floor, cap) (the floor never exceeds the cap).
fn scaled(cap: f64, floor: f64, factor: f64) -> f64 {
    (cap * factor).max(floor.min(cap))
}

/// The sigmas of detection `d` under `cfg`: resolution-limited (`range_sigma_m`,
/// `azimuth_sigma_rad`, `doppler.sigma_mps`), or scaled by its SNR when `snr_scaling` is on.
pub fn detection_noise(cfg: &TrackerConfig, d: &Detection) -> DetectionNoise {
    if !cfg.snr_scaling {
        return DetectionNoise {
            range_m: cfg.range_sigma_m,
            azimuth_rad: cfg.azimuth_sigma_rad,
            radial_velocity_mps: cfg.doppler.sigma_mps,
        };
    }
    let f = snr_factor(d.snr_db);
    DetectionNoise {
        range_m: scaled(cfg.range_sigma_m, cfg.range_sigma_floor_m, f),
        azimuth_rad: scaled(cfg.azimuth_sigma_rad, cfg.azimuth_sigma_floor_rad, f),
        radial_velocity_mps: scaled(cfg.doppler.sigma_mps, cfg.doppler.sigma_floor_mps, f),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_snr(snr_db: f32) -> Detection {
        Detection {
            range_m: 5.0,
            x_m: 5.0,
            snr_db,
            ..Default::default()
        }
    }

    #[test]
    fn constant_matches_the_cramer_rao_bound() {
        let direct = 12f64.sqrt() * 6f64.sqrt() / (2.0 * std::f64::consts::PI);
        assert!((CRB_OVER_UNIFORM - direct).abs() < 1e-15);
        // cell/(k √(2 SNR)) with k = π/√3 is the same bound.
        let cell: f64 = 0.1667;
        let snr: f64 = 1000.0;
        let k = std::f64::consts::PI / 3f64.sqrt();
        let a = cell / 12f64.sqrt() * CRB_OVER_UNIFORM / snr.sqrt();
        let b = cell / (k * (2.0 * snr).sqrt());
        assert!((a - b).abs() < 1e-12, "{a} {b}");
    }

    #[test]
    fn sigma_shrinks_as_one_over_root_snr_between_floor_and_cap() {
        let cfg = TrackerConfig {
            range_sigma_floor_m: 0.0,
            azimuth_sigma_floor_rad: 0.0,
            ..TrackerConfig::default()
        };
        let s20 = detection_noise(&cfg, &at_snr(20.0));
        let s40 = detection_noise(&cfg, &at_snr(40.0));
        // 20 dB more SNR: 10x smaller sigma.
        assert!((s20.azimuth_rad / s40.azimuth_rad - 10.0).abs() < 1e-9);
        assert!((s20.range_m / s40.range_m - 10.0).abs() < 1e-9);
        assert!((s20.azimuth_rad - cfg.azimuth_sigma_rad * CRB_OVER_UNIFORM / 10.0).abs() < 1e-12);
        // Weak or unknown SNR: the resolution-limited value, never more.
        for snr in [0.0, -10.0, f32::NAN, f32::NEG_INFINITY] {
            let s = detection_noise(&cfg, &at_snr(snr));
            assert_eq!(s.azimuth_rad, cfg.azimuth_sigma_rad, "{snr}");
            assert_eq!(s.range_m, cfg.range_sigma_m, "{snr}");
            assert_eq!(s.radial_velocity_mps, cfg.doppler.sigma_mps, "{snr}");
        }
        // Very strong: the floor.
        let cfg = TrackerConfig::default();
        let s = detection_noise(&cfg, &at_snr(f32::INFINITY));
        assert_eq!(s.azimuth_rad, cfg.azimuth_sigma_floor_rad);
        assert_eq!(s.range_m, cfg.range_sigma_floor_m);
        assert_eq!(s.radial_velocity_mps, cfg.doppler.sigma_floor_mps);
        // Off: the fixed values whatever the SNR.
        let off = TrackerConfig {
            snr_scaling: false,
            ..TrackerConfig::default()
        };
        assert_eq!(
            detection_noise(&off, &at_snr(40.0)).azimuth_rad,
            off.azimuth_sigma_rad
        );
    }
}
