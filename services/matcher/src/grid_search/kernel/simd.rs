//! The per-sample rotation block in SIMD: one kernel, [`score_block`], written once over a
//! lane-vector trait, [`Lanes`], and implemented for AVX2 + FMA (`__m256`: 8 rotations per
//! vector, the line values gathered from the line buffer) and AVX-512F (`__m512`: 16, the
//! line values permuted from two or three registers when the block's span fits, else
//! gathered). The ISAs differ only in their [`Lanes`] methods and in how they look up the
//! line ([`Lanes::lookup`]). The kernel is compiled once per kind of grid (uniform-angle
//! grids need only the rotations' shifts in registers, sine grids only their cosines and
//! sines), and once per number of vectors in the block.
//!
//! Everything below an ISA's `#[target_feature]` entry point (`avx2::score_translation`,
//! `avx512::score_translation`) is `#[inline(always)]`, so that it is compiled with that ISA:
//! a closure or a function that is not inlined would be code without it, called per vector
//! op. Hence no closures here.

use super::super::scan::GRID_PAD;
use super::super::view::{Rot, Samples, View};
use super::{centre_rotation, prepare, Consts, Real, RotBlock, Scratch, Sums, BLOCK};
use std::arch::x86_64::*;

/// A vector of `f32` lanes and what the block kernel does with it.
///
/// Every method runs the ISA's instructions: it may only be called on a CPU that has the ISA
/// (the module's `available`), from inside the ISA's `#[target_feature]` entry point.
trait Lanes: Copy {
    /// Lanes per vector.
    const W: usize;
    /// One flag per lane.
    type Mask: Copy;
    /// One `i32` per lane.
    type Idx: Copy;
    unsafe fn zero() -> Self;
    unsafe fn splat(v: f32) -> Self;
    unsafe fn loadu(p: *const f32) -> Self;
    unsafe fn storeu(p: *mut f32, v: Self);
    unsafe fn sub(a: Self, b: Self) -> Self;
    unsafe fn mul(a: Self, b: Self) -> Self;
    unsafe fn min(a: Self, b: Self) -> Self;
    /// `b` where `a` is NaN.
    unsafe fn max(a: Self, b: Self) -> Self;
    /// `a·b + c`, `a·b − c` and `c − a·b`, each rounded once.
    unsafe fn fmadd(a: Self, b: Self, c: Self) -> Self;
    unsafe fn fmsub(a: Self, b: Self, c: Self) -> Self;
    unsafe fn fnmadd(a: Self, b: Self, c: Self) -> Self;
    /// `a ≥ b` (false with NaN).
    unsafe fn ge(a: Self, b: Self) -> Self::Mask;
    /// `a = b` (false with NaN).
    unsafe fn eq(a: Self, b: Self) -> Self::Mask;
    /// Every lane.
    unsafe fn all() -> Self::Mask;
    unsafe fn and(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// One bit per lane, lane 0 the lowest.
    unsafe fn bits(m: Self::Mask) -> u32;
    /// `acc + v` in the lanes of `m`, `acc` in the others.
    unsafe fn mask_add(acc: Self, m: Self::Mask, v: Self) -> Self;
    /// `acc + a·b` in the lanes of `m`, `acc` in the others (`a` finite).
    unsafe fn mask_fmadd(a: Self, b: Self, acc: Self, m: Self::Mask) -> Self;
    /// The least and the greatest lane.
    unsafe fn hmin(v: Self) -> f32;
    unsafe fn hmax(v: Self) -> f32;
    /// `trunc(v) − base` per lane (`v` in `[0, 2³¹)`).
    unsafe fn cols(v: Self, base: usize) -> Self::Idx;
    /// `v − trunc(v)` per lane (`v` in `[0, 2³¹)`).
    unsafe fn frac(v: Self) -> Self;
    /// `p[i]` per lane.
    unsafe fn gather(p: *const f32, i: Self::Idx) -> Self;

    /// The sample's line values at every rotation's column and the next one. This default:
    /// the line over the block's whole span in the line buffer, gathered.
    #[inline(always)]
    unsafe fn lookup<const NV: usize>(r: &Reads<'_, Self, NV>) -> [(Self, Self); NV] {
        let (base, top) = r.span(0, NV);
        r.fill(base, top);
        let mut ys = [(Self::zero(), Self::zero()); NV];
        for (q, y) in ys.iter_mut().enumerate() {
            *y = r.gathered(q, base);
        }
        ys
    }
}

/// [`super::score_translation_portable`] for `f32` with the per-sample rotation block in
/// `L`'s vectors.
///
/// # Safety
/// `L`'s ISA (see [`Lanes`]).
#[inline(always)]
unsafe fn score_translation<L: Lanes>(
    view: &View,
    s: &Samples,
    c: [f64; 2],
    rots: &[Rot],
    min_n: u32,
    out: &mut [f32],
    sc: &mut Scratch<f32>,
) {
    let k = Consts::<f32>::new(view);
    // The same code as the portable path, compiled for the ISA (it vectorises).
    prepare(view, &k, s, c, centre_rotation(rots), sc);
    // Room for whole vectors past the end of the widest line.
    let need = view.stride + 2 * L::W;
    if sc.line.len() < need {
        sc.line.resize(need, 0.0);
    }
    for (rots, out) in rots.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
        let rb = RotBlock::<f32>::new(rots);
        // A loop per kind of grid and vector count (AVX-512 reaches 2 at most: BLOCK is 32).
        let sums = match (rb.k.div_ceil(L::W), view.sine) {
            (1, false) => score_block::<L, 1, false>(view, &k, s, &rb, sc),
            (1, true) => score_block::<L, 1, true>(view, &k, s, &rb, sc),
            (2, false) => score_block::<L, 2, false>(view, &k, s, &rb, sc),
            (2, true) => score_block::<L, 2, true>(view, &k, s, &rb, sc),
            (3, false) => score_block::<L, 3, false>(view, &k, s, &rb, sc),
            (3, true) => score_block::<L, 3, true>(view, &k, s, &rb, sc),
            (_, false) => score_block::<L, 4, false>(view, &k, s, &rb, sc),
            (_, true) => score_block::<L, 4, true>(view, &k, s, &rb, sc),
        };
        sums.write(rb.k, min_n, out);
    }
}

