//! Evaluation against analytic cases, timestamp association with missing poses, bad input,
//! and plots written as valid PNG files.

use egoradar_eval::{
    evaluate, evaluate_detailed, plot_errors_with, plot_trajectory_with, umeyama_se2, write_report,
    EvalError, EvalOptions, PlotStyle, TextMode,
};
use egoradar_types::frames::{format_tum, wrap_angle};
use egoradar_types::{Se2, TumPose};

const DT_NS: u64 = 100_000_000;

/// A gentle S-curve at 0.1 m per frame.
fn curve(n: usize) -> Vec<TumPose> {
    let mut pose = Se2::IDENTITY;
    (0..n)
        .map(|k| {
            let p = TumPose {
                stamp_ns: 1_000_000_000 + k as u64 * DT_NS,
                x: pose.x,
                y: pose.y,
                z: 0.0,
                yaw: pose.yaw,
            };
            pose = pose.compose(&Se2::new(0.1, 0.0, 0.02 * (k as f64 * 0.05).cos()));
            p
        })
        .collect()
}

fn straight(n: usize) -> Vec<TumPose> {
    (0..n)
        .map(|k| TumPose {
            stamp_ns: k as u64 * DT_NS,
            x: 0.1 * k as f64,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
        })
        .collect()
}

#[test]
fn constant_offset_is_the_unaligned_ate_and_vanishes_when_aligned() {
    let gt = curve(200);
    let est: Vec<TumPose> = gt
        .iter()
        .map(|p| TumPose {
            x: p.x + 0.03,
            y: p.y - 0.04,
            ..*p
        })
        .collect();
    let m = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
    assert_eq!(m.frames, 200);
    for v in [m.ate_rmse_m, m.ate_mean_m, m.ate_max_m, m.ate_median_m] {
        assert!((v - 0.05).abs() < 1e-12, "{v}");
    }
    assert!(m.ate_std_m < 1e-12);
    assert!(m.ate_rmse_aligned_m.unwrap() < 1e-9);
    assert!((m.alignment_x_m.unwrap() + 0.03).abs() < 1e-9);
    assert!(m.alignment_yaw_deg.unwrap().abs() < 1e-9);
    // A translation of the whole run costs nothing relative.
    assert!(m.rpe_frame_trans_rmse_m.unwrap() < 1e-12);
    assert!(m.rpe_trans_per_m_pct.unwrap() < 1e-9);
    assert!(m.drift_trans_pct.unwrap() < 1e-9);
    assert!(m.ate_yaw_rmse_deg < 1e-12);
}

#[test]
fn known_yaw_drift_gives_the_expected_yaw_ate_and_rpe() {
    // Positions exact, yaw drifting by 0.1 degree per frame (1 degree per metre).
    let gt = straight(101);
    let drift = 0.1f64.to_radians();
    let est: Vec<TumPose> = gt
        .iter()
        .enumerate()
        .map(|(k, p)| TumPose {
            yaw: k as f64 * drift,
            ..*p
        })
        .collect();
    let m = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
    let n = 101.0;
    let expected_rmse = 0.1 * ((0..101).map(|k| (k * k) as f64).sum::<f64>() / n).sqrt();
    assert!(
        (m.ate_yaw_rmse_deg - expected_rmse).abs() < 1e-9,
        "{}",
        m.ate_yaw_rmse_deg
    );
    assert!((m.ate_yaw_mean_deg - 5.0).abs() < 1e-9);
    assert!((m.ate_yaw_max_deg - 10.0).abs() < 1e-9);
    assert!(m.ate_rmse_m < 1e-12);
    assert!((m.rpe_frame_yaw_rmse_deg.unwrap() - 0.1).abs() < 1e-9);
    assert!((m.rpe_frame_yaw_mean_deg.unwrap() - 0.1).abs() < 1e-9);
    assert!(
        (m.rpe_yaw_deg_per_m.unwrap() - 1.0).abs() < 1e-6,
        "{:?}",
        m.rpe_yaw_deg_per_m
    );
    assert!(m.rpe_segments >= 8);
    // KITTI divides by the nominal length; the segment overshoots it by up to one frame.
    let d = m.drift_yaw_deg_per_m.unwrap();
    assert!((1.0..1.06).contains(&d), "{d}");
}

