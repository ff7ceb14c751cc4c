//! The optimiser's inputs as a compact text sequence (keypoints, odometry, descriptors, ground
//! truth per frame), replayed through a [`LoopCloser`] without the pipeline, and loop edges
//! scored against ground truth. `examples/loop_closure_offline.rs` writes a sequence from a
//! run's recording; the tests replay small ones.
//!
//! Lines: `K stamp x y x y ...` (keypoints in `base_link`), `O from to dx dy dyaw x y yaw
//! c0 .. c8` (an odometry step), `D stamp d0 .. dn` (the DSP descriptor), `G stamp x y yaw`
//! (ground truth). Frames appear in the order the optimiser took them.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::OdometryStep;
use egoradar_types::Se2;
use serde::Serialize;

use crate::closure::{AcceptedLoop, ClosureConfig, ClosureCounts, LoopCloser, LoopKind};
use crate::OptimiserError;

/// One input record.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Keypoints(u64, Vec<[f64; 2]>),
    Odometry(OdometryStep),
    Descriptor(u64, Vec<f32>),
    GroundTruth(u64, Se2),
}

/// Format records as the sequence text.
pub fn format_sequence(records: &[Record]) -> String {
    let mut s = String::new();
    for r in records {
        match r {
            Record::Keypoints(t, pts) => {
                let _ = write!(s, "K {t}");
                for p in pts {
                    let _ = write!(s, " {:.3} {:.3}", p[0], p[1]);
                }
            }
            Record::Odometry(o) => {
                let _ = write!(
                    s,
                    "O {} {} {:.6} {:.6} {:.7} {:.6} {:.6} {:.7}",
                    o.from_stamp_ns,
                    o.to_stamp_ns,
                    o.dx_m,
                    o.dy_m,
                    o.dyaw_rad,
                    o.x_m,
                    o.y_m,
                    o.yaw_rad
                );
                for c in o.covariance {
                    let _ = write!(s, " {c:.4e}");
                }
            }
            Record::Descriptor(t, d) => {
                let _ = write!(s, "D {t}");
                for v in d {
                    let _ = write!(s, " {v:.5}");
                }
            }
            Record::GroundTruth(t, p) => {
                let _ = write!(s, "G {t} {:.5} {:.5} {:.7}", p.x, p.y, p.yaw);
            }
        }
        s.push('\n');
    }
    s
}

/// Parse the sequence text; a malformed line is an error naming it.
pub fn parse_sequence(text: &str) -> Result<Vec<Record>, OptimiserError> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let bad = |why: &str| OptimiserError::Config(format!("sequence line {}: {why}", n + 1));
        let mut it = line.split_ascii_whitespace();
        let Some(tag) = it.next() else { continue };
        let stamp: u64 = it
            .next()
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| bad("no stamp"))?;
        let rest: Vec<f64> = it
            .map(|v| v.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad("not a number"))?;
        out.push(match tag {
            "K" if rest.len().is_multiple_of(2) => {
                Record::Keypoints(stamp, rest.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
            }
            "O" if rest.len() == 16 => {
                let mut covariance = [0.0; 9];
                covariance.copy_from_slice(&rest[7..16]);
                Record::Odometry(OdometryStep {
                    from_stamp_ns: stamp,
                    to_stamp_ns: rest[0] as u64,
                    dx_m: rest[1],
                    dy_m: rest[2],
                    dyaw_rad: rest[3],
                    covariance,
                    x_m: rest[4],
                    y_m: rest[5],
                    yaw_rad: rest[6],
                    ..OdometryStep::default()
                })
            }
            "D" => Record::Descriptor(stamp, rest.iter().map(|v| *v as f32).collect()),
            "G" if rest.len() == 3 => {
                Record::GroundTruth(stamp, Se2::new(rest[0], rest[1], rest[2]))
            }
            _ => return Err(bad("unknown record or wrong field count")),
        });
    }
    Ok(out)
}

/// What a replay gives.
#[derive(Debug, Clone, Serialize)]
pub struct OfflineResult {
    pub frames: usize,
    /// RMS yaw error against ground truth (unaligned: both start at the first pose), deg.
    pub ate_yaw_odometry_deg: f64,
    pub ate_yaw_deg: f64,
    pub counts: ClosureCounts,
    pub score: LoopScore,
    #[serde(skip)]
    pub loops: Vec<AcceptedLoop>,
    /// The graph after the final optimisation, as g2o text.
    #[serde(skip)]
    pub g2o: String,
    /// What the loop closer said about each candidate, in order.
    #[serde(skip)]
    pub notes: Vec<String>,
    /// The stamps of the graph's vertices, in the loop detectors' frame order.
    #[serde(skip)]
    pub stamps: Vec<u64>,
}

