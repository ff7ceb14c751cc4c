//! Gauss–Newton and Levenberg–Marquardt on the sparse normal equations of an SE(2) pose graph,
//! with a robust kernel. The Hessian's sparsity pattern depends only on which vertices share
//! edges, so it is built once per solve and its symbolic Cholesky factorisation (fill-reducing
//! AMD ordering, elimination tree, supernodes) is reused by every iteration.

// 3x3 matrix arithmetic reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

use std::time::Instant;

use egoradar_types::frames::Se2;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side, Spec};
use serde::{Deserialize, Serialize};

use crate::graph::{edge_error, edge_error_jacobians, quad, Mat3, PoseGraph};
use crate::OptimiserError;

/// The non-linear least-squares method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    GaussNewton,
    LevenbergMarquardt,
}

/// The robust kernel applied to each edge's χ²_e = eᵀΩe, with g2o's conventions for the width.
///
/// The default is Dynamic Covariance Scaling (Agarwal et al., ICRA 2013), made for exactly this
/// problem: it leaves an edge with χ²_e ≤ Φ untouched (inliers keep their full weight, so a
/// correct graph converges as without a kernel), and scales the information of an edge with a
/// larger error by s² = (2Φ/(Φ+χ²_e))², which tends to zero, so a false loop is switched off
/// instead of pulling with a bounded-but-constant force as under Huber. Cauchy also
/// redescends but down-weights every edge a little, which biases good loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobustKernel {
    /// Plain least squares.
    None,
    /// Quadratic for √χ² ≤ δ, linear beyond.
    Huber,
    /// δ² log(1 + χ²/δ²).
    Cauchy,
    /// Dynamic Covariance Scaling with Φ = width.
    Dcs,
}

impl RobustKernel {
    /// (ρ(χ²), ρ'(χ²)): the robust cost of one edge and the weight of its information.
    #[inline]
    pub fn robustify(self, e2: f64, width: f64) -> (f64, f64) {
        match self {
            RobustKernel::None => (e2, 1.0),
            RobustKernel::Huber => {
                let d2 = width * width;
                if e2 <= d2 {
                    (e2, 1.0)
                } else {
                    let s = e2.sqrt();
                    (2.0 * s * width - d2, width / s)
                }
            }
            RobustKernel::Cauchy => {
                let d2 = width * width;
                let a = 1.0 + e2 / d2;
                (d2 * a.ln(), 1.0 / a)
            }
            RobustKernel::Dcs => {
                if e2 <= width {
                    (e2, 1.0)
                } else {
                    let s = 2.0 * width / (width + e2);
                    // The cost whose derivative is the DCS weight s²: 3Φ − 4Φ²/(Φ+χ²), bounded
                    // by 3Φ. (g2o reports s²χ², which falls as the error grows and would
                    // mislead LM's gain ratio.)
                    (3.0 * width - 4.0 * width * width / (width + e2), s * s)
                }
            }
        }
    }
}

