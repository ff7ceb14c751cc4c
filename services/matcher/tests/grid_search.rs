//! ROI-correlation grid search: known motions recovered on uniform-angle and sine grids,
//! featureless input refused, Pearson of identical scans, interpolation on sine grids, bad
//! input, the frame-to-frame driver.

use egoradar_matcher::grid_search::synthetic::{Blob, Psf, Scene};
use egoradar_matcher::grid_search::{AzimuthGrid, GridError, Intensity, ScanError};
use egoradar_matcher::{
    match_scans, GridMatcher, GridOdometry, GridOdometryConfig, GridSearchConfig, GridStatus, Scan,
    ScanGeometry,
};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::{
    Detection, RangeAzimuthHeader, StreamHeader, AZIMUTH_GRID_UNIFORM_ANGLE, FLAG_FALLBACK,
    FLAG_INVALID, ODOMETRY_GRID_SEARCH,
};
use egoradar_types::Se2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const RANGE_BIN_M: f64 = 0.078;

/// IWR1443-like geometry: 20 m in `n_range` bins, 181 azimuth bins over ±90°.
fn angle_grid(n_range: usize) -> ScanGeometry {
    ScanGeometry::new(
        n_range,
        181,
        RANGE_BIN_M,
        AzimuthGrid::UniformAngle {
            first_rad: -90f64.to_radians(),
            step_rad: 1f64.to_radians(),
        },
    )
    .unwrap()
}

/// 121 bins uniform in sin θ over ±70° (an FFT beamformer's grid, wide bins at the edges).
fn sine_grid(n_range: usize) -> ScanGeometry {
    let s = 70f64.to_radians().sin();
    ScanGeometry::new(
        n_range,
        121,
        RANGE_BIN_M,
        AzimuthGrid::UniformSine {
            first: -s,
            step: 2.0 * s / 120.0,
        },
    )
    .unwrap()
}

fn scene(seed: u64, n: usize) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let blobs = (0..n)
        .map(|_| Blob {
            x_m: rng.gen_range(2.0..14.0),
            y_m: rng.gen_range(-7.0..7.0),
            z_m: 0.0,
            power: 10f64.powf(rng.gen_range(4.0..6.0)),
        })
        .collect();
    Scene {
        blobs,
        psf: Psf {
            range_sigma_m: 0.09,
            azimuth_sigma_rad: 2.5f64.to_radians(),
        },
        noise_power: 1.0,
    }
}

fn scan(g: &ScanGeometry, sc: &Scene, pose: Se2, seed: u64, stamp: u64) -> Scan {
    let mut power = Vec::new();
    sc.render(g, Se2::IDENTITY, pose, seed, &mut power);
    Scan::from_power(
        *g,
        stamp,
        &power,
        Se2::IDENTITY,
        &GridSearchConfig::default(),
    )
    .unwrap()
}

fn assert_within_fine_step(est: &Se2, truth: &Se2, cfg: &GridSearchConfig) {
    let (ex, ey, eyaw) = (
        (est.x - truth.x).abs(),
        (est.y - truth.y).abs(),
        wrap_angle(est.yaw - truth.yaw).abs(),
    );
    assert!(
        ex <= cfg.fine.step_m && ey <= cfg.fine.step_m && eyaw <= cfg.fine.step_deg.to_radians(),
        "estimate {est:?} vs truth {truth:?}"
    );
}

#[test]
fn known_motions_are_recovered_on_both_grids() {
    let cfg = GridSearchConfig::default();
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    let motions = [
        Se2::new(0.35, -0.15, 4f64.to_radians()),
        Se2::new(0.62, 0.21, -6.5f64.to_radians()),
        Se2::new(-0.1, 0.4, 8.2f64.to_radians()),
    ];
    for (name, g) in [("angle", angle_grid(256)), ("sine", sine_grid(256))] {
        for (k, truth) in motions.iter().enumerate() {
            let sc = scene(10 + k as u64, 30);
            let prev = scan(&g, &sc, Se2::IDENTITY, 1, 0);
            let curr = scan(&g, &sc, *truth, 2, 200_000_000);
            let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
            let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
            assert_eq!(r.status, GridStatus::Ok, "{name} {truth:?}: {r:?}");
            assert_within_fine_step(&r.step, truth, &cfg);
            assert!(r.score > 0.7, "{name}: score {}", r.score);
            // A sensible covariance: positive definite, finite, errors of cm and tenths of a
            // degree, not µm and not metres.
            let eig = r.covariance.symmetric_eigen().eigenvalues;
            assert!(
                eig.iter().all(|e| e.is_finite() && *e > 0.0),
                "{}",
                r.covariance
            );
            let (sx, sy, st) = (
                r.covariance[(0, 0)].sqrt(),
                r.covariance[(1, 1)].sqrt(),
                r.covariance[(2, 2)].sqrt(),
            );
            assert!(
                (1e-3..0.2).contains(&sx) && (1e-3..0.2).contains(&sy),
                "σ {sx} {sy}"
            );
            assert!((1e-4..3f64.to_radians()).contains(&st), "σθ {st}");
            let e = r.step_estimate();
            assert!(e.valid && e.method == ODOMETRY_GRID_SEARCH && e.to_stamp_ns == 200_000_000);
            println!(
                "{name}: truth {truth:?} est {:?} score {:.3} σ ({:.4}, {:.4}, {:.3}°) refined {}",
                r.step,
                r.score,
                sx,
                sy,
                st.to_degrees(),
                r.refined
            );
        }
    }
}