/// The ground-truth pose of each stamp in `records`.
pub fn ground_truth(records: &[Record]) -> BTreeMap<u64, Se2> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::GroundTruth(t, p) => Some((*t, *p)),
            _ => None,
        })
        .collect()
}

/// Replay `records` through a fresh [`LoopCloser`], the way the optimiser process does (each
/// batch of one frame's inputs, then loop closing), and score the result.
pub fn replay(records: &[Record], cfg: &ClosureConfig) -> Result<OfflineResult, OptimiserError> {
    let mut lc = LoopCloser::new(cfg.clone())?;
    let gt = ground_truth(records);
    let mut loops = Vec::new();
    let mut notes = Vec::new();
    for r in records {
        match r {
            Record::Keypoints(t, p) => lc.add_keypoints(*t, p.clone()),
            Record::Odometry(o) => {
                lc.add_odometry(o)?;
                loops.extend(lc.close(true)?);
                notes.append(&mut lc.notes);
            }
            Record::Descriptor(t, d) => {
                lc.add_descriptor(*t, d.clone());
                loops.extend(lc.close(true)?);
                notes.append(&mut lc.notes);
            }
            Record::GroundTruth(..) => {}
        }
    }
    // What the last calls left waiting.
    while lc.pending() > 0 {
        let before = lc.pending();
        loops.extend(lc.close(true)?);
        notes.append(&mut lc.notes);
        if lc.pending() == before {
            break;
        }
    }
    lc.graph_mut().optimise()?;
    let g = lc.graph();
    let stamps = g.stamps();
    let yaw_rms = |poses: &[Se2]| {
        let (mut sq, mut n) = (0.0, 0usize);
        let first = stamps.first().and_then(|s| gt.get(s)).copied();
        let (Some(g0), Some(e0)) = (first, poses.first().copied()) else {
            return f64::NAN;
        };
        for (s, e) in stamps.iter().zip(poses) {
            if let Some(p) = gt.get(s) {
                let d = wrap_angle((e.yaw - e0.yaw) - (p.yaw - g0.yaw));
                sq += d * d;
                n += 1;
            }
        }
        (sq / n.max(1) as f64).sqrt().to_degrees()
    };
    let est: Vec<Se2> = g.graph().vertices.iter().map(|v| v.pose).collect();
    let odo: Vec<Se2> = g
        .odometry_trajectory()
        .iter()
        .map(|p| Se2::new(p.x_m, p.y_m, p.yaw_rad))
        .collect();
    let truth: Vec<Option<Se2>> = stamps.iter().map(|s| gt.get(s).copied()).collect();
    let score = score_loops(&loops, stamps, &truth, &ScoreConfig::default());
    Ok(OfflineResult {
        frames: stamps.len(),
        ate_yaw_odometry_deg: yaw_rms(&odo),
        ate_yaw_deg: yaw_rms(&est),
        counts: lc.counts(),
        score,
        loops,
        g2o: g.to_g2o(),
        notes,
        stamps: stamps.to_vec(),
    })
}

/// How loop edges are judged against ground truth.
#[derive(Debug, Clone, Copy)]
pub struct ScoreConfig {
    /// A loop edge is true when its measurement is within these of the ground-truth relative
    /// pose of its two frames, m and deg.
    pub max_error_m: f64,
    pub max_error_deg: f64,
    /// A revisit: a frame within `radius_m` of a frame at least `min_gap` frames older, with
    /// the heading within `max_yaw_deg` of the same or of the opposite one.
    pub radius_m: f64,
    pub max_yaw_deg: f64,
    pub min_gap: usize,
    /// Revisit frames closer than this in time make one revisit episode, frames; an episode is
    /// found when a true loop edge's newer frame lies in it (or this close to it).
    pub episode_gap: usize,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        Self {
            max_error_m: 0.5,
            max_error_deg: 3.0,
            radius_m: 1.5,
            max_yaw_deg: 20.0,
            min_gap: 100,
            episode_gap: 10,
        }
    }
}

