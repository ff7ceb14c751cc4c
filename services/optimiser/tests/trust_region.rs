//! The trust region, the stop reasons, kernels after least squares, initialisation and
//! edge-only files: analytic cases, and the `converged` flag checked against a second solve.

use egoradar_optimiser::graph::IDENTITY3;
use egoradar_optimiser::{
    initialise, optimise, optimize_g2o, parse_g2o, parse_g2o_graph, Algorithm, InitMethod,
    KernelStage, PoseGraph, RobustKernel, SolverOptions, StopReason,
};
use egoradar_types::frames::{wrap_angle, Se2};

fn opts(algorithm: Algorithm, kernel: RobustKernel) -> SolverOptions {
    SolverOptions {
        algorithm,
        kernel,
        ..SolverOptions::default()
    }
}

/// Five poses on the x axis, odometry +1 m each, and a loop closure from the first to the
/// last that says 3.6 m: the 0.4 m disagreement spreads evenly over the five edges of the
/// cycle (equal information), so the optimum is χ² = 5·0.08² = 0.032 exactly.
fn line_with_short_closure() -> PoseGraph {
    let mut g = PoseGraph::new();
    for i in 0..5 {
        g.add_vertex(i, Se2::new(i as f64, 0.0, 0.0)).unwrap();
    }
    g.fix(0).unwrap();
    for i in 0..4 {
        g.add_edge(i, i + 1, Se2::new(1.0, 0.0, 0.0), IDENTITY3)
            .unwrap();
    }
    g.add_edge(0, 4, Se2::new(3.6, 0.0, 0.0), IDENTITY3)
        .unwrap();
    g
}

#[test]
fn every_method_reaches_the_analytic_optimum_and_says_why_it_stopped() {
    for (algorithm, kernel) in [
        (Algorithm::LevenbergMarquardt, RobustKernel::None),
        (Algorithm::GaussNewton, RobustKernel::None),
        (Algorithm::LevenbergMarquardt, RobustKernel::Dcs),
        (Algorithm::LevenbergMarquardt, RobustKernel::Huber),
    ] {
        let mut g = line_with_short_closure();
        let r = optimise(&mut g, &opts(algorithm, kernel)).unwrap();
        assert!(
            (r.final_chi2 - 0.032).abs() < 1e-9,
            "{algorithm:?} {kernel:?}: {r:?}"
        );
        assert!(r.converged && r.reason.converged(), "{r:?}");
        assert!(
            matches!(
                r.reason,
                StopReason::RelativeDecrease | StopReason::SmallStep | StopReason::SmallGradient
            ),
            "{r:?}"
        );
        // Each odometry edge gives up 0.08 m: pose 4 sits at 4 − 4·0.08 = 3.68.
        assert!(
            (g.vertices[4].pose.x - 3.68).abs() < 1e-6,
            "{:?}",
            g.vertices[4]
        );
    }
}

#[test]
fn the_reason_is_in_the_json_report() {
    let mut g = line_with_short_closure();
    let r = optimise(&mut g, &SolverOptions::batch()).unwrap();
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["reason"], r.reason.as_str());
    assert_eq!(json["stages"].as_array().unwrap().len(), 2);
}

