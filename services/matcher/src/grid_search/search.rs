//! The matcher: coarse grid, fine grid around its best, quadratic peak fit (sub-grid step and covariance).

use super::config::{GridConfigError, GridSearchConfig, SearchGrid};
use super::kernel;
use super::result::{GridResult, GridStatus};
use super::scan::{fast_atan2, Scan};
use super::view::{Rot, Samples, View};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::Detection;
use egoradar_types::Se2;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rayon::prelude::*;

/// What the coarse score surface says about its best candidate.
#[derive(Debug, Clone, Copy)]
struct CoarsePeak {
    best: f32,
    contrast: f64,
    second: Option<f32>,
    on_edge: bool,
}

/// How much lower than the best grid score the fitted peak may score and still be kept.
const REFINE_TOLERANCE: f64 = 2e-3;

/// One evaluated grid: axes and scores `[ix][iy][iθ]`.
#[derive(Debug, Clone, Default)]
pub(super) struct Evaluated {
    pub(super) centre: [f64; 3],
    pub(super) steps: [f64; 3],
    pub(super) sides: [usize; 3],
    pub(super) scores: Vec<f32>,
}

impl Evaluated {
    fn dims(&self) -> [usize; 3] {
        self.sides.map(|s| 2 * s + 1)
    }
    fn index(&self, i: [usize; 3]) -> usize {
        let d = self.dims();
        (i[0] * d[1] + i[1]) * d[2] + i[2]
    }
    pub(super) fn coords(&self, flat: usize) -> [usize; 3] {
        let d = self.dims();
        [flat / (d[1] * d[2]), (flat / d[2]) % d[1], flat % d[2]]
    }
    /// The candidate (radar cx, cy, θ) of grid index `i`.
    fn candidate(&self, i: [usize; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            out[a] = self.centre[a] + (i[a] as f64 - self.sides[a] as f64) * self.steps[a];
        }
        out
    }
    fn best(&self) -> Option<(usize, f32)> {
        self.scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .fold(None, |b: Option<(usize, f32)>, (i, &s)| match b {
                Some((_, bs)) if bs >= s => b,
                _ => Some((i, s)),
            })
    }
    fn on_edge(&self, i: [usize; 3]) -> bool {
        (0..3).any(|a| self.on_edge_of(i, a))
    }
    fn on_edge_of(&self, i: [usize; 3], axis: usize) -> bool {
        i[axis] == 0 || i[axis] == 2 * self.sides[axis]
    }
}

/// Which implementation scores the candidates. All compute the same score (the tests hold
/// them to it); they differ in speed only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scorer {
    /// `f32`, rotation blocks per sample, AVX2 + FMA when the CPU has them: the default.
    #[default]
    Fast,
    /// The same algorithm without the AVX2 path (what a CPU without AVX2 runs).
    Portable,
    /// One candidate at a time, `f64`, `std` trigonometry, a two-pass Pearson: the
    /// definition, for benchmarks and checks (about a hundred times slower).
    Reference,
}

/// The grid search with its buffers, reused from frame to frame.
#[derive(Debug, Clone)]
pub struct GridMatcher {
    cfg: GridSearchConfig,
    scorer: Scorer,
    pub(super) samples: Samples,
    order: Vec<usize>,
    centres: Vec<(usize, usize)>,
    rots: Vec<Rot>,
    coarse: Evaluated,
    fine: Evaluated,
    scratch: Vec<f32>,
    /// (AᵀA)⁻¹Aᵀ of the quadratic fit on the 3×3×3 neighbourhood of a peak.
    fit: SMatrix<f64, 10, 27>,
}

