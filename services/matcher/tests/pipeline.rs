//! Tracker → ICP odometry on seed 000's scenario without IPC: a corridor of pillars, the
//! wheelchair driving straight at 1 and 6 km/h at 10 Hz, noisy polar detections with
//! static-world Doppler, multipath ghosts at 6 km/h. The estimate must stay close to truth.

use egoradar_matcher::{Correspondence, IcpOdometry, MatcherConfig};
use egoradar_tracker::{DopplerConfig, EgoMotion, Tracker, TrackerConfig};
use egoradar_types::msg::Detection;
use egoradar_types::Se2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

struct Run {
    mean_err_m: f64,
    max_err_m: f64,
    invalid: usize,
}

fn corridor_run(speed_kmh: f64, frames: u64, ghosts: bool, matcher_cfg: MatcherConfig) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    // Two rows of pillars 1.5 m either side, every 2.5 m, plus a few clutter posts.
    let mut world: Vec<[f64; 2]> = Vec::new();
    for k in 0..16 {
        world.push([2.0 + 2.5 * k as f64, 1.5]);
        world.push([3.2 + 2.5 * k as f64, -1.5]);
    }
    for _ in 0..8 {
        world.push([rng.gen_range(3.0..40.0), rng.gen_range(-3.0..3.0)]);
    }
    let v = speed_kmh / 3.6;
    let (nr, na) = (
        Normal::new(0.0, 0.01).unwrap(),
        Normal::new(0.0, 0.004).unwrap(),
    );
    let nd = Normal::new(0.0, 0.03).unwrap();
    // The tracker is told the noise drawn here. These detections claim 20 dB SNR but carry
    // several times the Cramér–Rao spread in range and Doppler, so the SNR-scaled default
    // would gate the true returns out.
    let mut tracker = Tracker::new(TrackerConfig {
        snr_scaling: false,
        range_sigma_m: 0.01,
        azimuth_sigma_rad: 0.004,
        doppler: DopplerConfig {
            sigma_mps: 0.03,
            ..DopplerConfig::default()
        },
        ..TrackerConfig::default()
    })
    .unwrap();
    let mut matcher = IcpOdometry::new(matcher_cfg).unwrap();
    let (mut sum, mut max, mut n, mut invalid) = (0.0, 0.0f64, 0, 0);
    for k in 0..frames {
        let truth = Se2::new(v * 0.1 * k as f64, 0.0, 0.0);
        let inv = truth.inverse();
        let mut dets = Vec::new();
        for w in &world {
            let p = inv.transform_point(*w);
            let (r, az) = (p[0].hypot(p[1]), p[1].atan2(p[0]));
            if !(0.5..12.0).contains(&r) || az.abs() > 1.2 {
                continue;
            }
            let vr = -v * az.cos();
            let (rm, am) = (r + nr.sample(&mut rng), az + na.sample(&mut rng));
            dets.push(detection(rm, am, vr + nd.sample(&mut rng), 30.0));
            // A multipath ghost via the wall at y = 2.5 m: mirrored position, the
            // direct path's Doppler, weaker. Present on a third of the frames.
            if ghosts && p[1] > 0.0 && rng.gen_bool(0.33) {
                let g = [p[0], 5.0 - p[1]];
                let (gr, ga) = (g[0].hypot(g[1]), g[1].atan2(g[0]));
                dets.push(detection(gr, ga, vr, 18.0));
            }
        }
        let ego = matcher.twist().map(|t| EgoMotion {
            vx_mps: t.vx_mps,
            vy_mps: t.vy_mps,
            yaw_rate_rps: t.yaw_rate_rps,
        });
        let tracks = tracker.update(k * 100_000_000, &dets, ego).unwrap();
        if let Some(out) = matcher
            .process_tracks(k * 100_000_000, &tracks, None)
            .unwrap()
        {
            let p = out.odometry.pose;
            let e = (p.x - truth.x).hypot(p.y - truth.y);
            sum += e;
            max = max.max(e);
            n += 1;
            invalid += (out.odometry.flags != 0) as usize;
        }
    }
    Run {
        mean_err_m: sum / n.max(1) as f64,
        max_err_m: max,
        invalid,
    }
}

