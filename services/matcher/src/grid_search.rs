//! ROI-correlation grid-search odometry (seed 001 §2.3, §4).
//!
//! Keypoints are the OS-CFAR detections of the previous frame's range-Doppler map. Around
//! each, a region of interest (ROI) of `±h_r` range bins × `±h_a` azimuth bins of the
//! previous range-azimuth map is taken. For every candidate motion of the platform, every
//! ROI cell is moved, as a static point, into the current frame (a point `p` seen before a
//! platform step `T` appears at `T⁻¹·p` after it), the current map is sampled there by
//! bilinear interpolation in (range bin, azimuth bin), and the candidate is scored by the
//! Pearson correlation of all previous ROI samples concatenated with all moved samples
//! concatenated. Everything stays in polar coordinates (no Cartesian scan conversion); an
//! azimuth is turned into a fractional bin through the grid's own inverse (`asin` grids are
//! handled in sine space), so non-uniform angle bins are respected.
//!
//! The search is a coarse grid then a finer grid around its best (both centred on the
//! caller's prediction, e.g. constant velocity), scored in parallel with rayon. A quadratic
//! fitted to the fine scores around the peak gives a sub-grid refinement and, through its
//! Hessian, the covariance. Flat, ambiguous or weak score surfaces give `valid = false`.
//!
//! The candidates are searched as the *radar's* motion in its own frame (identical to the
//! platform's motion when the radar sits at `base_link`) because then a rotation is (in the
//! plane) a pure shift of every point's azimuth about a fixed centre, and for a point above
//! or below the radar a shift scaled by a per-point gain: each ROI point's range and
//! direction from a candidate translation are computed once and reused for all rotations
//! (see the
//! `kernel` submodule for how the scorer is organised, and [`Scorer`] for the plain
//! reference it is tested against). The result is converted to the platform step through
//! the mount.

use crate::doppler::{doppler_velocity, fuse_doppler, DopplerConfig, RadarVelocity};
use crate::keyframe::{KeyframeChain, KeyframeConfig, KeyframeMeasurement};
use crate::odometry::{Odometry, OdometryConfig, OdometryOutput, StepEstimate, Twist};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::{
    Detection, RangeAzimuthHeader, AZIMUTH_GRID_UNIFORM_ANGLE, AZIMUTH_GRID_UNIFORM_SINE,
    FLAG_INVALID, ODOMETRY_GRID_SEARCH,
};
use egoradar_types::Se2;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

mod kernel;

// ---------------------------------------------------------------------------------------
// Configuration

/// One search grid: `centre ± half_width` in x and y (same for both) and in yaw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchGrid {
    pub half_width_m: f64,
    pub step_m: f64,
    pub half_width_deg: f64,
    pub step_deg: f64,
}

impl SearchGrid {
    /// Seed 001 §4: Δx, Δy ∈ [−1, 1] m step 0.1 m, Δθ ∈ [−10°, 10°] step 1°.
    pub const SEED_COARSE: SearchGrid = SearchGrid {
        half_width_m: 1.0,
        step_m: 0.1,
        half_width_deg: 10.0,
        step_deg: 1.0,
    };
    /// Seed 001 §4: ±0.2 m step 0.05 m, ±2° step 0.5°.
    pub const SEED_FINE: SearchGrid = SearchGrid {
        half_width_m: 0.2,
        step_m: 0.05,
        half_width_deg: 2.0,
        step_deg: 0.5,
    };

    /// Points on each side of the centre (translation, rotation).
    fn sides(&self) -> (usize, usize) {
        // The epsilon keeps 1.0 / 0.1 at 10 despite rounding.
        let t = (self.half_width_m / self.step_m + 1e-9).floor() as usize;
        let r = (self.half_width_deg / self.step_deg + 1e-9).floor() as usize;
        (t, r)
    }

    /// Candidates on this grid.
    pub fn candidates(&self) -> usize {
        let (t, r) = self.sides();
        (2 * t + 1) * (2 * t + 1) * (2 * r + 1)
    }

    fn validate(&self, name: &'static str) -> Result<(), GridConfigError> {
        let fin = |v: f64| v.is_finite() && v > 0.0;
        if !(fin(self.step_m) && fin(self.step_deg)) {
            return Err(GridConfigError::new(
                name,
                "steps must be positive and finite",
            ));
        }
        // A peak needs a neighbour on each side to be recognised and fitted.
        if !(self.half_width_m.is_finite()
            && self.half_width_deg.is_finite()
            && self.half_width_m >= self.step_m
            && self.half_width_deg >= self.step_deg)
        {
            return Err(GridConfigError::new(
                name,
                "half widths must be finite and at least one step",
            ));
        }
        if self.candidates() > MAX_CANDIDATES {
            return Err(GridConfigError::new(
                name,
                format!(
                    "{} candidates; at most {MAX_CANDIDATES} are allowed",
                    self.candidates()
                ),
            ));
        }
        if self.half_width_deg > 90.0 {
            return Err(GridConfigError::new(name, "half_width_deg must be ≤ 90"));
        }
        Ok(())
    }
}

/// Largest grid accepted: bounds the score buffers and the time of one search.
pub const MAX_CANDIDATES: usize = 2_000_000;
/// Largest ROI half size in bins.
pub const MAX_ROI_HALF_BINS: usize = 16;

/// How a scan's linear power becomes the values that are correlated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Intensity {
    /// dB above the scan's noise floor (a quantile of its cells), clipped to
    /// `[0, dynamic_range_db]` and scaled to [0, 1]. The default: radar power spans tens of dB
    /// between a near upright and a far shelf, and in linear power (or amplitude) the Pearson
    /// score of the concatenated ROIs would be decided by the few strongest keypoints; the
    /// R⁻⁴ gain and frame-to-frame gain changes also become small additive offsets in dB.
    /// The floor keeps noise speckle, whose dB values swing widely, out of the score.
    LogPower,
    /// √power: half the dB span, no floor; Pearson's scale invariance makes it gain-free.
    Amplitude,
    /// The values as given (tests, already-normalised maps).
    Linear,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridSearchConfig {
    pub coarse: SearchGrid,
    pub fine: SearchGrid,
    /// Fine searches re-centred on their best while it lies on the fine grid's edge.
    pub max_fine_recentres: u32,
    /// ROI half size in range bins (`h_r`: the ROI is 2·h_r + 1 bins long).
    pub roi_half_range_bins: usize,
    /// ROI half size in azimuth bins (`h_a`).
    pub roi_half_azimuth_bins: usize,
    /// Use only the strongest N keypoints (by power); 0 = all.
    pub max_keypoints: usize,
    /// Fewer usable keypoints than this: no estimate.
    pub min_keypoints: usize,
    pub intensity: Intensity,
    /// `LogPower`: span above the noise floor mapped to [0, 1], dB.
    pub dynamic_range_db: f64,
    /// `LogPower`: the noise floor is this quantile of the scan's cells (most cells are
    /// noise in a radar map).
    pub noise_floor_quantile: f64,
    /// A candidate is scored only if this fraction of the ROI samples lands inside the
    /// current scan; otherwise a motion that pushes most ROIs out of view could win on a few.
    pub min_overlap: f64,
    /// Correlation floor of the best candidate.
    pub min_score: f64,
    /// Flatness test: best coarse score minus the median coarse score must reach this.
    pub min_contrast: f64,
    /// Ambiguity test: a second local maximum of the coarse scores, farther than
    /// `ambiguity_separation_steps` coarse steps (any axis) from the best, within this
    /// fraction of the contrast below the best, makes the step ambiguous.
    pub ambiguity_margin: f64,
    pub ambiguity_separation_steps: usize,
    /// Place each keypoint's ROI at the height its elevation gives, up to this elevation
    /// (degrees; 0: everything in the plane). A linear array measures sin β · cos el, so a
    /// scatterer above or below the radar shows at a smaller azimuth, at its slant range:
    /// matched as if in the plane, a turn moves it by less than the turn (by cos el · cos β /
    /// cos α) and every turn comes out short. With the height the candidate motion moves
    /// the ROI in the ground plane and the map is read where the point then appears.
    /// Keypoints with a larger (or no finite) elevation are matched in the plane.
    pub max_elevation_deg: f64,
}

impl Default for GridSearchConfig {
    fn default() -> Self {
        Self {
            coarse: SearchGrid::SEED_COARSE,
            fine: SearchGrid::SEED_FINE,
            max_fine_recentres: 2,
            roi_half_range_bins: 2,
            roi_half_azimuth_bins: 2,
            max_keypoints: 64,
            min_keypoints: 4,
            intensity: Intensity::LogPower,
            dynamic_range_db: 40.0,
            noise_floor_quantile: 0.5,
            min_overlap: 0.5,
            min_score: 0.3,
            min_contrast: 0.1,
            ambiguity_margin: 0.1,
            ambiguity_separation_steps: 2,
            max_elevation_deg: 60.0,
        }
    }
}

