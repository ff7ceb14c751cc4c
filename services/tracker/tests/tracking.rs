//! Tracker behaviour on synthetic scenes: confirmation and deletion, crossing targets under
//! global nearest neighbour, Doppler ghost suppression, and bad input.

use egoradar_tracker::{Association, EgoMotion, Tracker, TrackerConfig, TrackerError};
use egoradar_types::msg::{Detection, Track, TRACK_CONFIRMED, TRACK_TENTATIVE};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT_NS: u64 = 100_000_000;

/// The confirmed tracks of an update (tentative ones are reported too, by default).
fn confirmed(out: Vec<Track>) -> Vec<Track> {
    out.into_iter()
        .filter(|t| t.state == TRACK_CONFIRMED)
        .collect()
}

/// A detection at base_link (x, y) with the given radial velocity.
fn det(x: f64, y: f64, vr: f64) -> Detection {
    Detection {
        range_m: x.hypot(y) as f32,
        azimuth_rad: y.atan2(x) as f32,
        radial_velocity_mps: vr as f32,
        x_m: x as f32,
        y_m: y as f32,
        power_db: 30.0,
        snr_db: 20.0,
        ..Default::default()
    }
}

/// The radial velocity a static point at (x, y) shows from a platform moving at `ego`.
fn static_vr(x: f64, y: f64, ego: &EgoMotion) -> f64 {
    let r = x.hypot(y);
    -(ego.vx_mps * x + ego.vy_mps * y) / r
}

#[test]
fn confirms_in_m_of_n_and_drops_after_misses() {
    let cfg = TrackerConfig {
        confirm_hits: 3,
        confirm_window: 5,
        max_misses: 2,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(cfg).unwrap();
    let d = [det(4.0, 1.0, 0.0)];
    let ego = Some(EgoMotion::default());
    // Hit, miss, hit, miss, hit: 3 of 5, confirmed on the fifth frame, not before.
    let pattern = [true, false, true, false, true];
    for (k, hit) in pattern.iter().enumerate() {
        let input: &[Detection] = if *hit { &d } else { &[] };
        let out = tr.update(k as u64 * DT_NS, input, ego).unwrap();
        if k == 0 {
            assert_eq!(out[0].state, TRACK_TENTATIVE);
        }
        let out = confirmed(out);
        if k < 4 {
            assert!(out.is_empty(), "confirmed too early at frame {k}");
        } else {
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].state, TRACK_CONFIRMED);
            assert_eq!(out[0].hits, 3);
            assert!((out[0].x_m - 4.0).abs() < 0.05);
        }
    }
    let id = tr.all_tracks()[0].id;
    // Two misses are tolerated (the track coasts, not reported), the third deletes it.
    for k in 5..7u64 {
        assert!(tr.update(k * DT_NS, &[], ego).unwrap().is_empty());
        assert_eq!(tr.all_tracks().len(), 1);
    }
    tr.update(7 * DT_NS, &[], ego).unwrap();
    assert!(tr.all_tracks().is_empty());
    assert_eq!(tr.last_stats().deleted, 1);
    // A new track at the same place gets a new id.
    tr.update(8 * DT_NS, &d, ego).unwrap();
    assert_ne!(tr.all_tracks()[0].id, id);
}

#[test]
fn tentative_track_dies_once_m_of_n_is_out_of_reach() {
    let mut tr = Tracker::new(TrackerConfig::default()).unwrap(); // 3 of 5
    let d = [det(3.0, 0.0, 0.0)];
    tr.update(0, &d, None).unwrap();
    tr.update(DT_NS, &[], None).unwrap();
    tr.update(2 * DT_NS, &[], None).unwrap();
    assert_eq!(
        tr.all_tracks().len(),
        1,
        "1 hit + 2 frames left can still reach 3"
    );
    tr.update(3 * DT_NS, &[], None).unwrap();
    assert!(tr.all_tracks().is_empty());
}

