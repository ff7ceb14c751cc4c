//! TDM-MIMO: the virtual array and the compensation of the motion between TX slots.
//!
//! The TX slots of one loop fire `T_c` (`chirp_period_s`) apart, so a target with range
//! rate `v_r` has moved `v_r T_c` between slot `m` and slot 0: the echo of slot `m` carries
//! an extra phase `2π f_d m T_c` (`f_d = 2 v_r / λ`), which the angle estimator would read
//! as a spatial phase. With the signed Doppler bin `m_D` (`f_d = m_D / (L T_loop)`,
//! `T_loop = n_tx T_c`) the extra phase is `2π m_D m / (L n_tx)`; rotating slot `m` by
//! its opposite removes it. Sign checked against the simulator
//! (`egoradar_capture::signal::tdm_phase_per_slot`).

use num_complex::Complex32;

/// The signed bin of an unshifted FFT index: `[0, L/2)` positive, `[L/2, L)` negative
/// (bin `L/2` is the most negative velocity, `−v_max`).
#[inline]
pub fn signed_bin(index: usize, len: usize) -> isize {
    if index >= len / 2 + len % 2 {
        index as isize - len as isize
    } else {
        index as isize
    }
}

/// Where unshifted FFT index `index` lands after an fftshift: its signed bin plus
/// `⌊len / 2⌋`, so the most negative bin is first and zero sits at `⌊len / 2⌋`.
#[inline]
pub fn shifted_index(index: usize, len: usize) -> usize {
    (signed_bin(index, len) + (len / 2) as isize) as usize
}

/// Fftshift every row of `len` Doppler bins of `src` (unshifted FFT order, as the processor
/// keeps its range-Doppler map) into `out`, ordered from the most negative to the most
/// positive signed bin: `out[shifted_index(d, len)] = src[d]` per row. Copies only; no
/// allocation.
///
/// # Panics
/// If `len` is 0, or `src` and `out` differ in length or are not whole rows.
pub fn fftshift_rows(src: &[f32], len: usize, out: &mut [f32]) {
    assert!(len > 0, "fftshift_rows: rows of zero bins");
    assert_eq!(
        src.len(),
        out.len(),
        "fftshift_rows: source and output lengths"
    );
    assert!(
        src.len().is_multiple_of(len),
        "fftshift_rows: {} values are not whole rows of {len}",
        src.len()
    );
    // Indices [0, non_negative) hold signed bins 0, 1, ..; the rest the negative bins.
    let negative = len / 2;
    let non_negative = len - negative;
    for (s, o) in src.chunks_exact(len).zip(out.chunks_exact_mut(len)) {
        o[..negative].copy_from_slice(&s[non_negative..]);
        o[negative..].copy_from_slice(&s[..non_negative]);
    }
}

/// Per-Doppler-bin phasors `exp(−j 2π m_D m / (L n_tx))` for every TX slot `m`.
#[derive(Debug, Clone)]
pub struct TdmCompensation {
    loops: usize,
    n_tx: usize,
    /// `[doppler bin][slot]`.
    table: Vec<Complex32>,
}

impl TdmCompensation {
    pub fn new(loops: usize, n_tx: usize) -> Self {
        let mut table = Vec::with_capacity(loops * n_tx);
        for d in 0..loops {
            let m = signed_bin(d, loops) as f64;
            for slot in 0..n_tx {
                table.push(Self::phasor_f64(m, slot, loops, n_tx));
            }
        }
        Self { loops, n_tx, table }
    }

    fn phasor_f64(doppler_bin: f64, slot: usize, loops: usize, n_tx: usize) -> Complex32 {
        let phase = -std::f64::consts::TAU * doppler_bin * slot as f64 / (loops * n_tx) as f64;
        Complex32::new(phase.cos() as f32, phase.sin() as f32)
    }

    /// The compensation of `slot` at integer Doppler FFT index `d`.
    #[inline]
    pub fn bin_phasor(&self, d: usize, slot: usize) -> Complex32 {
        self.table[d * self.n_tx + slot]
    }

    /// The compensation of `slot` at a (signed, fractional) Doppler bin.
    pub fn phasor(&self, doppler_bin: f64, slot: usize) -> Complex32 {
        Self::phasor_f64(doppler_bin, slot, self.loops, self.n_tx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_bins_put_the_upper_half_below_zero() {
        assert_eq!(signed_bin(0, 8), 0);
        assert_eq!(signed_bin(3, 8), 3);
        assert_eq!(signed_bin(4, 8), -4);
        assert_eq!(signed_bin(7, 8), -1);
        assert_eq!(signed_bin(2, 5), 2);
        assert_eq!(signed_bin(3, 5), -2);
    }

    #[test]
    fn fftshift_orders_rows_from_negative_to_positive() {
        for len in 1..=9usize {
            // Two rows, each holding its signed bins (the second offset by 100).
            let src: Vec<f32> = (0..2 * len)
                .map(|i| signed_bin(i % len, len) as f32 + if i < len { 0.0 } else { 100.0 })
                .collect();
            let mut out = vec![f32::NAN; src.len()];
            fftshift_rows(&src, len, &mut out);
            for (row, o) in out.chunks_exact(len).enumerate() {
                let offset = 100.0 * row as f32;
                for (j, &v) in o.iter().enumerate() {
                    let want = j as f32 - (len / 2) as f32 + offset;
                    assert_eq!(v, want, "len {len} row {row} column {j}: {o:?}");
                }
            }
            for d in 0..len {
                assert_eq!(out[shifted_index(d, len)], src[d], "len {len} index {d}");
            }
        }
        // Even: the unpaired -L/2 comes first; zero at L/2.
        assert_eq!(shifted_index(4, 8), 0);
        assert_eq!(shifted_index(0, 8), 4);
        assert_eq!(shifted_index(3, 8), 7);
        // Odd: -2 .. 2 around zero at 2.
        assert_eq!(shifted_index(3, 5), 0);
        assert_eq!(shifted_index(2, 5), 4);
    }

    #[test]
    fn compensation_undoes_the_slot_phase() {
        let t = TdmCompensation::new(64, 3);
        // a target at bin -10: slot 2 leads by 2π (-10) 2 / (64 · 3)
        let lead = std::f64::consts::TAU * -10.0 * 2.0 / 192.0;
        let x = Complex32::new(lead.cos() as f32, lead.sin() as f32);
        let y = x * t.bin_phasor(54, 2);
        assert!((y.arg()).abs() < 1e-6);
        assert!((t.phasor(-10.0, 2) - t.bin_phasor(54, 2)).norm() < 1e-6);
    }
}
