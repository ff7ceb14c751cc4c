//! The published range-Doppler map: what the dsp service writes into the `range_doppler`
//! topic's payload (`Processor::range_doppler_header` and `range_doppler_shifted_into`, the
//! same calls the service makes). A scatterer rendered by the simulator at a known range and
//! range rate is the map's strongest cell, at the range bin the FMCW relations give and at the
//! fftshifted Doppler column of its velocity: approaching left of zero, receding right of it.

mod common;

use common::{mid_frame_s, one_target, render};
use egoradar_capture::signal::{expected_doppler_bin, expected_range_bin};
use egoradar_dsp::tdm::shifted_index;
use egoradar_dsp::{DspConfig, Processor};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::RangeDopplerHeader;

/// The message the dsp service publishes for one frame.
fn published(p: &Processor) -> (RangeDopplerHeader, Vec<f32>) {
    let h = p.range_doppler_header(p.output().stream);
    let mut map = vec![f32::NAN; h.n_range as usize * h.n_doppler as usize];
    p.range_doppler_shifted_into(&mut map);
    (h, map)
}

/// Where the strongest cell of the published map is: (range bin, Doppler column).
fn check(radar: &RadarConfig, range_m: f64, v_r: f64, az_deg: f64, seed: u64) -> (usize, usize) {
    let cube = render(&one_target(radar, range_m, v_r, az_deg, seed));
    let mut p = Processor::new(radar, &DspConfig::default()).unwrap();
    p.process_samples(&cube);
    assert!(p.output().is_valid(), "{:?}", p.output().input);
    let (h, map) = published(&p);

    // The header describes the map and the radar.
    let (nr, nd) = (h.n_range as usize, h.n_doppler as usize);
    assert_eq!(nr, p.n_range());
    assert_eq!(nd, radar.chirp_loops);
    assert_eq!(h.n_channels as usize, radar.n_tx() * radar.n_rx());
    assert!((h.range_bin_m as f64 - p.range_bin_m()).abs() < 1e-6);
    let v_bin = radar.velocity_resolution_mps();
    assert!((h.doppler_bin_mps as f64 - v_bin).abs() < 1e-6 * v_bin);
    let zero = nd / 2;
    assert!((h.doppler_first_mps as f64 + zero as f64 * v_bin).abs() < 1e-5);
    assert_eq!(map.len(), nr * nd);
    assert!(map.iter().all(|v| v.is_finite() && *v >= 0.0));

    // The published map is the processor's map with each row fftshifted, nothing else.
    let internal = &p.output().range_doppler;
    for r in 0..nr {
        for d in 0..nd {
            assert_eq!(
                map[r * nd + shifted_index(d, nd)],
                internal[r * nd + d],
                "range bin {r}, FFT index {d}"
            );
        }
    }

    // Expected cell: range at the middle of the frame's chirps, Doppler column = signed bin
    // + ⌊n_doppler / 2⌋.
    let k = expected_range_bin(radar, range_m + v_r * mid_frame_s(radar), v_r);
    let j = expected_doppler_bin(radar, v_r) + zero as f64;
    let (i, &peak) = map
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    let (r, c) = (i / nd, i % nd);
    let v_c = h.doppler_first_mps as f64 + c as f64 * h.doppler_bin_mps as f64;
    eprintln!(
        "{}: {range_m} m, {v_r} m/s -> expected range bin {k:.2}, Doppler column {j:.2} \
         (zero at {zero} of {nd}); peak at range bin {r}, column {c} ({v_c:.3} m/s)",
        radar.name
    );
    assert!(
        (r as f64 - k).abs() <= 1.0,
        "range bin {r}, expected {k:.2}"
    );
    assert!(
        (c as f64 - j).abs() <= 1.0,
        "Doppler column {c}, expected {j:.2}"
    );
    assert!(
        (v_c - v_r).abs() <= h.doppler_bin_mps as f64,
        "the header puts column {c} at {v_c} m/s, the scatterer moves at {v_r} m/s"
    );
    // The opposite velocity at the same range is the noise floor's: a reversed axis fails.
    let mirror = 2 * zero as isize - c as isize;
    if mirror != c as isize && (0..nd as isize).contains(&mirror) {
        let m = map[r * nd + mirror as usize];
        assert!(
            m < 1e-3 * peak,
            "mirror column {mirror}: {m} vs peak {peak}"
        );
    }
    // A target, not noise: 30 dB over the map's median.
    let mut sorted = map.clone();
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(peak > 1e3 * median, "peak {peak}, median {median}");
    (r, c)
}

#[test]
fn a_scatterer_at_5m_closing_at_1mps_appears_in_its_range_bin_left_of_zero_doppler() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let (_, c) = check(&radar, 5.0, -1.0, 15.0, 3);
    assert!(
        c < radar.chirp_loops / 2,
        "approaching is left of zero Doppler"
    );
}

#[test]
fn a_scatterer_at_8m_receding_at_1_2mps_appears_in_its_range_bin_right_of_zero_doppler() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let (_, c) = check(&radar, 8.0, 1.2, -20.0, 4);
    assert!(
        c > radar.chirp_loops / 2,
        "receding is right of zero Doppler"
    );
}

#[test]
fn a_static_scatterer_is_in_the_zero_doppler_column() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let (_, c) = check(&radar, 3.0, 0.0, 0.0, 5);
    assert_eq!(c, radar.chirp_loops / 2);
}

#[test]
fn an_odd_number_of_loops_centres_zero_doppler_too() {
    // 31 loops: signed bins -15 ..= 15, zero at column 15.
    let mut radar = RadarConfig::preset("wheelchair-79g").unwrap();
    radar.chirp_loops = 31;
    radar.validate().unwrap();
    let (_, c) = check(&radar, 6.0, -1.5, 10.0, 6);
    assert!(c < 15);
    let (_, c) = check(&radar, 6.0, 1.5, 10.0, 7);
    assert!(c > 15);
}