/// What every sample of one rotation block shares: where the lines are read and written,
/// and (uniform-angle grids) the extreme shifts, from which a sample's span follows.
struct Block<const NV: usize> {
    sine: bool,
    max_ab: f32,
    /// Per vector and over the block: least and greatest shift of its lanes.
    shift_lo: [f32; NV],
    shift_hi: [f32; NV],
    block_lo: f32,
    block_hi: f32,
    grid: *const f32,
    grid_len: usize,
    stride: usize,
    line: *mut f32,
    line_len: usize,
}

/// One sample under every rotation of a block: its azimuth bins and its rows.
struct Reads<'a, L: Lanes, const NV: usize> {
    blk: &'a Block<NV>,
    /// Azimuth bin per rotation, clamped into the scan.
    abc: [L; NV],
    /// Uniform-angle grids: the bin at no shift and the bins moved per bin of shift.
    a: f32,
    g: f32,
    /// Grid index of the start of the lower range row.
    row: usize,
    /// Range weight towards the next row, in every lane.
    wr: L,
}

impl<L: Lanes, const NV: usize> Reads<'_, L, NV> {
    /// The columns that vectors `q0..q1` (all of them, or one) read, `base..=top`:
    /// uniform-angle grids from the extreme shifts (`a − g·shift`, fused like the vectors',
    /// is monotone in the shift as `g ≥ 0`, and so is clamping), sine grids by reduction.
    #[inline(always)]
    unsafe fn span(&self, q0: usize, q1: usize) -> (usize, usize) {
        let b = self.blk;
        let (lo, hi) = if b.sine {
            let (mut lo, mut hi) = (self.abc[q0], self.abc[q0]);
            for &c in &self.abc[q0 + 1..q1] {
                lo = L::min(lo, c);
                hi = L::max(hi, c);
            }
            (L::hmin(lo), L::hmax(hi))
        } else {
            let (slo, shi) = if q1 - q0 == NV {
                (b.block_lo, b.block_hi)
            } else {
                debug_assert_eq!(q1, q0 + 1);
                (b.shift_lo[q0], b.shift_hi[q0])
            };
            (
                self.g.mul_add(-shi, self.a).max(0.0).min(b.max_ab),
                self.g.mul_add(-slo, self.a).max(0.0).min(b.max_ab),
            )
        };
        (lo.trunc_index(), hi.trunc_index() + 1)
    }

    /// The range-interpolated line over columns `col..col + W`.
    ///
    /// # Safety
    /// `col ≤ n_azimuth + 2·W`.
    #[inline(always)]
    unsafe fn line(&self, col: usize) -> L {
        let b = self.blk;
        let g = self.row + col;
        debug_assert!(g + b.stride + L::W <= b.grid_len);
        // SAFETY: g + stride ≤ n_range · stride + n_azimuth + 2·W, and the grid has
        // GRID_PAD ≥ 3·W floats of padding after its (n_range + 1) · stride values.
        let lower = L::loadu(b.grid.add(g));
        let upper = L::loadu(b.grid.add(g + b.stride));
        L::fmadd(L::sub(upper, lower), self.wr, lower)
    }

    /// The line over `base..=top` (a span) into the line buffer, in whole vectors.
    #[inline(always)]
    unsafe fn fill(&self, base: usize, top: usize) {
        let mut j = 0;
        while j <= top - base {
            debug_assert!(j + L::W <= self.blk.line_len);
            // SAFETY: base + j ≤ top ≤ n_azimuth; the buffer holds stride + 2·W floats.
            L::storeu(self.blk.line.add(j), self.line(base + j));
            j += L::W;
        }
    }

    /// Vector `q`'s values at its columns and the next from the line [`Self::fill`]ed from
    /// `base`.
    #[inline(always)]
    unsafe fn gathered(&self, q: usize, base: usize) -> (L, L) {
        let idx = L::cols(self.abc[q], base);
        let line = self.blk.line as *const f32;
        // SAFETY: base ≤ trunc(abc) ≤ top − 1, so idx + 1 ≤ top − base: inside the filled line.
        (L::gather(line, idx), L::gather(line.add(1), idx))
    }
}

