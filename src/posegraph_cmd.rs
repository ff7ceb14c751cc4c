//! `egoradar posegraph optimize IN.g2o OUT.g2o [--json]`: optimise a g2o SE(2) pose graph.

use anyhow::{Context, Result};
use egoradar_optimiser::{optimize_g2o, Algorithm, RobustKernel, SolverOptions};
use std::path::Path;

pub fn optimize(
    input: &Path,
    output: &Path,
    json: bool,
    gauss_newton: bool,
    no_kernel: bool,
) -> Result<()> {
    let mut opts = SolverOptions::default();
    if gauss_newton {
        opts.algorithm = Algorithm::GaussNewton;
    }
    if no_kernel {
        opts.kernel = RobustKernel::None;
    }
    let report = optimize_g2o(input, output, &opts)
        .with_context(|| format!("optimising {}", input.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
        println!("initial_chi2 {:.6}", report.initial_chi2);
        println!("final_chi2 {:.6}", report.final_chi2);
        println!("iterations {}", report.iterations);
        println!(
            "converged {} ({} vertices, {} edges, {:.3} s)",
            report.converged, report.vertices, report.edges, report.elapsed_s
        );
    }
    Ok(())
}
