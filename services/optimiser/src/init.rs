//! Initial guesses for a pose graph whose vertices are missing or poor.
//!
//! - [`spanning_tree`]: breadth-first over the edges from the vertices already placed,
//!   composing measurements (what g2o's `-guess` does); exact on a tree, and the odometry chain
//!   when the odometry edges come first.
//! - [`chordal`]: Carlone et al., "Initialization techniques for 3D SLAM: a survey on rotation
//!   estimation and its use in pose graph optimization" (ICRA 2015), in 2D: the rotations from
//!   the linear least-squares problem Σ ω ‖R_j − R_i R_ij‖²_F over unconstrained 2x2 matrices
//!   [c −s; s c] (the chordal relaxation), projected back onto SO(2); then the positions, which
//!   are linear once the rotations are fixed. It uses every edge at once, so a loop closure
//!   corrects the odometry's heading drift before the non-linear solver starts, where a
//!   spanning tree inherits all of it.
//!
//! The anchors are the vertices the solver holds: the fixed ones (or the first when none is),
//! and any not connected to them.

use std::collections::VecDeque;

use egoradar_types::frames::Se2;
use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use serde::{Deserialize, Serialize};

use crate::graph::PoseGraph;
use crate::solver::held_vertices;
use crate::OptimiserError;

/// How `egoradar posegraph optimize` builds its initial guess.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitMethod {
    /// The poses of the file; vertices without a vertex line by spanning tree.
    None,
    /// Every vertex by spanning tree from the anchors.
    SpanningTree,
    /// Every vertex by chordal relaxation (rotations, then positions).
    #[default]
    Chordal,
}

impl InitMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            InitMethod::None => "none",
            InitMethod::SpanningTree => "spanning-tree",
            InitMethod::Chordal => "chordal",
        }
    }
}

impl std::str::FromStr for InitMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(InitMethod::None),
            "spanning-tree" => Ok(InitMethod::SpanningTree),
            "chordal" => Ok(InitMethod::Chordal),
            other => Err(format!(
                "unknown initialisation `{other}` (none, spanning-tree, chordal)"
            )),
        }
    }
}

/// Adjacency lists: per vertex, (edge index, neighbour).
fn adjacency(graph: &PoseGraph) -> Vec<Vec<(usize, usize)>> {
    let mut adj = vec![Vec::new(); graph.vertices.len()];
    for (k, e) in graph.edges.iter().enumerate() {
        adj[e.from].push((k, e.to));
        adj[e.to].push((k, e.from));
    }
    adj
}

/// Place every vertex with `unknown[i]` by composing edge measurements breadth-first from the
/// others (each placed vertex takes the pose its first-reached edge implies). Returns how many
/// were placed; unknown vertices no edge path reaches keep their pose.
pub fn spanning_tree_from(graph: &mut PoseGraph, unknown: &[bool]) -> usize {
    let adj = adjacency(graph);
    let mut placed: Vec<bool> = unknown.iter().map(|u| !u).collect();
    let mut queue: VecDeque<usize> = (0..placed.len()).filter(|&i| placed[i]).collect();
    let mut count = 0;
    while let Some(v) = queue.pop_front() {
        let pv = graph.vertices[v].pose;
        for &(k, u) in &adj[v] {
            if placed[u] {
                continue;
            }
            let e = &graph.edges[k];
            // The measurement is X_from⁻¹ X_to.
            graph.vertices[u].pose = if e.from == v {
                pv.compose(&e.measurement)
            } else {
                pv.compose(&e.measurement.inverse())
            };
            placed[u] = true;
            count += 1;
            queue.push_back(u);
        }
    }
    count
}

/// Re-initialise every vertex but the anchors by spanning tree.
pub fn spanning_tree(graph: &mut PoseGraph) -> usize {
    let mut warnings = Vec::new();
    let held = held_vertices(graph, &mut warnings);
    let unknown: Vec<bool> = held.iter().map(|h| !h).collect();
    spanning_tree_from(graph, &unknown)
}

