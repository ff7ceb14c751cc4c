//! Point-to-point ICP exactly as seed 000 §2 steps 1–7, made robust:
//!
//! 1. for each point of `x_{k+1}` find its nearest neighbour in (the moved) `x_k` — a k-d tree
//!    on the original `x_k`, queried with the target point mapped back by the current total
//!    transform (rigid maps preserve distance, so the tree is built once per frame);
//! 2. weighted centroids of both sets; 3. H = Σ w (p − c_p)(q − c_q)ᵀ; 4. H = U Σ Vᵀ;
//! 5. R = V Uᵀ (the reflection case flips V's column of the least singular value),
//!    t = c_q − R c_p; 6. accumulate R_total ← R R_total, t_total ← R t_total + t and
//!    iterate until the step is below the convergence thresholds; 7. `x_{k+1} ≈ R_total x_k
//!    + t_total` is the result.
//!
//! Pairs farther apart than a maximum correspondence distance are dropped, the rest may be
//! trimmed to their best fraction and weighted by a Huber or Cauchy kernel (IRLS). The
//! result carries a covariance from the Gauss-Newton Hessian of the point-to-point cost scaled
//! by the residual variance. Degenerate input is reported, never turned into NaN.

use egoradar_types::Se2;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// A planar point (x, y) in metres.
pub type Point = [f64; 2];

/// Robust weighting of a correspondence by its distance r (iteratively reweighted).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RobustKernel {
    /// Plain least squares (seed 000).
    None,
    /// w = 1 for r ≤ k, k / r beyond.
    Huber { k_m: f64 },
    /// w = 1 / (1 + (r / c)²).
    Cauchy { c_m: f64 },
}

impl RobustKernel {
    fn weight(&self, r: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber { k_m } => {
                if r <= k_m {
                    1.0
                } else {
                    k_m / r
                }
            }
            RobustKernel::Cauchy { c_m } => 1.0 / (1.0 + (r / c_m) * (r / c_m)),
        }
    }
}

/// How nearest neighbours are found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NeighbourSearch {
    KdTree,
    /// O(n·m) scan: the baseline the benchmark compares against, and a test oracle.
    BruteForce,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IcpConfig {
    pub max_iterations: u32,
    /// Pairs farther apart than this (after applying the current estimate) are ignored, m.
    pub max_correspondence_distance_m: f64,
    /// Keep only this fraction of the closest pairs each iteration (1 = no trimming).
    pub trim_fraction: f64,
    pub robust: RobustKernel,
    /// Converged when one iteration moves by less than both of these.
    pub convergence_translation_m: f64,
    pub convergence_rotation_rad: f64,
    /// Fewer points (or pairs) than this is degenerate.
    pub min_points: usize,
    /// Points whose spread across their principal axis (√ of the least eigenvalue of the
    /// scatter) is below this are collinear: sliding along the line is unobservable, m.
    pub min_spread_m: f64,
    /// Fewer inliers than this fraction of the target points makes the step invalid.
    pub min_inlier_fraction: f64,
    /// Floor on the residual sigma used for the covariance, so a perfect fit on few points
    /// does not claim zero uncertainty, m.
    pub point_sigma_m: f64,
    pub search: NeighbourSearch,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            max_correspondence_distance_m: 0.5,
            trim_fraction: 1.0,
            robust: RobustKernel::Huber { k_m: 0.05 },
            convergence_translation_m: 1e-6,
            convergence_rotation_rad: 1e-7,
            min_points: 3,
            min_spread_m: 0.05,
            min_inlier_fraction: 0.3,
            point_sigma_m: 0.01,
            search: NeighbourSearch::KdTree,
        }
    }
}

/// A refused ICP configuration: the field and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("icp configuration field `{field}`: {reason}")]
pub struct IcpConfigError {
    pub field: &'static str,
    pub reason: String,
}

