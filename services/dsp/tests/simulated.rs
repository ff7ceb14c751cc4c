//! Scatterers rendered by the simulator land where the FMCW relations say (seed 000 §2,
//! seed 001 §2.1): range bin, Doppler bin and azimuth, within half a bin, and to a tenth of
//! a bin after sub-bin refinement at high SNR.

mod common;

use common::{mid_frame_s, one_target, point, render, scene};
use egoradar_capture::signal::{expected_doppler_bin, expected_range_bin};
use egoradar_dsp::{AngleMethod, DspConfig, Processor};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::Detection;

fn strongest(d: &[Detection]) -> Detection {
    *d.iter()
        .max_by(|a, b| a.power_db.total_cmp(&b.power_db))
        .expect("at least one detection")
}

struct Case {
    preset: &'static str,
    range_m: f64,
    v_r: f64,
    azimuth_deg: f64,
}

fn check(case: &Case) {
    let radar = RadarConfig::preset(case.preset).unwrap();
    let sim = one_target(&radar, case.range_m, case.v_r, case.azimuth_deg, 11);
    let cube = render(&sim);
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    p.process_samples(&cube);
    let out = p.output();
    assert!(out.is_valid(), "{:?}", out.input);

    let r_mid = case.range_m + case.v_r * mid_frame_s(&radar);
    let k = expected_range_bin(&radar, r_mid, case.v_r);
    let m = expected_doppler_bin(&radar, case.v_r);
    let az_bin = p.azimuth_axis().bin_of(case.azimuth_deg.to_radians());

    // P(R, θ) peak (seed 000) and the range-Doppler keypoint (seed 001).
    let det = strongest(&out.detections);
    let key = strongest(&out.keypoints);
    eprintln!(
        "{}: {} m {} m/s {} deg -> expected range bin {k:.3}, Doppler {m:.3}, azimuth bin {az_bin:.2}",
        case.preset, case.range_m, case.v_r, case.azimuth_deg
    );
    for (name, d) in [("detection", det), ("keypoint", key)] {
        eprintln!(
            "  {name}: range bin {:.3} ({:.3} m), Doppler {:.3} ({:.3} m/s), azimuth bin {:.2} ({:.2} deg), x {:.3} y {:.3}, SNR {:.1} dB",
            d.range_bin,
            d.range_m,
            d.doppler_bin,
            d.radial_velocity_mps,
            d.azimuth_bin,
            d.azimuth_rad.to_degrees(),
            d.x_m,
            d.y_m,
            d.snr_db
        );
        assert!((d.range_bin as f64 - k).abs() < 0.1, "{name} range bin");
        assert!((d.doppler_bin as f64 - m).abs() < 0.1, "{name} Doppler bin");
        assert!(
            (d.azimuth_bin as f64 - az_bin).abs() < 0.5,
            "{name} azimuth bin"
        );
        assert!((d.range_m as f64 - r_mid).abs() < 0.1 * p.range_bin_m());
        assert!((d.radial_velocity_mps as f64 - case.v_r).abs() < 0.1 * p.velocity_bin_mps());
        // base_link, REP 103: x = R cos θ, y = R sin θ (plus the mount offset)
        let th = d.azimuth_rad as f64;
        let x = radar.mount.x_m + d.range_m as f64 * th.cos();
        let y = radar.mount.y_m + d.range_m as f64 * th.sin();
        assert!((d.x_m as f64 - x).abs() < 1e-4 && (d.y_m as f64 - y).abs() < 1e-4);
        assert!(d.snr_db > 20.0, "{name} SNR");
    }
    // The single-snapshot keypoint scan is smooth enough for a tenth of a bin.
    assert!(
        (key.azimuth_bin as f64 - az_bin).abs() < 0.1,
        "keypoint azimuth refinement"
    );
}

#[test]
fn wheelchair_scatterer_at_5m_20deg_left_closing_at_0_8_mps() {
    // Left of boresight is positive azimuth, y > 0.
    check(&Case {
        preset: "wheelchair-79g",
        range_m: 5.0,
        v_r: -0.8,
        azimuth_deg: 20.0,
    });
}

