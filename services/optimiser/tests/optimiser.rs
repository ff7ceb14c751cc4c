//! The Optimiser as the process drives it: odometry, loops, re-optimisation, export.

use egoradar_optimiser::synth::{manhattan, ManhattanConfig, Rng};
use egoradar_optimiser::{parse_g2o, Optimiser, OptimiserConfig, OptimiserError};
use egoradar_types::frames::Se2;
use egoradar_types::msg::{LoopClosure, OdometryStep};

fn step(from: u64, to: u64, z: &Se2, cov: [f64; 9]) -> OdometryStep {
    OdometryStep {
        from_stamp_ns: from,
        to_stamp_ns: to,
        dx_m: z.x,
        dy_m: z.y,
        dyaw_rad: z.yaw,
        covariance: cov,
        ..OdometryStep::default()
    }
}

const COV: [f64; 9] = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001];

/// Drive the truth of a Manhattan walk through the Optimiser with noisy odometry and loops;
/// `false_loops` adds wrong loop closures.
fn drive(false_loops: usize) -> (Optimiser, Vec<Se2>, f64) {
    drive_with(false_loops, OptimiserConfig::default())
}

fn drive_with(false_loops: usize, cfg: OptimiserConfig) -> (Optimiser, Vec<Se2>, f64) {
    let s = manhattan(&ManhattanConfig {
        poses: 600,
        loop_edges: 600,
        seed: 21,
        odom_sigma: [0.05, 0.05, 0.01],
        ..ManhattanConfig::default()
    });
    let truth = s.truth;
    let mut rng = Rng::new(3);
    let mut opt = Optimiser::new(cfg);
    let ns = |i: usize| 1_000_000 + i as u64 * 200_000_000;
    opt.start(ns(0), truth[0]).unwrap();
    let mut loops: Vec<(usize, usize)> = s
        .graph
        .edges
        .iter()
        .filter(|e| e.to != e.from + 1)
        .map(|e| (e.from, e.to))
        .collect();
    loops.sort_by_key(|l| l.1);
    let mut next_loop = 0;
    for i in 1..truth.len() {
        let z = truth[i - 1].between(&truth[i]);
        let noisy = Se2::new(
            z.x + 0.05 * rng.normal(),
            z.y + 0.05 * rng.normal(),
            z.yaw + 0.01 * rng.normal(),
        );
        opt.add_odometry(&step(
            ns(i - 1),
            ns(i),
            &noisy,
            [0.0025, 0.0, 0.0, 0.0, 0.0025, 0.0, 0.0, 0.0, 0.0001],
        ))
        .unwrap();
        while next_loop < loops.len() && loops[next_loop].1 == i {
            let (a, b) = loops[next_loop];
            let z = truth[a].between(&truth[b]);
            let lc = LoopClosure {
                from_stamp_ns: ns(a),
                to_stamp_ns: ns(b),
                dx_m: z.x,
                dy_m: z.y,
                dyaw_rad: z.yaw,
                covariance: COV,
                ..LoopClosure::default()
            };
            opt.add_loop(&lc).unwrap();
            next_loop += 1;
        }
        if i % 50 == 0 {
            opt.optimise_if_needed().unwrap();
        }
        if i == 450 {
            for k in 0..false_loops {
                // "Frame 450 is where frame 60+k was", which is metres away.
                let lc = LoopClosure {
                    from_stamp_ns: ns(60 + 40 * k),
                    to_stamp_ns: ns(450),
                    covariance: COV,
                    ..LoopClosure::default()
                };
                opt.add_loop(&lc).unwrap();
            }
        }
    }
    opt.optimise_if_needed().unwrap();
    let rmse = (opt
        .trajectory()
        .iter()
        .zip(&truth)
        .map(|(p, t)| (p.x_m - t.x).powi(2) + (p.y_m - t.y).powi(2))
        .sum::<f64>()
        / truth.len() as f64)
        .sqrt();
    (opt, truth, rmse)
}