impl IcpConfig {
    pub fn validate(&self) -> Result<(), IcpConfigError> {
        let err = |field: &'static str, reason: &str| {
            Err(IcpConfigError {
                field,
                reason: reason.to_string(),
            })
        };
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if self.max_iterations == 0 {
            return err("max_iterations", "must be at least 1");
        }
        if !pos(self.max_correspondence_distance_m) {
            return err(
                "max_correspondence_distance_m",
                "must be positive and finite",
            );
        }
        if !(self.trim_fraction > 0.0 && self.trim_fraction <= 1.0) {
            return err("trim_fraction", "must be in (0, 1]");
        }
        match self.robust {
            RobustKernel::Huber { k_m } if !pos(k_m) => {
                return err("robust.k_m", "must be positive and finite")
            }
            RobustKernel::Cauchy { c_m } if !pos(c_m) => {
                return err("robust.c_m", "must be positive and finite")
            }
            _ => {}
        }
        if !(pos(self.convergence_translation_m) && pos(self.convergence_rotation_rad)) {
            return err(
                "convergence_translation_m",
                "thresholds must be positive and finite",
            );
        }
        if self.min_points < 3 {
            return err(
                "min_points",
                "a rigid fit needs at least 3 points to be checked",
            );
        }
        if !(self.min_spread_m.is_finite() && self.min_spread_m >= 0.0) {
            return err("min_spread_m", "must be finite and not negative");
        }
        if !(0.0..=1.0).contains(&self.min_inlier_fraction) {
            return err("min_inlier_fraction", "must be in [0, 1]");
        }
        if !pos(self.point_sigma_m) {
            return err("point_sigma_m", "must be positive and finite");
        }
        Ok(())
    }
}

/// Why a result is (not) trustworthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IcpStatus {
    Ok,
    TooFewPoints,
    Collinear,
    TooFewInliers,
    NotConverged,
    NonFinite,
    /// Converged, but refused by the odometry: its rotation disagrees with the tracker's own
    /// estimate of the turn ([`crate::icp_odometry::TrackerTurnConfig`]).
    DisagreesWithTurn,
}

/// The transform of the point sets, `x_{k+1} ≈ R x_k + t`, and its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// R_total, t_total as an SE(2) (rotate by `yaw`, then translate by (x, y)).
    pub transform: Se2,
    /// Covariance of (t_x, t_y, yaw) of `transform`.
    pub covariance: Matrix3<f64>,
    pub iterations: u32,
    pub converged: bool,
    /// Correspondences in the final iteration.
    pub points_used: u32,
    /// Weighted RMS distance of those correspondences, m.
    pub residual_rms_m: f64,
    pub status: IcpStatus,
}

impl IcpResult {
    pub fn is_valid(&self) -> bool {
        self.status == IcpStatus::Ok
    }

    fn invalid(status: IcpStatus, initial: Se2) -> Self {
        Self {
            transform: if se2_finite(&initial) {
                initial
            } else {
                Se2::IDENTITY
            },
            covariance: Matrix3::identity(),
            iterations: 0,
            converged: false,
            points_used: 0,
            residual_rms_m: 0.0,
            status,
        }
    }
}

fn se2_finite(t: &Se2) -> bool {
    t.x.is_finite() && t.y.is_finite() && t.yaw.is_finite()
}

/// R = V Uᵀ from the SVD of H = U Σ Vᵀ; if that is a reflection (det −1), the column of V
/// belonging to the least singular value is negated. Returns R and whether it was flipped.
pub fn svd_rotation(h: &Matrix2<f64>) -> Option<(Matrix2<f64>, bool)> {
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut v = v_t.transpose();
    let mut r = v * u.transpose();
    let reflected = r.determinant() < 0.0;
    if reflected {
        let least = if svd.singular_values[0] <= svd.singular_values[1] {
            0
        } else {
            1
        };
        v.column_mut(least).neg_mut();
        r = v * u.transpose();
    }
    r.iter().all(|x| x.is_finite()).then_some((r, reflected))
}

/// Weighted Kabsch/Arun: the rigid (R, t) minimising Σ w |R src + t − dst|² (steps 2–5).
/// `None` if there are fewer than 2 pairs of positive weight or the input is not finite.
pub fn kabsch(src: &[Point], dst: &[Point], weights: Option<&[f64]>) -> Option<Se2> {
    if src.len() != dst.len() || weights.is_some_and(|w| w.len() != src.len()) {
        return None;
    }
    let w_of = |i: usize| weights.map_or(1.0, |w| w[i]);
    let mut sw = 0.0;
    let (mut cp, mut cq) = (Vector2::zeros(), Vector2::zeros());
    let mut n = 0;
    for i in 0..src.len() {
        let w = w_of(i);
        if w > 0.0 {
            n += 1;
        }
        sw += w;
        cp += w * Vector2::from(src[i]);
        cq += w * Vector2::from(dst[i]);
    }
    if n < 2 || !(sw > 0.0 && sw.is_finite()) {
        return None;
    }
    cp /= sw;
    cq /= sw;
    let mut h = Matrix2::zeros();
    for i in 0..src.len() {
        let p = Vector2::from(src[i]) - cp;
        let q = Vector2::from(dst[i]) - cq;
        h += w_of(i) * p * q.transpose();
    }
    let (r, _) = svd_rotation(&h)?;
    let t = cq - r * cp;
    let out = Se2::new(t.x, t.y, r[(1, 0)].atan2(r[(0, 0)]));
    se2_finite(&out).then_some(out)
}

