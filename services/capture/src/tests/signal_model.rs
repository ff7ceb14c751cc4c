//! A single point scatterer at a chosen range, range rate and azimuth lands in the range,
//! Doppler and angle bins predicted by the FMCW relations.

use egoradar_types::config::RadarConfig;
use egoradar_types::frames::Se2;
use rustfft::num_complex::Complex64;

use super::{argmax, fft_padded, find_peak, render, signed, Cube, Peak, C0};
use crate::signal::{
    expected_azimuth_frequency, expected_doppler_bin, expected_range_bin, tdm_phase_per_slot,
};
use crate::{RenderOptions, Scatterer, Scene, Simulator, Stationary, StraightLine};

/// A scatterer of RCS `rcs` at range `range_m`, azimuth `az`, elevation `el` from the radar at
/// t = 0, the platform moving along the line of sight so that the range rate is `v_r`
/// (approaching negative) and the angles stay put.
fn one_target(
    radar: &RadarConfig,
    range_m: f64,
    v_r: f64,
    az: f64,
    el: f64,
    seed: u64,
) -> Simulator {
    let u = [az.cos() * el.cos(), az.sin() * el.cos(), el.sin()];
    let m = radar.mount;
    assert_eq!(m.yaw_rad, 0.0, "the helper assumes a forward-looking mount");
    let p = [
        m.x_m + range_m * u[0],
        m.y_m + range_m * u[1],
        m.height_m + range_m * u[2],
    ];
    let scene = Scene::new(vec![Scatterer::new(p, 1.0)], vec![]).unwrap();
    // Moving at -v_r along the horizontal line of sight; for el = 0 that is exactly the range rate.
    let line = StraightLine::new(Se2::IDENTITY, -v_r * u[0], -v_r * u[1], 10.0).unwrap();
    let options = RenderOptions {
        ghosts: true,
        noise: true,
        seed,
    };
    Simulator::from_parts(radar.clone(), scene, Box::new(line), 1, options).unwrap()
}

/// The azimuth row, TDM-compensated with the measured Doppler, as a zero-padded FFT of
/// size `q`; returns the signed peak bin.
fn angle_peak(radar: &RadarConfig, peak: &Peak, q: usize, compensate: bool) -> f64 {
    let va = radar.virtual_array();
    let (l, n_tx) = (radar.chirp_loops as f64, radar.n_tx() as f64);
    let row: Vec<Complex64> = radar
        .azimuth_elements()
        .iter()
        .map(|&i| {
            let slot = va[i].tx_slot as f64;
            let comp = if compensate {
                Complex64::from_polar(
                    1.0,
                    -std::f64::consts::TAU * peak.doppler_bin * slot / (l * n_tx),
                )
            } else {
                Complex64::new(1.0, 0.0)
            };
            peak.channels[i] * comp
        })
        .collect();
    let spec: Vec<f64> = fft_padded(&row, q).iter().map(|v| v.norm_sqr()).collect();
    // Parabolic interpolation around the strongest bin, as range and Doppler get: an integer
    // bin alone can sit just over half a bin from a truth that falls near x.5.
    let i = argmax(&spec);
    let (a, b, c) = (spec[(i + q - 1) % q], spec[i], spec[(i + 1) % q]);
    let curvature = a - 2.0 * b + c;
    let offset = if curvature < 0.0 {
        0.5 * (a - c) / curvature
    } else {
        0.0
    };
    signed(i, q) + offset
}

struct Case {
    preset: &'static str,
    range_m: f64,
    v_r: f64,
    azimuth_deg: f64,
}

