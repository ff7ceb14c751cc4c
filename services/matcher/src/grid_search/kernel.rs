//! The scorer of the grid search: for one candidate translation of the radar, the Pearson
//! correlation of the previous scan's ROI samples with the current scan read at their moved
//! positions, for a whole block of candidate rotations at once.
//!
//! What it computes, per candidate (c, θ) (see [`reference_score`], the same definition
//! written out plainly, in `f64`, one candidate at a time): each ROI sample `p` (ground
//! plane, previous radar frame; height² `h2` above or below the radar) is seen at
//! `d = R(−θ)(p − c)`, slant range `√(|d|² + h2)`, direction cosine `u = d_y / range` (what a
//! linear array measures: the sine of the map azimuth); it counts when it is in front of
//! the radar, its range bin is in `(0, n_range − 1]` and its azimuth bin (uniform-angle grid:
//! linear in asin u; sine grid: linear in u) in `[0, n_azimuth − 1]`; the current scan is
//! read there bilinearly in (range bin, azimuth bin); the score is Pearson's r of the counted
//! (previous value, current value) pairs, −∞ with fewer than `min_n` of them, 0 when either
//! side is constant. In the plane (`h2 = 0`) the azimuth is the bearing `atan2(d)`.
//!
//! How it is organised (the hot loop of the search; seed 001's grids score 9261 + 729·k
//! candidates × 1600 samples per frame):
//!
//! - per translation, once per sample (not per rotation): slant range, range bin and
//!   weight, and the direction (uniform-angle grid: its azimuth bin linearised about the
//!   centre rotation θc, exact there and in the plane, and the bins it moves per bin of
//!   rotation, `gain` = 1 in the plane, so that a rotation is one multiply-add; sine grid:
//!   its direction cosines over the slant range, so that a rotation is two multiply-adds,
//!   exact, no trigonometry). This pass is branch-free and vectorises.
//! - per sample, for a block of up to [`BLOCK`] rotations: the azimuth bins of all the
//!   rotations (one vector op per 8 or 16 rotations), their span, the range-interpolated
//!   line of the current scan over that span (contiguous loads: the bilinear read's range
//!   half, shared by every rotation), then each rotation's value is a linear interpolation
//!   along that line: permutes from two or three registers (AVX-512, spans of ≤ 48
//!   columns: seed 001's coarse block of 21 rotations on maps of ≥ 0.45° bins) or a gather
//!   from L1. Three running sums per rotation (Σy, Σy², Σxy) stay in registers;
//!   Σ1, Σx, Σx² are shared by all rotations in which the sample is inside the scan (almost
//!   always) and kept per rotation only otherwise.
//! - nothing allocates once the per-thread scratch has grown to the sample count; rayon
//!   splits the translations, each thread with its own scratch.
//!
//! The portable path is generic over `f32` / `f64` (`f64` is what the tests compare with the
//! reference to 1e-9); the search runs `f32` (the tests show it picks the reference's cell),
//! with AVX-512 or AVX2 + FMA for the per-sample rotation block when the CPU has them: one
//! kernel for both, over a lane-vector trait (`simd`).

use super::scan::fast_atan2;
use super::view::{Acc, Rot, Samples, View};
use std::ops::{Add, AddAssign, Mul, Sub};

/// The AVX2 and AVX-512 paths: one block kernel over a lane-vector trait.
#[cfg(target_arch = "x86_64")]
mod simd;
#[cfg(target_arch = "x86_64")]
use simd::{avx2, avx512};

/// Rotations scored together per pass over the samples.
pub(super) const BLOCK: usize = 32;
/// Vector width the rotation blocks are padded to (`f32` × 8 = one AVX2 register).
const LANES: usize = 8;