/// Options of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SolverOptions {
    pub algorithm: Algorithm,
    pub kernel: RobustKernel,
    /// Φ for DCS; δ for Huber and Cauchy (compared with √χ²_e), as g2o's `-robustKernelWidth`.
    pub kernel_width: f64,
    pub max_iterations: usize,
    /// Converged when an accepted step lowers the robust cost by less than this fraction.
    pub relative_tolerance: f64,
    /// Converged when the largest update component is below this (m or rad).
    pub step_tolerance: f64,
    /// LM's initial damping is this times the largest diagonal entry of H (Nielsen's τ).
    pub lm_tau: f64,
    /// Threads for the factorisation: 1 sequential, 0 all of rayon's.
    pub threads: usize,
    /// Graduated kernel for DCS and Cauchy: start the width at the edge χ² below which
    /// `kernel_annealing_quantile` of the edges lie (when that is larger), then halve it each
    /// iteration, or drop it to the median edge χ², down to `kernel_width`. Far from the
    /// solution (odometry drift of metres) a redescending kernel sees every loop as an
    /// outlier and closes them only slowly, if at all; a false loop is still a minority that
    /// stands out once the true loops have pulled the graph together.
    pub kernel_annealing: bool,
    /// Gauss–Newton hands over to Levenberg–Marquardt (for the rest of the solve) when the
    /// Hessian is not positive definite or no step along its direction lowers the cost,
    /// instead of failing or stopping.
    pub fallback_to_lm: bool,
    /// In (0, 1]; the median by default. On the benchmark graph (as many loop edges as
    /// odometry edges, so the median edge is an agreeing odometry edge and DCS starts at Φ)
    /// 0.75 lets Gauss–Newton converge in 12 iterations instead of 14, to the same minimum,
    /// but Levenberg–Marquardt's damped first step leaves the graph apart when the width
    /// drops to the median, and it settles with true loops switched off (position RMSE
    /// 10 m against 0.11 m). So the default stays at the median.
    pub kernel_annealing_quantile: f64,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            algorithm: Algorithm::LevenbergMarquardt,
            kernel: RobustKernel::Dcs,
            // χ² of a 3-DoF inlier is below 11.3 with 99 % probability.
            kernel_width: 10.0,
            max_iterations: 100,
            // Not looser: under DCS the cost can creep for a few iterations while loops switch
            // back in (at 1e-5 LM stops on such a plateau in the 1500-pose test graph).
            relative_tolerance: 1e-6,
            step_tolerance: 1e-10,
            lm_tau: 1e-5,
            threads: 1,
            kernel_annealing: true,
            kernel_annealing_quantile: 0.5,
            fallback_to_lm: true,
        }
    }
}

/// The outcome of a solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    /// Σ eᵀΩe before and after (g2o's χ², without the kernel).
    pub initial_chi2: f64,
    pub final_chi2: f64,
    /// Σ ρ(eᵀΩe), what the solver minimises.
    pub initial_robust_cost: f64,
    pub final_robust_cost: f64,
    /// Outer iterations (one linearisation each; rejected LM trials are not counted).
    pub iterations: usize,
    /// Numeric Cholesky factorisations, the dominant cost (LM refactors after each rejected
    /// damping).
    pub factorisations: usize,
    pub converged: bool,
    pub algorithm: Algorithm,
    pub kernel: RobustKernel,
    pub vertices: usize,
    pub edges: usize,
    /// Vertices held constant: fixed ones and those not connected to a fixed one.
    pub held_vertices: usize,
    pub elapsed_s: f64,
    /// Things the caller should know (gauge chosen, unconnected vertices held).
    pub warnings: Vec<String>,
}

/// Where each vertex lives in the reduced system, and the upper-triangular CSC pattern of H.
struct Structure {
    /// Block index of each vertex, or `None` when it is held.
    block: Vec<Option<usize>>,
    nb: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// For block column `bj`: the block rows `bi < bj` present in it, sorted.
    above: Vec<Vec<usize>>,
    /// Per edge: the position of its off-diagonal block in its column, if both ends are free.
    off_pos: Vec<Option<usize>>,
}

