//! `exp(j 2π x)` for phases given in cycles, fast and accurate to about 1e-15.
//!
//! The renderer needs a few unit phasors per path, receiver and chirp (millions per frame),
//! so libm's `sin_cos` would cost more than the per-sample recurrence itself. A 1024-entry
//! table of the coarse angle times a short Taylor series of the remainder (below 2π/1024)
//! is exact to double precision rounding.

const TABLE_BITS: u32 = 10;
const TABLE_LEN: usize = 1 << TABLE_BITS;

/// Table of `exp(j 2π k / 1024)`.
#[derive(Debug, Clone)]
pub struct CisTable {
    table: Box<[[f64; 2]; TABLE_LEN]>,
}

impl Default for CisTable {
    fn default() -> Self {
        Self::new()
    }
}

impl CisTable {
    pub fn new() -> Self {
        let mut table = Box::new([[0.0; 2]; TABLE_LEN]);
        for (k, entry) in table.iter_mut().enumerate() {
            let (s, c) = (std::f64::consts::TAU * k as f64 / TABLE_LEN as f64).sin_cos();
            *entry = [c, s];
        }
        Self { table }
    }

    /// `(cos 2πx, sin 2πx)`.
    #[inline]
    pub fn cis_cycles(&self, x: f64) -> (f64, f64) {
        // Fractional cycle in [0, 1) without libm's floor (not inlined on baseline x86-64):
        // truncation is exact for the |x| < 2^52 cycles that geometry produces.
        let t = x as i64 as f64;
        let f = if x < t { x - t + 1.0 } else { x - t };
        let scaled = f * TABLE_LEN as f64;
        // `f` may round up to exactly 1.0 for tiny negative x: the mask wraps that to 0.
        // (i32: one instruction, and `scaled` is in [0, 1024].)
        let i = scaled as i32;
        let rem = (scaled - i as f64) * (std::f64::consts::TAU / TABLE_LEN as f64);
        let [c0, s0] = self.table[(i as usize) & (TABLE_LEN - 1)];
        let r2 = rem * rem;
        // |rem| < 6.2e-3: the first omitted terms are below 1e-16.
        let c1 = 1.0 - r2 * (0.5 - r2 * (1.0 / 24.0 - r2 / 720.0));
        let s1 = rem * (1.0 - r2 * (1.0 / 6.0 - r2 / 120.0));
        (c0 * c1 - s0 * s1, s0 * c1 + c0 * s1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_libm_over_many_turns() {
        let t = CisTable::new();
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let x = -3000.0 + i as f64 * 0.3000917;
            let (c, s) = t.cis_cycles(x);
            let f = x - x.floor();
            let (sr, cr) = (std::f64::consts::TAU * f).sin_cos();
            worst = worst.max((c - cr).abs()).max((s - sr).abs());
        }
        assert!(worst < 1e-14, "worst error {worst}");
        let (c, s) = t.cis_cycles(-1e-18);
        assert!((c - 1.0).abs() < 1e-15 && s.abs() < 1e-15);
    }
}