/// A refused grid-search configuration: the field and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("grid search configuration field `{field}`: {reason}")]
pub struct GridConfigError {
    pub field: &'static str,
    pub reason: String,
}

impl GridConfigError {
    fn new(field: &'static str, reason: impl Into<String>) -> Self {
        Self {
            field,
            reason: reason.into(),
        }
    }
}

impl GridSearchConfig {
    pub fn validate(&self) -> Result<(), GridConfigError> {
        self.coarse.validate("coarse")?;
        self.fine.validate("fine")?;
        if self.roi_half_range_bins > MAX_ROI_HALF_BINS
            || self.roi_half_azimuth_bins > MAX_ROI_HALF_BINS
        {
            return Err(GridConfigError::new(
                "roi_half_range_bins",
                format!("ROI half sizes must be ≤ {MAX_ROI_HALF_BINS} bins"),
            ));
        }
        if self.min_keypoints == 0 {
            return Err(GridConfigError::new("min_keypoints", "must be at least 1"));
        }
        if self.max_keypoints != 0 && self.max_keypoints < self.min_keypoints {
            return Err(GridConfigError::new(
                "max_keypoints",
                "must be 0 (all) or at least min_keypoints",
            ));
        }
        if !(self.dynamic_range_db.is_finite() && self.dynamic_range_db > 0.0) {
            return Err(GridConfigError::new(
                "dynamic_range_db",
                "must be positive and finite",
            ));
        }
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if !unit(self.noise_floor_quantile) {
            return Err(GridConfigError::new(
                "noise_floor_quantile",
                "must be in [0, 1]",
            ));
        }
        if !(self.min_overlap > 0.0 && self.min_overlap <= 1.0) {
            return Err(GridConfigError::new("min_overlap", "must be in (0, 1]"));
        }
        if !(-1.0..=1.0).contains(&self.min_score) {
            return Err(GridConfigError::new("min_score", "must be in [-1, 1]"));
        }
        if !(self.min_contrast.is_finite() && self.min_contrast >= 0.0) {
            return Err(GridConfigError::new(
                "min_contrast",
                "must be finite and not negative",
            ));
        }
        if !(self.max_elevation_deg >= 0.0 && self.max_elevation_deg < 90.0) {
            return Err(GridConfigError::new(
                "max_elevation_deg",
                format!("must be in [0, 90) degrees, got {}", self.max_elevation_deg),
            ));
        }
        if !unit(self.ambiguity_margin) {
            return Err(GridConfigError::new(
                "ambiguity_margin",
                "must be in [0, 1]",
            ));
        }
        Ok(())
    }

    fn roi_cells(&self) -> usize {
        (2 * self.roi_half_range_bins + 1) * (2 * self.roi_half_azimuth_bins + 1)
    }
}

// ---------------------------------------------------------------------------------------
// Scan geometry and scans

/// The azimuth axis of a range-azimuth map: bin `j` is at `first + j·step`, in angle (rad)
/// or in sin(angle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AzimuthGrid {
    UniformAngle { first_rad: f64, step_rad: f64 },
    UniformSine { first: f64, step: f64 },
}

/// A refused scan: malformed header, mismatched data, impossible axis.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    #[error("range-azimuth map field `{field}`: {reason}")]
    Geometry { field: &'static str, reason: String },
    #[error("range-azimuth map has {got} values, its header says {n_range} × {n_azimuth}")]
    Length {
        got: usize,
        n_range: usize,
        n_azimuth: usize,
    },
    #[error("range-azimuth map flagged invalid by its producer")]
    FlaggedInvalid,
}

fn geometry_err(field: &'static str, reason: impl Into<String>) -> ScanError {
    ScanError::Geometry {
        field,
        reason: reason.into(),
    }
}

/// The shape and axes of a range-azimuth map: range bin `r` is at `r · range_bin_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanGeometry {
    pub n_range: usize,
    pub n_azimuth: usize,
    pub range_bin_m: f64,
    pub azimuth: AzimuthGrid,
}

/// Largest map side accepted (bounds the buffers a malformed header could ask for).
pub const MAX_SCAN_BINS: usize = 1 << 14;

impl ScanGeometry {
    pub fn new(
        n_range: usize,
        n_azimuth: usize,
        range_bin_m: f64,
        azimuth: AzimuthGrid,
    ) -> Result<Self, ScanError> {
        if !(2..=MAX_SCAN_BINS).contains(&n_range) {
            return Err(geometry_err(
                "n_range",
                format!("must be in 2..={MAX_SCAN_BINS}, got {n_range}"),
            ));
        }
        if !(2..=MAX_SCAN_BINS).contains(&n_azimuth) {
            return Err(geometry_err(
                "n_azimuth",
                format!("must be in 2..={MAX_SCAN_BINS}, got {n_azimuth}"),
            ));
        }
        if !(range_bin_m.is_finite() && range_bin_m > 0.0) {
            return Err(geometry_err(
                "range_bin_m",
                format!("must be positive and finite, got {range_bin_m}"),
            ));
        }
        let last = (n_azimuth - 1) as f64;
        let (first, step, limit) = match azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (first_rad, step_rad, FRAC_PI_2),
            AzimuthGrid::UniformSine { first, step } => (first, step, 1.0),
        };
        // A forward-looking array sees the front half-plane only; this also keeps angle
        // arithmetic free of wrap-around.
        let end = first + last * step;
        let tol = 1e-6;
        if !(first.is_finite() && step.is_finite() && step != 0.0)
            || first.abs() > limit + tol
            || end.abs() > limit + tol
        {
            return Err(geometry_err(
                "azimuth_grid",
                format!("first {first}, step {step}: the grid must lie within ±{limit}"),
            ));
        }
        Ok(Self {
            n_range,
            n_azimuth,
            range_bin_m,
            azimuth,
        })
    }

    pub fn from_header(h: &RangeAzimuthHeader) -> Result<Self, ScanError> {
        let (first, step) = (h.azimuth_first as f64, h.azimuth_step as f64);
        let azimuth = match h.azimuth_grid {
            AZIMUTH_GRID_UNIFORM_ANGLE => AzimuthGrid::UniformAngle {
                first_rad: first,
                step_rad: step,
            },
            AZIMUTH_GRID_UNIFORM_SINE => AzimuthGrid::UniformSine { first, step },
            other => {
                return Err(geometry_err(
                    "azimuth_grid",
                    format!("unknown grid kind {other}"),
                ))
            }
        };
        Self::new(
            h.n_range as usize,
            h.n_azimuth as usize,
            h.range_bin_m as f64,
            azimuth,
        )
    }

    /// Azimuth of a (fractional) bin, rad.
    pub fn angle_of_bin(&self, bin: f64) -> f64 {
        match self.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => first_rad + bin * step_rad,
            AzimuthGrid::UniformSine { first, step } => {
                (first + bin * step).clamp(-1.0, 1.0).asin()
            }
        }
    }

    /// Fractional azimuth bin of an angle through the grid's inverse (`asin` grids in sine
    /// space); `None` outside the grid or behind the radar.
    pub fn bin_of_angle(&self, azimuth_rad: f64) -> Option<f64> {
        if !(azimuth_rad.is_finite() && azimuth_rad.abs() <= FRAC_PI_2 + 1e-9) {
            return None;
        }
        let b = match self.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (azimuth_rad - first_rad) / step_rad,
            AzimuthGrid::UniformSine { first, step } => (azimuth_rad.sin() - first) / step,
        };
        let last = (self.n_azimuth - 1) as f64;
        (b >= -1e-9 && b <= last + 1e-9).then(|| b.clamp(0.0, last))
    }

    /// Fractional range bin of a range; `None` outside the map.
    pub fn bin_of_range(&self, range_m: f64) -> Option<f64> {
        let b = range_m / self.range_bin_m;
        let last = (self.n_range - 1) as f64;
        (b.is_finite() && b >= 0.0 && b <= last).then_some(b)
    }
}

