//! Re-run the odometry offline on a run's recording, with changed settings, and see how it
//! turns: each turn of the ground truth with the yaw the odometry measured over it, the yaw
//! drift of each straight, the steps whose yaw is off by more than 1°, and the yaw ATE. For
//! tuning a matcher without re-simulating the radar (a warehouse flight re-runs in seconds).
//!
//! ```text
//! cargo run --release --example odometry_turns -- RUN_DIR grid|icp|fused [key=value ...]
//! cargo run --release --example odometry_turns -- /tmp/f2 grid keyframe.max_rotation_deg=6.0
//! cargo run --release --example odometry_turns -- /tmp/fi icp keyframe.enabled=false
//! ```
//! `RUN_DIR` holds `recording.mcap` and `groundtruth.tum`. `grid` re-runs the grid search on
//! the recorded `range_azimuth` maps and `keypoints` (and needs the `config`), `icp` the ICP
//! odometry on the recorded `tracks`, `fused` the default on all of them and the
//! `detections`, each by the one driver the matcher process runs; each `key=value` is a TOML
//! line of that method's `[process.matcher]` settings.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use egoradar_matcher::{MeasuredTurn, Method, RadarFrame};
use egoradar_recorder::{read_recording_with, RecordedMessage, TypedReader};
use egoradar_tracker::{EstimatedTurn, Tracker, TrackerConfig};
use egoradar_types::frames::{parse_tum, wrap_angle};
use egoradar_types::msg::{Detection, RangeAzimuthHeader, Track, FLAG_INVALID};
use egoradar_types::topics::{
    parse_service_name, Detections, Keypoints, RadarConfigTopic, RangeAzimuth, Topic, Tracks,
};
use egoradar_types::{RadarConfig, Se2, TumPose};

/// A ground-truth yaw rate above this is a turn, rad/s.
const TURN_RATE: f64 = 0.05;
/// A step whose yaw is off the truth's by more than this is listed, rad.
const STEP_YAW_OUTLIER: f64 = 1.0 * std::f64::consts::PI / 180.0;

/// What the recording holds for the odometry, by stamp.
#[derive(Default)]
struct Recorded {
    /// The tracker is re-run: asked for, or the recorded tracks are of another layout.
    retrack: bool,
    radar: Option<String>,
    maps: BTreeMap<u64, (RangeAzimuthHeader, Vec<f32>)>,
    keypoints: BTreeMap<u64, Vec<Detection>>,
    tracks: BTreeMap<u64, Vec<Track>>,
    /// The tracker's turn of each frame, when it measured one.
    turns: BTreeMap<u64, MeasuredTurn>,
    /// Detections, empty for a frame the DSP flagged (the tracker only predicts then).
    detections: BTreeMap<u64, Vec<Detection>>,
}

