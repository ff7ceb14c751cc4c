//! Constant false-alarm rate detection: cell-averaging (CA) and ordered-statistic (OS)
//! CFAR, in one and two dimensions, with guard and training cells and three kinds of edge
//! handling. The threshold scale comes from the configured false-alarm probability for
//! square-law detected (exponentially distributed) noise, never from a tuned constant:
//!
//! * CA: `T = α · mean(training)`, `α = N (Pfa^(-1/N) − 1)` (closed form).
//! * OS: `T = α · x_(k)` (k-th smallest of N), `Pfa = Π_{i=0}^{k-1} (N−i) / (N−i+α)`,
//!   solved for `α` by bisection.
//!
//! Where a window is cut by an edge (`Edge::Shrink`) the scale is recomputed for the
//! number of training cells actually used, so the false-alarm rate holds at the edges too.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::DspError;

/// CFAR statistic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CfarKind {
    /// Mean of the training cells: optimal in homogeneous noise, masked by nearby targets.
    Ca,
    /// k-th order statistic: robust to interfering targets and clutter edges (seed 001).
    Os,
}

/// What a window does at the edge of the map along one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Edge {
    /// Circular axis (Doppler, a full-circle azimuth): indices wrap.
    Wrap,
    /// Use only the training cells inside the map, with the scale for their number.
    Shrink,
    /// Cells whose window does not fit are not tested (never detected).
    Skip,
}

/// Parameters of a 2-D CFAR. Axis 0 is the row (slow) axis of a row-major map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cfar2dParams {
    pub kind: CfarKind,
    /// Probability of false alarm per cell.
    pub pfa: f64,
    /// Guard cells on each side of the cell under test, per axis.
    pub guard: [usize; 2],
    /// Training cells beyond the guard cells on each side, per axis.
    pub train: [usize; 2],
    /// OS: rank as a fraction of the training cells (k = round(os_rank · N), 1 ≤ k ≤ N).
    #[serde(default = "default_os_rank")]
    pub os_rank: f64,
    pub edge: [Edge; 2],
}

fn default_os_rank() -> f64 {
    0.75
}

/// Parameters of a 1-D CFAR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CfarParams {
    pub kind: CfarKind,
    pub pfa: f64,
    pub guard: usize,
    pub train: usize,
    #[serde(default = "default_os_rank")]
    pub os_rank: f64,
    pub edge: Edge,
}

/// CA-CFAR scale for `n` training cells: `n (Pfa^(-1/n) − 1)`.
pub fn ca_scale(n: usize, pfa: f64) -> f64 {
    if n == 0 {
        return f64::INFINITY;
    }
    let n = n as f64;
    n * (pfa.powf(-1.0 / n) - 1.0)
}

/// False-alarm probability of OS-CFAR with rank `k` of `n` and scale `t`.
pub fn os_pfa(n: usize, k: usize, t: f64) -> f64 {
    (0..k)
        .map(|i| {
            let m = (n - i) as f64;
            m / (m + t)
        })
        .product()
}

