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

/// When the robust kernel is switched on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelStage {
    /// From the first iteration (with the graduated width of `kernel_annealing`). Suits a
    /// warm start close to the solution, as in the online optimiser.
    FromStart,
    /// Plain least squares to convergence first, then the kernel from that solution. A
    /// redescending kernel evaluated at a poor initial guess sees every loop closure as an
    /// outlier and switches it off, which freezes the guess (ring.g2o under DCS from its
    /// odometry: χ² 2.04·10⁶ where the optimum is 11.16); at the least-squares solution the
    /// true loops agree and only edges that contradict the rest stand out.
    AfterLeastSquares,
}

/// Options of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SolverOptions {
    pub algorithm: Algorithm,
    pub kernel: RobustKernel,
    /// Φ for DCS; δ for Huber and Cauchy (compared with √χ²_e), as g2o's `-robustKernelWidth`.
    pub kernel_width: f64,
    pub kernel_stage: KernelStage,
    /// Under [`KernelStage::AfterLeastSquares`], the kernel stage runs only when some edge's
    /// χ²_e at the least-squares solution exceeds this: below it an edge is a plausible
    /// inlier, and a kernel would only trade the least-squares optimum for a biased one
    /// (DCS with Φ = 10 down-weights 2 % of true 3-DoF inliers). `None`: the χ²(3) value
    /// that an inlier exceeds with probability 1 % / m in a graph of m edges (so 1 % over the
    /// whole graph; 29.4 for M3500's 5,453 edges).
    pub outlier_chi2: Option<f64>,
    /// Outer iterations (linearisations) over the whole solve, all stages together.
    pub max_iterations: usize,
    /// Converged when an undamped step lowers the cost by less than this fraction of it.
    pub relative_tolerance: f64,
    /// Converged when an undamped step is shorter than this relative to the state:
    /// ‖Δx‖ ≤ tol·(‖x‖ + tol), as Ceres' `parameter_tolerance`.
    pub step_tolerance: f64,
    /// Converged when the gradient's largest component, ‖Σ Jᵀ w Ω e‖∞, is below this.
    pub gradient_tolerance: f64,
    /// LM's initial damping λ₀, relative to the diagonal of H (the damping is λ·diag(H)).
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
            kernel_stage: KernelStage::FromStart,
            outlier_chi2: None,
            max_iterations: 100,
            // Not looser: under DCS the cost can creep for a few iterations while loops switch
            // back in (at 1e-5 LM stops on such a plateau in the 1500-pose test graph).
            relative_tolerance: 1e-6,
            step_tolerance: 1e-8,
            gradient_tolerance: 1e-10,
            lm_tau: 1e-8,
            threads: 1,
            kernel_annealing: true,
            kernel_annealing_quantile: 0.5,
            fallback_to_lm: true,
        }
    }
}

impl SolverOptions {
    /// The CLI's defaults for a graph of unknown origin (the public benchmarks, a poor or
    /// missing initial guess): LM, and DCS only after the least-squares solution.
    ///
    /// The price: a false loop whose error the least-squares solution spreads evenly over the
    /// edges of its cycle cannot be told from them there, so the kernel stage keeps it. When
    /// the initial guess is trustworthy (dead-reckoned odometry, as in the online optimiser)
    /// the kernel from the start ([`KernelStage::FromStart`], the [`Default`]) switches such
    /// a loop off.
    pub fn batch() -> Self {
        Self {
            kernel_stage: KernelStage::AfterLeastSquares,
            ..Self::default()
        }
    }
}

/// Why a solve (or one stage of it) stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Nothing to optimise: no free vertex, no edge, or a zero cost.
    NothingToDo,
    /// An undamped step lowered the cost by less than `relative_tolerance` of it (or the
    /// model predicted no more than that).
    RelativeDecrease,
    /// An undamped step shorter than `step_tolerance` relative to the state.
    SmallStep,
    /// The gradient fell below `gradient_tolerance`.
    SmallGradient,
    /// `max_iterations` reached first.
    MaxIterations,
    /// LM's damping grew past 10¹⁶·diag(H) without finding a step that lowers the cost.
    LambdaOverflow,
    /// Gauss–Newton found no step along its direction that lowers the cost (and was not
    /// allowed to hand over to LM).
    NoDescent,
}