#[test]
fn scale_error_is_the_translation_drift() {
    // 1 % too long: 1 % translation error per metre, by RPE and by KITTI drift.
    let gt = straight(201);
    let est: Vec<TumPose> = gt
        .iter()
        .map(|p| TumPose {
            x: p.x * 1.01,
            ..*p
        })
        .collect();
    let m = evaluate(&gt, &est, &EvalOptions::default()).unwrap();
    assert!((m.rpe_trans_per_m_pct.unwrap() - 1.0).abs() < 1e-6);
    let d = m.drift_trans_pct.unwrap();
    assert!((1.0..1.06).contains(&d), "{d}");
    assert!((m.ate_max_m - 0.2).abs() < 1e-9);
    assert!((m.path_length_m - 20.0).abs() < 1e-9);
    assert!((m.duration_s - 20.0).abs() < 1e-9);
    assert_eq!(m.drift_lengths_m.len(), 8);
}

#[test]
fn association_skips_missing_poses_and_respects_the_tolerance() {
    let gt = curve(100);
    // The estimator dropped every 10th frame and stamps 4 ms late.
    let est: Vec<TumPose> = gt
        .iter()
        .enumerate()
        .filter(|(k, _)| k % 10 != 5)
        .map(|(_, p)| TumPose {
            stamp_ns: p.stamp_ns + 4_000_000,
            ..*p
        })
        .collect();
    let ev = evaluate_detailed(&gt, &est, &EvalOptions::default()).unwrap();
    assert_eq!(ev.metrics.frames, 90);
    assert_eq!((ev.metrics.gt_poses, ev.metrics.est_poses), (100, 90));
    assert!(ev.metrics.ate_max_m < 1e-12, "pairs are the same poses");
    assert!(ev
        .pairs
        .iter()
        .all(|(g, e)| e.stamp_ns - g.stamp_ns == 4_000_000));
    // Shuffled input is sorted first.
    let mut shuffled = est.clone();
    shuffled.reverse();
    assert_eq!(
        evaluate(&gt, &shuffled, &EvalOptions::default())
            .unwrap()
            .frames,
        90
    );
    // Too tight a tolerance: nothing matches, an error says so.
    let tight = EvalOptions {
        max_time_diff_s: 0.001,
        ..EvalOptions::default()
    };
    assert!(matches!(
        evaluate(&gt, &est, &tight),
        Err(EvalError::NoMatches { .. })
    ));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let gt = straight(10);
    assert!(matches!(
        evaluate(&[], &gt, &EvalOptions::default()),
        Err(EvalError::Empty("ground-truth"))
    ));
    let mut nan = gt.clone();
    nan[3].yaw = f64::NAN;
    assert!(matches!(
        evaluate(&gt, &nan, &EvalOptions::default()),
        Err(EvalError::NonFinite { index: 3, .. })
    ));
    let bad = EvalOptions {
        rpe_delta_m: 0.0,
        ..EvalOptions::default()
    };
    assert!(matches!(
        evaluate(&gt, &gt, &bad),
        Err(EvalError::Option("rpe_delta_m", _))
    ));
    // One pose: defined where it can be, null where it cannot.
    let m = evaluate(&gt[..1], &gt[..1], &EvalOptions::default()).unwrap();
    assert_eq!(m.frames, 1);
    assert!(m.rpe_frame_trans_rmse_m.is_none() && m.rpe_trans_per_m_pct.is_none());
    let json: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
    assert!(json["rpe_trans_per_m_pct"].is_null());
    // Static estimate: the alignment has no rotation to find, and nothing is NaN.
    let still: Vec<TumPose> = gt.iter().map(|p| TumPose { x: 0.0, ..*p }).collect();
    let m = evaluate(&gt, &still, &EvalOptions::default()).unwrap();
    assert!(m.ate_rmse_aligned_m.unwrap().is_finite());
}