#[test]
fn iwr1443_scatterer_at_8m_30deg_right_receding_at_1_2_mps() {
    check(&Case {
        preset: "iwr1443",
        range_m: 8.0,
        v_r: 1.2,
        azimuth_deg: -30.0,
    });
}

#[test]
fn iwr1443_scatterer_between_grid_angles_at_12_4deg() {
    // Off the 1-degree grid: the refined azimuth must interpolate.
    check(&Case {
        preset: "iwr1443",
        range_m: 6.3,
        v_r: -0.5,
        azimuth_deg: 12.4,
    });
}

#[test]
fn several_scatterers_each_land_in_their_bins() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let targets = [(3.0, -25.0), (6.0, 10.0), (9.0, 35.0)];
    let points = targets
        .iter()
        .map(|&(r, az)| point(&radar, r, f64::to_radians(az), 0.0, 1.0))
        .collect();
    let sim = scene(&radar, points, 0.0, 5);
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    p.process_samples(&render(&sim));
    let out = p.output();
    assert!(out.is_valid());
    for &(r, az) in &targets {
        let k = expected_range_bin(&radar, r, 0.0);
        let a = p.azimuth_axis().bin_of(f64::to_radians(az));
        let hit = out.detections.iter().find(|d| {
            (d.range_bin as f64 - k).abs() < 0.5 && (d.azimuth_bin as f64 - a).abs() < 0.5
        });
        assert!(
            hit.is_some(),
            "no detection at range bin {k:.2}, azimuth bin {a:.2}: {:#?}",
            out.detections.iter().take(8).collect::<Vec<_>>()
        );
        let d = hit.unwrap();
        assert!(
            d.doppler_bin.abs() < 0.5,
            "a static scene is at zero Doppler"
        );
        let key = out
            .keypoints
            .iter()
            .find(|d| (d.range_bin as f64 - k).abs() < 0.5);
        assert!(key.is_some(), "no keypoint at range bin {k:.2}");
    }
    assert!(out.descriptor.iter().any(|&v| v > 0.0));
}

#[test]
fn iwr1443_elevation_from_the_raised_transmitter() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let el = 10f64.to_radians();
    let points = vec![point(&radar, 6.0, 0.0, el, 1.0)];
    let sim = scene(&radar, points, 0.0, 3);
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    p.process_samples(&render(&sim));
    let out = p.output();
    let key = strongest(&out.keypoints);
    assert!(
        (key.elevation_rad as f64 - el).abs() < 1f64.to_radians(),
        "{}",
        key.elevation_rad.to_degrees()
    );
    // z in base_link: mount height plus R sin φ
    let z = radar.mount.height_m + key.range_m as f64 * el.sin();
    assert!((key.z_m as f64 - z).abs() < 0.05);
}

