//! A simulated run exported as a TI capture reads back, with the `.cfg` and `radar.toml`
//! it comes with, as the same radar and the same int16 cubes; radars no TI board can be are
//! refused naming why.

use egoradar_capture::dca1000::{open_capture, CaptureOptions};
use egoradar_capture::dca1000_export::{
    cfg_for, exact_tum_line, export_simulation, on_board, ExportError, ExportOptions, BIN_FILE,
    CFG_FILE, GROUND_TRUTH_FILE, RADAR_FILE,
};
use egoradar_capture::ti_cfg::{radar_differences, CfgOptions, Device};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::frames::{parse_tum, TumPose};
use egoradar_types::msg::ComplexI16;

fn small_iwr1443() -> RadarConfig {
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    r.chirp_loops = 8;
    r.name = "iwr1443-8-loops".into();
    r.validate().unwrap();
    r
}

fn sim(radar: RadarConfig, frames: usize) -> Simulator {
    let mut cfg = SimulationConfig::warehouse(1);
    cfg.max_frames = Some(frames);
    cfg.seed = 3;
    Simulator::new(radar, &cfg).unwrap()
}

#[test]
fn an_exported_run_reads_back_as_the_same_radar_and_the_same_cubes() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = sim(small_iwr1443(), 4);
    let mut calls = Vec::new();
    let report = export_simulation(
        &sim,
        tmp.path(),
        &ExportOptions::default(),
        &mut |done, total| calls.push((done, total)),
    )
    .unwrap();
    assert_eq!(report.device, Device::Xwr14xx, "the first board that fits");
    assert_eq!(report.frames, 4);
    assert_eq!(calls, vec![(1, 4), (2, 4), (3, 4), (4, 4)]);
    // xWR14xx: four stored channels of 256 complex int16 per chirp, 3 TX x 8 loops.
    assert_eq!(report.frame_bytes, 24 * 4 * 256 * 4);
    for f in [BIN_FILE, CFG_FILE, RADAR_FILE, GROUND_TRUTH_FILE] {
        assert!(tmp.path().join(f).is_file(), "{f}");
    }

    // The reader's radar, from the .cfg with radar.toml's values, is the simulated one.
    let rf_text = std::fs::read_to_string(tmp.path().join(RADAR_FILE)).unwrap();
    let rf = RadarConfig::from_toml(&rf_text).unwrap();
    let mut cap = open_capture(
        &tmp.path().join(BIN_FILE),
        &tmp.path().join(CFG_FILE),
        &CaptureOptions {
            cfg: CfgOptions::from_radar(&rf),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        radar_differences(&cap.radar, sim.radar()),
        Vec::<String>::new()
    );
    assert_eq!(cap.radar.id(), sim.radar().id());
    let mut got = vec![ComplexI16::default(); sim.radar().samples_per_frame()];
    let mut want = got.clone();
    for k in 0..4 {
        let f = cap.reader.read_frame(&mut got).unwrap().unwrap();
        assert_eq!(f.index, k as u64);
        sim.render_frame(k, &mut want).unwrap();
        assert!(
            got == want,
            "frame {k}: the int16 samples of the simulation"
        );
    }
    assert!(cap.reader.read_frame(&mut got).unwrap().is_none());

    // Without radar.toml the .cfg still gives the waveform, not the mount or the range.
    let plain = open_capture(
        &tmp.path().join(BIN_FILE),
        &tmp.path().join(CFG_FILE),
        &CaptureOptions::default(),
    )
    .unwrap();
    let diff = radar_differences(&plain.radar, sim.radar()).join("\n");
    assert!(
        diff.contains("name") && diff.contains("max_range_m"),
        "{diff}"
    );
    assert!(diff.contains("mount.height_m"), "{diff}");
    assert!(!diff.contains("start_frequency_hz") && !diff.contains("chirp_period_s"));

    // The ground truth reads back as the simulator's numbers.
    let gt =
        parse_tum(&std::fs::read_to_string(tmp.path().join(GROUND_TRUTH_FILE)).unwrap()).unwrap();
    let truth = sim.ground_truth_tum();
    assert_eq!(gt.len(), truth.len());
    for (a, b) in gt.iter().zip(&truth) {
        assert_eq!((a.stamp_ns, a.x, a.y, a.z), (b.stamp_ns, b.x, b.y, b.z));
        assert!((a.yaw - b.yaw).abs() < 1e-15, "{} vs {}", a.yaw, b.yaw);
    }
}

#[test]
fn exact_tum_lines_round_trip_awkward_numbers() {
    let p = TumPose {
        stamp_ns: 12_000_000_007,
        x: 0.1 + 0.2,
        y: -1e-7,
        z: 123456.789e-3,
        yaw: -3.0,
    };
    let line = exact_tum_line(&p);
    assert!(!line.contains('e'), "no exponent form: {line}");
    let back = parse_tum(&line).unwrap()[0];
    assert_eq!(
        (back.stamp_ns, back.x, back.y, back.z),
        (p.stamp_ns, p.x, p.y, p.z)
    );
    assert!((back.yaw - p.yaw).abs() < 1e-15);
}

