//! The optimiser's state, as the optimiser process drives it: odometry steps grow the pose
//! graph, verified loop closures add edges, and the graph is re-optimised when loops arrive.
//! Poses added after an optimisation start from the optimised pose they follow, so the
//! published `map` trajectory is continuous.

use std::collections::HashMap;
use std::path::Path;

use egoradar_types::frames::{Se2, TumPose};
use egoradar_types::msg::{LoopClosure, OdometryStep, PoseStamped};
use serde::{Deserialize, Serialize};

use crate::g2o::{format_g2o, write_g2o};
use crate::graph::{information_from_covariance, Mat3, PoseGraph, SEED001_INFORMATION};
use crate::solver::{optimise, SolveReport, SolverOptions};
use crate::OptimiserError;

/// Settings of the [`Optimiser`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OptimiserConfig {
    pub solver: SolverOptions,
    /// Weigh odometry steps by their own covariance when it is usable; otherwise (or when
    /// false) by `odometry_information`.
    pub use_step_covariance: bool,
    pub odometry_information: Mat3,
    /// Likewise for loop closures.
    pub use_loop_covariance: bool,
    pub loop_information: Mat3,
}

impl Default for OptimiserConfig {
    fn default() -> Self {
        Self {
            // Gauss–Newton with DCS, Levenberg–Marquardt taking over if the Hessian is not
            // positive definite: on the 10,000-pose benchmark graph GN + DCS converges in
            // 0.85 s and LM + DCS in 1.18 s, to the same minimum (`benches/posegraph.rs`).
            // The kernel from the start: the graph is warm-started from the last solution and
            // odometry, where the annealed DCS was tuned (see `KernelStage`).
            solver: SolverOptions {
                algorithm: crate::Algorithm::GaussNewton,
                kernel_stage: crate::KernelStage::FromStart,
                ..SolverOptions::default()
            },
            use_step_covariance: true,
            odometry_information: SEED001_INFORMATION,
            use_loop_covariance: true,
            loop_information: SEED001_INFORMATION,
        }
    }
}

/// The pose graph of one run.
#[derive(Debug, Clone, Default)]
pub struct Optimiser {
    cfg: OptimiserConfig,
    graph: PoseGraph,
    stamps: Vec<u64>,
    by_stamp: HashMap<u64, usize>,
    /// Dead-reckoned poses (before loop closure), per vertex.
    odometry: Vec<Se2>,
    loops: usize,
    pending_loops: usize,
    last_report: Option<SolveReport>,
}

fn pose_stamped(stamp_ns: u64, p: &Se2) -> PoseStamped {
    PoseStamped {
        stamp_ns,
        x_m: p.x,
        y_m: p.y,
        yaw_rad: p.yaw,
        // No marginal covariances are computed; zeros say "unknown", never NaN.
        covariance: [0.0; 9],
    }
}

impl Optimiser {
    pub fn new(cfg: OptimiserConfig) -> Self {
        Self {
            cfg,
            ..Self::default()
        }
    }

    pub fn config(&self) -> &OptimiserConfig {
        &self.cfg
    }

    /// Vertex count.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// Loop edges added so far.
    pub fn loop_count(&self) -> usize {
        self.loops
    }

