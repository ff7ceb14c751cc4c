//! Thermal noise at kTB·NF, int16 quantisation and saturation, the real ADC, determinism.

use egoradar_types::config::{AdcFormat, RadarConfig, BOLTZMANN};
use egoradar_types::frames::Se2;

use super::{argmax, find_peak, render, Cube};
use crate::signal::expected_range_bin;
use crate::{RenderOptions, Scatterer, Scene, SimulationConfig, Simulator, Stationary};

fn sim_with(radar: &RadarConfig, scatterers: Vec<Scatterer>, noise: bool, seed: u64) -> Simulator {
    let scene = Scene::new(scatterers, vec![]).unwrap();
    let options = RenderOptions {
        ghosts: true,
        noise,
        seed,
    };
    Simulator::from_parts(
        radar.clone(),
        scene,
        Box::new(Stationary::new(Se2::IDENTITY)),
        1,
        options,
    )
    .unwrap()
}

/// Mean power per rail (counts²) of the re and im parts.
fn rail_powers(raw: &[egoradar_types::msg::ComplexI16]) -> (f64, f64) {
    let n = raw.len() as f64;
    let re = raw.iter().map(|s| (s.re as f64).powi(2)).sum::<f64>() / n;
    let im = raw.iter().map(|s| (s.im as f64).powi(2)).sum::<f64>() / n;
    (re, im)
}

/// Counts² → W at the receiver input (50 Ohm, through the receiver voltage gain).
fn counts2_to_input_watts(radar: &RadarConfig, counts2: f64) -> f64 {
    let volts_per_count = radar.adc_full_scale_v / 2f64.powi(radar.adc_bits as i32 - 1);
    let gain = 10f64.powf(radar.rx_gain_db / 20.0);
    counts2 * volts_per_count.powi(2) / gain.powi(2) / 50.0
}

fn ktb_nf(radar: &RadarConfig, bandwidth_hz: f64) -> f64 {
    BOLTZMANN * radar.noise_temperature_k * bandwidth_hz * 10f64.powf(radar.noise_figure_db / 10.0)
}

#[test]
fn thermal_noise_is_ktb_times_the_noise_figure_at_the_receiver_input() {
    for preset in ["wheelchair-79g", "iwr1443"] {
        let radar = RadarConfig::preset(preset).unwrap();
        let sim = sim_with(&radar, vec![], true, 11);
        let (raw, stats) = render(&sim, 0);
        assert_eq!(stats.paths, 0);
        let (re, im) = rail_powers(&raw);
        let measured = counts2_to_input_watts(&radar, re + im);
        let expected = ktb_nf(&radar, radar.adc_sample_rate_hz);
        let err_db = 10.0 * (measured / expected).log10();
        eprintln!("{preset}: noise {measured:.3e} W vs kTB·NF {expected:.3e} W ({err_db:+.3} dB), rails {re:.1} / {im:.1} counts²");
        assert!(err_db.abs() < 0.5, "{preset}: {err_db} dB");
        // Circular: both rails carry half.
        assert!((10.0 * (re / im).log10()).abs() < 0.1);
        let mean = raw.iter().map(|s| s.re as f64).sum::<f64>() / raw.len() as f64;
        assert!(mean.abs() < 0.1, "DC {mean}");
        assert!((sim.noise_rms_counts().powi(2) * 2.0 / (re + im) - 1.0).abs() < 0.05);
    }
}

#[test]
fn no_noise_and_no_scatterers_is_silence() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let (raw, _) = render(&sim_with(&radar, vec![], false, 0), 0);
    assert!(raw.iter().all(|s| s.re == 0 && s.im == 0));
}

#[test]
fn a_huge_rcs_close_by_saturates_and_is_counted() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let h = radar.mount.height_m;
    let close = sim_with(&radar, vec![Scatterer::new([0.5, 0.0, h], 1e4)], true, 1);
    let (raw, stats) = render(&close, 0);
    assert_eq!(stats.paths, 1);
    let at_rail = raw
        .iter()
        .filter(|s| s.re == i16::MAX || s.re == i16::MIN || s.im == i16::MAX || s.im == i16::MIN)
        .count();
    assert!(stats.saturated_samples > 1000, "{stats:?}");
    assert_eq!(stats.saturated_samples as usize, at_rail);
    let normal = sim_with(&radar, vec![Scatterer::new([5.0, 0.0, h], 2.0)], true, 1);
    assert_eq!(render(&normal, 0).1.saturated_samples, 0);
}

#[test]
fn real_adc_delivers_the_real_part_with_noise_in_half_the_band() {
    let mut radar = RadarConfig::preset("wheelchair-79g").unwrap();
    radar.adc_format = AdcFormat::Real;
    radar.max_range_m = 5.5;
    radar.validate().unwrap();
    let noise_only = sim_with(&radar, vec![], true, 4);
    let (raw, _) = render(&noise_only, 0);
    assert!(raw.iter().all(|s| s.im == 0));
    let (re, _) = rail_powers(&raw);
    let err_db = 10.0
        * (counts2_to_input_watts(&radar, re) / ktb_nf(&radar, 0.5 * radar.adc_sample_rate_hz))
            .log10();
    assert!(err_db.abs() < 0.5, "{err_db} dB");

    let h = radar.mount.height_m;
    let target = sim_with(&radar, vec![Scatterer::new([4.0, 0.0, h], 1.0)], true, 4);
    let (raw, _) = render(&target, 0);
    let cube = Cube::new(&radar, &raw);
    let peak = find_peak(&cube, radar.adc_samples / 2);
    let expected = expected_range_bin(&radar, 4.0, 0.0);
    assert!((peak.range_bin - expected).abs() < 0.5);
    // A real tone is conjugate-symmetric: its mirror sits at N - k with the same power.
    let n = radar.adc_samples;
    let profile = cube.range_profile(1);
    let k = argmax(&profile[..n / 2]);
    let ratio = profile[n - k] / profile[k];
    assert!((ratio - 1.0).abs() < 1e-6, "mirror ratio {ratio}");
}

#[test]
fn the_same_seed_gives_the_same_bytes_in_any_order_and_thread_count() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let mut cfg = SimulationConfig::pillars(6.0);
    cfg.seed = 42;
    cfg.max_frames = Some(4);
    let sim = Simulator::new(radar.clone(), &cfg).unwrap();
    assert_eq!(sim.frame_count(), 4, "max_frames cuts the run");
    let (a3, _) = render(&sim, 3);
    let (a1, _) = render(&sim, 1);
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (b1, b3) = single.install(|| (render(&sim, 1).0, render(&sim, 3).0));
    assert_eq!(a1, b1);
    assert_eq!(a3, b3);
    assert_ne!(a1, a3, "different frames differ");
    let again = Simulator::new(radar.clone(), &cfg).unwrap();
    assert_eq!(render(&again, 1).0, a1);
    cfg.seed = 43;
    let other = Simulator::new(radar, &cfg).unwrap();
    let (c1, _) = render(&other, 1);
    assert_ne!(c1, a1);
    // Only the noise changes with the seed: the echoes are the same world.
    let differing = c1.iter().zip(&a1).filter(|(x, y)| x != y).count();
    assert!(differing > c1.len() / 2);
}
