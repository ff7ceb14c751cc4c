//! ICP and Kabsch against known answers, robustness to outliers, degenerate input, and the
//! whole frame-to-frame odometry on a simulated static scene.

use egoradar_matcher::icp::{icp, kabsch, spread_m, svd_rotation, IcpInput};
use egoradar_matcher::{
    Correspondence, IcpConfig, IcpOdometry, IcpStatus, MatcherConfig, MatcherError, MeasuredTurn,
    NeighbourSearch, Point, RobustKernel, TrackerTurnConfig,
};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::{Track, FLAG_FALLBACK, FLAG_INVALID, TRACK_CONFIRMED};
use egoradar_types::Se2;
use nalgebra::{Matrix2, Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn random_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Point> {
    (0..n)
        .map(|_| [rng.gen_range(0.5..15.0), rng.gen_range(-6.0..6.0)])
        .collect()
}

fn cost(src: &[Point], dst: &[Point], t: &Se2) -> f64 {
    src.iter()
        .zip(dst)
        .map(|(p, q)| {
            let m = t.transform_point(*p);
            (m[0] - q[0]).powi(2) + (m[1] - q[1]).powi(2)
        })
        .sum()
}

#[test]
fn kabsch_recovers_known_rotations() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let src = random_points(&mut rng, 20);
    for &yaw in &[0.0, 0.01, -0.3, 1.0, 2.5, std::f64::consts::PI - 1e-6, -3.0] {
        let t = Se2::new(0.4, -1.3, yaw);
        let dst: Vec<Point> = src.iter().map(|p| t.transform_point(*p)).collect();
        let est = kabsch(&src, &dst, None).unwrap();
        assert!(
            (est.x - t.x).abs() < 1e-9 && (est.y - t.y).abs() < 1e-9,
            "{est:?}"
        );
        assert!(wrap_angle(est.yaw - t.yaw).abs() < 1e-9, "{yaw}: {est:?}");
    }
    // Weights: a zero-weight pair is ignored entirely.
    let t = Se2::new(0.1, 0.2, 0.3);
    let mut dst: Vec<Point> = src.iter().map(|p| t.transform_point(*p)).collect();
    dst[0] = [100.0, 100.0];
    let mut w = vec![1.0; src.len()];
    w[0] = 0.0;
    let est = kabsch(&src, &dst, Some(&w)).unwrap();
    assert!((est.yaw - 0.3).abs() < 1e-9);
    assert!(kabsch(&src[..1], &dst[..1], None).is_none());
    assert!(kabsch(&src, &dst[..3], None).is_none());
}

#[test]
fn reflection_case_gives_the_best_proper_rotation() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let src = random_points(&mut rng, 15);
    // A mirror image: the unconstrained optimum V Uᵀ is a reflection.
    let dst: Vec<Point> = src.iter().map(|p| [p[0] + 0.5, -p[1]]).collect();
    let (cp, cq) = (centroid(&src), centroid(&dst));
    let mut h = Matrix2::zeros();
    for (p, q) in src.iter().zip(&dst) {
        let a = nalgebra::Vector2::new(p[0] - cp[0], p[1] - cp[1]);
        let b = nalgebra::Vector2::new(q[0] - cq[0], q[1] - cq[1]);
        h += a * b.transpose();
    }
    let (r, reflected) = svd_rotation(&h).unwrap();
    assert!(reflected, "the test must exercise the reflection branch");
    assert!((r.determinant() - 1.0).abs() < 1e-12);
    assert!((r.transpose() * r - Matrix2::identity()).norm() < 1e-12);
    // It is the best rotation: no angle on a fine scan does better.
    let est = kabsch(&src, &dst, None).unwrap();
    let best = cost(&src, &dst, &est);
    for k in 0..3600 {
        let yaw = -std::f64::consts::PI + k as f64 * (std::f64::consts::TAU / 3600.0);
        let rot = Se2::new(0.0, 0.0, yaw);
        let moved: Vec<Point> = src.iter().map(|p| rot.transform_point(*p)).collect();
        let cm = centroid(&moved);
        let t = Se2::new(cq[0] - cm[0], cq[1] - cm[1], yaw);
        assert!(
            cost(&src, &dst, &t) >= best - 1e-9,
            "angle {yaw} beats the SVD"
        );
    }
}

