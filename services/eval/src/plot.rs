//! PNG plots like seed 000's figures: the estimated trajectory over the ground truth (Fig. 4/7)
//! and the absolute error at each time step (Fig. 5/8). Bitmap backend only; text uses a
//! TrueType font found on the machine (or named by `EGORADAR_FONT`), and when there is none
//! the plots are drawn without text rather than failing.

use crate::metrics::{EvalError, FrameError};
use egoradar_types::TumPose;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Whether plots carry text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextMode {
    /// Text if a font is available.
    Auto,
    /// No text at all (what `Auto` falls back to without a font).
    Off,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotStyle {
    pub width: u32,
    pub height: u32,
    pub text: TextMode,
}

impl Default for PlotStyle {
    fn default() -> Self {
        Self {
            width: 900,
            height: 700,
            text: TextMode::Auto,
        }
    }
}

/// What a plot call did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotInfo {
    pub text_rendered: bool,
}

const FONT_FAMILY: &str = "sans-serif";

/// Common places of a plain sans font on Linux and macOS.
const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/noto/NotoSans-Regular.ttf",
    "/usr/share/fonts/noto/NotoSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
];

/// Register a font with plotters once; `true` if text can be drawn.
pub fn font_available() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let mut paths: Vec<std::path::PathBuf> = Vec::new();
        if let Some(p) = std::env::var_os("EGORADAR_FONT") {
            paths.push(p.into());
        }
        paths.extend(FONT_CANDIDATES.iter().map(Into::into));
        paths.extend(find_ttf(Path::new("/usr/share/fonts"), 4));
        for p in paths {
            let Ok(bytes) = std::fs::read(&p) else {
                continue;
            };
            // plotters keeps fonts for the life of the process: leaking one font is that.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, bytes).is_ok() {
                tracing::debug!(font = %p.display(), "plot font");
                return true;
            }
        }
        tracing::warn!("no TrueType font found (set EGORADAR_FONT): plots are drawn without text");
        false
    })
}

/// Any `.ttf` below `dir`, a few levels deep.
fn find_ttf(dir: &Path, depth: u32) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return out;
    };
    let mut entries: Vec<_> = rd.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() && depth > 0 {
            out.extend(find_ttf(&p, depth - 1));
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("ttf")) {
            out.push(p);
        }
    }
    out
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> EvalError {
    EvalError::Plot {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// Padded ranges with equal metres per pixel on both axes, so shapes are not distorted.
fn equal_aspect(
    xs: impl Iterator<Item = f64> + Clone,
    ys: impl Iterator<Item = f64> + Clone,
    px_w: f64,
    px_h: f64,
) -> ((f64, f64), (f64, f64)) {
    let bounds = |it: &mut dyn Iterator<Item = f64>| {
        it.filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            })
    };
    let (mut x0, mut x1) = bounds(&mut xs.clone());
    let (mut y0, mut y1) = bounds(&mut ys.clone());
    if !(x0.is_finite() && y0.is_finite()) {
        return ((-1.0, 1.0), (-1.0, 1.0));
    }
    let span = ((x1 - x0) / px_w).max((y1 - y0) / px_h).max(1e-3 / px_w) * 1.1;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    x0 = cx - 0.5 * span * px_w;
    x1 = cx + 0.5 * span * px_w;
    y0 = cy - 0.5 * span * px_h;
    y1 = cy + 0.5 * span * px_h;
    ((x0, x1), (y0, y1))
}

/// The estimated trajectory (red) over the ground truth (black), x forward / y left in `odom`.
pub fn plot_trajectory(
    path: &Path,
    gt: &[TumPose],
    est: &[TumPose],
    title: &str,
) -> Result<PlotInfo, EvalError> {
    plot_trajectory_with(path, gt, est, title, &PlotStyle::default())
}

