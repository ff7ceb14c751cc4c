//! Re-run the grid-search odometry offline on a run's recorded maps and keypoints, with
//! changed settings, and see how it turns: each turn of the ground truth with the yaw the
//! odometry measured over it, and the yaw ATE. For tuning the matcher without re-simulating
//! the radar (a warehouse flight re-runs in tens of seconds).
//!
//! ```text
//! cargo run --release --example grid_turns -- RUN_DIR [key=value ...]
//! cargo run --release --example grid_turns -- /tmp/f2 keyframe.enabled=true grid.max_elevation_deg=0.0
//! ```
//! `RUN_DIR` holds `recording.mcap` (with `config`, `range_azimuth` and `keypoints`) and
//! `groundtruth.tum`; each `key=value` is a TOML line of the matcher's `[process.matcher]`
//! grid settings.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use egoradar_matcher::{GridOdometry, GridOdometryConfig};
use egoradar_recorder::{decode_message, read_recording_with};
use egoradar_types::frames::{parse_tum, wrap_angle};
use egoradar_types::msg::{Detection, RangeAzimuthHeader};
use egoradar_types::topics::{
    parse_service_name, Keypoints, RadarConfigTopic, RangeAzimuth, Topic,
};
use egoradar_types::{RadarConfig, Se2, TumPose};