/// √ of the least eigenvalue of the points' scatter: their spread across the principal axis.
pub fn spread_m<'a>(points: impl Iterator<Item = &'a Point> + Clone) -> f64 {
    let n = points.clone().count();
    if n == 0 {
        return 0.0;
    }
    let c = points
        .clone()
        .fold(Vector2::zeros(), |a, p| a + Vector2::from(*p))
        / n as f64;
    let mut s = Matrix2::zeros();
    for p in points {
        let d = Vector2::from(*p) - c;
        s += d * d.transpose();
    }
    s /= n as f64;
    // Closed form for a symmetric 2×2.
    let (a, b, d) = (s[(0, 0)], s[(0, 1)], s[(1, 1)]);
    let half_tr = 0.5 * (a + d);
    let disc = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    (half_tr - disc).max(0.0).sqrt()
}

/// Nearest-neighbour index over the source points.
enum Search<'a> {
    Tree(ImmutableKdTree<f64, 2>),
    Brute(&'a [Point]),
}

impl Search<'_> {
    /// Index and distance of the nearest point to `q`.
    fn nearest(&self, q: &Point) -> (usize, f64) {
        match self {
            Search::Tree(t) => {
                let nn = t.nearest_one::<SquaredEuclidean>(q);
                (nn.item as usize, nn.distance.sqrt())
            }
            Search::Brute(pts) => {
                let mut best = (0, f64::INFINITY);
                for (j, p) in pts.iter().enumerate() {
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    if d2 < best.1 {
                        best = (j, d2);
                    }
                }
                (best.0, best.1.sqrt())
            }
        }
    }
}

/// Where correspondences come from.
enum Pairing<'a> {
    Nearest(Search<'a>),
    /// (source index, target index) pairs known in advance (track ids).
    Fixed(&'a [(usize, usize)]),
}

/// A correspondence: source index, target index, distance under the current estimate.
#[derive(Debug, Clone, Copy)]
struct Pair {
    src: usize,
    dst: usize,
    dist: f64,
}

/// Position covariances of the points of both sets (e.g. the position block of each Kalman
/// track's covariance), m². With them, steps 2–5 minimise the Mahalanobis point-to-point
/// cost Σ w rᵀ (R Σ_p Rᵀ + Σ_q)⁻¹ r (Gauss-Newton on SE(2)) instead of the Euclidean one
/// (Kabsch): a radar point is known well along its range and poorly across it, and a
/// pillar tracked at high SNR counts more than a weak, wandering sidelobe. An isotropic
/// weight is not enough: a point abeam, sharp in range (y) and vague across it (x), would
/// then pull the forward motion with the confidence of its range.
#[derive(Debug, Clone, Copy)]
pub struct PointCovariances<'a> {
    pub prev: &'a [Matrix2<f64>],
    pub curr: &'a [Matrix2<f64>],
}

impl PointCovariances<'_> {
    fn fits(&self, prev: &[Point], curr: &[Point]) -> bool {
        let ok = |m: &Matrix2<f64>| {
            m.iter().all(|v| v.is_finite())
                && m[(0, 0)] > 0.0
                && m[(1, 1)] > 0.0
                && m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)] > 0.0
        };
        self.prev.len() == prev.len()
            && self.curr.len() == curr.len()
            && self.prev.iter().chain(self.curr).all(ok)
    }
}

/// What ICP aligns: `prev` (x_k) onto `curr` (x_{k+1}). Correspondences are nearest
/// neighbours unless `pairs` gives them, (index in `prev`, index in `curr`), e.g. the same
/// track id in both frames: then there is no search, but the same gating, trimming,
/// weighting and checks. The cost is Euclidean unless `covariances` gives the points'
/// (Mahalanobis, see [`PointCovariances`]; ignored when their lengths do not match the
/// points or one is not positive definite).
#[derive(Debug, Clone, Copy)]
pub struct IcpInput<'a> {
    pub prev: &'a [Point],
    pub curr: &'a [Point],
    pub pairs: Option<&'a [(usize, usize)]>,
    pub covariances: Option<PointCovariances<'a>>,
}

