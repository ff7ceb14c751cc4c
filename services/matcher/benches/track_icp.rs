//! Tracker update + ICP per frame for 100 detections of a static scene seen from a platform
//! driving at 6 km/h (budget: 0.5 ms). Prints p50/p99 for the k-d tree ICP and for a
//! brute-force nearest-neighbour ICP baseline on the same frames, and their ratio.
//!
//! `cargo bench -p egoradar-matcher --bench track_icp`

use egoradar_matcher::{IcpOdometry, MatcherConfig, MeasuredTurn, NeighbourSearch};
use egoradar_tracker::{EgoMotion, Tracker, TrackerConfig};
use egoradar_types::msg::{Detection, Track};
use egoradar_types::Se2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::time::Instant;

const DETECTIONS: usize = 100;
const WARMUP: usize = 100;
const FRAMES: usize = 3000;
const DT: f64 = 0.1;

/// Frames of detections (static world, moving platform) and the true poses.
fn make_frames() -> (Vec<Vec<Detection>>, Vec<Se2>) {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let v = 6.0 / 3.6;
    let length = v * DT * (WARMUP + FRAMES) as f64 + 40.0;
    let world: Vec<[f64; 2]> = (0..(length * 30.0 * 0.35) as usize)
        .map(|_| [rng.gen_range(-5.0..length), rng.gen_range(-15.0..15.0)])
        .collect();
    let (nr, na) = (
        Normal::new(0.0, 0.01).unwrap(),
        Normal::new(0.0, 0.004).unwrap(),
    );
    let mut pose = Se2::IDENTITY;
    let mut frames = Vec::new();
    let mut poses = Vec::new();
    for k in 0..WARMUP + FRAMES {
        // Gentle weave so rotation is exercised too.
        let yaw_rate = 0.05 * (k as f64 * 0.02).cos();
        let inv = pose.inverse();
        let mut visible: Vec<(f64, f64)> = world
            .iter()
            .map(|w| inv.transform_point(*w))
            .map(|p| (p[0].hypot(p[1]), p[1].atan2(p[0])))
            .filter(|&(r, az)| r > 0.5 && r < 25.0 && az.abs() < 1.05)
            .collect();
        visible.sort_by(|a, b| a.0.total_cmp(&b.0));
        visible.truncate(DETECTIONS);
        let dets = visible
            .iter()
            .map(|&(r, az)| {
                let (r, az) = (r + nr.sample(&mut rng), az + na.sample(&mut rng));
                Detection {
                    range_m: r as f32,
                    azimuth_rad: az as f32,
                    radial_velocity_mps: (-v * az.cos()) as f32,
                    x_m: (r * az.cos()) as f32,
                    y_m: (r * az.sin()) as f32,
                    power_db: 30.0,
                    snr_db: 20.0,
                    ..Default::default()
                }
            })
            .collect();
        frames.push(dets);
        poses.push(pose);
        pose = pose.compose(&Se2::new(v * DT, 0.0, yaw_rate * DT));
    }
    (frames, poses)
}

struct Timing {
    total_us: Vec<f64>,
    tracker_us: Vec<f64>,
    icp_us: Vec<f64>,
    final_error_m: f64,
    invalid: usize,
    mean_points: f64,
}

