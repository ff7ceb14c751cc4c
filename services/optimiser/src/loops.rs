//! Incremental loop detection from per-frame descriptors (seed 001 §2.4): similarity
//! δ = 1 − cos, thresholded, and loops found as runs of consecutive matches on the
//! sub-diagonals of the similarity matrix: frames i, i+1, ... matching j, j+1, ... at a constant
//! offset k = i − j. Only O(N) state is kept: the unit descriptors, and per offset the length of
//! the run that ends at the newest frame. Each new frame costs one pass of dot products over
//! the contiguous history, O(N·d).

use std::collections::VecDeque;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::OptimiserError;

/// Parameters of the loop detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoopDetectorConfig {
    /// Descriptor length.
    pub dim: usize,
    /// Two frames match when δ = 1 − cos < threshold.
    pub threshold: f32,
    /// Consecutive matches on one sub-diagonal that make a loop (seed 001: 50).
    pub min_run: usize,
    /// The newest `min_gap` frames are not candidates (neighbours always look alike).
    pub min_gap: usize,
    /// A run keeps yielding a candidate every `emit_every` frames after reaching `min_run`;
    /// 0 yields one candidate per run.
    pub emit_every: usize,
    /// A run within this many offsets of one that yielded a candidate in the last `min_run`
    /// frames is the same revisit seen at a slightly different speed, and is suppressed.
    pub suppress_radius: usize,
    /// Threads for the dot products: 1 sequential, 0 all of rayon's.
    pub threads: usize,
    /// Also look for runs on the anti-diagonals: frames i, i+1, ... matching j, j−1, ...,
    /// a place passed again in the reverse direction (needs a descriptor that does not
    /// depend on the heading, see [`crate::closure`]).
    pub reverse: bool,
}

impl Default for LoopDetectorConfig {
    fn default() -> Self {
        Self {
            dim: 32,
            threshold: 0.1,
            min_run: 50,
            min_gap: 100,
            emit_every: 25,
            suppress_radius: 5,
            threads: 1,
            reverse: false,
        }
    }
}

impl LoopDetectorConfig {
    fn validate(&self) -> Result<(), OptimiserError> {
        let bad = |m: &str| Err(OptimiserError::Config(m.to_string()));
        if self.dim == 0 {
            return bad("loop detector: dim must be positive");
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0 && self.threshold <= 2.0) {
            return bad("loop detector: threshold must be in (0, 2]");
        }
        if self.min_run == 0 {
            return bad("loop detector: min_run must be positive");
        }
        if self.min_gap == 0 {
            return bad("loop detector: min_gap must be positive (a frame always matches itself)");
        }
        Ok(())
    }
}

/// A loop candidate: frame `query` (newer) looks like frame `matched` (older), in the middle
/// of a run of `run_length` consecutive matches. To be verified by scan matching.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopCandidate {
    pub query: usize,
    pub matched: usize,
    pub query_stamp_ns: u64,
    pub matched_stamp_ns: u64,
    /// Offset of the sub-diagonal, `query − matched`.
    pub offset: usize,
    /// First and last newer frame of the run so far.
    pub run_start: usize,
    pub run_end: usize,
    pub run_length: usize,
    /// δ of the pair, and its mean over the run.
    pub similarity: f32,
    pub mean_similarity: f32,
    /// A run on an anti-diagonal (the place passed in the reverse direction); `offset` is
    /// then the anti-diagonal's index, `query + matched`.
    #[serde(default)]
    pub reverse: bool,
}

/// δ = 1 − cos(a, b); 1 when either vector is zero or not finite (they match nothing).
pub fn cosine_distance(a: &[f32], b: &[f32]) -> f32 {
    let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        ab += f64::from(*x) * f64::from(*y);
        aa += f64::from(*x) * f64::from(*x);
        bb += f64::from(*y) * f64::from(*y);
    }
    let d = (aa * bb).sqrt();
    if !(d.is_finite() && d > 0.0 && ab.is_finite()) {
        return 1.0;
    }
    (1.0 - ab / d) as f32
}