impl<'a> IcpInput<'a> {
    /// Nearest neighbours, Euclidean cost.
    pub fn new(prev: &'a [Point], curr: &'a [Point]) -> Self {
        Self {
            prev,
            curr,
            pairs: None,
            covariances: None,
        }
    }
    pub fn with_pairs(self, pairs: &'a [(usize, usize)]) -> Self {
        Self {
            pairs: Some(pairs),
            ..self
        }
    }
    pub fn with_covariances(self, covariances: Option<PointCovariances<'a>>) -> Self {
        Self {
            covariances,
            ..self
        }
    }
}

/// ICP of `input.prev` onto `input.curr` from the initial guess `initial` (e.g. the
/// constant-velocity prediction of the point-set motion).
pub fn icp(input: &IcpInput<'_>, initial: Se2, cfg: &IcpConfig) -> IcpResult {
    let IcpInput {
        prev,
        curr,
        pairs,
        covariances,
    } = *input;
    if let Some(pairs) = pairs {
        if pairs
            .iter()
            .any(|&(i, j)| i >= prev.len() || j >= curr.len())
            || pairs.len() < cfg.min_points
        {
            return IcpResult::invalid(IcpStatus::TooFewPoints, initial);
        }
    }
    if let Some(bad) = screen(prev, curr, initial, cfg) {
        return bad;
    }
    let covariances = covariances.filter(|v| v.fits(prev, curr));
    let (pairing, n_candidates) = match pairs {
        Some(pairs) => (Pairing::Fixed(pairs), pairs.len()),
        None => (
            Pairing::Nearest(match cfg.search {
                NeighbourSearch::KdTree => Search::Tree(ImmutableKdTree::new_from_slice(prev)),
                NeighbourSearch::BruteForce => Search::Brute(prev),
            }),
            curr.len(),
        ),
    };
    run(prev, curr, initial, cfg, pairing, n_candidates, covariances)
}

/// Input checks of either pairing.
fn screen(prev: &[Point], curr: &[Point], initial: Se2, cfg: &IcpConfig) -> Option<IcpResult> {
    let finite = |s: &[Point]| s.iter().all(|p| p[0].is_finite() && p[1].is_finite());
    if !finite(prev) || !finite(curr) || !se2_finite(&initial) {
        return Some(IcpResult::invalid(IcpStatus::NonFinite, initial));
    }
    if prev.len() < cfg.min_points || curr.len() < cfg.min_points {
        return Some(IcpResult::invalid(IcpStatus::TooFewPoints, initial));
    }
    if spread_m(prev.iter()) < cfg.min_spread_m || spread_m(curr.iter()) < cfg.min_spread_m {
        return Some(IcpResult::invalid(IcpStatus::Collinear, initial));
    }
    None
}