fn check_case(case: &Case) {
    let radar = RadarConfig::preset(case.preset).unwrap();
    let az = case.azimuth_deg.to_radians();
    let sim = one_target(&radar, case.range_m, case.v_r, az, 0.0, 7);
    let (raw, stats) = render(&sim, 0);
    assert_eq!(stats.paths, 1);
    assert_eq!(stats.saturated_samples, 0);
    let cube = Cube::new(&radar, &raw);
    let peak = find_peak(&cube, radar.adc_samples);

    // Textbook relations, with the range at the middle of the frame's chirps.
    let n = radar.adc_samples as f64;
    let fs = radar.adc_sample_rate_hz;
    let slope = radar.bandwidth_hz / (n / fs);
    let t_mid = 0.5 * (radar.chirps_per_frame() - 1) as f64 * radar.chirp_period_s;
    let r_mid = case.range_m + case.v_r * t_mid;
    let beat = slope * 2.0 * r_mid / C0 + 2.0 * case.v_r * radar.start_frequency_hz / C0;
    let k_expected = beat * n / fs;
    let lambda = C0 / (radar.start_frequency_hz + 0.5 * radar.bandwidth_hz);
    let t_loop = radar.n_tx() as f64 * radar.chirp_period_s;
    let m_expected = 2.0 * case.v_r * radar.chirp_loops as f64 * t_loop / lambda;
    // The crate's helpers say the same.
    assert!((k_expected - expected_range_bin(&radar, r_mid, case.v_r)).abs() < 1e-9);
    assert!((m_expected - expected_doppler_bin(&radar, case.v_r)).abs() < 1e-9);

    let q = 64;
    let nu = expected_azimuth_frequency(&radar, az, 0.0).unwrap();
    let d = crate::signal::azimuth_pitch_m(&radar).unwrap();
    assert!((nu + d * az.sin() / lambda).abs() < 1e-12);
    let q_measured = angle_peak(&radar, &peak, q, true);
    let az_measured = (-q_measured * lambda / (q as f64 * d)).asin();
    let q_uncompensated = angle_peak(&radar, &peak, q, false);

    eprintln!(
        "{}: range bin {:.3} (expected {:.3}), Doppler bin {:.3} (expected {:.3}), angle bin {} of {q} (expected {:.2}) = {:.2} deg (true {:.2}); without TDM compensation bin {}",
        case.preset,
        peak.range_bin,
        k_expected,
        peak.doppler_bin,
        m_expected,
        q_measured,
        q as f64 * nu,
        az_measured.to_degrees(),
        case.azimuth_deg,
        q_uncompensated
    );
    assert!((peak.range_bin - k_expected).abs() < 0.5, "range bin");
    assert!((peak.doppler_bin - m_expected).abs() < 0.5, "Doppler bin");
    assert!((q_measured - q as f64 * nu).abs() <= 0.5, "angle bin");
    // With 8x zero padding the peaks are good to about a tenth of a bin.
    assert!((peak.range_bin - k_expected).abs() < 0.15);
    assert!((peak.doppler_bin - m_expected).abs() < 0.15);
}

#[test]
fn wheelchair_point_at_5m_closing_at_0_8_mps_20deg_left() {
    // Left of boresight: negative spatial frequency over the row.
    check_case(&Case {
        preset: "wheelchair-79g",
        range_m: 5.0,
        v_r: -0.8,
        azimuth_deg: 20.0,
    });
}

#[test]
fn iwr1443_point_at_8m_receding_at_1_2_mps_30deg_right() {
    check_case(&Case {
        preset: "iwr1443",
        range_m: 8.0,
        v_r: 1.2,
        azimuth_deg: -30.0,
    });
}

/// The phase advance between TDM slots is the platform motion over one chirp period, out of
/// the per-chirp geometry: `4π v_r T_c / λ`.
#[test]
fn tdm_slots_advance_by_the_motion_over_one_chirp_period() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let v_r = -1.5;
    let sim = one_target(&radar, 4.0, v_r, 0.0, 0.0, 3);
    let (raw, _) = render(&sim, 0);
    let peak = find_peak(&Cube::new(&radar, &raw), radar.adc_samples);
    let expected = tdm_phase_per_slot(&radar, v_r);
    let lambda = radar.wavelength_m();
    assert!(
        (expected - 4.0 * std::f64::consts::PI * v_r * radar.chirp_period_s / lambda).abs() < 1e-12
    );
    let n_rx = radar.n_rx();
    for slot in 1..radar.n_tx() {
        for rx in 0..n_rx {
            let a = peak.channels[slot * n_rx + rx];
            let b = peak.channels[(slot - 1) * n_rx + rx];
            let measured = (a * b.conj()).arg();
            assert!(
                (measured - expected).abs() < 0.02,
                "slot {slot} rx {rx}: {measured} rad, expected {expected}"
            );
        }
    }
}

/// IWR1443: TX1 is raised by λ/2; a point 10 degrees up leads the elevation element by
/// `−2π z sin φ / λ` over the azimuth element at the same y.
#[test]
fn iwr1443_elevation_element_sees_the_elevation_phase() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let el = 10f64.to_radians();
    let range = 6.0;
    let u = [el.cos(), 0.0, el.sin()];
    let m = radar.mount;
    let p = [m.x_m + range * u[0], m.y_m, m.height_m + range * u[2]];
    let scene = Scene::new(vec![Scatterer::new(p, 1.0)], vec![]).unwrap();
    let options = RenderOptions {
        ghosts: false,
        noise: true,
        seed: 5,
    };
    let sim = Simulator::from_parts(
        radar.clone(),
        scene,
        Box::new(Stationary::new(Se2::IDENTITY)),
        1,
        options,
    )
    .unwrap();
    let (raw, _) = render(&sim, 0);
    let peak = find_peak(&Cube::new(&radar, &raw), radar.adc_samples);
    let va = radar.virtual_array();
    let elevated = va.iter().position(|e| e.position.z_m > 1e-6).unwrap();
    let twin = va
        .iter()
        .position(|e| {
            e.position.z_m.abs() < 1e-9 && (e.position.y_m - va[elevated].position.y_m).abs() < 1e-9
        })
        .unwrap();
    let measured = (peak.channels[elevated] * peak.channels[twin].conj()).arg();
    let expected =
        -std::f64::consts::TAU * va[elevated].position.z_m * el.sin() / radar.wavelength_m();
    assert!(
        (measured - expected).abs() < 0.03,
        "{measured} vs {expected}"
    );
}