/// The unit vector of `v`, or zeros when it has no direction (zero, NaN or infinite).
fn normalise(v: &[f32], out: &mut [f32]) -> bool {
    let n2: f64 = v.iter().map(|x| f64::from(*x) * f64::from(*x)).sum();
    if !(n2.is_finite() && n2 > 0.0) {
        out.fill(0.0);
        return false;
    }
    let inv = (1.0 / n2.sqrt()) as f32;
    for (o, x) in out.iter_mut().zip(v) {
        *o = x * inv;
    }
    true
}

/// Dot products of `q` with every `d`-long row of `rows`, into `out`. Eight independent
/// accumulators let the compiler keep the loop in SIMD registers.
fn dots(q: &[f32], rows: &[f32], d: usize, out: &mut [f32]) {
    if d == 32 {
        let q: &[f32; 32] = q.try_into().unwrap_or(&[0.0; 32]);
        for (o, r) in out.iter_mut().zip(rows.chunks_exact(32)) {
            let mut acc = [0.0f32; 8];
            for c in 0..4 {
                for l in 0..8 {
                    acc[l] += q[8 * c + l] * r[8 * c + l];
                }
            }
            *o = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        }
    } else {
        for (o, r) in out.iter_mut().zip(rows.chunks_exact(d)) {
            let mut acc = [0.0f32; 8];
            let (qc, qr) = q.split_at(d - d % 8);
            let (rc, rr) = r.split_at(d - d % 8);
            for (a, b) in qc.chunks_exact(8).zip(rc.chunks_exact(8)) {
                for l in 0..8 {
                    acc[l] += a[l] * b[l];
                }
            }
            let tail: f32 = qr.iter().zip(rr).map(|(a, b)| a * b).sum();
            *o = acc.iter().sum::<f32>() + tail;
        }
    }
}

/// Per-offset run state shared by the incremental detector and the offline matrix scan.
#[derive(Debug, Clone, Default)]
struct Runs {
    /// Indexed by offset k: length of the current run of matches ending at the newest frame.
    len: Vec<u32>,
    /// Indexed by offset k: Σ δ over that run.
    sum: Vec<f32>,
    /// Offsets that yielded a candidate recently: (frame, offset).
    recent: VecDeque<(usize, usize)>,
    /// The same per anti-diagonal, indexed by s = t + j.
    anti_len: Vec<u32>,
    anti_sum: Vec<f32>,
    anti_recent: VecDeque<(usize, usize)>,
}

/// One cell of a run of matches: `dl` below the threshold extends the run (length `len`, Σδ
/// `sum`), else breaks it. `Some((length, mean δ))` when the run yields a candidate now: at
/// `min_run`, then every `emit_every` frames (0: once).
fn extend_run(
    len: &mut u32,
    sum: &mut f32,
    dl: f32,
    cfg: &LoopDetectorConfig,
) -> Option<(usize, f32)> {
    if dl >= cfg.threshold {
        (*len, *sum) = (0, 0.0);
        return None;
    }
    *len += 1;
    *sum += dl;
    let extra = len.checked_sub(cfg.min_run as u32)? as usize;
    let due = if cfg.emit_every == 0 {
        extra == 0
    } else {
        extra.is_multiple_of(cfg.emit_every)
    };
    due.then(|| (*len as usize, *sum / *len as f32))
}

