//! Loop closing as the optimiser process runs it, as library code (the process, the offline
//! re-run `examples/loop_closure_offline.rs` and the tests drive the same [`LoopCloser`]).
//!
//! Two detectors propose loops:
//! - **seed 001's rule**: the DSP's range-ring descriptor of each frame, runs of 50 or more on
//!   the sub-diagonals of δ = 1 − cos, each candidate verified by ICP from the estimated
//!   relative pose ([`crate::verify`]).
//! - **places**: a descriptor of the place rather than of the view: the keypoints of the last
//!   `submap_frames` frames, placed around the current pose by the odometry, counted in range
//!   rings around it. Flying an aisle the other way, the same rings fill (what was ahead is
//!   now behind), so the descriptor does not depend on the heading and a reverse pass runs
//!   along an anti-diagonal of its δ matrix. Runs as short as `detector.min_run` frames
//!   propose candidates, on both diagonals, and geometry decides: the two local maps are
//!   registered over a window wide enough for the drift ([`crate::register`]), and the edge is
//!   accepted only when the match is good, unique (the identical neighbouring aisle or a
//!   shift by a rack bay scores clearly worse), agrees with the estimate within the drift, and
//!   is confirmed by the frame pairs around it along the run.

use std::collections::HashMap;

use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::{LoopClosure, OdometryStep};
use egoradar_types::Se2;
use serde::{Deserialize, Serialize};

use crate::loops::{LoopCandidate, LoopDetector, LoopDetectorConfig};
use crate::register::{all_positive, register, Registration, RegistrationConfig};
use crate::verify::{verify, Verification, Verified};
use crate::{Optimiser, OptimiserConfig, OptimiserError};

/// The place detector and its geometric verification.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlaceConfig {
    pub enabled: bool,
    /// Frames (before the current one) whose keypoints make a local map.
    pub submap_frames: usize,
    /// Radius of the place descriptor's rings around the pose, m (`detector.dim` rings).
    pub radius_m: f64,
    pub detector: LoopDetectorConfig,
    pub registration: RegistrationConfig,
    /// A candidate whose estimated relative pose is farther than this is not registered, m.
    pub max_estimated_distance_m: f64,
    /// Acceptance: the mean likelihood of the newer map's points at the match, at least ...
    pub min_score: f64,
    /// ... the second peak (away from the best) at most this share of the best ...
    pub max_ambiguity: f64,
    /// ... at least this many inliers ...
    pub min_inliers: usize,
    /// ... and within this of the estimated relative pose (the odometry's drift), m and deg.
    /// On warehouse flight 1 (seed 1) a match one aisle off (3.5 m) but shifted by 1.25 m
    /// passed 1.5 m and ambiguity 0.85; true edges there corrected the estimate by ≤ 0.41 m.
    pub max_translation_disagreement_m: f64,
    pub max_yaw_disagreement_deg: f64,
    /// The frame pairs `consistency_step` and 2 × `consistency_step` frames back along the
    /// run must register too, to the same correction of the estimate within these, m and deg.
    pub consistency_step: usize,
    pub consistency_m: f64,
    pub consistency_deg: f64,
    /// Standard deviations of an accepted edge, m and deg.
    pub sigma_m: f64,
    pub sigma_deg: f64,
    /// Candidates registered per frame at most (the longest runs first): a bounded cost per
    /// frame whatever the descriptor proposes.
    pub max_registrations_per_frame: usize,
    pub aisle: AisleConfig,
}

/// A match that is ambiguous only along an aisle still fixes the heading and the offset
/// across the aisle.
///
/// Why: in aisles of identical rack bays a place registered again peaks once per bay along
/// the aisle, at one heading and one lateral offset; which peak is best also depends on the
/// viewpoint (from the other way round the radar sees the other end of each bay first), so
/// on warehouse flight 2 the best peak was 0.9–1.8 m along the aisle from the truth while
/// the odometry's estimate was within 0.2 m. Refusing such a match (as ambiguous) throws away
/// a heading measured to a degree; accepting its translation along the aisle would be wrong.
/// So the edge keeps the measured heading and cross-aisle offset, takes the estimate's
/// position along the aisle, and says so in its covariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AisleConfig {
    pub enabled: bool,
    /// The older local map is an aisle when its points spread this many times more along
    /// their principal axis than across it.
    pub min_elongation: f64,
    /// The second peak lies along that axis: within this of the line through the best one,
    /// m, and at its heading within this, deg.
    pub max_across_m: f64,
    pub max_yaw_deg: f64,
    /// The edge's standard deviations along the aisle, m (a few bays), and in heading, deg
    /// (twice a whole match's: where the view repeats along the aisle, which end of a bay
    /// the radar sees first also tilts the map a little; such edges on warehouse flight 2
    /// were up to 1.7° off).
    pub sigma_along_m: f64,
    pub sigma_deg: f64,
}