/// Seed 001 uses Capon because the FFT beamformer resolves too little: two equal
/// scatterers 0.7 Rayleigh widths apart are one lobe to the FFT and two peaks to Capon.
#[test]
fn capon_separates_what_the_fft_beamformer_cannot() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let mut fft_cfg = DspConfig::default();
    fft_cfg.angle.method = AngleMethod::Fft;
    fft_cfg.angle.fft_size = 256;
    let fft = Processor::new(&radar, &fft_cfg).unwrap();
    let rayleigh = fft.azimuth_row().rayleigh_sine().unwrap();
    // Off boresight so that the platform's motion gives the two different Doppler bins:
    // incoherent returns, as two independent scatterers in a real scene.
    let s1 = 40f64.to_radians().sin();
    let s2 = s1 + 0.7 * rayleigh;
    let (a1, a2) = (s1.asin(), s2.asin());
    let range = 6.0;
    let points = vec![
        point(&radar, range, a1, 0.0, 1.0),
        point(&radar, range, a2, 0.0, 1.0),
    ];
    let cube = render(&scene(&radar, points, 2.0, 9));

    let peaks_near = |p: &mut Processor, cube: &[egoradar_types::msg::ComplexI16]| -> Vec<f64> {
        p.process_samples(cube);
        let out = p.output();
        let na = p.n_azimuth();
        let map = &out.range_azimuth;
        let axis = p.azimuth_axis().clone();
        // the range bin with the most power
        let r = (0..p.n_range())
            .max_by(|&a, &b| {
                let sa: f32 = map[a * na..(a + 1) * na].iter().sum();
                let sb: f32 = map[b * na..(b + 1) * na].iter().sum();
                sa.total_cmp(&sb)
            })
            .unwrap();
        let row = &map[r * na..(r + 1) * na];
        let top = row.iter().copied().fold(0.0f32, f32::max);
        (1..na - 1)
            .filter(|&i| row[i] > row[i - 1] && row[i] >= row[i + 1] && row[i] > 0.25 * top)
            .map(|i| axis.angle_at(i as f64).to_degrees())
            .collect()
    };
    let mut fft = fft;
    let fft_peaks = peaks_near(&mut fft, &cube);
    let mut capon = Processor::new(&radar, &DspConfig::default()).unwrap();
    let capon_peaks = peaks_near(&mut capon, &cube);
    eprintln!(
        "scatterers at {:.2} and {:.2} deg (0.7 x Rayleigh {rayleigh:.3} in sine); FFT peaks {fft_peaks:.2?}, Capon peaks {capon_peaks:.2?}",
        a1.to_degrees(),
        a2.to_degrees()
    );
    assert_eq!(fft_peaks.len(), 1, "the FFT beamformer sees one lobe");
    assert_eq!(capon_peaks.len(), 2, "Capon resolves both");
    for (want, got) in [a1, a2].iter().zip(&capon_peaks) {
        assert!(
            (want.to_degrees() - got).abs() < 2.0,
            "{got} vs {}",
            want.to_degrees()
        );
    }
}

/// The TX slots of the IWR1443's azimuth row fire 67 us apart; at 4 m/s the uncompensated
/// motion phase between the two halves of the row bends the angle by degrees.
#[test]
fn tdm_compensation_removes_the_fast_movers_angle_error() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let (range, v_r, az_deg) = (8.0, -4.0, 20.0);
    let cube = render(&one_target(&radar, range, v_r, az_deg, 21));
    let error = |compensate: bool| -> (f64, f64) {
        let mut cfg = DspConfig::default();
        cfg.tdm.compensate = compensate;
        let mut p = Processor::new(&radar, &cfg).unwrap();
        p.process_samples(&cube);
        let out = p.output();
        let det = strongest(&out.detections);
        let key = strongest(&out.keypoints);
        (
            (det.azimuth_rad as f64).to_degrees() - az_deg,
            (key.azimuth_rad as f64).to_degrees() - az_deg,
        )
    };
    let (with_det, with_key) = error(true);
    let (without_det, without_key) = error(false);
    eprintln!(
        "angle error at {v_r} m/s: P(R,θ) peak {with_det:.3} deg compensated vs {without_det:.3} uncompensated; keypoint {with_key:.3} vs {without_key:.3}"
    );
    assert!(with_det.abs() < 0.25 * without_det.abs());
    assert!(with_key.abs() < 0.25 * without_key.abs());
}

