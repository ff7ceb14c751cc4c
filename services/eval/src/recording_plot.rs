//! One figure of a recorded run, drawn from plain decoded data (no MCAP here; the
//! `egoradar plot` command decodes a recording into a [`RecordingData`]):
//!
//! 1. the map: the estimated trajectory over the ground truth in `odom` (or `map` after loop
//!    closure), with every frame's detections placed in the world by the estimated pose of
//!    their frame — the pillars or shelves the radar saw — and the field of view of the frame
//!    shown in panel 2;
//! 2. the range-azimuth spectrum P(R, θ) of one frame as a heatmap in dB, with a colour bar
//!    and that frame's detections on top (azimuth positive to the left, as in `base_link`, so
//!    the picture is the scene as seen from behind the radar);
//! 3. the absolute position error over time, when there is ground truth.

use crate::metrics::{evaluate_detailed, EvalError, EvalOptions, Evaluation};
use crate::plot::{
    chart_on, draw_errors, equal_aspect, legend, plot_err, render_png, text_on, tick, Area, Axes,
    Chart, PlotStyle, TextMode, FONT_FAMILY,
};
use egoradar_types::msg::{AZIMUTH_GRID_UNIFORM_ANGLE, AZIMUTH_GRID_UNIFORM_SINE};
use egoradar_types::{Se2, TumPose};
use plotters::prelude::*;
use std::path::Path;

/// Smallest figure the panels fit in.
pub const MIN_WIDTH: u32 = 480;
pub const MIN_HEIGHT: u32 = 360;
/// Largest side of a figure (the image is drawn in memory first).
pub const MAX_SIDE: u32 = 8192;

#[derive(Debug, thiserror::Error)]
pub enum RecordingPlotError {
    #[error(
        "nothing to plot: the recording has no estimated trajectory (topics trajectory, \
         odometry) and no ground truth"
    )]
    Empty,
    #[error("the recording has no range-azimuth maps (topic range_azimuth) to show frame {0}")]
    NoRangeAzimuth(i64),
    #[error(
        "range-azimuth frame {requested} does not exist: the recording has {frames} \
         (0..{frames} from the start, -1..=-{frames} from the end)"
    )]
    FrameOutOfRange { requested: i64, frames: usize },
    #[error("range-azimuth map: {0}")]
    BadMap(String),
    #[error(
        "figure size {width}x{height} px is outside {MIN_WIDTH}x{MIN_HEIGHT} to \
         {MAX_SIDE}x{MAX_SIDE}"
    )]
    BadSize { width: u32, height: u32 },
    #[error("option `{0}`: {1}")]
    Option(&'static str, String),
    #[error(transparent)]
    Eval(#[from] EvalError),
}

/// One detection (or keypoint, or track) in `base_link`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarPoint {
    pub x_m: f64,
    pub y_m: f64,
    pub range_m: f64,
    pub azimuth_rad: f64,
    /// Signal-to-noise ratio, dB, when the source gives one.
    pub snr_db: Option<f64>,
}

impl RadarPoint {
    /// A point at `range_m`, `azimuth_rad` (positive to the left of boresight).
    pub fn polar(range_m: f64, azimuth_rad: f64) -> Self {
        Self {
            x_m: range_m * azimuth_rad.cos(),
            y_m: range_m * azimuth_rad.sin(),
            range_m,
            azimuth_rad,
            snr_db: None,
        }
    }

    /// Whether the point passes `min_snr_db` (a point without an SNR always does).
    pub fn passes(&self, min_snr_db: Option<f64>) -> bool {
        match (min_snr_db, self.snr_db) {
            (Some(min), Some(snr)) => snr >= min,
            _ => true,
        }
    }
}

/// The points of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    pub stamp_ns: u64,
    pub points: Vec<RadarPoint>,
}

/// The azimuth axis of a range-azimuth map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AzimuthGrid {
    /// Bin `j` at `first + j·step` rad.
    Angle { first_rad: f64, step_rad: f64 },
    /// Bin `j` at `asin(first + j·step)` (an FFT beamformer's grid).
    Sine { first: f64, step: f64 },
}

impl AzimuthGrid {
    /// From a `RangeAzimuthHeader`'s `azimuth_grid`, `azimuth_first` and `azimuth_step`.
    pub fn from_header(kind: u32, first: f64, step: f64) -> Result<Self, RecordingPlotError> {
        match kind {
            AZIMUTH_GRID_UNIFORM_ANGLE => Ok(Self::Angle {
                first_rad: first,
                step_rad: step,
            }),
            AZIMUTH_GRID_UNIFORM_SINE => Ok(Self::Sine { first, step }),
            k => Err(RecordingPlotError::BadMap(format!(
                "unknown azimuth grid kind {k}"
            ))),
        }
    }