impl Default for AisleConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_elongation: 1.5,
            max_across_m: 0.2,
            max_yaw_deg: 1.0,
            sigma_along_m: 2.0,
            sigma_deg: 1.5,
        }
    }
}

/// What a place registration fixes: the whole relative pose, or only the heading and the
/// offset across an aisle (`along`: the aisle's unit direction in the older frame).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fixes {
    Pose,
    AcrossAisle { along: [f64; 2] },
}

impl Fixes {
    /// The part of a translation (older frame) that the registration measures.
    fn measured(&self, d: [f64; 2]) -> [f64; 2] {
        match self {
            Fixes::Pose => d,
            Fixes::AcrossAisle { along: a } => {
                let t = d[0] * a[0] + d[1] * a[1];
                [d[0] - t * a[0], d[1] - t * a[1]]
            }
        }
    }
}

/// The unit principal axis of `points`, when they spread `min_elongation` times more along it
/// than across it.
fn aisle_axis(points: &[[f64; 2]], min_elongation: f64) -> Option<[f64; 2]> {
    let n = points.len() as f64;
    if n < 3.0 {
        return None;
    }
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p[0] / n, y + p[1] / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let half_trace = 0.5 * (sxx + syy);
    let root = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    let (big, small) = (half_trace + root, half_trace - root);
    if !(small > 0.0 && big >= min_elongation.powi(2) * small) {
        return None;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some([angle.cos(), angle.sin()])
}

impl Default for PlaceConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            submap_frames: 40,
            radius_m: 8.0,
            detector: LoopDetectorConfig {
                dim: 32,
                threshold: 0.05,
                min_run: 5,
                min_gap: 100,
                emit_every: 10,
                suppress_radius: 8,
                threads: 1,
                reverse: true,
            },
            registration: RegistrationConfig::default(),
            max_estimated_distance_m: 4.0,
            min_score: 0.35,
            max_ambiguity: 0.8,
            min_inliers: 60,
            max_translation_disagreement_m: 0.75,
            max_yaw_disagreement_deg: 10.0,
            consistency_step: 3,
            consistency_m: 0.25,
            consistency_deg: 1.5,
            sigma_m: 0.1,
            sigma_deg: 0.75,
            max_registrations_per_frame: 2,
            aisle: AisleConfig::default(),
        }
    }
}

impl PlaceConfig {
    pub fn validate(&self) -> Result<(), String> {
        self.registration.validate()?;
        if self.submap_frames == 0 || !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err("place: submap_frames and radius_m must be positive".into());
        }
        all_positive(
            "place",
            &[
                ("sigma_m", self.sigma_m),
                ("sigma_deg", self.sigma_deg),
                ("consistency_m", self.consistency_m),
                ("consistency_deg", self.consistency_deg),
            ],
        )?;
        LoopDetector::new(self.detector).map_err(|e| e.to_string())?;
        let a = &self.aisle;
        all_positive(
            "place.aisle",
            &[
                ("min_elongation", a.min_elongation),
                ("max_across_m", a.max_across_m),
                ("max_yaw_deg", a.max_yaw_deg),
                ("sigma_along_m", a.sigma_along_m),
                ("sigma_deg", a.sigma_deg),
            ],
        )?;
        if a.min_elongation < 1.0 {
            return Err(format!(
                "place.aisle.min_elongation must be at least 1 (a ratio of spreads), got {}",
                a.min_elongation
            ));
        }
        Ok(())
    }
}

/// Where a loop came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LoopKind {
    /// Seed 001's rule on the DSP descriptor, verified by ICP.
    Seed,
    /// A place passed again in the same direction.
    Place,
    /// A place passed again in the reverse direction.
    PlaceReverse,
}