/// One frame's range-azimuth map prepared for matching: normalised values (see
/// [`Intensity`]), row-major with the last row and column duplicated (and a few floats of
/// padding at the end), so that a bilinear read, or a whole vector of a range-interpolated
/// row, has no edge cases. Reloading a scan of the same shape does not allocate.
#[derive(Debug, Clone)]
pub struct Scan {
    geometry: ScanGeometry,
    /// Radar pose in `base_link`.
    mount: Se2,
    stamp_ns: u64,
    /// `(n_range + 1) × (n_azimuth + 1)` values, row-major, then [`GRID_PAD`] zeros.
    grid: Vec<f32>,
    /// Cells per row (`n_azimuth + 1`).
    stride: usize,
    non_finite: usize,
    scratch: Vec<f32>,
}

impl Scan {
    /// A scan from linear power `[range][azimuth]`.
    pub fn from_power(
        geometry: ScanGeometry,
        stamp_ns: u64,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<Self, ScanError> {
        let mut s = Scan {
            geometry,
            mount,
            stamp_ns,
            grid: Vec::new(),
            stride: 0,
            non_finite: 0,
            scratch: Vec::new(),
        };
        s.load(geometry, stamp_ns, power, mount, cfg)?;
        Ok(s)
    }

    /// A scan from a `RangeAzimuthHeader` and its elements.
    pub fn from_message(
        header: &RangeAzimuthHeader,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<Self, ScanError> {
        if header.stream.flags & FLAG_INVALID != 0 {
            return Err(ScanError::FlaggedInvalid);
        }
        let g = ScanGeometry::from_header(header)?;
        Self::from_power(g, header.stream.stamp_ns, power, mount, cfg)
    }

    /// Reload in place from a message (no allocation when the shape is unchanged). On error
    /// the scan is left as it was.
    pub fn load_message(
        &mut self,
        header: &RangeAzimuthHeader,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<(), ScanError> {
        if header.stream.flags & FLAG_INVALID != 0 {
            return Err(ScanError::FlaggedInvalid);
        }
        let g = ScanGeometry::from_header(header)?;
        self.load(g, header.stream.stamp_ns, power, mount, cfg)
    }

    /// Reload in place from linear power. On error the scan is left as it was.
    pub fn load(
        &mut self,
        geometry: ScanGeometry,
        stamp_ns: u64,
        power: &[f32],
        mount: Se2,
        cfg: &GridSearchConfig,
    ) -> Result<(), ScanError> {
        let (nr, na) = (geometry.n_range, geometry.n_azimuth);
        if power.len() != nr * na {
            return Err(ScanError::Length {
                got: power.len(),
                n_range: nr,
                n_azimuth: na,
            });
        }
        if !(mount.x.is_finite() && mount.y.is_finite() && mount.yaw.is_finite()) {
            return Err(geometry_err("mount", "must be finite"));
        }
        self.geometry = geometry;
        self.mount = mount;
        self.stamp_ns = stamp_ns;
        self.stride = na + 1;
        self.grid.resize((nr + 1) * (na + 1) + GRID_PAD, 0.0);
        // A reloaded scan of another shape leaves old values behind the new cells.
        self.grid[(nr + 1) * (na + 1)..].fill(0.0);
        self.scratch.resize(na.max(self.scratch.len()), 0.0);
        self.non_finite = power.iter().filter(|p| !p.is_finite()).count();

        // The transform per cell, and for LogPower the floor it is measured against.
        let (offset, scale) = match cfg.intensity {
            Intensity::LogPower => {
                let floor = self.noise_floor_db(power, cfg.noise_floor_quantile);
                (floor, 1.0 / cfg.dynamic_range_db as f32)
            }
            _ => (0.0, 1.0),
        };
        let intensity = cfg.intensity;
        let map = |p: f32| -> f32 {
            if !p.is_finite() || p <= 0.0 {
                return 0.0;
            }
            match intensity {
                Intensity::LogPower => ((db(p) - offset) * scale).clamp(0.0, 1.0),
                Intensity::Amplitude => p.sqrt(),
                Intensity::Linear => p,
            }
        };
        let stride = self.stride;
        let grid = &mut self.grid;
        for (row, out) in power.chunks_exact(na).zip(grid.chunks_exact_mut(stride)) {
            for (o, &p) in out.iter_mut().zip(row) {
                *o = map(p);
            }
            out[na] = out[na - 1];
        }
        grid.copy_within((nr - 1) * stride..nr * stride, nr * stride);
        Ok(())
    }

    /// A quantile of the cells' dB values (on a subsample: the floor needs no more).
    fn noise_floor_db(&mut self, power: &[f32], q: f64) -> f32 {
        let every = (power.len() / 8192).max(1);
        self.scratch.clear();
        self.scratch.extend(
            power
                .iter()
                .step_by(every)
                .filter(|p| p.is_finite() && **p > 0.0)
                .map(|&p| db(p)),
        );
        if self.scratch.is_empty() {
            return 0.0;
        }
        let k = ((self.scratch.len() - 1) as f64 * q).round() as usize;
        let (_, v, _) = self.scratch.select_nth_unstable_by(k, f32::total_cmp);
        *v
    }

    pub fn geometry(&self) -> &ScanGeometry {
        &self.geometry
    }
    pub fn mount(&self) -> Se2 {
        self.mount
    }
    pub fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    /// Input cells that were NaN or infinite (read as the floor).
    pub fn non_finite_cells(&self) -> usize {
        self.non_finite
    }

    /// Normalised value of cell `(r, a)`.
    pub fn value(&self, r: usize, a: usize) -> Option<f32> {
        (r < self.geometry.n_range && a < self.geometry.n_azimuth)
            .then(|| self.grid[r * self.stride + a])
    }

    /// Bilinear interpolation at fractional bins; `None` outside the map.
    pub fn sample_bins(&self, range_bin: f64, azimuth_bin: f64) -> Option<f32> {
        let (lr, la) = (
            (self.geometry.n_range - 1) as f64,
            (self.geometry.n_azimuth - 1) as f64,
        );
        if !(range_bin >= 0.0 && range_bin <= lr && azimuth_bin >= 0.0 && azimuth_bin <= la) {
            return None;
        }
        let (rb, ab) = (range_bin as f32, azimuth_bin as f32);
        let (r0, a0) = (rb as usize, ab as usize);
        Some(bilinear(
            &self.grid,
            self.stride,
            r0 * self.stride + a0,
            rb - r0 as f32,
            ab - a0 as f32,
        ))
    }

    /// Bilinear interpolation at a range and azimuth in the radar frame: linear in range and
    /// in the grid's own coordinate (angle, or sine of it).
    pub fn sample(&self, range_m: f64, azimuth_rad: f64) -> Option<f32> {
        let rb = self.geometry.bin_of_range(range_m)?;
        let ab = self.geometry.bin_of_angle(azimuth_rad)?;
        self.sample_bins(rb, ab)
    }
}

fn db(p: f32) -> f32 {
    10.0 * p.log10()
}

/// Floats of zero padding after a scan's grid: whole-vector reads of its last row stay
/// inside.
const GRID_PAD: usize = 48;

/// Bilinear read at cell `cell` (`r0 · stride + a0`) with weights towards the next range
/// row and azimuth column. The caller keeps `r0 ≤ n_r − 1` and `a0 ≤ n_a − 1`, so the four
/// cells exist thanks to the duplicated last row and column.
#[inline(always)]
fn bilinear(grid: &[f32], stride: usize, cell: usize, wr: f32, wa: f32) -> f32 {
    let at = |i: usize| grid.get(i).copied().unwrap_or(0.0);
    let (w0, w1) = (at(cell), at(cell + stride));
    let (w2, w3) = (at(cell + 1), at(cell + stride + 1));
    let lo = w0 + (w1 - w0) * wr;
    let hi = w2 + (w3 - w2) * wr;
    lo + (hi - lo) * wa
}

/// atan2 in f32 with ≤ 2e-6 rad error (a polynomial in the first octant); `std`'s is several
/// times slower and sits on the hot path of uniform-angle grids.
#[inline(always)]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (mn, mx) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    let mut r = ((((-0.011_721_2 * s + 0.052_653_32) * s - 0.116_432_87) * s + 0.193_543_46) * s
        - 0.332_623_47)
        * s
        + 0.999_977_26;
    r *= a;
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = std::f32::consts::PI - r;
    }
    if y < 0.0 {
        -r
    } else {
        r
    }
}

// ---------------------------------------------------------------------------------------
// Results

/// Why a result is (not) trustworthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GridStatus {
    Ok,
    /// Fewer usable keypoints (inside the previous scan) than `min_keypoints`.
    TooFewKeypoints,
    /// The scans disagree on the radar mount.
    MountMismatch,
    /// No candidate kept enough ROI samples inside the current scan.
    NoOverlap,
    /// The best correlation is below `min_score`.
    LowScore,
    /// The coarse score surface has no distinct peak.
    Flat,
    /// A distant second peak scores nearly as well.
    Ambiguous,
    /// The best coarse candidate is on the edge of the search range: the true motion may
    /// lie outside it.
    AtSearchBoundary,
    /// The fine score surface is not curved downwards in every direction at its peak.
    PoorlyConstrained,
}