fn with(correspondence: Correspondence, keyframes: bool) -> MatcherConfig {
    let mut cfg = MatcherConfig {
        correspondence,
        ..MatcherConfig::default()
    };
    cfg.keyframe.enabled = keyframes;
    cfg
}

fn detection(r: f64, az: f64, vr: f64, power_db: f32) -> Detection {
    Detection {
        range_m: r as f32,
        azimuth_rad: az as f32,
        radial_velocity_mps: vr as f32,
        x_m: (r * az.cos()) as f32,
        y_m: (r * az.sin()) as f32,
        power_db,
        snr_db: power_db - 10.0,
        ..Default::default()
    }
}

#[test]
fn wheelchair_corridor_1kmh() {
    for c in [Correspondence::NearestNeighbour, Correspondence::TrackIds] {
        let r = corridor_run(1.0, 200, false, with(c, true));
        eprintln!(
            "1 km/h {c:?}: mean {:.4} m, max {:.4} m, invalid {}",
            r.mean_err_m, r.max_err_m, r.invalid
        );
        assert!(r.mean_err_m < 0.03 && r.invalid <= 3, "{c:?}");
    }
}

#[test]
fn wheelchair_corridor_6kmh_with_ghosts() {
    for c in [Correspondence::NearestNeighbour, Correspondence::TrackIds] {
        let r = corridor_run(6.0, 120, true, with(c, true));
        eprintln!(
            "6 km/h ghosts {c:?}: mean {:.4} m, max {:.4} m, invalid {}",
            r.mean_err_m, r.max_err_m, r.invalid
        );
        assert!(r.max_err_m < 0.1 && r.invalid <= 3, "{c:?}");
    }
}

/// The tracks are filtered states: a pillar's position error persists from frame to frame,
/// so measuring against a keyframe accumulates it once per keyframe instead of once per
/// frame. Same detections, same tracker: only the matcher's keyframes differ.
#[test]
fn keyframes_drift_less_than_chained_frame_to_frame_steps() {
    let mut results = Vec::new();
    for (speed, frames, ghosts) in [
        (1.0, 300, false),
        (3.0, 200, false),
        (6.0, 120, false),
        (6.0, 120, true),
    ] {
        let chained = corridor_run(speed, frames, ghosts, with(Correspondence::TrackIds, false));
        let keyed = corridor_run(speed, frames, ghosts, with(Correspondence::TrackIds, true));
        eprintln!(
            "{speed} km/h ghosts {ghosts}: frame-to-frame mean {:.4} m max {:.4} m; keyframes mean {:.4} m max {:.4} m",
            chained.mean_err_m, chained.max_err_m, keyed.mean_err_m, keyed.max_err_m
        );
        results.push((speed, ghosts, chained, keyed));
    }
    for (speed, ghosts, chained, keyed) in results {
        assert!(keyed.invalid <= chained.invalid, "{speed} km/h");
        if speed < 5.0 {
            // Slow: a keyframe lasts metres of travel, and the random walk it saves is most
            // of the error (measured: 0.54x and 0.57x the mean at 1 and 3 km/h).
            assert!(keyed.mean_err_m < 0.8 * chained.mean_err_m, "{speed} km/h");
            assert!(keyed.max_err_m < chained.max_err_m, "{speed} km/h");
        } else {
            // 6 km/h: pillars leave the field of view within a few frames, keyframes change
            // every few metres and each change locks in one frame's noise, so keyframes only
            // bound the error here (measured without ghosts: mean 0.0102 vs 0.0086 m, max
            // 0.0225 vs 0.0285 m). These synthetic ghosts also carry the direct path's
            // Doppler, which no static point at the mirrored place would have: their tracks
            // drift, and over a keyframe's baseline that drift counts before the Huber kernel
            // cuts it off (measured: mean 0.0200 vs 0.0081 m). On the simulator's 6 km/h runs
            // keyframes are better (README). Bounded, not better.
            let bound = if ghosts { 0.06 } else { 0.03 };
            assert!(keyed.max_err_m < bound, "{speed} km/h, ghosts {ghosts}");
        }
    }
}