#[test]
fn search_is_centred_on_the_prediction() {
    // 1.4 m is outside a coarse grid around the identity but inside one around 1.2 m.
    let cfg = GridSearchConfig::default();
    let g = angle_grid(256);
    let sc = scene(3, 30);
    let truth = Se2::new(1.4, 0.05, 2f64.to_radians());
    let prev = scan(&g, &sc, Se2::IDENTITY, 1, 0);
    let curr = scan(&g, &sc, truth, 2, 1);
    let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
    let r = match_scans(&prev, &kps, &curr, Se2::new(1.2, 0.0, 0.0), &cfg).unwrap();
    assert_eq!(r.status, GridStatus::Ok);
    assert_within_fine_step(&r.step, &truth, &cfg);
    let r = match_scans(&prev, &kps, &curr, Se2::IDENTITY, &cfg).unwrap();
    assert!(!r.is_valid(), "{:?}", r.status);
}

/// A prediction that carried a corner's turn past its end: 11° off, the truth beyond the
/// coarse grid's ±10°. Re-centred once on that edge, the coarse search finds it.
#[test]
fn a_coarse_best_on_the_edge_is_searched_again_around_it() {
    let g = angle_grid(256);
    let sc = scene(4, 30);
    let truth = Se2::new(0.3, 0.0, 2f64.to_radians());
    let prev = scan(&g, &sc, Se2::IDENTITY, 1, 0);
    let curr = scan(&g, &sc, truth, 2, 1);
    let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
    let predicted = Se2::new(0.3, 0.0, 13f64.to_radians());
    let once = GridSearchConfig::default();
    let r = match_scans(&prev, &kps, &curr, predicted, &once).unwrap();
    assert_eq!(r.status, GridStatus::AtSearchBoundary, "{r:?}");
    let again = GridSearchConfig {
        max_coarse_recentres: 1,
        ..GridSearchConfig::default()
    };
    let r = match_scans(&prev, &kps, &curr, predicted, &again).unwrap();
    assert_eq!(r.status, GridStatus::Ok, "{r:?}");
    assert_within_fine_step(&r.step, &truth, &again);
    // With the truth in reach from the start nothing changes.
    let near = Se2::new(0.3, 0.0, 3f64.to_radians());
    let (a, b) = (
        match_scans(&prev, &kps, &curr, near, &once).unwrap(),
        match_scans(&prev, &kps, &curr, near, &again).unwrap(),
    );
    assert_eq!(a, b);
}

#[test]
fn radar_mount_offset_is_respected() {
    let cfg = GridSearchConfig::default();
    let g = sine_grid(256);
    let mount = Se2::new(0.4, -0.1, 0.15);
    let sc = scene(21, 30);
    let truth = Se2::new(0.3, 0.1, 7f64.to_radians());
    let mut power = Vec::new();
    sc.render(&g, mount, Se2::IDENTITY, 1, &mut power);
    let prev = Scan::from_power(g, 0, &power, mount, &cfg).unwrap();
    sc.render(&g, mount, truth, 2, &mut power);
    let curr = Scan::from_power(g, 1, &power, mount, &cfg).unwrap();
    let kps = sc.keypoints(&g, mount, Se2::IDENTITY);
    let r = match_scans(&prev, &kps, &curr, Se2::IDENTITY, &cfg).unwrap();
    assert_eq!(r.status, GridStatus::Ok);
    assert_within_fine_step(&r.step, &truth, &cfg);
    // The same scans without the mount would be read as another platform motion.
    let prev0 = Scan::from_power(g, 0, &power, Se2::IDENTITY, &cfg).unwrap();
    let r = match_scans(&prev0, &kps, &curr, Se2::IDENTITY, &cfg).unwrap();
    assert_eq!(r.status, GridStatus::MountMismatch);
}

