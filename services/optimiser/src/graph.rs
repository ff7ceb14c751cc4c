//! The SE(2) pose graph: vertices, relative-pose edges with information matrices, and the
//! standard graph-SLAM error and Jacobians (the formulation of g2o's `EdgeSE2`).

// 3x3 matrix arithmetic reads best with explicit indices.
#![allow(clippy::needless_range_loop)]

use std::collections::HashMap;

use egoradar_types::frames::{wrap_angle, Se2};

use crate::OptimiserError;

/// A 3x3 matrix, row-major, over (x, y, θ).
pub type Mat3 = [[f64; 3]; 3];

/// The 3x3 identity.
pub const IDENTITY3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Seed 001 §4: σx² = σy² = 0.1 m², σθ² = 0.1 rad², so the information is 10·I.
pub const SEED001_INFORMATION: Mat3 = [[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]];

/// One pose vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vertex {
    /// The id as written in g2o files.
    pub id: i64,
    pub pose: Se2,
    /// Held constant by the solver (the gauge).
    pub fixed: bool,
}

/// One relative-pose constraint: the pose of `to` measured in the frame of `from`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    /// Indices into [`PoseGraph::vertices`] (not ids).
    pub from: usize,
    pub to: usize,
    /// `X_from⁻¹ ∘ X_to` as measured.
    pub measurement: Se2,
    /// Symmetric positive semi-definite information (inverse covariance).
    pub information: Mat3,
}

/// An SE(2) pose graph.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseGraph {
    pub vertices: Vec<Vertex>,
    pub edges: Vec<Edge>,
    index: HashMap<i64, usize>,
}

impl PoseGraph {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a vertex; its index is returned. Ids must be unique.
    pub fn add_vertex(&mut self, id: i64, pose: Se2) -> Result<usize, OptimiserError> {
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite()) {
            return Err(OptimiserError::Graph(format!(
                "vertex {id} has a non-finite pose"
            )));
        }
        if self.index.contains_key(&id) {
            return Err(OptimiserError::Graph(format!("duplicate vertex id {id}")));
        }
        let idx = self.vertices.len();
        self.vertices.push(Vertex {
            id,
            pose: Se2::new(pose.x, pose.y, pose.yaw),
            fixed: false,
        });
        self.index.insert(id, idx);
        Ok(idx)
    }

    /// Index of the vertex with this id.
    pub fn index_of(&self, id: i64) -> Option<usize> {
        self.index.get(&id).copied()
    }

    /// Hold a vertex constant (by id).
    pub fn fix(&mut self, id: i64) -> Result<(), OptimiserError> {
        let i = self
            .index_of(id)
            .ok_or_else(|| OptimiserError::Graph(format!("FIX of unknown vertex {id}")))?;
        self.vertices[i].fixed = true;
        Ok(())
    }

    /// Add an edge between two vertex indices, checking the measurement and information.
    pub fn add_edge(
        &mut self,
        from: usize,
        to: usize,
        measurement: Se2,
        information: Mat3,
    ) -> Result<usize, OptimiserError> {
        let n = self.vertices.len();
        if from >= n || to >= n {
            return Err(OptimiserError::Graph(format!(
                "edge {from}->{to} refers to a vertex index beyond {n}"
            )));
        }
        if from == to {
            return Err(OptimiserError::Graph(format!(
                "edge from vertex {} to itself",
                self.vertices[from].id
            )));
        }
        check_measurement(&measurement).map_err(OptimiserError::Graph)?;
        check_information(&information).map_err(OptimiserError::Graph)?;
        self.edges.push(Edge {
            from,
            to,
            measurement: Se2::new(measurement.x, measurement.y, measurement.yaw),
            information,
        });
        Ok(self.edges.len() - 1)
    }

    /// The poses in vertex order.
    pub fn poses(&self) -> Vec<Se2> {
        self.vertices.iter().map(|v| v.pose).collect()
    }

    /// χ² = Σ eᵀΩe over all edges (g2o's definition, no robust kernel).
    pub fn chi2(&self) -> f64 {
        self.edges
            .iter()
            .map(|e| {
                let r = edge_error(
                    &self.vertices[e.from].pose,
                    &self.vertices[e.to].pose,
                    &e.measurement,
                );
                quad(&e.information, &r)
            })
            .sum()
    }
}

pub(crate) fn check_measurement(m: &Se2) -> Result<(), String> {
    if m.x.is_finite() && m.y.is_finite() && m.yaw.is_finite() {
        Ok(())
    } else {
        Err("non-finite measurement".into())
    }
}

