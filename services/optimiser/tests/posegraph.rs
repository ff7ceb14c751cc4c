//! Pose-graph solver tests: analytic cases, solver agreement, robustness, invariance.

use egoradar_optimiser::graph::{IDENTITY3, SEED001_INFORMATION};
use egoradar_optimiser::synth::{manhattan, ManhattanConfig, Synthetic};
use egoradar_optimiser::{optimise, Algorithm, PoseGraph, RobustKernel, SolverOptions};
use egoradar_types::frames::{wrap_angle, Se2};

fn opts(algorithm: Algorithm, kernel: RobustKernel) -> SolverOptions {
    SolverOptions {
        algorithm,
        kernel,
        ..SolverOptions::default()
    }
}

/// The largest position error of `poses` against `truth`.
fn max_error(poses: &[Se2], truth: &[Se2]) -> f64 {
    poses
        .iter()
        .zip(truth)
        .map(|(p, t)| ((p.x - t.x).powi(2) + (p.y - t.y).powi(2)).sqrt())
        .fold(0.0, f64::max)
}

/// A 4 m square driven as 16 steps of 1 m with a quarter turn at each corner.
fn square_truth() -> Vec<Se2> {
    let mut poses = vec![Se2::IDENTITY];
    for i in 1..=16 {
        let turn = if i % 4 == 0 {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        let last = poses[poses.len() - 1];
        poses.push(last.compose(&Se2::new(1.0, 0.0, turn)));
    }
    poses
}

/// Graph of the square with odometry that over-turns 3° per corner and under-reads distance,
/// a loop closure from the end back to the start.
fn drifted_square() -> (PoseGraph, Vec<Se2>) {
    let truth = square_truth();
    let mut g = PoseGraph::new();
    let mut est = Se2::IDENTITY;
    g.add_vertex(0, est).unwrap();
    let mut steps = Vec::new();
    for i in 1..truth.len() {
        let z = truth[i - 1].between(&truth[i]);
        let drifted = Se2::new(z.x * 0.97, z.y, z.yaw + 0.05);
        est = est.compose(&drifted);
        g.add_vertex(i as i64, est).unwrap();
        steps.push(drifted);
    }
    for (i, z) in steps.iter().enumerate() {
        g.add_edge(i, i + 1, *z, SEED001_INFORMATION).unwrap();
    }
    g.fix(0).unwrap();
    // Strong loop closure: the last pose is where the first was.
    let strong = [[1e4, 0.0, 0.0], [0.0, 1e4, 0.0], [0.0, 0.0, 1e4]];
    let n = truth.len() - 1;
    g.add_edge(0, n, truth[0].between(&truth[n]), strong)
        .unwrap();
    (g, truth)
}

#[test]
fn square_with_drift_closes_near_the_truth() {
    let (mut g, truth) = drifted_square();
    let before = max_error(&g.poses(), &truth);
    let r = optimise(
        &mut g,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
    )
    .unwrap();
    let after = max_error(&g.poses(), &truth);
    assert!(r.converged, "{r:?}");
    assert!(r.final_chi2 < r.initial_chi2 * 0.05, "{r:?}");
    assert!(before > 1.0, "drift should be visible, got {before}");
    assert!(
        after < 0.35,
        "max error after closure {after} (before {before})"
    );
    let end = g.vertices[16].pose;
    assert!((end.x.powi(2) + end.y.powi(2)).sqrt() < 1e-2 && wrap_angle(end.yaw).abs() < 1e-2);
}

#[test]
fn gauss_newton_and_lm_agree_on_a_well_conditioned_problem() {
    let s = manhattan(&ManhattanConfig {
        poses: 400,
        loop_edges: 300,
        seed: 7,
        ..ManhattanConfig::default()
    });
    let mut a = s.graph.clone();
    let mut b = s.graph.clone();
    let ra = optimise(&mut a, &opts(Algorithm::GaussNewton, RobustKernel::None)).unwrap();
    let rb = optimise(
        &mut b,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
    )
    .unwrap();
    assert!(ra.converged && rb.converged, "{ra:?}\n{rb:?}");
    assert!(
        (ra.final_chi2 - rb.final_chi2).abs() <= 1e-6 * ra.final_chi2.max(1.0),
        "GN {} vs LM {}",
        ra.final_chi2,
        rb.final_chi2
    );
    assert!(max_error(&a.poses(), &b.poses()) < 1e-5);
    assert!(max_error(&a.poses(), &s.truth) < 0.5);
    // The right minimum: near the truth, χ² near its expectation (3 per edge).
    let expect = 3.0 * s.graph.edges.len() as f64;
    assert!(
        ra.final_chi2 < 2.0 * expect,
        "{} vs ~{expect}",
        ra.final_chi2
    );
}

#[test]
fn result_is_invariant_to_a_global_rotation() {
    let s = manhattan(&ManhattanConfig {
        poses: 300,
        loop_edges: 200,
        seed: 11,
        ..ManhattanConfig::default()
    });
    let rot = Se2::new(5.0, -3.0, 1.1);
    let mut a = s.graph.clone();
    let mut b = s.graph.clone();
    for v in &mut b.vertices {
        v.pose = rot.compose(&v.pose);
    }
    let o = opts(Algorithm::LevenbergMarquardt, RobustKernel::Dcs);
    let ra = optimise(&mut a, &o).unwrap();
    let rb = optimise(&mut b, &o).unwrap();
    assert!((ra.final_chi2 - rb.final_chi2).abs() < 1e-6 * ra.final_chi2.max(1.0));
    let back: Vec<Se2> = b
        .vertices
        .iter()
        .map(|v| rot.inverse().compose(&v.pose))
        .collect();
    assert!(max_error(&a.poses(), &back) < 1e-6);
}

/// A corridor walked out and back along the same line, with true loops between the legs and
/// one false loop claiming that the far end is where the start is.
fn corridor_with_false_loop() -> (PoseGraph, Vec<Se2>) {
    let n_leg = 20;
    let mut truth = Vec::new();
    for i in 0..=n_leg {
        truth.push(Se2::new(i as f64, 0.0, 0.0));
    }
    for i in (0..n_leg).rev() {
        truth.push(Se2::new(i as f64, 0.5, std::f64::consts::PI));
    }
    let mut g = PoseGraph::new();
    for (i, p) in truth.iter().enumerate() {
        // Start from the truth with a small perturbation: this test is about the minimum.
        let q = Se2::new(p.x + 0.01 * (i as f64).sin(), p.y, p.yaw);
        g.add_vertex(i as i64, q).unwrap();
    }
    g.fix(0).unwrap();
    for i in 1..truth.len() {
        g.add_edge(
            i - 1,
            i,
            truth[i - 1].between(&truth[i]),
            SEED001_INFORMATION,
        )
        .unwrap();
    }
    let last = truth.len() - 1;
    for k in [3usize, 8, 13, 18] {
        // Frame on the way back at the same x as frame k on the way out.
        let back = last - k;
        g.add_edge(k, back, truth[k].between(&truth[back]), SEED001_INFORMATION)
            .unwrap();
    }
    // False: "frame n_leg (the far end) is frame 0 (the start)".
    g.add_edge(0, n_leg, Se2::new(0.0, 0.0, 0.0), SEED001_INFORMATION)
        .unwrap();
    (g, truth)
}

#[test]
fn a_false_loop_does_not_collapse_the_trajectory_with_the_robust_kernel() {
    let (g, truth) = corridor_with_false_loop();
    let mut robust = g.clone();
    let mut plain = g.clone();
    let r = optimise(
        &mut robust,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::Dcs),
    )
    .unwrap();
    optimise(
        &mut plain,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
    )
    .unwrap();
    let e_robust = max_error(&robust.poses(), &truth);
    let e_plain = max_error(&plain.poses(), &truth);
    assert!(e_robust < 0.2, "robust max error {e_robust} ({r:?})");
    assert!(
        e_plain > 3.0,
        "without a kernel the false loop should distort, got {e_plain}"
    );
    // The far end stays far from the start.
    assert!(robust.vertices[20].pose.x > 19.0);
}