/// An accepted loop and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcceptedLoop {
    pub closure: LoopClosure,
    pub kind: LoopKind,
    pub run_length: usize,
}

/// Candidates proposed, rejected and accepted, per detector.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ClosureCounts {
    pub seed_candidates: u64,
    pub seed_accepted: u64,
    pub place_candidates: u64,
    pub place_registered: u64,
    pub place_accepted: u64,
    pub reverse_accepted: u64,
}

/// Settings of the [`LoopCloser`]: the optimiser process's section of a launch file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClosureConfig {
    pub loops: LoopDetectorConfig,
    pub verification: Verification,
    pub place: PlaceConfig,
    pub graph: OptimiserConfig,
    /// Frames [`LoopCloser::close`] takes per call at most (the rest wait for the next call),
    /// so that a process stays responsive (health) when it has fallen behind.
    pub frames_per_call: usize,
}

/// The optimiser's loop closing: the pose graph, both detectors, the keypoints.
pub struct LoopCloser {
    cfg: ClosureConfig,
    graph: Optimiser,
    seed: LoopDetector,
    place: LoopDetector,
    points: HashMap<u64, Vec<[f64; 2]>>,
    pending: Vec<(u64, Vec<f32>)>,
    /// Frame stamps in the detectors' order.
    frames: Vec<u64>,
    counts: ClosureCounts,
    /// Log lines of the last [`Self::close`] (rejections and acceptances), for the process.
    pub notes: Vec<String>,
}

impl Default for ClosureConfig {
    fn default() -> Self {
        Self {
            loops: LoopDetectorConfig::default(),
            verification: Verification::default(),
            place: PlaceConfig::default(),
            graph: OptimiserConfig::default(),
            frames_per_call: 4,
        }
    }
}

impl ClosureConfig {
    /// Every setting checked; the offending one named.
    pub fn validate(&self) -> Result<(), OptimiserError> {
        if self.frames_per_call == 0 {
            return Err(OptimiserError::Config(
                "frames_per_call must be at least 1".into(),
            ));
        }
        LoopDetector::new(self.loops)?;
        self.verification
            .validate()
            .map_err(OptimiserError::Config)?;
        self.place.validate().map_err(OptimiserError::Config)
    }
}

impl LoopCloser {
    pub fn new(cfg: ClosureConfig) -> Result<Self, OptimiserError> {
        cfg.validate()?;
        Ok(Self {
            seed: LoopDetector::new(cfg.loops)?,
            place: LoopDetector::new(cfg.place.detector)?,
            graph: Optimiser::new(cfg.graph),
            cfg,
            points: HashMap::new(),
            pending: Vec::new(),
            frames: Vec::new(),
            counts: ClosureCounts::default(),
            notes: Vec::new(),
        })
    }

    pub fn graph(&self) -> &Optimiser {
        &self.graph
    }

    pub fn graph_mut(&mut self) -> &mut Optimiser {
        &mut self.graph
    }

    pub fn counts(&self) -> ClosureCounts {
        self.counts
    }

    pub fn add_keypoints(&mut self, stamp_ns: u64, points: Vec<[f64; 2]>) {
        self.points.insert(stamp_ns, points);
    }

    pub fn add_odometry(&mut self, step: &OdometryStep) -> Result<usize, OptimiserError> {
        self.graph.add_odometry(step)
    }

    pub fn add_descriptor(&mut self, stamp_ns: u64, d: Vec<f32>) {
        self.pending.push((stamp_ns, d));
    }

    /// Descriptors waiting (for their frame's pose, or for the next [`Self::close`]).
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// A loop accepted earlier (a journal's), into the graph without verification.
    pub fn add_loop(&mut self, lc: &LoopClosure) -> Result<usize, OptimiserError> {
        self.graph.add_loop(lc)
    }

    /// The pose of frame `stamp` in the current estimate.
    fn pose(&self, stamp: u64) -> Option<Se2> {
        let v = self.graph.vertex_of(stamp)?;
        Some(self.graph.graph().vertices[v].pose)
    }

