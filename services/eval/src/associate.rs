//! Timestamp association as evo does it (`matching_time_indices`): every pose of the shorter
//! trajectory is paired with the nearest-in-time pose of the longer one, if within the
//! maximum difference. Unmatched poses (dropped frames) are simply absent.

use egoradar_types::TumPose;

/// Pairs (index into `gt`, index into `est`), in increasing time. Inputs must be sorted by
/// time (see [`sorted`]).
pub fn associate(gt: &[TumPose], est: &[TumPose], max_diff_ns: u64) -> Vec<(usize, usize)> {
    let gt_is_shorter = gt.len() <= est.len();
    let (short, long) = if gt_is_shorter { (gt, est) } else { (est, gt) };
    let mut out = Vec::with_capacity(short.len());
    for (i, p) in short.iter().enumerate() {
        let Some(j) = nearest(long, p.stamp_ns) else {
            continue;
        };
        if long[j].stamp_ns.abs_diff(p.stamp_ns) <= max_diff_ns {
            out.push(if gt_is_shorter { (i, j) } else { (j, i) });
        }
    }
    out
}

/// Index of the pose nearest in time to `t` in a time-sorted slice (earlier on ties).
fn nearest(poses: &[TumPose], t: u64) -> Option<usize> {
    if poses.is_empty() {
        return None;
    }
    let k = poses.partition_point(|p| p.stamp_ns < t);
    if k == 0 {
        return Some(0);
    }
    if k == poses.len() {
        return Some(k - 1);
    }
    let (a, b) = (t - poses[k - 1].stamp_ns, poses[k].stamp_ns - t);
    Some(if a <= b { k - 1 } else { k })
}

/// The poses ordered by time (stable, so equal stamps keep their file order).
pub fn sorted(poses: &[TumPose]) -> Vec<TumPose> {
    let mut v = poses.to_vec();
    v.sort_by_key(|p| p.stamp_ns);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(ms: u64) -> TumPose {
        TumPose {
            stamp_ns: ms * 1_000_000,
            x: ms as f64,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
        }
    }

    #[test]
    fn nearest_within_tolerance_and_missing_poses() {
        let gt: Vec<TumPose> = (0..10).map(|k| at(k * 100)).collect();
        // Estimates 3 ms late, with frames 4 and 7 missing, and one far off in time.
        let est: Vec<TumPose> = [0, 1, 2, 3, 5, 6, 8, 9]
            .iter()
            .map(|&k| at(k * 100 + 3))
            .chain(std::iter::once(at(2_000)))
            .collect();
        let pairs = associate(&gt, &est, 10_000_000);
        let gt_idx: Vec<usize> = pairs.iter().map(|p| p.0).collect();
        assert_eq!(gt_idx, vec![0, 1, 2, 3, 5, 6, 8, 9]);
        assert!(pairs
            .iter()
            .all(|&(g, e)| est[e].stamp_ns - gt[g].stamp_ns == 3_000_000));
        // A tolerance below the offset matches nothing.
        assert!(associate(&gt, &est, 2_000_000).is_empty());
        assert!(associate(&[], &est, 10_000_000).is_empty());
    }

    #[test]
    fn nearest_picks_the_closer_side() {
        let p = [at(0), at(100), at(200)];
        assert_eq!(nearest(&p, 140_000_000), Some(1));
        assert_eq!(nearest(&p, 160_000_000), Some(2));
        assert_eq!(nearest(&p, 150_000_000), Some(1));
        assert_eq!(nearest(&p, 900_000_000), Some(2));
    }
}
