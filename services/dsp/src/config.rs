//! `DspConfig`: every knob of the chain, as data. Unknown fields are refused; every field
//! has a default that suits both presets (wheelchair 79 GHz, 12 azimuth elements; IWR1443,
//! 8 azimuth + 4 elevation elements).

use serde::{Deserialize, Serialize};

use crate::cfar::{Cfar2dParams, CfarKind, Edge};
use crate::window::Window;

/// The whole DSP chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DspConfig {
    pub range: RangeConfig,
    pub doppler: DopplerConfig,
    pub tdm: TdmConfig,
    pub angle: AngleConfig,
    /// CFAR keypoints of the range-Doppler map (seed 001).
    pub keypoints: KeypointConfig,
    /// Peaks of P(R, θ) (seed 000).
    pub peaks: PeakConfig,
    pub descriptor: DescriptorConfig,
    pub input: InputConfig,
}

/// Range FFT over the ADC samples of each chirp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RangeConfig {
    pub window: Window,
    /// FFT size (zero-padding); `None` means the number of ADC samples.
    pub fft_size: Option<usize>,
    /// Subtract each chirp's mean before the window: removes the ADC's DC offset, which the
    /// window would otherwise smear over the first range bins.
    pub remove_chirp_mean: bool,
    /// Subtract, per range bin and virtual channel, the mean over the chirp loops: removes
    /// returns that do not move relative to the radar (TX-RX leakage, the radome, parts of
    /// the platform). Off by default: on a moving platform the scene itself is never at zero
    /// Doppler, but a radar looking sideways sees static pillars there.
    pub static_clutter_removal: bool,
}

impl Default for RangeConfig {
    fn default() -> Self {
        Self {
            window: Window::Hann,
            fft_size: None,
            remove_chirp_mean: true,
            static_clutter_removal: false,
        }
    }
}

/// Doppler FFT over the loops of each TX slot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DopplerConfig {
    pub window: Window,
}

impl Default for DopplerConfig {
    fn default() -> Self {
        Self {
            window: Window::Hann,
        }
    }
}

/// TDM-MIMO motion compensation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TdmConfig {
    /// Rotate TX slot `m` by `-2π f_d m T_chirp` per Doppler bin (and, for keypoints and
    /// detections, by the residual of the refined Doppler).
    pub compensate: bool,
}

impl Default for TdmConfig {
    fn default() -> Self {
        Self { compensate: true }
    }
}

/// Angle estimator of P(R, θ).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleMethod {
    /// Capon / MVDR: `1 / (a^H R^-1 a)`.
    Capon,
    /// Delay-and-sum on the configured grid: `a^H R a / M²`.
    Bartlett,
    /// Zero-padded FFT over the azimuth row; the map's grid is the FFT's sin-uniform grid.
    Fft,
}

/// How the azimuth grid is spaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridKind {
    /// Uniform in angle.
    Angle,
    /// Uniform in sin(angle), as an FFT beamformer samples.
    Sine,
}

/// Azimuth grid of the map (Capon, Bartlett) and of the per-detection scans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AzimuthGridConfig {
    pub kind: GridKind,
    pub min_deg: f64,
    pub max_deg: f64,
    pub bins: usize,
}

impl Default for AzimuthGridConfig {
    fn default() -> Self {
        Self {
            kind: GridKind::Angle,
            min_deg: -90.0,
            max_deg: 90.0,
            bins: 181,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AngleConfig {
    pub method: AngleMethod,
    pub grid: AzimuthGridConfig,
    /// FFT beamformer size (zero-padded), `method = "fft"` only.
    pub fft_size: usize,
    /// Window over the azimuth row for the FFT beamformer.
    pub fft_window: Window,
    /// Capon diagonal loading, relative to the mean eigenvalue `tr(R) / M`: keeps the
    /// inverse well conditioned with few effective snapshots and makes the estimator robust
    /// to small steering errors.
    pub diagonal_loading: f64,
    /// Average `R` with `J R* J`: decorrelates coherent returns (needs a uniform row).
    pub forward_backward: bool,
    /// Spatial smoothing over this many overlapping sub-arrays (1 = none): decorrelates
    /// coherent returns of a static scene at the cost of `subarrays - 1` elements of aperture.
    pub smoothing_subarrays: usize,
}

impl Default for AngleConfig {
    fn default() -> Self {
        Self {
            method: AngleMethod::Capon,
            grid: AzimuthGridConfig::default(),
            fft_size: 64,
            fft_window: Window::None,
            diagonal_loading: 0.01,
            forward_backward: true,
            smoothing_subarrays: 2,
        }
    }
}

/// CFAR keypoints on the range-Doppler map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeypointConfig {
    /// Axis 0 = range, axis 1 = Doppler.
    pub cfar: Cfar2dParams,
    /// Keep only cells that are local maxima of their 3 x 3 neighbourhood (one keypoint per
    /// target instead of its whole CFAR blob).
    pub local_max: bool,
    pub max_count: usize,
    /// Closer ranges hold the TX-RX leakage and the DC residue.
    pub min_range_m: f64,
}

impl Default for KeypointConfig {
    fn default() -> Self {
        Self {
            cfar: Cfar2dParams {
                kind: CfarKind::Os,
                pfa: 1e-5,
                guard: [2, 2],
                train: [4, 4],
                os_rank: 0.75,
                edge: [Edge::Shrink, Edge::Wrap],
            },
            local_max: true,
            max_count: 256,
            min_range_m: 0.25,
        }
    }
}

/// Peaks of P(R, θ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeakConfig {
    /// Axis 0 = range, axis 1 = azimuth.
    pub cfar: Cfar2dParams,
    /// Minimum distance between two peaks, bins (range, azimuth); the stronger one wins.
    pub min_separation: [usize; 2],
    pub max_count: usize,
    pub min_range_m: f64,
}

impl Default for PeakConfig {
    fn default() -> Self {
        Self {
            cfar: Cfar2dParams {
                kind: CfarKind::Ca,
                pfa: 1e-4,
                guard: [2, 3],
                train: [6, 6],
                os_rank: 0.75,
                edge: [Edge::Shrink, Edge::Shrink],
            },
            min_separation: [2, 3],
            max_count: 128,
            min_range_m: 0.25,
        }
    }
}

/// Loop-closure descriptor kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DescriptorKind {
    /// Per range ring, the strongest return over azimuth (dB above the frame's floor).
    RangeMax,
    /// Per range ring, the mean power over azimuth (dB above the frame's floor).
    RangeMean,
    /// Per range ring, the fraction of cells more than 10 dB above the floor.
    RangeOccupancy,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DescriptorConfig {
    pub kind: DescriptorKind,
    pub size: usize,
}

impl Default for DescriptorConfig {
    fn default() -> Self {
        Self {
            kind: DescriptorKind::RangeMax,
            size: 32,
        }
    }
}

/// Input checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    /// Saturated samples always set `FLAG_SATURATED`; above this fraction the frame is also
    /// `FLAG_INVALID` (clipping spreads energy over every bin).
    pub max_saturated_fraction: f64,
    /// Non-finite samples are zeroed and set `FLAG_NON_FINITE`; above this fraction the
    /// frame is also `FLAG_INVALID`.
    pub max_non_finite_fraction: f64,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            max_saturated_fraction: 0.01,
            max_non_finite_fraction: 0.001,
        }
    }
}