    /// The keypoints of detector frames `from..=to` placed in the frame of `centre`.
    fn submap(&self, centre: usize, from: usize, to: usize) -> Vec<[f64; 2]> {
        let Some(c) = self.frames.get(centre).and_then(|&s| self.pose(s)) else {
            return Vec::new();
        };
        let ci = c.inverse();
        let mut out = Vec::new();
        for i in from..=to.min(self.frames.len().saturating_sub(1)) {
            let s = self.frames[i];
            let (Some(p), Some(pts)) = (self.pose(s), self.points.get(&s)) else {
                continue;
            };
            let rel = ci.compose(&p);
            out.extend(pts.iter().map(|q| rel.transform_point(*q)));
        }
        out
    }

    /// The place descriptor of detector frame `t`: the last `submap_frames` frames' keypoints
    /// counted in rings around its pose.
    fn place_descriptor(&self, t: usize) -> Vec<f32> {
        let pc = &self.cfg.place;
        let dim = pc.detector.dim;
        let mut d = vec![0.0f32; dim];
        let map = self.submap(t, t.saturating_sub(pc.submap_frames), t);
        for p in map {
            let r = p[0].hypot(p[1]);
            if r < pc.radius_m {
                let k = ((r / pc.radius_m) * dim as f64) as usize;
                d[k.min(dim - 1)] += 1.0;
            }
        }
        // Counts compressed (dense near rings would otherwise dominate the cosine).
        d.iter_mut().for_each(|v| *v = v.sqrt());
        d
    }

    /// Offer the descriptors whose frames are in the graph to the detectors and, when
    /// `verify_candidates`, verify the candidates and add the true ones (optimising after
    /// each). Returns the loops accepted.
    pub fn close(&mut self, verify_candidates: bool) -> Result<Vec<AcceptedLoop>, OptimiserError> {
        self.notes.clear();
        let ready = self
            .pending
            .iter()
            .take_while(|(s, _)| self.graph.vertex_of(*s).is_some())
            .count()
            .min(self.cfg.frames_per_call);
        let ready: Vec<_> = self.pending.drain(..ready).collect();
        let mut accepted = Vec::new();
        for (stamp, d) in ready {
            let t = self.frames.len();
            self.frames.push(stamp);
            let seed = self.seed.push(stamp, &d);
            let place = if self.cfg.place.enabled {
                let pd = self.place_descriptor(t);
                self.place.push(stamp, &pd)
            } else {
                Ok(Vec::new())
            };
            let seed = match seed {
                Ok(c) => c,
                Err(e) => {
                    self.notes.push(format!("descriptor at {stamp}: {e}"));
                    Vec::new()
                }
            };
            let place = place.unwrap_or_default();
            if !verify_candidates {
                continue;
            }
            for c in seed {
                self.counts.seed_candidates += 1;
                if let Some(lc) = self.verify_seed(&c)? {
                    self.counts.seed_accepted += 1;
                    accepted.push(AcceptedLoop {
                        closure: lc,
                        kind: LoopKind::Seed,
                        run_length: c.run_length,
                    });
                }
            }
            let mut place = place;
            place.sort_by_key(|c| std::cmp::Reverse(c.run_length));
            self.counts.place_candidates += place.len() as u64;
            place.truncate(self.cfg.place.max_registrations_per_frame);
            for c in place {
                if let Some(lc) = self.verify_place(&c)? {
                    self.counts.place_accepted += 1;
                    if c.reverse {
                        self.counts.reverse_accepted += 1;
                    }
                    accepted.push(AcceptedLoop {
                        closure: lc,
                        kind: if c.reverse {
                            LoopKind::PlaceReverse
                        } else {
                            LoopKind::Place
                        },
                        run_length: c.run_length,
                    });
                }
            }
        }
        Ok(accepted)
    }

    fn add_and_close(&mut self, lc: &LoopClosure) -> Result<(), OptimiserError> {
        self.graph.add_loop(lc)?;
        // Close it now, so the next candidate is checked against an estimate with this
        // drift removed.
        self.graph.optimise()?;
        Ok(())
    }

