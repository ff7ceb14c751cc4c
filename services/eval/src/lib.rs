//! egoradar evaluation: ATE, RPE, yaw and drift metrics with evo's definitions, and plots.
//!
//! ```
//! use egoradar_eval::{evaluate, EvalOptions};
//! use egoradar_types::TumPose;
//!
//! let gt: Vec<TumPose> = (0..50)
//!     .map(|k| TumPose { stamp_ns: k * 100_000_000, x: 0.1 * k as f64, y: 0.0, z: 0.0, yaw: 0.0 })
//!     .collect();
//! let est: Vec<TumPose> = gt.iter().map(|p| TumPose { y: 0.02, ..*p }).collect();
//! let m = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
//! assert!((m.ate_rmse_m - 0.02).abs() < 1e-12);
//! assert!(m.ate_rmse_aligned_m.unwrap() < 1e-9);
//! ```

pub mod associate;
pub mod metrics;
pub mod plot;
pub mod recording_plot;

pub use associate::associate;
pub use metrics::{
    evaluate, evaluate_detailed, evaluate_files, umeyama_se2, EvalError, EvalOptions, Evaluation,
    FrameError, Metrics,
};
pub use plot::{
    font_available, plot_errors, plot_errors_with, plot_trajectory, plot_trajectory_with, PlotInfo,
    PlotStyle, TextMode,
};
pub use recording_plot::{
    plot_recording, RecordingData, RecordingPlotError, RecordingPlotInfo, RecordingPlotOptions,
};

use std::path::{Path, PathBuf};

/// Files written by [`write_report`].
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub metrics_json: PathBuf,
    pub trajectory_png: PathBuf,
    pub errors_png: PathBuf,
    pub text_rendered: bool,
}

/// Write `metrics.json`, `trajectory.png` and `errors.png` into `dir` (created if needed).
/// Set `evaluation.metrics.frames_dropped` before calling.
pub fn write_report(dir: &Path, evaluation: &Evaluation, title: &str) -> Result<Report, EvalError> {
    let io = |path: &Path, source| EvalError::Io {
        path: path.display().to_string(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let metrics_json = dir.join("metrics.json");
    std::fs::write(&metrics_json, evaluation.metrics.to_json() + "\n")
        .map_err(|e| io(&metrics_json, e))?;
    let gt: Vec<_> = evaluation.pairs.iter().map(|p| p.0).collect();
    let est: Vec<_> = evaluation.pairs.iter().map(|p| p.1).collect();
    let trajectory_png = dir.join("trajectory.png");
    let a = plot_trajectory(&trajectory_png, &gt, &est, &format!("{title}: trajectory"))?;
    let errors_png = dir.join("errors.png");
    let b = plot_errors(
        &errors_png,
        &evaluation.per_frame,
        &format!("{title}: absolute error"),
    )?;
    Ok(Report {
        metrics_json,
        trajectory_png,
        errors_png,
        text_rendered: a.text_rendered && b.text_rendered,
    })
}