#[test]
fn a_two_tx_radar_fits_the_14xx_on_tx1_and_tx3_or_the_16xx_when_asked() {
    let mut r = small_iwr1443();
    r.tx = vec![
        Device::Xwr16xx.tx_position(0).unwrap(),
        Device::Xwr16xx.tx_position(1).unwrap(),
    ];
    r.tx_order = vec![0, 1];
    r.validate().unwrap();
    let s = sim(r, 1);
    // The xWR16xx's TX1 and TX2 sit where the xWR14xx's TX1 and TX3 do.
    let (device, text, _) = cfg_for(&s, &ExportOptions::default()).unwrap();
    assert_eq!(device, Device::Xwr14xx);
    assert!(text.contains("channelCfg 15 5 0"), "{text}");
    let (device, text, layout) = cfg_for(
        &s,
        &ExportOptions {
            device: Some(Device::Xwr16xx),
            lanes: None,
        },
    )
    .unwrap();
    assert_eq!(device, Device::Xwr16xx);
    assert!(
        text.contains("% Platform:xWR16xx") && text.contains("channelCfg 15 3 0"),
        "{text}"
    );
    assert_eq!((layout.slots, layout.lanes), (4, 2));
}

#[test]
fn a_radar_off_the_boards_is_refused_naming_the_antenna() {
    // The wheelchair radar: RX at 1.9 mm and TX 4 x 1.9 mm apart, a 12-element row no TI
    // BOOST board has (RX at 1.95 mm; TX1/TX3 7.8 mm apart with TX2 raised, or two TX).
    let wheelchair = RadarConfig::preset("wheelchair-79g").unwrap();
    let s = sim_pillars(wheelchair);
    let e = cfg_for(&s, &ExportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("wheelchair-79g") && e.contains("rx[1]"), "{e}");
    for d in ["xwr14xx", "xwr16xx", "xwr18xx"] {
        assert!(e.contains(d), "{d} tried: {e}");
    }
    // Asking for a board does not make it fit.
    let e = cfg_for(
        &s,
        &ExportOptions {
            device: Some(Device::Xwr18xx),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(matches!(e, ExportError::Cfg(_)), "{e}");
}

fn sim_pillars(radar: RadarConfig) -> Simulator {
    let mut cfg = SimulationConfig::pillars(1.0);
    cfg.max_frames = Some(1);
    Simulator::new(radar, &cfg).unwrap()
}

#[test]
fn a_waveform_the_cfg_cannot_carry_exactly_is_refused_naming_the_field() {
    // A chirp period that is not a whole number of 10 ns steps survives write_cfg's 9
    // decimals of microseconds but an ADC rate of 1/3 MHz does not survive its ksps.
    let mut r = small_iwr1443();
    r.adc_sample_rate_hz = 5e6 / 3.0;
    r.bandwidth_hz = 37.5e12 * 256.0 / r.adc_sample_rate_hz;
    r.max_range_m = 6.0;
    r.chirp_period_s = 170e-6;
    r.validate().unwrap();
    let s = sim(r, 1);
    let e = cfg_for(&s, &ExportOptions::default()).unwrap_err();
    let ExportError::NotExact { differences, .. } = &e else {
        panic!("expected NotExact, got {e}");
    };
    assert!(
        differences.iter().any(|d| d.contains("adc_sample_rate_hz")),
        "{differences:?}"
    );
}

#[test]
fn the_wheelchair_radar_on_a_ti_board_keeps_its_waveform_and_exports_exactly() {
    let wheelchair = RadarConfig::preset("wheelchair-79g").unwrap();
    let r = on_board(&wheelchair, Device::Xwr18xx).unwrap();
    assert_eq!(r.name, "wheelchair-79g-on-xwr18xx");
    assert_eq!(r.tx_order, vec![0, 2, 1], "azimuth TX1, TX3 first");
    assert_eq!(r.azimuth_elements().len(), 8);
    let diff = radar_differences(&r, &wheelchair).join("\n");
    for field in [
        "start_frequency_hz",
        "bandwidth_hz",
        "chirp_period_s",
        "frame_rate_hz",
        "mount",
    ] {
        assert!(!diff.contains(field), "{field} unchanged: {diff}");
    }
    // Its 79 GHz waveform is a TI .cfg exactly.
    let s = sim_pillars(r);
    let (device, text, _) = cfg_for(&s, &ExportOptions::default()).unwrap();
    assert_eq!(
        device,
        Device::Xwr14xx,
        "the 14xx and 18xx share the layout"
    );
    assert!(text.contains("profileCfg 0 77.20078125 "), "{text}");
    // The 16xx has two TX.
    let e = on_board(&wheelchair, Device::Xwr16xx)
        .unwrap_err()
        .to_string();
    assert!(e.contains("3 TX") && e.contains("xwr16xx"), "{e}");
}