/// Solve the symmetric positive definite system given by its (summed) triplets.
fn solve_spd(
    n: usize,
    triplets: &[Triplet<usize, usize, f64>],
    rhs: &[f64],
    what: &str,
) -> Result<Vec<f64>, OptimiserError> {
    let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, triplets)
        .map_err(|e| OptimiserError::Solver(format!("{what}: {e:?}")))?;
    let llt = a
        .sp_cholesky(Side::Lower)
        .map_err(|e| OptimiserError::Solver(format!("{what}: not positive definite ({e:?})")))?;
    let mut x = Mat::<f64>::from_fn(n, 1, |i, _| rhs[i]);
    llt.solve_in_place(x.as_mut());
    let out: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
    if out.iter().all(|v| v.is_finite()) {
        Ok(out)
    } else {
        Err(OptimiserError::Solver(format!(
            "{what}: non-finite solution"
        )))
    }
}

/// Add the 2x2 block `m` (row-major) at block (bi, bj), lower triangle only.
fn push_block(t: &mut Vec<Triplet<usize, usize, f64>>, bi: usize, bj: usize, m: [[f64; 2]; 2]) {
    for (r, row) in m.iter().enumerate() {
        for (c, &v) in row.iter().enumerate() {
            let (i, j) = (2 * bi + r, 2 * bj + c);
            if i >= j && v != 0.0 {
                t.push(Triplet::new(i, j, v));
            }
        }
    }
}