/// The float type of a scorer instantiation.
pub(super) trait Real:
    Copy
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + AddAssign
    + std::fmt::Debug
{
    const ZERO: Self;
    const ONE: Self;
    fn of_f32(v: f32) -> Self;
    fn of_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn div(self, d: Self) -> Self;
    /// `f32`: [`fast_atan2`]; `f64`: `std`'s.
    fn atan2(y: Self, x: Self) -> Self;
    fn max(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    /// Truncation of a finite value in `[0, 2³¹)`.
    fn trunc_index(self) -> usize;
    fn of_index(i: usize) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn of_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn of_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn div(self, d: Self) -> Self {
        self / d
    }
    #[inline(always)]
    fn atan2(y: Self, x: Self) -> Self {
        fast_atan2(y, x)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f32::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f32::min(self, o)
    }
    #[inline(always)]
    fn trunc_index(self) -> usize {
        debug_assert!((0.0..2_147_483_648.0).contains(&self), "{self}");
        // SAFETY: callers pass clamped, finite, non-negative values below 2³¹ (checked in
        // debug builds above); `as` would add a saturating sequence to the hot loop.
        unsafe { self.to_int_unchecked::<i32>() as usize }
    }
    #[inline(always)]
    fn of_index(i: usize) -> Self {
        i as f32
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn of_f32(v: f32) -> Self {
        v as f64
    }
    #[inline(always)]
    fn of_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn div(self, d: Self) -> Self {
        self / d
    }
    #[inline(always)]
    fn atan2(y: Self, x: Self) -> Self {
        f64::atan2(y, x)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    #[inline(always)]
    fn trunc_index(self) -> usize {
        debug_assert!((0.0..2_147_483_648.0).contains(&self), "{self}");
        // SAFETY: as for f32.
        unsafe { self.to_int_unchecked::<i32>() as usize }
    }
    #[inline(always)]
    fn of_index(i: usize) -> Self {
        i as f64
    }
}

/// Per-translation, per-sample terms, and the line buffer; reused between calls.
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch<T> {
    /// Grid index of the start of the sample's lower range row.
    row: Vec<u32>,
    /// Range weight towards the next row.
    wr: Vec<T>,
    /// Uniform-angle grid: azimuth bin at θ = 0 of the linearisation. Sine grid: bearing
    /// cosine over the slant range.
    a: Vec<T>,
    /// Uniform-angle grid: bins the sample moves per bin of rotation (1 in the plane; less
    /// for a scatterer above or below the radar, whose map azimuth is asin(cos el · sin β)).
    gain: Vec<T>,
    /// Sine grid: bearing sine.
    b: Vec<T>,
    /// Range bin inside the scan (the rotation cannot change that).
    ok: Vec<bool>,
    /// The current scan interpolated in range along one sample's row, over the azimuth
    /// span of the rotation block.
    line: Vec<T>,
}

/// The view's constants in the scorer's float type.
#[derive(Debug, Clone, Copy)]
struct Consts<T> {
    inv_range_bin: T,
    max_rb: T,
    max_ab: T,
    first: T,
    inv_step: T,
}

impl<T: Real> Consts<T> {
    fn new(v: &View) -> Self {
        Consts {
            inv_range_bin: T::of_f64(v.inv_range_bin),
            max_rb: T::of_f64(v.max_rb),
            max_ab: T::of_f64(v.max_ab),
            first: T::of_f64(v.first),
            inv_step: T::of_f64(v.inv_step),
        }
    }
}

/// One block's rotation terms, padded to the whole block by repeating the last (so that any
/// vector width sees sensible padding lanes, which keep the lines short).
#[derive(Debug, Clone, Copy)]
struct RotBlock<T> {
    /// Real rotations in the block.
    k: usize,
    /// `k` rounded up to [`LANES`].
    kpad: usize,
    shift: [T; BLOCK],
    cos: [T; BLOCK],
    sin: [T; BLOCK],
}

impl<T: Real> RotBlock<T> {
    fn new(rots: &[Rot]) -> Self {
        debug_assert!(!rots.is_empty() && rots.len() <= BLOCK);
        let k = rots.len();
        let kpad = k.div_ceil(LANES) * LANES;
        let mut b = RotBlock {
            k,
            kpad,
            shift: [T::ZERO; BLOCK],
            cos: [T::ZERO; BLOCK],
            sin: [T::ZERO; BLOCK],
        };
        for i in 0..BLOCK {
            let r = &rots[i.min(k - 1)];
            b.shift[i] = T::of_f64(r.shift_bins);
            b.cos[i] = T::of_f64(r.cos);
            b.sin[i] = T::of_f64(r.sin);
        }
        b
    }
}

/// The running sums of one translation and one rotation block.
#[derive(Debug, Clone, Copy)]
struct Sums<T> {
    /// Per rotation: Σy, Σy², Σxy over the samples inside.
    y: [T; BLOCK],
    yy: [T; BLOCK],
    xy: [T; BLOCK],
    /// Samples inside in every rotation of the block: Σ1, Σx, Σx².
    all_n: u32,
    all_x: T,
    all_xx: T,
    /// Per rotation, of the other samples: Σ1, Σx, Σx² of those inside.
    part_n: [T; BLOCK],
    part_x: [T; BLOCK],
    part_xx: [T; BLOCK],
}

impl<T: Real> Sums<T> {
    fn new() -> Self {
        let z = [T::ZERO; BLOCK];
        Sums {
            y: z,
            yy: z,
            xy: z,
            all_n: 0,
            all_x: T::ZERO,
            all_xx: T::ZERO,
            part_n: z,
            part_x: z,
            part_xx: z,
        }
    }

    fn write<O: Score>(&self, k: usize, min_n: u32, out: &mut [O]) {
        for (i, o) in out.iter_mut().enumerate().take(k) {
            let acc = Acc {
                n: self.all_n + self.part_n[i].to_f64() as u32,
                sx: self.all_x.to_f64() + self.part_x[i].to_f64(),
                sxx: self.all_xx.to_f64() + self.part_xx[i].to_f64(),
                sy: self.y[i].to_f64(),
                syy: self.yy[i].to_f64(),
                sxy: self.xy[i].to_f64(),
            };
            *o = O::of_f64(acc.pearson_f64(min_n));
        }
    }
}

/// What a score is stored as: `f32` in the search's grids, `f64` in the tests.
pub(super) trait Score: Copy {
    fn of_f64(v: f64) -> Self;
}
impl Score for f32 {
    fn of_f64(v: f64) -> Self {
        v as f32
    }
}
impl Score for f64 {
    fn of_f64(v: f64) -> Self {
        v
    }
}

/// Per-translation terms of every sample (branch-free; vectorises). `theta_c`: the rotation
/// the uniform-angle grid's azimuths are linearised about (the centre of the rotations
/// scored; exact there, and in the plane everywhere).
#[inline(always)]
fn prepare<T: Real>(
    v: &View,
    k: &Consts<T>,
    s: &Samples,
    c: [f64; 2],
    theta_c: f64,
    sc: &mut Scratch<T>,
) {
    let n = s.val.len();
    sc.row.resize(n, 0);
    sc.wr.resize(n, T::ZERO);
    sc.a.resize(n, T::ZERO);
    sc.b.resize(n, T::ZERO);
    sc.gain.resize(n, T::ONE);
    sc.ok.resize(n, false);
    let (cx, cy) = (T::of_f64(c[0]), T::of_f64(c[1]));
    let (cos_c, sin_c, theta_c) = (
        T::of_f64(theta_c.cos()),
        T::of_f64(theta_c.sin()),
        T::of_f64(theta_c),
    );
    let stride = v.stride;
    let (px, py, h2) = (&s.px[..n], &s.py[..n], &s.h2[..n]);
    let (row, wr, ok) = (&mut sc.row[..n], &mut sc.wr[..n], &mut sc.ok[..n]);
    let (a, b, gain) = (&mut sc.a[..n], &mut sc.b[..n], &mut sc.gain[..n]);
    for i in 0..n {
        let (dx, dy) = (T::of_f32(px[i]) - cx, T::of_f32(py[i]) - cy);
        let h2 = T::of_f32(h2[i]);
        // Slant range: the map's range axis.
        let r = (dx * dx + dy * dy + h2).sqrt();
        let rb = r * k.inv_range_bin;
        // Range does not change with rotation: out of range here is out for all. NaN fails.
        let inside = r > T::ZERO && rb <= k.max_rb;
        let rb = if inside { rb } else { T::ZERO };
        let r0 = rb.trunc_index();
        row[i] = (r0 * stride) as u32;
        wr[i] = rb - T::of_index(r0);
        ok[i] = inside;
        if v.sine {
            // Direction cosines over the slant range: their rotation is exact. r = 0 gives
            // NaN, and `ok` is false then.
            a[i] = dx.div(r);
            b[i] = dy.div(r);
        } else {
            // The ground point turned by −θc; its map azimuth asin(y / r) and how fast that
            // moves with θ about θc (|x| / √(x² + h²): 1 in the plane).
            let (x, y) = (dx * cos_c + dy * sin_c, dy * cos_c - dx * sin_c);
            let xh = (x * x + h2).sqrt();
            let behind = x < T::ZERO;
            let alpha = T::atan2(y, if behind { T::ZERO - xh } else { xh });
            let g = if xh > T::ZERO {
                (if behind { T::ZERO - x } else { x }).div(xh)
            } else {
                T::ONE
            };
            gain[i] = g;
            a[i] = (alpha + g * theta_c - k.first) * k.inv_step;
        }
    }
}

/// The azimuth bin of one sample under rotation `i` of the block, clamped into the scan, and
/// whether it is inside (sine grids: in front of the radar, too).
#[inline(always)]
fn azimuth_bin<T: Real>(
    sine: bool,
    k: &Consts<T>,
    rb: &RotBlock<T>,
    i: usize,
    a: T,
    b: T,
    gain: T,
) -> (T, bool) {
    let (ab, front) = if sine {
        // Bearing φ − θ: its sine and cosine without trigonometry.
        let sn = b * rb.cos[i] - a * rb.sin[i];
        let cs = a * rb.cos[i] + b * rb.sin[i];
        ((sn - k.first) * k.inv_step, cs >= T::ZERO)
    } else {
        (a - gain * rb.shift[i], true)
    };
    let inside = front && ab >= T::ZERO && ab <= k.max_ab;
    // NaN clamps to 0 (`max` returns the other operand).
    (ab.max(T::ZERO).min(k.max_ab), inside)
}

/// The portable per-sample loop over one rotation block.
#[inline(always)]
fn block_portable<T: Real>(
    v: &View,
    k: &Consts<T>,
    s: &Samples,
    rb: &RotBlock<T>,
    sc: &mut Scratch<T>,
) -> Sums<T> {
    let mut sums = Sums::new();
    let grid = v.grid;
    let stride = v.stride;
    let kpad = rb.kpad;
    let mut abc = [T::ZERO; BLOCK];
    let mut m = [T::ZERO; BLOCK];
    for i in 0..s.val.len() {
        if !sc.ok[i] {
            continue;
        }
        let x = T::of_f32(s.val[i]);
        let (a, b, wr, g) = (sc.a[i], sc.b[i], sc.wr[i], sc.gain[i]);
        let (mut lo, mut hi) = (k.max_ab, T::ZERO);
        let mut all_in = true;
        for j in 0..kpad {
            let (ab, inside) = azimuth_bin(v.sine, k, rb, j, a, b, g);
            abc[j] = ab;
            m[j] = if inside { T::ONE } else { T::ZERO };
            all_in &= inside || j >= rb.k;
            lo = lo.min(ab);
            hi = hi.max(ab);
        }
        // The range-interpolated line over columns base..=top (top ≤ n_azimuth: the
        // duplicated last column).
        let base = lo.trunc_index();
        let top = hi.trunc_index() + 1;
        let row = sc.row[i] as usize;
        let lower = &grid[row + base..=row + top];
        let upper = &grid[row + stride + base..=row + stride + top];
        sc.line.clear();
        sc.line.extend(
            lower
                .iter()
                .zip(upper)
                .map(|(&g0, &g1)| T::of_f32(g0) + (T::of_f32(g1) - T::of_f32(g0)) * wr),
        );
        let line = &sc.line[..];
        for j in 0..kpad {
            let f = abc[j].trunc_index();
            let wa = abc[j] - T::of_index(f);
            let (y0, y1) = (line[f - base], line[f - base + 1]);
            let y = y0 + (y1 - y0) * wa;
            let ym = y * m[j];
            sums.y[j] += ym;
            sums.yy[j] += ym * y;
            sums.xy[j] += x * ym;
        }
        if all_in {
            sums.all_n += 1;
            sums.all_x += x;
            sums.all_xx += x * x;
        } else {
            let part = sums
                .part_n
                .iter_mut()
                .zip(&mut sums.part_x)
                .zip(&mut sums.part_xx);
            for (((n, sx), sxx), &m) in part.zip(&m).take(kpad) {
                *n += m;
                *sx += m * x;
                *sxx += m * x * x;
            }
        }
    }
    sums
}

/// The rotation the azimuths are linearised about: the middle of those scored.
fn centre_rotation(rots: &[Rot]) -> f64 {
    rots.get(rots.len() / 2).map_or(0.0, |r| r.theta)
}

/// Score every rotation in `rots` for the radar translation `c` on the portable path:
/// `out[k]` is the Pearson correlation of the candidate (c, rots[k]).
pub(super) fn score_translation_portable<T: Real, O: Score>(
    view: &View,
    s: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [O],
    sc: &mut Scratch<T>,
) {
    let k = Consts::<T>::new(view);
    prepare(view, &k, s, c, centre_rotation(rots), sc);
    for (rots, out) in rots.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
        let rb = RotBlock::<T>::new(rots);
        block_portable(view, &k, s, &rb, sc).write(rb.k, min_n, out);
    }
}

thread_local! {
    /// Per-thread scratch of [`score_translation`], kept between calls so that a search
    /// allocates nothing in steady state.
    static SCRATCH: std::cell::RefCell<Scratch<f32>> =
        std::cell::RefCell::new(Scratch::default());
}

/// Which `f32` path [`score_translation`] takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Path {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// The fastest path this CPU supports.
pub(super) fn best_path() -> Path {
    #[cfg(target_arch = "x86_64")]
    {
        if avx512::available() {
            return Path::Avx512;
        }
        if avx2::available() {
            return Path::Avx2;
        }
    }
    Path::Portable
}

/// The search's scorer: `f32`, per-thread scratch, the fastest path the CPU supports.
pub(super) fn score_translation(
    view: &View,
    s: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [f32],
) {
    score_translation_on(best_path(), view, s, c, rots, min_n, out);
}

/// [`score_translation`] on a chosen path (tests compare them).
pub(super) fn score_translation_on(
    path: Path,
    view: &View,
    s: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [f32],
) {
    SCRATCH.with(|sc| {
        let sc = &mut *sc.borrow_mut();
        match path {
            Path::Portable => score_translation_portable(view, s, c, rots, min_n, out, sc),
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => {
                assert!(avx2::available(), "AVX2 path on a CPU without AVX2 + FMA");
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                unsafe { avx2::score_translation(view, s, c, rots, min_n, out, sc) }
            }
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => {
                assert!(
                    avx512::available(),
                    "AVX-512 path on a CPU without AVX-512F"
                );
                // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked above).
                unsafe { avx512::score_translation(view, s, c, rots, min_n, out, sc) }
            }
        }
    });
}

/// The score of one candidate (radar cx, cy, θ) written out plainly: `f64` throughout,
/// `std` trigonometry, one sample at a time, a two-pass Pearson. The definition the fast
/// scorers are tested against.
pub(super) fn reference_score(view: &View, s: &Samples, cand: [f64; 3], min_n: u32) -> f64 {
    reference_pearson(&reference_pairs(view, s, cand), min_n)
}

/// The (previous, current) value pairs the reference scores: the samples inside the scan.
fn reference_pairs(view: &View, s: &Samples, cand: [f64; 3]) -> Vec<(f64, f64)> {
    let range_bin = 1.0 / view.inv_range_bin;
    let step = 1.0 / view.inv_step;
    let mut pairs = Vec::new();
    for (((&px, &py), &h2), &x) in s.px.iter().zip(&s.py).zip(&s.h2).zip(&s.val) {
        let (dx, dy) = (px as f64 - cand[0], py as f64 - cand[1]);
        let Some((r, u, front)) = slant_direction(dx, dy, h2 as f64, cand[2]) else {
            continue;
        };
        let rb = r / range_bin;
        if rb > view.max_rb {
            continue;
        }
        // Behind the radar is outside every map (they span at most ±90°).
        if !front {
            continue;
        }
        let ab = if view.sine {
            (u - view.first) / step
        } else {
            (u.asin() - view.first) / step
        };
        if !(ab >= 0.0 && ab <= view.max_ab) {
            continue;
        }
        let (r0, a0) = (rb.floor() as usize, ab.floor() as usize);
        let (wr, wa) = (rb - r0 as f64, ab - a0 as f64);
        let at = |r: usize, a: usize| view.grid[r * view.stride + a] as f64;
        let lo = at(r0, a0) * (1.0 - wr) + at(r0 + 1, a0) * wr;
        let hi = at(r0, a0 + 1) * (1.0 - wr) + at(r0 + 1, a0 + 1) * wr;
        pairs.push((x as f64, lo * (1.0 - wa) + hi * wa));
    }
    pairs
}

/// Where a point `(dx, dy)` of the ground plane relative to the radar, `h2` (height²) above
/// or below it, appears once the radar has turned by `theta`: its slant range, the y
/// direction cosine (the sine of its map azimuth: a linear array measures sin β · cos el),
/// and whether it is in front. `None` at the radar itself.
pub(super) fn slant_direction(dx: f64, dy: f64, h2: f64, theta: f64) -> Option<(f64, f64, bool)> {
    let (s, c) = theta.sin_cos();
    let (x, y) = (dx * c + dy * s, dy * c - dx * s);
    let r = (x * x + y * y + h2).sqrt();
    (r > 0.0).then(|| (r, y / r, x >= 0.0))
}

/// Two-pass Pearson with the running sums' conventions (−∞ below `min_n`, 0 if constant).
fn reference_pearson(pairs: &[(f64, f64)], min_n: u32) -> f64 {
    let n = pairs.len();
    if n < min_n.max(2) as usize {
        return f64::NEG_INFINITY;
    }
    let nf = n as f64;
    let mx = pairs.iter().map(|p| p.0).sum::<f64>() / nf;
    let my = pairs.iter().map(|p| p.1).sum::<f64>() / nf;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for &(x, y) in pairs {
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
        sxy += (x - mx) * (y - my);
    }
    // The same degeneracy rule as the running sums (n·Σ(x − x̄)² ≤ 1e-12 n²).
    if !(sxx > 1e-12 * nf && syy > 1e-12 * nf) {
        return 0.0;
    }
    (sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::super::synthetic::{Blob, Psf, Scene};
    use super::super::{
        rot, AzimuthGrid, GridMatcher, GridSearchConfig, Scan, ScanGeometry, Scorer,
    };
    use super::*;
    use egoradar_types::msg::Detection;
    use egoradar_types::Se2;

    /// Deterministic uniform numbers in [lo, hi).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self, lo: f64, hi: f64) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    /// The test crate's grids: 181 bins over ±90° in angle; 121 bins uniform in sine over
    /// ±70° (wide bins at the edges); and the benchmark's 181 bins uniform in sine over ±90°
    /// (bins of 0.64° at boresight: the coarse block spans more than 32 columns there).
    fn grids() -> [(&'static str, ScanGeometry); 3] {
        let s = 70f64.to_radians().sin();
        [
            (
                "angle",
                ScanGeometry::new(
                    256,
                    181,
                    0.078,
                    AzimuthGrid::UniformAngle {
                        first_rad: -90f64.to_radians(),
                        step_rad: 1f64.to_radians(),
                    },
                )
                .unwrap(),
            ),
            (
                "sine",
                ScanGeometry::new(
                    256,
                    121,
                    0.078,
                    AzimuthGrid::UniformSine {
                        first: -s,
                        step: 2.0 * s / 120.0,
                    },
                )
                .unwrap(),
            ),
            (
                "sine-181",
                ScanGeometry::new(
                    256,
                    181,
                    0.078,
                    AzimuthGrid::UniformSine {
                        first: -1.0,
                        step: 2.0 / 180.0,
                    },
                )
                .unwrap(),
            ),
        ]
    }

    /// A random scene, its scan before and after a random motion, the ROI samples of its
    /// strongest 64 keypoints (in a matcher), and the overlap floor.
    fn setup(g: &ScanGeometry, seed: u64) -> (GridMatcher, Scan, Scan, u32, Vec<Detection>) {
        let mut rng = Lcg(seed);
        let scene = Scene {
            blobs: (0..70)
                .map(|_| Blob {
                    x_m: rng.next(1.0, 18.0),
                    y_m: rng.next(-14.0, 14.0),
                    z_m: 0.0,
                    power: 10f64.powf(rng.next(3.5, 6.5)),
                })
                .collect(),
            psf: Psf {
                range_sigma_m: 0.09,
                azimuth_sigma_rad: 2.5f64.to_radians(),
            },
            noise_power: 1.0,
        };
        let truth = Se2::new(
            rng.next(-0.6, 0.6),
            rng.next(-0.6, 0.6),
            rng.next(-0.15, 0.15),
        );
        let cfg = GridSearchConfig::default();
        let mut p = Vec::new();
        scene.render(g, Se2::IDENTITY, Se2::IDENTITY, seed, &mut p);
        let prev = Scan::from_power(*g, 0, &p, Se2::IDENTITY, &cfg).unwrap();
        scene.render(g, Se2::IDENTITY, truth, seed + 1, &mut p);
        let curr = Scan::from_power(*g, 1, &p, Se2::IDENTITY, &cfg).unwrap();
        let kps = scene.keypoints(g, Se2::IDENTITY, Se2::IDENTITY);
        let mut m = GridMatcher::new(cfg).unwrap();
        let used = m.build_samples(&prev, &kps);
        assert!(used >= 32, "{used} keypoints");
        let min_n = ((0.5 * m.samples.val.len() as f64).ceil() as u32).max(2);
        (m, prev, curr, min_n, kps)
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a == b) || (a - b).abs() <= rel * b.abs().max(1e-3)
    }

    #[test]
    fn portable_f64_scorer_equals_the_reference() {
        // Random translations and rotations far enough out that samples leave the scan in
        // range and in azimuth (and go behind a sine grid), some candidates below the overlap
        // floor; 41 rotations per translation, so that blocks of 32 and of 9 are both used.
        for (name, g) in grids() {
            for seed in [3, 17] {
                let (m, _prev, curr, _, _) = setup(&g, seed);
                // A high overlap floor, so that some candidates fall below it.
                let min_n = (0.75 * m.samples.val.len() as f64) as u32;
                let view = View::new(&curr);
                let mut rng = Lcg(seed ^ 0xabc);
                let mut sc = Scratch::<f64>::default();
                let (mut compared, mut infinite, mut partial) = (0, 0, 0);
                for _ in 0..12 {
                    let c = [rng.next(-3.0, 3.0), rng.next(-3.0, 3.0)];
                    let t0 = rng.next(-1.4, 1.4);
                    let rots: Vec<_> = (0..41)
                        .map(|k| rot(t0 + k as f64 * rng.next(0.0, 0.02), &view))
                        .collect();
                    let mut out = vec![0.0f64; rots.len()];
                    score_translation_portable(
                        &view, &m.samples, c, &rots, min_n, &mut out, &mut sc,
                    );
                    let in_range = sc.ok.iter().filter(|&&ok| ok).count();
                    for (r, &o) in rots.iter().zip(&out) {
                        let pairs = reference_pairs(&view, &m.samples, [c[0], c[1], r.theta]);
                        let want = reference_pearson(&pairs, min_n);
                        assert!(
                            close(o, want, 1e-9),
                            "{name} seed {seed} c {c:?} θ {}: {o} vs reference {want}",
                            r.theta
                        );
                        compared += 1;
                        infinite += o.is_infinite() as u32;
                        // Some samples in range but outside in azimuth: the per-rotation sums
                        // were used.
                        partial += (o.is_finite() && pairs.len() < in_range) as u32;
                    }
                }
                assert!(
                    compared > 400 && infinite > 0 && partial > 0,
                    "{compared} {infinite} {partial}"
                );
            }
        }
    }

    /// Every `f32` path this CPU has.
    fn paths() -> Vec<Path> {
        let mut p = vec![Path::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if avx2::available() {
                p.push(Path::Avx2);
            }
            if avx512::available() {
                p.push(Path::Avx512);
            }
        }
        p
    }

    /// The distance, in bins, of the sample nearest to an edge of the scan (range end,
    /// azimuth ends; sine grids: the radar's side) at a candidate.
    fn nearest_edge(view: &View, s: &Samples, c: [f64; 3]) -> f64 {
        let mut md = f64::INFINITY;
        for (&px, &py) in s.px.iter().zip(&s.py) {
            let (dx, dy) = (px as f64 - c[0], py as f64 - c[1]);
            let rb = dx.hypot(dy) * view.inv_range_bin;
            let bearing = dy.atan2(dx) - c[2];
            let ab = if view.sine {
                md = md.min(bearing.cos().abs() * view.inv_step.abs());
                (bearing.sin() - view.first) * view.inv_step
            } else {
                (bearing - view.first) * view.inv_step
            };
            md = md
                .min((rb - view.max_rb).abs())
                .min(ab.abs())
                .min((ab - view.max_ab).abs());
        }
        md
    }

    #[test]
    fn f32_scorers_match_the_reference_and_pick_the_same_cell() {
        // Seed 001's whole coarse grid around the identity: every f32 path scores within
        // 1e-4 of the reference (f32 sums, fast_atan2's 2e-6 rad), and picks its best cell.
        let grid = super::super::SearchGrid::SEED_COARSE;
        let (st, sr) = grid.sides();
        for (name, g) in grids() {
            for seed in [5, 29] {
                let (m, _prev, curr, min_n, _) = setup(&g, seed);
                let view = View::new(&curr);
                let rots: Vec<_> = (0..2 * sr + 1)
                    .map(|k| rot((k as f64 - sr as f64) * grid.step_deg.to_radians(), &view))
                    .collect();
                let mut want = Vec::new();
                let mut got: Vec<Vec<f32>> = vec![Vec::new(); paths().len()];
                for ix in 0..2 * st + 1 {
                    for iy in 0..2 * st + 1 {
                        let c = [
                            (ix as f64 - st as f64) * grid.step_m,
                            (iy as f64 - st as f64) * grid.step_m,
                        ];
                        for r in &rots {
                            want.push(reference_score(
                                &view,
                                &m.samples,
                                [c[0], c[1], r.theta],
                                min_n,
                            ));
                        }
                        for (p, out) in paths().into_iter().zip(got.iter_mut()) {
                            let mut o = vec![0.0f32; rots.len()];
                            score_translation_on(p, &view, &m.samples, c, &rots, min_n, &mut o);
                            out.extend(o);
                        }
                    }
                }
                let best = |v: &mut dyn Iterator<Item = f64>| {
                    v.enumerate().filter(|(_, s)| s.is_finite()).fold(
                        (0, f64::NEG_INFINITY),
                        |b, (i, s)| if s > b.1 { (i, s) } else { b },
                    )
                };
                let (wi, ws) = best(&mut want.iter().copied());
                assert!(ws > 0.5, "{name} seed {seed}: best {ws}");
                for (p, out) in paths().into_iter().zip(&got) {
                    // Differences: f32 sums and geometry (fast_atan2's 2e-6 rad), ~1e-6; and
                    // where a sample lies on the scan's edge within that error (the ROI
                    // samples sit on bin centres, so at c = 0 and whole-bin rotations some
                    // lie exactly on it), one side counts it and the other does not.
                    let (mut worst, mut ties) = (0.0f64, 0);
                    for (kk, (&o, &w)) in out.iter().zip(&want).enumerate() {
                        if !w.is_finite() {
                            assert_eq!(o as f64, w, "{name} {p:?}");
                            continue;
                        }
                        let d = (o as f64 - w).abs();
                        if d > 1e-4 {
                            let t = kk / rots.len();
                            let c = [
                                (t / (2 * st + 1)) as f64 - st as f64,
                                (t % (2 * st + 1)) as f64 - st as f64,
                            ]
                            .map(|v| v * grid.step_m);
                            let e = nearest_edge(
                                &view,
                                &m.samples,
                                [c[0], c[1], rots[kk % rots.len()].theta],
                            );
                            assert!(
                                e < 2e-4 && d < 0.05,
                                "{name} seed {seed} {p:?} at {c:?}: {o} vs {w}, nearest edge {e} bins"
                            );
                            ties += 1;
                        } else {
                            worst = worst.max(d);
                        }
                    }
                    let (oi, _) = best(&mut out.iter().map(|&o| o as f64));
                    println!(
                        "{name} seed {seed} {p:?}: max |Δ| {worst:.1e} apart from {ties} of {} candidates with a sample on the scan's edge; best cell {oi} (reference {wi}, {ws:.4})",
                        out.len()
                    );
                    assert!(
                        ties * 100 <= out.len(),
                        "{name} seed {seed} {p:?}: {ties} ties"
                    );
                    assert_eq!(oi, wi, "{name} seed {seed} {p:?}: best cell");
                }
            }
        }
    }

    #[test]
    fn searches_with_the_fast_and_the_reference_scorer_agree() {
        for (name, g) in grids() {
            let (mut m, prev, curr, _, scene_kps) = setup(&g, 41);
            m.set_scorer(Scorer::Fast);
            let fast = m.match_scans(&prev, &scene_kps, &curr, Se2::IDENTITY);
            m.set_scorer(Scorer::Reference);
            let reference = m.match_scans(&prev, &scene_kps, &curr, Se2::IDENTITY);
            println!("{name}: fast {fast:?}\nreference {reference:?}");
            assert_eq!(fast.status, reference.status, "{name}");
            assert_eq!(
                fast.candidates_scored, reference.candidates_scored,
                "{name}"
            );
            assert!((fast.step.x - reference.step.x).abs() < 1e-3, "{name}");
            assert!((fast.step.y - reference.step.y).abs() < 1e-3, "{name}");
            assert!((fast.step.yaw - reference.step.yaw).abs() < 1e-4, "{name}");
            assert!((fast.score - reference.score).abs() < 1e-4, "{name}");
        }
    }
}