impl Recorded {
    /// One message; a topic whose recorded layout is not this build's is left out (for the
    /// tracks, the tracker is then re-run on the detections).
    fn add(&mut self, reader: &mut TypedReader, m: &RecordedMessage) -> Result<(), String> {
        let Some((_, topic)) = parse_service_name(m.topic.trim_start_matches('/')) else {
            return Ok(());
        };
        match topic {
            t if t == RangeAzimuth::NAME => {
                if let Some((h, p)) = reader.decode::<RangeAzimuth>(m)? {
                    if !h.stream.is_end_of_stream() {
                        self.maps.insert(h.stream.stamp_ns, (h, p));
                    }
                }
            }
            t if t == Keypoints::NAME => {
                if let Some((h, k)) = reader.decode::<Keypoints>(m)? {
                    if !h.stream.is_end_of_stream() {
                        self.keypoints.insert(h.stream.stamp_ns, k);
                    }
                }
            }
            t if t == Tracks::NAME && !self.retrack => match reader.decode::<Tracks>(m)? {
                None => {
                    self.retrack = true;
                    self.tracks.clear();
                    self.turns.clear();
                }
                Some((h, k)) if !h.stream.is_end_of_stream() => {
                    self.tracks.insert(h.stream.stamp_ns, k);
                    if let Some(turn) = MeasuredTurn::of(&h) {
                        self.turns.insert(h.stream.stamp_ns, turn);
                    }
                }
                Some(_) => {}
            },
            t if t == Detections::NAME => {
                if let Some((h, d)) = reader.decode::<Detections>(m)? {
                    if !h.stream.is_end_of_stream() {
                        let usable = h.stream.flags & FLAG_INVALID == 0;
                        self.detections
                            .insert(h.stream.stamp_ns, if usable { d } else { Vec::new() });
                    }
                }
            }
            t if t == RadarConfigTopic::NAME && self.radar.is_none() => {
                if let Some((_, text)) = reader.decode::<RadarConfigTopic>(m)? {
                    self.radar = Some(String::from_utf8_lossy(&text).into_owned());
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// One estimated pose, and what the matcher said about the step to it.
struct Estimate {
    pose: TumPose,
    note: String,
}

fn estimate(stamp_ns: u64, p: Se2, note: String) -> Estimate {
    Estimate {
        pose: TumPose {
            stamp_ns,
            x: p.x,
            y: p.y,
            z: 0.0,
            yaw: p.yaw,
        },
        note,
    }
}

/// The method's driver (as the matcher process builds it) over the recorded frames: poses,
/// invalid steps, the driver's counters.
fn run(rec: &Recorded, method: &str, settings: &str) -> Result<(Vec<Estimate>, u32, String)> {
    let method = match method {
        "fused" => Method::Fused(toml::from_str(settings).context("fused settings")?),
        "icp" => Method::Icp(toml::from_str(settings).context("ICP settings")?),
        "grid" => Method::Grid(toml::from_str(settings).context("grid settings")?),
        other => bail!("method `{other}`: expected grid, icp or fused"),
    };
    let mount = match (&rec.radar, method.needs_mount()) {
        (Some(radar), true) => {
            let m = RadarConfig::from_toml(radar)?.mount;
            Se2::new(m.x_m, m.y_m, m.yaw_rad)
        }
        (None, true) => bail!("the recording has no radar configuration"),
        (_, false) => Se2::IDENTITY,
    };
    let mut driver = method.driver(mount)?;
    // A frame for each stamp of its first topic: the tracks, or (the grid search) the maps.
    let stamps: Vec<u64> = match method.topics()[0] {
        true => rec.tracks.keys().copied().collect(),
        false => rec.maps.keys().copied().collect(),
    };
    let (mut est, mut invalid) = (Vec::new(), 0);
    let (no_tracks, none) = (Vec::new(), Vec::new());
    for stamp in stamps {
        let frame = RadarFrame {
            stamp_ns: stamp,
            tracks: rec.tracks.get(&stamp).unwrap_or(&no_tracks),
            turn: rec.turns.get(&stamp).copied(),
            detections: rec.detections.get(&stamp).unwrap_or(&none),
            map: rec.maps.get(&stamp).map(|(h, p)| (h, p.as_slice())),
            keypoints: rec.keypoints.get(&stamp).unwrap_or(&none),
        };
        match driver.process(&frame) {
            Ok(Some(out)) => {
                invalid += (out.odometry.flags != 0) as u32;
                let s = &out.odometry.step;
                let note =
                    format!(
                    "by {:?}{}, {} points, residual {:.3}, {} tracks, {} detections, turn {:+.2}°",
                    driver.source_names(out.sources),
                    if out.sources.prediction { " (Doppler and turn)" } else { "" },
                    s.points_used,
                    s.residual,
                    frame.tracks.len(),
                    frame.detections.len(),
                    frame.turn.map_or(f64::NAN, |t| t.yaw_rad.to_degrees())
                );
                est.push(estimate(stamp, out.odometry.pose, note));
            }
            Ok(None) => est.push(estimate(stamp, Se2::IDENTITY, String::new())),
            Err(e) => eprintln!("frame at {stamp} ns: {e}"),
        }
        driver.catch_up();
    }
    let counters = driver
        .counters()
        .iter()
        .map(|(k, n)| format!("{k} {n}"))
        .collect::<Vec<_>>()
        .join(", ");
    Ok((est, invalid, counters))
}

/// The tracker re-run over the recorded detections with the radar's defaults and
/// `overrides` (TOML of its settings), as the pipeline's tracker process does: the tracks of
/// each frame, and the turn it applied to them, rad.
#[allow(clippy::type_complexity)]
fn retrack(
    rec: &Recorded,
    overrides: &str,
) -> Result<(BTreeMap<u64, Vec<Track>>, Vec<Option<EstimatedTurn>>)> {
    let radar = rec
        .radar
        .as_deref()
        .context("the recording has no radar configuration")?;
    let mut table =
        toml::Table::try_from(TrackerConfig::from_radar(&RadarConfig::from_toml(radar)?))?;
    let overrides: toml::Table = toml::from_str(overrides).context("tracker settings")?;
    egoradar_types::config::merge_toml(&mut table, &overrides);
    let mut tracker = Tracker::new(table.try_into().context("tracker settings")?)?;
    let (mut tracks, mut turns) = (BTreeMap::new(), Vec::new());
    for (&stamp, detections) in &rec.detections {
        tracks.insert(stamp, tracker.update(stamp, detections, None)?);
        turns.push(tracker.last_estimated_turn());
    }
    Ok((tracks, turns))
}

fn ground_truth(dir: &std::path::Path) -> Result<Vec<TumPose>> {
    let path = dir.join("groundtruth.tum");
    parse_tum(&std::fs::read_to_string(&path).context("groundtruth.tum")?)
        .with_context(|| path.display().to_string())
}

/// The tracker's turn per frame against the true yaw change.
fn report_turns(
    dir: &std::path::Path,
    rec: &Recorded,
    turns: &[Option<EstimatedTurn>],
) -> Result<()> {
    let gt: BTreeMap<u64, f64> = ground_truth(dir)?
        .into_iter()
        .map(|p| (p.stamp_ns, p.yaw))
        .collect();
    let stamps: Vec<u64> = rec.detections.keys().copied().collect();
    let (mut sq, mut n, mut over1) = (0.0, 0u32, 0u32);
    // Σ error while turning and while going straight.
    let (mut turning_err, mut straight_err, mut turned) = (0.0, 0.0, 0.0);
    for (k, w) in stamps.windows(2).enumerate() {
        let (Some(a), Some(b)) = (gt.get(&w[0]), gt.get(&w[1])) else {
            continue;
        };
        let Some(turn) = turns[k + 1].map(|t| t.yaw_rad) else {
            continue;
        };
        let truth = wrap_angle(b - a);
        let err = wrap_angle(turn - truth);
        let dt = (w[1] - w[0]) as f64 * 1e-9;
        if dt > 0.0 && (truth / dt).abs() > TURN_RATE {
            turning_err += err * truth.signum();
            turned += truth.abs();
        } else {
            straight_err += err;
        }
        sq += err * err;
        n += 1;
        if err.abs() > STEP_YAW_OUTLIER {
            over1 += 1;
            println!(
                "  tracker turn at {:8.1} s: true {:+.2}°, estimated {:+.2}°",
                w[1] as f64 * 1e-9,
                truth.to_degrees(),
                turn.to_degrees()
            );
        }
    }
    println!(
        "tracker turn: {n} frames, rms error {:.3}°, {over1} off by more than {:.0}°; turns ×{:.4}, drift on the straights {:+.2}°",
        (sq / n.max(1) as f64).sqrt().to_degrees(),
        STEP_YAW_OUTLIER.to_degrees(),
        1.0 + turning_err / turned.max(f64::MIN_POSITIVE),
        straight_err.to_degrees()
    );
    Ok(())
}

fn main() -> Result<()> {
    let usage =
        "usage: odometry_turns RUN_DIR grid|icp|fused [key=value ...] [tracker.key=value ...]";
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().context(usage)?);
    let method = args.next().context(usage)?;
    let (tracker_args, matcher_args): (Vec<String>, Vec<String>) =
        args.partition(|a| a.starts_with("tracker."));
    let settings = matcher_args.join("\n");

    let mut rec = Recorded {
        retrack: !tracker_args.is_empty(),
        ..Recorded::default()
    };
    let mut failure = None;
    let recording = dir.join("recording.mcap");
    let mut reader = TypedReader::default();
    let report = read_recording_with(&recording, |m| {
        if let Err(e) = rec.add(&mut reader, &m) {
            failure.get_or_insert(e);
        }
    })?;
    if let Some(f) = failure {
        bail!("{}: {f}", recording.display());
    }
    if let Some((at, why)) = &report.stopped_at {
        eprintln!("{}: read up to byte {at} ({why})", recording.display());
    }
    if rec.retrack || method != "grid" && rec.tracks.is_empty() {
        let overrides: Vec<&str> = tracker_args
            .iter()
            .map(|a| a.trim_start_matches("tracker."))
            .collect();
        let (tracks, turns) = retrack(&rec, &overrides.join("\n"))?;
        println!("tracker re-run over {} frames", tracks.len());
        report_turns(&dir, &rec, &turns)?;
        rec.turns = rec
            .detections
            .keys()
            .zip(&turns)
            .filter_map(|(&stamp, t)| Some((stamp, MeasuredTurn::from((*t)?))))
            .collect();
        rec.tracks = tracks;
    }
    let (est, invalid, counters) = run(&rec, &method, &settings)?;
    let notes: Vec<String> = est.iter().map(|e| e.note.clone()).collect();
    let est: Vec<TumPose> = est.into_iter().map(|e| e.pose).collect();

    let gt = ground_truth(&dir)?;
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
    let mut outliers = Vec::new();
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
        if wrap_angle(de - dg).abs() > STEP_YAW_OUTLIER {
            outliers.push(format!(
                "  step {:4} at {:8.1} s: true {:+.2}°, estimated {:+.2}° ({})",
                b.1,
                est[b.1].stamp_ns as f64 * 1e-9,
                dg.to_degrees(),
                de.to_degrees(),
                notes[b.1]
            ));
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
        "steps off the true yaw by more than {:.0}°:",
        STEP_YAW_OUTLIER.to_degrees()
    );
    for o in &outliers {
        println!("{o}");
    }
    println!(
        "frames {}, invalid steps {invalid} ({counters}); all turns ×{:.4}; yaw drift on the straights {:+.2}° (rms per straight {:.2}°); ATE_yaw rmse {:.3}°",
        est.len(),
        sum_est / sum_gt.max(f64::MIN_POSITIVE),
        straight_drift.to_degrees(),
        (seg_sq / segs.max(1) as f64).sqrt().to_degrees(),
        (yaw_err2 / (pairs.len() - 1) as f64).sqrt().to_degrees()
    );
    // The distance travelled by each (a scale error shows here) and the mean position error,
    // as the evaluator computes them for metrics.json.
    let m = egoradar_eval::evaluate(&gt, &est, &egoradar_eval::EvalOptions::default())?;
    let d_est: f64 = pairs
        .windows(2)
        .map(|w| (est[w[1].1].x - est[w[0].1].x).hypot(est[w[1].1].y - est[w[0].1].y))
        .sum();
    println!(
        "distance {:.3} m true, {d_est:.3} m estimated (×{:.4}); mean position error {:.4} m ({:.2} % of the distance)",
        m.path_length_m,
        d_est / m.path_length_m.max(f64::MIN_POSITIVE),
        m.ate_mean_m,
        100.0 * m.ate_mean_m / m.path_length_m.max(f64::MIN_POSITIVE)
    );
    Ok(())
}
