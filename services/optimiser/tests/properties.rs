//! Properties: χ² is zero for consistent graphs; optimisation never increases χ².

use egoradar_optimiser::graph::SEED001_INFORMATION;
use egoradar_optimiser::{optimise, Algorithm, PoseGraph, RobustKernel, SolverOptions};
use egoradar_types::frames::Se2;
use proptest::prelude::*;

fn steps() -> impl Strategy<Value = Vec<(f64, f64, f64)>> {
    prop::collection::vec((-2.0..2.0f64, -2.0..2.0f64, -3.1..3.1f64), 2..25)
}

/// Poses composed from the steps, plus loop edges between pairs (i, j) measured exactly.
fn consistent(steps: &[(f64, f64, f64)], loops: &[(usize, usize)]) -> PoseGraph {
    let mut g = PoseGraph::new();
    let mut p = Se2::IDENTITY;
    g.add_vertex(0, p).unwrap();
    for (i, s) in steps.iter().enumerate() {
        p = p.compose(&Se2::new(s.0, s.1, s.2));
        g.add_vertex(i as i64 + 1, p).unwrap();
    }
    let n = g.vertices.len();
    for i in 1..n {
        let z = g.vertices[i - 1].pose.between(&g.vertices[i].pose);
        g.add_edge(i - 1, i, z, SEED001_INFORMATION).unwrap();
    }
    for &(a, b) in loops {
        let (a, b) = (a % n, b % n);
        if a != b {
            let z = g.vertices[a].pose.between(&g.vertices[b].pose);
            g.add_edge(a, b, z, SEED001_INFORMATION).unwrap();
        }
    }
    g.fix(0).unwrap();
    g
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn chi2_is_zero_for_consistent_graphs(s in steps(), loops in prop::collection::vec((0usize..30, 0usize..30), 0..10)) {
        let g = consistent(&s, &loops);
        prop_assert!(g.chi2() < 1e-18 * g.edges.len() as f64 + 1e-18, "χ² {}", g.chi2());
        let mut h = g.clone();
        let r = optimise(&mut h, &SolverOptions::default()).unwrap();
        prop_assert!(r.final_chi2 < 1e-12);
    }

    #[test]
    fn optimisation_never_increases_chi2(
        s in steps(),
        loops in prop::collection::vec((0usize..30, 0usize..30), 1..10),
        noise in prop::collection::vec((-0.5..0.5f64, -0.5..0.5f64, -0.3..0.3f64), 60),
        gn in any::<bool>(),
        kernel in prop::sample::select(vec![RobustKernel::None, RobustKernel::Dcs, RobustKernel::Cauchy, RobustKernel::Huber]),
    ) {
        let mut g = consistent(&s, &loops);
        // Perturb the measurements (inconsistent graph) and the initial poses.
        for (k, e) in g.edges.iter_mut().enumerate() {
            let (dx, dy, dt) = noise[k % noise.len()];
            e.measurement = Se2::new(e.measurement.x + dx, e.measurement.y + dy, e.measurement.yaw + dt);
        }
        for (k, v) in g.vertices.iter_mut().enumerate().skip(1) {
            let (dx, dy, dt) = noise[(k * 7) % noise.len()];
            v.pose = Se2::new(v.pose.x + dy, v.pose.y + dx, v.pose.yaw + dt);
        }
        let opts = SolverOptions {
            algorithm: if gn { Algorithm::GaussNewton } else { Algorithm::LevenbergMarquardt },
            kernel,
            kernel_width: 1.0,
            ..SolverOptions::default()
        };
        match optimise(&mut g, &opts) {
            Ok(r) => {
                // The solver minimises the robust cost; without a kernel that is χ².
                prop_assert!(r.final_robust_cost <= r.initial_robust_cost * (1.0 + 1e-12) + 1e-12,
                    "{r:?}");
                if kernel == RobustKernel::None {
                    prop_assert!(r.final_chi2 <= r.initial_chi2 * (1.0 + 1e-12) + 1e-12, "{r:?}");
                }
            }
            // Pure GN may meet a singular system; it must say so, not panic or diverge.
            Err(e) => prop_assert!(gn, "{e}"),
        }
    }
}