/// A ground-truth yaw rate above this is a turn, rad/s.
const TURN_RATE: f64 = 0.05;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(
        args.next()
            .context("usage: grid_turns RUN_DIR [key=value ...]")?,
    );
    let overrides: Vec<String> = args.collect();
    let cfg: GridOdometryConfig =
        toml::from_str(&overrides.join("\n")).with_context(|| format!("settings {overrides:?}"))?;

    let mut radar = None;
    let mut maps: BTreeMap<u64, (RangeAzimuthHeader, Vec<f32>)> = BTreeMap::new();
    let mut keypoints: BTreeMap<u64, Vec<Detection>> = BTreeMap::new();
    let mut failure = None;
    let recording = dir.join("recording.mcap");
    let report = read_recording_with(&recording, |m| {
        let Some((_, topic)) = parse_service_name(m.topic.trim_start_matches('/')) else {
            return;
        };
        let header_len = match topic {
            t if t == RangeAzimuth::NAME => size_of::<RangeAzimuthHeader>(),
            t if t == Keypoints::NAME => size_of::<<Keypoints as Topic>::Header>(),
            t if t == RadarConfigTopic::NAME => size_of::<<RadarConfigTopic as Topic>::Header>(),
            _ => return,
        };
        if m.data.len() < header_len {
            failure.get_or_insert(format!("{} message {} is cut short", m.topic, m.sequence));
            return;
        }
        let (h, e) = m.data.split_at(header_len);
        let decoded = match topic {
            t if t == RangeAzimuth::NAME => decode_message::<RangeAzimuth>(h, e).map(|(h, p)| {
                if !h.stream.is_end_of_stream() {
                    maps.insert(h.stream.stamp_ns, (h, p));
                }
            }),
            t if t == Keypoints::NAME => decode_message::<Keypoints>(h, e).map(|(h, k)| {
                if !h.stream.is_end_of_stream() {
                    keypoints.insert(h.stream.stamp_ns, k);
                }
            }),
            _ => decode_message::<RadarConfigTopic>(h, e).map(|(_, text)| {
                if radar.is_none() {
                    radar = Some(String::from_utf8_lossy(&text).into_owned());
                }
            }),
        };
        if let Err(e) = decoded {
            failure.get_or_insert(format!("{} message {}: {e}", m.topic, m.sequence));
        }
    })?;
    if let Some(f) = failure {
        bail!("{}: {f}", recording.display());
    }
    if let Some((at, why)) = &report.stopped_at {
        eprintln!("{}: read up to byte {at} ({why})", recording.display());
    }
    let radar =
        RadarConfig::from_toml(&radar.context("the recording has no radar configuration")?)?;
    let m = radar.mount;
    let mut odo = GridOdometry::new(cfg, Se2::new(m.x_m, m.y_m, m.yaw_rad))?;

    let mut est = Vec::new();
    let mut invalid = 0;
    for (stamp, (h, power)) in &maps {
        let Some(kps) = keypoints.get(stamp) else {
            continue;
        };
        match odo.process(h, power, kps) {
            Ok(Some(out)) => {
                invalid += (out.odometry.flags != 0) as u32;
                let p = out.odometry.pose;
                est.push(TumPose {
                    stamp_ns: *stamp,
                    x: p.x,
                    y: p.y,
                    z: 0.0,
                    yaw: p.yaw,
                });
            }
            Ok(None) => est.push(TumPose {
                stamp_ns: *stamp,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                yaw: 0.0,
            }),
            Err(e) => eprintln!("frame at {stamp} ns: {e}"),
        }
    }
    let gt_path = dir.join("groundtruth.tum");
    let gt = parse_tum(&std::fs::read_to_string(&gt_path).context("groundtruth.tum")?)
        .with_context(|| gt_path.display().to_string())?;
    let pairs = egoradar_eval::associate(&gt, &est, 1_000_000);
    if pairs.len() < 2 {
        bail!("fewer than two estimated poses match the ground truth");
    }
    // Yaw relative to the first pose, unwrapped along the run.
    let (g0, e0) = (gt[pairs[0].0].yaw, est[pairs[0].1].yaw);
    let mut yaw_err2 = 0.0;
    // The open segment: a turn (Σ true, Σ estimated yaw) or a straight (Σ drift, frames).
    let (mut turn_gt, mut turn_est, mut in_turn) = (0.0, 0.0, false);
    let (mut sum_gt, mut sum_est) = (0.0, 0.0);
    let mut straight_drift = 0.0;
    let (mut seg_drift, mut seg_frames) = (0.0, 0u32);
    let (mut seg_sq, mut segs) = (0.0, 0u32);
    let mut close_turn = |turn_gt: f64, turn_est: f64| {
        println!(
            "  {:8.2}° → {:8.2}°  (×{:.4}, error {:+.2}°)",
            turn_gt.to_degrees(),
            turn_est.to_degrees(),
            turn_est / turn_gt,
            (turn_est - turn_gt).to_degrees()
        );
        sum_gt += turn_gt.abs();
        sum_est += turn_est * turn_gt.signum();
    };
    let mut close_straight = |seg_drift: f64, seg_frames: u32| {
        if seg_frames > 1 {
            seg_sq += seg_drift * seg_drift;
            segs += 1;
            println!(
                "  straight: {seg_frames:4} frames, yaw drift {:+.2}°",
                seg_drift.to_degrees()
            );
        }
    };
    println!("straights and turns (ground truth vs odometry):");
    for w in pairs.windows(2) {
        let (a, b) = (w[0], w[1]);
        let dg = wrap_angle(gt[b.0].yaw - gt[a.0].yaw);
        let de = wrap_angle(est[b.1].yaw - est[a.1].yaw);
        let dt = (gt[b.0].stamp_ns - gt[a.0].stamp_ns) as f64 * 1e-9;
        let turning = dt > 0.0 && (dg / dt).abs() > TURN_RATE;
        if turning && !in_turn {
            close_straight(seg_drift, seg_frames);
            (seg_drift, seg_frames, in_turn) = (0.0, 0, true);
        } else if !turning && in_turn {
            close_turn(turn_gt, turn_est);
            (turn_gt, turn_est, in_turn) = (0.0, 0.0, false);
        }
        if turning {
            turn_gt += dg;
            turn_est += de;
        } else {
            straight_drift += de - dg;
            seg_drift += de - dg;
            seg_frames += 1;
        }
        let e = wrap_angle((est[b.1].yaw - e0) - (gt[b.0].yaw - g0));
        yaw_err2 += e * e;
    }
    if in_turn {
        close_turn(turn_gt, turn_est);
    } else {
        close_straight(seg_drift, seg_frames);
    }
    println!(
        "frames {}, invalid steps {invalid}, keyframes {}; all turns ×{:.4}; yaw drift on the straights {:+.2}° (rms per straight {:.2}°); ATE_yaw rmse {:.3}°",
        est.len(),
        odo.keyframes(),
        sum_est / sum_gt.max(f64::MIN_POSITIVE),
        straight_drift.to_degrees(),
        (seg_sq / segs.max(1) as f64).sqrt().to_degrees(),
        (yaw_err2 / (pairs.len() - 1) as f64).sqrt().to_degrees()
    );
    Ok(())
}