/// OS-CFAR scale for rank `k` of `n` cells: the root of `os_pfa(n, k, T) = pfa`.
pub fn os_scale(n: usize, k: usize, pfa: f64) -> f64 {
    if n == 0 || k == 0 || k > n {
        return f64::INFINITY;
    }
    // ln Pfa(T) = -Σ ln(1 + T/(N-i)) decreases monotonically: bracket, then bisect.
    let target = -pfa.ln();
    let g = |t: f64| -> f64 { (0..k).map(|i| (t / (n - i) as f64).ln_1p()).sum() };
    let mut hi = 1.0;
    while g(hi) < target {
        hi *= 2.0;
        if !hi.is_finite() {
            return f64::INFINITY;
        }
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The OS rank for `n` training cells.
pub fn os_rank(n: usize, fraction: f64) -> usize {
    ((fraction * n as f64).round() as usize).clamp(1, n.max(1))
}

/// CFAR statistics of one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CfarCell {
    /// Detection threshold.
    pub threshold: f32,
    /// Estimate of the mean noise power (for SNR): the mean (CA), or the order statistic
    /// divided by its expectation for unit-mean exponential noise (OS).
    pub noise: f32,
    /// Training cells used.
    pub n: usize,
    pub detected: bool,
}

/// A planned 2-D CFAR for maps of one shape. Owns no per-map state, so it can run on
/// several threads at once.
#[derive(Debug, Clone)]
pub struct Cfar2d {
    params: Cfar2dParams,
    rows: usize,
    cols: usize,
    full_n: usize,
    /// Indexed by the number of training cells in the window.
    scale: Vec<f64>,
    rank: Vec<usize>,
    noise_div: Vec<f64>,
}

impl Cfar2d {
    pub fn new(params: &Cfar2dParams, rows: usize, cols: usize) -> Result<Self, DspError> {
        if !(params.pfa > 0.0 && params.pfa < 1.0) {
            return Err(DspError::config(
                "cfar.pfa",
                format!("must be in (0, 1), got {}", params.pfa),
            ));
        }
        if !(params.os_rank > 0.0 && params.os_rank <= 1.0) {
            return Err(DspError::config(
                "cfar.os_rank",
                format!("must be in (0, 1], got {}", params.os_rank),
            ));
        }
        if rows == 0 || cols == 0 {
            return Err(DspError::config("cfar", "the map is empty"));
        }
        for (axis, dim) in [rows, cols].into_iter().enumerate() {
            let reach = params.guard[axis] + params.train[axis];
            if params.edge[axis] == Edge::Wrap && 2 * reach + 1 > dim {
                return Err(DspError::config(
                    "cfar.train",
                    format!(
                        "a wrapping window of {} cells does not fit axis {axis} of {} cells",
                        2 * reach + 1,
                        dim
                    ),
                ));
            }
        }
        let box_n = (2 * (params.guard[0] + params.train[0]) + 1)
            * (2 * (params.guard[1] + params.train[1]) + 1);
        let guard_n = (2 * params.guard[0] + 1) * (2 * params.guard[1] + 1);
        let full_n = box_n - guard_n;
        if full_n == 0 {
            return Err(DspError::config("cfar.train", "no training cells"));
        }
        let mut scale = Vec::with_capacity(full_n + 1);
        let mut rank = Vec::with_capacity(full_n + 1);
        let mut noise_div = Vec::with_capacity(full_n + 1);
        for n in 0..=full_n {
            match params.kind {
                CfarKind::Ca => {
                    scale.push(ca_scale(n, params.pfa));
                    rank.push(0);
                    noise_div.push(1.0);
                }
                CfarKind::Os => {
                    let k = os_rank(n, params.os_rank);
                    scale.push(if n == 0 {
                        f64::INFINITY
                    } else {
                        os_scale(n, k, params.pfa)
                    });
                    rank.push(k);
                    // E[x_(k)] of n unit-mean exponentials.
                    noise_div.push((0..k).map(|i| 1.0 / (n - i) as f64).sum::<f64>().max(1e-30));
                }
            }
        }
        Ok(Self {
            params: *params,
            rows,
            cols,
            full_n,
            scale,
            rank,
            noise_div,
        })
    }

    pub fn params(&self) -> &Cfar2dParams {
        &self.params
    }
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }
    /// Training cells of a window that fits.
    pub fn full_training_cells(&self) -> usize {
        self.full_n
    }
    /// Scale for a full window.
    pub fn scale(&self) -> f64 {
        self.scale[self.full_n]
    }

    fn reach(&self, axis: usize) -> usize {
        self.params.guard[axis] + self.params.train[axis]
    }

    /// Whether the cell is tested at all (`Edge::Skip`).
    fn tested(&self, r: usize, c: usize) -> bool {
        let fits = |axis: usize, i: usize, dim: usize| {
            let w = self.reach(axis);
            self.params.edge[axis] != Edge::Skip || (i >= w && i + w < dim)
        };
        fits(0, r, self.rows) && fits(1, c, self.cols)
    }

    /// Visit the training cells of (r, c) as contiguous row segments.
    #[inline]
    fn for_each_segment<'a>(
        &self,
        map: &'a [f32],
        r: usize,
        c: usize,
        mut f: impl FnMut(&'a [f32]),
    ) {
        let (gr, gc) = (self.params.guard[0] as isize, self.params.guard[1] as isize);
        let (wr, wc) = (self.reach(0) as isize, self.reach(1) as isize);
        let (rows, cols) = (self.rows as isize, self.cols as isize);
        let (r, c) = (r as isize, c as isize);
        let mut span = |row: usize, lo: isize, hi: isize| {
            // [lo, hi] inclusive, in unwrapped column coordinates.
            if lo > hi {
                return;
            }
            let base = row * self.cols;
            match self.params.edge[1] {
                Edge::Wrap => {
                    let lo_w = lo.rem_euclid(cols);
                    let len = hi - lo + 1;
                    if lo_w + len <= cols {
                        f(&map[base + lo_w as usize..base + (lo_w + len) as usize]);
                    } else {
                        f(&map[base + lo_w as usize..base + cols as usize]);
                        f(&map[base..base + (lo_w + len - cols) as usize]);
                    }
                }
                Edge::Shrink | Edge::Skip => {
                    let (lo, hi) = (lo.max(0), hi.min(cols - 1));
                    if lo <= hi {
                        f(&map[base + lo as usize..base + hi as usize + 1]);
                    }
                }
            }
        };
        for dr in -wr..=wr {
            let rr = r + dr;
            let row = match self.params.edge[0] {
                Edge::Wrap => rr.rem_euclid(rows),
                Edge::Shrink | Edge::Skip => {
                    if rr < 0 || rr >= rows {
                        continue;
                    }
                    rr
                }
            } as usize;
            if dr.abs() <= gr {
                span(row, c - wc, c - gc - 1);
                span(row, c + gc + 1, c + wc);
            } else {
                span(row, c - wc, c + wc);
            }
        }
    }

    /// Training cells of (r, c), from the geometry alone.
    fn window_len(&self, r: usize, c: usize) -> usize {
        let fits = |axis: usize, i: usize, dim: usize| {
            let w = self.reach(axis);
            self.params.edge[axis] == Edge::Wrap || (i >= w && i + w < dim)
        };
        if fits(0, r, self.rows) && fits(1, c, self.cols) {
            return self.full_n;
        }
        let clip = |axis: usize, i: usize, lo: isize, hi: isize, dim: usize| -> usize {
            let (lo, hi) = (i as isize + lo, i as isize + hi);
            match self.params.edge[axis] {
                Edge::Wrap => (hi - lo + 1).max(0) as usize,
                _ => (hi.min(dim as isize - 1) - lo.max(0) + 1).max(0) as usize,
            }
        };
        let (gr, gc) = (self.params.guard[0] as isize, self.params.guard[1] as isize);
        let (wr, wc) = (self.reach(0) as isize, self.reach(1) as isize);
        let box_rows = clip(0, r, -wr, wr, self.rows);
        let box_cols = clip(1, c, -wc, wc, self.cols);
        let g_rows = clip(0, r, -gr, gr, self.rows);
        let g_cols = clip(1, c, -gc, gc, self.cols);
        box_rows * box_cols - g_rows * g_cols
    }

    /// Length of the summed-area table `build_integral` fills: `(rows + 1) × (cols + 1)`.
    pub fn integral_len(&self) -> usize {
        (self.rows + 1) * (self.cols + 1)
    }

    /// Summed-area table of `map` (f64, so differences of large prefix sums stay exact to
    /// ~1e-12 of the frame's total), for O(1) CA window sums.
    pub fn build_integral(&self, map: &[f32], table: &mut [f64]) {
        let w = self.cols + 1;
        table[..w].iter_mut().for_each(|v| *v = 0.0);
        for r in 0..self.rows {
            let mut acc = 0.0f64;
            table[(r + 1) * w] = 0.0;
            for c in 0..self.cols {
                acc += map[r * self.cols + c] as f64;
                table[(r + 1) * w + c + 1] = table[r * w + c + 1] + acc;
            }
        }
    }

    /// Up to two in-map intervals of the unwrapped inclusive range [lo, hi] along `axis`.
    #[inline]
    fn intervals(&self, axis: usize, lo: isize, hi: isize) -> [(usize, usize); 2] {
        let dim = if axis == 0 { self.rows } else { self.cols } as isize;
        const NONE: (usize, usize) = (1, 0);
        match self.params.edge[axis] {
            Edge::Wrap => {
                let lo_w = lo.rem_euclid(dim);
                let len = hi - lo + 1;
                if lo_w + len <= dim {
                    [(lo_w as usize, (lo_w + len - 1) as usize), NONE]
                } else {
                    [
                        (lo_w as usize, (dim - 1) as usize),
                        (0, (lo_w + len - dim - 1) as usize),
                    ]
                }
            }
            Edge::Shrink | Edge::Skip => {
                let (lo, hi) = (lo.max(0), hi.min(dim - 1));
                if lo <= hi {
                    [(lo as usize, hi as usize), NONE]
                } else {
                    [NONE, NONE]
                }
            }
        }
    }

    #[inline]
    fn rect_sum(&self, table: &[f64], r: usize, c: usize, hr: usize, hc: usize) -> f64 {
        let w = self.cols + 1;
        let (r, c, hr, hc) = (r as isize, c as isize, hr as isize, hc as isize);
        let mut sum = 0.0;
        for (r0, r1) in self.intervals(0, r - hr, r + hr) {
            if r0 > r1 {
                continue;
            }
            for (c0, c1) in self.intervals(1, c - hc, c + hc) {
                if c0 > c1 {
                    continue;
                }
                sum += table[(r1 + 1) * w + c1 + 1]
                    - table[r0 * w + c1 + 1]
                    - table[(r1 + 1) * w + c0]
                    + table[r0 * w + c0];
            }
        }
        sum
    }

    /// Is cell (r, c) above its threshold? As [`Self::is_detection`], but a CA window is
    /// summed from the table of [`Self::build_integral`] in constant time.
    #[inline]
    pub fn is_detection_with(&self, map: &[f32], table: &[f64], r: usize, c: usize) -> bool {
        if self.params.kind == CfarKind::Os || table.len() != self.integral_len() {
            return self.is_detection(map, r, c);
        }
        if !self.tested(r, c) {
            return false;
        }
        let x = map[r * self.cols + c];
        let n = self.window_len(r, c);
        let scale = self.scale[n];
        if !scale.is_finite() || !x.is_finite() || x <= 0.0 {
            return false;
        }
        let outer = self.rect_sum(table, r, c, self.reach(0), self.reach(1));
        let guard = self.rect_sum(table, r, c, self.params.guard[0], self.params.guard[1]);
        x as f64 > scale * (outer - guard).max(0.0) / n as f64
    }

    /// Is cell (r, c) above its threshold? The OS test counts the cells below `x / α`
    /// instead of sorting: `x > α x_(k)` exactly when at least k cells lie below `x / α`.
    #[inline]
    pub fn is_detection(&self, map: &[f32], r: usize, c: usize) -> bool {
        if !self.tested(r, c) {
            return false;
        }
        let x = map[r * self.cols + c];
        let n = self.window_len(r, c);
        let scale = self.scale[n];
        if !scale.is_finite() || !x.is_finite() || x <= 0.0 {
            return false;
        }
        match self.params.kind {
            CfarKind::Ca => {
                let mut sum = 0.0f32;
                self.for_each_segment(map, r, c, |s| sum += s.iter().sum::<f32>());
                x as f64 > scale * sum as f64 / n as f64
            }
            CfarKind::Os => {
                let limit = (x as f64 / scale) as f32;
                let mut below = 0usize;
                self.for_each_segment(map, r, c, |s| {
                    below += s.iter().map(|&v| (v < limit) as usize).sum::<usize>()
                });
                below >= self.rank[n]
            }
        }
    }

    /// Detection mask of the whole map (`out[r * cols + c]`), rows in parallel. Returns the
    /// number of detections. Maps of the wrong size detect nothing.
    pub fn detect(&self, map: &[f32], out: &mut [bool]) -> usize {
        let cells = self.rows * self.cols;
        if map.len() != cells || out.len() != cells {
            out.iter_mut().for_each(|o| *o = false);
            return 0;
        }
        out.par_chunks_mut(self.cols)
            .enumerate()
            .map(|(r, row)| {
                let mut n = 0;
                for (c, o) in row.iter_mut().enumerate() {
                    *o = self.is_detection(map, r, c);
                    n += *o as usize;
                }
                n
            })
            .sum()
    }

    /// Threshold and noise estimate of one cell; `scratch` holds the OS window (reserve
    /// `full_training_cells()` once to stay allocation-free). `None` for untested cells.
    pub fn cell(
        &self,
        map: &[f32],
        r: usize,
        c: usize,
        scratch: &mut Vec<f32>,
    ) -> Option<CfarCell> {
        if r >= self.rows || c >= self.cols || map.len() != self.rows * self.cols {
            return None;
        }
        if !self.tested(r, c) {
            return None;
        }
        let n = self.window_len(r, c);
        if n == 0 {
            return None;
        }
        let stat = match self.params.kind {
            CfarKind::Ca => {
                let mut sum = 0.0f64;
                self.for_each_segment(map, r, c, |s| {
                    sum += s.iter().map(|&v| v as f64).sum::<f64>()
                });
                sum / n as f64
            }
            CfarKind::Os => {
                scratch.clear();
                self.for_each_segment(map, r, c, |s| scratch.extend_from_slice(s));
                let k = self.rank[n];
                let (_, kth, _) = scratch.select_nth_unstable_by(k - 1, |a, b| a.total_cmp(b));
                *kth as f64
            }
        };
        let threshold = self.scale[n] * stat;
        let x = map[r * self.cols + c] as f64;
        Some(CfarCell {
            threshold: threshold as f32,
            noise: (stat / self.noise_div[n]) as f32,
            n,
            detected: x > threshold,
        })
    }
}

