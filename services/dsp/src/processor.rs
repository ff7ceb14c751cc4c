//! The per-frame chain behind one struct: FFTs planned once, every buffer owned, nothing
//! allocated per frame once the first frame has run.

use std::sync::Arc;

use egoradar_types::config::{AdcFormat, RadarConfig, SPEED_OF_LIGHT};
use egoradar_types::msg::{
    ComplexI16, CubeHeader, Detection, RangeAzimuthHeader, RangeDopplerHeader, StreamHeader,
    FLAG_INVALID, FLAG_LOST_SAMPLES, FLAG_NON_FINITE, FLAG_SATURATED, SAMPLE_FORMAT_COMPLEX,
    SAMPLE_FORMAT_REAL,
};
use num_complex::{Complex32, Complex64};
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};

use crate::angle::{
    hermitian_inverse, prepare_covariance, AzimuthAxis, AzimuthRow, CoarraySpectrum,
    ElevationPairs, FftBeamformer, SteeringTable,
};
use crate::cfar::Cfar2d;
use crate::config::{AngleMethod, DspConfig};
use crate::peaks::{is_local_max, parabolic_offset, select_peaks, Peak};
use crate::tdm::{fftshift_rows, signed_bin, TdmCompensation};
use crate::DspError;

/// One ADC sample of a cube: int16 I/Q from the radar, or floats from a file or a test.
pub trait AdcSample: Copy + Send + Sync {
    /// (re, im); may be non-finite for float samples.
    fn parts(self) -> (f32, f32);
    /// Whether a rail sits at ADC full scale (`full_scale` = 2^(bits−1) counts).
    fn saturated(self, full_scale: f32) -> bool {
        let (re, im) = self.parts();
        re >= full_scale - 1.0 || re <= -full_scale || im >= full_scale - 1.0 || im <= -full_scale
    }
}

impl AdcSample for ComplexI16 {
    #[inline]
    fn parts(self) -> (f32, f32) {
        (self.re as f32, self.im as f32)
    }
}

impl AdcSample for Complex32 {
    #[inline]
    fn parts(self) -> (f32, f32) {
        (self.re, self.im)
    }
}

/// What the input checks found in one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputReport {
    /// The cube's shape, format or configuration disagreed with the radar configuration.
    pub shape_mismatch: bool,
    pub all_zero: bool,
    pub saturated_samples: u64,
    /// NaN or infinite samples (zeroed before processing).
    pub non_finite_samples: u64,
    /// As the cube header reported (zero-filled by the source).
    pub lost_samples: u64,
}

/// Health counters since the processor was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DspHealth {
    pub frames: u64,
    pub invalid_frames: u64,
    pub shape_mismatch_frames: u64,
    pub all_zero_frames: u64,
    pub saturated_frames: u64,
    pub saturated_samples: u64,
    pub non_finite_frames: u64,
    pub non_finite_samples: u64,
    pub lost_sample_frames: u64,
    /// Capon covariances that were not positive definite (Bartlett used instead).
    pub singular_covariances: u64,
    pub keypoints_capped_frames: u64,
    pub detections_capped_frames: u64,
}

impl DspHealth {
    /// `(name, value)` pairs for a health report.
    pub fn counters(&self) -> [(&'static str, u64); 12] {
        [
            ("dsp.frames", self.frames),
            ("dsp.invalid_frames", self.invalid_frames),
            ("dsp.shape_mismatch", self.shape_mismatch_frames),
            ("dsp.all_zero", self.all_zero_frames),
            ("dsp.saturated_frames", self.saturated_frames),
            ("dsp.saturated_samples", self.saturated_samples),
            ("dsp.non_finite_frames", self.non_finite_frames),
            ("dsp.non_finite_samples", self.non_finite_samples),
            ("dsp.lost_sample_frames", self.lost_sample_frames),
            ("dsp.singular_covariance", self.singular_covariances),
            ("dsp.keypoints_capped", self.keypoints_capped_frames),
            ("dsp.detections_capped", self.detections_capped_frames),
        ]
    }
}

/// Wall time of each stage of the last frame, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageTimes {
    pub range_fft: u64,
    pub doppler_angle: u64,
    pub keypoints: u64,
    pub peaks: u64,
    pub descriptor: u64,
}

/// The products of one frame. Borrowed from the processor until the next frame.
#[derive(Debug, Clone, Default)]
pub struct FrameOutput {
    /// The cube's stream header with the `FLAG_*` bits of this frame's checks added.
    pub stream: StreamHeader,
    pub input: InputReport,
    /// P(R, θ), linear power, `[range][azimuth]`.
    pub range_azimuth: Vec<f32>,
    /// Power summed over the virtual channels, `[range][doppler]`, Doppler in unshifted FFT
    /// order (index `d` is the signed bin `tdm::signed_bin(d, loops)`: zero velocity first,
    /// the positive bins, then the negative ones). The published `range_doppler` topic is
    /// fftshifted instead: see [`Processor::range_doppler_shifted_into`].
    pub range_doppler: Vec<f32>,
    /// CFAR keypoints of the range-Doppler map, strongest first.
    pub keypoints: Vec<Detection>,
    /// Keypoints before the cap.
    pub keypoint_candidates: usize,
    /// Peaks of P(R, θ), strongest first.
    pub detections: Vec<Detection>,
    pub detection_candidates: usize,
    pub descriptor: Vec<f32>,
}

impl FrameOutput {
    /// Whether the frame's products can be trusted.
    pub fn is_valid(&self) -> bool {
        self.stream.flags & FLAG_INVALID == 0
    }
    /// P(R, θ) in dB (allocates; for plots and tests).
    pub fn range_azimuth_db(&self) -> Vec<f32> {
        self.range_azimuth
            .iter()
            .map(|&p| 10.0 * p.max(1e-30).log10())
            .collect()
    }
}