    /// Lower and upper edge of bin `j`, rad.
    pub fn edges_rad(&self, j: usize) -> (f64, f64) {
        let j = j as f64;
        match *self {
            Self::Angle {
                first_rad,
                step_rad,
            } => {
                let c = first_rad + j * step_rad;
                let (a, b) = (c - 0.5 * step_rad, c + 0.5 * step_rad);
                (a.min(b), a.max(b))
            }
            Self::Sine { first, step } => {
                let c = first + j * step;
                let s = |v: f64| v.clamp(-1.0, 1.0).asin();
                let (a, b) = (s(c - 0.5 * step), s(c + 0.5 * step));
                (a.min(b), a.max(b))
            }
        }
    }
}

/// P(R, θ) of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeAzimuthMap {
    pub stamp_ns: u64,
    pub n_range: usize,
    pub n_azimuth: usize,
    /// Range of bin `i` is `i · range_bin_m`.
    pub range_bin_m: f64,
    pub grid: AzimuthGrid,
    /// `[range][azimuth]`, linear power.
    pub power: Vec<f32>,
}

impl RangeAzimuthMap {
    pub fn validate(&self) -> Result<(), RecordingPlotError> {
        let bad = |s: String| Err(RecordingPlotError::BadMap(s));
        if self.n_range == 0 || self.n_azimuth == 0 {
            return bad(format!("{} x {} cells", self.n_range, self.n_azimuth));
        }
        if self.power.len() != self.n_range * self.n_azimuth {
            return bad(format!(
                "{} values for {} x {} cells",
                self.power.len(),
                self.n_range,
                self.n_azimuth
            ));
        }
        if !(self.range_bin_m.is_finite() && self.range_bin_m > 0.0) {
            return bad(format!("range bin {} m", self.range_bin_m));
        }
        let step = match self.grid {
            AzimuthGrid::Angle {
                first_rad,
                step_rad,
            } => [first_rad, step_rad],
            AzimuthGrid::Sine { first, step } => [first, step],
        };
        if !step.iter().all(|v| v.is_finite()) || step[1] == 0.0 {
            return bad(format!("azimuth grid {:?}", self.grid));
        }
        Ok(())
    }

    /// Azimuth extent of the grid, rad (lowest edge, highest edge).
    pub fn azimuth_extent_rad(&self) -> (f64, f64) {
        let (a0, a1) = self.grid.edges_rad(0);
        let (b0, b1) = self.grid.edges_rad(self.n_azimuth.saturating_sub(1));
        (a0.min(b0), a1.max(b1))
    }
}

/// The range-azimuth frame to show: which of how many, and its detections.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeAzimuthFrame {
    pub index: usize,
    pub frames: usize,
    pub map: RangeAzimuthMap,
    pub detections: Vec<RadarPoint>,
}

/// Reference frame of the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimateFrame {
    Odom,
    /// After loop closure; `odometry` then holds the estimate before it.
    Map,
}

/// Everything the figure shows, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingData {
    pub ground_truth: Vec<TumPose>,
    /// The best estimate (in `map` after loop closure, else in `odom`), sorted by time.
    pub estimate: Vec<TumPose>,
    pub estimate_frame: EstimateFrame,
    /// The odometry before loop closure (empty when it is the estimate itself).
    pub odometry: Vec<TumPose>,
    /// Points of every frame in `base_link`, placed in the world by `estimate`.
    pub scans: Vec<Scan>,
    /// What the scans are (`detections`, `keypoints`, `tracks`), for the legend.
    pub scans_name: String,
    pub range_azimuth: Option<RangeAzimuthFrame>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RecordingPlotOptions {
    pub width: u32,
    pub height: u32,
    pub text: TextMode,
    pub title: String,
    /// Dynamic range of the heatmap below its strongest cell, dB.
    pub db_range: f64,
    /// Range shown in the heatmap (default: the whole map).
    pub max_range_m: Option<f64>,
    /// Largest time difference between a scan and the pose that places it, s.
    pub max_time_diff_s: f64,
    /// Points (map and heatmap overlay) weaker than this are not drawn, dB.
    pub min_snr_db: Option<f64>,
}