fn run(
    prev: &[Point],
    curr: &[Point],
    initial: Se2,
    cfg: &IcpConfig,
    pairing: Pairing<'_>,
    n_candidates: usize,
    covariances: Option<PointCovariances<'_>>,
) -> IcpResult {
    let pair_weight = |p: &Pair| cfg.robust.weight(p.dist);
    let mut total = initial;
    let mut pairs: Vec<Pair> = Vec::with_capacity(n_candidates);
    let mut src: Vec<Point> = Vec::with_capacity(n_candidates);
    let mut dst: Vec<Point> = Vec::with_capacity(n_candidates);
    let mut w: Vec<f64> = Vec::with_capacity(n_candidates);
    let mut converged = false;
    let mut iterations = 0;
    let mut status = IcpStatus::Ok;

    for _ in 0..cfg.max_iterations {
        iterations += 1;
        correspond(prev, curr, &total, cfg, &pairing, &mut pairs);
        if pairs.len() < cfg.min_points {
            status = IcpStatus::TooFewInliers;
            break;
        }
        let (moved, turned) = if let Some(cov) = &covariances {
            // Steps 2–5 with each pair's covariance: one Gauss-Newton step of the
            // Mahalanobis cost at the current estimate.
            let Some(next) = mahalanobis_step(prev, curr, &pairs, cov, &total, &pair_weight) else {
                status = IcpStatus::NonFinite;
                break;
            };
            let d = next.between(&total);
            total = next;
            (d.x.hypot(d.y), d.yaw.abs())
        } else {
            // Steps 2–5 on the moved source.
            src.clear();
            dst.clear();
            w.clear();
            for p in &pairs {
                src.push(total.transform_point(prev[p.src]));
                dst.push(curr[p.dst]);
                w.push(pair_weight(p));
            }
            let Some(step) = kabsch(&src, &dst, Some(&w)) else {
                status = IcpStatus::NonFinite;
                break;
            };
            // Step 6: R_total ← R R_total, t_total ← R t_total + t.
            total = step.compose(&total);
            (step.x.hypot(step.y), step.yaw.abs())
        };
        if moved < cfg.convergence_translation_m && turned < cfg.convergence_rotation_rad {
            converged = true;
            break;
        }
    }
    if status == IcpStatus::Ok && !converged {
        status = IcpStatus::NotConverged;
    }

    // Final correspondences under the final estimate: residual, covariance and checks.
    correspond(prev, curr, &total, cfg, &pairing, &mut pairs);
    let (cov, rms) = match &covariances {
        Some(c) => mahalanobis_covariance(prev, curr, &pairs, c, &total, &pair_weight),
        None => covariance(prev, &pairs, &total, cfg, &pair_weight),
    };
    if status == IcpStatus::Ok {
        let min_inliers = (cfg.min_inlier_fraction * n_candidates as f64).ceil() as usize;
        if pairs.len() < cfg.min_points.max(min_inliers) {
            status = IcpStatus::TooFewInliers;
        } else if spread_m(pairs.iter().map(|p| &prev[p.src])) < cfg.min_spread_m {
            status = IcpStatus::Collinear;
        }
    }
    let finite = se2_finite(&total) && rms.is_finite() && cov.iter().all(|c| c.is_finite());
    if !finite {
        return IcpResult {
            iterations,
            ..IcpResult::invalid(IcpStatus::NonFinite, initial)
        };
    }
    IcpResult {
        transform: total,
        covariance: cov,
        iterations,
        converged,
        points_used: pairs.len() as u32,
        residual_rms_m: rms,
        status,
    }
}

/// Step 1 (or the fixed pairs), gated by the maximum distance and trimmed.
fn correspond(
    prev: &[Point],
    curr: &[Point],
    total: &Se2,
    cfg: &IcpConfig,
    pairing: &Pairing<'_>,
    pairs: &mut Vec<Pair>,
) {
    pairs.clear();
    let dmax = cfg.max_correspondence_distance_m;
    match pairing {
        Pairing::Nearest(search) => {
            // Query in x_k's own coordinates: |T⁻¹ q − p| = |q − T p|.
            let inv = total.inverse();
            for (i, q) in curr.iter().enumerate() {
                let (j, dist) = search.nearest(&inv.transform_point(*q));
                if dist <= dmax {
                    pairs.push(Pair {
                        src: j,
                        dst: i,
                        dist,
                    });
                }
            }
        }
        Pairing::Fixed(fixed) => {
            for &(j, i) in fixed.iter() {
                let p = total.transform_point(prev[j]);
                let dist = (p[0] - curr[i][0]).hypot(p[1] - curr[i][1]);
                if dist <= dmax {
                    pairs.push(Pair {
                        src: j,
                        dst: i,
                        dist,
                    });
                }
            }
        }
    }
    if cfg.trim_fraction < 1.0 && pairs.len() > cfg.min_points {
        let keep = ((cfg.trim_fraction * pairs.len() as f64).ceil() as usize)
            .clamp(cfg.min_points, pairs.len());
        pairs.select_nth_unstable_by(keep - 1, |a, b| a.dist.total_cmp(&b.dist));
        pairs.truncate(keep);
    }
}

/// Covariance of (t_x, t_y, yaw): σ² (Σ w JᵀJ)⁻¹ with J = [I | ∂(R p)/∂yaw] the Jacobian of
/// one residual, σ² the weighted residual variance (floored by `point_sigma_m`). Also the
/// weighted RMS residual.
fn covariance(
    prev: &[Point],
    pairs: &[Pair],
    total: &Se2,
    cfg: &IcpConfig,
    pair_weight: &impl Fn(&Pair) -> f64,
) -> (Matrix3<f64>, f64) {
    let (s, c) = total.yaw.sin_cos();
    let mut a = Matrix3::zeros();
    let (mut swr2, mut sw) = (0.0, 0.0);
    for p in pairs {
        let w = pair_weight(p);
        let [px, py] = prev[p.src];
        // ∂(R p)/∂yaw = (−s px − c py, c px − s py).
        let (jx, jy) = (-s * px - c * py, c * px - s * py);
        let j1 = Vector3::new(1.0, 0.0, jx);
        let j2 = Vector3::new(0.0, 1.0, jy);
        a += w * (j1 * j1.transpose() + j2 * j2.transpose());
        swr2 += w * p.dist * p.dist;
        sw += w;
    }
    if sw <= 0.0 {
        return (Matrix3::identity(), 0.0);
    }
    let rms = (swr2 / sw).sqrt();
    // Two residual coordinates per pair, three parameters.
    let dof = 2.0 * sw - 3.0;
    let var = if dof > 0.0 { swr2 / dof } else { 0.0 };
    let var = var.max(cfg.point_sigma_m * cfg.point_sigma_m);
    let cov = a
        .try_inverse()
        .map(|ai| var * 0.5 * (ai + ai.transpose()))
        .unwrap_or_else(Matrix3::identity);
    (cov, rms)
}