impl Structure {
    fn build(graph: &PoseGraph, held: &[bool]) -> Self {
        let mut block = vec![None; graph.vertices.len()];
        let mut nb = 0;
        for (i, h) in held.iter().enumerate() {
            if !h {
                block[i] = Some(nb);
                nb += 1;
            }
        }
        let mut above: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for e in &graph.edges {
            if let (Some(a), Some(b)) = (block[e.from], block[e.to]) {
                above[a.max(b)].push(a.min(b));
            }
        }
        for v in &mut above {
            v.sort_unstable();
            v.dedup();
        }
        let mut col_ptr = Vec::with_capacity(3 * nb + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (bj, rows) in above.iter().enumerate() {
            for k in 0..3 {
                for &bi in rows {
                    row_idx.extend_from_slice(&[3 * bi, 3 * bi + 1, 3 * bi + 2]);
                }
                row_idx.extend((0..=k).map(|r| 3 * bj + r));
                col_ptr.push(row_idx.len());
            }
        }
        let off_pos = graph
            .edges
            .iter()
            .map(|e| match (block[e.from], block[e.to]) {
                (Some(a), Some(b)) => above[a.max(b)].binary_search(&a.min(b)).ok(),
                _ => None,
            })
            .collect();
        Self {
            block,
            nb,
            col_ptr,
            row_idx,
            above,
            off_pos,
        }
    }

    fn n(&self) -> usize {
        3 * self.nb
    }

    /// Add `m` to the block (row block `bi`, column block `bj`), `bi < bj`, at `pos`.
    #[inline]
    fn add_off(&self, values: &mut [f64], bj: usize, pos: usize, m: &Mat3) {
        for (k, c) in (3 * bj..3 * bj + 3).enumerate() {
            let base = self.col_ptr[c] + 3 * pos;
            for r in 0..3 {
                values[base + r] += m[r][k];
            }
        }
    }

    /// Add the upper triangle of `m` to the diagonal block `bj`.
    #[inline]
    fn add_diag(&self, values: &mut [f64], bj: usize, m: &Mat3) {
        let pos = self.above[bj].len();
        for (k, c) in (3 * bj..3 * bj + 3).enumerate() {
            let base = self.col_ptr[c] + 3 * pos;
            for r in 0..=k {
                values[base + r] += m[r][k];
            }
        }
    }

    /// Value index of the diagonal entry of scalar column `c` (the last entry of the column).
    #[inline]
    fn diag_index(&self, c: usize) -> usize {
        self.col_ptr[c + 1] - 1
    }
}

/// Aᵀ M B for 3x3 matrices.
#[inline]
fn at_m_b(a: &Mat3, m: &Mat3, b: &Mat3) -> Mat3 {
    let mut mb = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            mb[i][j] = m[i][0] * b[0][j] + m[i][1] * b[1][j] + m[i][2] * b[2][j];
        }
    }
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[0][i] * mb[0][j] + a[1][i] * mb[1][j] + a[2][i] * mb[2][j];
        }
    }
    out
}

#[inline]
fn at_v(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[1][0] * v[1] + a[2][0] * v[2],
        a[0][1] * v[0] + a[1][1] * v[1] + a[2][1] * v[2],
        a[0][2] * v[0] + a[1][2] * v[1] + a[2][2] * v[2],
    ]
}