impl Default for RecordingPlotOptions {
    fn default() -> Self {
        Self {
            width: 1600,
            height: 1000,
            text: TextMode::Auto,
            title: String::new(),
            db_range: 40.0,
            max_range_m: None,
            max_time_diff_s: 0.01,
            min_snr_db: None,
        }
    }
}

/// Pixel geometry of the heatmap in the PNG, for tests and callers that annotate it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeatmapGeometry {
    /// Pixel of the chart's corner (left azimuth edge, range 0) and of the opposite corner.
    pub px_left_bottom: (i32, i32),
    pub px_right_top: (i32, i32),
    /// Azimuth at the left and right edge, deg (left is positive: `base_link` y left).
    pub azimuth_left_deg: f64,
    pub azimuth_right_deg: f64,
    pub range_max_m: f64,
    /// The colour scale: `db_low` and below is the first colour, `db_high` the last.
    pub db_low: f64,
    pub db_high: f64,
}

impl HeatmapGeometry {
    /// The pixel of (range, azimuth), rounded like the chart rounds.
    pub fn pixel_of(&self, range_m: f64, azimuth_rad: f64) -> (i32, i32) {
        let (l, b) = (self.px_left_bottom.0 as f64, self.px_left_bottom.1 as f64);
        let (r, t) = (self.px_right_top.0 as f64, self.px_right_top.1 as f64);
        let u = (self.azimuth_left_deg - azimuth_rad.to_degrees())
            / (self.azimuth_left_deg - self.azimuth_right_deg);
        let v = range_m / self.range_max_m;
        (
            (l + u * (r - l)).round() as i32,
            (b + v * (t - b)).round() as i32,
        )
    }
}

/// What [`plot_recording`] drew.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingPlotInfo {
    pub text_rendered: bool,
    /// Points placed in the world (scans matched to a pose).
    pub map_points: usize,
    /// Poses compared with ground truth (0 without it).
    pub evaluated_frames: usize,
    pub heatmap: Option<HeatmapGeometry>,
}

/// The frame index that `requested` names among `frames` maps: `None` is the middle one,
/// negative counts from the end (-1 is the last).
pub fn select_frame(requested: Option<i64>, frames: usize) -> Result<usize, RecordingPlotError> {
    let Some(r) = requested else {
        return if frames == 0 {
            Err(RecordingPlotError::NoRangeAzimuth(0))
        } else {
            Ok(frames / 2)
        };
    };
    if frames == 0 {
        return Err(RecordingPlotError::NoRangeAzimuth(r));
    }
    let n = frames as i64;
    let i = if r < 0 { n + r } else { r };
    if (0..n).contains(&i) {
        Ok(i as usize)
    } else {
        Err(RecordingPlotError::FrameOutOfRange {
            requested: r,
            frames,
        })
    }
}

/// The scans' points in the world frame of `estimate`: each scan is placed by the pose
/// nearest in time within `max_diff_ns` (scans without one are left out). `estimate` must be
/// sorted by time.
pub fn place_scans(
    estimate: &[TumPose],
    scans: &[Scan],
    max_diff_ns: u64,
    min_snr_db: Option<f64>,
) -> Vec<[f64; 2]> {
    let stamps: Vec<TumPose> = scans
        .iter()
        .map(|s| TumPose {
            stamp_ns: s.stamp_ns,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
        })
        .collect();
    let mut order: Vec<usize> = (0..scans.len()).collect();
    order.sort_by_key(|&i| scans[i].stamp_ns);
    let sorted: Vec<TumPose> = order.iter().map(|&i| stamps[i]).collect();
    let mut out = Vec::new();
    for (e, s) in crate::associate(estimate, &sorted, max_diff_ns) {
        let p = &estimate[e];
        let pose = Se2::new(p.x, p.y, p.yaw);
        out.extend(
            scans[order[s]]
                .points
                .iter()
                .filter(|q| q.x_m.is_finite() && q.y_m.is_finite() && q.passes(min_snr_db))
                .map(|q| pose.transform_point([q.x_m, q.y_m])),
        );
    }
    out
}

/// Anchors of the heatmap's colour scale, dark (weak) to bright (strong): a perceptually
/// ordered blue-green-yellow ramp that stays readable in grey.
const RAMP: [(f64, [u8; 3]); 9] = [
    (0.0, [68, 1, 84]),
    (0.125, [71, 44, 122]),
    (0.25, [59, 81, 139]),
    (0.375, [44, 113, 142]),
    (0.5, [33, 144, 141]),
    (0.625, [39, 173, 129]),
    (0.75, [92, 200, 99]),
    (0.875, [170, 220, 50]),
    (1.0, [253, 231, 37]),
];