/// `feed_ego`: give the tracker the matcher's last twist, as a caller with odometry can; the
/// pipeline's tracker process runs before the matcher and gets none, so it estimates the turn
/// from its tracks (`turn_search`).
fn run(
    frames: &[Vec<Detection>],
    poses: &[Se2],
    search: NeighbourSearch,
    feed_ego: bool,
) -> Timing {
    // The measurement noise the tracker assumes matches the simulated detections' (too
    // large a sigma over-smooths and lags through turns).
    let mut tracker = Tracker::new(TrackerConfig {
        range_sigma_m: 0.01,
        azimuth_sigma_rad: 0.004,
        ..TrackerConfig::default()
    })
    .unwrap();
    let mut cfg = MatcherConfig::default();
    cfg.icp.search = search;
    let mut matcher = IcpOdometry::new(cfg).unwrap();
    let mut tracks: Vec<Track> = Vec::with_capacity(256);
    let mut t = Timing {
        total_us: Vec::with_capacity(FRAMES),
        tracker_us: Vec::with_capacity(FRAMES),
        icp_us: Vec::with_capacity(FRAMES),
        final_error_m: 0.0,
        invalid: 0,
        mean_points: 0.0,
    };
    let mut est = Se2::IDENTITY;
    let mut points = 0u64;
    for (k, dets) in frames.iter().enumerate() {
        let stamp = k as u64 * 100_000_000;
        let ego = matcher.twist().filter(|_| feed_ego).map(|tw| EgoMotion {
            vx_mps: tw.vx_mps,
            vy_mps: tw.vy_mps,
            yaw_rate_rps: tw.yaw_rate_rps,
        });
        let t0 = Instant::now();
        tracker.update_into(stamp, dets, ego, &mut tracks).unwrap();
        let t1 = Instant::now();
        // As the pipeline: the tracker's own turn estimate travels with its tracks.
        let turn = tracker.last_estimated_turn().map(MeasuredTurn::from);
        let out = matcher.process_tracks(stamp, &tracks, turn).unwrap();
        let t2 = Instant::now();
        if let Some(o) = out {
            est = o.odometry.pose;
            if k >= WARMUP {
                t.invalid += (o.odometry.flags != 0) as usize;
                points += o.icp.points_used as u64;
            }
        }
        if k >= WARMUP {
            t.tracker_us.push((t1 - t0).as_secs_f64() * 1e6);
            t.icp_us.push((t2 - t1).as_secs_f64() * 1e6);
            t.total_us.push((t2 - t0).as_secs_f64() * 1e6);
        }
    }
    let truth = poses[poses.len() - 1];
    t.final_error_m = (est.x - truth.x).hypot(est.y - truth.y);
    t.mean_points = points as f64 / FRAMES as f64;
    t
}

fn pct(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((p / 100.0) * (s.len() - 1) as f64).round() as usize]
}

fn report(name: &str, t: &Timing) {
    println!(
        "{name:<22} total p50 {:7.1} us  p99 {:7.1} us | tracker p50 {:6.1} us | icp p50 {:6.1} us p99 {:6.1} us | points/step {:.0}, invalid steps {}, final position error {:.3} m",
        pct(&t.total_us, 50.0),
        pct(&t.total_us, 99.0),
        pct(&t.tracker_us, 50.0),
        pct(&t.icp_us, 50.0),
        pct(&t.icp_us, 99.0),
        t.mean_points,
        t.invalid,
        t.final_error_m,
    );
}

fn main() {
    let (frames, poses) = make_frames();
    let n_det: usize = frames.iter().map(Vec::len).sum::<usize>() / frames.len();
    let travelled = v_travelled(&poses);
    println!("as in the pipeline, the tracker gets no ego-motion and estimates the turn itself");
    println!(
        "track_icp: {FRAMES} frames (+{WARMUP} warm-up), {n_det} detections/frame, 6 km/h, {travelled:.0} m travelled; budget 500 us"
    );
    let kd = run(&frames, &poses, NeighbourSearch::KdTree, false);
    let fed = run(&frames, &poses, NeighbourSearch::KdTree, true);
    let bf = run(&frames, &poses, NeighbourSearch::BruteForce, false);
    report("tracker + ICP (k-d)", &kd);
    report("  ego-motion given", &fed);
    report("tracker + ICP (brute)", &bf);
    println!(
        "ratio brute/k-d: total p50 {:.2}x, p99 {:.2}x; ICP alone p50 {:.2}x",
        pct(&bf.total_us, 50.0) / pct(&kd.total_us, 50.0),
        pct(&bf.total_us, 99.0) / pct(&kd.total_us, 99.0),
        pct(&bf.icp_us, 50.0) / pct(&kd.icp_us, 50.0),
    );
    let p50 = pct(&kd.total_us, 50.0);
    println!(
        "budget: {} (p50 {:.1} us vs 500 us)",
        if p50 <= 500.0 { "met" } else { "MISSED" },
        p50
    );
}

fn v_travelled(poses: &[Se2]) -> f64 {
    poses
        .windows(2)
        .map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y))
        .sum()
}