    fn verify_seed(&mut self, c: &LoopCandidate) -> Result<Option<LoopClosure>, OptimiserError> {
        let (Some(older), Some(newer)) = (
            self.points.get(&c.matched_stamp_ns),
            self.points.get(&c.query_stamp_ns),
        ) else {
            return Ok(None);
        };
        let estimate = match (self.pose(c.matched_stamp_ns), self.pose(c.query_stamp_ns)) {
            (Some(a), Some(b)) => a.inverse().compose(&b),
            _ => Se2::IDENTITY,
        };
        match verify(older, newer, estimate, &self.cfg.verification) {
            Ok(Verified {
                delta,
                covariance,
                residual_m,
                points,
            }) => {
                let lc = LoopClosure {
                    from_seq: c.matched as u64,
                    to_seq: c.query as u64,
                    from_stamp_ns: c.matched_stamp_ns,
                    to_stamp_ns: c.query_stamp_ns,
                    dx_m: delta.x,
                    dy_m: delta.y,
                    dyaw_rad: delta.yaw,
                    covariance,
                    score: 1.0 - residual_m / self.cfg.verification.max_residual_m,
                };
                self.add_and_close(&lc)?;
                self.notes.push(format!(
                    "loop {} -> {} (seed rule, run {}, δ {:.3}) verified with {points} points: ({:.2}, {:.2}, {:.1}°)",
                    c.matched, c.query, c.run_length, c.similarity, delta.x, delta.y, delta.yaw.to_degrees()
                ));
                Ok(Some(lc))
            }
            Err(why) => {
                self.notes.push(format!(
                    "loop candidate {} -> {} rejected: {why}",
                    c.matched, c.query
                ));
                Ok(None)
            }
        }
    }

    /// Register the local maps of detector frames `m` (older, both sides of it) and `q`
    /// (newer, the frames before it); the registration, the estimate it started from and the
    /// older map's aisle axis, if it is an aisle.
    fn register_pair(
        &self,
        m: usize,
        q: usize,
    ) -> Result<(Registration, Se2, Option<[f64; 2]>), String> {
        let pc = &self.cfg.place;
        let (Some(pm), Some(pq)) = (
            self.frames.get(m).and_then(|&s| self.pose(s)),
            self.frames.get(q).and_then(|&s| self.pose(s)),
        ) else {
            return Err("frame not in the graph".into());
        };
        let estimate = pm.inverse().compose(&pq);
        let k = pc.submap_frames;
        let older = self.submap(m, m.saturating_sub(k), m + k);
        let newer = self.submap(q, q.saturating_sub(k), q);
        let r = register(&older, &newer, estimate, &pc.registration)?;
        let axis = aisle_axis(&older, pc.aisle.min_elongation);
        Ok((r, estimate, axis))
    }

    /// What a registration fixes, or why it is not a loop.
    fn judge(
        &self,
        r: &Registration,
        estimate: &Se2,
        axis: Option<[f64; 2]>,
    ) -> Result<Fixes, String> {
        let pc = &self.cfg.place;
        if r.score < pc.min_score {
            return Err(format!("score {:.2}", r.score));
        }
        let mut fixes = Fixes::Pose;
        if r.ambiguity() > pc.max_ambiguity {
            match axis.filter(|_| pc.aisle.enabled).and_then(|a| self.along_aisle(r, a)) {
                Some(f) => fixes = f,
                None => {
                    return Err(format!(
                        "ambiguous: second peak {:.2} of the best at ({:.2}, {:.2}, {:.1}°); best ({:.2}, {:.2}, {:.1}°), estimated ({:.2}, {:.2}, {:.1}°)",
                        r.ambiguity(),
                        r.second_pose.x,
                        r.second_pose.y,
                        r.second_pose.yaw.to_degrees(),
                        r.pose.x,
                        r.pose.y,
                        r.pose.yaw.to_degrees(),
                        estimate.x,
                        estimate.y,
                        estimate.yaw.to_degrees()
                    ))
                }
            }
        }
        if r.inliers < pc.min_inliers {
            return Err(format!("{} inliers", r.inliers));
        }
        let d = fixes.measured([r.pose.x - estimate.x, r.pose.y - estimate.y]);
        let dyaw = wrap_angle(r.pose.yaw - estimate.yaw);
        if d[0].hypot(d[1]) > pc.max_translation_disagreement_m
            || dyaw.abs() > pc.max_yaw_disagreement_deg.to_radians()
        {
            return Err(format!(
                "disagrees with the estimate by ({:.2} m, {:.1}°)",
                d[0].hypot(d[1]),
                dyaw.to_degrees()
            ));
        }
        Ok(fixes)
    }