fn odometry_rmse(opt: &Optimiser, truth: &[Se2]) -> f64 {
    (opt.odometry_trajectory()
        .iter()
        .zip(truth)
        .map(|(p, t)| (p.x_m - t.x).powi(2) + (p.y_m - t.y).powi(2))
        .sum::<f64>()
        / truth.len() as f64)
        .sqrt()
}

#[test]
fn loops_bring_the_trajectory_back_to_the_truth() {
    let (opt, truth, rmse) = drive(0);
    let odo = odometry_rmse(&opt, &truth);
    assert_eq!(opt.len(), truth.len());
    assert!(opt.loop_count() > 50);
    assert_eq!(opt.pending_loops(), 0);
    assert!(odo > 1.0, "odometry should drift, RMSE {odo}");
    assert!(
        rmse < 0.2 * odo && rmse < 0.4,
        "RMSE {rmse} vs odometry {odo}"
    );
    assert_eq!(opt.trajectory()[0].stamp_ns, 1_000_000);
}

#[test]
fn false_loops_among_true_ones_do_not_collapse_the_trajectory() {
    let (_, _, clean) = drive(0);
    let (_, _, dirty) = drive(5);
    assert!(
        dirty < clean + 0.05,
        "5 false loops: RMSE {dirty} vs {clean} without"
    );
    let mut plain = OptimiserConfig::default();
    plain.solver.kernel = egoradar_optimiser::RobustKernel::None;
    let (_, _, unguarded) = drive_with(5, plain);
    assert!(
        unguarded > clean + 0.5,
        "without a kernel: RMSE {unguarded} vs {clean}"
    );
}

#[test]
fn exports_its_graph_as_g2o() {
    let (opt, _, _) = drive(0);
    let (g, w) = parse_g2o(&opt.to_g2o()).unwrap();
    assert!(w.is_empty());
    assert_eq!(g.vertices.len(), opt.len());
    assert_eq!(g.edges.len(), opt.graph().edges.len());
    assert!(g.vertices[0].fixed);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("posegraph.g2o");
    opt.write_g2o(&p).unwrap();
    assert_eq!(std::fs::read_to_string(&p).unwrap(), opt.to_g2o());
    assert_eq!(opt.trajectory_tum().len(), opt.len());
    assert_eq!(opt.odometry_tum().len(), opt.len());
}

#[test]
fn the_first_step_starts_at_its_odom_pose_and_bad_input_is_refused() {
    let mut opt = Optimiser::new(OptimiserConfig::default());
    let mut s = step(10, 20, &Se2::new(1.0, 0.0, 0.0), [0.0; 9]); // unusable covariance: default
    s.x_m = 5.0;
    s.y_m = 2.0;
    opt.add_odometry(&s).unwrap();
    let t = opt.trajectory();
    assert_eq!(t.len(), 2);
    assert!((t[0].x_m - 4.0).abs() < 1e-12 && (t[1].x_m - 5.0).abs() < 1e-12);
    assert_eq!(opt.graph().edges[0].information[0][0], 10.0);
    // Duplicate stamp, non-finite step, loop to an unknown frame, loop to itself.
    assert!(opt
        .add_odometry(&step(10, 20, &Se2::new(1.0, 0.0, 0.0), COV))
        .is_err());
    assert!(opt
        .add_odometry(&step(20, 30, &Se2::new(f64::NAN, 0.0, 0.0), COV))
        .is_err());
    assert_eq!(opt.len(), 2);
    let lc = LoopClosure {
        from_stamp_ns: 10,
        to_stamp_ns: 99,
        ..LoopClosure::default()
    };
    assert!(matches!(opt.add_loop(&lc), Err(OptimiserError::Loop(_))));
    let lc = LoopClosure {
        from_stamp_ns: 10,
        to_stamp_ns: 10,
        ..LoopClosure::default()
    };
    assert!(opt.add_loop(&lc).is_err());
    assert_eq!(opt.loop_count(), 0);
    // A step from an unknown frame chains to the newest pose.
    opt.add_odometry(&step(25, 30, &Se2::new(1.0, 0.0, 0.0), COV))
        .unwrap();
    assert!((opt.latest().unwrap().x_m - 6.0).abs() < 1e-12);
    assert!(opt.optimise_if_needed().unwrap().is_none());
}
