//! `egoradar posegraph optimize IN.g2o OUT.g2o [--json] [--init ...] [--kernel ...]`: optimise
//! a g2o SE(2) pose graph.

use anyhow::{Context, Result};
use egoradar_optimiser::{
    optimize_g2o, Algorithm, InitMethod, KernelStage, RobustKernel, SolverOptions,
};
use std::path::PathBuf;

/// The command's settings, as the CLI parsed them.
pub struct OptimizeArgs {
    pub input: PathBuf,
    pub output: PathBuf,
    pub json: bool,
    pub gauss_newton: bool,
    /// `None`: the solver's default kernel (DCS).
    pub kernel: Option<RobustKernel>,
    pub kernel_width: Option<f64>,
    pub kernel_from_start: bool,
    pub init: InitMethod,
    pub max_iterations: Option<usize>,
}

pub fn optimize(a: &OptimizeArgs) -> Result<()> {
    let mut opts = SolverOptions::batch();
    if a.gauss_newton {
        opts.algorithm = Algorithm::GaussNewton;
    }
    if let Some(k) = a.kernel {
        opts.kernel = k;
    }
    if let Some(w) = a.kernel_width {
        opts.kernel_width = w;
    }
    if a.kernel_from_start {
        opts.kernel_stage = KernelStage::FromStart;
    }
    if let Some(m) = a.max_iterations {
        opts.max_iterations = m;
    }
    let report = optimize_g2o(&a.input, &a.output, &opts, a.init)
        .with_context(|| format!("optimising {}", a.input.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let s = &report.solve;
        for w in &s.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "init {} (chi2 {:.6} -> {:.6}, {} vertices without a vertex line, {:.3} s)",
            report.init.used.as_str(),
            report.init.input_chi2,
            report.init.chi2,
            report.init.missing_vertices,
            report.init.elapsed_s
        );
        println!("initial_chi2 {:.6}", s.initial_chi2);
        println!("final_chi2 {:.6}", s.final_chi2);
        println!("iterations {}", s.iterations);
        println!(
            "converged {} reason {} ({} vertices, {} edges, {:.3} s)",
            s.converged,
            s.reason.as_str(),
            s.vertices,
            s.edges,
            s.elapsed_s
        );
    }
    Ok(())
}