/// Per-block scratch of the range stage.
struct RangeScratch {
    buf: Vec<Complex32>,
    fft: Vec<Complex32>,
    report: InputReport,
    nonzero: bool,
}

/// Per-block scratch of the Doppler and angle stage.
struct BinScratch {
    fft: Vec<Complex32>,
    soa_re: Vec<f64>,
    soa_im: Vec<f64>,
    cov: Vec<Complex64>,
    sub: Vec<Complex64>,
    inv: Vec<Complex64>,
    chol: Vec<Complex64>,
    lags: Vec<Complex64>,
    forms: Vec<f64>,
    az_bufs: Vec<Complex32>,
    az_fft: Vec<Complex32>,
    singular: u64,
}

/// The map's angle estimator.
enum Beamformer {
    Covariance {
        capon: bool,
        spectrum: CoarraySpectrum,
        /// Bartlett spectrum of the same sub-array, the fallback of a singular Capon.
        fallback: CoarraySpectrum,
    },
    Fft(FftBeamformer),
}

/// The DSP chain for one radar configuration. See the crate docs for the steps.
pub struct Processor {
    radar: RadarConfig,
    /// `radar.id()`, computed once (it serialises the configuration).
    config_id: u64,
    cfg: DspConfig,
    n_samples: usize,
    n_fft: usize,
    n_range: usize,
    n_loops: usize,
    n_tx: usize,
    n_rx: usize,
    n_virtual: usize,
    slot_of: Vec<usize>,
    range_window: Vec<f32>,
    doppler_window: Vec<f32>,
    range_fft: Arc<dyn Fft<f32>>,
    doppler_fft: Arc<dyn Fft<f32>>,
    tdm: TdmCompensation,
    row: AzimuthRow,
    axis: AzimuthAxis,
    beamformer: Beamformer,
    steering: SteeringTable,
    elevation: ElevationPairs,
    sub_m: usize,
    rd_cfar: Cfar2d,
    ra_cfar: Cfar2d,
    keypoint_min_bin: usize,
    peak_min_bin: usize,
    chirps_per_block: usize,
    bins_per_block: usize,
    range_scratch: Vec<RangeScratch>,
    bin_scratch: Vec<BinScratch>,
    range_cube: Vec<Complex32>,
    doppler_cube: Vec<Complex32>,
    rd_mask: Vec<bool>,
    ra_mask: Vec<bool>,
    integral: Vec<f64>,
    candidates: Vec<Peak>,
    selected: Vec<Peak>,
    cfar_window: Vec<f32>,
    channel_snap: Vec<Complex32>,
    row_snap: Vec<Complex32>,
    scan: Vec<f32>,
    doppler_profile: Vec<f32>,
    descriptor_scratch: Vec<f32>,
    out: FrameOutput,
    health: DspHealth,
    times: StageTimes,
}

impl std::fmt::Debug for Processor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Processor")
            .field("radar", &self.radar.name)
            .field("n_range", &self.n_range)
            .field("n_loops", &self.n_loops)
            .field("n_virtual", &self.n_virtual)
            .field("n_azimuth", &self.axis.len())
            .finish()
    }
}

fn blocks(items: usize) -> (usize, usize) {
    // A few blocks per thread so that rayon can balance uneven blocks.
    let want = (4 * rayon::current_num_threads()).clamp(1, items.max(1));
    let per = items.div_ceil(want).max(1);
    (per, items.div_ceil(per).max(1))
}