/// The outcome of one grid search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridResult {
    pub from_stamp_ns: u64,
    pub to_stamp_ns: u64,
    /// The platform's motion from the previous frame to the current one, in the previous
    /// frame's `base_link` (the best candidate, refined between grid points).
    pub step: Se2,
    /// Covariance of (dx, dy, dyaw). Finite; meaningful when valid.
    pub covariance: Matrix3<f64>,
    /// Pearson correlation at `step` (0 when nothing could be scored).
    pub score: f64,
    /// Best coarse score minus the median coarse score.
    pub contrast: f64,
    /// Best distinct local maximum of the coarse scores away from the peak (−1 if none).
    pub second_score: f64,
    pub keypoints_used: u32,
    /// ROI samples of the previous scan / of them inside the current scan at `step`.
    pub samples: u32,
    pub samples_overlapping: u32,
    pub candidates_scored: u32,
    /// Whether the sub-grid quadratic refinement was kept.
    pub refined: bool,
    pub status: GridStatus,
}

impl GridResult {
    pub fn is_valid(&self) -> bool {
        self.status == GridStatus::Ok
    }

    /// The estimate for [`Odometry::integrate`]; the residual is `1 − score`.
    pub fn step_estimate(&self) -> StepEstimate {
        StepEstimate {
            from_stamp_ns: self.from_stamp_ns,
            to_stamp_ns: self.to_stamp_ns,
            step: self.step,
            covariance: self.covariance,
            points_used: self.keypoints_used,
            residual: 1.0 - self.score,
            method: ODOMETRY_GRID_SEARCH,
            valid: self.is_valid(),
        }
    }

    fn failed(prev: &Scan, curr: &Scan, initial: Se2, status: GridStatus) -> Self {
        GridResult {
            from_stamp_ns: prev.stamp_ns,
            to_stamp_ns: curr.stamp_ns,
            step: initial,
            covariance: Matrix3::identity(),
            score: 0.0,
            contrast: 0.0,
            second_score: -1.0,
            keypoints_used: 0,
            samples: 0,
            samples_overlapping: 0,
            candidates_scored: 0,
            refined: false,
            status,
        }
    }
}

// ---------------------------------------------------------------------------------------
// The matcher

/// ROI samples of the previous scan: positions in its radar frame and values.
#[derive(Debug, Clone, Default)]
struct Samples {
    /// Ground-plane position in the previous radar frame.
    px: Vec<f32>,
    py: Vec<f32>,
    /// Height² above or below the radar (0 in the plane).
    h2: Vec<f32>,
    val: Vec<f32>,
}

/// Rotation terms of one candidate yaw (the points turn by −θ).
#[derive(Debug, Clone, Copy, Default)]
struct Rot {
    theta: f64,
    cos: f64,
    sin: f64,
    /// θ in azimuth bins of a uniform-angle grid.
    shift_bins: f64,
}

/// Running sums of one candidate's Pearson correlation.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    n: u32,
    sx: f64,
    sxx: f64,
    sy: f64,
    syy: f64,
    sxy: f64,
}