/// Information must be finite, symmetric and positive semi-definite, else a solver would
/// reward errors instead of penalising them.
pub(crate) fn check_information(m: &Mat3) -> Result<(), String> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err("non-finite information".into());
    }
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    for i in 0..3 {
        for j in 0..i {
            if (m[i][j] - m[j][i]).abs() > 1e-9 * scale.max(1.0) {
                return Err("information matrix is not symmetric".into());
            }
        }
    }
    // Sylvester's criterion on all principal minors (semi-definite needs all of them).
    let tol = -1e-12 * scale.max(1.0).powi(3);
    let d = |a: usize, b: usize| m[a][a] * m[b][b] - m[a][b] * m[b][a];
    let det3 = det(m);
    if m[0][0] < 0.0
        || m[1][1] < 0.0
        || m[2][2] < 0.0
        || d(0, 1) < tol
        || d(0, 2) < tol
        || d(1, 2) < tol
        || det3 < tol
    {
        return Err("information matrix is not positive semi-definite".into());
    }
    Ok(())
}

pub(crate) fn det(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse of a 3x3 matrix, if it is well conditioned enough to invert.
pub fn invert3(m: &Mat3) -> Option<Mat3> {
    let d = det(m);
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if !d.is_finite() || d.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return None;
    }
    let c =
        |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let adj = [
        [c(1, 2, 1, 2), -c(0, 2, 1, 2), c(0, 1, 1, 2)],
        [-c(1, 2, 0, 2), c(0, 2, 0, 2), -c(0, 1, 0, 2)],
        [c(1, 2, 0, 1), -c(0, 2, 0, 1), c(0, 1, 0, 1)],
    ];
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = adj[i][j] / d;
        }
    }
    Some(out)
}

/// Information from a row-major covariance, if the covariance is usable (finite, symmetric,
/// positive definite).
pub fn information_from_covariance(cov: &[f64; 9]) -> Option<Mat3> {
    let c = [
        [cov[0], cov[1], cov[2]],
        [cov[3], cov[4], cov[5]],
        [cov[6], cov[7], cov[8]],
    ];
    if check_information(&c).is_err() || c[0][0] <= 0.0 || c[1][1] <= 0.0 || c[2][2] <= 0.0 {
        return None;
    }
    let mut inv = invert3(&c)?;
    // Symmetrise away round-off so the check below does not trip on it.
    for i in 0..3 {
        for j in 0..i {
            let s = 0.5 * (inv[i][j] + inv[j][i]);
            inv[i][j] = s;
            inv[j][i] = s;
        }
    }
    check_information(&inv).ok().map(|_| inv)
}

/// xᵀ M x.
pub(crate) fn quad(m: &Mat3, x: &[f64; 3]) -> f64 {
    let mut s = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            s += x[i] * m[i][j] * x[j];
        }
    }
    s
}

/// e = t2v(Z⁻¹ (X_i⁻¹ X_j)), the angle wrapped to (-π, π].
pub fn edge_error(xi: &Se2, xj: &Se2, z: &Se2) -> [f64; 3] {
    let (si, ci) = xi.yaw.sin_cos();
    let (sz, cz) = z.yaw.sin_cos();
    let dx = xj.x - xi.x;
    let dy = xj.y - xi.y;
    // R_iᵀ (t_j − t_i) − t_z, then rotated by R_zᵀ.
    let lx = ci * dx + si * dy - z.x;
    let ly = -si * dx + ci * dy - z.y;
    [
        cz * lx + sz * ly,
        -sz * lx + cz * ly,
        wrap_angle(xj.yaw - xi.yaw - z.yaw),
    ]
}

