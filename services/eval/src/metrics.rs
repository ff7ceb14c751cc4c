//! Trajectory metrics with evo's definitions (planar): APE/ATE on the translation part and the
//! yaw angle, with and without SE(2) Umeyama alignment; RPE per frame and per distance
//! travelled (evo's consecutive path-length pairs on the reference); KITTI-style drift.

use crate::associate::{associate, sorted};
use egoradar_types::frames::wrap_angle;
use egoradar_types::{Se2, TumPose};
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalOptions {
    /// Poses further apart in time are not associated, s (evo's `--t_max_diff`).
    pub max_time_diff_s: f64,
    /// Path length of an RPE segment on the reference, m (evo's `--delta 1 --delta_unit m`).
    pub rpe_delta_m: f64,
    /// KITTI drift segment lengths, m; empty = 10 %, 20 %, ..., 80 % of the reference path
    /// (KITTI's 100–800 m suit cars, not a wheelchair in a corridor).
    pub drift_lengths_m: Vec<f64>,
    /// Every this many frames starts a drift segment (KITTI uses 10).
    pub drift_step_frames: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            max_time_diff_s: 0.01,
            rpe_delta_m: 1.0,
            drift_lengths_m: Vec::new(),
            drift_step_frames: 1,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("the {0} trajectory is empty")]
    Empty(&'static str),
    #[error("no {which} pose matches within {max_time_diff_s} s of the other trajectory")]
    NoMatches {
        which: &'static str,
        max_time_diff_s: f64,
    },
    #[error("{which} pose {index} is not finite")]
    NonFinite { which: &'static str, index: usize },
    #[error("evaluation option `{0}`: {1}")]
    Option(&'static str, String),
    #[error("plot {path}: {reason}")]
    Plot { path: String, reason: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Tum {
        path: String,
        source: egoradar_types::frames::TumError,
    },
}

/// The metrics of one run, as written to `metrics.json`. Undefined values (too few poses,
/// a path shorter than one segment) are `null`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Associated pose pairs.
    pub frames: usize,
    /// Frames lost on the way (filled in by the caller, who counts them).
    pub frames_dropped: u64,
    pub gt_poses: usize,
    pub est_poses: usize,
    /// Time span of the associated reference poses, s.
    pub duration_s: f64,
    /// Path length of the associated reference poses, m.
    pub path_length_m: f64,

    /// ATE: position error |p_est − p_gt| per frame, no alignment (both start at one pose).
    pub ate_rmse_m: f64,
    pub ate_mean_m: f64,
    pub ate_median_m: f64,
    pub ate_std_m: f64,
    pub ate_max_m: f64,
    /// ATE after SE(2) Umeyama alignment of the estimate onto the reference.
    pub ate_rmse_aligned_m: Option<f64>,
    pub ate_mean_aligned_m: Option<f64>,
    pub ate_max_aligned_m: Option<f64>,
    /// The alignment applied (estimate → reference).
    pub alignment_x_m: Option<f64>,
    pub alignment_y_m: Option<f64>,
    pub alignment_yaw_deg: Option<f64>,

    /// Yaw ATE: |wrap(yaw_est − yaw_gt)| per frame in degrees (evo APE `angle_deg`), no
    /// alignment; seed 001's ATE_yaw.
    pub ate_yaw_rmse_deg: f64,
    pub ate_yaw_mean_deg: f64,
    pub ate_yaw_max_deg: f64,
    pub ate_yaw_rmse_aligned_deg: Option<f64>,

    /// RPE between consecutive associated frames: ‖t‖ and |angle| of
    /// (G_i⁻¹ G_{i+1})⁻¹ (E_i⁻¹ E_{i+1}).
    pub rpe_frame_trans_rmse_m: Option<f64>,
    pub rpe_frame_trans_mean_m: Option<f64>,
    pub rpe_frame_yaw_rmse_deg: Option<f64>,
    pub rpe_frame_yaw_mean_deg: Option<f64>,

    /// RPE over segments of `rpe_delta_m` of reference path (evo's pairs), each error divided
    /// by its segment's reference path length: RMSE of translation error per metre, percent.
    pub rpe_trans_per_m_pct: Option<f64>,
    /// The same for yaw: RMSE of yaw error per metre, degrees per metre.
    pub rpe_yaw_deg_per_m: Option<f64>,
    pub rpe_delta_m: f64,
    pub rpe_segments: usize,

    /// KITTI drift: mean translation error per segment length, percent, and rotation error
    /// per metre, over all start frames and `drift_lengths_m`.
    pub drift_trans_pct: Option<f64>,
    pub drift_yaw_deg_per_m: Option<f64>,
    pub drift_lengths_m: Vec<f64>,
    pub drift_segments: usize,

    pub max_time_diff_s: f64,
}

impl Metrics {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

/// Errors of one associated frame, for plots and tables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameError {
    pub stamp_ns: u64,
    /// Seconds since the first associated frame.
    pub t_s: f64,
    pub ate_m: f64,
    pub ate_aligned_m: Option<f64>,
    pub yaw_deg: f64,
}

/// Everything an evaluation computes.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub metrics: Metrics,
    /// (reference pose, estimated pose) of each associated frame.
    pub pairs: Vec<(TumPose, TumPose)>,
    pub per_frame: Vec<FrameError>,
    /// The estimate after alignment (one per associated frame), if an alignment exists.
    pub aligned_est: Option<Vec<TumPose>>,
    pub alignment: Option<Se2>,
}

fn se2(p: &TumPose) -> Se2 {
    Se2::new(p.x, p.y, p.yaw)
}

/// Root mean square, mean, median, std, max.
fn stats(v: &[f64]) -> (f64, f64, f64, f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0, 0.0, 0.0, 0.0);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let rmse = (v.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let std = (v.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let median = if s.len() % 2 == 1 {
        s[s.len() / 2]
    } else {
        0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2])
    };
    (rmse, mean, median, std, max)
}