/// Of the runs that fire at frame `t` (diagonal or anti-diagonal index, length, mean δ), the
/// longest of each bundle of neighbouring ones, and none near one that fired within the last
/// `min_run` frames (`recent`: (frame, index), updated with those kept).
fn keep_distinct(
    mut fire: Vec<(usize, usize, f32)>,
    recent: &mut VecDeque<(usize, usize)>,
    t: usize,
    cfg: &LoopDetectorConfig,
) -> Vec<(usize, usize, f32)> {
    if fire.is_empty() {
        return fire;
    }
    while recent.front().is_some_and(|&(f, _)| f + cfg.min_run <= t) {
        recent.pop_front();
    }
    // Longest runs first, so that the best of a bundle of neighbouring offsets survives.
    fire.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.total_cmp(&b.2)));
    let mut kept: Vec<(usize, usize, f32)> = Vec::new();
    for (k, l, m) in fire {
        let near = recent
            .iter()
            .any(|&(_, rk)| rk != k && rk.abs_diff(k) <= cfg.suppress_radius)
            || kept
                .iter()
                .any(|&(kk, _, _)| kk.abs_diff(k) <= cfg.suppress_radius);
        if !near {
            kept.push((k, l, m));
        }
    }
    recent.extend(kept.iter().map(|&(k, _, _)| (t, k)));
    kept
}

impl Runs {
    /// Update with the distances `delta[j]` of frame `t` to frames `j = 0..delta.len()`, and
    /// return the (offset, run length, mean δ) of runs that yield a candidate now.
    fn update(
        &mut self,
        t: usize,
        delta: &[f32],
        cfg: &LoopDetectorConfig,
    ) -> Vec<(usize, usize, f32)> {
        if self.len.len() < t + 1 {
            self.len.resize(t + 1, 0);
            self.sum.resize(t + 1, 0.0);
        }
        let mut fire = Vec::new();
        // Offsets t − j for j = 0..delta.len(), i.e. the high offsets, walked in reverse.
        let lo = t + 1 - delta.len();
        let len = &mut self.len[lo..=t];
        let sum = &mut self.sum[lo..=t];
        for ((l, s), (j, &dl)) in len
            .iter_mut()
            .rev()
            .zip(sum.iter_mut().rev())
            .zip(delta.iter().enumerate())
        {
            if let Some((run, mean)) = extend_run(l, s, dl, cfg) {
                fire.push((t - j, run, mean));
            }
        }
        // Offsets below `lo` (the newest frames) never match: their runs stay broken.
        keep_distinct(fire, &mut self.recent, t, cfg)
    }

    /// Update the anti-diagonal runs with frame `t`'s distances (as for [`Self::update`]):
    /// the run through (t, j) continues the one through (t − 1, j + 1). Returns the
    /// (anti-diagonal t + j, run length, mean δ) of the runs that yield a candidate now.
    fn update_anti(
        &mut self,
        t: usize,
        delta: &[f32],
        cfg: &LoopDetectorConfig,
    ) -> Vec<(usize, usize, f32)> {
        let top = t + delta.len();
        if self.anti_len.len() < top + 1 {
            self.anti_len.resize(top + 1, 0);
            self.anti_sum.resize(top + 1, 0.0);
        }
        let mut fire = Vec::new();
        for (j, &dl) in delta.iter().enumerate() {
            let s = t + j;
            let (l, sm) = (&mut self.anti_len[s], &mut self.anti_sum[s]);
            if let Some((run, mean)) = extend_run(l, sm, dl, cfg) {
                fire.push((s, run, mean));
            }
        }
        // The anti-diagonal below t (pairs with j < 0) is gone: its run cannot continue.
        if let Some(l) = self.anti_len.get_mut(t.wrapping_sub(1)) {
            *l = 0;
        }
        keep_distinct(fire, &mut self.anti_recent, t, cfg)
    }
}