/// Colour of `t` in [0, 1] on the heatmap's scale (clamped; NaN is the lowest).
pub fn ramp_colour(t: f64) -> RGBColor {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let k = RAMP
        .windows(2)
        .position(|w| t <= w[1].0)
        .unwrap_or(RAMP.len() - 2);
    let ((t0, c0), (t1, c1)) = (RAMP[k], RAMP[k + 1]);
    let f = (t - t0) / (t1 - t0);
    let mix = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    RGBColor(mix(c0[0], c1[0]), mix(c0[1], c1[1]), mix(c0[2], c1[2]))
}

/// Colour of a power `db` on a scale from `low` (first colour) to `high` (last).
pub fn db_colour(db: f64, low: f64, high: f64) -> RGBColor {
    if high <= low {
        return ramp_colour(if db >= high { 1.0 } else { 0.0 });
    }
    ramp_colour((db - low) / (high - low))
}

/// Linear power to dB; zero, negative and non-finite power is -inf.
pub fn power_db(p: f32) -> f64 {
    if p.is_finite() && p > 0.0 {
        10.0 * (p as f64).log10()
    } else {
        f64::NEG_INFINITY
    }
}

const GT_COLOUR: RGBColor = RGBColor(0, 0, 0);
const EST_COLOUR: RGBColor = RGBColor(220, 30, 30);
const ODO_COLOUR: RGBColor = RGBColor(240, 140, 0);
const POINT_COLOUR: RGBColor = RGBColor(30, 90, 200);
const FOV_COLOUR: RGBColor = RGBColor(0, 150, 60);

/// Draw the figure of a run into the PNG `path`.
pub fn plot_recording(
    path: &Path,
    data: &RecordingData,
    opts: &RecordingPlotOptions,
) -> Result<RecordingPlotInfo, RecordingPlotError> {
    let (w, h) = (opts.width, opts.height);
    if w < MIN_WIDTH || h < MIN_HEIGHT || w > MAX_SIDE || h > MAX_SIDE {
        return Err(RecordingPlotError::BadSize {
            width: w,
            height: h,
        });
    }
    if !(opts.db_range.is_finite() && opts.db_range > 0.0) {
        return Err(RecordingPlotError::Option(
            "db_range",
            format!("{} is not a positive number of dB", opts.db_range),
        ));
    }
    if let Some(r) = opts.max_range_m {
        if !(r.is_finite() && r > 0.0) {
            return Err(RecordingPlotError::Option(
                "max_range_m",
                format!("{r} is not a positive range"),
            ));
        }
    }
    if !(opts.max_time_diff_s.is_finite() && opts.max_time_diff_s >= 0.0) {
        return Err(RecordingPlotError::Option(
            "max_time_diff_s",
            format!("{}", opts.max_time_diff_s),
        ));
    }
    if let Some(ra) = &data.range_azimuth {
        ra.map.validate()?;
    }
    let text = text_on(&PlotStyle {
        width: w,
        height: h,
        text: opts.text,
    });
    let max_diff_ns = (opts.max_time_diff_s * 1e9) as u64;
    // A pose that is not finite (a diverged estimate) is left out rather than failing the
    // whole figure.
    let finite = |poses: &[TumPose], which: &str| {
        let kept: Vec<TumPose> = crate::associate::sorted(poses)
            .into_iter()
            .filter(|p| p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite())
            .collect();
        if kept.len() < poses.len() {
            tracing::warn!(
                "{} {which} poses are not finite: not drawn",
                poses.len() - kept.len()
            );
        }
        kept
    };
    let data = &RecordingData {
        ground_truth: finite(&data.ground_truth, "ground-truth"),
        estimate: finite(&data.estimate, "estimated"),
        odometry: finite(&data.odometry, "odometry"),
        ..data.clone()
    };
    if data.estimate.is_empty() && data.ground_truth.is_empty() {
        return Err(RecordingPlotError::Empty);
    }
    let (estimate, ground_truth) = (&data.estimate, &data.ground_truth);
    let evaluation: Option<Evaluation> = if ground_truth.is_empty() || estimate.is_empty() {
        None
    } else {
        let eval_opts = EvalOptions {
            max_time_diff_s: opts.max_time_diff_s,
            ..EvalOptions::default()
        };
        match evaluate_detailed(ground_truth, estimate, &eval_opts) {
            Ok(e) => Some(e),
            Err(e @ (EvalError::NoMatches { .. } | EvalError::Empty(_))) => {
                tracing::warn!("no position error panel: {e}");
                None
            }
            Err(e) => return Err(e.into()),
        }
    };
    let world = place_scans(estimate, &data.scans, max_diff_ns, opts.min_snr_db);

    let title = figure_title(opts, data, evaluation.as_ref());
    let layout = Layout {
        data,
        estimate,
        world: &world,
        evaluation: evaluation.as_ref(),
        opts,
        title: &title,
        max_diff_ns,
        text,
    };
    let heatmap = render_png(path, (w, h), |root| layout.draw(path, root))?;
    Ok(RecordingPlotInfo {
        text_rendered: text,
        map_points: world.len(),
        evaluated_frames: evaluation.map_or(0, |e| e.metrics.frames),
        heatmap,
    })
}

