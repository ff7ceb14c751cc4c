//! The public 2D pose-graph benchmarks: per graph, χ², time, iterations and stop reason for
//! the CLI's default (LM, DCS after the least-squares solution, chordal initialisation),
//! Levenberg–Marquardt and Gauss–Newton without a kernel, each kernel, and each
//! initialisation; the default is checked against the best χ² any method reaches. Times are
//! initialisation plus solve inside this process (parsing excluded), the quickest of up to 5
//! runs. Method names: `st` spanning tree, `none` the file's initial guess, `start` the kernel
//! from the first iteration (the online optimiser's way); without a suffix LM/GN start from
//! the file's guess and the kernels from chordal initialisation.
//!
//! The graphs are not in the repository (their licences are not the project's; see
//! `data/posegraph/README.md`): `scripts/fetch_posegraph_data.sh` downloads them. Absent graphs
//! are skipped with a message. `EGORADAR_POSEGRAPH_DATA` points elsewhere; `POSEGRAPH_ONLY`
//! takes a comma-separated list of graph names.
//!
//! `cargo bench -p egoradar-optimiser --bench g2o_datasets`

use std::path::PathBuf;
use std::time::Instant;

use egoradar_optimiser::{
    initialise, optimise, read_g2o_graph, Algorithm, InitMethod, KernelStage, RobustKernel,
    SolverOptions,
};

/// The graphs, by file name without `.g2o`, as the fetch script names them.
const GRAPHS: &[&str] = &[
    "M3500",
    "M3500a",
    "M3500b",
    "M3500c",
    "manhattan",
    "intel",
    "MIT",
    "CSAIL",
    "ring",
    "ringCity",
    "city10000",
    "ais2klinik",
    "kitti_00",
];

struct Method {
    name: &'static str,
    opts: SolverOptions,
    init: InitMethod,
}

fn methods() -> Vec<Method> {
    let d = SolverOptions::batch();
    let lm = SolverOptions {
        kernel: RobustKernel::None,
        ..d
    };
    let gn = SolverOptions {
        algorithm: Algorithm::GaussNewton,
        ..lm
    };
    // Huber's and Cauchy's δ is compared with √χ²_e: √Φ puts their knee where DCS's is.
    let delta = d.kernel_width.sqrt();
    vec![
        Method {
            name: "default",
            opts: d,
            init: InitMethod::default(),
        },
        Method {
            name: "LM",
            opts: lm,
            init: InitMethod::None,
        },
        Method {
            name: "GN",
            opts: gn,
            init: InitMethod::None,
        },
        Method {
            name: "LM st",
            opts: lm,
            init: InitMethod::SpanningTree,
        },
        Method {
            name: "LM chordal",
            opts: lm,
            init: InitMethod::Chordal,
        },
        Method {
            name: "GN chordal",
            opts: gn,
            init: InitMethod::Chordal,
        },
        Method {
            name: "LM+DCS none",
            opts: d,
            init: InitMethod::None,
        },
        Method {
            name: "LM+DCS start",
            opts: SolverOptions {
                kernel_stage: KernelStage::FromStart,
                ..d
            },
            init: InitMethod::None,
        },
        Method {
            name: "LM+Huber",
            opts: SolverOptions {
                kernel: RobustKernel::Huber,
                kernel_width: delta,
                ..d
            },
            init: InitMethod::default(),
        },
        Method {
            name: "LM+Cauchy",
            opts: SolverOptions {
                kernel: RobustKernel::Cauchy,
                kernel_width: delta,
                ..d
            },
            init: InitMethod::default(),
        },
        Method {
            name: "GN+DCS",
            opts: SolverOptions {
                algorithm: Algorithm::GaussNewton,
                ..d
            },
            init: InitMethod::default(),
        },
    ]
}

fn main() {
    let dir = std::env::var_os("EGORADAR_POSEGRAPH_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/posegraph"));
    let only: Option<Vec<String>> = std::env::var("POSEGRAPH_ONLY")
        .ok()
        .map(|s| s.split(',').map(str::to_string).collect());
    let methods = methods();
    println!("graphs from {}", dir.display());
    println!(
        "{:<11} {:<13} {:>14} {:>9} {:>5} {:>5} {:<17} {:>14}",
        "graph", "method", "chi2", "min_s", "iter", "conv", "reason", "init_chi2"
    );
    let mut summary = Vec::new();
    for name in GRAPHS {
        if only.as_ref().is_some_and(|o| !o.iter().any(|x| x == name)) {
            continue;
        }
        let path = dir.join(format!("{name}.g2o"));
        if !path.exists() {
            println!(
                "{name:<11} skipped: {} not found (scripts/fetch_posegraph_data.sh)",
                path.display()
            );
            continue;
        }
        let parsed = match read_g2o_graph(&path) {
            Ok(g) => g,
            Err(e) => {
                println!("{name:<11} unreadable: {e}");
                continue;
            }
        };
        let mut results = Vec::new();
        for m in &methods {
            // The quickest of up to 5 runs (while they take under 2 s together): the machines
            // are shared, and a solve is deterministic, so only the time varies.
            let mut secs = f64::INFINITY;
            let mut total = 0.0;
            let mut outcome = None;
            for _ in 0..5 {
                let mut g = parsed.graph.clone();
                let t = Instant::now();
                let init = initialise(&mut g, m.init, &parsed.missing);
                let r = optimise(&mut g, &m.opts);
                let s = t.elapsed().as_secs_f64();
                secs = secs.min(s);
                total += s;
                outcome = Some((init, r));
                if total > 2.0 {
                    break;
                }
            }
            let Some((init, r)) = outcome else { continue };
            match r {
                Ok(r) => {
                    println!(
                        "{:<11} {:<13} {:>14.6} {:>9.4} {:>5} {:>5} {:<17} {:>14.2}",
                        name,
                        m.name,
                        r.final_chi2,
                        secs,
                        r.iterations,
                        r.converged,
                        r.reason.as_str(),
                        init.chi2
                    );
                    results.push((m.name, r.final_chi2, r.converged, r.reason, secs));
                }
                Err(e) => println!("{name:<11} {:<13} failed: {e}", m.name),
            }
        }
        let best = results
            .iter()
            .map(|r| r.1)
            .filter(|c| c.is_finite())
            .fold(f64::INFINITY, f64::min);
        if let Some(d) = results.iter().find(|r| r.0 == "default") {
            let gap = d.1 / best - 1.0;
            let within = gap <= 1e-3;
            // Honest: within 0.1 % of the best, or not claiming convergence.
            let honest = within || !d.2;
            println!(
                "{name:<11} best {best:.6}; default {:.6} ({:+.4} %), {}, {}",
                d.1,
                100.0 * gap,
                if within {
                    "within 0.1 %"
                } else {
                    "NOT within 0.1 %"
                },
                if honest {
                    "honest"
                } else {
                    "CLAIMS CONVERGENCE"
                }
            );
            summary.push((name, best, d.1, gap, d.2, d.3, d.4));
        }
        println!();
    }
    println!("summary (default = LM, DCS after least squares, chordal initialisation)");
    println!(
        "{:<11} {:>14} {:>14} {:>9} {:>5} {:<17} {:>8}",
        "graph", "best_chi2", "default_chi2", "gap_%", "conv", "reason", "time_s"
    );
    for (name, best, chi2, gap, conv, reason, secs) in summary {
        println!(
            "{name:<11} {best:>14.6} {chi2:>14.6} {:>9.4} {conv:>5} {:<17} {secs:>8.4}",
            100.0 * gap,
            reason.as_str()
        );
    }
}