fn rmse(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| stats(v).0)
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| stats(v).1)
}

/// SE(2) Umeyama (no scale): the rigid A minimising Σ |A(src_i) − dst_i|². With the source
/// points all at one place the rotation is unobservable and only a translation is returned.
pub fn umeyama_se2(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Se2> {
    if src.len() != dst.len() || src.is_empty() {
        return None;
    }
    let n = src.len() as f64;
    let cs = src
        .iter()
        .fold(Vector2::zeros(), |a, p| a + Vector2::from(*p))
        / n;
    let cd = dst
        .iter()
        .fold(Vector2::zeros(), |a, p| a + Vector2::from(*p))
        / n;
    let mut h = Matrix2::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (Vector2::from(*s) - cs) * (Vector2::from(*d) - cd).transpose();
    }
    let yaw = if h.norm() < 1e-12 {
        0.0
    } else {
        // The 2-D Kabsch/Umeyama optimum in closed form: the angle of the cross-covariance,
        // which is always a proper rotation (no reflection case in this parametrisation).
        (h[(0, 1)] - h[(1, 0)]).atan2(h[(0, 0)] + h[(1, 1)])
    };
    let (s, c) = yaw.sin_cos();
    let t = cd - Vector2::new(c * cs.x - s * cs.y, s * cs.x + c * cs.y);
    let out = Se2::new(t.x, t.y, yaw);
    (out.x.is_finite() && out.y.is_finite() && out.yaw.is_finite()).then_some(out)
}

/// Metrics only.
pub fn evaluate(gt: &[TumPose], est: &[TumPose], opts: &EvalOptions) -> Result<Metrics, EvalError> {
    evaluate_detailed(gt, est, opts).map(|e| e.metrics)
}