/// Residual, Jacobian and information of one pair at `total` = (R, t):
/// r = R p + t − q, J = [I | ∂(R p)/∂yaw], Ω = w (R Σ_p Rᵀ + Σ_q)⁻¹.
fn mahalanobis_terms(
    prev: &[Point],
    curr: &[Point],
    p: &Pair,
    cov: &PointCovariances<'_>,
    total: &Se2,
    w: f64,
) -> Option<(Vector2<f64>, nalgebra::Matrix2x3<f64>, Matrix2<f64>)> {
    let (s, c) = total.yaw.sin_cos();
    let rot = Matrix2::new(c, -s, s, c);
    let [px, py] = prev[p.src];
    let moved = total.transform_point(prev[p.src]);
    let q = curr[p.dst];
    let r = Vector2::new(moved[0] - q[0], moved[1] - q[1]);
    let j = nalgebra::Matrix2x3::new(1.0, 0.0, -s * px - c * py, 0.0, 1.0, c * px - s * py);
    let sigma = rot * cov.prev[p.src] * rot.transpose() + cov.curr[p.dst];
    let omega = sigma.try_inverse()? * w;
    Some((r, j, omega))
}

/// One Gauss-Newton step of Σ w rᵀ Ω r over (t_x, t_y, yaw), from `total`.
fn mahalanobis_step(
    prev: &[Point],
    curr: &[Point],
    pairs: &[Pair],
    cov: &PointCovariances<'_>,
    total: &Se2,
    pair_weight: &impl Fn(&Pair) -> f64,
) -> Option<Se2> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for p in pairs {
        let w = pair_weight(p);
        if w <= 0.0 {
            continue;
        }
        let (r, j, omega) = mahalanobis_terms(prev, curr, p, cov, total, w)?;
        let jt_o = j.transpose() * omega;
        a += jt_o * j;
        b += jt_o * r;
    }
    let delta = -a.try_inverse()? * b;
    let next = Se2::new(total.x + delta.x, total.y + delta.y, total.yaw + delta.z);
    se2_finite(&next).then_some(next)
}

/// Covariance of (t_x, t_y, yaw) under the Mahalanobis cost: (Σ Jᵀ Ω J)⁻¹, inflated by the
/// normalised cost χ² / dof when the residuals are larger than the covariances claim (never
/// shrunk below them). Also the weighted RMS residual (Euclidean, m).
fn mahalanobis_covariance(
    prev: &[Point],
    curr: &[Point],
    pairs: &[Pair],
    cov: &PointCovariances<'_>,
    total: &Se2,
    pair_weight: &impl Fn(&Pair) -> f64,
) -> (Matrix3<f64>, f64) {
    let mut a = Matrix3::zeros();
    let (mut chi2, mut swr2, mut sw, mut n) = (0.0, 0.0, 0.0, 0usize);
    for p in pairs {
        let w = pair_weight(p);
        if w <= 0.0 {
            continue;
        }
        let Some((r, j, omega)) = mahalanobis_terms(prev, curr, p, cov, total, w) else {
            continue;
        };
        a += j.transpose() * omega * j;
        chi2 += (r.transpose() * omega * r)[0];
        swr2 += w * p.dist * p.dist;
        sw += w;
        n += 1;
    }
    if sw <= 0.0 {
        return (Matrix3::identity(), 0.0);
    }
    let rms = (swr2 / sw).sqrt();
    let dof = 2.0 * n as f64 - 3.0;
    let scale = if dof > 0.0 {
        (chi2 / dof).max(1.0)
    } else {
        1.0
    };
    let cov = a
        .try_inverse()
        .map(|ai| scale * 0.5 * (ai + ai.transpose()))
        .unwrap_or_else(Matrix3::identity);
    (cov, rms)
}