impl StopReason {
    /// Whether this reason is a convergence criterion (the others mean "gave up").
    pub fn converged(self) -> bool {
        matches!(
            self,
            StopReason::NothingToDo
                | StopReason::RelativeDecrease
                | StopReason::SmallStep
                | StopReason::SmallGradient
        )
    }

    /// The name used in reports, as serialised.
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::NothingToDo => "nothing_to_do",
            StopReason::RelativeDecrease => "relative_decrease",
            StopReason::SmallStep => "small_step",
            StopReason::SmallGradient => "small_gradient",
            StopReason::MaxIterations => "max_iterations",
            StopReason::LambdaOverflow => "lambda_overflow",
            StopReason::NoDescent => "no_descent",
        }
    }
}

/// One stage of a solve: plain least squares, then the kernel (see [`KernelStage`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    pub kernel: RobustKernel,
    pub algorithm: Algorithm,
    pub iterations: usize,
    pub reason: StopReason,
    /// χ² (without the kernel) at the end of the stage.
    pub chi2: f64,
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
    /// Only when the last stage met a convergence criterion (see [`StopReason::converged`]).
    pub converged: bool,
    /// Why the last stage stopped.
    pub reason: StopReason,
    pub algorithm: Algorithm,
    pub kernel: RobustKernel,
    pub kernel_stage: KernelStage,
    /// Under [`KernelStage::AfterLeastSquares`]: the outlier threshold used, and how many
    /// edges exceeded it at the least-squares solution (none: the kernel stage was skipped).
    pub outlier_chi2: Option<f64>,
    pub outliers: usize,
    pub stages: Vec<StageReport>,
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
fn costs(graph: &PoseGraph, poses: &[Se2], kernel: RobustKernel, width: f64) -> (f64, f64) {
    let mut chi2 = 0.0;
    let mut robust = 0.0;
    for e in &graph.edges {
        let r = edge_error(&poses[e.from], &poses[e.to], &e.measurement);
        let e2 = quad(&e.information, &r);
        chi2 += e2;
        robust += kernel.robustify(e2, width).0;
    }
    (chi2, robust)
}

/// How many edges have χ²_e above `threshold` at `poses`.
fn count_above(graph: &PoseGraph, poses: &[Se2], threshold: f64) -> usize {
    graph
        .edges
        .iter()
        .filter(|e| {
            let r = edge_error(&poses[e.from], &poses[e.to], &e.measurement);
            quad(&e.information, &r) > threshold
        })
        .count()
}

/// erfc to a relative error below 1.2·10⁻⁷ (the Chebyshev fit of Numerical Recipes §6.2).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// P(χ²₃ > x) = erfc(√(x/2)) + √(2x/π)·e^(−x/2).
fn chi2_3dof_survival(x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    erfc((0.5 * x).sqrt()) + (2.0 * x / std::f64::consts::PI).sqrt() * (-0.5 * x).exp()
}