#[inline]
fn mv(m: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn scale3(m: &Mat3, w: f64) -> Mat3 {
    let mut o = *m;
    for row in &mut o {
        for v in row {
            *v *= w;
        }
    }
    o
}

/// (raw χ², robust cost) of the graph at `poses`.
fn costs(graph: &PoseGraph, poses: &[Se2], opts: &SolverOptions, width: f64) -> (f64, f64) {
    let mut chi2 = 0.0;
    let mut robust = 0.0;
    for e in &graph.edges {
        let r = edge_error(&poses[e.from], &poses[e.to], &e.measurement);
        let e2 = quad(&e.information, &r);
        chi2 += e2;
        robust += opts.kernel.robustify(e2, width).0;
    }
    (chi2, robust)
}

/// The `q` quantile over edges of χ²_e (0 without edges); `q` in [0, 1].
fn quantile_chi2(graph: &PoseGraph, poses: &[Se2], q: f64) -> f64 {
    let mut e2: Vec<f64> = graph
        .edges
        .iter()
        .map(|e| {
            quad(
                &e.information,
                &edge_error(&poses[e.from], &poses[e.to], &e.measurement),
            )
        })
        .collect();
    if e2.is_empty() {
        return 0.0;
    }
    let k = ((e2.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    *e2.select_nth_unstable_by(k, f64::total_cmp).1
}

/// Fill H (upper CSC values) and b = Σ Jᵀ w Ω e at `poses`.
fn linearise(
    graph: &PoseGraph,
    st: &Structure,
    poses: &[Se2],
    opts: &SolverOptions,
    width: f64,
    values: &mut [f64],
    b: &mut [f64],
) {
    values.fill(0.0);
    b.fill(0.0);
    for (k, e) in graph.edges.iter().enumerate() {
        let (bi, bj) = (st.block[e.from], st.block[e.to]);
        if bi.is_none() && bj.is_none() {
            continue;
        }
        let (r, ja, jb) = edge_error_jacobians(&poses[e.from], &poses[e.to], &e.measurement);
        let e2 = quad(&e.information, &r);
        let (_, w) = opts.kernel.robustify(e2, width);
        let om = scale3(&e.information, w);
        let om_e = mv(&om, &r);
        if let Some(bi) = bi {
            st.add_diag(values, bi, &at_m_b(&ja, &om, &ja));
            let g = at_v(&ja, &om_e);
            for t in 0..3 {
                b[3 * bi + t] += g[t];
            }
        }
        if let Some(bj) = bj {
            st.add_diag(values, bj, &at_m_b(&jb, &om, &jb));
            let g = at_v(&jb, &om_e);
            for t in 0..3 {
                b[3 * bj + t] += g[t];
            }
        }
        if let (Some(bi), Some(bj), Some(pos)) = (bi, bj, st.off_pos[k]) {
            if bi < bj {
                st.add_off(values, bj, pos, &at_m_b(&ja, &om, &jb));
            } else {
                st.add_off(values, bi, pos, &at_m_b(&jb, &om, &ja));
            }
        }
    }
}

/// A fill-reducing ordering of the 3x3 blocks (AMD on the vertex graph, a ninth of the
/// scalar pattern), expanded to scalars: it keeps each pose's three unknowns together, which
/// the supernodal factorisation likes, and is cheaper to compute than scalar AMD.
fn block_amd(st: &Structure) -> Result<(Vec<usize>, Vec<usize>), OptimiserError> {
    use faer::sparse::linalg::amd;
    let nb = st.nb;
    let mut col_ptr = Vec::with_capacity(nb + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for (bj, rows) in st.above.iter().enumerate() {
        row_idx.extend_from_slice(rows);
        row_idx.push(bj);
        col_ptr.push(row_idx.len());
    }
    let sym = SymbolicSparseColMatRef::new_checked(nb, nb, &col_ptr, None, &row_idx);
    let mut fwd_b = vec![0usize; nb];
    let mut inv_b = vec![0usize; nb];
    let mut mem = MemBuffer::try_new(amd::order_scratch::<usize>(nb, row_idx.len()))
        .map_err(|e| OptimiserError::Solver(format!("ordering workspace: {e:?}")))?;
    amd::order(
        &mut fwd_b,
        &mut inv_b,
        sym,
        amd::Control::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| OptimiserError::Solver(format!("ordering: {e:?}")))?;
    let expand = |p: &[usize]| -> Vec<usize> {
        p.iter()
            .flat_map(|&b| [3 * b, 3 * b + 1, 3 * b + 2])
            .collect()
    };
    Ok((expand(&fwd_b), expand(&inv_b)))
}

/// The linear solver: the symbolic factorisation made once, numeric ones per iteration.
struct Cholesky {
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    mem: MemBuffer,
    par: Par,
}

impl Cholesky {
    fn new(st: &Structure, par: Par) -> Result<Self, OptimiserError> {
        let n = st.n();
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &st.col_ptr, None, &st.row_idx);
        let (fwd, inv) = block_amd(st)?;
        let perm = faer::perm::PermRef::new_checked(&fwd, &inv, n);
        let symbolic = factorize_symbolic_cholesky(
            sym,
            Side::Upper,
            SymmetricOrdering::Custom(perm),
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| OptimiserError::Solver(format!("symbolic factorisation: {e:?}")))?;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Spec::default()),
            symbolic.solve_in_place_scratch::<f64>(1, par),
        ]);
        let mem = MemBuffer::try_new(req)
            .map_err(|e| OptimiserError::Solver(format!("solver workspace: {e:?}")))?;
        Ok(Self {
            l_values: vec![0.0; symbolic.len_val()],
            symbolic,
            mem,
            par,
        })
    }

    /// Solve H x = rhs in place; `false` when H is not numerically positive definite.
    fn solve(&mut self, st: &Structure, values: &[f64], rhs: &mut [f64]) -> bool {
        let n = st.n();
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &st.col_ptr, None, &st.row_idx);
        let a = SparseColMatRef::new(sym, values);
        let llt = match self.symbolic.factorize_numeric_llt(
            &mut self.l_values,
            a,
            Side::Upper,
            LltRegularization::default(),
            self.par,
            MemStack::new(&mut self.mem),
            Spec::default(),
        ) {
            Ok(l) => l,
            Err(_) => return false,
        };
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            self.par,
            MemStack::new(&mut self.mem),
        );
        rhs.iter().all(|v| v.is_finite())
    }
}

