//! Bad input gets a flagged output and a health counter, never a panic.

use egoradar_dsp::{DspConfig, Processor};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::{
    ComplexI16, StreamHeader, FLAG_INVALID, FLAG_LOST_SAMPLES, FLAG_NON_FINITE, FLAG_SATURATED,
    SAMPLE_FORMAT_REAL,
};
use num_complex::Complex32;

fn processor() -> Processor {
    let mut radar = RadarConfig::preset("wheelchair-79g").unwrap();
    radar.chirp_loops = 16; // small and quick (the Doppler CFAR window is 13 cells)
    Processor::new(&radar, &DspConfig::default()).unwrap()
}

fn noise(n: usize) -> Vec<ComplexI16> {
    // deterministic small noise: a linear congruential sequence
    let mut s = 12345u32;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            let re = ((s >> 16) % 64) as i16 - 32;
            s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
            let im = ((s >> 16) % 64) as i16 - 32;
            ComplexI16::new(re, im)
        })
        .collect()
}

#[test]
fn a_good_frame_is_not_flagged() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let out = p.process_samples(&noise(n));
    assert!(out.is_valid());
    assert_eq!(out.stream.flags, 0);
    assert!(out.range_azimuth.iter().all(|v| v.is_finite()));
}

#[test]
fn shape_mismatches_are_flagged_and_counted() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let good = noise(n);
    let h = p.cube_header(StreamHeader::default());
    let cases = [
        {
            let mut h = h;
            h.n_loops += 1;
            h
        },
        {
            let mut h = h;
            h.n_rx = 0;
            h
        },
        {
            let mut h = h;
            h.sample_format = SAMPLE_FORMAT_REAL;
            h
        },
        {
            let mut h = h;
            h.config_id ^= 1;
            h
        },
    ];
    for (i, h) in cases.iter().enumerate() {
        let out = p.process(h, &good);
        assert!(!out.is_valid(), "case {i}");
        assert!(out.input.shape_mismatch);
        assert!(out.detections.is_empty() && out.keypoints.is_empty());
        assert!(out.range_azimuth.iter().all(|&v| v == 0.0));
    }
    // truncated and oversized payloads
    assert!(!p.process(&h, &good[..n - 1]).is_valid());
    let mut long = good.clone();
    long.push(ComplexI16::default());
    assert!(!p.process(&h, &long).is_valid());
    assert!(!p.process(&h, &[] as &[ComplexI16]).is_valid());
    assert_eq!(p.health().shape_mismatch_frames, 7);
    assert_eq!(p.health().invalid_frames, 7);
    // and it still works afterwards
    assert!(p.process(&h, &good).is_valid());
}

#[test]
fn an_all_zero_frame_is_invalid() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let out = p.process_samples(&vec![ComplexI16::default(); n]);
    assert!(out.input.all_zero && !out.is_valid());
    assert!(out.descriptor.iter().all(|&v| v == 0.0));
    assert_eq!(p.health().all_zero_frames, 1);
}

#[test]
fn saturated_samples_are_flagged_and_too_many_invalidate() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let mut cube = noise(n);
    cube[10] = ComplexI16::new(i16::MAX, 0);
    let out = p.process_samples(&cube);
    assert!(out.stream.flags & FLAG_SATURATED != 0);
    assert!(out.is_valid(), "one clipped sample is tolerated");
    assert_eq!(out.input.saturated_samples, 1);
    for s in cube.iter_mut().step_by(10) {
        *s = ComplexI16::new(i16::MIN, i16::MAX);
    }
    let out = p.process_samples(&cube);
    assert!(out.stream.flags & FLAG_SATURATED != 0 && !out.is_valid());
    assert_eq!(p.health().saturated_frames, 2);
}

#[test]
fn non_finite_samples_are_zeroed_and_flagged() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let mut cube: Vec<Complex32> = noise(n)
        .iter()
        .map(|s| Complex32::new(s.re as f32, s.im as f32))
        .collect();
    cube[3] = Complex32::new(f32::NAN, 0.0);
    let out = p.process_samples(&cube);
    assert!(out.stream.flags & FLAG_NON_FINITE != 0);
    assert!(out.is_valid());
    assert!(out
        .range_azimuth
        .iter()
        .chain(&out.range_doppler)
        .all(|v| v.is_finite()));
    assert!(out
        .detections
        .iter()
        .all(|d| d.range_m.is_finite() && d.x_m.is_finite()));
    for s in cube.iter_mut().step_by(7) {
        *s = Complex32::new(f32::INFINITY, f32::NEG_INFINITY);
    }
    let out = p.process_samples(&cube);
    assert!(!out.is_valid());
    let all_nan = vec![Complex32::new(f32::NAN, f32::NAN); n];
    let out = p.process_samples(&all_nan);
    assert!(!out.is_valid() && out.input.all_zero);
    assert_eq!(p.health().non_finite_frames, 3);
}

#[test]
fn lost_samples_are_passed_on() {
    let mut p = processor();
    let n = p.radar().samples_per_frame();
    let mut h = p.cube_header(StreamHeader::default());
    h.lost_samples = 100;
    let out = p.process(&h, &noise(n));
    assert!(out.stream.flags & FLAG_LOST_SAMPLES != 0 && out.stream.flags & FLAG_INVALID == 0);
    assert_eq!(p.health().lost_sample_frames, 1);
}

#[test]
fn configurations_that_cannot_work_are_refused_by_field() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let refused = |f: fn(&mut DspConfig)| -> String {
        let mut c = DspConfig::default();
        f(&mut c);
        match Processor::new(&radar, &c) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("accepted"),
        }
    };
    assert!(refused(|c| c.range.fft_size = Some(100)).contains("range.fft_size"));
    assert!(refused(|c| c.angle.smoothing_subarrays = 9).contains("smoothing_subarrays"));
    assert!(refused(|c| c.angle.diagonal_loading = -1.0).contains("diagonal_loading"));
    assert!(refused(|c| c.keypoints.cfar.pfa = 0.0).contains("keypoints.cfar"));
    assert!(refused(|c| c.peaks.cfar.train = [0, 0]).contains("peaks.cfar"));
    assert!(refused(|c| c.angle.grid.bins = 1).contains("angle.grid"));
    assert!(refused(|c| c.descriptor.size = 0).contains("descriptor.size"));
    // unknown fields are refused by serde
    let err = toml::from_str::<DspConfig>("[angle]\nmethd = \"capon\"\n").unwrap_err();
    assert!(err.to_string().contains("methd"));
    // defaults parse from an empty table and round-trip
    let d: DspConfig = toml::from_str("").unwrap();
    assert_eq!(d, DspConfig::default());
    let text = toml::to_string(&d).unwrap();
    assert_eq!(toml::from_str::<DspConfig>(&text).unwrap(), d);
}
