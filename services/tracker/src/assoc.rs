//! Data association over gated (track, detection, cost) pairs: greedy nearest neighbour and
//! global nearest neighbour (optimal assignment by the Hungarian algorithm, solved per
//! cluster of tracks that compete for detections, so sparse scenes stay near linear).

use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;

/// A pair inside the gate: track index, detection index, squared Mahalanobis distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gated {
    pub track: usize,
    pub detection: usize,
    pub cost: f64,
}

/// Greedy nearest neighbour: repeatedly take the cheapest remaining pair whose track and
/// detection are both free. `result[track]` is the assigned detection.
pub fn nearest_neighbour(
    n_tracks: usize,
    n_detections: usize,
    pairs: &[Gated],
) -> Vec<Option<usize>> {
    let mut sorted: Vec<Gated> = pairs.to_vec();
    sorted.sort_by(|a, b| a.cost.total_cmp(&b.cost));
    let mut out = vec![None; n_tracks];
    let mut taken = vec![false; n_detections];
    for p in sorted {
        if out[p.track].is_none() && !taken[p.detection] {
            out[p.track] = Some(p.detection);
            taken[p.detection] = true;
        }
    }
    out
}

/// Costs are scaled to integers for the Hungarian solver (it needs an exact `Ord`).
const COST_SCALE: f64 = 1e6;

/// Global nearest neighbour: the assignment that minimises the summed cost, where leaving a
/// track unassigned costs `miss_cost` (the gate). `result[track]` is the assigned detection.
pub fn global_nearest_neighbour(
    n_tracks: usize,
    n_detections: usize,
    pairs: &[Gated],
    miss_cost: f64,
) -> Vec<Option<usize>> {
    let mut out = vec![None; n_tracks];
    for cluster in clusters(n_tracks, n_detections, pairs) {
        solve_cluster(&cluster, pairs, miss_cost, &mut out);
    }
    out
}

/// A connected component of the gating graph.
struct Cluster {
    tracks: Vec<usize>,
    detections: Vec<usize>,
    pairs: Vec<usize>,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

fn clusters(n_tracks: usize, n_detections: usize, pairs: &[Gated]) -> Vec<Cluster> {
    // Union-find over tracks (0..n_tracks) and detections (n_tracks..).
    let mut parent: Vec<usize> = (0..n_tracks + n_detections).collect();
    for p in pairs {
        let a = find(&mut parent, p.track);
        let b = find(&mut parent, n_tracks + p.detection);
        if a != b {
            parent[a] = b;
        }
    }
    let mut index_of_root = vec![usize::MAX; n_tracks + n_detections];
    let mut out: Vec<Cluster> = Vec::new();
    for (k, p) in pairs.iter().enumerate() {
        let root = find(&mut parent, p.track);
        if index_of_root[root] == usize::MAX {
            index_of_root[root] = out.len();
            out.push(Cluster {
                tracks: Vec::new(),
                detections: Vec::new(),
                pairs: Vec::new(),
            });
        }
        out[index_of_root[root]].pairs.push(k);
    }
    for c in &mut out {
        for &k in &c.pairs {
            c.tracks.push(pairs[k].track);
            c.detections.push(pairs[k].detection);
        }
        c.tracks.sort_unstable();
        c.tracks.dedup();
        c.detections.sort_unstable();
        c.detections.dedup();
    }
    out
}

fn solve_cluster(c: &Cluster, pairs: &[Gated], miss_cost: f64, out: &mut [Option<usize>]) {
    if c.pairs.len() == 1 {
        let p = pairs[c.pairs[0]];
        out[p.track] = Some(p.detection);
        return;
    }
    let (r, d) = (c.tracks.len(), c.detections.len());
    // Columns: the cluster's detections, then one private "miss" column per track. Every
    // row has its own miss column, so rows <= columns always holds.
    let cols = d + r;
    let forbidden: i64 = -((miss_cost * COST_SCALE) as i64 + 1) * (cols as i64 + 1);
    let miss = -((miss_cost * COST_SCALE).round() as i64);
    let mut m = Matrix::new(r, cols, forbidden);
    for row in 0..r {
        m[(row, d + row)] = miss;
    }
    for &k in &c.pairs {
        let p = pairs[k];
        let (Ok(row), Ok(col)) = (
            c.tracks.binary_search(&p.track),
            c.detections.binary_search(&p.detection),
        ) else {
            continue;
        };
        m[(row, col)] = -((p.cost.clamp(0.0, miss_cost) * COST_SCALE).round() as i64);
    }
    let (_, assignment) = kuhn_munkres(&m);
    for (row, &col) in assignment.iter().enumerate() {
        if col < d && m[(row, col)] > forbidden {
            out[c.tracks[row]] = Some(c.detections[col]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(track: usize, detection: usize, cost: f64) -> Gated {
        Gated {
            track,
            detection,
            cost,
        }
    }

    #[test]
    fn gnn_beats_greedy_on_the_textbook_case() {
        // Greedy takes (0,0) at 1.0 and leaves track 1 with nothing; GNN pairs (0,1), (1,0).
        let pairs = [g(0, 0, 1.0), g(0, 1, 2.0), g(1, 0, 1.5)];
        assert_eq!(nearest_neighbour(2, 2, &pairs), vec![Some(0), None]);
        assert_eq!(
            global_nearest_neighbour(2, 2, &pairs, 9.21),
            vec![Some(1), Some(0)]
        );
    }

    #[test]
    fn gnn_leaves_a_track_unassigned_when_that_is_cheaper() {
        // Pairing (1,0) at 9.0 would force track 0 onto nothing: 9.0 + 9.21 > 0.5 + 9.21.
        let pairs = [g(0, 0, 0.5), g(1, 0, 9.0)];
        assert_eq!(
            global_nearest_neighbour(2, 1, &pairs, 9.21),
            vec![Some(0), None]
        );
    }

    #[test]
    fn independent_clusters_and_empty_input() {
        let pairs = [g(0, 2, 1.0), g(2, 0, 0.1), g(2, 1, 0.2), g(3, 1, 0.1)];
        let a = global_nearest_neighbour(4, 3, &pairs, 9.21);
        assert_eq!(a, vec![Some(2), None, Some(0), Some(1)]);
        assert_eq!(
            global_nearest_neighbour(0, 0, &[], 9.21),
            Vec::<Option<usize>>::new()
        );
        assert_eq!(nearest_neighbour(2, 0, &[]), vec![None, None]);
    }
}