fn crossing_run(association: Association) -> (bool, usize) {
    let mut cfg = TrackerConfig {
        association,
        accel_sigma_mps2: 0.5,
        confirm_hits: 2,
        confirm_window: 3,
        ..TrackerConfig::default()
    };
    // Moving targets: the static-world Doppler test does not apply, and these detections
    // carry no Doppler (0 is a placeholder), so it must not update the tracks either.
    cfg.doppler.enabled = false;
    cfg.range_rate_update = false;
    let mut tr = Tracker::new(cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let noise = 0.01;
    // Two targets on an X: A from (4, -2) to (6, 2), B from (4, 2) to (6, -2), crossing at
    // (5, 0) at t = 2 s. A third target far away keeps the scene from being trivial.
    let mut id_a = None;
    let mut id_b = None;
    let mut kept = true;
    let mut frames_with_both = 0;
    for k in 0..=40u64 {
        let t = k as f64 * 0.1;
        let a = (4.0 + 0.5 * t, -2.0 + 1.0 * t);
        let b = (4.0 + 0.5 * t, 2.0 - 1.0 * t);
        let mut dets = vec![
            det(
                a.0 + rng.gen_range(-noise..noise),
                a.1 + rng.gen_range(-noise..noise),
                0.0,
            ),
            det(
                b.0 + rng.gen_range(-noise..noise),
                b.1 + rng.gen_range(-noise..noise),
                0.0,
            ),
            det(9.0, 3.0, 0.0),
        ];
        if k % 2 == 1 {
            dets.reverse(); // order must not matter
        }
        let out = confirmed(tr.update(k * DT_NS, &dets, None).unwrap());
        let near = |p: (f64, f64)| {
            out.iter()
                .find(|tk| ((tk.x_m as f64 - p.0).hypot(tk.y_m as f64 - p.1)) < 0.1)
                .map(|tk| tk.id)
        };
        let (ta, tb) = (near(a), near(b));
        if k == 5 {
            id_a = ta;
            id_b = tb;
            assert!(id_a.is_some() && id_b.is_some() && id_a != id_b);
        }
        if k > 5 && (t - 2.0).abs() > 0.05 {
            if ta.is_some() && tb.is_some() {
                frames_with_both += 1;
            }
            kept &= ta == id_a && tb == id_b;
        }
    }
    (kept, frames_with_both)
}

#[test]
fn crossing_targets_keep_identities_with_gnn() {
    let (kept, both) = crossing_run(Association::GlobalNearestNeighbour);
    assert!(kept, "identities swapped or lost");
    assert!(both >= 30, "tracks lost on {} of 34 frames", 34 - both);
    // Greedy NN handles this geometry too (the tests of assoc show where it does not).
    let (kept_nn, _) = crossing_run(Association::NearestNeighbour);
    assert!(kept_nn);
}

/// A static pillar scene seen from a platform moving at 6 km/h, with one multipath ghost
/// that moves like a static point but carries the Doppler of the pillar it came from.
fn ghost_run(doppler: bool) -> (usize, bool) {
    let mut cfg = TrackerConfig::default();
    cfg.doppler.enabled = doppler;
    // Without Doppler means none at all: the range-rate update would also reject the ghost.
    cfg.range_rate_update = doppler;
    // The ghost ends up 64° off boresight; the field-of-view gate is not what is tested.
    cfg.max_abs_azimuth_rad = std::f64::consts::FRAC_PI_2;
    let mut tr = Tracker::new(cfg).unwrap();
    let v = 6.0 / 3.6;
    let ego = EgoMotion {
        vx_mps: v,
        ..Default::default()
    };
    let pillars = [
        (6.0, 1.5),
        (8.0, -1.5),
        (10.0, 1.5),
        (12.0, -1.5),
        (9.0, 0.2),
    ];
    let ghost_of = 0;
    let mut last = Vec::new();
    let mut ghost_tracked = false;
    for k in 0..20u64 {
        let dx = v * k as f64 * 0.1;
        let mut dets: Vec<Detection> = pillars
            .iter()
            .map(|&(x, y)| det(x - dx, y, static_vr(x - dx, y, &ego)))
            .collect();
        // Ghost: the pillar mirrored in a side wall at y = 3.5 m (y -> 7 - y). It moves like
        // a static point, but its range rate is the real pillar's, which differs from the
        // static value at the ghost's azimuth by 0.4 to 0.7 m/s over the run.
        let (px, py) = pillars[ghost_of];
        let (gx, gy) = (px - dx, 7.0 - py);
        dets.push(det(gx, gy, static_vr(px - dx, py, &ego)));
        last = confirmed(tr.update(k * DT_NS, &dets, Some(ego)).unwrap());
        ghost_tracked |= last
            .iter()
            .any(|t| ((t.x_m as f64 - gx).hypot(t.y_m as f64 - gy)) < 0.3);
    }
    (last.len(), ghost_tracked)
}

#[test]
fn ghost_with_inconsistent_doppler_is_suppressed() {
    let (n, ghost) = ghost_run(true);
    assert_eq!(n, 5, "every pillar is tracked");
    assert!(!ghost, "the ghost became a track");
    // Without the Doppler test the ghost is tracked like a pillar: the test above is real.
    let (n, ghost) = ghost_run(false);
    assert_eq!(n, 6);
    assert!(ghost);
}

#[test]
fn weak_detections_do_not_start_tracks() {
    let cfg = TrackerConfig {
        min_birth_power_db: 20.0,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(cfg).unwrap();
    let mut weak = det(5.0, 0.0, 0.0);
    weak.power_db = 10.0;
    for k in 0..5 {
        assert!(tr.update(k * DT_NS, &[weak], None).unwrap().is_empty());
    }
    assert_eq!(tr.last_stats().weak_not_born, 1);
}

#[test]
fn bad_input_is_counted_not_fatal() {
    let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
    let mut nan = det(5.0, 0.0, 0.0);
    nan.x_m = f32::NAN;
    let mut inf_doppler = det(4.0, 1.0, 0.0);
    inf_doppler.radial_velocity_mps = f32::INFINITY;
    let mut nan_az = det(3.0, -1.0, 0.0);
    nan_az.azimuth_rad = f32::NAN;
    let ego = EgoMotion {
        vx_mps: f64::NAN,
        ..Default::default()
    };
    for k in 0..4 {
        let out = tr
            .update(k * DT_NS, &[nan, inf_doppler, nan_az], Some(ego))
            .unwrap();
        for t in &out {
            assert!(t.x_m.is_finite() && t.covariance.iter().all(|c| c.is_finite()));
        }
    }
    assert_eq!(tr.last_stats().non_finite, 1);
    assert_eq!(tr.all_tracks().len(), 2);
    assert!(matches!(
        tr.update(0, &[], None),
        Err(TrackerError::TimeWentBackwards { .. })
    ));
    // A long gap drops everything instead of gating with a huge prediction.
    tr.update(100 * DT_NS, &[], None).unwrap();
    assert!(tr.last_stats().reset && tr.all_tracks().is_empty());
}

#[test]
fn static_scene_tracks_converge_to_minus_ego_velocity() {
    let mut tr = Tracker::new(TrackerConfig::default()).unwrap();
    let v = 0.28;
    let ego = EgoMotion {
        vx_mps: v,
        ..Default::default()
    };
    let mut out = Vec::new();
    for k in 0..30u64 {
        let dx = v * k as f64 * 0.1;
        let dets = [det(5.0 - dx, 1.0, static_vr(5.0 - dx, 1.0, &ego))];
        out = confirmed(tr.update(k * DT_NS, &dets, Some(ego)).unwrap());
    }
    assert_eq!(out.len(), 1);
    assert!((out[0].vx_mps as f64 + v).abs() < 0.05, "{}", out[0].vx_mps);
    assert!((out[0].x_m as f64 - (5.0 - v * 2.9)).abs() < 0.02);
}

#[test]
fn doppler_alone_suppresses_the_ghost_before_any_odometry() {
    // No ego-velocity is given at all: the tracker estimates it from the frame's Doppler.
    // The ghost passes 60° off boresight; the field-of-view gate is not what is tested.
    let mut tr = Tracker::new(TrackerConfig {
        max_abs_azimuth_rad: std::f64::consts::FRAC_PI_2,
        ..TrackerConfig::default()
    })
    .unwrap();
    let ego = EgoMotion {
        vx_mps: 6.0 / 3.6,
        ..Default::default()
    };
    // A corridor close by, so the lines of sight span a wide sector (a narrow one cannot
    // tell a ghost's Doppler from a sideways velocity, and the gate widens accordingly).
    let pillars = [
        (4.0, 1.5),
        (5.0, -1.5),
        (7.0, 1.5),
        (8.0, -1.5),
        (10.0, 0.2),
        (11.0, 1.5),
    ];
    for k in 0..10u64 {
        let dx = ego.vx_mps * k as f64 * 0.1;
        let mut dets: Vec<Detection> = pillars
            .iter()
            .map(|&(x, y)| det(x - dx, y, static_vr(x - dx, y, &ego)))
            .collect();
        // Ghost of the first pillar in a wall at y = 3.5 m.
        dets.push(det(4.0 - dx, 5.5, static_vr(4.0 - dx, 1.5, &ego)));
        let out = tr.update(k * DT_NS, &dets, None).unwrap();
        assert!(tr.last_stats().ego_from_doppler);
        assert_eq!(tr.last_stats().doppler_rejected, 1, "frame {k}");
        assert!(out.iter().all(|t| (t.y_m - 5.5).abs() > 0.3));
    }
    assert_eq!(confirmed(tr.all_tracks()).len(), 6);
}

/// The detections of static `posts` (odom) from a platform at `pose` (x, y, yaw) moving at
/// `ego`: each post in its base_link, within ±1 rad of boresight.
fn posts_seen_from(posts: &[[f64; 2]], pose: [f64; 3], ego: &EgoMotion) -> Vec<Detection> {
    let (s, c) = pose[2].sin_cos();
    posts
        .iter()
        .map(|p| {
            let (dx, dy) = (p[0] - pose[0], p[1] - pose[1]);
            let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
            det(x, y, static_vr(x, y, ego))
        })
        .filter(|d| d.azimuth_rad.abs() < 1.0)
        .collect()
}

/// A drone turning at 20 °/s while flying 1 m/s past six posts: the posts sweep across the
/// field of view on arcs. The tracker is given the ego-motion, or (`given_ego` false) finds
/// the speed from the Doppler and the turn from the tracks (`turn_search`). (Returns the
/// fewest posts confirmed from frame 8 on and the largest error of a confirmed track against
/// its post.)
fn turning_run(ego_rotation: bool, given_ego: bool, turn_search: bool) -> (usize, f64) {
    turning_run_searching(ego_rotation, given_ego, turn_search, 60.0)
}

/// As [`turning_run`], with the turn searched up to `search_dps`.
fn turning_run_searching(
    ego_rotation: bool,
    given_ego: bool,
    turn_search: bool,
    search_dps: f64,
) -> (usize, f64) {
    let posts = [
        [4.0, 1.0],
        [5.0, -1.5],
        [6.0, 0.5],
        [3.5, -0.5],
        [7.0, 2.0],
        [4.5, 2.5],
    ];
    let mut cfg = TrackerConfig {
        ego_rotation,
        snr_scaling: false,
        ..TrackerConfig::default()
    };
    cfg.turn_search.enabled = turn_search;
    cfg.turn_search.max_yaw_rate_dps = search_dps;
    let reported = search_dps / 10.0 - cfg.turn_search.vote_width_deg > 2.0;
    let mut tr = Tracker::new(cfg).unwrap();
    let ego = EgoMotion {
        vx_mps: 1.0,
        vy_mps: 0.0,
        yaw_rate_rps: 20f64.to_radians(),
    };
    let (mut fewest, mut worst) = (usize::MAX, 0.0f64);
    for k in 0..20u64 {
        // Platform pose at frame k (unicycle), then the posts in its base_link.
        let t = k as f64 * 0.1;
        let yaw = ego.yaw_rate_rps * t;
        let r = ego.vx_mps / ego.yaw_rate_rps;
        let (px, py) = (r * yaw.sin(), r * (1.0 - yaw.cos()));
        let dets = posts_seen_from(&posts, [px, py, yaw], &ego);
        let out = confirmed(
            tr.update(k * DT_NS, &dets, given_ego.then_some(ego))
                .unwrap(),
        );
        if !given_ego && turn_search && k >= 3 {
            // 2° a frame, found from the tracks.
            let turn = tr.last_turn_rad().to_degrees();
            assert!(
                !reported || (turn - 2.0).abs() < 0.05,
                "frame {k}: turn {turn}°"
            );
            // Reported for the matcher, since the previous frame, unless it lies at the edge
            // of the search (where the edge may be what stopped it).
            match tr.last_estimated_turn() {
                Some(t) => {
                    assert!(reported, "frame {k}: a turn at the search's edge reported");
                    assert_eq!(t.since_stamp_ns, (k - 1) * DT_NS);
                    assert!((t.yaw_rad.to_degrees() - 2.0).abs() < 0.05);
                }
                None => assert!(!reported, "frame {k}: no turn reported"),
            }
        }
        if k >= 8 {
            fewest = fewest.min(out.len());
            for tk in &out {
                let e = dets
                    .iter()
                    .map(|d| (d.x_m - tk.x_m).hypot(d.y_m - tk.y_m) as f64)
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(e);
            }
        }
    }
    (fewest, worst)
}

#[test]
fn tracks_follow_static_points_through_a_turn_when_rotated_by_the_ego_motion() {
    let (kept, err) = turning_run(true, true, false);
    let (kept_cv, err_cv) = turning_run(false, true, false);
    eprintln!(
        "rotated: {kept} posts, worst {err:.3} m; plain CV: {kept_cv} posts, worst {err_cv:.3} m"
    );
    assert!(kept >= 3, "only {kept} posts kept through the turn");
    assert!(err < 0.05, "worst track error {err} m");
    assert!(
        err < err_cv,
        "rotation made no difference: {err} vs {err_cv}"
    );
}

#[test]
fn without_ego_motion_the_tracker_finds_the_turn_itself() {
    let (kept, err) = turning_run(true, false, true);
    let (kept_blind, err_blind) = turning_run(true, false, false);
    // Searched up to 25 °/s, the 20 °/s turn lies within a vote width of the edge, where
    // votes beyond it are cut off (2.3° found): it still turns the tracks, and is not
    // reported.
    let (kept_edge, _) = turning_run_searching(true, false, true, 25.0);
    assert!(kept_edge >= 3);
    eprintln!(
        "turn estimated: {kept} posts, worst {err:.3} m; no turn: {kept_blind} posts, worst {err_blind:.3} m"
    );
    assert!(kept >= 3, "only {kept} posts kept through the turn");
    assert!(err < 0.05, "worst track error {err} m");
    assert!(err < 0.5 * err_blind, "{err} vs {err_blind}");
}

/// A wheelchair drives straight at 3 km/h for half a second among posts, then turns at
/// 90 °/s (a corner of 0.53 m radius): with the default search the tracker finds each
/// frame's 9° turn from its tracks, to 0.1°. (Searched only to 60 °/s, as before, the
/// corner's 9° lay beyond the edge and no turn was reported.)
#[test]
fn a_90_dps_corner_is_found_by_the_default_turn_search() {
    let cfg = TrackerConfig {
        ego_rotation: true,
        snr_scaling: false,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(cfg).unwrap();
    // Posts all around, at ranges that differ (a turn keeps each one's range).
    let posts: Vec<[f64; 2]> = (0..24)
        .map(|i| {
            let a = (i as f64 * 15.0).to_radians();
            let r = 2.5 + 0.41 * (i % 8) as f64;
            [r * a.cos(), r * a.sin()]
        })
        .collect();
    let (v, rate) = (3.0 / 3.6, 90f64.to_radians());
    let ego = EgoMotion {
        vx_mps: v,
        ..Default::default()
    };
    let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
    let mut found = 0;
    for k in 0..15u64 {
        let turning = k > 5;
        if k > 0 {
            // Unicycle over the last 0.1 s, in fine sub-steps.
            let w = if turning { rate } else { 0.0 };
            for _ in 0..100 {
                x += v * yaw.cos() * 1e-3;
                y += v * yaw.sin() * 1e-3;
                yaw += w * 1e-3;
            }
        }
        let dets = posts_seen_from(&posts, [x, y, yaw], &ego);
        tr.update(k * DT_NS, &dets, None).unwrap();
        if turning && k > 6 {
            let turn = tr
                .last_estimated_turn()
                .unwrap_or_else(|| panic!("frame {k}: no turn found"));
            assert!(
                (turn.yaw_rad.to_degrees() - 9.0).abs() < 0.1,
                "frame {k}: turn {}°",
                turn.yaw_rad.to_degrees()
            );
            found += 1;
        }
    }
    assert_eq!(found, 8);
}