/// Everything the panels are drawn from.
struct Layout<'a> {
    data: &'a RecordingData,
    estimate: &'a [TumPose],
    world: &'a [[f64; 2]],
    evaluation: Option<&'a Evaluation>,
    opts: &'a RecordingPlotOptions,
    title: &'a str,
    max_diff_ns: u64,
    text: bool,
}

impl Layout<'_> {
    /// The panels on `root`; the heatmap's geometry if there is one.
    fn draw(
        &self,
        path: &Path,
        root: &Area<'_>,
    ) -> Result<Option<HeatmapGeometry>, RecordingPlotError> {
        let (data, text) = (self.data, self.text);
        let (w, h) = root.dim_in_pixel();
        let body = if text {
            // The largest font (28 px down to 14) at which the title fits the width.
            let mut size = 28.0;
            while size > 14.0 {
                let font = TextStyle::from((FONT_FAMILY, size).into_font());
                let (tw, _) = root
                    .estimate_text_size(self.title, &font)
                    .map_err(|e| plot_err(path, e))?;
                // The estimate runs a few per cent short of what the glyphs take.
                if (tw as f64 * 1.1) as u32 + 20 <= w {
                    break;
                }
                size -= 2.0;
            }
            root.titled(self.title, (FONT_FAMILY, size))
                .map_err(|e| plot_err(path, e))?
        } else {
            root.clone()
        };
        let bounds = map_bounds(data, self.estimate, self.world);
        let aspect = (bounds.1 .0 - bounds.0 .0) / (bounds.1 .1 - bounds.0 .1).max(1e-9);
        let side = data.range_azimuth.is_some() || self.evaluation.is_some();
        // A long thin map (a corridor) gets the whole width, the others the left column.
        let (map_area, rest) = if !side {
            (body.clone(), None)
        } else if aspect > 1.8 {
            let (a, b) = body.split_vertically((h as f64 * 0.48) as u32);
            (a, Some((b, true)))
        } else {
            let (a, b) = body.split_horizontally((w as f64 * 0.56) as u32);
            (a, Some((b, false)))
        };
        let shown_frame = data.range_azimuth.as_ref().map(|ra| {
            let full = ra.map.n_range as f64 * ra.map.range_bin_m;
            (ra, self.opts.max_range_m.unwrap_or(full))
        });
        draw_map(
            path,
            &map_area,
            data,
            self.estimate,
            self.world,
            bounds,
            shown_frame.map(|(ra, r)| (ra.map.stamp_ns, ra.map.azimuth_extent_rad(), r)),
            self.max_diff_ns,
            text,
        )?;
        let mut heatmap = None;
        if let Some((area, wide)) = rest {
            let (ra_area, err_area) = match (&data.range_azimuth, self.evaluation) {
                (Some(_), Some(_)) => {
                    let (pw, ph) = area.dim_in_pixel();
                    let (a, b) = if wide {
                        area.split_horizontally((pw as f64 * 0.58) as u32)
                    } else {
                        area.split_vertically((ph as f64 * 0.6) as u32)
                    };
                    (Some(a), Some(b))
                }
                (Some(_), None) => (Some(area), None),
                (None, _) => (None, Some(area)),
            };
            if let (Some(a), Some((ra, max_r))) = (ra_area, shown_frame) {
                heatmap = Some(draw_range_azimuth(
                    path,
                    &a,
                    ra,
                    max_r,
                    self.opts.db_range,
                    self.opts.min_snr_db,
                    text,
                )?);
            }
            if let (Some(a), Some(e)) = (err_area, self.evaluation) {
                draw_errors(path, &a, &e.per_frame, "absolute position error", text)?;
            }
        }
        Ok(heatmap)
    }
}

