//! Per-frame loop-closure descriptor of the range-azimuth image.
//!
//! A rotation of the platform shifts the scene along azimuth but leaves the ranges of the
//! scatterers alone, so a profile over range rings (a statistic over all azimuths of each
//! ring) is the same whichever way the platform faces on its return to a place: the
//! descriptor is yaw-invariant as long as the scatterers stay in the field of view, which is
//! what a loop detector needs. Powers are taken in dB above the frame's noise floor (the
//! 1/R⁴ dynamic range would otherwise let the nearest ring dominate, and the floor removes
//! gain changes), and the vector is L2-normalised so that `1 − cosine` (seed 001) is the
//! distance.

use crate::config::DescriptorKind;

/// Fill `out` (its length is the descriptor size) from `map` (`[range][azimuth]`, linear
/// power), using range bins from `first_bin` on. `scratch` needs `n_range` values. Returns
/// false (and zeros) when the map carries no contrast at all.
pub fn range_descriptor(
    map: &[f32],
    n_range: usize,
    n_azimuth: usize,
    first_bin: usize,
    kind: DescriptorKind,
    scratch: &mut [f32],
    out: &mut [f32],
) -> bool {
    out.iter_mut().for_each(|o| *o = 0.0);
    let size = out.len();
    if size == 0 || n_azimuth == 0 || first_bin >= n_range || map.len() < n_range * n_azimuth {
        return false;
    }
    // Noise floor: the median over range bins of the mean power of each bin.
    let bins = n_range - first_bin;
    let means = &mut scratch[..bins];
    for (m, row) in means
        .iter_mut()
        .zip(map[first_bin * n_azimuth..].chunks_exact(n_azimuth))
    {
        *m = row.iter().sum::<f32>() / n_azimuth as f32;
    }
    let (_, median, _) = means.select_nth_unstable_by(bins / 2, |a, b| a.total_cmp(b));
    let floor = *median;
    if !(floor.is_finite() && floor > 0.0) {
        return false;
    }
    for (i, o) in out.iter_mut().enumerate() {
        let lo = first_bin + i * bins / size;
        let hi = first_bin + (i + 1) * bins / size;
        if lo >= hi {
            continue;
        }
        let ring = &map[lo * n_azimuth..hi * n_azimuth];
        *o = match kind {
            DescriptorKind::RangeMax => {
                let m = ring.iter().copied().fold(0.0f32, f32::max);
                (10.0 * (m / floor).log10()).max(0.0)
            }
            DescriptorKind::RangeMean => {
                let m = ring.iter().sum::<f32>() / ring.len() as f32;
                (10.0 * (m / floor).log10()).max(0.0)
            }
            DescriptorKind::RangeOccupancy => {
                let above = ring.iter().filter(|&&v| v > 10.0 * floor).count();
                above as f32 / ring.len() as f32
            }
        };
        if !o.is_finite() {
            *o = 0.0;
        }
    }
    let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 {
        out.iter_mut().for_each(|v| *v /= norm);
        true
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_azimuth_shift_leaves_the_descriptor_unchanged() {
        let (nr, na) = (64, 31);
        let mut a = vec![1.0f32; nr * na];
        for (r, az, p) in [(10, 5, 1e4), (30, 12, 3e3), (50, 20, 1e3)] {
            a[r * na + az] = p;
        }
        // the same scene seen after a yaw: every column moved by 7
        let mut b = vec![1.0f32; nr * na];
        for r in 0..nr {
            for az in 0..na {
                b[r * na + (az + 7) % na] = a[r * na + az];
            }
        }
        let mut scratch = vec![0.0; nr];
        let (mut da, mut db) = (vec![0.0; 32], vec![0.0; 32]);
        for kind in [
            DescriptorKind::RangeMax,
            DescriptorKind::RangeMean,
            DescriptorKind::RangeOccupancy,
        ] {
            assert!(range_descriptor(&a, nr, na, 0, kind, &mut scratch, &mut da));
            assert!(range_descriptor(&b, nr, na, 0, kind, &mut scratch, &mut db));
            let cos: f32 = da.iter().zip(&db).map(|(x, y)| x * y).sum();
            assert!((cos - 1.0).abs() < 1e-6, "{kind:?}");
            let norm: f32 = da.iter().map(|v| v * v).sum();
            assert!((norm - 1.0).abs() < 1e-5);
        }
        let flat = vec![1.0f32; nr * na];
        assert!(!range_descriptor(
            &flat,
            nr,
            na,
            0,
            DescriptorKind::RangeMax,
            &mut scratch,
            &mut da
        ));
    }
}