/// Chordal initialisation of every vertex but the anchors (see the module's notes). Edges
/// without rotation information (Ω_θθ = 0) do not constrain the rotations; without position
/// information they do not constrain the positions. Fails, leaving the graph as it was, when
/// either linear system is singular (parts of the graph constrained by no such edge).
pub fn chordal(graph: &mut PoseGraph) -> Result<(), OptimiserError> {
    let mut warnings = Vec::new();
    let held = held_vertices(graph, &mut warnings);
    let mut block = vec![usize::MAX; held.len()];
    let mut nb = 0;
    for (i, &h) in held.iter().enumerate() {
        if !h {
            block[i] = nb;
            nb += 1;
        }
    }
    if nb == 0 {
        return Ok(());
    }
    let n = 2 * nb;
    // Rotations: unknown r = (cos θ, sin θ) per vertex, residual r_j − M(θ_ij) r_i.
    let mut t = Vec::with_capacity(8 * graph.edges.len());
    let mut rhs = vec![0.0; n];
    for e in &graph.edges {
        let w = e.information[2][2];
        if w <= 0.0 {
            continue;
        }
        let (s, c) = e.measurement.yaw.sin_cos();
        let m = [[c, -s], [s, c]];
        let (pi, pj) = (graph.vertices[e.from].pose, graph.vertices[e.to].pose);
        match (held[e.from], held[e.to]) {
            (false, false) => {
                let (bi, bj) = (block[e.from], block[e.to]);
                push_block(&mut t, bi, bi, [[w, 0.0], [0.0, w]]);
                push_block(&mut t, bj, bj, [[w, 0.0], [0.0, w]]);
                // H_ij = J_iᵀ J_j = −Mᵀ, H_ji = −M.
                push_block(&mut t, bi, bj, [[-w * c, -w * s], [w * s, -w * c]]);
                push_block(&mut t, bj, bi, [[-w * c, w * s], [-w * s, -w * c]]);
            }
            (true, false) => {
                let bj = block[e.to];
                push_block(&mut t, bj, bj, [[w, 0.0], [0.0, w]]);
                let (si, ci) = pi.yaw.sin_cos();
                rhs[2 * bj] += w * (m[0][0] * ci + m[0][1] * si);
                rhs[2 * bj + 1] += w * (m[1][0] * ci + m[1][1] * si);
            }
            (false, true) => {
                let bi = block[e.from];
                push_block(&mut t, bi, bi, [[w, 0.0], [0.0, w]]);
                let (sj, cj) = pj.yaw.sin_cos();
                rhs[2 * bi] += w * (m[0][0] * cj + m[1][0] * sj);
                rhs[2 * bi + 1] += w * (m[0][1] * cj + m[1][1] * sj);
            }
            (true, true) => {}
        }
    }
    let r = solve_spd(n, &t, &rhs, "chordal rotations")?;
    let yaw: Vec<f64> = (0..graph.vertices.len())
        .map(|i| {
            if held[i] {
                graph.vertices[i].pose.yaw
            } else {
                let b = block[i];
                r[2 * b + 1].atan2(r[2 * b])
            }
        })
        .collect();
    // Positions with the rotations fixed: u = t_j − t_i − R_i t_ij, weighted by the position
    // information turned into the world frame, W = R Ω_xy Rᵀ with R = R_i R_ij.
    t.clear();
    rhs.fill(0.0);
    for e in &graph.edges {
        let o = &e.information;
        let (s, c) = (yaw[e.from] + e.measurement.yaw).sin_cos();
        // W = R Ω Rᵀ for R = [c −s; s c].
        let (a, bxy, d) = (o[0][0], o[0][1], o[1][1]);
        let w00 = c * c * a - 2.0 * c * s * bxy + s * s * d;
        let w01 = c * s * (a - d) + (c * c - s * s) * bxy;
        let w11 = s * s * a + 2.0 * c * s * bxy + c * c * d;
        let wm = [[w00, w01], [w01, w11]];
        let (si, ci) = yaw[e.from].sin_cos();
        let (mx, my) = (e.measurement.x, e.measurement.y);
        let k = [ci * mx - si * my, si * mx + ci * my];
        let wk = [w00 * k[0] + w01 * k[1], w01 * k[0] + w11 * k[1]];
        let (pi, pj) = (graph.vertices[e.from].pose, graph.vertices[e.to].pose);
        match (held[e.from], held[e.to]) {
            (false, false) => {
                let (bi, bj) = (block[e.from], block[e.to]);
                push_block(&mut t, bi, bi, wm);
                push_block(&mut t, bj, bj, wm);
                let neg = [[-w00, -w01], [-w01, -w11]];
                push_block(&mut t, bi, bj, neg);
                push_block(&mut t, bj, bi, neg);
                rhs[2 * bj] += wk[0];
                rhs[2 * bj + 1] += wk[1];
                rhs[2 * bi] -= wk[0];
                rhs[2 * bi + 1] -= wk[1];
            }
            (true, false) => {
                // W (t_j − t_i − k) = 0 for t_j.
                let bj = block[e.to];
                push_block(&mut t, bj, bj, wm);
                rhs[2 * bj] += wk[0] + w00 * pi.x + w01 * pi.y;
                rhs[2 * bj + 1] += wk[1] + w01 * pi.x + w11 * pi.y;
            }
            (false, true) => {
                let bi = block[e.from];
                push_block(&mut t, bi, bi, wm);
                rhs[2 * bi] += -wk[0] + w00 * pj.x + w01 * pj.y;
                rhs[2 * bi + 1] += -wk[1] + w01 * pj.x + w11 * pj.y;
            }
            (true, true) => {}
        }
    }
    let p = solve_spd(n, &t, &rhs, "chordal positions")?;
    for (i, v) in graph.vertices.iter_mut().enumerate() {
        if !held[i] {
            let b = block[i];
            v.pose = Se2::new(p[2 * b], p[2 * b + 1], yaw[i]);
        }
    }
    Ok(())
}

/// What [`initialise`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitReport {
    /// The method asked for.
    pub method: InitMethod,
    /// The method that produced the guess (spanning tree when chordal failed).
    pub used: InitMethod,
    /// Vertices that had no vertex line.
    pub missing_vertices: usize,
    /// χ² of the file's poses, and of the initial guess handed to the solver.
    pub input_chi2: f64,
    pub chi2: f64,
    pub elapsed_s: f64,
    pub warnings: Vec<String>,
}