fn centroid(p: &[Point]) -> Point {
    let n = p.len() as f64;
    [
        p.iter().map(|a| a[0]).sum::<f64>() / n,
        p.iter().map(|a| a[1]).sum::<f64>() / n,
    ]
}

/// prev and curr with `n` true points moved by `t` (plus noise) and a fraction of
/// independent random outliers in each.
fn scene_with_outliers(seed: u64, n: usize, outliers: f64, t: &Se2) -> (Vec<Point>, Vec<Point>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.005).unwrap();
    let n_in = ((1.0 - outliers) * n as f64).round() as usize;
    let base = random_points(&mut rng, n_in);
    let mut prev = base.clone();
    let mut curr: Vec<Point> = base
        .iter()
        .map(|p| {
            let q = t.transform_point(*p);
            [q[0] + noise.sample(&mut rng), q[1] + noise.sample(&mut rng)]
        })
        .collect();
    prev.extend(random_points(&mut rng, n - n_in));
    curr.extend(random_points(&mut rng, n - n_in));
    (prev, curr)
}

#[test]
fn icp_recovers_a_known_motion_with_20_percent_outliers() {
    let truth = Se2::new(-0.16, 0.04, 0.03);
    for (seed, robust, trim) in [
        (3, RobustKernel::Huber { k_m: 0.05 }, 1.0),
        (4, RobustKernel::Cauchy { c_m: 0.05 }, 1.0),
        (5, RobustKernel::None, 0.75),
    ] {
        let (prev, curr) = scene_with_outliers(seed, 100, 0.2, &truth);
        for search in [NeighbourSearch::KdTree, NeighbourSearch::BruteForce] {
            let cfg = IcpConfig {
                robust,
                trim_fraction: trim,
                search,
                max_correspondence_distance_m: 0.6,
                ..IcpConfig::default()
            };
            let r = icp(&IcpInput::new(&prev, &curr), Se2::IDENTITY, &cfg);
            assert_eq!(r.status, IcpStatus::Ok, "{robust:?} {search:?}: {r:?}");
            let e = r.transform;
            assert!(
                (e.x - truth.x).abs() < 0.005
                    && (e.y - truth.y).abs() < 0.005
                    && (e.yaw - truth.yaw).abs() < 0.001,
                "{robust:?} {search:?}: {e:?}"
            );
            assert!(r.points_used >= 70 && r.residual_rms_m < 0.1, "{r:?}");
            let c = r.covariance;
            assert!(c[(0, 0)] > 0.0 && c[(2, 2)] > 0.0 && c.iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn kd_tree_and_brute_force_agree() {
    let truth = Se2::new(0.1, -0.05, -0.02);
    let (prev, curr) = scene_with_outliers(9, 60, 0.1, &truth);
    let run = |search| {
        icp(
            &IcpInput::new(&prev, &curr),
            Se2::IDENTITY,
            &IcpConfig {
                search,
                ..IcpConfig::default()
            },
        )
    };
    let (a, b) = (
        run(NeighbourSearch::KdTree),
        run(NeighbourSearch::BruteForce),
    );
    assert_eq!(a.points_used, b.points_used);
    assert!((a.transform.x - b.transform.x).abs() < 1e-12);
    assert_eq!(a.iterations, b.iterations);
}

#[test]
fn known_correspondences_survive_motion_beyond_nearest_neighbour_reach() {
    let truth = Se2::new(0.9, 0.4, 0.15);
    let (prev, curr) = scene_with_outliers(6, 40, 0.0, &truth);
    let cfg = IcpConfig {
        max_correspondence_distance_m: 5.0,
        ..IcpConfig::default()
    };
    let pairs: Vec<(usize, usize)> = (0..prev.len()).map(|i| (i, i)).collect();
    let r = icp(
        &IcpInput::new(&prev, &curr).with_pairs(&pairs),
        Se2::IDENTITY,
        &cfg,
    );
    assert_eq!(r.status, IcpStatus::Ok);
    assert!((r.transform.x - truth.x).abs() < 0.005 && (r.transform.yaw - truth.yaw).abs() < 0.001);
    // Out-of-range indices are refused, not a panic.
    let r = icp(
        &IcpInput::new(&prev, &curr).with_pairs(&[(0, 0), (1, 1), (999, 2)]),
        Se2::IDENTITY,
        &cfg,
    );
    assert_eq!(r.status, IcpStatus::TooFewPoints);
}

#[test]
fn degenerate_input_is_flagged_with_finite_values() {
    let cfg = IcpConfig::default();
    let ok = |r: &egoradar_matcher::IcpResult| {
        r.transform.x.is_finite()
            && r.transform.yaw.is_finite()
            && r.residual_rms_m.is_finite()
            && r.covariance.iter().all(|c| c.is_finite())
    };
    let two = [[1.0, 0.0], [2.0, 1.0]];
    let r = icp(&IcpInput::new(&two, &two), Se2::IDENTITY, &cfg);
    assert_eq!(r.status, IcpStatus::TooFewPoints);
    assert!(ok(&r));
    let r = icp(&IcpInput::new(&[], &[]), Se2::IDENTITY, &cfg);
    assert_eq!(r.status, IcpStatus::TooFewPoints);
    let line: Vec<Point> = (0..20).map(|i| [i as f64 * 0.5, 1.0]).collect();
    let shifted: Vec<Point> = line.iter().map(|p| [p[0] - 0.1, p[1]]).collect();
    let r = icp(&IcpInput::new(&line, &shifted), Se2::IDENTITY, &cfg);
    assert_eq!(r.status, IcpStatus::Collinear);
    assert!(ok(&r));
    assert!(spread_m(line.iter()) < 1e-9);
    let mut nan = line.clone();
    nan[3] = [f64::NAN, 0.0];
    nan[4] = [5.0, 5.0];
    let r = icp(&IcpInput::new(&nan, &shifted), Se2::IDENTITY, &cfg);
    assert_eq!(r.status, IcpStatus::NonFinite);
    assert!(ok(&r));
    // Too few iterations to converge.
    let truth = Se2::new(0.2, 0.0, 0.02);
    let (prev, curr) = scene_with_outliers(7, 30, 0.0, &truth);
    let r = icp(
        &IcpInput::new(&prev, &curr),
        Se2::IDENTITY,
        &IcpConfig {
            max_iterations: 1,
            ..cfg.clone()
        },
    );
    assert_eq!(r.status, IcpStatus::NotConverged);
    assert!(ok(&r));
    // Nothing within reach.
    let far: Vec<Point> = prev.iter().map(|p| [p[0] + 50.0, p[1]]).collect();
    let r = icp(&IcpInput::new(&prev, &far), Se2::IDENTITY, &cfg);
    assert_eq!(r.status, IcpStatus::TooFewInliers);
    // Many duplicate points must not upset the k-d tree.
    let mut dup = vec![[3.0, 1.0]; 80];
    dup.extend(random_points(&mut ChaCha8Rng::seed_from_u64(8), 20));
    let r = icp(&IcpInput::new(&dup, &dup), Se2::IDENTITY, &cfg);
    assert!(ok(&r));
}

fn tracks_of(points: &[(u32, Point)]) -> Vec<Track> {
    points
        .iter()
        .map(|&(id, p)| Track {
            id,
            state: TRACK_CONFIRMED,
            x_m: p[0] as f32,
            y_m: p[1] as f32,
            ..Default::default()
        })
        .collect()
}

/// A platform driving a gentle arc through a static scene: ICP odometry, fed the scene's
/// points in `base_link` each frame, integrates to the true pose.
fn drive(correspondence: Correspondence) -> (Se2, Se2, u32) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let world: Vec<(u32, Point)> = (0..250u32)
        .map(|i| {
            (
                i + 1,
                [rng.gen_range(-5.0..35.0), rng.gen_range(-8.0..25.0)],
            )
        })
        .collect();
    let noise = Normal::new(0.0, 0.003).unwrap();
    let mut m = IcpOdometry::new(MatcherConfig {
        correspondence,
        ..MatcherConfig::default()
    })
    .unwrap();
    let v = 6.0 / 3.6;
    let step = Se2::new(v * 0.1, 0.0, 0.01);
    let mut pose = Se2::IDENTITY;
    let mut est = Se2::IDENTITY;
    let mut invalid = 0;
    for k in 0..100u64 {
        let inv = pose.inverse();
        let visible: Vec<(u32, Point)> = world
            .iter()
            .map(|&(id, w)| (id, inv.transform_point(w)))
            .filter(|(_, p)| p[0] > 0.3 && p[0] < 20.0 && p[1].atan2(p[0]).abs() < 1.0)
            .map(|(id, p)| {
                (
                    id,
                    [p[0] + noise.sample(&mut rng), p[1] + noise.sample(&mut rng)],
                )
            })
            .collect();
        if let Some(out) = m
            .process_tracks(k * 100_000_000, &tracks_of(&visible), None)
            .unwrap()
        {
            est = out.odometry.pose;
            if out.odometry.flags != 0 {
                eprintln!("frame {k}: {:?}", out.icp);
                invalid += 1;
            }
            assert_eq!(
                out.used_track_ids,
                correspondence == Correspondence::TrackIds
            );
        }
        pose = pose.compose(&step);
    }
    (est, pose.compose(&step.inverse()), invalid)
}

#[test]
fn odometry_follows_the_platform_through_a_static_scene() {
    for c in [Correspondence::NearestNeighbour, Correspondence::TrackIds] {
        let (est, truth, invalid) = drive(c);
        assert_eq!(invalid, 0, "{c:?}");
        let err = (est.x - truth.x).hypot(est.y - truth.y);
        // 16.5 m of travel.
        assert!(err < 0.05, "{c:?}: {est:?} vs {truth:?}");
        assert!(wrap_angle(est.yaw - truth.yaw).abs() < 0.01, "{c:?}");
    }
}

#[test]
fn degenerate_frames_publish_a_flagged_constant_velocity_step() {
    let mut m = IcpOdometry::new(MatcherConfig::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let world = random_points(&mut rng, 40);
    let dx = 0.1;
    for k in 0..5u64 {
        let pts: Vec<Point> = world.iter().map(|p| [p[0] - dx * k as f64, p[1]]).collect();
        m.process_points(k * 100_000_000, &pts, None).unwrap();
    }
    // Two points only: flagged, and the step repeats the last velocity.
    let out = m
        .process_points(500_000_000, &[[1.0, 1.0], [2.0, 2.0]], None)
        .unwrap()
        .unwrap();
    assert_eq!(out.odometry.flags, FLAG_INVALID | FLAG_FALLBACK);
    assert_eq!(out.icp.status, IcpStatus::TooFewPoints);
    assert!(
        (out.odometry.step.dx_m - dx).abs() < 1e-3,
        "{:?}",
        out.odometry.step
    );
    assert!((out.odometry.pose.x - 5.0 * dx).abs() < 1e-3);
    let s = out.odometry.step;
    assert!(
        [s.dx_m, s.dy_m, s.dyaw_rad, s.x_m, s.y_m, s.yaw_rad, s.residual]
            .iter()
            .chain(s.covariance.iter())
            .all(|v| v.is_finite())
    );
    // Empty frames, then time going backwards: an error, not a panic, state kept.
    assert!(m.process_points(600_000_000, &[], None).unwrap().is_some());
    assert!(m.process_points(100, &[], None).is_err());
    assert!(m.process_points(700_000_000, &[], None).unwrap().is_some());
}

/// The fusion with the tracker's turn is the Kalman update by a direct measurement of the
/// yaw: equal variances meet halfway and halve, a correlated x moves with the yaw, and a
/// turn beyond the gate is refused.
#[test]
fn the_trackers_turn_is_a_direct_measurement_of_the_steps_yaw() {
    let cfg = TrackerTurnConfig {
        sigma_deg: 0.5,
        max_disagreement_sigma: 5.0,
        ..TrackerTurnConfig::default()
    };
    let v = 0.5f64.to_radians().powi(2);
    let mut cov = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, v));
    cov[(0, 2)] = 0.5 * v;
    cov[(2, 0)] = 0.5 * v;
    let step = Se2::new(0.2, 0.0, 0.0);
    let d = 1f64.to_radians();
    let (fused, p) = cfg.fuse(step, &cov, d).unwrap();
    assert!((fused.yaw - d / 2.0).abs() < 1e-12);
    assert!((fused.x - (0.2 + 0.25 * d)).abs() < 1e-12 && fused.y.abs() < 1e-15);
    assert!((p[(2, 2)] - v / 2.0).abs() < 1e-15);
    assert!((p[(0, 2)] - p[(2, 0)]).abs() < 1e-18);
    // 5 sigma of the two together is 3.5°.
    assert!(cfg.fuse(step, &cov, 3.4f64.to_radians()).is_some());
    assert!(cfg.fuse(step, &cov, 3.6f64.to_radians()).is_none());
}

/// Driving straight past posts whose tracks say so: the tracker's turn close to the truth is
/// fused in; one 10° off is not believed over the tracks, and the step that contradicts it is
/// refused and flagged (the constant-velocity fallback carries on).
#[test]
fn a_step_that_contradicts_the_trackers_turn_is_refused() {
    let world: Vec<(u32, Point)> = (0..16u32)
        .map(|i| {
            (
                i,
                [3.0 + 0.9 * i as f64, if i % 2 == 0 { 2.0 } else { -2.4 }],
            )
        })
        .collect();
    let frame = |k: u32| -> Vec<Track> {
        let inv = Se2::new(0.1 * k as f64, 0.0, 0.0).inverse();
        let pts: Vec<(u32, Point)> = world
            .iter()
            .map(|&(id, p)| (id, inv.transform_point(p)))
            .collect();
        tracks_of(&pts)
    };
    // The tracker's turn (degrees) from frame k − 1 to frame k.
    let turn = |k: u32, deg: f64| {
        (k > 0).then(|| MeasuredTurn {
            since_stamp_ns: (k as u64 - 1) * 100_000_000,
            yaw_rad: deg.to_radians(),
            support: 10,
        })
    };
    let mut m = IcpOdometry::new(MatcherConfig::default()).unwrap();
    for k in 0..4 {
        m.process_tracks(k as u64 * 100_000_000, &frame(k), turn(k, 0.0))
            .unwrap();
    }
    let out = m
        .process_tracks(400_000_000, &frame(4), turn(4, 0.1))
        .unwrap()
        .unwrap();
    assert_eq!(out.icp.status, IcpStatus::Ok);
    assert_eq!(out.odometry.flags, 0);
    let yaw = out.odometry.step.dyaw_rad;
    assert!(
        yaw > 0.0 && yaw < 0.1f64.to_radians(),
        "{}°",
        yaw.to_degrees()
    );
    let out = m
        .process_tracks(500_000_000, &frame(5), turn(5, 10.0))
        .unwrap()
        .unwrap();
    assert_eq!(out.icp.status, IcpStatus::DisagreesWithTurn);
    assert_eq!(out.odometry.flags, FLAG_INVALID | FLAG_FALLBACK);
    assert!(
        (out.odometry.step.dx_m - 0.1).abs() < 0.01,
        "{:?}",
        out.odometry.step
    );
    // No turn measured: ICP alone, as before.
    let out = m
        .process_tracks(600_000_000, &frame(6), None)
        .unwrap()
        .unwrap();
    assert_eq!(out.icp.status, IcpStatus::Ok);
}

#[test]
fn tracker_turn_settings_that_make_no_sense_are_refused_by_name() {
    for (sigma_deg, gate, field) in [
        (0.0, 2.0, "sigma_deg"),
        (f64::NAN, 2.0, "sigma_deg"),
        (1.0, -1.0, "max_disagreement_sigma"),
        (1.0, f64::INFINITY, "max_disagreement_sigma"),
    ] {
        let cfg = MatcherConfig {
            tracker_turn: TrackerTurnConfig {
                sigma_deg,
                max_disagreement_sigma: gate,
                ..TrackerTurnConfig::default()
            },
            ..MatcherConfig::default()
        };
        match IcpOdometry::new(cfg) {
            Err(MatcherError::TrackerTurn(f, _)) => assert_eq!(f, field),
            other => panic!("{sigma_deg} {gate}: {other:?}"),
        }
    }
}