impl Acc {
    /// −∞ without enough overlap; 0 when either side is constant (no evidence either way).
    fn pearson_f64(&self, min_n: u32) -> f64 {
        if self.n < min_n.max(2) {
            return f64::NEG_INFINITY;
        }
        let n = self.n as f64;
        let vx = n * self.sxx - self.sx * self.sx;
        let vy = n * self.syy - self.sy * self.sy;
        let tiny = 1e-12 * n * n;
        if !(vx > tiny && vy > tiny) {
            return 0.0;
        }
        let r = (n * self.sxy - self.sx * self.sy) / (vx * vy).sqrt();
        if r.is_finite() {
            r.clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// The current scan as the hot loop reads it.
#[derive(Clone, Copy)]
struct View<'a> {
    grid: &'a [f32],
    stride: usize,
    inv_range_bin: f64,
    max_rb: f64,
    max_ab: f64,
    sine: bool,
    first: f64,
    inv_step: f64,
}

impl<'a> View<'a> {
    fn new(s: &'a Scan) -> Self {
        let g = &s.geometry;
        let (sine, first, step) = match g.azimuth {
            AzimuthGrid::UniformAngle {
                first_rad,
                step_rad,
            } => (false, first_rad, step_rad),
            AzimuthGrid::UniformSine { first, step } => (true, first, step),
        };
        View {
            grid: &s.grid,
            stride: s.stride,
            inv_range_bin: 1.0 / g.range_bin_m,
            max_rb: (g.n_range - 1) as f64,
            max_ab: (g.n_azimuth - 1) as f64,
            sine,
            first,
            inv_step: 1.0 / step,
        }
    }
}

/// What the coarse score surface says about its best candidate.
#[derive(Debug, Clone, Copy)]
struct CoarsePeak {
    best: f32,
    contrast: f64,
    second: Option<f32>,
    on_edge: bool,
}

/// How much lower than the best grid score the fitted peak may score and still be kept.
const REFINE_TOLERANCE: f64 = 2e-3;

/// One evaluated grid: axes and scores `[ix][iy][iθ]`.
#[derive(Debug, Clone, Default)]
struct Evaluated {
    centre: [f64; 3],
    steps: [f64; 3],
    sides: [usize; 3],
    scores: Vec<f32>,
}

impl Evaluated {
    fn dims(&self) -> [usize; 3] {
        self.sides.map(|s| 2 * s + 1)
    }
    fn index(&self, i: [usize; 3]) -> usize {
        let d = self.dims();
        (i[0] * d[1] + i[1]) * d[2] + i[2]
    }
    fn coords(&self, flat: usize) -> [usize; 3] {
        let d = self.dims();
        [flat / (d[1] * d[2]), (flat / d[2]) % d[1], flat % d[2]]
    }
    /// The candidate (radar cx, cy, θ) of grid index `i`.
    fn candidate(&self, i: [usize; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            out[a] = self.centre[a] + (i[a] as f64 - self.sides[a] as f64) * self.steps[a];
        }
        out
    }
    fn best(&self) -> Option<(usize, f32)> {
        self.scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .fold(None, |b: Option<(usize, f32)>, (i, &s)| match b {
                Some((_, bs)) if bs >= s => b,
                _ => Some((i, s)),
            })
    }
    fn on_edge(&self, i: [usize; 3]) -> bool {
        (0..3).any(|a| i[a] == 0 || i[a] == 2 * self.sides[a])
    }
}

/// Which implementation scores the candidates. All compute the same score (the tests hold
/// them to it); they differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scorer {
    /// `f32`, rotation blocks per sample, AVX2 + FMA when the CPU has them: the default.
    #[default]
    Fast,
    /// The same algorithm without the AVX2 path (what a CPU without AVX2 runs).
    Portable,
    /// One candidate at a time, `f64`, `std` trigonometry, a two-pass Pearson: the
    /// definition, for benchmarks and checks (about a hundred times slower).
    Reference,
}

/// The grid search with its buffers, reused from frame to frame.
#[derive(Debug, Clone)]
pub struct GridMatcher {
    cfg: GridSearchConfig,
    scorer: Scorer,
    samples: Samples,
    order: Vec<usize>,
    centres: Vec<(usize, usize)>,
    rots: Vec<Rot>,
    coarse: Evaluated,
    fine: Evaluated,
    scratch: Vec<f32>,
    /// (AᵀA)⁻¹Aᵀ of the quadratic fit on the 3×3×3 neighbourhood of a peak.
    fit: SMatrix<f64, 10, 27>,
}

impl GridMatcher {
    pub fn new(cfg: GridSearchConfig) -> Result<Self, GridConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            scorer: Scorer::default(),
            samples: Samples::default(),
            order: Vec::new(),
            centres: Vec::new(),
            rots: Vec::new(),
            coarse: Evaluated::default(),
            fine: Evaluated::default(),
            scratch: Vec::new(),
            fit: quadratic_fit_matrix(),
        })
    }

    pub fn config(&self) -> &GridSearchConfig {
        &self.cfg
    }

    /// Score candidates with `scorer` from now on.
    pub fn set_scorer(&mut self, scorer: Scorer) {
        self.scorer = scorer;
    }

    pub fn scorer(&self) -> Scorer {
        self.scorer
    }

    /// Match `curr` against `prev` and its keypoints, searching around the platform step
    /// `initial`. Never panics and never returns NaN; see [`GridResult::status`].
    pub fn match_scans(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
    ) -> GridResult {
        self.search(prev, prev_keypoints, curr, initial, true)
    }

    /// Only the fine stage, around `initial` (re-centred as in [`GridMatcher::match_scans`]):
    /// for a match whose motion is already known to within the fine grid, such as a frame
    /// against its keyframe predicted by the frame-to-frame steps. Seed 001's fine grid is 729
    /// candidates against the coarse grid's 9261. Without the coarse surface there is no flatness or ambiguity test: the
    /// caller's prediction gates the result instead; a best still on the fine grid's edge is
    /// [`GridStatus::AtSearchBoundary`].
    pub fn refine_scans(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
    ) -> GridResult {
        self.search(prev, prev_keypoints, curr, initial, false)
    }

    fn search(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
        with_coarse: bool,
    ) -> GridResult {
        let initial = if [initial.x, initial.y, initial.yaw]
            .iter()
            .all(|v| v.is_finite())
        {
            initial
        } else {
            Se2::IDENTITY
        };
        if !same_mount(&prev.mount, &curr.mount) {
            return GridResult::failed(prev, curr, initial, GridStatus::MountMismatch);
        }
        let keypoints = self.build_samples(prev, prev_keypoints);
        if keypoints < self.cfg.min_keypoints {
            let mut r = GridResult::failed(prev, curr, initial, GridStatus::TooFewKeypoints);
            r.keypoints_used = keypoints as u32;
            return r;
        }
        let n_samples = self.samples.val.len();
        let min_n = ((self.cfg.min_overlap * n_samples as f64).ceil() as u32).max(2);
        let mount = prev.mount;
        let s0 = radar_step(&mount, &initial);
        let view = View::new(curr);

        // Coarse search: its surface also tells a flat or ambiguous match.
        let mut scored = 0;
        let mut coarse_peak = None;
        let mut centre = [s0.x, s0.y, s0.yaw];
        if with_coarse {
            let mut coarse = std::mem::take(&mut self.coarse);
            self.evaluate(&mut coarse, view, self.cfg.coarse, centre, min_n);
            scored = coarse.scores.len() as u32;
            let Some((cb, cbest)) = coarse.best() else {
                self.coarse = coarse;
                let mut r = GridResult::failed(prev, curr, initial, GridStatus::NoOverlap);
                r.keypoints_used = keypoints as u32;
                r.samples = n_samples as u32;
                r.candidates_scored = scored;
                return r;
            };
            let ci = coarse.coords(cb);
            let median = self.median_score(&coarse.scores);
            coarse_peak = Some(CoarsePeak {
                best: cbest,
                contrast: (cbest - median) as f64,
                second: self.second_peak(&coarse, ci),
                on_edge: coarse.on_edge(ci),
            });
            centre = coarse.candidate(ci);
            self.coarse = coarse;
        }

        // Fine search, re-centred while its best sits on its edge.
        let mut fine = std::mem::take(&mut self.fine);
        let mut fb;
        let mut recentres = 0;
        loop {
            self.evaluate(&mut fine, view, self.cfg.fine, centre, min_n);
            scored += fine.scores.len() as u32;
            fb = fine.best().map(|(i, s)| (fine.coords(i), s));
            match fb {
                Some((i, _)) if fine.on_edge(i) && recentres < self.cfg.max_fine_recentres => {
                    recentres += 1;
                    centre = fine.candidate(i);
                }
                _ => break,
            }
        }
        let (fi, fbest) = match fb {
            Some(b) => b,
            None => {
                self.fine = fine;
                let mut r = GridResult::failed(prev, curr, initial, GridStatus::NoOverlap);
                r.candidates_scored = scored;
                return r;
            }
        };
        let mut best = fine.candidate(fi);
        let mut best_score = fbest as f64;

        // Quadratic fit around the fine peak: refinement and curvature.
        let fit = if fine.on_edge(fi) {
            None
        } else {
            self.fit_peak(&fine, fi)
        };
        let mut refined = false;
        let mut status = GridStatus::Ok;
        let mut cov_radar = Matrix3::identity();
        match fit {
            Some((offset, neg_h)) => {
                let k_eff = keypoints.max(1) as f64;
                let kappa = 2.0 * (1.0 - best_score).max(1e-3) / k_eff;
                let inv = neg_h.try_inverse().unwrap_or_else(Matrix3::identity);
                let d = Matrix3::from_diagonal(&Vector3::from(fine.steps));
                // Scores are fitted in steps; back to metres and radians, plus the grid's
                // quantisation.
                cov_radar = d * (inv * kappa) * d
                    + Matrix3::from_diagonal(&Vector3::from(fine.steps.map(|s| s * s / 12.0)));
                if offset.iter().all(|o| o.abs() <= 1.0) {
                    let cand = [
                        best[0] + offset[0] * fine.steps[0],
                        best[1] + offset[1] * fine.steps[1],
                        best[2] + offset[2] * fine.steps[2],
                    ];
                    let s = self.score_radar(view, cand, min_n);
                    // Kept unless clearly worse: interpolation ripples the scores by about this
                    // much, and the fit averages them out.
                    if s.is_finite() && s as f64 >= best_score - REFINE_TOLERANCE {
                        best = cand;
                        best_score = s as f64;
                        refined = true;
                    }
                }
            }
            None => status = GridStatus::PoorlyConstrained,
        }
        let overlap = self.overlap(view, best);

        if best_score < self.cfg.min_score {
            status = GridStatus::LowScore;
        } else if let Some(c) = &coarse_peak {
            if c.contrast < self.cfg.min_contrast {
                status = GridStatus::Flat;
            } else if c
                .second
                .is_some_and(|s| ((c.best - s) as f64) < self.cfg.ambiguity_margin * c.contrast)
            {
                status = GridStatus::Ambiguous;
            } else if c.on_edge {
                status = GridStatus::AtSearchBoundary;
            }
        } else if fine.on_edge(fi) {
            status = GridStatus::AtSearchBoundary;
        }
        self.fine = fine;

        let radar = Se2 {
            x: best[0],
            y: best[1],
            yaw: wrap_angle(best[2]),
        };
        let (step, cov) = platform_step(&mount, &radar, &cov_radar);
        let cov = if cov.iter().all(|c| c.is_finite()) {
            cov
        } else {
            status = GridStatus::PoorlyConstrained;
            Matrix3::identity()
        };
        GridResult {
            from_stamp_ns: prev.stamp_ns,
            to_stamp_ns: curr.stamp_ns,
            step,
            covariance: cov,
            score: if best_score.is_finite() {
                best_score
            } else {
                0.0
            },
            contrast: coarse_peak.map_or(0.0, |c| c.contrast.max(0.0)),
            second_score: coarse_peak
                .and_then(|c| c.second)
                .map_or(-1.0, |s| s as f64),
            keypoints_used: keypoints as u32,
            samples: n_samples as u32,
            samples_overlapping: overlap,
            candidates_scored: scored + refined as u32,
            refined,
            status,
        }
    }

    /// Pearson score of one platform step (`None` without enough overlap or keypoints):
    /// for checks, and for verifying a loop closure's relative pose.
    pub fn score(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        step: Se2,
    ) -> Option<f64> {
        if !same_mount(&prev.mount, &curr.mount) {
            return None;
        }
        let k = self.build_samples(prev, prev_keypoints);
        if k == 0 {
            return None;
        }
        let min_n = ((self.cfg.min_overlap * self.samples.val.len() as f64).ceil() as u32).max(2);
        let s = radar_step(&prev.mount, &step);
        let v = self.score_radar(View::new(curr), [s.x, s.y, s.yaw], min_n);
        v.is_finite().then_some(v as f64)
    }

    /// Select keypoints (finite, inside the previous scan, distinct cells, strongest first)
    /// and collect their ROI samples. Returns the keypoints used.
    fn build_samples(&mut self, prev: &Scan, kps: &[Detection]) -> usize {
        let g = prev.geometry;
        self.order.clear();
        self.order.extend(
            (0..kps.len())
                .filter(|&i| kps[i].range_m.is_finite() && kps[i].azimuth_rad.is_finite()),
        );
        // Strongest first; NaN powers last.
        self.order.sort_by(|&a, &b| {
            let (pa, pb) = (kps[a].power_db, kps[b].power_db);
            let key = |p: f32| if p.is_finite() { p } else { f32::NEG_INFINITY };
            key(pb).total_cmp(&key(pa))
        });
        let cap = if self.cfg.max_keypoints == 0 {
            usize::MAX
        } else {
            self.cfg.max_keypoints
        };
        let (hr, ha) = (
            self.cfg.roi_half_range_bins as isize,
            self.cfg.roi_half_azimuth_bins as isize,
        );
        self.centres.clear();
        let s = &mut self.samples;
        s.px.clear();
        s.py.clear();
        s.h2.clear();
        s.val.clear();
        let want = self.cfg.roi_cells() * cap.min(kps.len());
        s.px.reserve(want);
        s.py.reserve(want);
        s.h2.reserve(want);
        s.val.reserve(want);
        let max_el = self.cfg.max_elevation_deg.to_radians();
        for &i in &self.order {
            if self.centres.len() >= cap {
                break;
            }
            let kp = &kps[i];
            let (Some(rb), Some(ab)) = (
                g.bin_of_range(kp.range_m as f64),
                g.bin_of_angle(kp.azimuth_rad as f64),
            ) else {
                continue;
            };
            let centre = (rb.round() as usize, ab.round() as usize);
            // Two keypoints on one cell (neighbouring Doppler bins) would count its ROI twice.
            if self.centres.contains(&centre) {
                continue;
            }
            self.centres.push(centre);
            let el = kp.elevation_rad as f64;
            let h = if el.is_finite() && el.abs() <= max_el {
                kp.range_m as f64 * el.sin()
            } else {
                0.0
            };
            for dr in -hr..=hr {
                let r = centre.0 as isize + dr;
                // Bin 0 is the radar's own position: every azimuth collapses there.
                if r < 1 || r >= g.n_range as isize {
                    continue;
                }
                let range = r as f64 * g.range_bin_m;
                for da in -ha..=ha {
                    let a = centre.1 as isize + da;
                    if a < 0 || a >= g.n_azimuth as isize {
                        continue;
                    }
                    let th = g.angle_of_bin(a as f64);
                    let (x, y) = if h == 0.0 {
                        (range * th.cos(), range * th.sin())
                    } else {
                        // The ground point that appears at (range, th) from height h.
                        let ground2 = range * range - h * h;
                        if ground2 <= 0.0 {
                            continue;
                        }
                        let y = range * th.sin();
                        let x2 = ground2 - y * y;
                        if x2 < 0.0 {
                            continue;
                        }
                        (x2.sqrt(), y)
                    };
                    s.px.push(x as f32);
                    s.py.push(y as f32);
                    s.h2.push((h * h) as f32);
                    s.val.push(prev.grid[r as usize * prev.stride + a as usize]);
                }
            }
        }
        self.centres.len()
    }

    /// Score every candidate of `grid` centred on the radar step `centre`.
    fn evaluate(
        &mut self,
        out: &mut Evaluated,
        view: View,
        grid: SearchGrid,
        centre: [f64; 3],
        min_n: u32,
    ) {
        let (st, sr) = grid.sides();
        out.centre = centre;
        out.steps = [grid.step_m, grid.step_m, grid.step_deg.to_radians()];
        out.sides = [st, st, sr];
        let d = out.dims();
        out.scores.resize(d[0] * d[1] * d[2], f32::NEG_INFINITY);
        self.rots.clear();
        for k in 0..d[2] {
            let th = centre[2] + (k as f64 - sr as f64) * out.steps[2];
            self.rots.push(rot(th, &view));
        }
        let (rots, samples, scorer) = (&self.rots, &self.samples, self.scorer);
        let ev = &*out;
        let (c0, steps, sides) = (ev.centre, ev.steps, ev.sides);
        out.scores
            .par_chunks_mut(d[2])
            .enumerate()
            .for_each(|(t, o)| {
                let (ix, iy) = (t / d[1], t % d[1]);
                let c = [
                    c0[0] + (ix as f64 - sides[0] as f64) * steps[0],
                    c0[1] + (iy as f64 - sides[1] as f64) * steps[1],
                ];
                score_with(scorer, &view, samples, c, rots, min_n, o);
            });
    }

    fn score_radar(&self, view: View, cand: [f64; 3], min_n: u32) -> f32 {
        let r = [rot(cand[2], &view)];
        let mut o = [f32::NEG_INFINITY];
        let c = [cand[0], cand[1]];
        score_with(self.scorer, &view, &self.samples, c, &r, min_n, &mut o);
        o[0]
    }

    /// ROI samples inside the current scan at a candidate (for diagnostics).
    fn overlap(&self, view: View, cand: [f64; 3]) -> u32 {
        let r = rot(cand[2], &view);
        let (c, s) = (r.cos as f32, r.sin as f32);
        let (inv_range_bin, max_rb) = (view.inv_range_bin as f32, view.max_rb as f32);
        let (first, inv_step, max_ab) =
            (view.first as f32, view.inv_step as f32, view.max_ab as f32);
        let mut n = 0;
        let sm = &self.samples;
        for ((&px, &py), &h2) in sm.px.iter().zip(&sm.py).zip(&sm.h2) {
            let (dx, dy) = (px - cand[0] as f32, py - cand[1] as f32);
            let rr = (dx * dx + dy * dy + h2).sqrt();
            let rb = rr * inv_range_bin;
            if rb.is_nan() || rb > max_rb || rr <= 0.0 {
                continue;
            }
            let ab = if view.sine {
                if dx * c + dy * s < 0.0 {
                    continue;
                }
                ((dy * c - dx * s) / rr - first) * inv_step
            } else if h2 == 0.0 {
                (fast_atan2(dy, dx) - first) * inv_step - r.shift_bins as f32
            } else {
                let (x, y) = (dx * c + dy * s, dy * c - dx * s);
                if x < 0.0 {
                    continue;
                }
                ((y / rr).asin() - first) * inv_step
            };
            if ab >= 0.0 && ab <= max_ab {
                n += 1;
            }
        }
        n
    }

    fn median_score(&mut self, scores: &[f32]) -> f32 {
        self.scratch.clear();
        self.scratch
            .extend(scores.iter().copied().filter(|s| s.is_finite()));
        if self.scratch.is_empty() {
            return 0.0;
        }
        let k = self.scratch.len() / 2;
        *self.scratch.select_nth_unstable_by(k, f32::total_cmp).1
    }

    /// The best local maximum (26-neighbourhood) of the coarse scores farther than the
    /// separation from the peak.
    fn second_peak(&self, ev: &Evaluated, peak: [usize; 3]) -> Option<f32> {
        let sep = self.cfg.ambiguity_separation_steps;
        let d = ev.dims();
        let mut second: Option<f32> = None;
        for (flat, &s) in ev.scores.iter().enumerate() {
            if !s.is_finite() || second.is_some_and(|b| s <= b) {
                continue;
            }
            let i = ev.coords(flat);
            if (0..3).all(|a| i[a].abs_diff(peak[a]) <= sep) {
                continue;
            }
            let mut is_max = true;
            'n: for dx in -1isize..=1 {
                for dy in -1isize..=1 {
                    for dz in -1isize..=1 {
                        if dx == 0 && dy == 0 && dz == 0 {
                            continue;
                        }
                        let j = [i[0] as isize + dx, i[1] as isize + dy, i[2] as isize + dz];
                        if (0..3).any(|a| j[a] < 0 || j[a] >= d[a] as isize) {
                            continue;
                        }
                        let n = ev.scores[ev.index(j.map(|v| v as usize))];
                        if n > s {
                            is_max = false;
                            break 'n;
                        }
                    }
                }
            }
            if is_max {
                second = Some(s);
            }
        }
        second
    }

    /// Least-squares quadratic on the 3×3×3 neighbourhood of an interior peak, in step
    /// units: the offset of its maximum and −Hessian (positive definite, else `None`).
    fn fit_peak(&self, ev: &Evaluated, i: [usize; 3]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let mut y = SVector::<f64, 27>::zeros();
        let mut k = 0;
        for dx in 0..3 {
            for dy in 0..3 {
                for dz in 0..3 {
                    let s = ev.scores[ev.index([i[0] + dx - 1, i[1] + dy - 1, i[2] + dz - 1])];
                    if !s.is_finite() {
                        return None;
                    }
                    y[k] = s as f64;
                    k += 1;
                }
            }
        }
        let p = self.fit * y;
        // s = c + gᵀu + a_xx x² + a_yy y² + a_zz z² + a_xy xy + a_xz xz + a_yz yz
        let g = Vector3::new(p[1], p[2], p[3]);
        let h = Matrix3::new(
            2.0 * p[4],
            p[7],
            p[8],
            p[7],
            2.0 * p[5],
            p[9],
            p[8],
            p[9],
            2.0 * p[6],
        );
        let neg_h = -h;
        let eig = neg_h.symmetric_eigen();
        // Curvature per step² below this is indistinguishable from a flat direction.
        if !eig.eigenvalues.iter().all(|&e| e.is_finite() && e > 1e-4) {
            return None;
        }
        let inv = neg_h.try_inverse()?;
        Some((inv * g, neg_h))
    }
}