/// One rotation block of `NV` vectors over all samples, on the view's kind of grid (`SINE`).
///
/// # Safety
/// `L`'s ISA (see [`Lanes`]); `sc` prepared for `s` and `sc.line` at least `stride + 2·W`
/// long.
#[inline(always)]
unsafe fn score_block<L: Lanes, const NV: usize, const SINE: bool>(
    v: &View,
    k: &Consts<f32>,
    s: &Samples,
    rb: &RotBlock<f32>,
    sc: &mut Scratch<f32>,
) -> Sums<f32> {
    // False only in the dispatch's arms that a wide vector never takes.
    assert!(NV * L::W <= BLOCK);
    const { assert!(GRID_PAD >= 3 * L::W) };
    let mut sums = Sums::<f32>::new();
    let zero = L::zero();
    let one = L::splat(1.0);
    let max_ab = L::splat(k.max_ab);
    let first = L::splat(k.first);
    let inv_step = L::splat(k.inv_step);
    let (mut shift, mut cos, mut sin) = ([zero; NV], [zero; NV], [zero; NV]);
    debug_assert_eq!(v.sine, SINE);
    let mut blk = Block {
        sine: SINE,
        max_ab: k.max_ab,
        shift_lo: [0.0; NV],
        shift_hi: [0.0; NV],
        block_lo: f32::INFINITY,
        block_hi: f32::NEG_INFINITY,
        grid: v.grid.as_ptr(),
        grid_len: v.grid.len(),
        stride: v.stride,
        line: sc.line.as_mut_ptr(),
        line_len: sc.line.len(),
    };
    // The real (not padding) lanes of each vector.
    let mut real = [0u32; NV];
    for q in 0..NV {
        let o = q * L::W;
        shift[q] = L::loadu(rb.shift.as_ptr().add(o));
        cos[q] = L::loadu(rb.cos.as_ptr().add(o));
        sin[q] = L::loadu(rb.sin.as_ptr().add(o));
        let lanes = &rb.shift[o..o + L::W];
        blk.shift_lo[q] = lanes.iter().copied().fold(f32::INFINITY, f32::min);
        blk.shift_hi[q] = lanes.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        blk.block_lo = blk.block_lo.min(blk.shift_lo[q]);
        blk.block_hi = blk.block_hi.max(blk.shift_hi[q]);
        real[q] = (1u32 << rb.k.saturating_sub(o).min(L::W)) - 1;
    }
    let (mut ay, mut ayy, mut axy) = ([zero; NV], [zero; NV], [zero; NV]);
    let (mut pn, mut px, mut pxx) = ([zero; NV], [zero; NV], [zero; NV]);
    let (mut all_n, mut all_x, mut all_xx) = (0u32, 0.0f32, 0.0f32);
    for i in 0..s.val.len() {
        if !sc.ok[i] {
            continue;
        }
        let x = s.val[i];
        let (a, b, g) = (sc.a[i], sc.b[i], sc.gain[i]);
        let (av, bv, gv, xv) = (L::splat(a), L::splat(b), L::splat(g), L::splat(x));
        let mut r = Reads {
            blk: &blk,
            abc: [zero; NV],
            a,
            g,
            row: sc.row[i] as usize,
            wr: L::splat(sc.wr[i]),
        };
        let mut inside = [L::all(); NV];
        let mut all_in = true;
        for q in 0..NV {
            let (ab, front) = if SINE {
                // Bearing φ − θ: its sine and cosine without trigonometry.
                let sn = L::fmsub(bv, cos[q], L::mul(av, sin[q]));
                let cs = L::fmadd(av, cos[q], L::mul(bv, sin[q]));
                (L::mul(L::sub(sn, first), inv_step), L::ge(cs, zero))
            } else {
                (L::fnmadd(gv, shift[q], av), L::all())
            };
            // max returns its second operand when the first is NaN: NaN → 0.
            r.abc[q] = L::min(L::max(ab, zero), max_ab);
            // Inside [0, max_ab] exactly when clamping left it unchanged (NaN ≠ NaN).
            inside[q] = L::and(front, L::eq(ab, r.abc[q]));
            all_in &= (L::bits(inside[q]) & real[q]) == real[q];
        }
        let ys = L::lookup(&r);
        for q in 0..NV {
            let (y0, y1) = ys[q];
            let y = L::fmadd(L::sub(y1, y0), L::frac(r.abc[q]), y0);
            // Outside lanes keep their sums.
            ay[q] = L::mask_add(ay[q], inside[q], y);
            ayy[q] = L::mask_fmadd(y, y, ayy[q], inside[q]);
            axy[q] = L::mask_fmadd(xv, y, axy[q], inside[q]);
        }
        if all_in {
            all_n += 1;
            all_x += x;
            all_xx += x * x;
        } else {
            let xxv = L::splat(x * x);
            for q in 0..NV {
                pn[q] = L::mask_add(pn[q], inside[q], one);
                px[q] = L::mask_add(px[q], inside[q], xv);
                pxx[q] = L::mask_add(pxx[q], inside[q], xxv);
            }
        }
    }
    for q in 0..NV {
        let o = q * L::W;
        L::storeu(sums.y.as_mut_ptr().add(o), ay[q]);
        L::storeu(sums.yy.as_mut_ptr().add(o), ayy[q]);
        L::storeu(sums.xy.as_mut_ptr().add(o), axy[q]);
        L::storeu(sums.part_n.as_mut_ptr().add(o), pn[q]);
        L::storeu(sums.part_x.as_mut_ptr().add(o), px[q]);
        L::storeu(sums.part_xx.as_mut_ptr().add(o), pxx[q]);
    }
    sums.all_n = all_n;
    sums.all_x = all_x;
    sums.all_xx = all_xx;
    sums
}

