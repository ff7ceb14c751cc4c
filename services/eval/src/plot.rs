//! PNG plots like seed 000's figures: the estimated trajectory over the ground truth (Fig. 4/7)
//! and the absolute error at each time step (Fig. 5/8). Bitmap backend only; text uses a
//! TrueType font found on the machine (or named by `EGORADAR_FONT`), and when there is none
//! the plots are drawn without text rather than failing.

use crate::metrics::{EvalError, FrameError};
use egoradar_types::TumPose;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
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

pub(crate) const FONT_FAMILY: &str = "sans-serif";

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

pub(crate) fn plot_err(path: &Path, e: impl std::fmt::Display) -> EvalError {
    EvalError::Plot {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// Padded ranges with equal metres per pixel on both axes, so shapes are not distorted.
pub(crate) fn equal_aspect(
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

pub(crate) type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;

/// Draw a `w` × `h` PNG with `draw` (on a white area) and write it to `path`. The image is
/// encoded with the PNG encoder's best compression and adaptive filtering: plotters saves
/// with the fastest, which makes plots several times larger.
pub(crate) fn render_png<R, E: From<EvalError>>(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<R, E>,
) -> Result<R, E> {
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    let out = {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let out = draw(&root)?;
        root.present().map_err(|e| plot_err(path, e))?;
        out
    };
    let file = std::fs::File::create(path).map_err(|e| EvalError::Io {
        path: path.display().to_string(),
        source: e,
    })?;
    let encoder = image::codecs::png::PngEncoder::new_with_quality(
        std::io::BufWriter::new(file),
        image::codecs::png::CompressionType::Best,
        image::codecs::png::FilterType::Adaptive,
    );
    image::ImageEncoder::write_image(encoder, &buf, w, h, image::ColorType::Rgb8)
        .map_err(|e| plot_err(path, e))?;
    Ok(out)
}

pub(crate) type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What one chart shows around its data: caption, axis descriptions, label areas.
pub(crate) struct Axes<'s> {
    pub title: &'s str,
    pub x_desc: &'s str,
    pub y_desc: &'s str,
    /// Height of the x label area and width of the y label area, px (when text is drawn).
    pub x_label_px: u32,
    pub y_label_px: u32,
    pub margin_px: u32,
    /// Tick labels (default: plotters' own).
    pub x_format: Option<&'s dyn Fn(&f64) -> String>,
    pub y_format: Option<&'s dyn Fn(&f64) -> String>,
}

impl<'s> Axes<'s> {
    pub fn new(title: &'s str, x_desc: &'s str, y_desc: &'s str) -> Self {
        Self {
            title,
            x_desc,
            y_desc,
            x_label_px: 50,
            y_label_px: 70,
            margin_px: 20,
            x_format: None,
            y_format: None,
        }
    }
}

/// A tick label without trailing zeros: `10`, `2.5`, `0.125`.
pub(crate) fn tick(v: &f64) -> String {
    let t = format!("{:.3}", v + 0.0);
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" {
        "0".into()
    } else {
        t.into()
    }
}

/// A chart on `area` with the common look of every egoradar plot: margins, caption, light
/// grid, axis descriptions and tick labels when `text`, none of them otherwise.
pub(crate) fn chart_on<'a, 'b>(
    path: &Path,
    area: &'a Area<'b>,
    axes: &Axes<'_>,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    text: bool,
) -> Result<Chart<'a, 'b>, EvalError> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(axes.margin_px)
        .x_label_area_size(if text { axes.x_label_px } else { 0 })
        .y_label_area_size(if text { axes.y_label_px } else { 0 });
    if text && !axes.title.is_empty() {
        builder.caption(axes.title, (FONT_FAMILY, 26));
    }
    let mut chart = builder
        .build_cartesian_2d(x, y)
        .map_err(|e| plot_err(path, e))?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(RGBColor(235, 235, 235));
    if text {
        mesh.x_desc(axes.x_desc)
            .y_desc(axes.y_desc)
            .label_style((FONT_FAMILY, 16));
        if let Some(f) = axes.x_format {
            mesh.x_label_formatter(f);
        }
        if let Some(f) = axes.y_format {
            mesh.y_label_formatter(f);
        }
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(|e| plot_err(path, e))?;
    Ok(chart)
}

/// The legend of the labelled series, boxed, when text is drawn.
pub(crate) fn legend<'a, 'b: 'a>(
    path: &Path,
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
    text: bool,
) -> Result<(), EvalError> {
    if !text {
        return Ok(());
    }
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT_FAMILY, 16))
        .draw()
        .map_err(|e| plot_err(path, e))
}

/// Whether `style` asks for text and a font is there.
pub(crate) fn text_on(style: &PlotStyle) -> bool {
    style.text == TextMode::Auto && font_available()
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
    let text = text_on(style);
    let (w, h) = (style.width.max(200), style.height.max(200));
    render_png(path, (w, h), |root| {
        draw_trajectory(path, root, gt, est, title, text)
    })?;
    Ok(PlotInfo {
        text_rendered: text,
    })
}

fn draw_trajectory(
    path: &Path,
    root: &Area<'_>,
    gt: &[TumPose],
    est: &[TumPose],
    title: &str,
    text: bool,
) -> Result<(), EvalError> {
    let (w, h) = root.dim_in_pixel();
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
    let axes = Axes {
        x_label_px: label_area,
        y_label_px: label_area,
        margin_px: margin,
        ..Axes::new(
            title,
            if stretched {
                "x [m] (axes not to scale)"
            } else {
                "x [m]"
            },
            "y [m]",
        )
    };
    let mut chart = chart_on(path, root, &axes, x0..x1, y0..y1, text)?;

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
    legend(path, &mut chart, SeriesLabelPosition::UpperLeft, text)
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
    let text = text_on(style);
    let (w, h) = (style.width.max(200), style.height.max(200));
    render_png(path, (w, h), |root| {
        draw_errors(path, root, errors, title, text)
    })?;
    Ok(PlotInfo {
        text_rendered: text,
    })
}

/// The error chart of [`plot_errors_with`] on any area (also a panel of the recording plot).
pub(crate) fn draw_errors(
    path: &Path,
    area: &Area<'_>,
    errors: &[FrameError],
    title: &str,
    text: bool,
) -> Result<(), EvalError> {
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
    let axes = Axes {
        x_format: Some(&tick),
        y_format: Some(&tick),
        ..Axes::new(title, "time [s]", "absolute error [m]")
    };
    let mut chart = chart_on(path, area, &axes, 0.0..t1, 0.0..e1, text)?;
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
    legend(path, &mut chart, SeriesLabelPosition::UpperLeft, text)
}
