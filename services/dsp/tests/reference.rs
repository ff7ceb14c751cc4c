//! The fast chain (f32 FFTs, co-array quadratic forms, Cholesky, counting OS-CFAR, threads)
//! agrees with the plain reference (f64 direct DFT, explicit FB and smoothing matrices,
//! Gauss-Jordan inverse, explicit steering vectors, sorted CFAR windows) to 1e-4.

mod common;

use common::{point, render, scene};
use egoradar_dsp::reference::{reference_frame, Transform};
use egoradar_dsp::{AngleMethod, DspConfig, Processor, Window};
use egoradar_types::config::{AdcFormat, RadarConfig};

/// A small IWR1443 (64 samples, 16 loops) so that the direct DFT stays quick.
fn small_radar(format: AdcFormat) -> RadarConfig {
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    r.adc_samples = 64;
    r.chirp_loops = 16;
    r.adc_format = format;
    r.max_range_m = if format == AdcFormat::Real { 2.4 } else { 4.5 };
    r.validate().unwrap();
    r
}

fn relative_error(fast: &[f32], slow: &[f64]) -> (f64, f64) {
    assert_eq!(fast.len(), slow.len());
    let peak = slow.iter().fold(0.0f64, |m, &v| m.max(v.abs()));
    let max_abs = fast
        .iter()
        .zip(slow)
        .map(|(&a, &b)| (a as f64 - b).abs())
        .fold(0.0, f64::max);
    let num: f64 = fast
        .iter()
        .zip(slow)
        .map(|(&a, &b)| (a as f64 - b).powi(2))
        .sum();
    let den: f64 = slow.iter().map(|b| b * b).sum();
    (max_abs / peak, (num / den).sqrt())
}

fn compare(radar: &RadarConfig, cfg: &DspConfig, label: &str) {
    let points = vec![
        point(radar, 1.5, 0.3, 0.0, 1.0),
        point(radar, 2.2, -0.5, 0.0, 1.0),
        point(radar, 2.2, 0.1, 0.0, 0.5),
    ];
    let cube = render(&scene(radar, points, 1.0, 17));
    let mut p = Processor::new(radar, cfg).unwrap();
    p.process_samples(&cube);
    let out = p.output();
    let slow = reference_frame(radar, cfg, p.azimuth_axis(), &cube, Transform::DirectDft);
    let (rd_max, rd_l2) = relative_error(&out.range_doppler, &slow.range_doppler);
    let (ra_max, ra_l2) = relative_error(&out.range_azimuth, &slow.range_azimuth);
    let rd_diff = out
        .range_doppler
        .iter()
        .zip(&slow.range_doppler)
        .filter(|(a, b)| (**a as f64 - **b).abs() > 1e-4 * b.abs().max(1e-30))
        .count();
    eprintln!(
        "{label}: range-Doppler max {rd_max:.1e} / L2 {rd_l2:.1e}, range-azimuth max {ra_max:.1e} / L2 {ra_l2:.1e}, RD cells off by > 1e-4 relative: {rd_diff}"
    );
    assert!(rd_max < 1e-4 && rd_l2 < 1e-4, "{label}: range-Doppler");
    assert!(ra_max < 1e-4 && ra_l2 < 1e-4, "{label}: range-azimuth");
    // Every cell well above the noise agrees to 1e-4 relative on its own.
    let peak = slow.range_azimuth.iter().fold(0.0f64, |m, &v| m.max(v));
    for (i, (&a, &b)) in out
        .range_azimuth
        .iter()
        .zip(&slow.range_azimuth)
        .enumerate()
    {
        if b > 1e-3 * peak {
            assert!(
                ((a as f64 - b) / b).abs() < 1e-4,
                "{label}: cell {i}: {a} vs {b}"
            );
        }
    }
    // The detectors see the same maps: the masks may differ only where a cell sits on its
    // threshold to within the float noise (none, in practice).
    let mut rd_mask = vec![false; out.range_doppler.len()];
    let cfar = egoradar_dsp::Cfar2d::new(&cfg.keypoints.cfar, p.n_range(), p.n_doppler()).unwrap();
    cfar.detect(&out.range_doppler, &mut rd_mask);
    let mismatches = rd_mask
        .iter()
        .zip(&slow.rd_detections)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        mismatches <= 1,
        "{label}: {mismatches} range-Doppler CFAR cells differ"
    );
    let mut ra_mask = vec![false; out.range_azimuth.len()];
    let cfar = egoradar_dsp::Cfar2d::new(&cfg.peaks.cfar, p.n_range(), p.n_azimuth()).unwrap();
    cfar.detect(&out.range_azimuth, &mut ra_mask);
    let mismatches = ra_mask
        .iter()
        .zip(&slow.ra_detections)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        mismatches <= 1,
        "{label}: {mismatches} range-azimuth CFAR cells differ"
    );
}

#[test]
fn capon_with_forward_backward_and_smoothing_matches_the_reference() {
    compare(
        &small_radar(AdcFormat::Complex),
        &DspConfig::default(),
        "capon fb+ss",
    );
}

#[test]
fn capon_plain_bartlett_and_fft_match_the_reference() {
    let radar = small_radar(AdcFormat::Complex);
    let mut cfg = DspConfig::default();
    cfg.angle.forward_backward = false;
    cfg.angle.smoothing_subarrays = 1;
    cfg.range.window = Window::Blackman;
    cfg.doppler.window = Window::Hamming;
    compare(&radar, &cfg, "capon plain");
    cfg.angle.method = AngleMethod::Bartlett;
    cfg.range.static_clutter_removal = true;
    compare(&radar, &cfg, "bartlett");
    cfg.angle.method = AngleMethod::Fft;
    cfg.angle.fft_window = Window::Hann;
    cfg.tdm.compensate = false;
    compare(&radar, &cfg, "fft");
}

#[test]
fn real_adc_and_zero_padding_match_the_reference() {
    let radar = small_radar(AdcFormat::Real);
    let mut cfg = DspConfig::default();
    cfg.range.fft_size = Some(96);
    compare(&radar, &cfg, "real adc, 96-point range FFT");
}