/// [`Lanes`] methods, `#[inline(always)]` (see the module's doc), one line each.
macro_rules! methods {
    ($(fn $f:ident($($a:ident: $t:ty),*) $(-> $r:ty)? $body:block)*) => {$(
        #[inline(always)]
        unsafe fn $f($($a: $t),*) $(-> $r)? $body
    )*};
}

pub(super) mod avx2 {
    use super::*;

    pub(in super::super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    /// [`super::super::score_translation_portable`] for `f32` with the per-sample rotation
    /// block in AVX2.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(in super::super) unsafe fn score_translation(
        view: &View,
        s: &Samples,
        c: [f64; 2],
        rots: &[Rot],
        min_n: u32,
        out: &mut [f32],
        sc: &mut Scratch<f32>,
    ) {
        // SAFETY: AVX2 + FMA, as this function's contract; compiled with them.
        unsafe { super::score_translation::<__m256>(view, s, c, rots, min_n, out, sc) }
    }

    /// Masks are all bits set in the lanes that are, as the comparisons give them; masked
    /// sums add the value and-ed with the mask (0 in the others).
    impl Lanes for __m256 {
        const W: usize = 8;
        type Mask = __m256;
        type Idx = __m256i;
        methods! {
            fn zero() -> Self { _mm256_setzero_ps() }
            fn splat(v: f32) -> Self { _mm256_set1_ps(v) }
            fn loadu(p: *const f32) -> Self { _mm256_loadu_ps(p) }
            fn storeu(p: *mut f32, v: Self) { _mm256_storeu_ps(p, v) }
            fn sub(a: Self, b: Self) -> Self { _mm256_sub_ps(a, b) }
            fn mul(a: Self, b: Self) -> Self { _mm256_mul_ps(a, b) }
            fn min(a: Self, b: Self) -> Self { _mm256_min_ps(a, b) }
            fn max(a: Self, b: Self) -> Self { _mm256_max_ps(a, b) }
            fn fmadd(a: Self, b: Self, c: Self) -> Self { _mm256_fmadd_ps(a, b, c) }
            fn fmsub(a: Self, b: Self, c: Self) -> Self { _mm256_fmsub_ps(a, b, c) }
            fn fnmadd(a: Self, b: Self, c: Self) -> Self { _mm256_fnmadd_ps(a, b, c) }
            fn ge(a: Self, b: Self) -> Self { _mm256_cmp_ps::<_CMP_GE_OQ>(a, b) }
            fn eq(a: Self, b: Self) -> Self { _mm256_cmp_ps::<_CMP_EQ_OQ>(a, b) }
            fn all() -> Self { _mm256_castsi256_ps(_mm256_set1_epi32(-1)) }
            fn and(a: Self, b: Self) -> Self { _mm256_and_ps(a, b) }
            fn bits(m: Self) -> u32 { _mm256_movemask_ps(m) as u32 }
            fn mask_add(acc: Self, m: Self, v: Self) -> Self {
                _mm256_add_ps(acc, _mm256_and_ps(v, m))
            }
            fn mask_fmadd(a: Self, b: Self, acc: Self, m: Self) -> Self {
                _mm256_fmadd_ps(a, _mm256_and_ps(b, m), acc)
            }
            fn hmin(v: Self) -> f32 {
                let m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
                let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
                _mm_cvtss_f32(_mm_min_ss(m, _mm_shuffle_ps(m, m, 1)))
            }
            fn hmax(v: Self) -> f32 {
                let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
                let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
                _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps(m, m, 1)))
            }
            fn cols(v: Self, base: usize) -> __m256i {
                _mm256_sub_epi32(_mm256_cvttps_epi32(v), _mm256_set1_epi32(base as i32))
            }
            fn frac(v: Self) -> Self {
                _mm256_sub_ps(v, _mm256_cvtepi32_ps(_mm256_cvttps_epi32(v)))
            }
            fn gather(p: *const f32, i: __m256i) -> Self { _mm256_i32gather_ps::<4>(p, i) }
        }
    }
}

