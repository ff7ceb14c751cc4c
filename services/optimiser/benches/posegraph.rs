//! Benchmarks against the performance budgets (DESIGN.md), each with a baseline measured in the
//! same run:
//! - pose graph, 10,000 poses and 20,000 edges, converged ≤ 1 s; baseline: one dense Cholesky
//!   Gauss–Newton step on a smaller graph, scaled by n³ to the full size;
//! - loop detection per new frame with 36,000 frames of history ≤ 2 ms; baseline: the naive
//!   detector (cosines from scratch in f64, sub-diagonals re-walked).
//!
//! `cargo bench -p egoradar-optimiser --bench posegraph`

use std::hint::black_box;
use std::time::Instant;

use egoradar_optimiser::loops::{naive_runs, LoopDetector, LoopDetectorConfig};
use egoradar_optimiser::solver::dense_gauss_newton_step;
use egoradar_optimiser::synth::{manhattan, ManhattanConfig, Rng};
use egoradar_optimiser::{optimise, Algorithm, RobustKernel, SolverOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_posegraph() {
    let cfg = ManhattanConfig {
        poses: 10_000,
        loop_edges: 10_001,
        size: 40,
        seed: 3,
        ..ManhattanConfig::default()
    };
    let s = manhattan(&cfg);
    println!(
        "pose graph: {} poses, {} edges ({} odometry, {} loop)",
        s.graph.vertices.len(),
        s.graph.edges.len(),
        s.odometry_edges,
        s.loop_edges
    );
    // (name, algorithm, kernel, threads, quantile the DCS annealing starts from); the kernel
    // from the first iteration (`SolverOptions::default()`), as the online optimiser runs it.
    for (name, algorithm, kernel, threads, quantile) in [
        (
            "LM + DCS                    ",
            Algorithm::LevenbergMarquardt,
            RobustKernel::Dcs,
            1,
            0.5,
        ),
        (
            "LM + DCS, 2 threads         ",
            Algorithm::LevenbergMarquardt,
            RobustKernel::Dcs,
            2,
            0.5,
        ),
        (
            "LM + DCS, from 75 % quantile",
            Algorithm::LevenbergMarquardt,
            RobustKernel::Dcs,
            1,
            0.75,
        ),
        (
            "LM, no kernel               ",
            Algorithm::LevenbergMarquardt,
            RobustKernel::None,
            1,
            0.5,
        ),
        (
            "GN + DCS (optimiser default)",
            Algorithm::GaussNewton,
            RobustKernel::Dcs,
            1,
            0.5,
        ),
        (
            "GN + DCS, from 75 % quantile",
            Algorithm::GaussNewton,
            RobustKernel::Dcs,
            1,
            0.75,
        ),
        (
            "GN, no kernel               ",
            Algorithm::GaussNewton,
            RobustKernel::None,
            1,
            0.5,
        ),
        (
            "LM + DCS after LS (CLI)     ",
            Algorithm::LevenbergMarquardt,
            RobustKernel::Dcs,
            1,
            0.5,
        ),
    ] {
        let opts = if name.starts_with("LM + DCS after") {
            SolverOptions::batch()
        } else {
            SolverOptions {
                algorithm,
                kernel,
                threads,
                kernel_annealing_quantile: quantile,
                ..SolverOptions::default()
            }
        };
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..3 {
            let mut g = s.graph.clone();
            let t = Instant::now();
            let r = optimise(&mut g, &opts);
            times.push(t.elapsed().as_secs_f64());
            last = Some((r, g));
        }
        let Some((Ok(r), g)) = last else {
            println!("  {name}: failed: {:?}", last.map(|l| l.0.err()));
            continue;
        };
        let err = g
            .poses()
            .iter()
            .zip(&s.truth)
            .map(|(p, t)| (p.x - t.x).powi(2) + (p.y - t.y).powi(2))
            .sum::<f64>()
            / s.truth.len() as f64;
        println!(
            "  {name}: {:.3} s (median of 3, budget 1 s), {} iterations ({} factorisations), converged {}, χ² {:.4e} -> {:.4e}, position RMSE vs truth {:.3} m",
            median(times),
            r.iterations,
            r.factorisations,
            r.converged,
            r.initial_chi2,
            r.final_chi2,
            err.sqrt()
        );
    }

    // Baseline: one GN linear solve, sparse vs dense, on a graph small enough for dense.
    let small_n = 1_500;
    let small = manhattan(&ManhattanConfig {
        poses: small_n,
        loop_edges: small_n + 1,
        size: 16,
        seed: 4,
        ..ManhattanConfig::default()
    });
    let gn1 = SolverOptions {
        algorithm: Algorithm::GaussNewton,
        kernel: RobustKernel::None,
        max_iterations: 1,
        ..SolverOptions::default()
    };
    let mut sparse_t = Vec::new();
    for _ in 0..5 {
        let mut g = small.graph.clone();
        let t = Instant::now();
        black_box(optimise(&mut g, &gn1).ok());
        sparse_t.push(t.elapsed().as_secs_f64());
    }
    let t = Instant::now();
    let dense = dense_gauss_newton_step(&small.graph, &gn1);
    let dense_t = t.elapsed().as_secs_f64();
    let sparse_small = median(sparse_t);
    let scale = (10_000.0f64 / small_n as f64).powi(3);
    println!(
        "  baseline, one GN step on {small_n} poses: sparse {:.2} ms, dense {:.1} ms ({}), ratio {:.0}x; dense extrapolated to 10,000 poses: {:.0} s per step",
        sparse_small * 1e3,
        dense_t * 1e3,
        if dense.is_ok() { "ok" } else { "failed" },
        dense_t / sparse_small,
        dense_t * scale
    );
}

fn bench_loop_detection() {
    let n = 36_000;
    let d = 32;
    let mut rng = Rng::new(9);
    let mut desc = || -> Vec<f32> { (0..d).map(|_| rng.normal() as f32).collect() };
    let history: Vec<Vec<f32>> = (0..n).map(|_| desc()).collect();
    let queries: Vec<Vec<f32>> = (0..200).map(|_| desc()).collect();
    for threads in [1usize, 2] {
        let cfg = LoopDetectorConfig {
            threads,
            ..LoopDetectorConfig::default()
        };
        let Ok(mut det) = LoopDetector::new(cfg) else {
            println!("loop detection: bad config");
            return;
        };
        for (i, h) in history.iter().enumerate() {
            let _ = det.preload(i as u64, h);
        }
        let mut times = Vec::new();
        let mut found = 0;
        for (i, q) in queries.iter().enumerate() {
            let t = Instant::now();
            let c = det.push((n + i) as u64, q);
            times.push(t.elapsed().as_secs_f64());
            found += c.map(|c| c.len()).unwrap_or(0);
        }
        let p50 = median(times.clone());
        times.sort_by(f64::total_cmp);
        let p99 = times[times.len() * 99 / 100];
        println!(
            "loop detection, {n} frames of history, d = {d}, {threads} thread(s): p50 {:.3} ms, p99 {:.3} ms per new frame (budget 2 ms), {found} candidates",
            p50 * 1e3,
            p99 * 1e3
        );
        if threads == 1 {
            let cfg = LoopDetectorConfig::default();
            let mut nt = Vec::new();
            for q in queries.iter().take(10) {
                let t = Instant::now();
                black_box(naive_runs(&history, q, &cfg));
                nt.push(t.elapsed().as_secs_f64());
            }
            let naive = median(nt);
            println!(
                "  baseline, naive detector: {:.3} ms per frame, ratio {:.1}x",
                naive * 1e3,
                naive / p50
            );
        }
    }
}

fn main() {
    bench_posegraph();
    bench_loop_detection();
}