/// Precision (true loop edges among those accepted) and recall (revisit episodes with a true
/// edge), per direction.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LoopScore {
    pub edges: usize,
    pub true_edges: usize,
    pub precision: f64,
    /// Revisit episodes (same direction, reverse direction) and those found.
    pub episodes_same: usize,
    pub episodes_reverse: usize,
    pub found_same: usize,
    pub found_reverse: usize,
    pub recall: f64,
    /// The worst and the mean edge error against ground truth, m and deg.
    pub worst_error_m: f64,
    pub worst_error_deg: f64,
    pub mean_error_m: f64,
    pub mean_error_deg: f64,
}

/// Score loop edges (`from`/`to` stamps and measured pose) against ground truth per vertex.
pub fn score_loops(
    loops: &[AcceptedLoop],
    stamps: &[u64],
    truth: &[Option<Se2>],
    cfg: &ScoreConfig,
) -> LoopScore {
    let index: BTreeMap<u64, usize> = stamps.iter().enumerate().map(|(i, s)| (*s, i)).collect();
    let mut s = LoopScore::default();
    let mut true_queries = Vec::new();
    let mut scored = 0usize;
    for l in loops {
        s.edges += 1;
        let c = &l.closure;
        let (Some(&a), Some(&b)) = (index.get(&c.from_stamp_ns), index.get(&c.to_stamp_ns)) else {
            continue;
        };
        let (Some(ga), Some(gb)) = (truth[a], truth[b]) else {
            continue;
        };
        let rel = ga.inverse().compose(&gb);
        let err = rel.inverse().compose(&Se2::new(c.dx_m, c.dy_m, c.dyaw_rad));
        let (em, ed) = (err.x.hypot(err.y), wrap_angle(err.yaw).abs().to_degrees());
        s.worst_error_m = s.worst_error_m.max(em);
        s.worst_error_deg = s.worst_error_deg.max(ed);
        s.mean_error_m += em;
        s.mean_error_deg += ed;
        scored += 1;
        if em <= cfg.max_error_m && ed <= cfg.max_error_deg {
            s.true_edges += 1;
            true_queries.push(b);
        }
    }
    if scored > 0 {
        s.mean_error_m /= scored as f64;
        s.mean_error_deg /= scored as f64;
    }
    s.precision = if s.edges == 0 {
        1.0
    } else {
        s.true_edges as f64 / s.edges as f64
    };
    // Revisit frames and their episodes, per direction.
    let n = truth.len();
    let mut kind = vec![0u8; n]; // 1 same direction, 2 reverse
    for q in 0..n {
        let Some(p) = truth[q] else { continue };
        for o in truth[..q.saturating_sub(cfg.min_gap.saturating_sub(1))]
            .iter()
            .flatten()
        {
            if (p.x - o.x).hypot(p.y - o.y) > cfg.radius_m {
                continue;
            }
            let d = wrap_angle(p.yaw - o.yaw).abs().to_degrees();
            if d <= cfg.max_yaw_deg {
                kind[q] = 1;
                break;
            }
            if 180.0 - d <= cfg.max_yaw_deg {
                kind[q] = 2;
            }
        }
    }
    let mut q = 0;
    while q < n {
        if kind[q] == 0 {
            q += 1;
            continue;
        }
        let k = kind[q];
        let start = q;
        let mut end = q;
        while q < n && (kind[q] == k || (kind[q] == 0 && q - end <= cfg.episode_gap)) {
            if kind[q] == k {
                end = q;
            }
            q += 1;
        }
        let found = true_queries
            .iter()
            .any(|&b| b + cfg.episode_gap >= start && b <= end + cfg.episode_gap);
        match k {
            1 => {
                s.episodes_same += 1;
                s.found_same += usize::from(found);
            }
            _ => {
                s.episodes_reverse += 1;
                s.found_reverse += usize::from(found);
            }
        }
        q = end + 1;
    }
    let episodes = s.episodes_same + s.episodes_reverse;
    s.recall = if episodes == 0 {
        1.0
    } else {
        (s.found_same + s.found_reverse) as f64 / episodes as f64
    };
    s
}

/// A loop's kind as a short word, for tables.
pub fn kind_name(k: LoopKind) -> &'static str {
    match k {
        LoopKind::Seed => "seed",
        LoopKind::Place => "place",
        LoopKind::PlaceReverse => "reverse",
    }
}