/// Build the initial guess by `method`; `missing` lists the vertices that had no vertex line
/// (placed by spanning tree even under [`InitMethod::None`]). A chordal initialisation that
/// fails (singular rotation or position system) falls back to the spanning tree, with a
/// warning.
pub fn initialise(graph: &mut PoseGraph, method: InitMethod, missing: &[usize]) -> InitReport {
    let start = std::time::Instant::now();
    let input_chi2 = graph.chi2();
    let mut warnings = Vec::new();
    let mut used = method;
    match method {
        InitMethod::None => {
            if !missing.is_empty() {
                let mut unknown = vec![false; graph.vertices.len()];
                for &i in missing {
                    unknown[i] = true;
                }
                // The anchors stay where they are (at the origin when they were missing too,
                // as for the gauge of an edge-only file), so the tree has a root.
                for (u, h) in unknown
                    .iter_mut()
                    .zip(held_vertices(graph, &mut Vec::new()))
                {
                    *u &= !h;
                }
                spanning_tree_from(graph, &unknown);
                used = InitMethod::SpanningTree;
            }
        }
        InitMethod::SpanningTree => {
            spanning_tree(graph);
        }
        InitMethod::Chordal => {
            if let Err(e) = chordal(graph) {
                let w = format!("chordal initialisation failed ({e}); spanning tree instead");
                tracing::warn!("{w}");
                warnings.push(w);
                spanning_tree(graph);
                used = InitMethod::SpanningTree;
            }
        }
    }
    InitReport {
        method,
        used,
        missing_vertices: missing.len(),
        input_chi2,
        chi2: graph.chi2(),
        elapsed_s: start.elapsed().as_secs_f64(),
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::IDENTITY3;
    use egoradar_types::frames::wrap_angle;

    /// A closed loop of `n` poses on a circle of radius 5 (heading along the tangent), with
    /// exact odometry and one exact loop closure; every vertex starts at the origin.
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
        for i in 0..n {
            g.add_vertex(i as i64, Se2::IDENTITY).unwrap();
        }
        g.vertices[0].pose = truth[0];
        g.fix(0).unwrap();
        for i in 0..n {
            let j = (i + 1) % n;
            g.add_edge(i, j, truth[i].between(&truth[j]), IDENTITY3)
                .unwrap();
        }
        (g, truth)
    }

    fn max_pose_error(g: &PoseGraph, truth: &[Se2]) -> (f64, f64) {
        g.vertices
            .iter()
            .zip(truth)
            .fold((0.0, 0.0), |(p, a), (v, t)| {
                (
                    f64::max(p, (v.pose.x - t.x).hypot(v.pose.y - t.y)),
                    f64::max(a, wrap_angle(v.pose.yaw - t.yaw).abs()),
                )
            })
    }

    #[test]
    fn spanning_tree_reproduces_exact_measurements() {
        let (mut g, truth) = circle(12);
        assert_eq!(spanning_tree(&mut g), 11);
        let (dp, da) = max_pose_error(&g, &truth);
        assert!(dp < 1e-9 && da < 1e-9, "{dp} {da}");
        assert!(g.chi2() < 1e-15);
    }

    #[test]
    fn spanning_tree_walks_edges_against_their_direction() {
        // Edges written from the later vertex to the earlier one.
        let mut g = PoseGraph::new();
        for i in 0..3 {
            g.add_vertex(i, Se2::IDENTITY).unwrap();
        }
        g.fix(0).unwrap();
        let z = Se2::new(1.0, 0.5, 0.3);
        g.add_edge(1, 0, z.inverse(), IDENTITY3).unwrap();
        g.add_edge(2, 1, z.inverse(), IDENTITY3).unwrap();
        spanning_tree(&mut g);
        let want = z.compose(&z);
        let p = g.vertices[2].pose;
        assert!((p.x - want.x).abs() < 1e-12 && (p.y - want.y).abs() < 1e-12);
        assert!((p.yaw - want.yaw).abs() < 1e-12);
    }

    #[test]
    fn only_unknown_vertices_are_placed() {
        let (mut g, truth) = circle(6);
        // Vertex 2 known (and deliberately off the truth), the rest unknown but 0.
        g.vertices[2].pose = Se2::new(9.0, 9.0, 0.0);
        let unknown = [false, true, false, true, true, true];
        assert_eq!(spanning_tree_from(&mut g, &unknown), 4);
        assert_eq!(g.vertices[2].pose, Se2::new(9.0, 9.0, 0.0));
        // Vertex 1 is reached from 0 first (breadth-first from both), so it is exact.
        let (t1, p1) = (truth[1], g.vertices[1].pose);
        assert!((t1.x - p1.x).abs() < 1e-9 && (t1.y - p1.y).abs() < 1e-9);
    }

    #[test]
    fn chordal_recovers_an_exact_loop_from_nothing() {
        let (mut g, truth) = circle(40);
        chordal(&mut g).unwrap();
        let (dp, da) = max_pose_error(&g, &truth);
        assert!(dp < 1e-9 && da < 1e-9, "{dp} {da}");
    }

    /// Heading drift on the odometry: a spanning tree carries all of it to the far side of the
    /// loop; the chordal relaxation spreads it over the loop, using the closure.
    #[test]
    fn chordal_spreads_heading_drift_that_a_spanning_tree_accumulates() {
        let (mut g, truth) = circle(40);
        for e in g.edges.iter_mut().take(39) {
            e.measurement = Se2::new(e.measurement.x, e.measurement.y, e.measurement.yaw + 0.01);
        }
        let mut tree = g.clone();
        spanning_tree(&mut tree);
        chordal(&mut g).unwrap();
        let (tree_p, tree_a) = max_pose_error(&tree, &truth);
        let (ch_p, ch_a) = max_pose_error(&g, &truth);
        // The tree goes both ways round from vertex 0, so its worst heading is half the drift.
        assert!(
            ch_a < 0.05 && tree_a > 0.15,
            "heading: chordal {ch_a}, tree {tree_a}"
        );
        assert!(
            ch_p < 0.5 * tree_p,
            "position: chordal {ch_p}, tree {tree_p}"
        );
        assert!(
            g.chi2() < 0.2 * tree.chi2(),
            "{} vs {}",
            g.chi2(),
            tree.chi2()
        );
    }

    #[test]
    fn chordal_uses_full_information_matrices() {
        // Anisotropic position information, rotated: the exact answer still comes out.
        let (mut g, truth) = circle(10);
        let info = [[50.0, 20.0, 0.0], [20.0, 10.0, 0.0], [0.0, 0.0, 3.0]];
        for e in &mut g.edges {
            e.information = info;
        }
        chordal(&mut g).unwrap();
        let (dp, da) = max_pose_error(&g, &truth);
        assert!(dp < 1e-8 && da < 1e-8, "{dp} {da}");
    }

    #[test]
    fn chordal_fails_without_rotation_information_and_initialise_falls_back() {
        let (mut g, _) = circle(5);
        for e in &mut g.edges {
            e.information[2][2] = 0.0;
        }
        let before = g.clone();
        assert!(chordal(&mut g).is_err());
        assert_eq!(
            g, before,
            "a failed chordal initialisation leaves the graph"
        );
        let r = initialise(&mut g, InitMethod::Chordal, &[]);
        assert_eq!(r.used, InitMethod::SpanningTree);
        assert_eq!(r.warnings.len(), 1);
        assert!(r.chi2 < 1e-15);
    }

    #[test]
    fn methods_parse_from_their_names() {
        for m in [
            InitMethod::None,
            InitMethod::SpanningTree,
            InitMethod::Chordal,
        ] {
            assert_eq!(m.as_str().parse::<InitMethod>(), Ok(m));
        }
        assert!("tree".parse::<InitMethod>().is_err());
    }
}
