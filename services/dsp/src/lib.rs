//! egoradar DSP: raw TDM-MIMO FMCW cubes to the range-azimuth spectrum P(R, θ) (seed 000),
//! the range-Doppler map and its OS-CFAR keypoints (seed 001), peak detections in
//! `base_link` and a loop-closure descriptor. Plain library code, no IPC: the `dsp` process wires a
//! [`Processor`] to topics.
//!
//! Chain (see [`Processor`]): per-chirp DC removal, window and range FFT; Doppler FFT over
//! the loops of each TX slot and virtual channel; TDM-MIMO phase compensation per Doppler
//! bin; spatial covariance over the chirp snapshots (Doppler domain), forward-backward and
//! spatially smoothed, diagonally loaded, and Capon / Bartlett over the azimuth grid (or the
//! zero-padded FFT beamformer); 2-D CFAR and peaks; descriptor.
//!
//! Sign conventions (those of `egoradar_capture::signal`): azimuth positive to the left
//! (REP 103), range rate negative when approaching (negative Doppler bins).

pub mod angle;
pub mod cfar;
pub mod config;
pub mod descriptor;
pub mod peaks;
pub mod processor;
pub mod reference;
pub mod tdm;
pub mod window;

pub use cfar::{Cfar1d, Cfar2d, Cfar2dParams, CfarCell, CfarKind, CfarParams, Edge};
pub use config::{
    AngleConfig, AngleMethod, AzimuthGridConfig, DescriptorConfig, DescriptorKind, DopplerConfig,
    DspConfig, GridKind, InputConfig, KeypointConfig, PeakConfig, RangeConfig, TdmConfig,
};
pub use processor::{AdcSample, DspHealth, FrameOutput, InputReport, Processor, StageTimes};
pub use window::Window;

/// A refused DSP configuration, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DspError {
    #[error("dsp configuration field `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
}

impl DspError {
    pub(crate) fn config(field: &'static str, reason: impl Into<String>) -> Self {
        DspError::Config {
            field,
            reason: reason.into(),
        }
    }
}