impl GridMatcher {
    pub fn new(cfg: GridSearchConfig) -> Result<Self, GridConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            scorer: Scorer::default(),
            samples: Samples::default(),
            order: Vec::new(),
            centres: Vec::new(),
            rots: Vec::new(),
            coarse: Evaluated::default(),
            fine: Evaluated::default(),
            scratch: Vec::new(),
            fit: quadratic_fit_matrix(),
        })
    }

    pub fn config(&self) -> &GridSearchConfig {
        &self.cfg
    }

    /// Score candidates with `scorer` from now on.
    pub fn set_scorer(&mut self, scorer: Scorer) {
        self.scorer = scorer;
    }

    pub fn scorer(&self) -> Scorer {
        self.scorer
    }

    /// Match `curr` against `prev` and its keypoints, searching around the platform step
    /// `initial`. Never panics and never returns NaN; see [`GridResult::status`].
    pub fn match_scans(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
    ) -> GridResult {
        self.search(prev, prev_keypoints, curr, initial, true)
    }

    /// Only the fine stage, around `initial` (re-centred as in [`GridMatcher::match_scans`]):
    /// for a match whose motion is already known to within the fine grid, such as a frame
    /// against its keyframe predicted by the frame-to-frame steps. Seed 001's fine grid is 729
    /// candidates against the coarse grid's 9261. Without the coarse surface there is no flatness or ambiguity test: the
    /// caller's prediction gates the result instead; a best still on the fine grid's edge is
    /// [`GridStatus::AtSearchBoundary`].
    pub fn refine_scans(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
    ) -> GridResult {
        self.search(prev, prev_keypoints, curr, initial, false)
    }

    fn search(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        initial: Se2,
        with_coarse: bool,
    ) -> GridResult {
        let initial = if [initial.x, initial.y, initial.yaw]
            .iter()
            .all(|v| v.is_finite())
        {
            initial
        } else {
            Se2::IDENTITY
        };
        if !same_mount(&prev.mount, &curr.mount) {
            return GridResult::failed(prev, curr, initial, GridStatus::MountMismatch);
        }
        let keypoints = self.build_samples(prev, prev_keypoints);
        if keypoints < self.cfg.min_keypoints {
            let mut r = GridResult::failed(prev, curr, initial, GridStatus::TooFewKeypoints);
            r.keypoints_used = keypoints as u32;
            return r;
        }
        let n_samples = self.samples.val.len();
        let min_n = ((self.cfg.min_overlap * n_samples as f64).ceil() as u32).max(2);
        let mount = prev.mount;
        let s0 = radar_step(&mount, &initial);
        let view = View::new(curr);

        // Coarse search: its surface also tells a flat or ambiguous match.
        let mut scored = 0;
        let mut coarse_peak = None;
        let mut centre = [s0.x, s0.y, s0.yaw];
        if with_coarse {
            let mut coarse = std::mem::take(&mut self.coarse);
            let mut recentres = 0;
            let (cbest, ci) = loop {
                self.evaluate(&mut coarse, view, self.cfg.coarse, centre, min_n);
                scored += coarse.scores.len() as u32;
                let Some((cb, cbest)) = coarse.best() else {
                    self.coarse = coarse;
                    let mut r = GridResult::failed(prev, curr, initial, GridStatus::NoOverlap);
                    r.keypoints_used = keypoints as u32;
                    r.samples = n_samples as u32;
                    r.candidates_scored = scored;
                    return r;
                };
                let ci = coarse.coords(cb);
                // A best on the edge of the turns searched: the prediction's turn was further
                // off than the search reaches (a constant-velocity turn carried past a
                // corner's end). Searched again around that turn; an edge in translation is
                // left to fail (re-centred there, sparse scenes found false peaks).
                if coarse.on_edge_of(ci, 2) && recentres < self.cfg.max_coarse_recentres {
                    recentres += 1;
                    centre[2] = coarse.candidate(ci)[2];
                    continue;
                }
                break (cbest, ci);
            };
            let median = self.median_score(&coarse.scores);
            coarse_peak = Some(CoarsePeak {
                best: cbest,
                contrast: (cbest - median) as f64,
                second: self.second_peak(&coarse, ci),
                on_edge: coarse.on_edge(ci),
            });
            centre = coarse.candidate(ci);
            self.coarse = coarse;
        }

        // Fine search, re-centred while its best sits on its edge.
        let mut fine = std::mem::take(&mut self.fine);
        let mut fb;
        let mut recentres = 0;
        loop {
            self.evaluate(&mut fine, view, self.cfg.fine, centre, min_n);
            scored += fine.scores.len() as u32;
            fb = fine.best().map(|(i, s)| (fine.coords(i), s));
            match fb {
                Some((i, _)) if fine.on_edge(i) && recentres < self.cfg.max_fine_recentres => {
                    recentres += 1;
                    centre = fine.candidate(i);
                }
                _ => break,
            }
        }
        let (fi, fbest) = match fb {
            Some(b) => b,
            None => {
                self.fine = fine;
                let mut r = GridResult::failed(prev, curr, initial, GridStatus::NoOverlap);
                r.candidates_scored = scored;
                return r;
            }
        };
        let mut best = fine.candidate(fi);
        let mut best_score = fbest as f64;

        // Quadratic fit around the fine peak: refinement and curvature.
        let fit = if fine.on_edge(fi) {
            None
        } else {
            self.fit_peak(&fine, fi)
        };
        let mut refined = false;
        let mut status = GridStatus::Ok;
        let mut cov_radar = Matrix3::identity();
        match fit {
            Some((offset, neg_h)) => {
                let k_eff = keypoints.max(1) as f64;
                let kappa = 2.0 * (1.0 - best_score).max(1e-3) / k_eff;
                let inv = neg_h.try_inverse().unwrap_or_else(Matrix3::identity);
                let d = Matrix3::from_diagonal(&Vector3::from(fine.steps));
                // Scores are fitted in steps; back to metres and radians, plus the grid's
                // quantisation.
                cov_radar = d * (inv * kappa) * d
                    + Matrix3::from_diagonal(&Vector3::from(fine.steps.map(|s| s * s / 12.0)));
                if offset.iter().all(|o| o.abs() <= 1.0) {
                    let cand = [
                        best[0] + offset[0] * fine.steps[0],
                        best[1] + offset[1] * fine.steps[1],
                        best[2] + offset[2] * fine.steps[2],
                    ];
                    let s = self.score_radar(view, cand, min_n);
                    // Kept unless clearly worse: interpolation ripples the scores by about this
                    // much, and the fit averages them out.
                    if s.is_finite() && s as f64 >= best_score - REFINE_TOLERANCE {
                        best = cand;
                        best_score = s as f64;
                        refined = true;
                    }
                }
            }
            None => status = GridStatus::PoorlyConstrained,
        }
        let overlap = self.overlap(view, best);

        if best_score < self.cfg.min_score {
            status = GridStatus::LowScore;
        } else if let Some(c) = &coarse_peak {
            if c.contrast < self.cfg.min_contrast {
                status = GridStatus::Flat;
            } else if c
                .second
                .is_some_and(|s| ((c.best - s) as f64) < self.cfg.ambiguity_margin * c.contrast)
            {
                status = GridStatus::Ambiguous;
            } else if c.on_edge {
                status = GridStatus::AtSearchBoundary;
            }
        } else if fine.on_edge(fi) {
            status = GridStatus::AtSearchBoundary;
        }
        self.fine = fine;

        let radar = Se2 {
            x: best[0],
            y: best[1],
            yaw: wrap_angle(best[2]),
        };
        let (step, cov) = platform_step(&mount, &radar, &cov_radar);
        let cov = if cov.iter().all(|c| c.is_finite()) {
            cov
        } else {
            status = GridStatus::PoorlyConstrained;
            Matrix3::identity()
        };
        GridResult {
            from_stamp_ns: prev.stamp_ns,
            to_stamp_ns: curr.stamp_ns,
            step,
            covariance: cov,
            score: if best_score.is_finite() {
                best_score
            } else {
                0.0
            },
            contrast: coarse_peak.map_or(0.0, |c| c.contrast.max(0.0)),
            second_score: coarse_peak
                .and_then(|c| c.second)
                .map_or(-1.0, |s| s as f64),
            keypoints_used: keypoints as u32,
            samples: n_samples as u32,
            samples_overlapping: overlap,
            candidates_scored: scored + refined as u32,
            refined,
            status,
        }
    }

    /// Pearson score of one platform step (`None` without enough overlap or keypoints):
    /// for checks, and for verifying a loop closure's relative pose.
    pub fn score(
        &mut self,
        prev: &Scan,
        prev_keypoints: &[Detection],
        curr: &Scan,
        step: Se2,
    ) -> Option<f64> {
        if !same_mount(&prev.mount, &curr.mount) {
            return None;
        }
        let k = self.build_samples(prev, prev_keypoints);
        if k == 0 {
            return None;
        }
        let min_n = ((self.cfg.min_overlap * self.samples.val.len() as f64).ceil() as u32).max(2);
        let s = radar_step(&prev.mount, &step);
        let v = self.score_radar(View::new(curr), [s.x, s.y, s.yaw], min_n);
        v.is_finite().then_some(v as f64)
    }

    /// Select keypoints (finite, inside the previous scan, distinct cells, strongest first)
    /// and collect their ROI samples. Returns the keypoints used.
    pub(super) fn build_samples(&mut self, prev: &Scan, kps: &[Detection]) -> usize {
        let g = prev.geometry;
        self.order.clear();
        self.order.extend(
            (0..kps.len())
                .filter(|&i| kps[i].range_m.is_finite() && kps[i].azimuth_rad.is_finite()),
        );
        // Strongest first; NaN powers last.
        self.order.sort_by(|&a, &b| {
            let (pa, pb) = (kps[a].power_db, kps[b].power_db);
            let key = |p: f32| if p.is_finite() { p } else { f32::NEG_INFINITY };
            key(pb).total_cmp(&key(pa))
        });
        let cap = if self.cfg.max_keypoints == 0 {
            usize::MAX
        } else {
            self.cfg.max_keypoints
        };
        let (hr, ha) = (
            self.cfg.roi_half_range_bins as isize,
            self.cfg.roi_half_azimuth_bins as isize,
        );
        self.centres.clear();
        let s = &mut self.samples;
        s.px.clear();
        s.py.clear();
        s.h2.clear();
        s.val.clear();
        let want = self.cfg.roi_cells() * cap.min(kps.len());
        s.px.reserve(want);
        s.py.reserve(want);
        s.h2.reserve(want);
        s.val.reserve(want);
        let max_el = self.cfg.max_elevation_deg.to_radians();
        for &i in &self.order {
            if self.centres.len() >= cap {
                break;
            }
            let kp = &kps[i];
            let (Some(rb), Some(ab)) = (
                g.bin_of_range(kp.range_m as f64),
                g.bin_of_angle(kp.azimuth_rad as f64),
            ) else {
                continue;
            };
            let centre = (rb.round() as usize, ab.round() as usize);
            // Two keypoints on one cell (neighbouring Doppler bins) would count its ROI twice.
            if self.centres.contains(&centre) {
                continue;
            }
            self.centres.push(centre);
            let el = kp.elevation_rad as f64;
            let h = if el.is_finite() && el.abs() <= max_el {
                kp.range_m as f64 * el.sin()
            } else {
                0.0
            };
            for dr in -hr..=hr {
                let r = centre.0 as isize + dr;
                // Bin 0 is the radar's own position: every azimuth collapses there.
                if r < 1 || r >= g.n_range as isize {
                    continue;
                }
                let range = r as f64 * g.range_bin_m;
                for da in -ha..=ha {
                    let a = centre.1 as isize + da;
                    if a < 0 || a >= g.n_azimuth as isize {
                        continue;
                    }
                    let th = g.angle_of_bin(a as f64);
                    let (x, y) = if h == 0.0 {
                        (range * th.cos(), range * th.sin())
                    } else {
                        // The ground point that appears at (range, th) from height h.
                        let ground2 = range * range - h * h;
                        if ground2 <= 0.0 {
                            continue;
                        }
                        let y = range * th.sin();
                        let x2 = ground2 - y * y;
                        if x2 < 0.0 {
                            continue;
                        }
                        (x2.sqrt(), y)
                    };
                    s.px.push(x as f32);
                    s.py.push(y as f32);
                    s.h2.push((h * h) as f32);
                    s.val.push(prev.grid[r as usize * prev.stride + a as usize]);
                }
            }
        }
        self.centres.len()
    }

    /// Score every candidate of `grid` centred on the radar step `centre`.
    fn evaluate(
        &mut self,
        out: &mut Evaluated,
        view: View,
        grid: SearchGrid,
        centre: [f64; 3],
        min_n: u32,
    ) {
        let (st, sr) = grid.sides();
        out.centre = centre;
        out.steps = [grid.step_m, grid.step_m, grid.step_deg.to_radians()];
        out.sides = [st, st, sr];
        let d = out.dims();
        out.scores.resize(d[0] * d[1] * d[2], f32::NEG_INFINITY);
        self.rots.clear();
        for k in 0..d[2] {
            let th = centre[2] + (k as f64 - sr as f64) * out.steps[2];
            self.rots.push(rot(th, &view));
        }
        let (rots, samples, scorer) = (&self.rots, &self.samples, self.scorer);
        let ev = &*out;
        let (c0, steps, sides) = (ev.centre, ev.steps, ev.sides);
        out.scores
            .par_chunks_mut(d[2])
            .enumerate()
            .for_each(|(t, o)| {
                let (ix, iy) = (t / d[1], t % d[1]);
                let c = [
                    c0[0] + (ix as f64 - sides[0] as f64) * steps[0],
                    c0[1] + (iy as f64 - sides[1] as f64) * steps[1],
                ];
                score_with(scorer, &view, samples, c, rots, min_n, o);
            });
    }

    fn score_radar(&self, view: View, cand: [f64; 3], min_n: u32) -> f32 {
        let r = [rot(cand[2], &view)];
        let mut o = [f32::NEG_INFINITY];
        let c = [cand[0], cand[1]];
        score_with(self.scorer, &view, &self.samples, c, &r, min_n, &mut o);
        o[0]
    }

    /// ROI samples inside the current scan at a candidate (for diagnostics).
    fn overlap(&self, view: View, cand: [f64; 3]) -> u32 {
        let r = rot(cand[2], &view);
        let (c, s) = (r.cos as f32, r.sin as f32);
        let (inv_range_bin, max_rb) = (view.inv_range_bin as f32, view.max_rb as f32);
        let (first, inv_step, max_ab) =
            (view.first as f32, view.inv_step as f32, view.max_ab as f32);
        let mut n = 0;
        let sm = &self.samples;
        for ((&px, &py), &h2) in sm.px.iter().zip(&sm.py).zip(&sm.h2) {
            let (dx, dy) = (px - cand[0] as f32, py - cand[1] as f32);
            let rr = (dx * dx + dy * dy + h2).sqrt();
            let rb = rr * inv_range_bin;
            if rb.is_nan() || rb > max_rb || rr <= 0.0 {
                continue;
            }
            let ab = if view.sine {
                if dx * c + dy * s < 0.0 {
                    continue;
                }
                ((dy * c - dx * s) / rr - first) * inv_step
            } else if h2 == 0.0 {
                (fast_atan2(dy, dx) - first) * inv_step - r.shift_bins as f32
            } else {
                let (x, y) = (dx * c + dy * s, dy * c - dx * s);
                if x < 0.0 {
                    continue;
                }
                ((y / rr).asin() - first) * inv_step
            };
            if ab >= 0.0 && ab <= max_ab {
                n += 1;
            }
        }
        n
    }

    fn median_score(&mut self, scores: &[f32]) -> f32 {
        self.scratch.clear();
        self.scratch
            .extend(scores.iter().copied().filter(|s| s.is_finite()));
        if self.scratch.is_empty() {
            return 0.0;
        }
        let k = self.scratch.len() / 2;
        *self.scratch.select_nth_unstable_by(k, f32::total_cmp).1
    }

    /// The best local maximum (26-neighbourhood) of the coarse scores farther than the
    /// separation from the peak.
    fn second_peak(&self, ev: &Evaluated, peak: [usize; 3]) -> Option<f32> {
        let sep = self.cfg.ambiguity_separation_steps;
        let d = ev.dims();
        let mut second: Option<f32> = None;
        for (flat, &s) in ev.scores.iter().enumerate() {
            if !s.is_finite() || second.is_some_and(|b| s <= b) {
                continue;
            }
            let i = ev.coords(flat);
            if (0..3).all(|a| i[a].abs_diff(peak[a]) <= sep) {
                continue;
            }
            let mut is_max = true;
            'n: for dx in -1isize..=1 {
                for dy in -1isize..=1 {
                    for dz in -1isize..=1 {
                        if dx == 0 && dy == 0 && dz == 0 {
                            continue;
                        }
                        let j = [i[0] as isize + dx, i[1] as isize + dy, i[2] as isize + dz];
                        if (0..3).any(|a| j[a] < 0 || j[a] >= d[a] as isize) {
                            continue;
                        }
                        let n = ev.scores[ev.index(j.map(|v| v as usize))];
                        if n > s {
                            is_max = false;
                            break 'n;
                        }
                    }
                }
            }
            if is_max {
                second = Some(s);
            }
        }
        second
    }

    /// Least-squares quadratic on the 3×3×3 neighbourhood of an interior peak, in step
    /// units: the offset of its maximum and −Hessian (positive definite, else `None`).
    pub(super) fn fit_peak(
        &self,
        ev: &Evaluated,
        i: [usize; 3],
    ) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let mut y = SVector::<f64, 27>::zeros();
        let mut k = 0;
        for dx in 0..3 {
            for dy in 0..3 {
                for dz in 0..3 {
                    let s = ev.scores[ev.index([i[0] + dx - 1, i[1] + dy - 1, i[2] + dz - 1])];
                    if !s.is_finite() {
                        return None;
                    }
                    y[k] = s as f64;
                    k += 1;
                }
            }
        }
        let p = self.fit * y;
        // s = c + gᵀu + a_xx x² + a_yy y² + a_zz z² + a_xy xy + a_xz xz + a_yz yz
        let g = Vector3::new(p[1], p[2], p[3]);
        let h = Matrix3::new(
            2.0 * p[4],
            p[7],
            p[8],
            p[7],
            2.0 * p[5],
            p[9],
            p[8],
            p[9],
            2.0 * p[6],
        );
        let neg_h = -h;
        let eig = neg_h.symmetric_eigen();
        // Curvature per step² below this is indistinguishable from a flat direction.
        if !eig.eigenvalues.iter().all(|&e| e.is_finite() && e > 1e-4) {
            return None;
        }
        let inv = neg_h.try_inverse()?;
        Some((inv * g, neg_h))
    }
}