/// A closed loop of `n` poses on a circle of radius 5 with exact measurements: the optimum is
/// χ² = 0 at the truth.
fn circle(n: usize) -> (PoseGraph, Vec<Se2>) {
    let truth: Vec<Se2> = (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            Se2::new(
                5.0 * a.cos(),
                5.0 * a.sin(),
                a + std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();
    let mut g = PoseGraph::new();
    for (i, t) in truth.iter().enumerate() {
        g.add_vertex(i as i64, *t).unwrap();
    }
    g.fix(0).unwrap();
    let info = [[100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 400.0]];
    for i in 0..n {
        let j = (i + 1) % n;
        g.add_edge(i, j, truth[i].between(&truth[j]), info).unwrap();
    }
    (g, truth)
}

fn max_error(g: &PoseGraph, truth: &[Se2]) -> f64 {
    g.vertices
        .iter()
        .zip(truth)
        .map(|(v, t)| (v.pose.x - t.x).hypot(v.pose.y - t.y) + wrap_angle(v.pose.yaw - t.yaw).abs())
        .fold(0.0, f64::max)
}

/// Every free pose turned half a turn and mirrored through the anchor: the headings are all
/// wrong by π, so every edge's rotation error sits at the wrap and the full Gauss–Newton step
/// is meaningless.
fn inverted(g: &mut PoseGraph) {
    for v in g.vertices.iter_mut().filter(|v| !v.fixed) {
        v.pose = Se2::new(-v.pose.x, -v.pose.y, v.pose.yaw + std::f64::consts::PI);
    }
}

#[test]
fn an_inverted_initial_guess_is_recovered_by_chordal_initialisation() {
    let (mut g, truth) = circle(30);
    inverted(&mut g);
    let start = g.chi2();
    let init = initialise(&mut g, InitMethod::Chordal, &[]);
    assert!(init.chi2 < 1e-12, "{init:?}");
    let r = optimise(&mut g, &SolverOptions::default()).unwrap();
    assert!(r.converged && r.final_chi2 < 1e-12 && start > 1e3, "{r:?}");
    assert!(max_error(&g, &truth) < 1e-6);
}

/// From the inverted guess the loop has local minima with some headings a half turn out:
/// LM and GN may stop in one, and may say converged there, but then it must really be a
/// stationary point (a further solve gains nothing), never a stall of the damping.
#[test]
fn from_an_inverted_guess_without_initialisation_convergence_means_a_stationary_point() {
    let (g0, _) = circle(30);
    for o in [
        opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
        opts(Algorithm::GaussNewton, RobustKernel::None),
        SolverOptions::batch(),
    ] {
        let mut g = g0.clone();
        inverted(&mut g);
        let r = optimise(&mut g, &o).unwrap();
        assert!(r.final_chi2 < 0.1 * r.initial_chi2, "{r:?}");
        if r.converged {
            let again =
                optimise(&mut g, &opts(Algorithm::GaussNewton, RobustKernel::None)).unwrap();
            assert!(
                again.final_chi2 >= r.final_chi2 * (1.0 - 1e-5),
                "{o:?}: converged at {} but {} was there",
                r.final_chi2,
                again.final_chi2
            );
        }
    }
}

/// A loop of 200 poses whose odometry over-turns 0.01 rad a step (2 rad of heading drift by
/// the end) closed by one strong edge back to the start: at the odometry the closure's χ² is
/// enormous, the odometry edges' zero.
fn drifted_ring() -> PoseGraph {
    let (truth_graph, _) = circle(200);
    let mut g = PoseGraph::new();
    let mut est = truth_graph.vertices[0].pose;
    g.add_vertex(0, est).unwrap();
    for (i, e) in truth_graph.edges.iter().take(199).enumerate() {
        let z = Se2::new(e.measurement.x, e.measurement.y, e.measurement.yaw + 0.01);
        est = est.compose(&z);
        g.add_vertex(i as i64 + 1, est).unwrap();
        g.add_edge(
            i,
            i + 1,
            z,
            [[100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 400.0]],
        )
        .unwrap();
    }
    g.fix(0).unwrap();
    let last = truth_graph.edges[199];
    g.add_edge(199, 0, last.measurement, last.information)
        .unwrap();
    g
}

#[test]
fn a_kernel_from_a_bad_initial_guess_does_not_freeze_it() {
    let g = drifted_ring();
    let mut plain = g.clone();
    let ls = optimise(
        &mut plain,
        &opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
    )
    .unwrap();
    assert!(
        ls.converged && ls.final_chi2 < 1e-2 * ls.initial_chi2,
        "{ls:?}"
    );
    for kernel in [RobustKernel::Dcs, RobustKernel::Huber] {
        let mut k = g.clone();
        let o = SolverOptions {
            kernel,
            ..SolverOptions::batch()
        };
        let r = optimise(&mut k, &o).unwrap();
        assert!(r.converged, "{kernel:?}: {r:?}");
        assert!(
            (r.final_chi2 - ls.final_chi2).abs() <= 1e-6 * ls.final_chi2,
            "{kernel:?}: {} vs least squares {}",
            r.final_chi2,
            ls.final_chi2
        );
        assert_eq!(r.kernel_stage, KernelStage::AfterLeastSquares);
    }
    // Why: the same kernel from the first iteration sees the closure as an outlier at the
    // odometry and stays there.
    let mut frozen = g.clone();
    let r = optimise(
        &mut frozen,
        &SolverOptions {
            kernel_stage: KernelStage::FromStart,
            ..opts(Algorithm::LevenbergMarquardt, RobustKernel::Dcs)
        },
    )
    .unwrap();
    assert!(r.final_chi2 > 100.0 * ls.final_chi2, "{r:?}");
}

/// Strong odometry and a weak false edge claiming that pose 2 is 3 m to the side: the
/// least-squares solution gives in a little, the edge stands out there (χ² ≈ 90), and the
/// kernel stage switches it off.
#[test]
fn the_kernel_stage_switches_off_an_outlier_that_stands_out_at_the_least_squares_solution() {
    let strong = [[1e4, 0.0, 0.0], [0.0, 1e4, 0.0], [0.0, 0.0, 1e4]];
    let mut clean = line_with_short_closure();
    for e in &mut clean.edges {
        e.information = strong;
    }
    // A consistent closure: the clean optimum is the line itself.
    clean.edges[4].measurement = Se2::new(4.0, 0.0, 0.0);
    let mut with_outlier = clean.clone();
    with_outlier
        .add_edge(
            0,
            2,
            Se2::new(2.0, 3.0, 0.0),
            [[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]],
        )
        .unwrap();
    let lm = opts(Algorithm::LevenbergMarquardt, RobustKernel::None);
    optimise(&mut clean, &lm).unwrap();
    let mut plain = with_outlier.clone();
    optimise(&mut plain, &lm).unwrap();
    let mut robust = with_outlier.clone();
    let r = optimise(&mut robust, &SolverOptions::batch()).unwrap();
    assert!(r.converged, "{r:?}");
    assert_eq!(r.outliers, 1, "{r:?}");
    assert!(r.stages[1].iterations > 0, "the kernel stage ran: {r:?}");
    let off = |g: &PoseGraph| g.vertices[2].pose.y - clean.vertices[2].pose.y;
    assert!(
        off(&plain).abs() > 1e-4 && off(&robust).abs() < 0.1 * off(&plain).abs(),
        "plain {} robust {}",
        off(&plain),
        off(&robust)
    );
}

#[test]
fn an_iteration_limit_is_never_reported_as_convergence() {
    let g = drifted_ring();
    for algorithm in [Algorithm::LevenbergMarquardt, Algorithm::GaussNewton] {
        let mut h = g.clone();
        let r = optimise(
            &mut h,
            &SolverOptions {
                max_iterations: 1,
                ..opts(algorithm, RobustKernel::None)
            },
        )
        .unwrap();
        assert!(!r.converged, "{r:?}");
        assert_eq!(r.reason, StopReason::MaxIterations);
        assert_eq!(r.iterations, 1);
    }
}

/// Converged means a further descent from the result, on the same objective (the robust
/// cost at the final width, or χ² when no kernel was in play), finds nothing worth having.
/// (DCS from the start may converge with the drifted ring's closure switched off: a true
/// stationary point of its robust cost, which is why the CLI runs least squares first.)
#[test]
fn converged_solutions_are_stationary() {
    let graphs = [drifted_ring(), line_with_short_closure(), {
        let (mut g, _) = circle(50);
        inverted(&mut g);
        g
    }];
    for g in graphs {
        for o in [
            SolverOptions::default(),
            SolverOptions::batch(),
            opts(Algorithm::LevenbergMarquardt, RobustKernel::None),
            opts(Algorithm::GaussNewton, RobustKernel::None),
        ] {
            let mut h = g.clone();
            let r = optimise(&mut h, &o).unwrap();
            if !r.converged {
                continue;
            }
            // The objective the result claims to minimise.
            let kernel_used = r.stages.last().is_some_and(|s| s.iterations > 0)
                && r.stages.last().unwrap().kernel != RobustKernel::None;
            let check = SolverOptions {
                kernel: if kernel_used {
                    o.kernel
                } else {
                    RobustKernel::None
                },
                kernel_stage: KernelStage::FromStart,
                kernel_annealing: false,
                relative_tolerance: 1e-12,
                ..opts(Algorithm::LevenbergMarquardt, RobustKernel::None)
            };
            let again = optimise(&mut h, &check).unwrap();
            let (before, after) = if kernel_used {
                (r.final_robust_cost, again.final_robust_cost)
            } else {
                (r.final_chi2, again.final_chi2)
            };
            assert!(
                after >= before * (1.0 - 1e-5) - 1e-12,
                "{o:?} claimed convergence at {before} but {after} was there"
            );
        }
    }
}

/// The same square loop written as edges only, SE-Sync style: no VERTEX_SE2 line.
const EDGES_ONLY: &str = "\
EDGE_SE2 0 1 1 0 1.5707963267948966 100 0 0 100 0 100
EDGE_SE2 1 2 1 0 1.5707963267948966 100 0 0 100 0 100
EDGE_SE2 2 3 1 0 1.5707963267948966 100 0 0 100 0 100
EDGE_SE2 3 0 1.02 0 1.5707963267948966 100 0 0 100 0 100
";

#[test]
fn an_edge_only_graph_is_read_initialised_and_solved() {
    let parsed = parse_g2o_graph(EDGES_ONLY).unwrap();
    assert_eq!(parsed.graph.vertices.len(), 4);
    assert_eq!(parsed.missing, vec![0, 1, 2, 3]);
    assert!(
        parsed.warnings[0].contains("4 vertices have no vertex line"),
        "{:?}",
        parsed.warnings
    );
    for method in [
        InitMethod::None,
        InitMethod::SpanningTree,
        InitMethod::Chordal,
    ] {
        let mut g = parsed.graph.clone();
        let init = initialise(&mut g, method, &parsed.missing);
        // The spanning tree is exact up to the closure: only the 0.02 m disagreement is left.
        assert!(
            init.chi2 < 100.0 * 0.02f64.powi(2) + 1e-9,
            "{method:?}: {init:?}"
        );
        let r = optimise(&mut g, &SolverOptions::batch()).unwrap();
        assert!(r.converged, "{r:?}");
        // The 0.02 m disagreement spreads over the four edges' five usable directions (four
        // along-track, and the turn that trades heading for cross-track): χ² = 100·0.02²/5.
        assert!((r.final_chi2 - 0.008).abs() < 1e-6, "{method:?}: {r:?}");
        assert!(
            (g.vertices[2].pose.x - 1.0).abs() < 0.02,
            "{:?}",
            g.vertices[2]
        );
    }
    // Through the CLI's entry point too, the output with its vertices.
    let dir = tempfile::tempdir().unwrap();
    let (input, output) = (dir.path().join("e.g2o"), dir.path().join("o.g2o"));
    std::fs::write(&input, EDGES_ONLY).unwrap();
    let rep = optimize_g2o(&input, &output, &SolverOptions::batch(), InitMethod::None).unwrap();
    assert_eq!(rep.init.missing_vertices, 4);
    assert!(rep.solve.converged);
    let (back, _) = parse_g2o(&std::fs::read_to_string(&output).unwrap()).unwrap();
    assert_eq!(back.vertices.len(), 4);
}

#[test]
fn toro_edges_take_their_information_in_toro_order() {
    // TORO: I11 I12 I22 I33 I13 I23.
    let text = "VERTEX2 0 0 0 0\nVERTEX2 1 1 0 0\nEDGE2 0 1 1 0 0 4 1 5 9 2 3\n";
    let (g, w) = parse_g2o(text).unwrap();
    assert!(w.is_empty(), "{w:?}");
    assert_eq!(
        g.edges[0].information,
        [[4.0, 1.0, 2.0], [1.0, 5.0, 3.0], [2.0, 3.0, 9.0]]
    );
}