fn figure_title(
    opts: &RecordingPlotOptions,
    data: &RecordingData,
    evaluation: Option<&Evaluation>,
) -> String {
    let mut parts = Vec::new();
    if !opts.title.is_empty() {
        parts.push(opts.title.clone());
    }
    let frames = data.estimate.len().max(data.ground_truth.len());
    parts.push(format!("{frames} frames"));
    if let Some(e) = evaluation {
        let m = &e.metrics;
        parts.push(format!(
            "{:.1} m path, ATE mean {:.4} m, max {:.4} m, yaw rmse {:.2}°",
            m.path_length_m, m.ate_mean_m, m.ate_max_m, m.ate_yaw_rmse_deg
        ));
    }
    parts.join(" — ")
}

/// World extent of the map: the trajectories, and the points without their outer 1 % on
/// each axis (stray multipath far outside the scene would otherwise shrink the scene).
fn map_bounds(
    data: &RecordingData,
    estimate: &[TumPose],
    world: &[[f64; 2]],
) -> ((f64, f64), (f64, f64)) {
    let poses = data
        .ground_truth
        .iter()
        .chain(estimate)
        .chain(&data.odometry)
        .filter(|p| p.x.is_finite() && p.y.is_finite());
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for p in poses {
        x = (x.0.min(p.x), x.1.max(p.x));
        y = (y.0.min(p.y), y.1.max(p.y));
    }
    let trimmed = |axis: usize| -> Option<(f64, f64)> {
        let mut v: Vec<f64> = world.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        let cut = v.len() / 100;
        (v.len() > 2 * cut && !v.is_empty()).then(|| (v[cut], v[v.len() - 1 - cut]))
    };
    if let (Some(a), Some(b)) = (trimmed(0), trimmed(1)) {
        x = (x.0.min(a.0), x.1.max(a.1));
        y = (y.0.min(b.0), y.1.max(b.1));
    }
    if !(x.0.is_finite() && y.0.is_finite()) {
        return ((-1.0, -1.0), (1.0, 1.0));
    }
    // At least a metre each way, and a margin.
    let pad = |(lo, hi): (f64, f64)| {
        let c = 0.5 * (lo + hi);
        let half = (0.5 * (hi - lo)).max(0.5) + 0.05 * (hi - lo) + 0.3;
        (c - half, c + half)
    };
    let (x, y) = (pad(x), pad(y));
    ((x.0, y.0), (x.1, y.1))
}

