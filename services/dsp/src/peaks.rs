//! Peaks of a 2-D map: local maxima, greedy minimum separation, a cap on the count, and
//! sub-bin refinement.

/// One local maximum of a map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub row: usize,
    pub col: usize,
    pub value: f32,
}

/// Whether (r, c) is the maximum of its 3 x 3 neighbourhood. Equal neighbours are broken by
/// index (the lower index wins) so a plateau gives exactly one peak. `wrap_cols`: the column
/// axis is circular (Doppler).
pub fn is_local_max(
    map: &[f32],
    rows: usize,
    cols: usize,
    r: usize,
    c: usize,
    wrap_cols: bool,
) -> bool {
    let me = r * cols + c;
    let v = map[me];
    for dr in -1isize..=1 {
        let rr = r as isize + dr;
        if rr < 0 || rr >= rows as isize {
            continue;
        }
        for dc in -1isize..=1 {
            if dr == 0 && dc == 0 {
                continue;
            }
            let mut cc = c as isize + dc;
            if wrap_cols {
                cc = cc.rem_euclid(cols as isize);
            } else if cc < 0 || cc >= cols as isize {
                continue;
            }
            let other = rr as usize * cols + cc as usize;
            if other == me {
                continue;
            }
            let w = map[other];
            if w > v || (w == v && other < me) {
                return false;
            }
        }
    }
    true
}

/// Sub-bin offset of a maximum from its two neighbours, in (−0.5, 0.5): a parabola through
/// the logarithms (exact for a Gaussian main lobe, close for windowed FFT and beamformer
/// lobes) when all three are positive, else through the values.
pub fn parabolic_offset(left: f32, centre: f32, right: f32) -> f64 {
    let (l, c, r) = if left > 0.0 && centre > 0.0 && right > 0.0 {
        (
            (left as f64).ln(),
            (centre as f64).ln(),
            (right as f64).ln(),
        )
    } else {
        (left as f64, centre as f64, right as f64)
    };
    let den = l - 2.0 * c + r;
    if den >= 0.0 || !den.is_finite() {
        return 0.0;
    }
    (0.5 * (l - r) / den).clamp(-0.5, 0.5)
}

/// Keep the strongest candidates that are at least `min_separation` bins apart on some
/// axis (`|Δrow| ≥ sep[0]` or `|Δcol| ≥ sep[1]`), at most `max_count`. Sorts `candidates`
/// in place (strongest first) and writes the survivors to `out`; no allocation when `out`
/// has the capacity. `wrap_cols`: column distance is circular over this many columns.
pub fn select_peaks(
    candidates: &mut [Peak],
    min_separation: [usize; 2],
    wrap_cols: Option<usize>,
    max_count: usize,
    out: &mut Vec<Peak>,
) {
    out.clear();
    candidates.sort_unstable_by(|a, b| {
        b.value
            .total_cmp(&a.value)
            .then((a.row, a.col).cmp(&(b.row, b.col)))
    });
    for p in candidates.iter() {
        if out.len() >= max_count {
            break;
        }
        let clash = out.iter().any(|q| {
            let dr = p.row.abs_diff(q.row);
            let mut dc = p.col.abs_diff(q.col);
            if let Some(n) = wrap_cols {
                dc = dc.min(n - dc);
            }
            dr < min_separation[0] && dc < min_separation[1]
        });
        if !clash {
            out.push(*p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_offsets_are_exact() {
        let g = |x: f64| (-(x * x) / 2.0).exp() as f32;
        for off in [-0.4, -0.1, 0.0, 0.25, 0.45] {
            let est = parabolic_offset(g(-1.0 - off), g(-off), g(1.0 - off));
            assert!((est - off).abs() < 1e-6, "{off}: {est}");
        }
    }

    #[test]
    fn plateaus_give_one_peak_and_separation_keeps_the_strongest() {
        let map = [0.0, 1.0, 1.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0];
        let maxima: Vec<usize> = (0..9)
            .filter(|&i| is_local_max(&map, 1, 9, 0, i, false))
            .collect();
        assert_eq!(maxima, vec![1, 5]);
        let mut cands = vec![
            Peak {
                row: 0,
                col: 1,
                value: 1.0,
            },
            Peak {
                row: 0,
                col: 5,
                value: 0.5,
            },
            Peak {
                row: 0,
                col: 2,
                value: 0.9,
            },
        ];
        let mut out = Vec::new();
        select_peaks(&mut cands, [1, 2], None, 10, &mut out);
        assert_eq!(out.iter().map(|p| p.col).collect::<Vec<_>>(), vec![1, 5]);
        select_peaks(&mut cands, [1, 2], None, 1, &mut out);
        assert_eq!(out.len(), 1);
        // circular distance: columns 0 and 8 of 9 are neighbours
        let mut wrap = vec![
            Peak {
                row: 0,
                col: 0,
                value: 1.0,
            },
            Peak {
                row: 0,
                col: 8,
                value: 0.9,
            },
        ];
        select_peaks(&mut wrap, [1, 2], Some(9), 10, &mut out);
        assert_eq!(out.len(), 1);
    }
}