#[test]
fn noise_only_pairs_are_invalid_and_finite() {
    let cfg = GridSearchConfig::default();
    let mut m = GridMatcher::new(cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for (k, g) in [angle_grid(256), sine_grid(256)].iter().enumerate() {
        let empty = Scene {
            blobs: vec![],
            ..scene(0, 0)
        };
        let prev = scan(g, &empty, Se2::IDENTITY, 100 + k as u64, 0);
        let curr = scan(g, &empty, Se2::IDENTITY, 200 + k as u64, 1);
        // Keypoints where there is nothing but speckle (false alarms).
        let kps: Vec<Detection> = (0..40)
            .map(|_| Detection {
                range_m: rng.gen_range(1.0..18.0),
                azimuth_rad: rng.gen_range(-1.0..1.0),
                power_db: 3.0,
                ..Default::default()
            })
            .collect();
        let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
        assert!(!r.is_valid(), "noise matched: {r:?}");
        assert!(r.score.is_finite() && r.covariance.iter().all(|c| c.is_finite()));
        assert!(!r.step_estimate().valid);
        println!(
            "noise: status {:?} score {:.3} contrast {:.3}",
            r.status, r.score, r.contrast
        );
    }
    // A constant map: every correlation undefined, still no NaN.
    let g = angle_grid(64);
    let flat = vec![1.0f32; 64 * 181];
    let s = Scan::from_power(g, 0, &flat, Se2::IDENTITY, &GridSearchConfig::default()).unwrap();
    let kps = vec![
        Detection {
            range_m: 2.0,
            azimuth_rad: 0.1,
            ..Default::default()
        };
        1
    ]
    .into_iter()
    .chain((0..8).map(|i| Detection {
        range_m: 1.0 + 0.3 * i as f32,
        azimuth_rad: -0.5 + 0.1 * i as f32,
        ..Default::default()
    }))
    .collect::<Vec<_>>();
    let r = m.match_scans(&s, &kps, &s, Se2::IDENTITY);
    assert!(!r.is_valid());
    assert!(r.score.is_finite() && r.step.x.is_finite());
}

#[test]
fn identical_scans_score_one_at_rest() {
    let cfg = GridSearchConfig::default();
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    for g in [angle_grid(256), sine_grid(256)] {
        let sc = scene(8, 25);
        let s = scan(&g, &sc, Se2::IDENTITY, 1, 0);
        let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
        let at_rest = m.score(&s, &kps, &s, Se2::IDENTITY).unwrap();
        assert!((at_rest - 1.0).abs() < 1e-6, "{at_rest}");
        let moved = m.score(&s, &kps, &s, Se2::new(0.3, 0.0, 0.0)).unwrap();
        assert!(moved < 0.9, "{moved}");
        // The search finds the rest pose (the sub-grid fit may move it by a hair).
        let r = m.match_scans(&s, &kps, &s, Se2::IDENTITY);
        assert_eq!(r.status, GridStatus::Ok);
        assert!(r.score > 0.995, "{}", r.score);
        assert!(
            r.step.x.abs() < 0.01 && r.step.y.abs() < 0.01,
            "{:?}",
            r.step
        );
        assert!(r.step.yaw.abs() < 0.1f64.to_radians(), "{:?}", r.step);
        // Off-grid: the rest pose falls between candidates; the refinement comes close.
        let r = m.match_scans(&s, &kps, &s, Se2::new(0.02, -0.03, 0.3f64.to_radians()));
        assert_eq!(r.status, GridStatus::Ok);
        assert!(r.score > 0.95, "{}", r.score);
        assert_within_fine_step(&r.step, &Se2::IDENTITY, &cfg);
    }
}

#[test]
fn bilinear_interpolation_is_exact_on_a_sine_grid_for_linear_functions() {
    let g = sine_grid(50);
    let f = |r: f64, s: f64| 3.0 + 0.7 * r - 2.0 * s;
    let mut values = vec![0.0f32; 50 * 121];
    for ri in 0..50 {
        for a in 0..121 {
            let s = g.angle_of_bin(a as f64).sin();
            values[ri * 121 + a] = f(ri as f64 * RANGE_BIN_M, s) as f32;
        }
    }
    let cfg = GridSearchConfig {
        intensity: Intensity::Linear,
        ..Default::default()
    };
    let scan = Scan::from_power(g, 0, &values, Se2::IDENTITY, &cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let max_range = 49.0 * RANGE_BIN_M;
    for _ in 0..2000 {
        let r = rng.gen_range(0.0..max_range);
        let th: f64 = rng.gen_range(-69.9f64..69.9).to_radians();
        let v = scan.sample(r, th).unwrap() as f64;
        assert!((v - f(r, th.sin())).abs() < 2e-5, "at {r} {th}: {v}");
    }
    // The edges are inside; beyond them is not.
    assert!(scan.sample(max_range, 70f64.to_radians() - 1e-9).is_some());
    assert!(scan.sample(max_range + 0.01, 0.0).is_none());
    assert!(scan.sample(1.0, 75f64.to_radians()).is_none());
    assert!(scan.sample(1.0, 2.0).is_none());
    // On a uniform-angle grid the interpolation is linear in the angle instead.
    let ga = angle_grid(50);
    for ri in 0..50 {
        for a in 0..181 {
            values.resize(50 * 181, 0.0);
            values[ri * 181 + a] = (1.0 + ri as f64 + 0.5 * ga.angle_of_bin(a as f64)) as f32;
        }
    }
    let scan = Scan::from_power(ga, 0, &values, Se2::IDENTITY, &cfg).unwrap();
    let v = scan.sample(10.3 * RANGE_BIN_M, 0.3).unwrap() as f64;
    assert!((v - (1.0 + 10.3 + 0.15)).abs() < 1e-4);
}

#[test]
fn bad_input_is_refused_or_flagged() {
    let cfg = GridSearchConfig::default();
    let g = angle_grid(64);
    assert!(matches!(
        Scan::from_power(g, 0, &[1.0; 10], Se2::IDENTITY, &cfg),
        Err(ScanError::Length { .. })
    ));
    for (field, res) in [
        (
            "n_range",
            ScanGeometry::new(
                1,
                10,
                0.1,
                AzimuthGrid::UniformSine {
                    first: -0.5,
                    step: 0.1,
                },
            ),
        ),
        (
            "range_bin_m",
            ScanGeometry::new(
                8,
                10,
                f64::NAN,
                AzimuthGrid::UniformSine {
                    first: -0.5,
                    step: 0.1,
                },
            ),
        ),
        (
            "azimuth_grid",
            ScanGeometry::new(
                8,
                10,
                0.1,
                AzimuthGrid::UniformSine {
                    first: -0.5,
                    step: 0.2,
                },
            ),
        ),
        (
            "azimuth_grid",
            ScanGeometry::new(
                8,
                10,
                0.1,
                AzimuthGrid::UniformAngle {
                    first_rad: 0.0,
                    step_rad: 0.0,
                },
            ),
        ),
    ] {
        match res {
            Err(ScanError::Geometry { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    // A header with an unknown grid kind, a flagged one.
    let mut h = RangeAzimuthHeader {
        n_range: 64,
        n_azimuth: 181,
        range_bin_m: RANGE_BIN_M as f32,
        azimuth_grid: 7,
        azimuth_first: -90f32.to_radians(),
        azimuth_step: 1f32.to_radians(),
        ..Default::default()
    };
    let power = vec![1.0f32; 64 * 181];
    assert!(Scan::from_message(&h, &power, Se2::IDENTITY, &cfg).is_err());
    h.azimuth_grid = AZIMUTH_GRID_UNIFORM_ANGLE;
    assert!(Scan::from_message(&h, &power, Se2::IDENTITY, &cfg).is_ok());
    h.stream.flags = FLAG_INVALID;
    assert_eq!(
        Scan::from_message(&h, &power, Se2::IDENTITY, &cfg).unwrap_err(),
        ScanError::FlaggedInvalid
    );

    // NaN and infinite cells read as the floor; NaN keypoints are skipped; too few keypoints
    // is reported.
    let sc = scene(4, 20);
    let mut p = Vec::new();
    sc.render(&g, Se2::IDENTITY, Se2::IDENTITY, 1, &mut p);
    p[100] = f32::NAN;
    p[200] = f32::INFINITY;
    p[300] = -5.0;
    let s = Scan::from_power(g, 0, &p, Se2::IDENTITY, &cfg).unwrap();
    assert_eq!(s.non_finite_cells(), 2);
    let nan_kp = Detection {
        range_m: f32::NAN,
        azimuth_rad: 0.0,
        ..Default::default()
    };
    let far_kp = Detection {
        range_m: 100.0,
        azimuth_rad: 0.0,
        ..Default::default()
    };
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    let r = m.match_scans(&s, &[nan_kp, far_kp], &s, Se2::new(f64::NAN, 0.0, 0.0));
    assert_eq!(r.status, GridStatus::TooFewKeypoints);
    assert!(r.step.x.is_finite());
    let r = m.match_scans(&s, &[], &s, Se2::IDENTITY);
    assert_eq!(r.status, GridStatus::TooFewKeypoints);

    // Configurations that break the search are refused, naming the field.
    let bad = [
        GridSearchConfig {
            min_keypoints: 0,
            ..Default::default()
        },
        GridSearchConfig {
            roi_half_range_bins: 100,
            ..Default::default()
        },
        GridSearchConfig {
            min_overlap: 0.0,
            ..Default::default()
        },
    ];
    for b in bad {
        assert!(GridMatcher::new(b).is_err());
    }
    let mut b = GridSearchConfig::default();
    b.fine.step_m = 0.0;
    assert_eq!(GridMatcher::new(b).unwrap_err().field, "fine");
    let mut b = GridSearchConfig::default();
    b.coarse.half_width_m = 0.05;
    assert_eq!(GridMatcher::new(b).unwrap_err().field, "coarse");
    let mut b = GridSearchConfig::default();
    b.coarse.step_m = 1e-6;
    assert!(GridMatcher::new(b).is_err(), "a huge grid is refused");
}

#[test]
fn configuration_round_trips_and_rejects_unknown_fields() {
    let cfg = GridOdometryConfig::default();
    let text = toml::to_string(&cfg).unwrap();
    let back: GridOdometryConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    assert_eq!(cfg.grid.coarse.candidates(), 21 * 21 * 21);
    assert_eq!(cfg.grid.fine.candidates(), 9 * 9 * 9);
    assert_eq!(cfg.grid.max_keypoints, 64);
    let partial: GridSearchConfig =
        toml::from_str("roi_half_range_bins = 3\nintensity = \"amplitude\"\n").unwrap();
    assert_eq!(partial.roi_half_range_bins, 3);
    assert_eq!(partial.intensity, Intensity::Amplitude);
    assert_eq!(partial.coarse, GridSearchConfig::default().coarse);
    assert!(toml::from_str::<GridSearchConfig>("roi_half_bins = 3\n").is_err());
    assert!(toml::from_str::<GridSearchConfig>("[coarse]\nstep_m = 0.1\n").is_err());
}

fn header(g: &ScanGeometry, stamp_ns: u64) -> RangeAzimuthHeader {
    let AzimuthGrid::UniformAngle {
        first_rad,
        step_rad,
    } = g.azimuth
    else {
        unreachable!("the driver test uses the angle grid")
    };
    RangeAzimuthHeader {
        stream: StreamHeader {
            stamp_ns,
            ..Default::default()
        },
        n_range: g.n_range as u32,
        n_azimuth: g.n_azimuth as u32,
        range_bin_m: g.range_bin_m as f32,
        azimuth_grid: AZIMUTH_GRID_UNIFORM_ANGLE,
        azimuth_first: first_rad as f32,
        azimuth_step: step_rad as f32,
    }
}

#[test]
fn the_driver_integrates_a_constant_velocity_flight() {
    // The header carries f32 axis values; build the geometry from them so that truth and
    // scans agree exactly.
    let g = ScanGeometry::from_header(&header(&angle_grid(256), 0)).unwrap();
    let sc = scene(77, 60);
    let mut odo = GridOdometry::new(GridOdometryConfig::default(), Se2::IDENTITY).unwrap();
    // 0.8 m/s forward, 0.3 m/s left, 10°/s at 5 Hz: the prediction is needed after frame 1
    // only to keep the grid centred.
    let step = Se2::new(0.16, 0.06, 2f64.to_radians());
    let dt_ns = 200_000_000;
    let mut pose = Se2::IDENTITY;
    let mut power = Vec::new();
    let mut last = None;
    for k in 0..8u64 {
        sc.render(&g, Se2::IDENTITY, pose, k + 1, &mut power);
        let kps = sc.keypoints(&g, Se2::IDENTITY, pose);
        let out = odo.process(&header(&g, k * dt_ns), &power, &kps).unwrap();
        match (k, out) {
            (0, None) => {}
            (_, Some(o)) => {
                assert_eq!(o.odometry.flags, 0, "frame {k}: {:?}", o.grid.status);
                assert_eq!(o.odometry.step.method, ODOMETRY_GRID_SEARCH);
                last = Some(o);
            }
            (k, None) => panic!("no output at frame {k}"),
        }
        pose = pose.compose(&step);
    }
    let truth = (0..7).fold(Se2::IDENTITY, |p, _| p.compose(&step));
    let est = last.unwrap().odometry.pose;
    println!("driver: truth {truth:?} estimate {est:?}");
    assert!((est.x - truth.x).abs() < 0.1 && (est.y - truth.y).abs() < 0.1);
    assert!(wrap_angle(est.yaw - truth.yaw).abs() < 1f64.to_radians());
    let tw = odo.twist().unwrap();
    assert!((tw.vx_mps - 0.8).abs() < 0.15, "{tw:?}");

    // Time going backwards is refused and changes nothing.
    let before = odo.odometry().pose();
    let e = odo.process(&header(&g, dt_ns), &power, &[]).unwrap_err();
    assert!(matches!(e, GridError::TimeWentBackwards { .. }));
    // A malformed frame is refused; the next good frame matches across the gap.
    assert!(matches!(
        odo.process(&header(&g, 8 * dt_ns), &power[..10], &[]),
        Err(GridError::Scan(_))
    ));
    assert_eq!(odo.odometry().pose(), before);
    sc.render(&g, Se2::IDENTITY, pose.compose(&step), 99, &mut power);
    let kps = sc.keypoints(&g, Se2::IDENTITY, pose.compose(&step));
    let out = odo
        .process(&header(&g, 9 * dt_ns), &power, &kps)
        .unwrap()
        .unwrap();
    assert_eq!(out.odometry.flags, 0, "{:?}", out.grid.status);
    let two = step.compose(&step);
    assert!(
        (out.grid.step.x - two.x).abs() < 0.06,
        "{:?}",
        out.grid.step
    );

    // A frame with no keypoints at all: the fallback, flagged.
    let out = odo
        .process(&header(&g, 10 * dt_ns), &power, &[])
        .unwrap()
        .unwrap();
    // (The keypoints of the previous frame are used, so this one still matches.)
    assert_eq!(out.odometry.flags, 0);
    let out = odo
        .process(&header(&g, 11 * dt_ns), &power, &[])
        .unwrap()
        .unwrap();
    assert_eq!(out.odometry.flags, FLAG_INVALID | FLAG_FALLBACK);
    assert_eq!(out.grid.status, GridStatus::TooFewKeypoints);
}

#[test]
fn random_motions_are_recovered_below_the_fine_step() {
    // The sub-grid fit takes the error well below the fine grid's step.
    let cfg = GridSearchConfig::default();
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for (name, g) in [("angle", angle_grid(256)), ("sine", sine_grid(256))] {
        let (mut ex, mut et, mut n, mut refined, mut bad) = (0.0, 0.0, 0, 0, 0);
        for k in 0..12 {
            let truth = Se2::new(
                rng.gen_range(-0.8..0.8),
                rng.gen_range(-0.8..0.8),
                rng.gen_range(-8.0f64..8.0).to_radians(),
            );
            let sc = scene(1000 + k, 30);
            let prev = scan(&g, &sc, Se2::IDENTITY, 1 + 2 * k, 0);
            let curr = scan(&g, &sc, truth, 2 + 2 * k, 1);
            let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
            let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
            if !r.is_valid() {
                bad += 1;
                continue;
            }
            n += 1;
            refined += r.refined as u32;
            ex += (r.step.x - truth.x).powi(2) + (r.step.y - truth.y).powi(2);
            et += wrap_angle(r.step.yaw - truth.yaw).to_degrees().powi(2);
        }
        let (rms_xy, rms_yaw) = ((ex / n as f64).sqrt(), (et / n as f64).sqrt());
        println!("{name}: {n} valid, {bad} invalid, {refined} refined, RMS error {rms_xy:.4} m, {rms_yaw:.3}°");
        assert_eq!(bad, 0);
        assert!(rms_xy < 0.02 && rms_yaw < 0.25, "{rms_xy} {rms_yaw}");
    }
}

#[test]
fn the_fine_only_search_recovers_a_motion_predicted_within_its_grid() {
    let g = angle_grid(256);
    let cfg = GridSearchConfig::default();
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    let sc = scene(5, 40);
    let truth = Se2::new(0.9, -0.4, 6f64.to_radians());
    let prev = scan(&g, &sc, Se2::IDENTITY, 1, 0);
    let curr = scan(&g, &sc, truth, 2, 1);
    let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
    // A prediction off by a fine step or two on every axis.
    let predicted = Se2::new(
        truth.x + 0.08,
        truth.y - 0.1,
        truth.yaw + 1.5f64.to_radians(),
    );
    let r = m.refine_scans(&prev, &kps, &curr, predicted);
    assert_eq!(r.status, GridStatus::Ok, "{r:?}");
    assert_within_fine_step(&r.step, &truth, &cfg);
    let full = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
    assert!(
        r.candidates_scored * 5 < full.candidates_scored,
        "fine only {} vs full {}",
        r.candidates_scored,
        full.candidates_scored
    );
    // A prediction far beyond the fine grid's reach (with its re-centrings) is not trusted.
    let far = Se2::new(truth.x - 1.5, truth.y + 1.5, truth.yaw - 9f64.to_radians());
    let r = m.refine_scans(&prev, &kps, &curr, far);
    assert_ne!(r.status, GridStatus::Ok, "{r:?}");
    assert!(r.step.x.is_finite() && r.step.y.is_finite() && r.step.yaw.is_finite());
}

/// A 60-frame flight through a field of blobs, turning 1.2° a frame, flown by the driver;
/// (RMS position error, RMS yaw error in degrees) over the frames.
fn fly(cfg: GridOdometryConfig) -> (f64, f64, u64) {
    let g = ScanGeometry::from_header(&header(&angle_grid(256), 0)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4242);
    let sc = Scene {
        blobs: (0..260)
            .map(|_| Blob {
                x_m: rng.gen_range(-6.0..22.0),
                y_m: rng.gen_range(-6.0..22.0),
                z_m: 0.0,
                power: 10f64.powf(rng.gen_range(4.0..6.0)),
            })
            .collect(),
        ..scene(0, 0)
    };
    let mut odo = GridOdometry::new(cfg, Se2::IDENTITY).unwrap();
    let step = Se2::new(0.16, 0.02, 1.2f64.to_radians());
    let mut pose = Se2::IDENTITY;
    let (mut e_xy, mut e_yaw, mut n) = (0.0, 0.0, 0);
    let mut power = Vec::new();
    for k in 0..60u64 {
        sc.render(&g, Se2::IDENTITY, pose, 100 + k, &mut power);
        let kps = sc.keypoints(&g, Se2::IDENTITY, pose);
        if let Some(o) = odo
            .process(&header(&g, k * 200_000_000), &power, &kps)
            .unwrap()
        {
            let p = o.odometry.pose;
            e_xy += (p.x - pose.x).powi(2) + (p.y - pose.y).powi(2);
            e_yaw += wrap_angle(p.yaw - pose.yaw).to_degrees().powi(2);
            n += 1;
        }
        pose = pose.compose(&step);
    }
    let n = n as f64;
    ((e_xy / n).sqrt(), (e_yaw / n).sqrt(), odo.keyframes())
}

#[test]
fn a_partial_keyframe_table_keeps_the_grid_searchs_own_defaults() {
    let cfg: GridOdometryConfig = toml::from_str("keyframe.enabled = true\n").unwrap();
    let want = egoradar_matcher::grid_search::grid_keyframe_default();
    assert!(cfg.keyframe.enabled);
    assert_eq!(cfg.keyframe.max_frames, want.max_frames);
    assert_eq!(cfg.keyframe.min_shared_fraction, want.min_shared_fraction);
    assert!(toml::from_str::<GridOdometryConfig>("keyframe.every = 3\n").is_err());
    assert_eq!(
        toml::from_str::<GridOdometryConfig>("").unwrap().keyframe,
        want
    );
}

#[test]
fn keyframes_cut_the_drift_of_a_turning_flight() {
    let mut cfg = GridOdometryConfig::default();
    // Doppler is not simulated here (the blobs' keypoints carry none): the grid alone.
    cfg.doppler.enabled = false;
    assert!(cfg.keyframe.enabled, "on by default");
    let limited = fly(cfg.clone());
    cfg.keyframe.max_rotation_deg = 180.0;
    let with = fly(cfg.clone());
    cfg.keyframe.enabled = false;
    let without = fly(cfg);
    println!(
        "keyframes {}: RMS {:.4} m {:.3}°; {} within 4° of turn: RMS {:.4} m {:.3}°; frame to frame: RMS {:.4} m {:.3}°",
        with.2, with.0, with.1, limited.2, limited.0, limited.1, without.0, without.1
    );
    assert!(with.2 >= 2, "keyframes are replaced as the scene moves on");
    // Measured: 0.037 m, 0.63° with keyframes against 0.173 m, 3.38° without.
    assert!(
        with.0 < 0.5 * without.0 && with.1 < 0.5 * without.1,
        "{with:?} {without:?}"
    );
    // Turning 1.2° a frame, the default replaces the keyframe every fourth frame or so
    // (72° in all): less gained in this steady turn (measured 2.26°), still better than frame
    // to frame. The limit is for real maps, where the overlap left after a wide turn lies at
    // the edge of the field of view.
    assert!(limited.2 >= 14, "{limited:?}");
    assert!(limited.1 < without.1, "{limited:?} {without:?}");
}

/// Mean estimated / true yaw over arcs (forward 0.13 m while turning 4–7°, either way) of
/// scenes whose scatterers sit 0.5–2.2 m above or below the radar (shelves seen from a drone),
/// and the RMS yaw error in degrees.
fn elevated_turns(cfg: &GridSearchConfig) -> (f64, f64) {
    let g = angle_grid(256);
    let mut m = GridMatcher::new(cfg.clone()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (mut ratio, mut sq, mut n) = (0.0, 0.0, 0);
    for k in 0..24u64 {
        let sc = Scene {
            blobs: (0..50)
                .map(|_| Blob {
                    x_m: rng.gen_range(1.5..12.0),
                    y_m: rng.gen_range(-6.0..6.0),
                    z_m: rng.gen_range(0.5..2.2) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 },
                    power: 10f64.powf(rng.gen_range(4.0..6.0)),
                })
                .collect(),
            ..scene(0, 0)
        };
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        let truth = Se2::new(0.13, 0.0, sign * rng.gen_range(4.0f64..7.0).to_radians());
        let prev = scan(&g, &sc, Se2::IDENTITY, 2 * k + 1, 0);
        let curr = scan(&g, &sc, truth, 2 * k + 2, 1);
        let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
        let r = m.match_scans(&prev, &kps, &curr, Se2::IDENTITY);
        assert!(r.is_valid(), "{r:?}");
        ratio += r.step.yaw / truth.yaw;
        sq += wrap_angle(r.step.yaw - truth.yaw).to_degrees().powi(2);
        n += 1;
    }
    (ratio / n as f64, (sq / n as f64).sqrt())
}

#[test]
fn scatterers_above_and_below_the_radar_turn_true_with_their_heights() {
    let planar = elevated_turns(&GridSearchConfig {
        max_elevation_deg: 0.0,
        ..GridSearchConfig::default()
    });
    // Measured: ×0.929 (rms 0.42°) in the plane, ×1.003 (rms 0.05°) with the heights.
    let with_heights = elevated_turns(&GridSearchConfig::default());
    println!(
        "estimated / true turn: in the plane ×{:.4} (rms {:.3}°), with heights ×{:.4} (rms {:.3}°)",
        planar.0, planar.1, with_heights.0, with_heights.1
    );
    assert!(
        planar.0 < 0.97,
        "the planar model shrinks these turns: {planar:?}"
    );
    assert!((with_heights.0 - 1.0).abs() < 0.01, "{with_heights:?}");
    assert!(
        with_heights.1 < 0.5 * planar.1,
        "{with_heights:?} {planar:?}"
    );
}

#[test]
fn elevated_samples_score_like_the_reference() {
    // The fast scorers linearise the map azimuth of an elevated sample about the centre of
    // the rotations scored; the reference reads it exactly. Over the fine grid around a turn
    // they agree closely and pick the same peak.
    let g = angle_grid(256);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let sc = Scene {
        blobs: (0..40)
            .map(|_| Blob {
                x_m: rng.gen_range(1.5..12.0),
                y_m: rng.gen_range(-6.0..6.0),
                z_m: rng.gen_range(-2.0..2.0),
                power: 10f64.powf(rng.gen_range(4.0..6.0)),
            })
            .collect(),
        ..scene(0, 0)
    };
    let truth = Se2::new(0.13, 0.02, 6f64.to_radians());
    let prev = scan(&g, &sc, Se2::IDENTITY, 1, 0);
    let curr = scan(&g, &sc, truth, 2, 1);
    let kps = sc.keypoints(&g, Se2::IDENTITY, Se2::IDENTITY);
    let cfg = GridSearchConfig::default();
    let mut fast = GridMatcher::new(cfg.clone()).unwrap();
    let mut reference = GridMatcher::new(cfg.clone()).unwrap();
    reference.set_scorer(egoradar_matcher::grid_search::Scorer::Reference);
    let a = fast.refine_scans(&prev, &kps, &curr, truth);
    let b = reference.refine_scans(&prev, &kps, &curr, truth);
    println!(
        "fast {:?} score {:.5}; reference {:?} score {:.5}",
        a.step, a.score, b.step, b.score
    );
    assert!(a.is_valid() && b.is_valid(), "{a:?} {b:?}");
    assert!((a.score - b.score).abs() < 2e-3, "{} {}", a.score, b.score);
    assert!(wrap_angle(a.step.yaw - b.step.yaw).abs() < 0.05f64.to_radians());
    assert!((a.step.x - b.step.x).abs() < 0.01 && (a.step.y - b.step.y).abs() < 0.01);
}