/// A planned 1-D CFAR: a 2-D CFAR of one row.
#[derive(Debug, Clone)]
pub struct Cfar1d {
    inner: Cfar2d,
}

impl Cfar1d {
    pub fn new(params: &CfarParams, len: usize) -> Result<Self, DspError> {
        let p = Cfar2dParams {
            kind: params.kind,
            pfa: params.pfa,
            guard: [0, params.guard],
            train: [0, params.train],
            os_rank: params.os_rank,
            edge: [Edge::Shrink, params.edge],
        };
        Ok(Self {
            inner: Cfar2d::new(&p, 1, len)?,
        })
    }
    pub fn len(&self) -> usize {
        self.inner.cols
    }
    pub fn is_empty(&self) -> bool {
        self.inner.cols == 0
    }
    pub fn full_training_cells(&self) -> usize {
        self.inner.full_n
    }
    pub fn is_detection(&self, x: &[f32], i: usize) -> bool {
        i < self.inner.cols && x.len() == self.inner.cols && self.inner.is_detection(x, 0, i)
    }
    /// Detection mask of `x`; returns the count. Runs on the calling thread.
    pub fn detect(&self, x: &[f32], out: &mut [bool]) -> usize {
        if x.len() != self.inner.cols || out.len() != x.len() {
            out.iter_mut().for_each(|o| *o = false);
            return 0;
        }
        let mut n = 0;
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.inner.is_detection(x, 0, i);
            n += *o as usize;
        }
        n
    }
    pub fn cell(&self, x: &[f32], i: usize, scratch: &mut Vec<f32>) -> Option<CfarCell> {
        self.inner.cell(x, 0, i, scratch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ca_scale_is_the_closed_form() {
        // N = 16, Pfa = 1e-4: 16 (1e-4^(-1/16) - 1)
        let a = ca_scale(16, 1e-4);
        assert!((a - 16.0 * (10f64.powf(4.0 / 16.0) - 1.0)).abs() < 1e-12);
        // (1 + α/N)^-N recovers Pfa
        assert!(((1.0 + a / 16.0).powi(-16) - 1e-4).abs() < 1e-15);
    }

    #[test]
    fn os_scale_solves_the_product_formula() {
        for (n, k) in [(16, 12), (24, 18), (1, 1), (72, 54)] {
            let t = os_scale(n, k, 1e-4);
            assert!((os_pfa(n, k, t) / 1e-4 - 1.0).abs() < 1e-9, "n {n} k {k}");
        }
        // k = N = 1: Pfa = 1 / (1 + T)
        assert!((os_scale(1, 1, 0.01) - 99.0).abs() < 1e-9);
    }

    #[test]
    fn shrunk_windows_count_their_cells() {
        let p = Cfar2dParams {
            kind: CfarKind::Ca,
            pfa: 1e-3,
            guard: [1, 1],
            train: [2, 2],
            os_rank: 0.75,
            edge: [Edge::Shrink, Edge::Wrap],
        };
        let cfar = Cfar2d::new(&p, 20, 20).unwrap();
        let map = vec![1.0f32; 400];
        for (r, c) in [(0, 0), (1, 5), (10, 19), (19, 3)] {
            let mut n = 0;
            cfar.for_each_segment(&map, r, c, |s| n += s.len());
            assert_eq!(n, cfar.window_len(r, c), "({r}, {c})");
        }
        assert_eq!(cfar.window_len(10, 10), 49 - 9);
    }

    #[test]
    fn summed_area_ca_decides_as_the_direct_sum() {
        let (rows, cols) = (23, 17);
        let mut state = 7u64;
        let map: Vec<f32> = (0..rows * cols)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                -((((state >> 11) as f64 + 1.0) / (1u64 << 53) as f64).ln()) as f32
            })
            .collect();
        for edge in [
            [Edge::Shrink, Edge::Wrap],
            [Edge::Wrap, Edge::Shrink],
            [Edge::Skip, Edge::Skip],
        ] {
            let p = Cfar2dParams {
                kind: CfarKind::Ca,
                pfa: 0.05,
                guard: [1, 2],
                train: [3, 2],
                os_rank: 0.75,
                edge,
            };
            let cfar = Cfar2d::new(&p, rows, cols).unwrap();
            let mut table = vec![0.0; cfar.integral_len()];
            cfar.build_integral(&map, &mut table);
            let mut hits = 0;
            for r in 0..rows {
                for c in 0..cols {
                    let a = cfar.is_detection(&map, r, c);
                    assert_eq!(
                        a,
                        cfar.is_detection_with(&map, &table, r, c),
                        "{edge:?} ({r}, {c})"
                    );
                    hits += a as usize;
                }
            }
            assert!(hits > 0);
        }
    }

    #[test]
    fn bad_parameters_are_refused() {
        let mut p = Cfar2dParams {
            kind: CfarKind::Os,
            pfa: 1.5,
            guard: [1, 1],
            train: [2, 2],
            os_rank: 0.75,
            edge: [Edge::Wrap, Edge::Wrap],
        };
        assert!(Cfar2d::new(&p, 10, 10).is_err());
        p.pfa = 1e-3;
        assert!(Cfar2d::new(&p, 4, 10).is_err()); // 7-cell wrapping window on 4 rows
        assert!(Cfar2d::new(&p, 10, 10).is_ok());
    }
}