/// Why DCS and not Huber: Huber is convex, so a false loop still pulls with a constant force
/// however wrong it is, and here it wins; Cauchy redescends like DCS and holds.
#[test]
fn cauchy_limits_the_false_loop_and_huber_does_not() {
    let (g, truth) = corridor_with_false_loop();
    let (mut plain, mut huber, mut cauchy) = (g.clone(), g.clone(), g.clone());
    optimise(
        &mut plain,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
    )
    .unwrap();
    let mut o = opts(Algorithm::LevenbergMarquardt, RobustKernel::Huber);
    o.kernel_width = 1.0;
    optimise(&mut huber, &o).unwrap();
    o.kernel = RobustKernel::Cauchy;
    optimise(&mut cauchy, &o).unwrap();
    let ep = max_error(&plain.poses(), &truth);
    let eh = max_error(&huber.poses(), &truth);
    let ec = max_error(&cauchy.poses(), &truth);
    assert!(ec < 0.5, "plain {ep}, huber {eh}, cauchy {ec}");
    assert!(eh > 3.0, "plain {ep}, huber {eh}, cauchy {ec}");
}

#[test]
fn gauge_is_chosen_and_unconnected_vertices_are_held() {
    let mut g = PoseGraph::new();
    g.add_vertex(10, Se2::new(0.0, 0.0, 0.0)).unwrap();
    g.add_vertex(11, Se2::new(0.5, 0.1, 0.0)).unwrap();
    g.add_vertex(12, Se2::new(7.0, 7.0, 1.0)).unwrap();
    g.add_edge(0, 1, Se2::new(1.0, 0.0, 0.0), IDENTITY3)
        .unwrap();
    let r = optimise(&mut g, &SolverOptions::default()).unwrap();
    assert_eq!(r.held_vertices, 2);
    assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
    assert!((g.vertices[1].pose.x - 1.0).abs() < 1e-6);
    assert_eq!(g.vertices[2].pose, Se2::new(7.0, 7.0, 1.0));
    assert!(r.final_chi2 < 1e-12);
}