/// The error and its Jacobians with respect to additive increments of (x_i, y_i, θ_i) and
/// (x_j, y_j, θ_j), as in Grisetti et al., "A tutorial on graph-based SLAM".
pub fn edge_error_jacobians(xi: &Se2, xj: &Se2, z: &Se2) -> ([f64; 3], Mat3, Mat3) {
    let (si, ci) = xi.yaw.sin_cos();
    let (sz, cz) = z.yaw.sin_cos();
    let dx = xj.x - xi.x;
    let dy = xj.y - xi.y;
    let lx = ci * dx + si * dy - z.x;
    let ly = -si * dx + ci * dy - z.y;
    let e = [
        cz * lx + sz * ly,
        -sz * lx + cz * ly,
        wrap_angle(xj.yaw - xi.yaw - z.yaw),
    ];
    // R = R_zᵀ R_iᵀ = rotation by −(θ_z + θ_i).
    let (s, c) = (z.yaw + xi.yaw).sin_cos();
    // d(R_iᵀ)/dθ_i (t_j − t_i), then rotated by R_zᵀ.
    let gx = -si * dx + ci * dy;
    let gy = -ci * dx - si * dy;
    let a = [
        [-c, -s, cz * gx + sz * gy],
        [s, -c, -sz * gx + cz * gy],
        [0.0, 0.0, -1.0],
    ];
    let b = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
    (e, a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numeric(xi: &Se2, xj: &Se2, z: &Se2) -> (Mat3, Mat3) {
        let h = 1e-6;
        let mut a = [[0.0; 3]; 3];
        let mut b = [[0.0; 3]; 3];
        let bump = |p: &Se2, k: usize, d: f64| {
            let mut q = [p.x, p.y, p.yaw];
            q[k] += d;
            Se2 {
                x: q[0],
                y: q[1],
                yaw: q[2],
            }
        };
        for k in 0..3 {
            let ep = edge_error(&bump(xi, k, h), xj, z);
            let em = edge_error(&bump(xi, k, -h), xj, z);
            let fp = edge_error(xi, &bump(xj, k, h), z);
            let fm = edge_error(xi, &bump(xj, k, -h), z);
            for r in 0..3 {
                a[r][k] = wrap_angle(ep[r] - em[r]) / (2.0 * h);
                b[r][k] = wrap_angle(fp[r] - fm[r]) / (2.0 * h);
            }
        }
        (a, b)
    }

    #[test]
    fn jacobians_match_numerical_differentiation() {
        let cases = [
            (
                Se2::new(0.0, 0.0, 0.0),
                Se2::new(1.0, 0.0, 0.0),
                Se2::new(1.0, 0.0, 0.0),
            ),
            (
                Se2::new(1.0, -2.0, 0.7),
                Se2::new(3.0, 1.5, -2.9),
                Se2::new(0.3, 0.2, 2.8),
            ),
            (
                Se2::new(-4.0, 2.5, 3.1),
                Se2::new(-3.0, 2.0, -3.1),
                Se2::new(-0.5, 1.2, -1.0),
            ),
            (
                Se2::new(10.0, 7.0, -1.5),
                Se2::new(9.0, 8.0, 1.4),
                Se2::new(2.0, -3.0, 0.1),
            ),
        ];
        for (xi, xj, z) in cases {
            let (e, a, b) = edge_error_jacobians(&xi, &xj, &z);
            assert_eq!(e, edge_error(&xi, &xj, &z));
            let (na, nb) = numeric(&xi, &xj, &z);
            for r in 0..3 {
                for c in 0..3 {
                    assert!(
                        (a[r][c] - na[r][c]).abs() < 1e-6,
                        "A[{r}][{c}] {} vs {}",
                        a[r][c],
                        na[r][c]
                    );
                    assert!(
                        (b[r][c] - nb[r][c]).abs() < 1e-6,
                        "B[{r}][{c}] {} vs {}",
                        b[r][c],
                        nb[r][c]
                    );
                }
            }
        }
    }

    #[test]
    fn error_is_zero_for_a_consistent_edge() {
        let xi = Se2::new(1.0, 2.0, 0.5);
        let xj = Se2::new(-1.0, 4.0, 2.5);
        let e = edge_error(&xi, &xj, &xi.between(&xj));
        assert!(e.iter().all(|v| v.abs() < 1e-12));
    }

    #[test]
    fn covariance_inverts_and_bad_ones_are_refused() {
        let info =
            information_from_covariance(&[0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1]).unwrap();
        assert!((info[0][0] - 10.0).abs() < 1e-9 && info[0][1].abs() < 1e-12);
        assert!(information_from_covariance(&[0.0; 9]).is_none());
        assert!(
            information_from_covariance(&[1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]).is_none()
        );
        assert!(
            information_from_covariance(&[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
                .is_none()
        );
    }

    #[test]
    fn graph_refuses_bad_edges() {
        let mut g = PoseGraph::new();
        g.add_vertex(0, Se2::IDENTITY).unwrap();
        g.add_vertex(1, Se2::IDENTITY).unwrap();
        assert!(g.add_vertex(1, Se2::IDENTITY).is_err());
        assert!(g.add_edge(0, 0, Se2::IDENTITY, IDENTITY3).is_err());
        assert!(g.add_edge(0, 5, Se2::IDENTITY, IDENTITY3).is_err());
        let neg = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(g.add_edge(0, 1, Se2::IDENTITY, neg).is_err());
        assert!(g
            .add_edge(0, 1, Se2::new(f64::NAN, 0.0, 0.0), IDENTITY3)
            .is_err());
        assert!(g.add_edge(0, 1, Se2::IDENTITY, IDENTITY3).is_ok());
    }
}