/// A turn is measured as a shift of the map in azimuth, so an azimuth scale error would
/// shrink or stretch every turn by the same factor: across the field of view the estimates
/// must be unbiased to a small fraction of a bin (measured: within 0.04° from −60° to 60°).
#[test]
fn iwr1443_azimuths_are_unbiased_across_the_field_of_view() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    for az in [
        -60.0, -45.0, -30.0, -15.0, -5.0, 5.0, 15.0, 30.0, 45.0, 60.0,
    ] {
        let sim = one_target(&radar, 6.0, 0.0, az, 11);
        p.process_samples(&render(&sim));
        let out = p.output();
        let det = strongest(&out.detections);
        let key = strongest(&out.keypoints);
        let (e_det, e_key) = (
            (det.azimuth_rad as f64).to_degrees() - az,
            (key.azimuth_rad as f64).to_degrees() - az,
        );
        eprintln!("{az:6.1}°: P(R, θ) peak {e_det:+.3}°, keypoint {e_key:+.3}°");
        assert!(
            e_det.abs() < 0.1 && e_key.abs() < 0.1,
            "{az}°: {e_det} {e_key}"
        );
    }
}

/// A linear array measures sin(az)·cos(el): a scatterer above the radar shows at the smaller
/// azimuth asin(sin az · cos el) in P(R, θ) and among the keypoints, which also carry its
/// elevation from the IWR1443's raised transmitter (measured: 30° at 35° elevation shows at
/// 24.1°, elevation 35.4°). The grid search relies on both.
#[test]
fn iwr1443_an_elevated_scatterer_shows_at_the_compressed_azimuth_with_its_elevation() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    for (az, el) in [
        (30.0f64, 20.0f64),
        (30.0, 35.0),
        (-45.0, 25.0),
        (60.0, 30.0),
    ] {
        let target = point(&radar, 5.0, az.to_radians(), el.to_radians(), 1.0);
        p.process_samples(&render(&scene(&radar, vec![target], 0.0, 3)));
        let out = p.output();
        let det = strongest(&out.detections);
        let key = strongest(&out.keypoints);
        let shown = (az.to_radians().sin() * el.to_radians().cos())
            .asin()
            .to_degrees();
        let (det_az, key_az, key_el) = (
            (det.azimuth_rad as f64).to_degrees(),
            (key.azimuth_rad as f64).to_degrees(),
            (key.elevation_rad as f64).to_degrees(),
        );
        eprintln!("az {az}° el {el}°: shown at {shown:.2}°; P(R, θ) peak {det_az:.2}°, keypoint {key_az:.2}° elevation {key_el:.2}°");
        assert!((det_az - shown).abs() < 0.2 && (key_az - shown).abs() < 0.2);
        assert!((key_el - el).abs() < 1.0, "elevation {key_el} for {el}");
        // Its place in base_link is the scatterer's own, elevation and all.
        let (a, e) = (az.to_radians(), el.to_radians());
        let m = &radar.mount;
        let (sy, cy) = m.yaw_rad.sin_cos();
        let (xr, yr) = (5.0 * e.cos() * a.cos(), 5.0 * e.cos() * a.sin());
        let truth = [
            m.x_m + cy * xr - sy * yr,
            m.y_m + sy * xr + cy * yr,
            m.height_m + 5.0 * e.sin(),
        ];
        let got = [key.x_m as f64, key.y_m as f64, key.z_m as f64];
        let off = (0..3)
            .map(|i| (got[i] - truth[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(off < 0.1, "az {az}° el {el}°: at {got:?}, truly {truth:?}");
    }
}

/// The Doppler sub-bin refinement across a bin and beyond: a scatterer closing at 0 to
/// 0.64 m/s (0 to 3.6 bins) is found within 0.03 bin (measured at most 0.016: the log-parabola
/// on the windowed lobe), so the ego-velocity's scale is not set by the refinement.
#[test]
fn wheelchair_doppler_is_refined_to_three_hundredths_of_a_bin_across_a_sweep() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let mut p = Processor::new(&radar, &DspConfig::default()).unwrap();
    for i in 0..=8 {
        let v = -0.08 * i as f64;
        p.process_samples(&render(&one_target(&radar, 4.0, v, 10.0, 11)));
        let det = strongest(&p.output().detections);
        let m = expected_doppler_bin(&radar, v);
        assert!(
            (det.doppler_bin as f64 - m).abs() < 0.03,
            "{v} m/s: Doppler bin {} where {m:.3}",
            det.doppler_bin
        );
    }
}