/// The incremental loop detector.
#[derive(Debug, Clone)]
pub struct LoopDetector {
    cfg: LoopDetectorConfig,
    /// Unit descriptors, `dim` floats per frame, contiguous.
    unit: Vec<f32>,
    stamps: Vec<u64>,
    runs: Runs,
    dot: Vec<f32>,
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl LoopDetector {
    pub fn new(cfg: LoopDetectorConfig) -> Result<Self, OptimiserError> {
        cfg.validate()?;
        let pool = if cfg.threads == 1 {
            None
        } else {
            Some(std::sync::Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(cfg.threads)
                    .build()
                    .map_err(|e| OptimiserError::Config(format!("loop detector threads: {e}")))?,
            ))
        };
        Ok(Self {
            cfg,
            unit: Vec::new(),
            stamps: Vec::new(),
            runs: Runs::default(),
            dot: Vec::new(),
            pool,
        })
    }

    pub fn config(&self) -> &LoopDetectorConfig {
        &self.cfg
    }

    /// Frames seen so far.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// Stamp of frame `i`.
    pub fn stamp(&self, i: usize) -> Option<u64> {
        self.stamps.get(i).copied()
    }

    /// Add the next frame's descriptor and return the loop candidates it completes.
    ///
    /// A descriptor of the wrong length, or one with no direction (all zeros, NaN), is an
    /// error, but the frame is still recorded, as matching nothing, so that frame indices stay
    /// aligned with the caller's frames.
    pub fn push(
        &mut self,
        stamp_ns: u64,
        descriptor: &[f32],
    ) -> Result<Vec<LoopCandidate>, OptimiserError> {
        let d = self.cfg.dim;
        let t = self.stamps.len();
        let start = self.unit.len();
        self.unit.resize(start + d, 0.0);
        self.stamps.push(stamp_ns);
        let problem = if descriptor.len() != d {
            Some(format!(
                "frame {t}: descriptor has {} elements, expected {d}",
                descriptor.len()
            ))
        } else if !normalise(descriptor, &mut self.unit[start..]) {
            Some(format!("frame {t}: descriptor is zero or not finite"))
        } else {
            None
        };
        // Frames j ≤ t − min_gap are candidates.
        let n_old = (t + 1).saturating_sub(self.cfg.min_gap);
        self.dot.resize(n_old, 0.0);
        if n_old > 0 {
            let (hist, rest) = self.unit.split_at(n_old * d);
            let q = &rest[rest.len() - d..];
            match &self.pool {
                Some(pool) => {
                    let dot = &mut self.dot;
                    // Chunks large enough to amortise the fork-join.
                    let chunk = 4096;
                    pool.install(|| {
                        dot.par_chunks_mut(chunk)
                            .zip(hist.par_chunks(chunk * d))
                            .for_each(|(o, h)| dots(q, h, d, o));
                    });
                }
                None => dots(q, hist, d, &mut self.dot),
            }
            for v in &mut self.dot {
                *v = 1.0 - *v;
            }
        }
        let fired = self.runs.update(t, &self.dot, &self.cfg);
        let fired_anti = if self.cfg.reverse {
            self.runs.update_anti(t, &self.dot, &self.cfg)
        } else {
            Vec::new()
        };
        if let Some(p) = problem {
            return Err(OptimiserError::Descriptor(p));
        }
        let mut out: Vec<LoopCandidate> = fired
            .into_iter()
            .map(|(k, l, mean)| self.candidate(t, k, l, mean))
            .collect();
        for (s, l, mean) in fired_anti {
            // The middle of the run: the newer frame l/2 back, the older l/2 further on.
            let query = t - l / 2;
            let matched = s - query;
            if matched + self.cfg.min_gap > query {
                continue;
            }
            let mut c = self.pair(query, matched, mean);
            c.offset = s;
            c.run_start = t + 1 - l;
            c.run_end = t;
            c.run_length = l;
            c.reverse = true;
            out.push(c);
        }
        Ok(out)
    }