pub fn plot_trajectory_with(
    path: &Path,
    gt: &[TumPose],
    est: &[TumPose],
    title: &str,
    style: &PlotStyle,
) -> Result<PlotInfo, EvalError> {
    let text = style.text == TextMode::Auto && font_available();
    let (w, h) = (style.width.max(200), style.height.max(200));
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let (margin, label_area) = if text { (20, 60) } else { (20, 0) };
    let caption_px = if text { 40.0 } else { 0.0 };
    let all = gt.iter().chain(est);
    let ((mut x0, mut x1), (mut y0, mut y1)) = equal_aspect(
        all.clone().map(|p| p.x),
        all.clone().map(|p| p.y),
        (w - 2 * margin - label_area) as f64,
        (h as f64 - 2.0 * margin as f64 - label_area as f64 - caption_px).max(1.0),
    );
    // A nearly straight run at equal scale hides its lateral error (seed 000's figures show
    // it): stretch the thin axis when the data fills less than a tenth of it.
    let extent = |v: &mut dyn Iterator<Item = f64>| {
        v.filter(|a| a.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            })
    };
    let (dx0, dx1) = extent(&mut all.clone().map(|p| p.x));
    let (dy0, dy1) = extent(&mut all.clone().map(|p| p.y));
    let mut stretched = false;
    let stretch = |lo: f64, hi: f64| {
        let pad = (0.3 * (hi - lo)).max(0.02);
        (lo - pad, hi + pad)
    };
    if dy0.is_finite() && (dy1 - dy0) < 0.1 * (y1 - y0) && (dy1 - dy0) + 0.04 < (y1 - y0) {
        (y0, y1) = stretch(dy0, dy1);
        stretched = true;
    } else if dx0.is_finite() && (dx1 - dx0) < 0.1 * (x1 - x0) && (dx1 - dx0) + 0.04 < (x1 - x0) {
        (x0, x1) = stretch(dx0, dx1);
        stretched = true;
    }
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(margin)
        .x_label_area_size(label_area)
        .y_label_area_size(label_area);
    if text {
        builder.caption(title, (FONT_FAMILY, 26));
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| plot_err(path, e))?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(RGBColor(235, 235, 235));
    if text {
        mesh.x_desc(if stretched {
            "x [m] (axes not to scale)"
        } else {
            "x [m]"
        })
        .y_desc("y [m]")
        .label_style((FONT_FAMILY, 16));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(|e| plot_err(path, e))?;

    let gt_style = ShapeStyle::from(&BLACK).stroke_width(2);
    let gt_series = chart
        .draw_series(LineSeries::new(gt.iter().map(|p| (p.x, p.y)), gt_style))
        .map_err(|e| plot_err(path, e))?;
    if text {
        gt_series
            .label("ground truth")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], gt_style));
    }
    let red = RGBColor(220, 30, 30);
    let est_series = chart
        .draw_series(
            est.iter()
                .map(|p| Circle::new((p.x, p.y), 2, ShapeStyle::from(&red).filled())),
        )
        .map_err(|e| plot_err(path, e))?;
    if text {
        est_series
            .label("estimate")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, ShapeStyle::from(&red).filled()));
    }
    chart
        .draw_series(LineSeries::new(
            est.iter().map(|p| (p.x, p.y)),
            red.mix(0.5),
        ))
        .map_err(|e| plot_err(path, e))?;
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font((FONT_FAMILY, 16))
            .draw()
            .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(PlotInfo {
        text_rendered: text,
    })
}

/// The absolute position error at each time step (red points), and after alignment (blue).
pub fn plot_errors(path: &Path, errors: &[FrameError], title: &str) -> Result<PlotInfo, EvalError> {
    plot_errors_with(path, errors, title, &PlotStyle::default())
}

pub fn plot_errors_with(
    path: &Path,
    errors: &[FrameError],
    title: &str,
    style: &PlotStyle,
) -> Result<PlotInfo, EvalError> {
    let text = style.text == TextMode::Auto && font_available();
    let (w, h) = (style.width.max(200), style.height.max(200));
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let t1 = errors
        .iter()
        .map(|e| e.t_s)
        .filter(|t| t.is_finite())
        .fold(0.0, f64::max)
        .max(1e-3);
    let e1 = errors
        .iter()
        .flat_map(|e| [Some(e.ate_m), e.ate_aligned_m])
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-4)
        * 1.1;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(20)
        .x_label_area_size(if text { 50 } else { 0 })
        .y_label_area_size(if text { 70 } else { 0 });
    if text {
        builder.caption(title, (FONT_FAMILY, 26));
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..t1, 0.0..e1)
        .map_err(|e| plot_err(path, e))?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(RGBColor(235, 235, 235));
    if text {
        mesh.x_desc("time [s]")
            .y_desc("absolute error [m]")
            .label_style((FONT_FAMILY, 16));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(|e| plot_err(path, e))?;
    let red = RGBColor(220, 30, 30);
    let s = chart
        .draw_series(
            errors
                .iter()
                .map(|e| Circle::new((e.t_s, e.ate_m), 2, ShapeStyle::from(&red).filled())),
        )
        .map_err(|e| plot_err(path, e))?;
    if text {
        s.label("ATE")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, ShapeStyle::from(&red).filled()));
    }
    let blue = RGBColor(30, 80, 220);
    if errors.iter().any(|e| e.ate_aligned_m.is_some()) {
        let s = chart
            .draw_series(LineSeries::new(
                errors
                    .iter()
                    .filter_map(|e| e.ate_aligned_m.map(|a| (e.t_s, a))),
                ShapeStyle::from(&blue).stroke_width(1),
            ))
            .map_err(|e| plot_err(path, e))?;
        if text {
            s.label("ATE after SE(2) alignment")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font((FONT_FAMILY, 16))
            .draw()
            .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(PlotInfo {
        text_rendered: text,
    })
}