#[allow(clippy::too_many_arguments)]
fn draw_map(
    path: &Path,
    area: &Area<'_>,
    data: &RecordingData,
    estimate: &[TumPose],
    world: &[[f64; 2]],
    bounds: ((f64, f64), (f64, f64)),
    shown: Option<(u64, (f64, f64), f64)>,
    max_diff_ns: u64,
    text: bool,
) -> Result<(), RecordingPlotError> {
    let (pw, ph) = area.dim_in_pixel();
    let axes = Axes {
        x_label_px: 55,
        y_label_px: 65,
        margin_px: 15,
        x_format: Some(&tick),
        y_format: Some(&tick),
        ..Axes::new(
            if data.estimate_frame == EstimateFrame::Map {
                "trajectory and radar map (map frame)"
            } else {
                "trajectory and radar map (odom frame)"
            },
            "x [m]",
            "y [m]",
        )
    };
    let (lx, ly) = if text {
        (axes.y_label_px as f64, axes.x_label_px as f64 + 40.0)
    } else {
        (0.0, 0.0)
    };
    let ((x0, y0), (x1, y1)) = bounds;
    let ((x0, x1), (y0, y1)) = equal_aspect(
        [x0, x1].into_iter(),
        [y0, y1].into_iter(),
        (pw as f64 - 2.0 * axes.margin_px as f64 - lx).max(1.0),
        (ph as f64 - 2.0 * axes.margin_px as f64 - ly).max(1.0),
    );
    let mut chart = chart_on(path, area, &axes, x0..x1, y0..y1, text)?;
    let inside = |p: &(f64, f64)| p.0 >= x0 && p.0 <= x1 && p.1 >= y0 && p.1 <= y1;

    // The map: one translucent dot per point, so where the radar saw something again and
    // again (a pillar, a shelf face) the dots pile up dark and noise stays faint.
    let dot = ShapeStyle::from(&POINT_COLOUR.mix(0.25)).filled();
    let s = chart
        .draw_series(
            world
                .iter()
                .map(|p| (p[0], p[1]))
                .filter(inside)
                .map(|p| Circle::new(p, 1, dot)),
        )
        .map_err(|e| plot_err(path, e))?;
    if text && !world.is_empty() {
        s.label(format!(
            "{} of every frame, placed by the estimate ({} points)",
            data.scans_name,
            world.len()
        ))
        .legend(move |(x, y)| {
            Circle::new(
                (x + 10, y),
                3,
                ShapeStyle::from(&POINT_COLOUR.mix(0.6)).filled(),
            )
        });
    }

    // The field of view of the frame in the heatmap panel, from the pose of that frame.
    if let Some((stamp, (az_lo, az_hi), range)) = shown {
        let probe = [TumPose {
            stamp_ns: stamp,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
        }];
        if let Some(&(e, _)) = crate::associate(estimate, &probe, max_diff_ns).first() {
            let p = &estimate[e];
            let pose = Se2::new(p.x, p.y, p.yaw);
            let mut outline = vec![(p.x, p.y)];
            for k in 0..=48 {
                let a = az_lo + (az_hi - az_lo) * k as f64 / 48.0;
                let q = pose.transform_point([range * a.cos(), range * a.sin()]);
                outline.push((q[0], q[1]));
            }
            outline.push((p.x, p.y));
            let fov = ShapeStyle::from(&FOV_COLOUR.mix(0.7)).stroke_width(1);
            let s = chart
                .draw_series(std::iter::once(PathElement::new(outline, fov)))
                .map_err(|e| plot_err(path, e))?;
            if text {
                s.label("field of view of the range-azimuth frame")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], fov));
            }
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (p.x, p.y),
                    6,
                    ShapeStyle::from(&FOV_COLOUR).filled(),
                )))
                .map_err(|e| plot_err(path, e))?;
        }
    }

    let gt_style = ShapeStyle::from(&GT_COLOUR).stroke_width(2);
    if !data.ground_truth.is_empty() {
        let s = chart
            .draw_series(LineSeries::new(
                data.ground_truth.iter().map(|p| (p.x, p.y)),
                gt_style,
            ))
            .map_err(|e| plot_err(path, e))?;
        if text {
            s.label("ground truth")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], gt_style));
        }
    }
    if !data.odometry.is_empty() {
        let style = ShapeStyle::from(&ODO_COLOUR).stroke_width(2);
        let s = chart
            .draw_series(DashedLineSeries::new(
                data.odometry.iter().map(|p| (p.x, p.y)),
                8,
                5,
                style,
            ))
            .map_err(|e| plot_err(path, e))?;
        if text {
            s.label("odometry before loop closure")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    if !estimate.is_empty() {
        let style = ShapeStyle::from(&EST_COLOUR).stroke_width(2);
        let s = chart
            .draw_series(LineSeries::new(estimate.iter().map(|p| (p.x, p.y)), style))
            .map_err(|e| plot_err(path, e))?;
        if text {
            s.label(if data.estimate_frame == EstimateFrame::Map {
                "estimate after loop closure"
            } else {
                "estimate (radar odometry)"
            })
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
        let start = estimate[0];
        chart
            .draw_series(std::iter::once(Circle::new(
                (start.x, start.y),
                5,
                ShapeStyle::from(&BLACK).stroke_width(2),
            )))
            .map_err(|e| plot_err(path, e))?;
    }
    legend(path, &mut chart, SeriesLabelPosition::UpperLeft, text)?;
    Ok(())
}

/// The heatmap of P(R, θ) in dB with the frame's detections and a colour bar.
fn draw_range_azimuth(
    path: &Path,
    area: &Area<'_>,
    ra: &RangeAzimuthFrame,
    max_range_m: f64,
    db_range: f64,
    min_snr_db: Option<f64>,
    text: bool,
) -> Result<HeatmapGeometry, RecordingPlotError> {
    let map = &ra.map;
    let title = format!(
        "range-azimuth map P(R, θ), frame {} of {} (t = {:.2} s)",
        ra.index,
        ra.frames,
        map.stamp_ns as f64 * 1e-9
    );
    let area = if text {
        area.titled(&title, (FONT_FAMILY, 22))
            .map_err(|e| plot_err(path, e))?
    } else {
        area.clone()
    };
    let (pw, _) = area.dim_in_pixel();
    let bar_px = if text { 95 } else { 30 };
    let (heat_area, bar_area) = area.split_horizontally(pw.saturating_sub(bar_px));

    let (az_lo, az_hi) = map.azimuth_extent_rad();
    let (left_deg, right_deg) = (az_hi.to_degrees(), az_lo.to_degrees());
    let rows = (0..map.n_range)
        .take_while(|&i| (i as f64 - 0.5) * map.range_bin_m < max_range_m)
        .count();
    let db: Vec<f64> = map.power[..rows * map.n_azimuth]
        .iter()
        .map(|&p| power_db(p))
        .collect();
    let high = db
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let (low, high) = if high.is_finite() {
        (high - db_range, high)
    } else {
        (-db_range, 0.0)
    };

    // Chart x is minus the azimuth, so positive azimuth (left of the radar) is on the left.
    let neg = |v: &f64| tick(&-*v);
    let axes = Axes {
        x_label_px: 50,
        y_label_px: 60,
        margin_px: 12,
        x_format: Some(&neg),
        y_format: Some(&tick),
        ..Axes::new("", "azimuth [deg] (positive: left)", "range [m]")
    };
    let mut chart: Chart<'_, '_> = chart_on(
        path,
        &heat_area,
        &axes,
        -left_deg..-right_deg,
        0.0..max_range_m,
        text,
    )?;
    let cells = (0..rows).flat_map(|i| {
        let r0 = ((i as f64 - 0.5) * map.range_bin_m).max(0.0);
        let r1 = ((i as f64 + 0.5) * map.range_bin_m).min(max_range_m);
        let db = &db;
        (0..map.n_azimuth).map(move |j| {
            let (a0, a1) = map.grid.edges_rad(j);
            let c = db_colour(db[i * map.n_azimuth + j], low, high);
            Rectangle::new(
                [(-a1.to_degrees(), r1), (-a0.to_degrees(), r0)],
                ShapeStyle::from(&c).filled(),
            )
        })
    });
    chart.draw_series(cells).map_err(|e| plot_err(path, e))?;
    let marker = ShapeStyle::from(&RGBColor(255, 40, 40)).stroke_width(2);
    let shown: Vec<&RadarPoint> = ra
        .detections
        .iter()
        .filter(|d| d.passes(min_snr_db))
        .collect();
    let s = chart
        .draw_series(
            shown
                .iter()
                .filter(|d| {
                    d.range_m.is_finite()
                        && d.azimuth_rad.is_finite()
                        && d.range_m <= max_range_m
                        && d.azimuth_rad >= az_lo
                        && d.azimuth_rad <= az_hi
                })
                .map(|d| Circle::new((-d.azimuth_rad.to_degrees(), d.range_m), 5, marker)),
        )
        .map_err(|e| plot_err(path, e))?;
    if text && !shown.is_empty() {
        s.label(format!("detections of this frame ({})", shown.len()))
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, marker));
    }
    legend(path, &mut chart, SeriesLabelPosition::UpperRight, text)?;
    let px_left_bottom = chart.backend_coord(&(-left_deg, 0.0));
    let px_right_top = chart.backend_coord(&(-right_deg, max_range_m));

    // The colour bar, its scale on the right, level with the heatmap.
    let mut builder = ChartBuilder::on(&bar_area);
    builder
        .margin_top(12)
        .margin_bottom(12)
        .margin_left(4)
        .margin_right(if text { 8 } else { 4 })
        .x_label_area_size(if text { axes.x_label_px } else { 0 })
        .right_y_label_area_size(if text { 55 } else { 0 });
    let mut bar = builder
        .build_cartesian_2d(0.0..1.0, low..high)
        .map_err(|e| plot_err(path, e))?;
    let mut mesh = bar.configure_mesh();
    mesh.disable_x_mesh().disable_y_mesh().x_labels(0);
    if text {
        mesh.y_desc("power [dB]")
            .y_label_formatter(&tick)
            .label_style((FONT_FAMILY, 14));
    } else {
        mesh.y_labels(0);
    }
    mesh.draw().map_err(|e| plot_err(path, e))?;
    let steps = 128;
    bar.draw_series((0..steps).map(|k| {
        let a = low + (high - low) * k as f64 / steps as f64;
        let b = low + (high - low) * (k + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            ShapeStyle::from(&db_colour(0.5 * (a + b), low, high)).filled(),
        )
    }))
    .map_err(|e| plot_err(path, e))?;
    Ok(HeatmapGeometry {
        px_left_bottom,
        px_right_top,
        azimuth_left_deg: left_deg,
        azimuth_right_deg: right_deg,
        range_max_m: max_range_m,
        db_low: low,
        db_high: high,
    })
}