/// Score the rotations `rots` of the radar translation `c` with `scorer` into `out`.
fn score_with(
    scorer: Scorer,
    view: &View,
    samples: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [f32],
) {
    match scorer {
        Scorer::Fast => kernel::score_translation(view, samples, c, rots, min_n, out),
        Scorer::Portable => {
            kernel::score_translation_on(kernel::Path::Portable, view, samples, c, rots, min_n, out)
        }
        Scorer::Reference => {
            for (r, o) in rots.iter().zip(out.iter_mut()) {
                *o = kernel::reference_score(view, samples, [c[0], c[1], r.theta], min_n) as f32;
            }
        }
    }
}

pub(super) fn rot(theta: f64, view: &View) -> Rot {
    Rot {
        theta,
        cos: theta.cos(),
        sin: theta.sin(),
        shift_bins: theta * view.inv_step,
    }
}

fn same_mount(a: &Se2, b: &Se2) -> bool {
    (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9 && wrap_angle(a.yaw - b.yaw).abs() < 1e-9
}

/// Design pseudo-inverse of the quadratic fit on {−1, 0, 1}³ (basis 1, x, y, z, x², y², z²,
/// xy, xz, yz; the same order as `fit_peak` reads the scores).
fn quadratic_fit_matrix() -> SMatrix<f64, 10, 27> {
    let mut a = SMatrix::<f64, 27, 10>::zeros();
    let mut k = 0;
    for x in -1..=1 {
        for y in -1..=1 {
            for z in -1..=1 {
                let (x, y, z) = (x as f64, y as f64, z as f64);
                let row = [1.0, x, y, z, x * x, y * y, z * z, x * y, x * z, y * z];
                for (c, v) in row.iter().enumerate() {
                    a[(k, c)] = *v;
                }
                k += 1;
            }
        }
    }
    let ata = a.transpose() * a;
    // Full rank on this design; the identity fallback is never reached.
    let inv = ata
        .try_inverse()
        .unwrap_or_else(SMatrix::<f64, 10, 10>::identity);
    inv * a.transpose()
}

/// The radar's own motion for a platform step: `M⁻¹ T M`.
pub(super) fn radar_step(mount: &Se2, platform: &Se2) -> Se2 {
    mount.inverse().compose(platform).compose(mount)
}

/// The platform step `M S M⁻¹` of a radar motion `S`, and its covariance through the
/// Jacobian (translation `R(μ) c + (I − R(θ)) m`, yaw `θ`).
pub(super) fn platform_step(mount: &Se2, radar: &Se2, cov: &Matrix3<f64>) -> (Se2, Matrix3<f64>) {
    let step = mount.compose(radar).compose(&mount.inverse());
    let (sm, cm) = mount.yaw.sin_cos();
    let (st, ct) = radar.yaw.sin_cos();
    let (mx, my) = (mount.x, mount.y);
    let j = Matrix3::new(
        cm,
        -sm,
        st * mx + ct * my,
        sm,
        cm,
        -ct * mx + st * my,
        0.0,
        0.0,
        1.0,
    );
    (step, j * cov * j.transpose())
}

/// One-off grid search (allocates its buffers; keep a [`GridMatcher`] for a stream).
pub fn match_scans(
    prev: &Scan,
    prev_keypoints: &[Detection],
    curr: &Scan,
    initial: Se2,
    cfg: &GridSearchConfig,
) -> Result<GridResult, GridConfigError> {
    Ok(GridMatcher::new(cfg.clone())?.match_scans(prev, prev_keypoints, curr, initial))
}
