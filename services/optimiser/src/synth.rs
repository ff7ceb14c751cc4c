//! Synthetic Manhattan-world pose graphs (like Olson's M3500/M10000): a walk on a grid of
//! unit steps that turns at intersections, noisy odometry, and loop edges wherever the walk
//! revisits a grid point. Deterministic for a seed, with no dependencies.

use std::collections::HashMap;

use egoradar_types::frames::Se2;

use crate::graph::{Mat3, PoseGraph};

/// SplitMix64: small, fast, and good enough for test data.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    /// Uniform integer in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.uniform() * n as f64) as usize % n.max(1)
    }
}

/// Parameters of a synthetic Manhattan world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ManhattanConfig {
    pub poses: usize,
    /// Loop edges wanted (fewer if the walk has fewer revisits).
    pub loop_edges: usize,
    /// Side of the square area, in grid cells of 1 m.
    pub size: i64,
    /// Odometry noise standard deviations (m, m, rad) per step.
    pub odom_sigma: [f64; 3],
    /// Loop measurement noise standard deviations.
    pub loop_sigma: [f64; 3],
    /// Revisits closer in time than this are not loops.
    pub min_gap: usize,
    pub seed: u64,
}

impl Default for ManhattanConfig {
    fn default() -> Self {
        Self {
            poses: 1000,
            loop_edges: 1000,
            size: 20,
            odom_sigma: [0.02, 0.02, 0.005],
            loop_sigma: [0.02, 0.02, 0.005],
            min_gap: 10,
            seed: 1,
        }
    }
}

/// A synthetic data set: the true poses, and the graph initialised from dead reckoning.
#[derive(Debug, Clone)]
pub struct Synthetic {
    pub truth: Vec<Se2>,
    pub graph: PoseGraph,
    pub odometry_edges: usize,
    pub loop_edges: usize,
}

fn information(sigma: &[f64; 3]) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for k in 0..3 {
        m[k][k] = 1.0 / (sigma[k] * sigma[k]).max(1e-12);
    }
    m
}

fn noisy(rng: &mut Rng, z: &Se2, sigma: &[f64; 3]) -> Se2 {
    Se2::new(
        z.x + sigma[0] * rng.normal(),
        z.y + sigma[1] * rng.normal(),
        z.yaw + sigma[2] * rng.normal(),
    )
}

/// Generate a Manhattan world. Vertex 0 is fixed at the origin.
pub fn manhattan(cfg: &ManhattanConfig) -> Synthetic {
    let mut rng = Rng::new(cfg.seed);
    let n = cfg.poses.max(1);
    // Walk on the integer grid; heading index h: 0 = +x, 1 = +y, 2 = −x, 3 = −y.
    let dirs = [(1i64, 0i64), (0, 1), (-1, 0), (0, -1)];
    let (mut gx, mut gy, mut h) = (0i64, 0i64, 0usize);
    let mut cells = vec![(0i64, 0i64)];
    let mut turns = Vec::with_capacity(n);
    for _ in 1..n {
        // Turn at random, or when the next step would leave the area.
        let mut turn = match rng.below(6) {
            0 => 1i64,
            1 => -1,
            _ => 0,
        };
        for _ in 0..4 {
            let nh = (h as i64 + turn).rem_euclid(4) as usize;
            let (nx, ny) = (gx + dirs[nh].0, gy + dirs[nh].1);
            if nx.abs() <= cfg.size / 2 && ny.abs() <= cfg.size / 2 {
                break;
            }
            turn = if turn == 0 { 1 } else { turn + 1 };
        }
        // Rotate first, then move one cell along the new heading.
        h = (h as i64 + turn).rem_euclid(4) as usize;
        gx += dirs[h].0;
        gy += dirs[h].1;
        cells.push((gx, gy));
        turns.push(turn);
    }
    let truth: Vec<Se2> = cells
        .iter()
        .zip(std::iter::once(0).chain(turns.iter().scan(0i64, |acc, t| {
            *acc += t;
            Some(*acc)
        })))
        .map(|(&(x, y), hsum)| {
            Se2::new(
                x as f64,
                y as f64,
                hsum as f64 * std::f64::consts::FRAC_PI_2,
            )
        })
        .collect();

    let mut graph = PoseGraph::new();
    let odom_info = information(&cfg.odom_sigma);
    let mut odo = Vec::with_capacity(n);
    let mut est = Se2::IDENTITY;
    odo.push(est);
    for i in 1..n {
        let z = noisy(&mut rng, &truth[i - 1].between(&truth[i]), &cfg.odom_sigma);
        est = est.compose(&z);
        odo.push(z);
    }
    let mut pose = Se2::IDENTITY;
    for (i, z) in odo.iter().enumerate() {
        if i > 0 {
            pose = pose.compose(z);
        }
        // Ids are unique and edges in range by construction.
        let _ = graph.add_vertex(i as i64, pose);
    }
    graph.vertices[0].fixed = true;
    for (i, z) in odo.iter().enumerate().skip(1) {
        let _ = graph.add_edge(i - 1, i, *z, odom_info);
    }
    // All revisits, then a random subset of the wanted size.
    let mut seen: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    let mut pairs = Vec::new();
    for (i, c) in cells.iter().enumerate() {
        let list = seen.entry(*c).or_default();
        for &j in list.iter() {
            if i - j >= cfg.min_gap {
                pairs.push((j, i));
            }
        }
        list.push(i);
    }
    for k in 0..pairs.len() {
        let r = k + rng.below(pairs.len() - k);
        pairs.swap(k, r);
    }
    pairs.truncate(cfg.loop_edges);
    pairs.sort_unstable();
    let loop_info = information(&cfg.loop_sigma);
    for &(j, i) in &pairs {
        let z = noisy(&mut rng, &truth[j].between(&truth[i]), &cfg.loop_sigma);
        let _ = graph.add_edge(j, i, z, loop_info);
    }
    Synthetic {
        truth,
        graph,
        odometry_edges: n - 1,
        loop_edges: pairs.len(),
    }
}
