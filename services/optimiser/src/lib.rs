//! egoradar optimiser: loop detection and the SE(2) pose graph with g2o import and export.
//!
//! - [`graph`]: the pose graph, the `EdgeSE2` error and its analytic Jacobians.
//! - [`solver`]: Gauss–Newton and Levenberg–Marquardt on the sparse normal equations (faer's
//!   sparse Cholesky, the symbolic factorisation reused across iterations), robust kernels
//!   switched on after the least-squares solution, and the reason each solve stopped.
//! - [`g2o`]: reading and writing g2o files (also TORO's, and edge-only ones), and
//!   [`optimize_g2o`] for the CLI.
//! - [`init`]: initial guesses by spanning tree and by chordal relaxation.
//! - [`closure`]: [`LoopCloser`], the loop closing the optimiser process runs: seed 001's rule
//!   and the place detector (both directions, short runs, geometric verification).
//! - [`register`]: correlative registration of two point sets over a wide window.
//! - [`loops`]: incremental loop detection from descriptors (seed 001 §2.4).
//! - [`optimiser`]: [`Optimiser`], the state the optimiser process drives.
//! - [`synth`]: synthetic Manhattan-world graphs for tests and benchmarks.
//! - [`verify`]: loop candidates verified by matching the two frames' keypoints.

pub mod closure;
pub mod g2o;
pub mod graph;
pub mod init;
pub mod loops;
pub mod offline;
pub mod optimiser;
pub mod register;
pub mod solver;
pub mod synth;
pub mod verify;

use std::path::PathBuf;

pub use closure::{AcceptedLoop, ClosureConfig, ClosureCounts, LoopCloser, LoopKind, PlaceConfig};
pub use g2o::{
    format_g2o, optimize_g2o, parse_g2o, parse_g2o_graph, read_g2o, read_g2o_graph, write_g2o,
    G2oError, G2oGraph, Report,
};
pub use graph::{Edge, Mat3, PoseGraph, Vertex, SEED001_INFORMATION};
pub use init::{chordal, initialise, spanning_tree, InitMethod, InitReport};
pub use loops::{
    revisit_precision_recall, LoopCandidate, LoopDetector, LoopDetectorConfig, RevisitScore,
};
pub use offline::kind_name;
pub use optimiser::{Optimiser, OptimiserConfig};
pub use solver::{
    optimise, Algorithm, KernelStage, RobustKernel, SolveReport, SolverOptions, StageReport,
    StopReason,
};

/// Everything that can go wrong in this crate. Bad input is an error, never a panic.
#[derive(Debug, thiserror::Error)]
pub enum OptimiserError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    G2oFile { path: PathBuf, source: G2oError },
    #[error(transparent)]
    G2o(#[from] G2oError),
    #[error("pose graph: {0}")]
    Graph(String),
    #[error("solver: {0}")]
    Solver(String),
    #[error("descriptor: {0}")]
    Descriptor(String),
    #[error("configuration: {0}")]
    Config(String),
    #[error("odometry: {0}")]
    Odometry(String),
    #[error("loop closure: {0}")]
    Loop(String),
}