    /// Loop edges added since the last optimisation.
    pub fn pending_loops(&self) -> usize {
        self.pending_loops
    }

    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }

    pub fn last_report(&self) -> Option<&SolveReport> {
        self.last_report.as_ref()
    }

    /// Vertex index of a frame stamp.
    pub fn vertex_of(&self, stamp_ns: u64) -> Option<usize> {
        self.by_stamp.get(&stamp_ns).copied()
    }

    /// Add the first pose explicitly (otherwise the first step's `from` pose starts the graph).
    /// It is the gauge: held fixed.
    pub fn start(&mut self, stamp_ns: u64, pose: Se2) -> Result<usize, OptimiserError> {
        if !self.stamps.is_empty() {
            return Err(OptimiserError::Odometry(
                "the graph has already started".into(),
            ));
        }
        let v = self.push_vertex(stamp_ns, pose, pose)?;
        self.graph.vertices[v].fixed = true;
        Ok(v)
    }

    fn push_vertex(
        &mut self,
        stamp_ns: u64,
        estimate: Se2,
        odom: Se2,
    ) -> Result<usize, OptimiserError> {
        if self.by_stamp.contains_key(&stamp_ns) {
            return Err(OptimiserError::Odometry(format!(
                "a pose at stamp {stamp_ns} ns already exists"
            )));
        }
        let v = self.graph.add_vertex(self.stamps.len() as i64, estimate)?;
        self.stamps.push(stamp_ns);
        self.by_stamp.insert(stamp_ns, v);
        self.odometry.push(odom);
        Ok(v)
    }

    /// Add one odometry step (from the matcher) and return the new vertex. The first step
    /// also creates its `from` vertex, placed so that the step lands on the step's own `odom`
    /// pose. A step whose `from` frame is unknown (a lost frame) is chained to the newest pose.
    pub fn add_odometry(&mut self, step: &OdometryStep) -> Result<usize, OptimiserError> {
        let delta = Se2 {
            x: step.dx_m,
            y: step.dy_m,
            yaw: step.dyaw_rad,
        };
        let info = if self.cfg.use_step_covariance {
            information_from_covariance(&step.covariance)
        } else {
            None
        };
        if self.stamps.is_empty() {
            let after = Se2 {
                x: step.x_m,
                y: step.y_m,
                yaw: step.yaw_rad,
            };
            let before = if [after.x, after.y, after.yaw, delta.x, delta.y, delta.yaw]
                .iter()
                .all(|v| v.is_finite())
            {
                after.compose(&Se2::new(delta.x, delta.y, delta.yaw).inverse())
            } else {
                Se2::IDENTITY
            };
            self.start(step.from_stamp_ns, before)?;
        }
        self.add_step(step.from_stamp_ns, step.to_stamp_ns, delta, info)
    }

    /// Add a relative step from the pose at `from_stamp_ns` (or the newest pose, if that stamp
    /// is unknown) to a new pose at `to_stamp_ns`, with this information or the configured
    /// default.
    pub fn add_step(
        &mut self,
        from_stamp_ns: u64,
        to_stamp_ns: u64,
        delta: Se2,
        information: Option<Mat3>,
    ) -> Result<usize, OptimiserError> {
        if ![delta.x, delta.y, delta.yaw].iter().all(|v| v.is_finite()) {
            return Err(OptimiserError::Odometry(format!(
                "step {from_stamp_ns} -> {to_stamp_ns} ns is not finite"
            )));
        }
        if self.stamps.is_empty() {
            self.start(from_stamp_ns, Se2::IDENTITY)?;
        }
        let from = match self.vertex_of(from_stamp_ns) {
            Some(v) => v,
            None => {
                let last = self.stamps.len() - 1;
                tracing::warn!(
                    "odometry from unknown stamp {from_stamp_ns} ns: chained to the newest pose ({} ns)",
                    self.stamps[last]
                );
                last
            }
        };
        let delta = Se2::new(delta.x, delta.y, delta.yaw);
        let estimate = self.graph.vertices[from].pose.compose(&delta);
        let odom = self.odometry[from].compose(&delta);
        let to = self.push_vertex(to_stamp_ns, estimate, odom)?;
        let info = information.unwrap_or(self.cfg.odometry_information);
        if let Err(e) = self.graph.add_edge(from, to, delta, info) {
            // Keep the graph consistent: the vertex without its edge would float free.
            self.graph.vertices.pop();
            self.stamps.pop();
            self.odometry.pop();
            self.by_stamp.remove(&to_stamp_ns);
            return Err(e);
        }
        Ok(to)
    }

    /// Add a verified loop closure and return its edge index. Its frames must be in the graph.
    pub fn add_loop(&mut self, lc: &LoopClosure) -> Result<usize, OptimiserError> {
        let info = if self.cfg.use_loop_covariance {
            information_from_covariance(&lc.covariance)
        } else {
            None
        };
        self.add_loop_edge(
            lc.from_stamp_ns,
            lc.to_stamp_ns,
            Se2 {
                x: lc.dx_m,
                y: lc.dy_m,
                yaw: lc.dyaw_rad,
            },
            info,
        )
    }

    /// Add a loop edge: the pose at `to_stamp_ns` measured in the frame at `from_stamp_ns`.
    pub fn add_loop_edge(
        &mut self,
        from_stamp_ns: u64,
        to_stamp_ns: u64,
        delta: Se2,
        information: Option<Mat3>,
    ) -> Result<usize, OptimiserError> {
        let find = |s: u64| {
            self.vertex_of(s)
                .ok_or_else(|| OptimiserError::Loop(format!("no pose at stamp {s} ns")))
        };
        let (a, b) = (find(from_stamp_ns)?, find(to_stamp_ns)?);
        let info = information.unwrap_or(self.cfg.loop_information);
        let e = self
            .graph
            .add_edge(a, b, delta, info)
            .map_err(|e| OptimiserError::Loop(e.to_string()))?;
        self.loops += 1;
        self.pending_loops += 1;
        Ok(e)
    }

    /// Optimise the whole graph now, warm-started from the current estimate.
    pub fn optimise(&mut self) -> Result<SolveReport, OptimiserError> {
        let report = optimise(&mut self.graph, &self.cfg.solver)?;
        self.pending_loops = 0;
        tracing::debug!(
            "pose graph: {} poses, {} loops, χ² {:.3} -> {:.3} in {} iterations ({:.1} ms)",
            report.vertices,
            self.loops,
            report.initial_chi2,
            report.final_chi2,
            report.iterations,
            report.elapsed_s * 1e3
        );
        self.last_report = Some(report.clone());
        Ok(report)
    }

    /// Optimise if loop edges arrived since the last optimisation.
    pub fn optimise_if_needed(&mut self) -> Result<Option<SolveReport>, OptimiserError> {
        if self.pending_loops == 0 {
            return Ok(None);
        }
        self.optimise().map(Some)
    }

    /// The current estimate (`map` after loop closure), one pose per frame.
    pub fn trajectory(&self) -> Vec<PoseStamped> {
        self.stamps
            .iter()
            .zip(&self.graph.vertices)
            .map(|(&s, v)| pose_stamped(s, &v.pose))
            .collect()
    }

    /// The dead-reckoned trajectory (`odom`, before loop closure).
    pub fn odometry_trajectory(&self) -> Vec<PoseStamped> {
        self.stamps
            .iter()
            .zip(&self.odometry)
            .map(|(&s, p)| pose_stamped(s, p))
            .collect()
    }

    /// The newest pose of the current estimate.
    pub fn latest(&self) -> Option<PoseStamped> {
        let last = self.stamps.len().checked_sub(1)?;
        Some(pose_stamped(
            self.stamps[last],
            &self.graph.vertices[last].pose,
        ))
    }

    /// The current estimate as TUM poses (z = 0), for `trajectory.tum`.
    pub fn trajectory_tum(&self) -> Vec<TumPose> {
        to_tum(&self.trajectory())
    }

    /// The dead-reckoned trajectory as TUM poses, for `trajectory_odometry.tum`.
    pub fn odometry_tum(&self) -> Vec<TumPose> {
        to_tum(&self.odometry_trajectory())
    }

    /// The graph as g2o text (vertex ids are frame indices; see [`Self::stamps`]).
    pub fn to_g2o(&self) -> String {
        format_g2o(&self.graph)
    }

    /// Write the graph as a g2o file.
    pub fn write_g2o(&self, path: &Path) -> Result<(), OptimiserError> {
        write_g2o(path, &self.graph)
    }

    /// The stamp of each vertex, by vertex id.
    pub fn stamps(&self) -> &[u64] {
        &self.stamps
    }
}

fn to_tum(poses: &[PoseStamped]) -> Vec<TumPose> {
    poses
        .iter()
        .map(|p| TumPose {
            stamp_ns: p.stamp_ns,
            x: p.x_m,
            y: p.y_m,
            z: 0.0,
            yaw: p.yaw_rad,
        })
        .collect()
}