impl Processor {
    /// Plan the chain; refuses configurations that cannot work, naming the field.
    pub fn new(radar: &RadarConfig, cfg: &DspConfig) -> Result<Self, DspError> {
        radar
            .validate()
            .map_err(|e| DspError::config("radar", e.to_string()))?;
        let n_samples = radar.adc_samples;
        let n_fft = cfg.range.fft_size.unwrap_or(n_samples);
        if n_fft < n_samples {
            return Err(DspError::config(
                "range.fft_size",
                format!("{n_fft} is shorter than the {n_samples} ADC samples"),
            ));
        }
        let n_range = match radar.adc_format {
            AdcFormat::Complex => n_fft,
            // A real signal's spectrum is symmetric: the upper half mirrors the lower.
            AdcFormat::Real => n_fft / 2,
        };
        let (n_loops, n_tx, n_rx) = (radar.chirp_loops, radar.n_tx(), radar.n_rx());
        let n_virtual = n_tx * n_rx;
        let slot_of: Vec<usize> = radar.virtual_array().iter().map(|e| e.tx_slot).collect();
        let row = AzimuthRow::from_radar(radar)?;
        let m = row.len();
        let a = &cfg.angle;
        if !(a.diagonal_loading.is_finite() && a.diagonal_loading >= 0.0) {
            return Err(DspError::config(
                "angle.diagonal_loading",
                format!(
                    "must be finite and not negative, got {}",
                    a.diagonal_loading
                ),
            ));
        }
        if a.smoothing_subarrays == 0 || a.smoothing_subarrays > m {
            return Err(DspError::config(
                "angle.smoothing_subarrays",
                format!(
                    "must be in 1..={m} (the azimuth row), got {}",
                    a.smoothing_subarrays
                ),
            ));
        }
        let needs_uniform = a.forward_backward || a.smoothing_subarrays > 1;
        if needs_uniform && a.method != AngleMethod::Fft && row.pitch.is_none() {
            return Err(DspError::config(
                "angle.forward_backward",
                "forward-backward averaging and spatial smoothing need a uniform azimuth row",
            ));
        }
        let mut planner = FftPlanner::<f32>::new();
        let range_fft = planner.plan_fft_forward(n_fft);
        let doppler_fft = planner.plan_fft_forward(n_loops);
        let (beamformer, axis, sub_m) = match a.method {
            AngleMethod::Fft => {
                let bf = FftBeamformer::new(&row, a.fft_size, a.fft_window, &mut planner)?;
                let axis = bf.axis().clone();
                (Beamformer::Fft(bf), axis, m)
            }
            method => {
                let axis = AzimuthAxis::from_config(&a.grid)?;
                let sub_m = m + 1 - a.smoothing_subarrays;
                let y = &row.y[..sub_m];
                let spectrum = CoarraySpectrum::new(y, row.wavelength_m, &axis);
                (
                    Beamformer::Covariance {
                        capon: method == AngleMethod::Capon,
                        fallback: spectrum.clone(),
                        spectrum,
                    },
                    axis,
                    sub_m,
                )
            }
        };
        let n_az = axis.len();
        let steering = SteeringTable::new(&row.y, row.wavelength_m, &axis);
        let rd_cfar = Cfar2d::new(&cfg.keypoints.cfar, n_range, n_loops)
            .map_err(|e| rename(e, "keypoints.cfar"))?;
        let ra_cfar =
            Cfar2d::new(&cfg.peaks.cfar, n_range, n_az).map_err(|e| rename(e, "peaks.cfar"))?;
        if cfg.descriptor.size == 0 {
            return Err(DspError::config("descriptor.size", "must be at least 1"));
        }
        for (field, v) in [
            (
                "input.max_saturated_fraction",
                cfg.input.max_saturated_fraction,
            ),
            (
                "input.max_non_finite_fraction",
                cfg.input.max_non_finite_fraction,
            ),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(DspError::config(
                    field,
                    format!("must be in [0, 1], got {v}"),
                ));
            }
        }
        let bin_m = radar.range_resolution_m() * n_samples as f64 / n_fft as f64;
        let min_bin = |r: f64| ((r / bin_m).ceil().max(0.0) as usize).min(n_range);
        let chirps = radar.chirps_per_frame();
        let (chirps_per_block, n_range_blocks) = blocks(chirps);
        let (bins_per_block, n_bin_blocks) = blocks(n_range);
        let range_scratch = (0..n_range_blocks)
            .map(|_| RangeScratch {
                buf: vec![Complex32::default(); n_fft],
                fft: vec![Complex32::default(); range_fft.get_inplace_scratch_len()],
                report: InputReport::default(),
                nonzero: false,
            })
            .collect();
        let (az_q, az_scratch) = match &beamformer {
            Beamformer::Fft(bf) => (bf.size(), bf.scratch_len()),
            Beamformer::Covariance { .. } => (0, 0),
        };
        let n_baselines = match &beamformer {
            Beamformer::Covariance { spectrum, .. } => spectrum.baselines(),
            Beamformer::Fft(_) => 0,
        };
        let bin_scratch = (0..n_bin_blocks)
            .map(|_| BinScratch {
                fft: vec![Complex32::default(); doppler_fft.get_inplace_scratch_len()],
                soa_re: vec![0.0; m * n_loops],
                soa_im: vec![0.0; m * n_loops],
                cov: vec![Complex64::default(); m * m],
                sub: vec![Complex64::default(); sub_m * sub_m],
                inv: vec![Complex64::default(); sub_m * sub_m],
                chol: vec![Complex64::default(); sub_m * sub_m],
                lags: vec![Complex64::default(); n_baselines],
                forms: vec![0.0; n_az],
                az_bufs: vec![Complex32::default(); az_q * n_loops],
                az_fft: vec![Complex32::default(); az_scratch],
                singular: 0,
            })
            .collect();
        let integral_len = rd_cfar.integral_len().max(ra_cfar.integral_len());
        let cells_rd = n_range * n_loops;
        let cells_ra = n_range * n_az;
        let max_candidates = cells_rd.max(cells_ra) / 4 + n_range + n_loops.max(n_az) + 4;
        let cfar_window = Vec::with_capacity(
            rd_cfar
                .full_training_cells()
                .max(ra_cfar.full_training_cells()),
        );
        let out = FrameOutput {
            stream: StreamHeader::default(),
            input: InputReport::default(),
            range_azimuth: vec![0.0; cells_ra],
            range_doppler: vec![0.0; cells_rd],
            keypoints: Vec::with_capacity(cfg.keypoints.max_count),
            keypoint_candidates: 0,
            detections: Vec::with_capacity(cfg.peaks.max_count),
            detection_candidates: 0,
            descriptor: vec![0.0; cfg.descriptor.size],
        };
        Ok(Self {
            radar: radar.clone(),
            config_id: radar.id(),
            cfg: cfg.clone(),
            n_samples,
            n_fft,
            n_range,
            n_loops,
            n_tx,
            n_rx,
            n_virtual,
            slot_of,
            range_window: cfg.range.window.coefficients(n_samples),
            doppler_window: cfg.doppler.window.coefficients(n_loops),
            range_fft,
            doppler_fft,
            tdm: TdmCompensation::new(n_loops, n_tx),
            row,
            axis,
            beamformer,
            steering,
            elevation: ElevationPairs::from_radar(radar),
            sub_m,
            rd_cfar,
            ra_cfar,
            keypoint_min_bin: min_bin(cfg.keypoints.min_range_m),
            peak_min_bin: min_bin(cfg.peaks.min_range_m),
            chirps_per_block,
            bins_per_block,
            range_scratch,
            bin_scratch,
            range_cube: vec![Complex32::default(); chirps * n_rx * n_range],
            doppler_cube: vec![Complex32::default(); n_range * n_virtual * n_loops],
            rd_mask: vec![false; cells_rd],
            ra_mask: vec![false; cells_ra],
            integral: vec![0.0; integral_len],
            candidates: Vec::with_capacity(max_candidates),
            selected: Vec::with_capacity(cfg.keypoints.max_count.max(cfg.peaks.max_count)),
            cfar_window,
            channel_snap: vec![Complex32::default(); n_virtual],
            row_snap: vec![Complex32::default(); m],
            scan: vec![0.0; n_az],
            doppler_profile: vec![0.0; n_loops],
            descriptor_scratch: vec![0.0; n_range],
            out,
            health: DspHealth::default(),
            times: StageTimes::default(),
        })
    }

    pub fn radar(&self) -> &RadarConfig {
        &self.radar
    }
    pub fn config(&self) -> &DspConfig {
        &self.cfg
    }
    pub fn health(&self) -> &DspHealth {
        &self.health
    }
    /// Stage timings of the last frame.
    pub fn stage_times(&self) -> &StageTimes {
        &self.times
    }
    pub fn output(&self) -> &FrameOutput {
        &self.out
    }
    pub fn n_range(&self) -> usize {
        self.n_range
    }
    pub fn n_doppler(&self) -> usize {
        self.n_loops
    }
    pub fn n_azimuth(&self) -> usize {
        self.axis.len()
    }
    pub fn azimuth_axis(&self) -> &AzimuthAxis {
        &self.axis
    }
    pub fn azimuth_row(&self) -> &AzimuthRow {
        &self.row
    }
    /// Range per range-FFT bin, m (`c / 2B` scaled by any zero-padding).
    pub fn range_bin_m(&self) -> f64 {
        self.radar.range_resolution_m() * self.n_samples as f64 / self.n_fft as f64
    }
    /// Radial velocity per Doppler bin, m/s; `v = signed_bin · this` (approaching negative).
    pub fn velocity_bin_mps(&self) -> f64 {
        self.radar.velocity_resolution_mps()
    }
    /// Radial velocity of Doppler FFT index `d` (unshifted), m/s.
    pub fn doppler_velocity_mps(&self, d: usize) -> f64 {
        signed_bin(d, self.n_loops) as f64 * self.velocity_bin_mps()
    }
    /// Doppler-domain channels after TDM compensation, `[range][virtual][doppler]`.
    pub fn doppler_cube(&self) -> &[Complex32] {
        &self.doppler_cube
    }
    /// Range-FFT output, `[chirp][rx][range]`.
    pub fn range_cube(&self) -> &[Complex32] {
        &self.range_cube
    }

    /// The `RangeAzimuthHeader` of this processor's maps.
    pub fn range_azimuth_header(&self, stream: StreamHeader) -> RangeAzimuthHeader {
        let (grid, first, step) = self.axis.header();
        RangeAzimuthHeader {
            stream,
            n_range: self.n_range as u32,
            n_azimuth: self.axis.len() as u32,
            range_bin_m: self.range_bin_m() as f32,
            azimuth_grid: grid,
            azimuth_first: first,
            azimuth_step: step,
        }
    }

    /// The `RangeDopplerHeader` of this processor's maps as published: the Doppler axis
    /// fftshifted, column `j` at `(j − ⌊n_doppler / 2⌋) · velocity_bin_mps()`.
    pub fn range_doppler_header(&self, stream: StreamHeader) -> RangeDopplerHeader {
        let v = self.velocity_bin_mps();
        RangeDopplerHeader {
            stream,
            n_range: self.n_range as u32,
            n_doppler: self.n_loops as u32,
            range_bin_m: self.range_bin_m() as f32,
            doppler_bin_mps: v as f32,
            doppler_first_mps: (-((self.n_loops / 2) as f64) * v) as f32,
            n_channels: self.n_virtual as u32,
        }
    }

    /// The last frame's range-Doppler map as the `range_doppler` topic carries it:
    /// `[range][doppler]`, the Doppler axis fftshifted from the processor's unshifted FFT order
    /// ([`FrameOutput::range_doppler`]) to negative velocity first, zero at `⌊n_doppler / 2⌋`.
    /// Writes `out` in place (a loaned message payload) and allocates nothing.
    ///
    /// # Panics
    /// If `out` is not `n_range() · n_doppler()` long.
    pub fn range_doppler_shifted_into(&self, out: &mut [f32]) {
        fftshift_rows(&self.out.range_doppler, self.n_loops, out);
    }

    /// The cube header this configuration produces (for callers holding bare samples).
    pub fn cube_header(&self, stream: StreamHeader) -> CubeHeader {
        CubeHeader {
            stream,
            config_id: self.config_id,
            n_samples: self.n_samples as u32,
            n_loops: self.n_loops as u32,
            n_tx: self.n_tx as u32,
            n_rx: self.n_rx as u32,
            sample_format: match self.radar.adc_format {
                AdcFormat::Complex => SAMPLE_FORMAT_COMPLEX,
                AdcFormat::Real => SAMPLE_FORMAT_REAL,
            },
            ..CubeHeader::default()
        }
    }

    /// Range of a fractional range bin, with the range-Doppler coupling of the beat
    /// frequency (`2 v_r f0 / c`) removed, m.
    pub fn range_of_bin(&self, bin: f64, radial_velocity_mps: f64) -> f64 {
        let r = &self.radar;
        let beat = bin * r.adc_sample_rate_hz / self.n_fft as f64
            - 2.0 * radial_velocity_mps * r.start_frequency_hz / SPEED_OF_LIGHT;
        beat * SPEED_OF_LIGHT / (2.0 * r.slope_hz_per_s())
    }

    fn shape_ok<S>(&self, h: &CubeHeader, samples: &[S]) -> bool {
        let format = match self.radar.adc_format {
            AdcFormat::Complex => SAMPLE_FORMAT_COMPLEX,
            AdcFormat::Real => SAMPLE_FORMAT_REAL,
        };
        h.n_samples as usize == self.n_samples
            && h.n_loops as usize == self.n_loops
            && h.n_tx as usize == self.n_tx
            && h.n_rx as usize == self.n_rx
            && h.sample_format == format
            && (h.config_id == 0 || h.config_id == self.config_id)
            && samples.len() == self.radar.samples_per_frame()
    }

    fn clear_products(&mut self) {
        self.out.range_azimuth.iter_mut().for_each(|v| *v = 0.0);
        self.out.range_doppler.iter_mut().for_each(|v| *v = 0.0);
        self.out.descriptor.iter_mut().for_each(|v| *v = 0.0);
        self.out.keypoints.clear();
        self.out.detections.clear();
        self.out.keypoint_candidates = 0;
        self.out.detection_candidates = 0;
    }

    /// Process bare samples shaped as the configuration says.
    pub fn process_samples<S: AdcSample>(&mut self, samples: &[S]) -> &FrameOutput {
        let h = self.cube_header(StreamHeader::default());
        self.process(&h, samples)
    }

    /// Process one cube (`[chirp][rx][sample]`). Never panics on bad input: a cube that
    /// disagrees with the configuration, an all-zero cube, or one with too many saturated or
    /// non-finite samples gives zeroed products with `FLAG_INVALID`, and counts.
    pub fn process<S: AdcSample>(&mut self, header: &CubeHeader, samples: &[S]) -> &FrameOutput {
        self.health.frames += 1;
        self.out.stream = header.stream;
        self.out.input = InputReport {
            lost_samples: header.lost_samples as u64,
            ..InputReport::default()
        };
        if header.lost_samples > 0 {
            self.out.stream.flags |= FLAG_LOST_SAMPLES;
            self.health.lost_sample_frames += 1;
        }
        if !self.shape_ok(header, samples) {
            self.out.input.shape_mismatch = true;
            self.out.stream.flags |= FLAG_INVALID;
            self.health.shape_mismatch_frames += 1;
            self.health.invalid_frames += 1;
            self.clear_products();
            return &self.out;
        }
        let t0 = std::time::Instant::now();
        self.range_stage(samples);
        self.times.range_fft = t0.elapsed().as_nanos() as u64;
        let mut report = self.out.input;
        let mut nonzero = false;
        for s in &self.range_scratch {
            report.saturated_samples += s.report.saturated_samples;
            report.non_finite_samples += s.report.non_finite_samples;
            nonzero |= s.nonzero;
        }
        let total = samples.len() as f64;
        let mut invalid = false;
        if report.saturated_samples > 0 {
            self.out.stream.flags |= FLAG_SATURATED;
            self.health.saturated_frames += 1;
            self.health.saturated_samples += report.saturated_samples;
            invalid |=
                report.saturated_samples as f64 > self.cfg.input.max_saturated_fraction * total;
        }
        if report.non_finite_samples > 0 {
            self.out.stream.flags |= FLAG_NON_FINITE;
            self.health.non_finite_frames += 1;
            self.health.non_finite_samples += report.non_finite_samples;
            invalid |=
                report.non_finite_samples as f64 > self.cfg.input.max_non_finite_fraction * total;
        }
        if !nonzero {
            report.all_zero = true;
            self.health.all_zero_frames += 1;
            invalid = true;
        }
        self.out.input = report;
        if invalid {
            self.out.stream.flags |= FLAG_INVALID;
            self.health.invalid_frames += 1;
        }
        if !nonzero {
            // Nothing to find; skip the work.
            self.clear_products();
            return &self.out;
        }
        let lap = |t: &mut std::time::Instant| {
            let now = std::time::Instant::now();
            let ns = (now - *t).as_nanos() as u64;
            *t = now;
            ns
        };
        let mut t = std::time::Instant::now();
        self.doppler_angle_stage();
        self.times.doppler_angle = lap(&mut t);
        self.keypoints();
        self.times.keypoints = lap(&mut t);
        self.peaks();
        self.times.peaks = lap(&mut t);
        self.descriptor();
        self.times.descriptor = lap(&mut t);
        &self.out
    }

    /// Per chirp and RX: convert, check, remove the mean, window, FFT.
    fn range_stage<S: AdcSample>(&mut self, samples: &[S]) {
        let (n, n_rx, n_range) = (self.n_samples, self.n_rx, self.n_range);
        let full_scale = (1u64 << (self.radar.adc_bits - 1)) as f32;
        let remove_mean = self.cfg.range.remove_chirp_mean;
        let window = &self.range_window;
        let fft = &self.range_fft;
        let cpb = self.chirps_per_block;
        samples
            .par_chunks(cpb * n_rx * n)
            .zip(self.range_cube.par_chunks_mut(cpb * n_rx * n_range))
            .zip(self.range_scratch.par_iter_mut())
            .for_each(|((input, output), s)| {
                s.report = InputReport::default();
                s.nonzero = false;
                for (chirp_in, chirp_out) in
                    input.chunks_exact(n).zip(output.chunks_exact_mut(n_range))
                {
                    let mut sum = Complex32::new(0.0, 0.0);
                    for (b, &x) in s.buf[..n].iter_mut().zip(chirp_in) {
                        let (re, im) = x.parts();
                        let v = if re.is_finite() && im.is_finite() {
                            if x.saturated(full_scale) {
                                s.report.saturated_samples += 1;
                            }
                            Complex32::new(re, im)
                        } else {
                            s.report.non_finite_samples += 1;
                            Complex32::new(0.0, 0.0)
                        };
                        s.nonzero |= v.re != 0.0 || v.im != 0.0;
                        sum += v;
                        *b = v;
                    }
                    let mean = if remove_mean {
                        sum / n as f32
                    } else {
                        Complex32::new(0.0, 0.0)
                    };
                    for (b, &w) in s.buf[..n].iter_mut().zip(window) {
                        *b = (*b - mean) * w;
                    }
                    s.buf[n..]
                        .iter_mut()
                        .for_each(|b| *b = Complex32::new(0.0, 0.0));
                    fft.process_with_scratch(&mut s.buf, &mut s.fft);
                    chirp_out.copy_from_slice(&s.buf[..n_range]);
                }
            });
    }

    /// Per range bin: gather the loops of every virtual channel, Doppler FFT, range-Doppler
    /// power, TDM compensation, then the angle spectrum of the bin.
    fn doppler_angle_stage(&mut self) {
        let (l, n_tx, n_rx, v_n, n_range) = (
            self.n_loops,
            self.n_tx,
            self.n_rx,
            self.n_virtual,
            self.n_range,
        );
        let n_az = self.axis.len();
        let bpb = self.bins_per_block;
        let range_cube = &self.range_cube;
        let window = &self.doppler_window;
        let fft = &self.doppler_fft;
        let tdm = &self.tdm;
        let compensate = self.cfg.tdm.compensate;
        let clutter = self.cfg.range.static_clutter_removal;
        let slot_of = &self.slot_of;
        let row = &self.row.channels;
        let m = row.len();
        let sub_m = self.sub_m;
        let angle = &self.cfg.angle;
        let beamformer = &self.beamformer;
        let inv_l = 1.0 / l as f64;
        (
            self.doppler_cube.par_chunks_mut(bpb * v_n * l),
            self.out.range_doppler.par_chunks_mut(bpb * l),
            self.out.range_azimuth.par_chunks_mut(bpb * n_az),
            self.bin_scratch.par_iter_mut(),
        )
            .into_par_iter()
            .enumerate()
            .for_each(|(block, (dop, rd, ra, s))| {
                s.singular = 0;
                for (i, ((chunk, rd_row), ra_row)) in dop
                    .chunks_exact_mut(v_n * l)
                    .zip(rd.chunks_exact_mut(l))
                    .zip(ra.chunks_exact_mut(n_az))
                    .enumerate()
                {
                    let r = block * bpb + i;
                    debug_assert!(r < n_range);
                    for (v, series) in chunk.chunks_exact_mut(l).enumerate() {
                        let (slot, rx) = (v / n_rx, v % n_rx);
                        for (lp, x) in series.iter_mut().enumerate() {
                            *x = range_cube[((lp * n_tx + slot) * n_rx + rx) * n_range + r];
                        }
                        if clutter {
                            let mean = series.iter().sum::<Complex32>() / l as f32;
                            series.iter_mut().for_each(|x| *x -= mean);
                        }
                        for (x, &w) in series.iter_mut().zip(window) {
                            *x *= w;
                        }
                    }
                    fft.process_with_scratch(chunk, &mut s.fft);
                    rd_row.iter_mut().for_each(|p| *p = 0.0);
                    for series in chunk.chunks_exact(l) {
                        for (p, x) in rd_row.iter_mut().zip(series) {
                            *p += x.norm_sqr();
                        }
                    }
                    if compensate {
                        for (v, series) in chunk.chunks_exact_mut(l).enumerate() {
                            let slot = slot_of[v];
                            if slot == 0 {
                                continue;
                            }
                            for (d, x) in series.iter_mut().enumerate() {
                                *x *= tdm.bin_phasor(d, slot);
                            }
                        }
                    }
                    match beamformer {
                        Beamformer::Covariance {
                            capon,
                            spectrum,
                            fallback,
                        } => {
                            // Snapshots: the L Doppler bins (a unitary transform of the L
                            // chirp loops, so the same covariance, but with each bin's TDM
                            // phase removed exactly).
                            // Split re/im per element so that the sums over the
                            // snapshots below run as straight, vectorisable f64 loops.
                            for (i, &ch) in row.iter().enumerate() {
                                let src = &chunk[ch * l..(ch + 1) * l];
                                let re = &mut s.soa_re[i * l..(i + 1) * l];
                                let im = &mut s.soa_im[i * l..(i + 1) * l];
                                for ((r, q), v) in re.iter_mut().zip(im.iter_mut()).zip(src) {
                                    *r = v.re as f64;
                                    *q = v.im as f64;
                                }
                            }
                            for a in 0..m {
                                let (ra, ia) =
                                    (&s.soa_re[a * l..(a + 1) * l], &s.soa_im[a * l..(a + 1) * l]);
                                for b in 0..=a {
                                    let (rb, ib) = (
                                        &s.soa_re[b * l..(b + 1) * l],
                                        &s.soa_im[b * l..(b + 1) * l],
                                    );
                                    // x_a conj(x_b) = (ra rb + ia ib) + j (ia rb − ra ib)
                                    let (mut sr, mut si) = (0.0f64, 0.0f64);
                                    for d in 0..l {
                                        sr += ra[d] * rb[d] + ia[d] * ib[d];
                                        si += ia[d] * rb[d] - ra[d] * ib[d];
                                    }
                                    let v = Complex64::new(sr, si) * inv_l;
                                    s.cov[a * m + b] = v;
                                    s.cov[b * m + a] = v.conj();
                                }
                            }
                            let trace = prepare_covariance(
                                &s.cov,
                                m,
                                angle.forward_backward,
                                angle.smoothing_subarrays,
                                if *capon { angle.diagonal_loading } else { 0.0 },
                                &mut s.sub,
                            );
                            if !(trace > 0.0 && trace.is_finite()) {
                                ra_row.iter_mut().for_each(|p| *p = 0.0);
                                continue;
                            }
                            let mut use_capon = *capon;
                            if use_capon {
                                s.inv.copy_from_slice(&s.sub);
                                if !hermitian_inverse(&mut s.inv, sub_m, &mut s.chol) {
                                    s.singular += 1;
                                    use_capon = false;
                                }
                            }
                            if use_capon {
                                spectrum.quadratic_forms(&s.inv, &mut s.lags, &mut s.forms);
                                for (p, &q) in ra_row.iter_mut().zip(&s.forms) {
                                    *p = if q > 0.0 { (1.0 / q) as f32 } else { 0.0 };
                                }
                            } else {
                                fallback.quadratic_forms(&s.sub, &mut s.lags, &mut s.forms);
                                let norm = 1.0 / (sub_m * sub_m) as f64;
                                for (p, &q) in ra_row.iter_mut().zip(&s.forms) {
                                    *p = (q * norm).max(0.0) as f32;
                                }
                            }
                        }
                        Beamformer::Fft(bf) => {
                            let q = bf.size();
                            for d in 0..l {
                                bf.load(
                                    row.iter().map(|&ch| chunk[ch * l + d]),
                                    &mut s.az_bufs[d * q..(d + 1) * q],
                                );
                            }
                            ra_row.iter_mut().for_each(|p| *p = 0.0);
                            bf.accumulate(&mut s.az_bufs, &mut s.az_fft, ra_row);
                            ra_row.iter_mut().for_each(|p| *p *= inv_l as f32);
                        }
                    }
                }
            });
        self.health.singular_covariances +=
            self.bin_scratch.iter().map(|s| s.singular).sum::<u64>();
    }

    /// TDM-compensated channels of range bin `r` at fractional signed Doppler `m`
    /// (integer FFT index `d`) into `channel_snap`.
    fn snapshot(&mut self, r: usize, d: usize, m: f64) {
        let (l, v_n) = (self.n_loops, self.n_virtual);
        let base = r * v_n * l;
        let residual = m - signed_bin(d, l) as f64;
        for v in 0..v_n {
            let mut x = self.doppler_cube[base + v * l + d];
            let slot = self.slot_of[v];
            if self.cfg.tdm.compensate && slot > 0 {
                x *= self.tdm.phasor(residual, slot);
            }
            self.channel_snap[v] = x;
        }
        for (o, &ch) in self.row_snap.iter_mut().zip(&self.row.channels) {
            *o = self.channel_snap[ch];
        }
    }

    /// Azimuth (fractional bin) of the dominant return in `row_snap`.
    fn scan_azimuth(&mut self) -> f64 {
        self.steering.scan(&self.row_snap, &mut self.scan);
        let n = self.scan.len();
        let (best, _) = self
            .scan
            .iter()
            .enumerate()
            .fold((0, f32::MIN), |b, (i, &p)| if p > b.1 { (i, p) } else { b });
        if best > 0 && best + 1 < n {
            best as f64
                + parabolic_offset(self.scan[best - 1], self.scan[best], self.scan[best + 1])
        } else {
            best as f64
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn detection(
        &self,
        range_bin: f64,
        doppler_bin: f64,
        azimuth_bin: f64,
        elevation: f64,
        power: f32,
        noise: f32,
    ) -> Detection {
        let v = doppler_bin * self.velocity_bin_mps();
        let range = self.range_of_bin(range_bin, v).max(0.0);
        let az = self.axis.angle_at(azimuth_bin);
        // Radar frame, then the mount into base_link (REP 103: x forward, y left, z up). The
        // horizontal array measures the direction cosine y/R = sin(az)·cos(el), whose angle is
        // the map's (compressed) azimuth, and the raised transmitter z/R = sin(el); x/R is
        // what is left of the unit vector. (R·cos(el)·(cos az, sin az) would pull an elevated
        // scatterer towards boresight by cos(el), more the nearer it comes at a fixed height:
        // a drone's straight flight past shelves then looks like a slow turn.)
        let (mut uy, mut uz) = (az.sin(), elevation.sin());
        // Noise can put the two measured cosines outside the unit circle (wide azimuth, high
        // elevation): scale them back onto it, so the point stays at its range.
        let side = uy.hypot(uz);
        if side > 1.0 {
            (uy, uz) = (uy / side, uz / side);
        }
        let ux = (1.0 - uy * uy - uz * uz).max(0.0).sqrt();
        let (xr, yr, zr) = (range * ux, range * uy, range * uz);
        let mount = &self.radar.mount;
        let (sy, cy) = mount.yaw_rad.sin_cos();
        let db = |p: f32| 10.0 * p.max(1e-30).log10();
        Detection {
            range_m: range as f32,
            azimuth_rad: az as f32,
            elevation_rad: elevation as f32,
            radial_velocity_mps: v as f32,
            x_m: (mount.x_m + cy * xr - sy * yr) as f32,
            y_m: (mount.y_m + sy * xr + cy * yr) as f32,
            z_m: (mount.height_m + zr) as f32,
            power_db: db(power),
            snr_db: if noise > 0.0 {
                db(power / noise)
            } else {
                f32::INFINITY
            },
            range_bin: range_bin as f32,
            doppler_bin: doppler_bin as f32,
            azimuth_bin: azimuth_bin as f32,
        }
    }

    /// OS-CFAR (by default) on the range-Doppler map; each keypoint gets its angle from a
    /// single-snapshot scan with the TDM phase of its refined Doppler removed.
    fn keypoints(&mut self) {
        let (nr, l) = (self.n_range, self.n_loops);
        let table = &mut self.integral[..self.rd_cfar.integral_len()];
        self.rd_cfar.build_integral(&self.out.range_doppler, table);
        masked_cfar(
            &self.rd_cfar,
            &self.out.range_doppler,
            table,
            self.keypoint_min_bin,
            self.cfg.keypoints.local_max.then_some(true),
            &mut self.rd_mask,
        );
        self.candidates.clear();
        let map = &self.out.range_doppler;
        for r in self.keypoint_min_bin..nr {
            for d in 0..l {
                let i = r * l + d;
                if self.rd_mask[i] && self.candidates.len() < self.candidates.capacity() {
                    self.candidates.push(Peak {
                        row: r,
                        col: d,
                        value: map[i],
                    });
                }
            }
        }
        self.out.keypoint_candidates = self.candidates.len();
        select_peaks(
            &mut self.candidates,
            [1, 1],
            Some(l),
            self.cfg.keypoints.max_count,
            &mut self.selected,
        );
        if self.selected.len() < self.out.keypoint_candidates {
            self.health.keypoints_capped_frames += 1;
        }
        self.out.keypoints.clear();
        for k in 0..self.selected.len() {
            let p = self.selected[k];
            let map = &self.out.range_doppler;
            let noise = self
                .rd_cfar
                .cell(map, p.row, p.col, &mut self.cfar_window)
                .map(|c| c.noise)
                .unwrap_or(0.0);
            let at = |r: usize, d: usize| map[r * l + d];
            let dr = if p.row > 0 && p.row + 1 < nr {
                parabolic_offset(at(p.row - 1, p.col), p.value, at(p.row + 1, p.col))
            } else {
                0.0
            };
            let dd = parabolic_offset(
                at(p.row, (p.col + l - 1) % l),
                p.value,
                at(p.row, (p.col + 1) % l),
            );
            let m = signed_bin(p.col, l) as f64 + dd;
            self.snapshot(p.row, p.col, m);
            let az = self.scan_azimuth();
            let el = self.elevation.estimate(&self.channel_snap).unwrap_or(0.0);
            let det = self.detection(p.row as f64 + dr, m, az, el, p.value, noise);
            self.out.keypoints.push(det);
        }
    }

    /// CFAR on P(R, θ), local maxima, minimum separation, cap; each peak's radial velocity
    /// from the Doppler bin where its beam is strongest.
    fn peaks(&mut self) {
        let (nr, na, l) = (self.n_range, self.axis.len(), self.n_loops);
        let table = &mut self.integral[..self.ra_cfar.integral_len()];
        self.ra_cfar.build_integral(&self.out.range_azimuth, table);
        masked_cfar(
            &self.ra_cfar,
            &self.out.range_azimuth,
            table,
            self.peak_min_bin,
            Some(false),
            &mut self.ra_mask,
        );
        self.candidates.clear();
        let map = &self.out.range_azimuth;
        for r in self.peak_min_bin..nr {
            for a in 0..na {
                let i = r * na + a;
                if self.ra_mask[i] && self.candidates.len() < self.candidates.capacity() {
                    self.candidates.push(Peak {
                        row: r,
                        col: a,
                        value: map[i],
                    });
                }
            }
        }
        self.out.detection_candidates = self.candidates.len();
        select_peaks(
            &mut self.candidates,
            self.cfg.peaks.min_separation,
            None,
            self.cfg.peaks.max_count,
            &mut self.selected,
        );
        if self.selected.len() < self.out.detection_candidates {
            self.health.detections_capped_frames += 1;
        }
        self.out.detections.clear();
        let v_n = self.n_virtual;
        for k in 0..self.selected.len() {
            let p = self.selected[k];
            let map = &self.out.range_azimuth;
            let noise = self
                .ra_cfar
                .cell(map, p.row, p.col, &mut self.cfar_window)
                .map(|c| c.noise)
                .unwrap_or(0.0);
            let at = |r: usize, a: usize| map[r * na + a];
            let dr = if p.row > 0 && p.row + 1 < nr {
                parabolic_offset(at(p.row - 1, p.col), p.value, at(p.row + 1, p.col))
            } else {
                0.0
            };
            let da = if p.col > 0 && p.col + 1 < na {
                parabolic_offset(at(p.row, p.col - 1), p.value, at(p.row, p.col + 1))
            } else {
                0.0
            };
            // Beam towards the peak, over the Doppler bins of its range bin.
            let base = p.row * v_n * l;
            let a = self.steering.vector(p.col);
            for (d, prof) in self.doppler_profile.iter_mut().enumerate() {
                let s: Complex32 = self
                    .row
                    .channels
                    .iter()
                    .zip(a)
                    .map(|(&ch, a)| a.conj() * self.doppler_cube[base + ch * l + d])
                    .sum();
                *prof = s.norm_sqr();
            }
            let prof = &self.doppler_profile;
            let (best, _) =
                prof.iter()
                    .enumerate()
                    .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
            let dd = parabolic_offset(prof[(best + l - 1) % l], prof[best], prof[(best + 1) % l]);
            let m = signed_bin(best, l) as f64 + dd;
            self.snapshot(p.row, best, m);
            let el = self.elevation.estimate(&self.channel_snap).unwrap_or(0.0);
            let det = self.detection(p.row as f64 + dr, m, p.col as f64 + da, el, p.value, noise);
            self.out.detections.push(det);
        }
    }

    fn descriptor(&mut self) {
        crate::descriptor::range_descriptor(
            &self.out.range_azimuth,
            self.n_range,
            self.axis.len(),
            self.peak_min_bin,
            self.cfg.descriptor.kind,
            &mut self.descriptor_scratch,
            &mut self.out.descriptor,
        );
    }
}

/// `mask = row ≥ min_row && local maximum (if asked; `Some(wrap_cols)`) && CFAR`, rows in
/// parallel. Only local maxima can become keypoints or peaks, so the CFAR runs on about a
/// ninth of the cells.
fn masked_cfar(
    cfar: &Cfar2d,
    map: &[f32],
    table: &[f64],
    min_row: usize,
    local_max: Option<bool>,
    mask: &mut [bool],
) {
    let (rows, cols) = cfar.shape();
    mask.par_chunks_mut(cols).enumerate().for_each(|(r, out)| {
        for (c, o) in out.iter_mut().enumerate() {
            *o = r >= min_row
                && local_max.is_none_or(|wrap| is_local_max(map, rows, cols, r, c, wrap))
                && cfar.is_detection_with(map, table, r, c);
        }
    });
}

fn rename(e: DspError, field: &'static str) -> DspError {
    match e {
        DspError::Config { reason, .. } => DspError::Config { field, reason },
    }
}
