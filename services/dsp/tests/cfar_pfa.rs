//! On pure noise the measured false-alarm rate of each CFAR matches its configured Pfa.
//! Square-law detected complex Gaussian noise is exponential: generated directly as
//! `−ln U`, fixed seed, 10^6 cells per case.

use egoradar_dsp::{Cfar1d, Cfar2d, Cfar2dParams, CfarKind, CfarParams, Edge};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PFA: f64 = 1e-3;

fn exponential(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| -(1.0 - rng.gen::<f64>()).ln() as f32)
        .collect()
}

/// Within 5 binomial standard deviations (neighbouring cells share training cells, which
/// widens the spread a little; 5 sigma leaves room for that).
fn check(name: &str, alarms: usize, cells: usize) {
    let expected = PFA * cells as f64;
    let sigma = (cells as f64 * PFA * (1.0 - PFA)).sqrt();
    let rate = alarms as f64 / cells as f64;
    eprintln!("{name}: {alarms} false alarms in {cells} cells, rate {rate:.3e} (Pfa {PFA:.0e}, expected {expected:.0} ± {sigma:.0})");
    assert!(
        (alarms as f64 - expected).abs() < 5.0 * sigma,
        "{name}: {alarms} vs {expected}"
    );
}

#[test]
fn one_dimensional_ca_and_os_hold_their_pfa() {
    let n = 1_000_000;
    for (kind, edge, seed) in [
        (CfarKind::Ca, Edge::Shrink, 1),
        (CfarKind::Os, Edge::Shrink, 2),
        (CfarKind::Ca, Edge::Wrap, 3),
        (CfarKind::Os, Edge::Wrap, 4),
    ] {
        let x = exponential(n, seed);
        let cfar = Cfar1d::new(
            &CfarParams {
                kind,
                pfa: PFA,
                guard: 2,
                train: 12,
                os_rank: 0.75,
                edge,
            },
            n,
        )
        .unwrap();
        let mut mask = vec![false; n];
        let alarms = cfar.detect(&x, &mut mask);
        check(&format!("1-D {kind:?} {edge:?}"), alarms, n);
    }
}

#[test]
fn two_dimensional_ca_and_os_hold_their_pfa() {
    let (rows, cols) = (1000, 1000);
    for (kind, seed) in [(CfarKind::Ca, 5), (CfarKind::Os, 6)] {
        let x = exponential(rows * cols, seed);
        let cfar = Cfar2d::new(
            &Cfar2dParams {
                kind,
                pfa: PFA,
                guard: [1, 2],
                train: [2, 3],
                os_rank: 0.75,
                edge: [Edge::Shrink, Edge::Wrap],
            },
            rows,
            cols,
        )
        .unwrap();
        let mut mask = vec![false; rows * cols];
        let alarms = cfar.detect(&x, &mut mask);
        check(&format!("2-D {kind:?}"), alarms, rows * cols);
    }
}

#[test]
fn a_target_above_the_noise_is_detected_with_its_snr() {
    let (rows, cols) = (64, 64);
    let mut x = exponential(rows * cols, 7);
    x[30 * cols + 40] = 1000.0; // 30 dB over unit-mean noise
    for kind in [CfarKind::Ca, CfarKind::Os] {
        let cfar = Cfar2d::new(
            &Cfar2dParams {
                kind,
                pfa: 1e-6,
                guard: [1, 1],
                train: [4, 4],
                os_rank: 0.75,
                edge: [Edge::Shrink, Edge::Shrink],
            },
            rows,
            cols,
        )
        .unwrap();
        let mut scratch = Vec::new();
        let cell = cfar.cell(&x, 30, 40, &mut scratch).unwrap();
        assert!(cell.detected && cfar.is_detection(&x, 30, 40));
        // the noise estimate is unbiased for unit-mean noise
        assert!((cell.noise - 1.0).abs() < 0.35, "{kind:?}: {}", cell.noise);
    }
}