pub(super) mod avx512 {
    use super::*;

    /// Lanes of one vector.
    const W: usize = 16;

    pub(in super::super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }

    /// [`super::super::score_translation_portable`] for `f32` with the per-sample rotation
    /// block in AVX-512.
    ///
    /// # Safety
    /// The CPU must support AVX-512F, AVX2 and FMA.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(in super::super) unsafe fn score_translation(
        view: &View,
        s: &Samples,
        c: [f64; 2],
        rots: &[Rot],
        min_n: u32,
        out: &mut [f32],
        sc: &mut Scratch<f32>,
    ) {
        // SAFETY: AVX-512F + AVX2 + FMA, as this function's contract; compiled with them.
        unsafe { super::score_translation::<__m512>(view, s, c, rots, min_n, out, sc) }
    }

    /// The values at columns `idx` and `idx + 1` of the line in `l0`, `l1` (`idx + 1 < 32`).
    #[inline(always)]
    unsafe fn permute2(l0: __m512, l1: __m512, idx: __m512i) -> (__m512, __m512) {
        let idx1 = _mm512_add_epi32(idx, _mm512_set1_epi32(1));
        (
            _mm512_permutex2var_ps(l0, idx, l1),
            _mm512_permutex2var_ps(l0, idx1, l1),
        )
    }

    /// [`permute2`] from three registers (`idx + 1 < 48`): the third by a masked
    /// one-register permute, which reads only the index's low four bits.
    #[inline(always)]
    unsafe fn permute3(l: [__m512; 3], idx: __m512i) -> (__m512, __m512) {
        let third = _mm512_set1_epi32(2 * W as i32);
        let (y0, y1) = permute2(l[0], l[1], idx);
        let idx1 = _mm512_add_epi32(idx, _mm512_set1_epi32(1));
        (
            _mm512_mask_permutexvar_ps(y0, _mm512_cmpge_epi32_mask(idx, third), idx, l[2]),
            _mm512_mask_permutexvar_ps(y1, _mm512_cmpge_epi32_mask(idx1, third), idx1, l[2]),
        )
    }

    /// Masks are `__mmask16`s; masked sums are masked instructions.
    impl Lanes for __m512 {
        const W: usize = W;
        type Mask = __mmask16;
        type Idx = __m512i;
        methods! {
            fn zero() -> Self { _mm512_setzero_ps() }
            fn splat(v: f32) -> Self { _mm512_set1_ps(v) }
            fn loadu(p: *const f32) -> Self { _mm512_loadu_ps(p) }
            fn storeu(p: *mut f32, v: Self) { _mm512_storeu_ps(p, v) }
            fn sub(a: Self, b: Self) -> Self { _mm512_sub_ps(a, b) }
            fn mul(a: Self, b: Self) -> Self { _mm512_mul_ps(a, b) }
            fn min(a: Self, b: Self) -> Self { _mm512_min_ps(a, b) }
            fn max(a: Self, b: Self) -> Self { _mm512_max_ps(a, b) }
            fn fmadd(a: Self, b: Self, c: Self) -> Self { _mm512_fmadd_ps(a, b, c) }
            fn fmsub(a: Self, b: Self, c: Self) -> Self { _mm512_fmsub_ps(a, b, c) }
            fn fnmadd(a: Self, b: Self, c: Self) -> Self { _mm512_fnmadd_ps(a, b, c) }
            fn ge(a: Self, b: Self) -> __mmask16 { _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b) }
            fn eq(a: Self, b: Self) -> __mmask16 { _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(a, b) }
            fn all() -> __mmask16 { 0xffff }
            fn and(a: __mmask16, b: __mmask16) -> __mmask16 { a & b }
            fn bits(m: __mmask16) -> u32 { m as u32 }
            fn mask_add(acc: Self, m: __mmask16, v: Self) -> Self {
                _mm512_mask_add_ps(acc, m, acc, v)
            }
            fn mask_fmadd(a: Self, b: Self, acc: Self, m: __mmask16) -> Self {
                _mm512_mask3_fmadd_ps(a, b, acc, m)
            }
            fn hmin(v: Self) -> f32 { _mm512_reduce_min_ps(v) }
            fn hmax(v: Self) -> f32 { _mm512_reduce_max_ps(v) }
            fn cols(v: Self, base: usize) -> __m512i {
                _mm512_sub_epi32(_mm512_cvttps_epi32(v), _mm512_set1_epi32(base as i32))
            }
            fn frac(v: Self) -> Self {
                _mm512_sub_ps(v, _mm512_cvtepi32_ps(_mm512_cvttps_epi32(v)))
            }
            fn gather(p: *const f32, i: __m512i) -> Self { _mm512_i32gather_ps::<4>(i, p) }
        }

        /// Permutes: one line for the whole block when its span fits 32 columns (two
        /// registers) or 48 (three: sine grids near boresight), else one per vector, and
        /// the gathers from the line buffer for a vector whose span is wider still.
        #[inline(always)]
        unsafe fn lookup<const NV: usize>(r: &Reads<'_, Self, NV>) -> [(Self, Self); NV] {
            let mut ys = [(Self::zero(), Self::zero()); NV];
            let (base, top) = r.span(0, NV);
            if top - base < 2 * W {
                let (l0, l1) = (r.line(base), r.line(base + W));
                for (y, &c) in ys.iter_mut().zip(&r.abc) {
                    *y = permute2(l0, l1, Self::cols(c, base));
                }
            } else if top - base < 3 * W {
                let l = [r.line(base), r.line(base + W), r.line(base + 2 * W)];
                for (y, &c) in ys.iter_mut().zip(&r.abc) {
                    *y = permute3(l, Self::cols(c, base));
                }
            } else {
                for (q, y) in ys.iter_mut().enumerate() {
                    let (base, top) = r.span(q, q + 1);
                    *y = if top - base < 2 * W {
                        let (l0, l1) = (r.line(base), r.line(base + W));
                        permute2(l0, l1, Self::cols(r.abc[q], base))
                    } else {
                        // Wider than two registers: the line in the buffer, gathered.
                        r.fill(base, top);
                        r.gathered(q, base)
                    };
                }
            }
            ys
        }
    }
}