/// The x with P(χ²₃ > x) = p, by bisection (p in (0, 1)).
pub fn chi2_3dof_quantile(p: f64) -> f64 {
    let p = p.clamp(1e-300, 1.0);
    let (mut lo, mut hi) = (0.0f64, 1500.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_3dof_survival(mid) > p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Whether the kernel weighs every edge 1 at `poses` (each χ²_e within its quadratic part):
/// true for DCS and Huber near an inlier-only solution, never for Cauchy.
fn kernel_is_identity(graph: &PoseGraph, poses: &[Se2], kernel: RobustKernel, width: f64) -> bool {
    graph.edges.iter().all(|e| {
        let r = edge_error(&poses[e.from], &poses[e.to], &e.measurement);
        let e2 = quad(&e.information, &r);
        kernel.robustify(e2, width) == (e2, 1.0)
    })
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
    kernel: RobustKernel,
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
        let (_, w) = kernel.robustify(e2, width);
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
pub(crate) fn held_vertices(graph: &PoseGraph, warnings: &mut Vec<String>) -> Vec<bool> {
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

/// LM gives up when its damping exceeds this multiple of diag(H): the step is then 10⁻¹⁶ of
/// the Gauss–Newton step in every direction, nothing a further increase could change.
const LM_MAX_LAMBDA: f64 = 1e16;

/// Below this λ the damping is under round-off even for a pose graph's softest modes (the
/// smallest eigenvalue of a chain of N poses is about π²/N² of the diagonal), so a damped step
/// is the Gauss–Newton step. Above it, a small damped step or decrease may only mean that the
/// trust region is small: before calling that convergence the solver checks the undamped
/// model (see [`Workspace::undamped_check`]).
const LM_UNDAMPED_LAMBDA: f64 = 1e-12;

/// What the undamped model says at the current linearisation.
enum UndampedCheck {
    /// It promises nothing more: converged, for this reason.
    Converged(StopReason),
    /// Its step lowers the cost to this; the step is in `trial` and `dx`.
    Step(f64),
    /// Neither: go on damping.
    NoHelp,
}

/// Buffers of one solve, shared by its stages.
struct Workspace<'a> {
    graph: &'a PoseGraph,
    st: &'a Structure,
    chol: Cholesky,
    h: Vec<f64>,
    h_damped: Vec<f64>,
    /// LM's scaling: diag(H), clamped away from zero.
    d: Vec<f64>,
    b: Vec<f64>,
    dx: Vec<f64>,
    trial: Vec<Se2>,
}

fn norm2(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// ‖x‖ over the free vertices, the scale of [`SolverOptions::step_tolerance`].
fn state_norm(st: &Structure, poses: &[Se2]) -> f64 {
    poses
        .iter()
        .zip(&st.block)
        .filter(|(_, b)| b.is_some())
        .map(|(p, _)| p.x * p.x + p.y * p.y + p.yaw * p.yaw)
        .sum::<f64>()
        .sqrt()
}

impl Workspace<'_> {
    /// Solve the undamped system at the current linearisation (H and b at `poses`): converged
    /// when its step is small or it predicts a decrease below `relative_tolerance`; otherwise
    /// its step, when that lowers the cost.
    #[allow(clippy::too_many_arguments)]
    fn undamped_check(
        &mut self,
        poses: &[Se2],
        kernel: RobustKernel,
        width: f64,
        cost: f64,
        x_norm: f64,
        opts: &SolverOptions,
        report: &mut SolveReport,
    ) -> UndampedCheck {
        for (d, g) in self.dx.iter_mut().zip(&self.b) {
            *d = -g;
        }
        report.factorisations += 1;
        if !self.chol.solve(self.st, &self.h, &mut self.dx) {
            // H itself is singular (no information along some direction): the damped
            // criteria are all there is.
            return UndampedCheck::NoHelp;
        }
        if norm2(&self.dx) <= opts.step_tolerance * (x_norm + opts.step_tolerance) {
            return UndampedCheck::Converged(StopReason::SmallStep);
        }
        let predicted: f64 = -self.dx.iter().zip(&self.b).map(|(d, g)| d * g).sum::<f64>();
        if predicted <= opts.relative_tolerance * cost {
            return UndampedCheck::Converged(StopReason::RelativeDecrease);
        }
        apply(self.st, poses, &self.dx, &mut self.trial);
        let c = costs(self.graph, &self.trial, kernel, width).1;
        if c.is_finite() && c < cost {
            UndampedCheck::Step(c)
        } else {
            UndampedCheck::NoHelp
        }
    }

    /// Run one stage: minimise Σ ρ(χ²_e) under `kernel` from `poses` (updated in place) for
    /// at most `budget` iterations.
    fn stage(
        &mut self,
        poses: &mut Vec<Se2>,
        kernel: RobustKernel,
        anneal: bool,
        opts: &SolverOptions,
        budget: usize,
        report: &mut SolveReport,
    ) -> Result<StageReport, OptimiserError> {
        let graph = self.graph;
        let st = self.st;
        let n = st.n();
        // The annealed width, in the kernel's own units (Φ for DCS, δ for Cauchy).
        let mut width = opts.kernel_width;
        if anneal && matches!(kernel, RobustKernel::Dcs | RobustKernel::Cauchy) {
            let start_chi2 = quantile_chi2(graph, poses, opts.kernel_annealing_quantile);
            width = match kernel {
                RobustKernel::Dcs => width.max(start_chi2),
                _ => width.max(start_chi2.sqrt()),
            };
        }
        let mut cost = costs(graph, poses, kernel, width).1;
        let mut lambda = 0.0;
        let mut nu = 2.0;
        let mut algorithm = opts.algorithm;
        let mut iterations = 0;
        let mut reason = StopReason::MaxIterations;
        let mut pending_check: Option<StopReason> = None;
        'outer: while iterations < budget {
            if cost == 0.0 {
                reason = StopReason::NothingToDo;
                break;
            }
            let annealing = width > opts.kernel_width;
            linearise(graph, st, poses, kernel, width, &mut self.h, &mut self.b);
            if inf_norm(&self.b) <= opts.gradient_tolerance {
                if annealing {
                    width = (width * 0.5).max(opts.kernel_width);
                    cost = costs(graph, poses, kernel, width).1;
                    continue;
                }
                reason = StopReason::SmallGradient;
                break;
            }
            iterations += 1;
            let x_norm = state_norm(st, poses);
            let small_step =
                |dx: &[f64]| norm2(dx) <= opts.step_tolerance * (x_norm + opts.step_tolerance);
            // (new cost, whether the step was undamped: the full GN step, or LM with
            // λ ≤ LM_UNDAMPED_LAMBDA), or the reason to stop.
            let accepted: Option<(f64, bool)>;
            match algorithm {
                Algorithm::GaussNewton => {
                    for (d, g) in self.dx.iter_mut().zip(&self.b) {
                        *d = -g;
                    }
                    report.factorisations += 1;
                    if !self.chol.solve(st, &self.h, &mut self.dx) {
                        if !opts.fallback_to_lm {
                            return Err(OptimiserError::Solver(
                                "Gauss–Newton: the Hessian is not positive definite (degenerate information?); try Levenberg–Marquardt"
                                    .into(),
                            ));
                        }
                        report.warnings.push(format!(
                            "Gauss–Newton: the Hessian is not positive definite at iteration {}; Levenberg–Marquardt from here",
                            report.iterations + iterations
                        ));
                        algorithm = Algorithm::LevenbergMarquardt;
                        iterations -= 1;
                        continue;
                    }
                    if !annealing && small_step(&self.dx) {
                        reason = StopReason::SmallStep;
                        break;
                    }
                    // The model's decrease for the full step: −2bᵀΔx − ΔxᵀHΔx = −bᵀΔx.
                    let predicted: f64 =
                        -self.dx.iter().zip(&self.b).map(|(d, g)| d * g).sum::<f64>();
                    if pending_check.take().is_some() && predicted <= opts.relative_tolerance * cost
                    {
                        // The last step gained little, and the model here promises no more.
                        reason = StopReason::RelativeDecrease;
                        break;
                    }
                    // Backtrack along the GN direction when the full step raises the cost (a
                    // redescending kernel far from the solution): costs only, no refactoring.
                    let mut found = None;
                    for halving in 0..12 {
                        apply(st, poses, &self.dx, &mut self.trial);
                        let (_, c) = costs(graph, &self.trial, kernel, width);
                        if c.is_finite() && c <= cost * (1.0 + 1e-12) {
                            found = Some((c, halving == 0));
                            break;
                        }
                        for d in self.dx.iter_mut() {
                            *d *= 0.5;
                        }
                    }
                    if found.is_none() && !annealing {
                        if predicted <= opts.relative_tolerance * cost {
                            // The model promises nothing more: at the minimum to precision.
                            reason = StopReason::RelativeDecrease;
                            break;
                        }
                        if !opts.fallback_to_lm {
                            report.warnings.push(
                                "Gauss–Newton found no step that lowers the cost; Levenberg–Marquardt may get further"
                                    .into(),
                            );
                            reason = StopReason::NoDescent;
                            break;
                        }
                        report.warnings.push(format!(
                            "Gauss–Newton found no step that lowers the cost at iteration {}; Levenberg–Marquardt from here",
                            report.iterations + iterations
                        ));
                        algorithm = Algorithm::LevenbergMarquardt;
                        continue;
                    }
                    accepted = found;
                }
                Algorithm::LevenbergMarquardt => {
                    if lambda == 0.0 {
                        lambda = opts.lm_tau;
                    }
                    // A criterion met by the last (damped) step: confirm it undamped here.
                    if let Some(_met) = pending_check.take() {
                        match self.undamped_check(poses, kernel, width, cost, x_norm, opts, report)
                        {
                            UndampedCheck::Converged(r) => {
                                reason = r;
                                break 'outer;
                            }
                            UndampedCheck::Step(c) => {
                                std::mem::swap(poses, &mut self.trial);
                                cost = c;
                                continue 'outer;
                            }
                            UndampedCheck::NoHelp => {}
                        }
                    }
                    let max_diag = (0..n)
                        .map(|c| self.h[st.diag_index(c)])
                        .fold(0.0f64, f64::max);
                    // Marquardt's scaling makes λ dimensionless (metres against radians,
                    // information of any scale); the floor keeps a direction without
                    // information (zero curvature) damped too.
                    let floor = (1e-9 * max_diag).max(f64::MIN_POSITIVE);
                    for c in 0..n {
                        self.d[c] = self.h[st.diag_index(c)].max(floor);
                    }
                    let mut found = None;
                    let mut checked = false;
                    loop {
                        self.h_damped.copy_from_slice(&self.h);
                        for c in 0..n {
                            self.h_damped[st.diag_index(c)] += lambda * self.d[c];
                        }
                        for (d, g) in self.dx.iter_mut().zip(&self.b) {
                            *d = -g;
                        }
                        report.factorisations += 1;
                        let undamped = lambda <= LM_UNDAMPED_LAMBDA;
                        let mut criterion = None;
                        if self.chol.solve(st, &self.h_damped, &mut self.dx) {
                            if !annealing && small_step(&self.dx) {
                                criterion = Some(StopReason::SmallStep);
                            } else {
                                apply(st, poses, &self.dx, &mut self.trial);
                                let (_, c) = costs(graph, &self.trial, kernel, width);
                                // The model's decrease: −2bᵀΔx − ΔxᵀHΔx = Δxᵀ(λDΔx − b).
                                let predicted: f64 = self
                                    .dx
                                    .iter()
                                    .zip(&self.b)
                                    .zip(&self.d)
                                    .map(|((dx, g), d)| dx * (lambda * d * dx - g))
                                    .sum();
                                let rho = (cost - c) / predicted.max(f64::MIN_POSITIVE);
                                if c.is_finite() && rho > 0.0 {
                                    // Nielsen's update: shrink the damping by up to 3 when
                                    // the model predicted well, keep it when ρ ≈ 1/2.
                                    lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                                    lambda = lambda.max(1e-20);
                                    nu = 2.0;
                                    found = Some((c, undamped));
                                    break;
                                }
                                if !annealing && predicted <= opts.relative_tolerance * cost {
                                    criterion = Some(StopReason::RelativeDecrease);
                                }
                            }
                        }
                        if let Some(r) = criterion {
                            if undamped {
                                reason = r;
                                break 'outer;
                            }
                            if !checked {
                                // Once per linearisation: more damping cannot change it.
                                checked = true;
                                match self.undamped_check(
                                    poses, kernel, width, cost, x_norm, opts, report,
                                ) {
                                    UndampedCheck::Converged(r) => {
                                        reason = r;
                                        break 'outer;
                                    }
                                    UndampedCheck::Step(c) => {
                                        found = Some((c, false));
                                        break;
                                    }
                                    UndampedCheck::NoHelp => {}
                                }
                            }
                        }
                        // Rejected: shrink the trust region.
                        lambda *= nu;
                        nu *= 2.0;
                        if lambda > LM_MAX_LAMBDA {
                            break;
                        }
                    }
                    if found.is_none() {
                        if annealing {
                            // At the minimum for this width: narrow the kernel and go on.
                            width = (width * 0.5).max(opts.kernel_width);
                            cost = costs(graph, poses, kernel, width).1;
                            lambda = 0.0;
                            nu = 2.0;
                            continue;
                        }
                        reason = StopReason::LambdaOverflow;
                        break;
                    }
                    accepted = found;
                }
            }
            let Some((new_cost, undamped)) = accepted else {
                // Only while annealing: at the minimum for this width, narrow the kernel.
                width = (width * 0.5).max(opts.kernel_width);
                cost = costs(graph, poses, kernel, width).1;
                continue;
            };
            std::mem::swap(poses, &mut self.trial);
            let decrease = cost - new_cost;
            cost = new_cost;
            if annealing {
                // Halve the width, or drop it at once to the median χ² once the graph has come
                // together (the median edge is an inlier).
                let median = quantile_chi2(graph, poses, 0.5);
                let median = match kernel {
                    RobustKernel::Dcs => median,
                    _ => median.sqrt(),
                };
                width = (width * 0.5).min(median).max(opts.kernel_width);
                cost = costs(graph, poses, kernel, width).1;
                continue;
            }
            let met = if decrease <= opts.relative_tolerance * cost.max(f64::MIN_POSITIVE) {
                Some(StopReason::RelativeDecrease)
            } else if small_step(&self.dx) {
                Some(StopReason::SmallStep)
            } else {
                None
            };
            if let Some(r) = met {
                if undamped
                    && (r == StopReason::SmallStep || algorithm == Algorithm::LevenbergMarquardt)
                {
                    reason = r;
                    break;
                }
                // A small decrease says little on its own (a slow stretch of a curved valley,
                // or LM's damping): confirm at the next linearisation that the undamped model
                // promises no more. (A shortened GN step just goes on.)
                if undamped || algorithm == Algorithm::LevenbergMarquardt {
                    pending_check = Some(r);
                }
            }
            if cost == 0.0 {
                reason = StopReason::NothingToDo;
                break;
            }
        }
        report.iterations += iterations;
        Ok(StageReport {
            kernel,
            algorithm,
            iterations,
            reason,
            chi2: costs(graph, poses, RobustKernel::None, 1.0).0,
        })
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
    if !(opts.lm_tau.is_finite() && opts.lm_tau > 0.0) {
        return Err(OptimiserError::Solver(format!(
            "LM's initial damping must be positive and finite, got {}",
            opts.lm_tau
        )));
    }
    let mut warnings = Vec::new();
    let held = held_vertices(graph, &mut warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let st = Structure::build(graph, &held);
    let mut poses = graph.poses();
    let (chi0, cost0) = costs(graph, &poses, opts.kernel, opts.kernel_width);
    let mut report = SolveReport {
        initial_chi2: chi0,
        final_chi2: chi0,
        initial_robust_cost: cost0,
        final_robust_cost: cost0,
        iterations: 0,
        factorisations: 0,
        converged: false,
        reason: StopReason::NothingToDo,
        algorithm: opts.algorithm,
        kernel: opts.kernel,
        kernel_stage: opts.kernel_stage,
        outlier_chi2: None,
        outliers: 0,
        stages: Vec::new(),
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
    let n = st.n();
    let mut ws = Workspace {
        graph,
        st: &st,
        chol: Cholesky::new(&st, par)?,
        h: vec![0.0; st.row_idx.len()],
        h_damped: vec![0.0; st.row_idx.len()],
        d: vec![0.0; n],
        b: vec![0.0; n],
        dx: vec![0.0; n],
        trial: poses.clone(),
    };
    let staged =
        opts.kernel_stage == KernelStage::AfterLeastSquares && opts.kernel != RobustKernel::None;
    if staged {
        let s = ws.stage(
            &mut poses,
            RobustKernel::None,
            false,
            opts,
            opts.max_iterations,
            &mut report,
        )?;
        report.stages.push(s);
    }
    let budget = opts.max_iterations.saturating_sub(report.iterations);
    let skip = staged && {
        let threshold = opts
            .outlier_chi2
            .unwrap_or_else(|| chi2_3dof_quantile(0.01 / graph.edges.len() as f64));
        report.outlier_chi2 = Some(threshold);
        report.outliers = count_above(graph, &poses, threshold);
        // No outlier; or every edge within the kernel's quadratic part, where its cost,
        // gradient and Hessian are the plain ones: the least-squares solution stands.
        report.outliers == 0 || kernel_is_identity(graph, &poses, opts.kernel, opts.kernel_width)
    };
    if skip {
        let last = report.stages[0].clone();
        report.reason = last.reason;
        report.converged = last.reason.converged();
        report.stages.push(StageReport {
            kernel: opts.kernel,
            iterations: 0,
            ..last
        });
    } else {
        let s = ws.stage(
            &mut poses,
            opts.kernel,
            opts.kernel_annealing,
            opts,
            budget,
            &mut report,
        )?;
        report.reason = s.reason;
        report.converged = s.reason.converged();
        report.stages.push(s);
    }
    for (v, p) in graph.vertices.iter_mut().zip(&poses) {
        v.pose = *p;
    }
    let (chi, c) = costs(graph, &poses, opts.kernel, opts.kernel_width);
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
        opts.kernel,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_quantiles_match_the_tables() {
        // χ²(3): 95 % 7.815, 99 % 11.345, 99.9 % 16.266.
        for (p, x) in [(0.05, 7.815), (0.01, 11.345), (0.001, 16.266)] {
            let q = chi2_3dof_quantile(p);
            assert!((q - x).abs() < 2e-3, "{p}: {q} vs {x}");
        }
        assert!((chi2_3dof_survival(0.0) - 1.0).abs() < 1e-12);
        // Far in the tail it stays monotone and positive.
        assert!(chi2_3dof_quantile(1e-8) > chi2_3dof_quantile(1e-6));
        assert!(chi2_3dof_survival(200.0) > 0.0);
    }
}
