//! No heap allocation per frame in steady state, counted by a global allocator: processing,
//! and filling the published range-Doppler map. One test in this binary, so that no other
//! test's allocations are counted.

mod common;

use std::sync::atomic::Ordering;

use egoradar_dsp::{DspConfig, Processor};
use egoradar_types::config::RadarConfig;

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::ALLOCATIONS;

#[test]
fn steady_state_frames_allocate_nothing() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let points = vec![
        common::point(&radar, 4.0, 0.2, 0.0, 1.0),
        common::point(&radar, 9.0, -0.4, 0.0, 1.0),
        common::point(&radar, 12.0, 0.6, 0.0, 1.0),
    ];
    let cube = common::render(&common::scene(&radar, points, 1.0, 1));
    for cfg in [DspConfig::default(), {
        let mut c = DspConfig::default();
        c.angle.method = egoradar_dsp::AngleMethod::Fft;
        c
    }] {
        let mut p = Processor::new(&radar, &cfg).unwrap();
        // Stands in for the loaned payload the dsp service publishes the shifted map into.
        let mut published = vec![0.0f32; p.n_range() * p.n_doppler()];
        // warm-up: the thread pool starts, OS-CFAR scratch reaches its size
        for _ in 0..2 {
            p.process_samples(&cube);
            p.range_doppler_shifted_into(&mut published);
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for _ in 0..3 {
            let out = p.process_samples(&cube);
            assert!(!out.detections.is_empty());
            let _header = p.range_doppler_header(p.output().stream);
            p.range_doppler_shifted_into(&mut published);
        }
        assert!(published.iter().any(|&v| v > 0.0), "the map was written");
        let per_frame = (ALLOCATIONS.load(Ordering::Relaxed) - before) / 3;
        eprintln!("{:?}: {per_frame} allocations per frame", cfg.angle.method);
        assert_eq!(per_frame, 0);
    }
}