/// Which vertices the solver holds: the fixed ones, and any not connected to a fixed one
/// through edges (their position is undetermined, which would make H singular). Without any
/// fixed vertex the first one becomes the gauge.
fn held_vertices(graph: &PoseGraph, warnings: &mut Vec<String>) -> Vec<bool> {
    let n = graph.vertices.len();
    let mut held: Vec<bool> = graph.vertices.iter().map(|v| v.fixed).collect();
    if n == 0 {
        return held;
    }
    if !held.iter().any(|&h| h) {
        held[0] = true;
        warnings.push(format!(
            "no fixed vertex: vertex {} holds the gauge",
            graph.vertices[0].id
        ));
    }
    let mut adj_start = vec![0usize; n + 1];
    for e in &graph.edges {
        adj_start[e.from + 1] += 1;
        adj_start[e.to + 1] += 1;
    }
    for i in 0..n {
        adj_start[i + 1] += adj_start[i];
    }
    let mut fill = adj_start.clone();
    let mut adj = vec![0usize; adj_start[n]];
    for e in &graph.edges {
        adj[fill[e.from]] = e.to;
        fill[e.from] += 1;
        adj[fill[e.to]] = e.from;
        fill[e.to] += 1;
    }
    let mut seen = held.clone();
    let mut stack: Vec<usize> = (0..n).filter(|&i| held[i]).collect();
    while let Some(v) = stack.pop() {
        for &u in &adj[adj_start[v]..adj_start[v + 1]] {
            if !seen[u] {
                seen[u] = true;
                stack.push(u);
            }
        }
    }
    let unconnected: Vec<i64> = (0..n)
        .filter(|&i| !seen[i])
        .map(|i| graph.vertices[i].id)
        .collect();
    if !unconnected.is_empty() {
        let shown: Vec<String> = unconnected.iter().take(10).map(|i| i.to_string()).collect();
        warnings.push(format!(
            "{} vertices not connected to a fixed vertex are held in place (ids {}{})",
            unconnected.len(),
            shown.join(", "),
            if unconnected.len() > 10 { ", ..." } else { "" }
        ));
        for i in 0..n {
            if !seen[i] {
                held[i] = true;
            }
        }
    }
    held
}

fn apply(st: &Structure, poses: &[Se2], dx: &[f64], out: &mut [Se2]) {
    for (i, p) in poses.iter().enumerate() {
        out[i] = match st.block[i] {
            Some(b) => Se2::new(p.x + dx[3 * b], p.y + dx[3 * b + 1], p.yaw + dx[3 * b + 2]),
            None => *p,
        };
    }
}

