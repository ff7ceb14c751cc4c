//! `egoradar eval --gt GT.tum --est EST.tum [--json] [--plots DIR]`: evo's trajectory metrics.

use anyhow::{Context, Result};
use egoradar_eval::{evaluate_files, write_report, EvalOptions};
use std::path::Path;

pub fn eval(
    gt: &Path,
    est: &Path,
    json: bool,
    plots: Option<&Path>,
    max_time_diff_s: f64,
) -> Result<()> {
    let opts = EvalOptions {
        max_time_diff_s,
        ..EvalOptions::default()
    };
    let evaluation = evaluate_files(gt, est, &opts)
        .with_context(|| format!("evaluating {} against {}", est.display(), gt.display()))?;
    if let Some(dir) = plots {
        let title = est
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let report = write_report(dir, &evaluation, &title)?;
        eprintln!(
            "wrote {}, {} and {}",
            report.metrics_json.display(),
            report.trajectory_png.display(),
            report.errors_png.display()
        );
    }
    let m = &evaluation.metrics;
    if json {
        println!("{}", m.to_json());
    } else {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.4}")).unwrap_or_else(|| "n/a".into());
        println!("frames                {}", m.frames);
        println!(
            "path length           {:.3} m over {:.1} s",
            m.path_length_m, m.duration_s
        );
        println!(
            "ATE rmse/mean/max     {:.4} / {:.4} / {:.4} m",
            m.ate_rmse_m, m.ate_mean_m, m.ate_max_m
        );
        println!("ATE rmse (aligned)    {} m", opt(m.ate_rmse_aligned_m));
        println!("ATE yaw rmse          {:.3} deg", m.ate_yaw_rmse_deg);
        println!(
            "RPE per metre         {} % trans, {} deg/m yaw",
            opt(m.rpe_trans_per_m_pct),
            opt(m.rpe_yaw_deg_per_m)
        );
        println!(
            "KITTI drift           {} % trans, {} deg/m yaw",
            opt(m.drift_trans_pct),
            opt(m.drift_yaw_deg_per_m)
        );
    }
    Ok(())
}