#[test]
fn umeyama_recovers_a_known_rigid_motion() {
    let gt = curve(80);
    let a = Se2::new(1.5, -2.0, 0.7);
    let src: Vec<[f64; 2]> = gt.iter().map(|p| [p.x, p.y]).collect();
    let dst: Vec<[f64; 2]> = src.iter().map(|p| a.transform_point(*p)).collect();
    let est = umeyama_se2(&src, &dst).unwrap();
    assert!((est.x - a.x).abs() < 1e-9 && (est.y - a.y).abs() < 1e-9);
    assert!(wrap_angle(est.yaw - a.yaw).abs() < 1e-12);
}

fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.len() < 24 || &bytes[..8] != b"\x89PNG\r\n\x1a\n" || &bytes[12..16] != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes(bytes[16..20].try_into().ok()?);
    let h = u32::from_be_bytes(bytes[20..24].try_into().ok()?);
    Some((w, h))
}

#[test]
fn plots_are_valid_png_with_text_or_without() {
    let dir = tempfile::tempdir().unwrap();
    let gt = curve(150);
    let est: Vec<TumPose> = gt
        .iter()
        .enumerate()
        .map(|(k, p)| TumPose {
            y: p.y + 0.0005 * k as f64,
            ..*p
        })
        .collect();
    let ev = evaluate_detailed(&gt, &est, &EvalOptions::default()).unwrap();
    let style = PlotStyle {
        width: 640,
        height: 480,
        text: TextMode::Auto,
    };
    let off = PlotStyle {
        text: TextMode::Off,
        ..style
    };
    let (a, b) = (
        dir.path().join("traj.png"),
        dir.path().join("traj_plain.png"),
    );
    let info = plot_trajectory_with(&a, &gt, &est, "test trajectory", &style).unwrap();
    let plain = plot_trajectory_with(&b, &gt, &est, "test trajectory", &off).unwrap();
    assert!(!plain.text_rendered);
    let (ea, eb) = (dir.path().join("err.png"), dir.path().join("err_plain.png"));
    plot_errors_with(&ea, &ev.per_frame, "errors", &style).unwrap();
    plot_errors_with(&eb, &ev.per_frame, "errors", &off).unwrap();
    for p in [&a, &b, &ea, &eb] {
        let bytes = std::fs::read(p).unwrap();
        assert_eq!(png_size(&bytes), Some((640, 480)), "{}", p.display());
        let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
        // Something was drawn: not a blank canvas, and some red (the estimate) is there.
        assert!(img.pixels().any(|px| px.0 != [255, 255, 255]));
        assert!(img
            .pixels()
            .any(|px| px.0[0] > 180 && px.0[1] < 120 && px.0[2] < 120));
    }
    if info.text_rendered {
        // Text changes the picture: the labelled plot differs from the plain one.
        assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    } else {
        eprintln!("no font on this machine: text fallback exercised");
    }
    // The report: metrics.json with the keys, and both plots.
    let mut ev = ev;
    ev.metrics.frames_dropped = 2;
    let report = write_report(&dir.path().join("run"), &ev, "unit").unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report.metrics_json).unwrap()).unwrap();
    for key in [
        "frames",
        "frames_dropped",
        "ate_rmse_m",
        "ate_mean_m",
        "ate_max_m",
        "ate_rmse_aligned_m",
        "ate_yaw_rmse_deg",
        "rpe_trans_per_m_pct",
        "rpe_yaw_deg_per_m",
    ] {
        assert!(json.get(key).is_some_and(|v| !v.is_null()), "{key}");
    }
    assert_eq!(json["frames_dropped"], 2);
    assert!(png_size(&std::fs::read(&report.errors_png).unwrap()).is_some());
    // And the TUM files the rest of the system writes go through the file API.
    let (g, e) = (dir.path().join("gt.tum"), dir.path().join("est.tum"));
    std::fs::write(&g, format_tum("odom", &gt)).unwrap();
    std::fs::write(&e, format_tum("odom", &est)).unwrap();
    let from_files = egoradar_eval::evaluate_files(&g, &e, &EvalOptions::default()).unwrap();
    assert_eq!(from_files.metrics.frames, 150);
    assert!((from_files.metrics.ate_max_m - ev.metrics.ate_max_m).abs() < 1e-5);
}