/// Optimise the graph's poses in place.
pub fn optimise(
    graph: &mut PoseGraph,
    opts: &SolverOptions,
) -> Result<SolveReport, OptimiserError> {
    let start = Instant::now();
    if !(opts.kernel_width.is_finite() && opts.kernel_width > 0.0)
        && opts.kernel != RobustKernel::None
    {
        return Err(OptimiserError::Solver(format!(
            "kernel width must be positive and finite, got {}",
            opts.kernel_width
        )));
    }
    if !(opts.kernel_annealing_quantile > 0.0 && opts.kernel_annealing_quantile <= 1.0) {
        return Err(OptimiserError::Solver(format!(
            "kernel annealing quantile must be in (0, 1], got {}",
            opts.kernel_annealing_quantile
        )));
    }
    let mut warnings = Vec::new();
    let held = held_vertices(graph, &mut warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let st = Structure::build(graph, &held);
    let mut poses = graph.poses();
    let (chi0, cost0) = costs(graph, &poses, opts, opts.kernel_width);
    let mut report = SolveReport {
        initial_chi2: chi0,
        final_chi2: chi0,
        initial_robust_cost: cost0,
        final_robust_cost: cost0,
        iterations: 0,
        factorisations: 0,
        converged: false,
        algorithm: opts.algorithm,
        kernel: opts.kernel,
        vertices: graph.vertices.len(),
        edges: graph.edges.len(),
        held_vertices: held.iter().filter(|&&h| h).count(),
        elapsed_s: 0.0,
        warnings,
    };
    if !cost0.is_finite() {
        return Err(OptimiserError::Solver("initial χ² is not finite".into()));
    }
    if st.nb == 0 || graph.edges.is_empty() || cost0 == 0.0 {
        report.converged = true;
        report.elapsed_s = start.elapsed().as_secs_f64();
        return Ok(report);
    }
    let par = match opts.threads {
        1 => Par::Seq,
        t => Par::rayon(t),
    };
    let mut chol = Cholesky::new(&st, par)?;
    let n = st.n();
    let mut h = vec![0.0; st.row_idx.len()];
    let mut h_damped = vec![0.0; st.row_idx.len()];
    let mut b = vec![0.0; n];
    let mut dx = vec![0.0; n];
    let mut trial = poses.clone();
    // The annealed width, in the kernel's own units (Φ for DCS, δ for Cauchy).
    let mut width = opts.kernel_width;
    if opts.kernel_annealing && matches!(opts.kernel, RobustKernel::Dcs | RobustKernel::Cauchy) {
        let start_chi2 = quantile_chi2(graph, &poses, opts.kernel_annealing_quantile);
        width = match opts.kernel {
            RobustKernel::Dcs => width.max(start_chi2),
            _ => width.max(start_chi2.sqrt()),
        };
    }
    let mut cost = costs(graph, &poses, opts, width).1;
    let mut lambda = 0.0;
    let mut nu = 2.0;
    let mut algorithm = opts.algorithm;

    while report.iterations < opts.max_iterations {
        linearise(graph, &st, &poses, opts, width, &mut h, &mut b);
        report.iterations += 1;
        let mut accepted = None;
        match algorithm {
            Algorithm::GaussNewton => {
                for (d, g) in dx.iter_mut().zip(&b) {
                    *d = -g;
                }
                report.factorisations += 1;
                if !chol.solve(&st, &h, &mut dx) {
                    if !opts.fallback_to_lm {
                        return Err(OptimiserError::Solver(
                            "Gauss–Newton: the Hessian is not positive definite (degenerate information?); try Levenberg–Marquardt"
                                .into(),
                        ));
                    }
                    report.warnings.push(format!(
                        "Gauss–Newton: the Hessian is not positive definite at iteration {}; Levenberg–Marquardt from here",
                        report.iterations
                    ));
                    algorithm = Algorithm::LevenbergMarquardt;
                    report.iterations -= 1;
                    continue;
                }
                // Backtrack along the GN direction when the full step raises the cost (a
                // redescending kernel far from the solution): costs only, no refactorisation.
                for _ in 0..12 {
                    apply(&st, &poses, &dx, &mut trial);
                    let (_, c) = costs(graph, &trial, opts, width);
                    if c.is_finite() && c <= cost * (1.0 + 1e-12) {
                        accepted = Some(c);
                        break;
                    }
                    for d in dx.iter_mut() {
                        *d *= 0.5;
                    }
                }
                if accepted.is_none() && width <= opts.kernel_width {
                    if !opts.fallback_to_lm {
                        report.warnings.push(
                            "Gauss–Newton found no step that lowers the cost; Levenberg–Marquardt may get further"
                                .into(),
                        );
                        break;
                    }
                    report.warnings.push(format!(
                        "Gauss–Newton found no step that lowers the cost at iteration {}; Levenberg–Marquardt from here",
                        report.iterations
                    ));
                    algorithm = Algorithm::LevenbergMarquardt;
                    continue;
                }
            }
            Algorithm::LevenbergMarquardt => {
                if lambda == 0.0 {
                    let max_diag = (0..n).map(|c| h[st.diag_index(c)]).fold(0.0f64, f64::max);
                    lambda = opts.lm_tau * max_diag.max(1e-12);
                }
                // Up to 10 damping increases per linearisation, as g2o does.
                for _ in 0..10 {
                    h_damped.copy_from_slice(&h);
                    for c in 0..n {
                        h_damped[st.diag_index(c)] += lambda;
                    }
                    for (d, g) in dx.iter_mut().zip(&b) {
                        *d = -g;
                    }
                    report.factorisations += 1;
                    if !chol.solve(&st, &h_damped, &mut dx) {
                        lambda *= nu;
                        nu *= 2.0;
                        continue;
                    }
                    apply(&st, &poses, &dx, &mut trial);
                    let (_, c) = costs(graph, &trial, opts, width);
                    let predicted: f64 = dx.iter().zip(&b).map(|(d, g)| d * (lambda * d - g)).sum();
                    let rho = (cost - c) / predicted.max(f64::MIN_POSITIVE);
                    if c.is_finite() && c <= cost && rho > 0.0 {
                        lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                        nu = 2.0;
                        accepted = Some(c);
                        break;
                    }
                    lambda *= nu;
                    nu *= 2.0;
                    if !lambda.is_finite() {
                        break;
                    }
                }
            }
        }
        let annealing = width > opts.kernel_width;
        let Some(new_cost) = accepted else {
            if annealing {
                // At the minimum for this width: narrow the kernel and go on.
                width = (width * 0.5).max(opts.kernel_width);
                cost = costs(graph, &poses, opts, width).1;
                continue;
            }
            // No step lowers the cost: we are at a (local) minimum to machine precision.
            report.converged = true;
            break;
        };
        let step = dx.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        std::mem::swap(&mut poses, &mut trial);
        let decrease = cost - new_cost;
        cost = new_cost;
        if annealing {
            // Halve the width, or drop it at once to the median χ² once the graph has come
            // together (the median edge is an inlier).
            let median = quantile_chi2(graph, &poses, 0.5);
            let median = match opts.kernel {
                RobustKernel::Dcs => median,
                _ => median.sqrt(),
            };
            width = (width * 0.5).min(median).max(opts.kernel_width);
            cost = costs(graph, &poses, opts, width).1;
            continue;
        }
        if decrease <= opts.relative_tolerance * cost.max(f64::MIN_POSITIVE)
            || step < opts.step_tolerance
            || cost == 0.0
        {
            report.converged = true;
            break;
        }
    }
    for (v, p) in graph.vertices.iter_mut().zip(&poses) {
        v.pose = *p;
    }
    let (chi, c) = costs(graph, &poses, opts, opts.kernel_width);
    report.final_chi2 = chi;
    report.final_robust_cost = c;
    report.elapsed_s = start.elapsed().as_secs_f64();
    Ok(report)
}

/// One Gauss–Newton step solved with a dense Cholesky factorisation of the same H: the
/// baseline the benchmark compares the sparse solver with. Returns the update.
pub fn dense_gauss_newton_step(
    graph: &PoseGraph,
    opts: &SolverOptions,
) -> Result<Vec<f64>, OptimiserError> {
    use faer::linalg::solvers::{Llt, Solve};
    let mut warnings = Vec::new();
    let held = held_vertices(graph, &mut warnings);
    let st = Structure::build(graph, &held);
    let n = st.n();
    let mut h = vec![0.0; st.row_idx.len()];
    let mut b = vec![0.0; n];
    linearise(
        graph,
        &st,
        &graph.poses(),
        opts,
        opts.kernel_width,
        &mut h,
        &mut b,
    );
    let mut dense = faer::Mat::<f64>::zeros(n, n);
    for c in 0..n {
        for k in st.col_ptr[c]..st.col_ptr[c + 1] {
            dense[(st.row_idx[k], c)] = h[k];
        }
    }
    let llt = Llt::new(dense.as_ref(), Side::Upper)
        .map_err(|e| OptimiserError::Solver(format!("dense Cholesky: {e:?}")))?;
    let mut rhs = faer::Mat::<f64>::from_fn(n, 1, |i, _| -b[i]);
    llt.solve_in_place(rhs.as_mut());
    Ok((0..n).map(|i| rhs[(i, 0)]).collect())
}