    /// [`Fixes::AcrossAisle`] when the best and the second peak lie along the aisle `axis` at
    /// one heading.
    fn along_aisle(&self, r: &Registration, axis: [f64; 2]) -> Option<Fixes> {
        let ac = &self.cfg.place.aisle;
        let fixes = Fixes::AcrossAisle { along: axis };
        let across = fixes.measured([r.second_pose.x - r.pose.x, r.second_pose.y - r.pose.y]);
        let dyaw = wrap_angle(r.second_pose.yaw - r.pose.yaw);
        (across[0].hypot(across[1]) <= ac.max_across_m && dyaw.abs() <= ac.max_yaw_deg.to_radians())
            .then_some(fixes)
    }

    fn verify_place(&mut self, c: &LoopCandidate) -> Result<Option<LoopClosure>, OptimiserError> {
        let pc = self.cfg.place;
        let (m, q) = (c.matched, c.query);
        let (Some(pm), Some(pq)) = (self.pose(c.matched_stamp_ns), self.pose(c.query_stamp_ns))
        else {
            return Ok(None);
        };
        let est = pm.inverse().compose(&pq);
        if est.x.hypot(est.y) > pc.max_estimated_distance_m {
            return Ok(None);
        }
        self.counts.place_registered += 1;
        let kind = if c.reverse { "reverse" } else { "same way" };
        let reject = |s: &mut Self, why: String| {
            s.notes.push(format!(
                "place candidate {m} -> {q} ({kind}, run {}) rejected: {why}",
                c.run_length
            ));
            Ok(None)
        };
        let (r, estimate, axis) = match self.register_pair(m, q) {
            Ok(x) => x,
            Err(why) => return reject(self, why),
        };
        let fixes = match self.judge(&r, &estimate, axis) {
            Ok(f) => f,
            Err(why) => return reject(self, why),
        };
        // The correction of the estimate the match implies, confirmed along the run.
        let correction = estimate.inverse().compose(&r.pose);
        for n in 1..=2 {
            let back = n * pc.consistency_step;
            let (m2, q2) = if c.reverse {
                (m + back, q.saturating_sub(back))
            } else {
                (m.saturating_sub(back), q.saturating_sub(back))
            };
            let (r2, e2, axis2) = match self.register_pair(m2, q2) {
                Ok(x) => x,
                Err(why) => return reject(self, format!("pair {m2} -> {q2}: {why}")),
            };
            let fixes2 = match self.judge(&r2, &e2, axis2) {
                Ok(f) => f,
                Err(why) => return reject(self, format!("pair {m2} -> {q2}: {why}")),
            };
            let (dm, dyaw) = match (fixes, fixes2) {
                (Fixes::Pose, Fixes::Pose) => {
                    let d = correction
                        .inverse()
                        .compose(&e2.inverse().compose(&r2.pose));
                    (d.x.hypot(d.y), wrap_angle(d.yaw))
                }
                // Along an aisle only the cross-aisle corrections and the headings compare.
                (open @ Fixes::AcrossAisle { .. }, _) | (_, open) => {
                    let c1 = open.measured([r.pose.x - estimate.x, r.pose.y - estimate.y]);
                    let c2 = open.measured([r2.pose.x - e2.x, r2.pose.y - e2.y]);
                    let dyaw = (r.pose.yaw - estimate.yaw) - (r2.pose.yaw - e2.yaw);
                    ((c1[0] - c2[0]).hypot(c1[1] - c2[1]), wrap_angle(dyaw))
                }
            };
            if dm > pc.consistency_m || dyaw.abs() > pc.consistency_deg.to_radians() {
                return reject(
                    self,
                    format!(
                        "pair {m2} -> {q2} corrects the estimate differently by ({dm:.2} m, {:.1}°)",
                        dyaw.to_degrees()
                    ),
                );
            }
        }
        let (s2, sy2) = (pc.sigma_m.powi(2), pc.sigma_deg.to_radians().powi(2));
        let (pose, covariance, what) = match fixes {
            Fixes::Pose => (
                r.pose,
                [s2, 0.0, 0.0, 0.0, s2, 0.0, 0.0, 0.0, sy2],
                "registered",
            ),
            Fixes::AcrossAisle { along } => {
                // The estimate's position along the aisle, the match's across it.
                let d = fixes.measured([r.pose.x - estimate.x, r.pose.y - estimate.y]);
                let pose = Se2::new(estimate.x + d[0], estimate.y + d[1], r.pose.yaw);
                // The edge's translation error is in the newer frame: the aisle seen from it.
                let (sn, cs) = (-pose.yaw).sin_cos();
                let a = [cs * along[0] - sn * along[1], sn * along[0] + cs * along[1]];
                let extra = pc.aisle.sigma_along_m.powi(2) - s2;
                let (xx, xy, yy) = (
                    extra * a[0] * a[0],
                    extra * a[0] * a[1],
                    extra * a[1] * a[1],
                );
                (
                    pose,
                    [
                        s2 + xx,
                        xy,
                        0.0,
                        xy,
                        s2 + yy,
                        0.0,
                        0.0,
                        0.0,
                        pc.aisle.sigma_deg.to_radians().powi(2),
                    ],
                    "registered across the aisle",
                )
            }
        };
        let lc = LoopClosure {
            from_seq: m as u64,
            to_seq: q as u64,
            from_stamp_ns: c.matched_stamp_ns,
            to_stamp_ns: c.query_stamp_ns,
            dx_m: pose.x,
            dy_m: pose.y,
            dyaw_rad: pose.yaw,
            covariance,
            score: r.score,
        };
        self.add_and_close(&lc)?;
        self.notes.push(format!(
            "loop {m} -> {q} (place, {kind}, run {}) {what}: ({:.2}, {:.2}, {:.1}°), score {:.2}, ambiguity {:.2}, {} inliers, correction ({:.2} m, {:.1}°)",
            c.run_length,
            pose.x,
            pose.y,
            pose.yaw.to_degrees(),
            r.score,
            r.ambiguity(),
            r.inliers,
            correction.x.hypot(correction.y),
            correction.yaw.to_degrees()
        ));
        Ok(Some(lc))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_aisle_s_axis_is_its_long_direction_and_a_square_has_none() {
        // Two racks 3 m apart along a line at 30°, 20 m long.
        let (s, c) = 30f64.to_radians().sin_cos();
        let racks: Vec<[f64; 2]> = (0..200)
            .map(|i| {
                let (along, across) = (i as f64 * 0.1 - 10.0, if i % 2 == 0 { 1.5 } else { -1.5 });
                [c * along - s * across, s * along + c * across]
            })
            .collect();
        let a = aisle_axis(&racks, 1.5).unwrap();
        assert!((a[0] * c + a[1] * s).abs() > 0.999, "{a:?}");
        let square: Vec<[f64; 2]> = (0..100)
            .map(|i| [(i % 10) as f64, (i / 10) as f64])
            .collect();
        assert_eq!(aisle_axis(&square, 1.5), None);
        assert_eq!(aisle_axis(&racks[..2], 1.5), None);
    }

    #[test]
    fn aisle_settings_that_make_no_sense_are_refused_by_name() {
        assert!(PlaceConfig::default().validate().is_ok());
        for (set, name) in [
            (
                (|a: &mut AisleConfig| a.min_elongation = 0.5) as fn(&mut AisleConfig),
                "min_elongation",
            ),
            (|a| a.sigma_along_m = -1.0, "sigma_along_m"),
            (|a| a.max_yaw_deg = f64::NAN, "max_yaw_deg"),
        ] {
            let mut p = PlaceConfig::default();
            set(&mut p.aisle);
            let e = p.validate().unwrap_err();
            assert!(e.contains(name), "{e}");
        }
    }

    #[test]
    fn across_an_aisle_only_the_cross_aisle_part_of_a_translation_is_measured() {
        let f = Fixes::AcrossAisle { along: [0.6, 0.8] };
        let d = f.measured([1.0, 2.0]);
        // Perpendicular to the aisle, and what is left of (1, 2) after its 2.2 m along it.
        assert!((d[0] * 0.6 + d[1] * 0.8).abs() < 1e-12);
        assert!(
            (d[0] - (1.0 - 2.2 * 0.6)).abs() < 1e-12 && (d[1] - (2.0 - 2.2 * 0.8)).abs() < 1e-12
        );
        assert_eq!(Fixes::Pose.measured([1.0, 2.0]), [1.0, 2.0]);
    }
}