/// Score the rotations `rots` of the radar translation `c` with `scorer` into `out`.
fn score_with(
    scorer: Scorer,
    view: &View,
    samples: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [f32],
) {
    match scorer {
        Scorer::Fast => kernel::score_translation(view, samples, c, rots, min_n, out),
        Scorer::Portable => {
            kernel::score_translation_on(kernel::Path::Portable, view, samples, c, rots, min_n, out)
        }
        Scorer::Reference => {
            for (r, o) in rots.iter().zip(out.iter_mut()) {
                *o = kernel::reference_score(view, samples, [c[0], c[1], r.theta], min_n) as f32;
            }
        }
    }
}

fn rot(theta: f64, view: &View) -> Rot {
    Rot {
        theta,
        cos: theta.cos(),
        sin: theta.sin(),
        shift_bins: theta * view.inv_step,
    }
}

fn same_mount(a: &Se2, b: &Se2) -> bool {
    (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9 && wrap_angle(a.yaw - b.yaw).abs() < 1e-9
}

/// Design pseudo-inverse of the quadratic fit on {−1, 0, 1}³ (basis 1, x, y, z, x², y², z²,
/// xy, xz, yz; the same order as `fit_peak` reads the scores).
fn quadratic_fit_matrix() -> SMatrix<f64, 10, 27> {
    let mut a = SMatrix::<f64, 27, 10>::zeros();
    let mut k = 0;
    for x in -1..=1 {
        for y in -1..=1 {
            for z in -1..=1 {
                let (x, y, z) = (x as f64, y as f64, z as f64);
                let row = [1.0, x, y, z, x * x, y * y, z * z, x * y, x * z, y * z];
                for (c, v) in row.iter().enumerate() {
                    a[(k, c)] = *v;
                }
                k += 1;
            }
        }
    }
    let ata = a.transpose() * a;
    // Full rank on this design; the identity fallback is never reached.
    let inv = ata
        .try_inverse()
        .unwrap_or_else(SMatrix::<f64, 10, 10>::identity);
    inv * a.transpose()
}

/// The radar's own motion for a platform step: `M⁻¹ T M`.
fn radar_step(mount: &Se2, platform: &Se2) -> Se2 {
    mount.inverse().compose(platform).compose(mount)
}

/// The platform step `M S M⁻¹` of a radar motion `S`, and its covariance through the
/// Jacobian (translation `R(μ) c + (I − R(θ)) m`, yaw `θ`).
fn platform_step(mount: &Se2, radar: &Se2, cov: &Matrix3<f64>) -> (Se2, Matrix3<f64>) {
    let step = mount.compose(radar).compose(&mount.inverse());
    let (sm, cm) = mount.yaw.sin_cos();
    let (st, ct) = radar.yaw.sin_cos();
    let (mx, my) = (mount.x, mount.y);
    let j = Matrix3::new(
        cm,
        -sm,
        st * mx + ct * my,
        sm,
        cm,
        -ct * mx + st * my,
        0.0,
        0.0,
        1.0,
    );
    (step, j * cov * j.transpose())
}

/// One-off grid search (allocates its buffers; keep a [`GridMatcher`] for a stream).
pub fn match_scans(
    prev: &Scan,
    prev_keypoints: &[Detection],
    curr: &Scan,
    initial: Se2,
    cfg: &GridSearchConfig,
) -> Result<GridResult, GridConfigError> {
    Ok(GridMatcher::new(cfg.clone())?.match_scans(prev, prev_keypoints, curr, initial))
}

// ---------------------------------------------------------------------------------------
// Frame-to-frame driver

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
        let curr = match self.spare.take() {
            Some(mut s) => match s.load_message(header, power, self.mount, &self.cfg.grid) {
                Ok(()) => s,
                Err(e) => {
                    self.spare = Some(s);
                    return Err(e.into());
                }
            },
            None => Scan::from_message(header, power, self.mount, &self.cfg.grid)?,
        };
        let velocity = if self.cfg.doppler.enabled {
            doppler_velocity(keypoints, &self.cfg.doppler)
        } else {
            None
        };
        let Some(prev) = self.prev.take() else {
            self.prev = Some(curr);
            self.prev_keypoints.clear();
            self.prev_keypoints.extend_from_slice(keypoints);
            self.prev_velocity = velocity;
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
            estimate.step = self.keyframe_step(&curr, keypoints, grid.step, &grid.covariance);
        }
        let odometry = self.odo.integrate(&estimate);
        self.spare = Some(prev);
        self.prev = Some(curr);
        self.prev_keypoints.clear();
        self.prev_keypoints.extend_from_slice(keypoints);
        self.prev_velocity = velocity;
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

/// Synthetic polar scenes for tests, benchmarks and examples: point-like blobs rendered
/// straight into a range-azimuth map (no signal model), with exponential speckle noise.
pub mod synthetic {
    use super::ScanGeometry;
    use egoradar_types::msg::Detection;
    use egoradar_types::Se2;

    /// A point reflector in the world frame; `power` is its linear power at 1 m.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Blob {
        pub x_m: f64,
        pub y_m: f64,
        /// Height above the radar (negative: below). Seen at its slant range and at the
        /// azimuth a linear array gives it, asin(sin β · cos el).
        pub z_m: f64,
        pub power: f64,
    }

    /// Gaussian point-spread function of the map, in range and azimuth.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Psf {
        pub range_sigma_m: f64,
        pub azimuth_sigma_rad: f64,
    }

    fn splitmix(mut z: u64) -> u64 {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Where a world point appears in the radar frame of a platform at `pose`.
    /// Slant range, map azimuth and elevation (behind the radar: an azimuth beyond ±90°).
    fn in_radar(mount: Se2, pose: Se2, b: &Blob) -> (f64, f64, f64) {
        let q = pose
            .compose(&mount)
            .inverse()
            .transform_point([b.x_m, b.y_m]);
        if b.z_m == 0.0 {
            return (q[0].hypot(q[1]), q[1].atan2(q[0]), 0.0);
        }
        let r = (q[0] * q[0] + q[1] * q[1] + b.z_m * b.z_m).sqrt();
        let az = if q[0] >= 0.0 {
            (q[1] / r).asin()
        } else {
            std::f64::consts::PI
        };
        (r, az, (b.z_m / r).asin())
    }

    /// Blobs over a noise floor of mean `noise_power`.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Scene {
        pub blobs: Vec<Blob>,
        pub psf: Psf,
        pub noise_power: f64,
    }

    impl Scene {
        /// Render the scene seen from the platform at `pose` into linear power
        /// `[range][azimuth]` (R⁻⁴ spreading, seeded speckle).
        pub fn render(
            &self,
            g: &ScanGeometry,
            mount: Se2,
            pose: Se2,
            seed: u64,
            out: &mut Vec<f32>,
        ) {
            self.render_with_gain(g, mount, pose, seed, 0.0, out)
        }

        /// [`Scene::render`] through an antenna whose two-way power gain is `cos^q(θ)` at
        /// azimuth θ (a radar's element pattern: fixed in the radar frame, so it does not
        /// move with the scene when the platform turns). `q = 0` is [`Scene::render`].
        pub fn render_with_gain(
            &self,
            g: &ScanGeometry,
            mount: Se2,
            pose: Se2,
            seed: u64,
            gain_cos_power: f64,
            out: &mut Vec<f32>,
        ) {
            let (nr, na, psf) = (g.n_range, g.n_azimuth, self.psf);
            out.clear();
            out.resize(nr * na, 0.0);
            let az: Vec<f64> = (0..na).map(|a| g.angle_of_bin(a as f64)).collect();
            let gain: Vec<f64> = az
                .iter()
                .map(|a| a.cos().max(0.0).powf(gain_cos_power))
                .collect();
            for b in &self.blobs {
                let (r, th, _) = in_radar(mount, pose, b);
                if th.abs() > std::f64::consts::FRAC_PI_2 || r < g.range_bin_m {
                    continue;
                }
                let amp = b.power / r.max(0.5).powi(4);
                let reach = (4.0 * psf.range_sigma_m / g.range_bin_m).ceil() as isize;
                let rc = (r / g.range_bin_m).round() as isize;
                for ri in (rc - reach).max(0)..=(rc + reach).min(nr as isize - 1) {
                    let dr = (ri as f64 * g.range_bin_m - r) / psf.range_sigma_m;
                    let wr = (-0.5 * dr * dr).exp();
                    let row = &mut out[ri as usize * na..(ri as usize + 1) * na];
                    for ((v, &a), &ga) in row.iter_mut().zip(&az).zip(&gain) {
                        let da = (a - th) / psf.azimuth_sigma_rad;
                        if da.abs() < 5.0 {
                            *v += (amp * ga * wr * (-0.5 * da * da).exp()) as f32;
                        }
                    }
                }
            }
            for (i, v) in out.iter_mut().enumerate() {
                let u = (splitmix(seed ^ splitmix(i as u64)) >> 11) as f64 / (1u64 << 53) as f64;
                *v += (-(1.0 - u).ln() * self.noise_power) as f32;
            }
        }

        /// The blobs visible from `pose` as keypoints (radar-frame range and azimuth,
        /// `base_link` x and y, power in dB), in the order given.
        pub fn keypoints(&self, g: &ScanGeometry, mount: Se2, pose: Se2) -> Vec<Detection> {
            keypoints(g, mount, pose, &self.blobs)
        }
    }

    /// The blobs visible from `pose` as keypoints (radar-frame range and azimuth,
    /// `base_link` x and y, power in dB), in the order given.
    fn keypoints(g: &ScanGeometry, mount: Se2, pose: Se2, blobs: &[Blob]) -> Vec<Detection> {
        blobs
            .iter()
            .filter_map(|b| {
                let (r, th, el) = in_radar(mount, pose, b);
                g.bin_of_range(r)?;
                let ab = g.bin_of_angle(th)?;
                let p = pose.inverse().transform_point([b.x_m, b.y_m]);
                let power = b.power / r.max(0.5).powi(4);
                Some(Detection {
                    range_m: r as f32,
                    azimuth_rad: th as f32,
                    x_m: p[0] as f32,
                    y_m: p[1] as f32,
                    power_db: (10.0 * power.log10()) as f32,
                    range_bin: (r / g.range_bin_m) as f32,
                    azimuth_bin: ab as f32,
                    elevation_rad: el as f32,
                    ..Default::default()
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let a = i as f32 * std::f32::consts::PI / 1000.0 - std::f32::consts::PI;
            for r in [0.01f32, 1.0, 37.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let e = wrap_angle((fast_atan2(y, x) - y.atan2(x)) as f64).abs() as f32;
                worst = worst.max(e);
            }
        }
        assert!(worst < 2e-5, "worst {worst}");
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
    }

    #[test]
    fn mount_round_trip_and_jacobian() {
        let m = Se2::new(0.3, -0.1, 0.2);
        let t = Se2::new(0.4, 0.05, 0.08);
        let s = radar_step(&m, &t);
        let (back, _) = platform_step(&m, &s, &Matrix3::zeros());
        assert!((back.x - t.x).abs() < 1e-12 && (back.y - t.y).abs() < 1e-12);
        assert!((back.yaw - t.yaw).abs() < 1e-12);
        // Jacobian against finite differences.
        let cov = Matrix3::new(1e-4, 1e-5, 2e-6, 1e-5, 2e-4, 0.0, 2e-6, 0.0, 3e-5);
        let (_, c) = platform_step(&m, &s, &cov);
        let f = |v: [f64; 3]| {
            let (p, _) = platform_step(
                &m,
                &Se2 {
                    x: v[0],
                    y: v[1],
                    yaw: v[2],
                },
                &Matrix3::zeros(),
            );
            [p.x, p.y, p.yaw]
        };
        let mut j = Matrix3::zeros();
        let h = 1e-7;
        for k in 0..3 {
            let mut a = [s.x, s.y, s.yaw];
            let mut b = a;
            a[k] += h;
            b[k] -= h;
            let (fa, fb) = (f(a), f(b));
            for r in 0..3 {
                j[(r, k)] = (fa[r] - fb[r]) / (2.0 * h);
            }
        }
        assert!((c - j * cov * j.transpose()).norm() < 1e-10);
    }

    /// Mean ratio of estimated to true yaw over pure rotations of 3–7° (either way) of
    /// random scenes rendered through a two-way `cos^q` element pattern, and the RMS yaw
    /// error, degrees.
    fn turn_ratio(q: f64, cfg: &GridSearchConfig, scenes: u64) -> (f64, f64) {
        use super::synthetic::{Blob, Psf, Scene};
        let g = ScanGeometry::new(
            256,
            181,
            0.078,
            AzimuthGrid::UniformAngle {
                first_rad: -90f64.to_radians(),
                step_rad: 1f64.to_radians(),
            },
        )
        .unwrap();
        let mut m = GridMatcher::new(cfg.clone()).unwrap();
        let mut s = 12345u64;
        let mut rnd = |lo: f64, hi: f64| {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            lo + (hi - lo) * ((s >> 11) as f64 / (1u64 << 53) as f64)
        };
        let (mut ratio, mut sq, mut n) = (0.0, 0.0, 0);
        for k in 0..scenes {
            let scene = Scene {
                blobs: (0..60)
                    .map(|_| Blob {
                        x_m: rnd(1.5, 16.0),
                        y_m: rnd(-12.0, 12.0),
                        z_m: 0.0,
                        power: 10f64.powf(rnd(4.0, 6.5)),
                    })
                    .collect(),
                psf: Psf {
                    range_sigma_m: 0.09,
                    azimuth_sigma_rad: 2.5f64.to_radians(),
                },
                noise_power: 1.0,
            };
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            let yaw = sign * rnd(3.0, 7.0).to_radians();
            let mut p = Vec::new();
            scene.render_with_gain(&g, Se2::IDENTITY, Se2::IDENTITY, 2 * k, q, &mut p);
            let prev = Scan::from_power(g, 0, &p, Se2::IDENTITY, cfg).unwrap();
            let turned = Se2::new(0.0, 0.0, yaw);
            scene.render_with_gain(&g, Se2::IDENTITY, turned, 2 * k + 1, q, &mut p);
            let curr = Scan::from_power(g, 1, &p, Se2::IDENTITY, cfg).unwrap();
            let kps = scene.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
            let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
            assert!(r.is_valid(), "{r:?}");
            ratio += r.step.yaw / yaw;
            sq += (r.step.yaw - yaw).to_degrees().powi(2);
            n += 1;
        }
        (ratio / n as f64, (sq / n as f64).sqrt())
    }

    /// The known bias behind the warehouse flights' turn underestimate: an element pattern
    /// fixed in the radar frame shrinks pure turns on synthetic scans (measured with 64
    /// scenes: ×1.007 without a pattern, ×0.969 with cos², ×0.944 with cos⁴). Slow (a few
    /// hundred grid searches), so on demand: `cargo test --release -p egoradar-matcher --lib
    /// turn_bias -- --ignored --nocapture`. When a fix lands, the bounds below tighten.
    #[test]
    #[ignore = "slow: a few hundred grid searches; documents a known bias"]
    fn turn_bias_from_an_element_pattern() {
        let cfg = GridSearchConfig::default();
        let ratios: Vec<f64> = [0.0, 2.0, 4.0]
            .iter()
            .map(|&q| {
                let (ratio, rms) = turn_ratio(q, &cfg, 64);
                println!(
                    "two-way cos^{q} pattern: estimated / true turn {ratio:.4}, rms {rms:.3}°"
                );
                ratio
            })
            .collect();
        assert!((ratios[0] - 1.0).abs() < 0.02, "no pattern: {}", ratios[0]);
        assert!(ratios[1] < ratios[0] && ratios[2] < ratios[1], "{ratios:?}");
    }

    #[test]
    fn quadratic_fit_recovers_a_known_peak() {
        let m = GridMatcher::new(GridSearchConfig::default()).unwrap();
        let mut ev = Evaluated {
            centre: [0.0; 3],
            steps: [1.0; 3],
            sides: [1, 1, 1],
            scores: vec![0.0; 27],
        };
        let peak = Vector3::new(0.3, -0.2, 0.1);
        let a = Matrix3::new(0.5, 0.1, 0.0, 0.1, 0.4, 0.05, 0.0, 0.05, 0.3);
        for f in 0..27 {
            let i = ev.coords(f);
            let u = Vector3::new(i[0] as f64 - 1.0, i[1] as f64 - 1.0, i[2] as f64 - 1.0) - peak;
            ev.scores[f] = (0.9 - (u.transpose() * a * u)[0]) as f32;
        }
        let (off, neg_h) = m.fit_peak(&ev, [1, 1, 1]).unwrap();
        assert!((off - peak).norm() < 1e-5, "{off}");
        assert!((neg_h - 2.0 * a).norm() < 1e-5);
    }
}