    /// Record a frame without comparing it with the history, e.g. to restore a saved history
    /// after a restart. Its runs start empty. A bad descriptor is recorded as matching nothing.
    pub fn preload(&mut self, stamp_ns: u64, descriptor: &[f32]) -> Result<(), OptimiserError> {
        let d = self.cfg.dim;
        let start = self.unit.len();
        self.unit.resize(start + d, 0.0);
        self.stamps.push(stamp_ns);
        if descriptor.len() != d {
            return Err(OptimiserError::Descriptor(format!(
                "descriptor has {} elements, expected {d}",
                descriptor.len()
            )));
        }
        if !normalise(descriptor, &mut self.unit[start..]) {
            return Err(OptimiserError::Descriptor(
                "descriptor is zero or not finite".into(),
            ));
        }
        Ok(())
    }

    fn candidate(&self, t: usize, k: usize, l: usize, mean: f32) -> LoopCandidate {
        let query = t - l / 2;
        let mut c = self.pair(query, query - k, mean);
        c.run_start = t + 1 - l;
        c.run_end = t;
        c.run_length = l;
        c
    }

    /// The candidate pairing frames `query` and `matched` (both recorded).
    fn pair(&self, query: usize, matched: usize, mean: f32) -> LoopCandidate {
        let d = self.cfg.dim;
        let a = &self.unit[query * d..(query + 1) * d];
        let b = &self.unit[matched * d..(matched + 1) * d];
        let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        LoopCandidate {
            query,
            matched,
            query_stamp_ns: self.stamps[query],
            matched_stamp_ns: self.stamps[matched],
            offset: query - matched,
            run_start: query,
            run_end: query,
            run_length: 1,
            similarity: 1.0 - dot,
            mean_similarity: mean,
            reverse: false,
        }
    }
}

/// The full similarity matrix δ(i, j), row-major n×n, for offline plots (seed 001 Fig. 4).
/// Refused beyond `max_frames` rows, since it grows as n².
pub fn similarity_matrix(
    descriptors: &[Vec<f32>],
    max_frames: usize,
) -> Result<Vec<f32>, OptimiserError> {
    let n = descriptors.len();
    if n > max_frames {
        return Err(OptimiserError::Config(format!(
            "similarity matrix of {n} frames refused (limit {max_frames}: it needs n² floats)"
        )));
    }
    let mut out = vec![0.0f32; n * n];
    out.par_chunks_mut(n.max(1))
        .enumerate()
        .for_each(|(i, row)| {
            for (j, v) in row.iter_mut().enumerate() {
                *v = cosine_distance(&descriptors[i], &descriptors[j]);
            }
        });
    Ok(out)
}

/// Scan a precomputed similarity matrix (row-major n×n) with the same run logic as the
/// incremental detector: rows in order, each against the columns at least `min_gap` older.
/// Stamps are the frame indices.
pub fn detect_in_matrix(
    matrix: &[f32],
    n: usize,
    cfg: &LoopDetectorConfig,
) -> Result<Vec<LoopCandidate>, OptimiserError> {
    cfg.validate()?;
    if matrix.len() != n * n {
        return Err(OptimiserError::Config(format!(
            "similarity matrix has {} entries, expected {n}×{n}",
            matrix.len()
        )));
    }
    let mut runs = Runs::default();
    let mut out = Vec::new();
    for t in 0..n {
        let n_old = (t + 1).saturating_sub(cfg.min_gap);
        let row = &matrix[t * n..t * n + n_old];
        for (k, l, mean) in runs.update(t, row, cfg) {
            let query = t - l / 2;
            let matched = query - k;
            out.push(LoopCandidate {
                query,
                matched,
                query_stamp_ns: query as u64,
                matched_stamp_ns: matched as u64,
                offset: k,
                run_start: t + 1 - l,
                run_end: t,
                run_length: l,
                similarity: matrix[query * n + matched],
                mean_similarity: mean,
                reverse: false,
            });
        }
    }
    Ok(out)
}