#[test]
fn empty_and_edgeless_graphs_are_fine() {
    let mut g = PoseGraph::new();
    let r = optimise(&mut g, &SolverOptions::default()).unwrap();
    assert_eq!((r.iterations, r.initial_chi2, r.final_chi2), (0, 0.0, 0.0));
    g.add_vertex(0, Se2::IDENTITY).unwrap();
    assert!(
        optimise(&mut g, &SolverOptions::default())
            .unwrap()
            .converged
    );
}

#[test]
fn bad_options_are_refused() {
    let (mut g, _) = drifted_square();
    let o = SolverOptions {
        kernel_width: -1.0,
        ..SolverOptions::default()
    };
    assert!(optimise(&mut g, &o).is_err());
    for q in [0.0, 1.5, f64::NAN] {
        let o = SolverOptions {
            kernel_annealing_quantile: q,
            ..SolverOptions::default()
        };
        assert!(optimise(&mut g, &o).is_err(), "quantile {q}");
    }
}

/// A drifted 1,500-pose Manhattan world with as many loop edges as odometry edges.
fn half_loops_manhattan() -> Synthetic {
    manhattan(&ManhattanConfig {
        poses: 1500,
        loop_edges: 1500,
        size: 16,
        seed: 13,
        ..ManhattanConfig::default()
    })
}

#[test]
fn annealing_from_the_median_or_the_upper_quantile_reaches_the_same_minimum() {
    // Half the edges are loops far from agreeing with the drifted odometry. (On the
    // benchmark's 10,000-pose graph only Gauss–Newton does: Levenberg–Marquardt from the
    // 75 % quantile lands with true loops switched off; see `kernel_annealing_quantile`.)
    let s = half_loops_manhattan();
    let solve = |q: f64| {
        let mut g = s.graph.clone();
        let r = optimise(
            &mut g,
            &SolverOptions {
                kernel_annealing_quantile: q,
                ..SolverOptions::default()
            },
        )
        .unwrap();
        (r, max_error(&g.poses(), &s.truth))
    };
    let (median, median_err) = solve(0.5);
    let (upper, upper_err) = solve(0.75);
    assert!(median.converged && upper.converged);
    assert!(
        median_err < 0.3 && upper_err < 0.3,
        "{median_err} {upper_err}"
    );
    assert!(
        (median.final_chi2 - upper.final_chi2).abs() < 1e-3 * median.final_chi2,
        "{} vs {}",
        median.final_chi2,
        upper.final_chi2
    );
}

#[test]
fn degenerate_information_stops_gauss_newton_alone_and_lm_copes() {
    let mut g = PoseGraph::new();
    g.add_vertex(0, Se2::IDENTITY).unwrap();
    g.add_vertex(1, Se2::new(1.0, 0.2, 0.1)).unwrap();
    g.fix(0).unwrap();
    // No information on the angle: θ₁ is unconstrained.
    let info = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]];
    g.add_edge(0, 1, Se2::new(1.0, 0.0, 0.0), info).unwrap();
    let gn_alone = SolverOptions {
        fallback_to_lm: false,
        ..opts(Algorithm::GaussNewton, RobustKernel::None)
    };
    assert!(optimise(&mut g.clone(), &gn_alone).is_err());
    // LM's damping copes, on its own or taking over from Gauss–Newton.
    for o in [
        opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
        opts(Algorithm::GaussNewton, RobustKernel::None),
    ] {
        let mut g = g.clone();
        let r = optimise(&mut g, &o).unwrap();
        assert!(r.final_chi2 < 1e-6, "{r:?}");
        if o.algorithm == Algorithm::GaussNewton {
            assert!(
                r.warnings
                    .iter()
                    .any(|w| w.contains("Levenberg–Marquardt from here")),
                "{r:?}"
            );
        }
    }
}

#[test]
fn both_solvers_close_a_drifted_manhattan_world_with_dcs() {
    let s = half_loops_manhattan();
    let before = max_error(&s.graph.poses(), &s.truth);
    for algorithm in [Algorithm::GaussNewton, Algorithm::LevenbergMarquardt] {
        let mut g = s.graph.clone();
        let r = optimise(&mut g, &opts(algorithm, RobustKernel::Dcs)).unwrap();
        let after = max_error(&g.poses(), &s.truth);
        assert!(r.converged, "{r:?}");
        assert!(
            after < 0.3 && before > 1.0,
            "{algorithm:?}: {before} -> {after}"
        );
    }
}