/// The amplitude follows the radar equation, `P_r = P_t G_t G_r λ² σ / ((4π)³ R⁴)`, into
/// 50 Ohm through the receiver gain: absolute level on boresight, and 12 dB per octave.
#[test]
fn echo_power_follows_the_radar_equation() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let measure = |range: f64| {
        let sim = one_target(&radar, range, 0.0, 0.0, 0.0, 1);
        let (raw, _) = render(&sim, 0);
        let peak = find_peak(&Cube::new(&radar, &raw), radar.adc_samples);
        // Mean coherent power per virtual channel.
        peak.channels.iter().map(|c| c.norm_sqr()).sum::<f64>() / peak.channels.len() as f64
    };
    let db = |x: f64| 10f64.powf(x / 10.0);
    let lambda = radar.wavelength_m();
    let p_r = |r: f64| {
        1e-3 * db(radar.tx_power_dbm)
            * db(radar.tx_antenna_gain_dbi)
            * db(radar.rx_antenna_gain_dbi)
            * lambda.powi(2)
            * 1.0
            / ((4.0 * std::f64::consts::PI).powi(3) * r.powi(4))
    };
    let counts = |r: f64| {
        (p_r(r) * 50.0).sqrt() * 10f64.powf(radar.rx_gain_db / 20.0) / radar.adc_full_scale_v
            * 2f64.powi(radar.adc_bits as i32 - 1)
    };
    // Coherent gain of the range and Doppler DFTs: N samples times L loops.
    let coherent = (radar.adc_samples * radar.chirp_loops) as f64;
    let at_2m = measure(2.0);
    let level_db = 10.0 * (at_2m / (counts(2.0) * coherent).powi(2)).log10();
    assert!(level_db.abs() < 0.5, "{level_db} dB off the radar equation");
    let ratio_db = 10.0 * (at_2m / measure(4.0)).log10();
    assert!((ratio_db - 12.04).abs() < 0.5, "{ratio_db} dB");
}

/// The phasor recurrence (f32, renormalised) agrees with the direct f64 evaluation of every
/// sample's phase, on the pillar corridor with its ghosts and on a turning platform.
#[test]
fn fast_rendering_matches_the_direct_evaluation() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let mut cfg = crate::SimulationConfig::pillars(6.0);
    cfg.noise = false;
    let pillars = Simulator::new(radar.clone(), &cfg).unwrap();
    let turning_path =
        crate::WaypointPath::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 5.0]], 1.0, 1.5).unwrap();
    let scene = crate::scenes::pillars_scene(10.0, radar.mount.height_m).unwrap();
    let options = RenderOptions {
        ghosts: true,
        noise: false,
        seed: 0,
    };
    let turning =
        Simulator::from_parts(radar.clone(), scene, Box::new(turning_path), 20, options).unwrap();
    for (name, sim, k) in [("pillars", &pillars, 30), ("turning", &turning, 15)] {
        let (fast, stats) = render(sim, k);
        let mut slow = vec![egoradar_types::msg::ComplexI16::default(); fast.len()];
        let slow_stats = sim.render_frame_reference(k, &mut slow).unwrap();
        assert_eq!(stats, slow_stats);
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| {
                (a.re as i32 - b.re as i32)
                    .abs()
                    .max((a.im as i32 - b.im as i32).abs())
            })
            .max()
            .unwrap();
        let peak = slow
            .iter()
            .map(|s| s.re.unsigned_abs().max(s.im.unsigned_abs()))
            .max()
            .unwrap();
        eprintln!(
            "{name}: {} paths, peak {peak} counts, worst difference {worst} counts",
            stats.paths
        );
        assert!(peak > 20, "{name}: something to compare");
        assert!(worst <= 1, "{name}: {worst} counts apart");
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]

    /// Anywhere in the field of view and range, a point lands in its predicted range bin and
    /// at its predicted spatial frequency (a short frame of 8 loops keeps this fast).
    #[test]
    fn any_point_in_view_lands_where_predicted(range in 1.0f64..10.5, az_deg in -60.0f64..60.0) {
        let mut radar = RadarConfig::preset("wheelchair-79g").unwrap();
        radar.chirp_loops = 8;
        let az = az_deg.to_radians();
        let sim = one_target(&radar, range, 0.0, az, 0.0, 21);
        let (raw, _) = render(&sim, 0);
        let peak = find_peak(&Cube::new(&radar, &raw), radar.adc_samples);
        let k = expected_range_bin(&radar, range, 0.0);
        proptest::prop_assert!((peak.range_bin - k).abs() < 0.5, "range bin {} vs {k}", peak.range_bin);
        let q = 64;
        let nu = expected_azimuth_frequency(&radar, az, 0.0).unwrap();
        let measured = angle_peak(&radar, &peak, q, true);
        proptest::prop_assert!((measured - q as f64 * nu).abs() <= 0.5, "angle bin {measured} vs {}", q as f64 * nu);
    }
}
