//! Configuration of the grid search: the search grids, the ROI, the score's intensity.

use serde::{Deserialize, Serialize};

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
    pub(super) fn sides(&self) -> (usize, usize) {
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
    /// Coarse searches re-centred on the turn of their best while it lies on the edge of the
    /// turns searched. Off (0) by default: on the tuning seeds 1–3 of the scenario suite one
    /// re-centre took g-dense-loop from ATE_yaw 4.05° to 1.30° (a constant-velocity turn
    /// carried 9° past a corner's end) and wc-sparse-eight from 71° to 29°, but g-sparse-scurve
    /// from 1.21° to 3.09° (a false peak past the edge of a sparse scene); on the held-out
    /// seeds 4–6 it left g-dense-loop as it was (1.90° → 1.89°) and took wc-sparse-eight from
    /// 28.3° to 49.7°.
    pub max_coarse_recentres: u32,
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
            max_coarse_recentres: 0,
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

    pub(super) fn roi_cells(&self) -> usize {
        (2 * self.roi_half_range_bins + 1) * (2 * self.roi_half_azimuth_bins + 1)
    }
}