/// A naive detector with the same semantics, for the benchmark's baseline: it computes every
/// cosine from scratch (norms included, in f64) and re-walks each sub-diagonal back from the
/// newest frame to measure its run, so it costs O(N·d + N·L) per frame.
pub fn naive_runs(
    history: &[Vec<f32>],
    query: &[f32],
    cfg: &LoopDetectorConfig,
) -> Vec<(usize, usize)> {
    let t = history.len();
    let mut out = Vec::new();
    for j in 0..(t + 1).saturating_sub(cfg.min_gap) {
        let k = t - j;
        let mut l = 0;
        let mut a = Some(query);
        let (mut ai, mut bi) = (t, j);
        while let Some(av) = a {
            if cosine_distance(av, &history[bi]) >= cfg.threshold {
                break;
            }
            l += 1;
            if bi == 0 || ai == 0 || l >= cfg.min_run {
                break;
            }
            ai -= 1;
            bi -= 1;
            a = Some(&history[ai]);
        }
        if l >= cfg.min_run {
            out.push((k, l));
        }
    }
    out
}

/// How well the descriptor separates revisits from other places, against ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RevisitScore {
    /// Frame pairs at least `min_gap` frames apart that were scored.
    pub pairs: u64,
    /// Of them, true revisits (ground-truth poses within the radius and yaw).
    pub revisits: u64,
    /// Pairs with δ below the threshold, and of those the true revisits.
    pub matches: u64,
    pub true_matches: u64,
    /// true_matches / matches (1 when nothing matched) and true_matches / revisits (1 when
    /// there was nothing to find).
    pub precision: f64,
    pub recall: f64,
    /// Area under the precision–recall curve over all thresholds (mean precision at each
    /// true revisit ranked by δ): the descriptor's quality independent of the threshold.
    pub average_precision: f64,
}

/// Precision and recall of "δ(i, j) < `threshold`" as a detector of true revisits, over every
/// pair of frames `min_gap` or more apart: a pair is a revisit when its ground-truth poses
/// (x, y, yaw) are within `radius_m` and `max_yaw_rad`. Frame pairs, not loops: this scores the
/// descriptor, before the run rule and the scan-match verification that build loops from it.
pub fn revisit_precision_recall(
    descriptors: &[&[f32]],
    poses: &[[f64; 3]],
    threshold: f32,
    min_gap: usize,
    radius_m: f64,
    max_yaw_rad: f64,
) -> Result<RevisitScore, OptimiserError> {
    if descriptors.len() != poses.len() {
        return Err(OptimiserError::Config(format!(
            "revisit score: {} descriptors but {} poses",
            descriptors.len(),
            poses.len()
        )));
    }
    let n = descriptors.len();
    // (δ, revisit) of every pair; δ ranks them for the average precision.
    let mut scored: Vec<(f32, bool)> = Vec::new();
    for i in 0..n {
        for j in (i + min_gap.max(1))..n {
            let (a, b) = (&poses[i], &poses[j]);
            let dyaw = (b[2] - a[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let revisit = (b[0] - a[0]).hypot(b[1] - a[1]) <= radius_m && dyaw.abs() <= max_yaw_rad;
            scored.push((cosine_distance(descriptors[i], descriptors[j]), revisit));
        }
    }
    let revisits = scored.iter().filter(|p| p.1).count() as u64;
    let matches = scored.iter().filter(|p| p.0 < threshold).count() as u64;
    let true_matches = scored.iter().filter(|p| p.0 < threshold && p.1).count() as u64;
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut hits, mut precision_sum) = (0u64, 0.0f64);
    for (rank, p) in scored.iter().enumerate() {
        if p.1 {
            hits += 1;
            precision_sum += hits as f64 / (rank + 1) as f64;
        }
    }
    let ratio = |a: f64, b: u64| if b == 0 { 1.0 } else { a / b as f64 };
    Ok(RevisitScore {
        pairs: scored.len() as u64,
        revisits,
        matches,
        true_matches,
        precision: ratio(true_matches as f64, matches),
        recall: ratio(true_matches as f64, revisits),
        average_precision: ratio(precision_sum, revisits),
    })
}