/// Metrics, per-frame errors and the aligned estimate.
pub fn evaluate_detailed(
    gt: &[TumPose],
    est: &[TumPose],
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    if !(opts.max_time_diff_s.is_finite() && opts.max_time_diff_s >= 0.0) {
        return Err(EvalError::Option(
            "max_time_diff_s",
            "must be finite and not negative".into(),
        ));
    }
    if !(opts.rpe_delta_m.is_finite() && opts.rpe_delta_m > 0.0) {
        return Err(EvalError::Option(
            "rpe_delta_m",
            "must be positive and finite".into(),
        ));
    }
    if opts
        .drift_lengths_m
        .iter()
        .any(|l| !(l.is_finite() && *l > 0.0))
    {
        return Err(EvalError::Option(
            "drift_lengths_m",
            "lengths must be positive and finite".into(),
        ));
    }
    for (which, poses) in [("ground-truth", gt), ("estimated", est)] {
        if poses.is_empty() {
            return Err(EvalError::Empty(which));
        }
        if let Some(index) = poses
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()))
        {
            return Err(EvalError::NonFinite { which, index });
        }
    }
    let (gt_s, est_s) = (sorted(gt), sorted(est));
    let max_diff_ns = (opts.max_time_diff_s * 1e9).round() as u64;
    let idx = associate(&gt_s, &est_s, max_diff_ns);
    if idx.is_empty() {
        return Err(EvalError::NoMatches {
            which: "estimated",
            max_time_diff_s: opts.max_time_diff_s,
        });
    }
    let pairs: Vec<(TumPose, TumPose)> = idx.iter().map(|&(i, j)| (gt_s[i], est_s[j])).collect();
    let g: Vec<Se2> = pairs.iter().map(|p| se2(&p.0)).collect();
    let e: Vec<Se2> = pairs.iter().map(|p| se2(&p.1)).collect();
    let n = pairs.len();

    let mut m = Metrics {
        frames: n,
        gt_poses: gt.len(),
        est_poses: est.len(),
        duration_s: (pairs[n - 1].0.stamp_ns - pairs[0].0.stamp_ns) as f64 * 1e-9,
        rpe_delta_m: opts.rpe_delta_m,
        max_time_diff_s: opts.max_time_diff_s,
        ..Metrics::default()
    };

    // Cumulative reference path length.
    let mut dist = vec![0.0; n];
    for k in 1..n {
        dist[k] = dist[k - 1] + (g[k].x - g[k - 1].x).hypot(g[k].y - g[k - 1].y);
    }
    m.path_length_m = dist[n - 1];

    // ATE, unaligned.
    let ate: Vec<f64> = g
        .iter()
        .zip(&e)
        .map(|(a, b)| (b.x - a.x).hypot(b.y - a.y))
        .collect();
    let yaw: Vec<f64> = g
        .iter()
        .zip(&e)
        .map(|(a, b)| wrap_angle(b.yaw - a.yaw).abs().to_degrees())
        .collect();
    (
        m.ate_rmse_m,
        m.ate_mean_m,
        m.ate_median_m,
        m.ate_std_m,
        m.ate_max_m,
    ) = stats(&ate);
    let (yr, ym, _, _, yx) = stats(&yaw);
    (m.ate_yaw_rmse_deg, m.ate_yaw_mean_deg, m.ate_yaw_max_deg) = (yr, ym, yx);

    // ATE, aligned.
    let src: Vec<[f64; 2]> = e.iter().map(|p| [p.x, p.y]).collect();
    let dst: Vec<[f64; 2]> = g.iter().map(|p| [p.x, p.y]).collect();
    let alignment = umeyama_se2(&src, &dst);
    let mut ate_aligned: Option<Vec<f64>> = None;
    let mut aligned_est = None;
    if let Some(a) = alignment {
        let moved: Vec<Se2> = e.iter().map(|p| a.compose(p)).collect();
        let errs: Vec<f64> = g
            .iter()
            .zip(&moved)
            .map(|(r, p)| (p.x - r.x).hypot(p.y - r.y))
            .collect();
        let yaw_al: Vec<f64> = g
            .iter()
            .zip(&moved)
            .map(|(r, p)| wrap_angle(p.yaw - r.yaw).abs().to_degrees())
            .collect();
        let (r, mn, _, _, mx) = stats(&errs);
        m.ate_rmse_aligned_m = Some(r);
        m.ate_mean_aligned_m = Some(mn);
        m.ate_max_aligned_m = Some(mx);
        m.ate_yaw_rmse_aligned_deg = rmse(&yaw_al);
        m.alignment_x_m = Some(a.x);
        m.alignment_y_m = Some(a.y);
        m.alignment_yaw_deg = Some(a.yaw.to_degrees());
        aligned_est = Some(
            pairs
                .iter()
                .zip(&moved)
                .map(|((_, est), p)| TumPose {
                    x: p.x,
                    y: p.y,
                    yaw: p.yaw,
                    ..*est
                })
                .collect(),
        );
        ate_aligned = Some(errs);
    }

    // RPE between consecutive frames.
    let rel_err = |i: usize, j: usize| {
        let d = g[i].between(&g[j]).inverse().compose(&e[i].between(&e[j]));
        (d.x.hypot(d.y), wrap_angle(d.yaw).abs().to_degrees())
    };
    let (mut rt, mut ry) = (Vec::new(), Vec::new());
    for k in 1..n {
        let (t, y) = rel_err(k - 1, k);
        rt.push(t);
        ry.push(y);
    }
    m.rpe_frame_trans_rmse_m = rmse(&rt);
    m.rpe_frame_trans_mean_m = mean(&rt);
    m.rpe_frame_yaw_rmse_deg = rmse(&ry);
    m.rpe_frame_yaw_mean_deg = mean(&ry);

    // RPE per metre: evo's consecutive pairs by path length on the reference.
    let mut ids = Vec::new();
    let mut current = 0.0;
    for k in 0..n {
        if k > 0 {
            current += dist[k] - dist[k - 1];
        }
        if current >= opts.rpe_delta_m {
            ids.push(k);
            current = 0.0;
        }
    }
    let (mut pt, mut py) = (Vec::new(), Vec::new());
    for w in ids.windows(2) {
        let len = dist[w[1]] - dist[w[0]];
        if len > 0.0 {
            let (t, y) = rel_err(w[0], w[1]);
            pt.push(100.0 * t / len);
            py.push(y / len);
        }
    }
    m.rpe_segments = pt.len();
    m.rpe_trans_per_m_pct = rmse(&pt);
    m.rpe_yaw_deg_per_m = rmse(&py);

    // KITTI drift.
    let lengths: Vec<f64> = if opts.drift_lengths_m.is_empty() {
        if m.path_length_m > 0.0 {
            (1..=8).map(|k| 0.1 * k as f64 * m.path_length_m).collect()
        } else {
            Vec::new()
        }
    } else {
        opts.drift_lengths_m.clone()
    };
    let (mut dt, mut dr) = (Vec::new(), Vec::new());
    for first in (0..n).step_by(opts.drift_step_frames.max(1)) {
        for &len in &lengths {
            // First frame whose path from `first` exceeds the length.
            let target = dist[first] + len;
            let last = dist.partition_point(|&d| d <= target);
            if last >= n {
                continue;
            }
            let (t, y) = rel_err(first, last);
            dt.push(t / len);
            dr.push(y / len);
        }
    }
    m.drift_segments = dt.len();
    m.drift_trans_pct = mean(&dt).map(|v| 100.0 * v);
    m.drift_yaw_deg_per_m = mean(&dr);
    m.drift_lengths_m = lengths;

    let t0 = pairs[0].0.stamp_ns;
    let per_frame = (0..n)
        .map(|k| FrameError {
            stamp_ns: pairs[k].0.stamp_ns,
            t_s: (pairs[k].0.stamp_ns - t0) as f64 * 1e-9,
            ate_m: ate[k],
            ate_aligned_m: ate_aligned.as_ref().map(|v| v[k]),
            yaw_deg: yaw[k],
        })
        .collect();

    Ok(Evaluation {
        metrics: m,
        pairs,
        per_frame,
        aligned_est,
        alignment,
    })
}

/// Read two TUM files and evaluate them.
pub fn evaluate_files(
    gt_path: &std::path::Path,
    est_path: &std::path::Path,
    opts: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    let read = |p: &std::path::Path| -> Result<Vec<TumPose>, EvalError> {
        let text = std::fs::read_to_string(p).map_err(|source| EvalError::Io {
            path: p.display().to_string(),
            source,
        })?;
        egoradar_types::frames::parse_tum(&text).map_err(|source| EvalError::Tum {
            path: p.display().to_string(),
            source,
        })
    };
    evaluate_detailed(&read(gt_path)?, &read(est_path)?, opts)
}
