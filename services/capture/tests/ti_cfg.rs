//! The `.cfg` parser on files in the format TI's mmWave Demo Visualizer writes (SDK 1.x for
//! the xWR14xx, SDK 3.x for the xWR16xx/18xx), and every class of bad input.

use std::path::PathBuf;

use egoradar_capture::ti_cfg::{
    load_cfg, parse_cfg, write_cfg, AdcOutputFmt, CfgError, CfgOptions, Device,
};
use egoradar_types::config::{AdcFormat, RadarConfig, SPEED_OF_LIGHT};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-30)
}

#[test]
fn xwr14xx_profile_2d() {
    let (cfg, r) = load_cfg(&data("xwr14xx_profile_2d.cfg"), &CfgOptions::default()).unwrap();
    assert_eq!(cfg.platform, Some(Device::Xwr14xx));
    assert_eq!(cfg.adc.bits, 16);
    assert_eq!(cfg.adc.output_fmt, AdcOutputFmt::Complex1x);
    let buf = cfg.adcbuf.as_ref().unwrap();
    assert_eq!(buf.sub_frame_idx, None);
    assert!(buf.complex && buf.sample_swap && buf.interleaved);
    assert_eq!(cfg.ignored.len(), 16, "{:?}", cfg.ignored);
    assert!(cfg.ignored.iter().any(|c| c.command == "peakGrouping"));

    assert_eq!((r.n_tx(), r.n_rx(), r.adc_samples), (3, 4, 256));
    // chirps fire TX1, TX3, TX2: the preset's order
    assert_eq!(r.tx_order, vec![0, 2, 1]);
    let preset = RadarConfig::preset("iwr1443").unwrap();
    assert_eq!(r.tx, preset.tx);
    assert_eq!(r.rx, preset.rx);
    assert_eq!(r.azimuth_elements().len(), 8);
    assert_eq!(r.adc_format, AdcFormat::Complex);
    assert!(close(r.adc_sample_rate_hz, 5.5e6, 1e-12));
    // slope 68 MHz/us over 256 samples at 5.5 Msps
    assert!(close(r.bandwidth_hz, 68e12 * 256.0 / 5.5e6, 1e-12));
    assert!(close(r.slope_hz_per_s(), 68e12, 1e-12));
    // 77 GHz + 68 MHz/us x 7 us of ADC start time
    assert!(close(r.start_frequency_hz, 77e9 + 68e12 * 7e-6, 1e-12));
    assert!(close(r.chirp_period_s, 65e-6, 1e-12));
    assert_eq!(r.chirp_loops, 16);
    assert!(close(r.frame_rate_hz, 1e3 / 33.333, 1e-12));
    assert!(close(r.rx_gain_db, 30.0, 1e-12));
    assert!(close(r.tx_power_dbm, 12.0, 1e-12));
    assert!(close(
        r.max_range_m,
        0.9 * 5.5e6 * SPEED_OF_LIGHT / (2.0 * 68e12),
        1e-9
    ));
    assert_eq!(r.name, "ti-xwr14xx");
}

#[test]
fn xwr16xx_profile_2d_sdk3() {
    let (cfg, r) = load_cfg(&data("xwr16xx_profile_2d.cfg"), &CfgOptions::default()).unwrap();
    assert_eq!(cfg.platform, Some(Device::Xwr16xx));
    assert_eq!(cfg.adcbuf.as_ref().unwrap().sub_frame_idx, Some(-1));
    assert!(!cfg.adcbuf.as_ref().unwrap().interleaved);
    assert_eq!((r.n_tx(), r.n_rx()), (2, 4));
    assert_eq!(r.tx_order, vec![0, 1]);
    // 16xx: TX1 and TX2 2 lambda apart, an 8-element uniform azimuth array
    assert_eq!(r.tx[1].y_m - r.tx[0].y_m, 7.8e-3);
    assert_eq!(r.azimuth_elements().len(), 8);
    assert!(close(r.chirp_period_s, (429.0 + 57.14) * 1e-6, 1e-12));
    assert!(close(r.adc_sample_rate_hz, 5.209e6, 1e-12));
    assert!(close(r.frame_rate_hz, 10.0, 1e-12));
}

#[test]
fn xwr18xx_profile_3d_with_three_tx() {
    let (cfg, r) = load_cfg(&data("xwr18xx_profile_3d.cfg"), &CfgOptions::default()).unwrap();
    assert_eq!(cfg.platform, Some(Device::Xwr18xx));
    assert_eq!((r.n_tx(), r.n_rx()), (3, 4));
    assert_eq!(r.tx_order, vec![0, 2, 1]);
    assert_eq!(r.tx[1].z_m, 1.95e-3, "TX2 raised lambda/2");
    assert_eq!(r.virtual_array().len(), 12);
    assert_eq!(r.azimuth_elements().len(), 8);
    assert_eq!(r.name, "ti-xwr18xx");
}

#[test]
fn device_argument_wins_and_inference_uses_the_tx_mask() {
    let text = std::fs::read_to_string(data("xwr16xx_profile_2d.cfg")).unwrap();
    let no_platform: String = text
        .lines()
        .filter(|l| !l.contains("Platform"))
        .collect::<Vec<_>>()
        .join("\n");
    let cfg = parse_cfg(&no_platform, "x.cfg").unwrap();
    assert_eq!(cfg.device(None), Device::Xwr16xx);
    assert_eq!(cfg.device(Some(Device::Xwr14xx)), Device::Xwr14xx);
    let r = cfg
        .to_radar_config(&CfgOptions {
            device: Some(Device::Xwr14xx),
            ..Default::default()
        })
        .unwrap();
    // On a 14xx board TX2 sits between TX1 and TX3, raised.
    assert_eq!(r.tx[1].z_m, 1.95e-3);
    let three = no_platform.replace("channelCfg 15 3 0", "channelCfg 15 7 0");
    assert_eq!(
        parse_cfg(&three, "x.cfg").unwrap().device(None),
        Device::Xwr14xx
    );
}

#[test]
fn crlf_bom_trailing_comments_and_disabled_rx() {
    let text = std::fs::read_to_string(data("xwr18xx_profile_3d.cfg"))
        .unwrap()
        .replace("channelCfg 15 7 0", "channelCfg 13 7 0 % RX2 off")
        .replace('\n', "\r\n");
    let text = format!("\u{feff}{text}");
    let cfg = parse_cfg(&text, "crlf.cfg").unwrap();
    assert_eq!(cfg.rx_indices(), vec![0, 2, 3]);
    let r = cfg.to_radar_config(&CfgOptions::default()).unwrap();
    assert_eq!(r.n_rx(), 3);
    assert_eq!(r.rx[1].y_m, 3.9e-3);
}

#[test]
fn real_adc_and_12_bits() {
    let text = std::fs::read_to_string(data("xwr16xx_profile_2d.cfg"))
        .unwrap()
        .replace("adcCfg 2 1", "adcCfg 0 0")
        .replace("adcbufCfg -1 0 1 1 1", "adcbufCfg -1 1 1 1 1");
    let r = parse_cfg(&text, "real.cfg")
        .unwrap()
        .to_radar_config(&CfgOptions::default())
        .unwrap();
    assert_eq!(r.adc_format, AdcFormat::Real);
    assert_eq!(r.adc_bits, 12);
    assert!(close(r.if_bandwidth_hz(), 0.5 * 5.209e6, 1e-12));
}

#[test]
fn write_cfg_round_trips_the_preset() {
    let preset = RadarConfig::preset("iwr1443").unwrap();
    let text = write_cfg(&preset, Device::Xwr14xx).unwrap();
    let cfg = parse_cfg(&text, "gen.cfg").unwrap();
    let r = cfg
        .to_radar_config(&CfgOptions {
            max_range_m: Some(preset.max_range_m),
            mount: preset.mount,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(r.tx, preset.tx);
    assert_eq!(r.rx, preset.rx);
    assert_eq!(r.tx_order, preset.tx_order);
    assert_eq!(
        (r.adc_samples, r.chirp_loops, r.adc_bits),
        (preset.adc_samples, preset.chirp_loops, preset.adc_bits)
    );
    for (a, b) in [
        (r.start_frequency_hz, preset.start_frequency_hz),
        (r.bandwidth_hz, preset.bandwidth_hz),
        (r.adc_sample_rate_hz, preset.adc_sample_rate_hz),
        (r.chirp_period_s, preset.chirp_period_s),
        (r.frame_rate_hz, preset.frame_rate_hz),
        (r.tx_power_dbm, preset.tx_power_dbm),
        (r.rx_gain_db, preset.rx_gain_db),
    ] {
        assert!(close(a, b, 1e-9), "{a} vs {b}");
    }
}

/// Error of `text` with the line it points at.
fn refuse(text: &str) -> (String, Option<usize>) {
    let e = parse_cfg(text, "bad.cfg")
        .and_then(|c| c.to_radar_config(&CfgOptions::default()))
        .unwrap_err();
    (e.to_string(), e.line())
}

const GOOD: &str = "\
sensorStop
flushCfg
dfeDataOutputMode 1
channelCfg 15 5 0
adcCfg 2 1
adcbufCfg -1 0 1 1 1
profileCfg 0 77 429 7 57.14 0 0 70 1 256 5209 0 0 30
chirpCfg 0 0 0 0 0 0 0 1
chirpCfg 1 1 0 0 0 0 0 4
frameCfg 0 1 16 0 100 1 0
sensorStart
";

fn with(line: usize, replacement: &str) -> String {
    GOOD.lines()
        .enumerate()
        .map(|(i, l)| if i + 1 == line { replacement } else { l })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn the_base_case_parses() {
    let r = parse_cfg(GOOD, "good.cfg")
        .unwrap()
        .to_radar_config(&CfgOptions::default())
        .unwrap();
    // TX1 and TX3 on a (inferred) 14xx board: 2 lambda apart
    assert_eq!(r.n_tx(), 2);
    assert_eq!(r.tx[1].y_m, 7.8e-3);
}

#[test]
fn missing_commands_are_named() {
    for (cmd, line) in [
        ("channelCfg", 4),
        ("adcCfg", 5),
        ("profileCfg", 7),
        ("frameCfg", 10),
    ] {
        let (msg, l) = refuse(&with(line, ""));
        assert!(
            msg.contains(&format!("missing required command `{cmd}`")),
            "{msg}"
        );
        assert!(msg.starts_with("bad.cfg"), "{msg}");
        assert_eq!(l, None);
    }
    let no_chirps = with(8, "").replace("chirpCfg 1 1 0 0 0 0 0 4", "");
    assert!(refuse(&no_chirps).0.contains("`chirpCfg`"));
}

#[test]
fn unknown_commands_are_refused_with_the_known_list() {
    let (msg, line) = refuse(&with(
        7,
        "profilecfg 0 77 429 7 57.14 0 0 70 1 256 5209 0 0 30",
    ));
    assert_eq!(line, Some(7));
    assert!(
        msg.contains("bad.cfg:7: `profilecfg`: unknown command"),
        "{msg}"
    );
    assert!(msg.contains("did you mean `profileCfg`?"), "{msg}");
    assert!(
        msg.contains("channelCfg, adcCfg") && msg.contains("sensorStart"),
        "{msg}"
    );
    let (msg, line) = refuse(&with(3, "advFrameCfg 1 0 0 1 0"));
    assert_eq!(line, Some(3));
    assert!(msg.contains("advanced frames"), "{msg}");
}

#[test]
fn argument_counts_and_numbers() {
    let (msg, line) = refuse(&with(
        7,
        "profileCfg 0 77 429 7 57.14 0 0 70 1 256 5209 0 0",
    ));
    assert_eq!(line, Some(7));
    assert!(
        msg.contains("expects 14 arguments") && msg.contains("got 13"),
        "{msg}"
    );
    let (msg, line) = refuse(&with(
        7,
        "profileCfg 0 77 abc 7 57.14 0 0 70 1 256 5209 0 0 30",
    ));
    assert_eq!(line, Some(7));
    assert!(
        msg.contains("argument 3 (`idleTime`) is not a finite number: `abc`"),
        "{msg}"
    );
    let (msg, _) = refuse(&with(
        7,
        "profileCfg 0 77 NaN 7 57.14 0 0 70 1 256 5209 0 0 30",
    ));
    assert!(msg.contains("`idleTime`"), "{msg}");
    let (msg, line) = refuse(&with(8, "chirpCfg 0 0 0 0 0 0 0 1.5"));
    assert_eq!(line, Some(8));
    assert!(msg.contains("`txEnable`) is not an integer"), "{msg}");
    let (msg, _) = refuse(&with(4, "channelCfg 31 5 0"));
    assert!(
        msg.contains("rxChannelEn") && msg.contains("0..=15"),
        "{msg}"
    );
    let (msg, line) = refuse(&with(6, "adcbufCfg -1 0 1"));
    assert_eq!(line, Some(6));
    assert!(msg.contains("expects 4 arguments"), "{msg}");
    let (msg, _) = refuse(&with(10, "frameCfg 0 1 0 0 100 1 0"));
    assert!(msg.contains("numLoops must be at least 1"), "{msg}");
}

#[test]
fn contradictions_name_the_line() {
    // chirpCfg referencing a missing profile
    let (msg, line) = refuse(&with(9, "chirpCfg 1 1 2 0 0 0 0 4"));
    assert_eq!(line, Some(9));
    assert!(
        msg.contains("references profile 2, which no profileCfg defines"),
        "{msg}"
    );
    // frameCfg using chirps no chirpCfg defines
    let (msg, line) = refuse(&with(10, "frameCfg 0 2 16 0 100 1 0"));
    assert_eq!(line, Some(10));
    assert!(
        msg.contains("chirp 2 of chirps 0..=2 is not defined"),
        "{msg}"
    );
    // a TX fired by a chirp but not enabled by channelCfg
    let (msg, line) = refuse(&with(9, "chirpCfg 1 1 0 0 0 0 0 2"));
    assert_eq!(line, Some(9));
    assert!(
        msg.contains("fires TX2, not enabled by channelCfg txChannelEn = 5 (line 4)"),
        "{msg}"
    );
    // BPM: two TX in one chirp
    let text = with(4, "channelCfg 15 7 0")
        .replace("chirpCfg 1 1 0 0 0 0 0 4", "chirpCfg 1 1 0 0 0 0 0 6");
    let (msg, line) = refuse(&text);
    assert_eq!(line, Some(9));
    assert!(msg.contains("exactly one per chirp"), "{msg}");
    // the same TX twice in a loop
    let (msg, _) = refuse(&with(9, "chirpCfg 1 1 0 0 0 0 0 1"));
    assert!(msg.contains("fires TX1 again"), "{msg}");
    // overlapping chirp definitions, duplicates
    let (msg, line) = refuse(&with(9, "chirpCfg 0 1 0 0 0 0 0 4"));
    assert_eq!(line, Some(9));
    assert!(
        msg.contains("overlap chirps 0..=0 defined on line 8"),
        "{msg}"
    );
    let (msg, line) = refuse(&with(11, "adcCfg 2 1"));
    assert_eq!(line, Some(11));
    assert!(msg.contains("given twice (first on line 5)"), "{msg}");
    // adcCfg complex but adcbufCfg real
    let (msg, line) = refuse(&with(6, "adcbufCfg -1 1 1 1 1"));
    assert_eq!(line, Some(6));
    assert!(msg.contains("contradicts adcCfg"), "{msg}");
    // the ADC window running past the ramp end
    let (msg, line) = refuse(&with(
        7,
        "profileCfg 0 77 429 7 50 0 0 70 1 256 5209 0 0 30",
    ));
    assert_eq!(line, Some(7));
    assert!(msg.contains("after rampEndTime = 50 us"), "{msg}");
    // a 16xx has no TX3
    let e = parse_cfg(GOOD, "bad.cfg")
        .unwrap()
        .to_radar_config(&CfgOptions {
            device: Some(Device::Xwr16xx),
            ..Default::default()
        })
        .unwrap_err();
    assert_eq!(e.line(), Some(4));
    assert!(
        e.to_string().contains("enables TX3 but the xwr16xx has 2"),
        "{e}"
    );
    // chirp variations
    let (msg, _) = refuse(&with(8, "chirpCfg 0 0 0 1.5 0 0 0 1"));
    assert!(msg.contains("variations"), "{msg}");
}

#[test]
fn physics_refusals_name_the_radar_field_and_the_line() {
    // ADC rate too low for the requested range: the field is adc_sample_rate_hz, the line
    // is profileCfg's.
    let e = parse_cfg(GOOD, "bad.cfg")
        .unwrap()
        .to_radar_config(&CfgOptions {
            max_range_m: Some(50.0),
            ..Default::default()
        })
        .unwrap_err();
    match &e {
        CfgError::Radar {
            line,
            command,
            source,
            ..
        } => {
            assert_eq!((*line, command.as_str()), (7, "profileCfg"));
            assert!(
                source.to_string().contains("`adc_sample_rate_hz`"),
                "{source}"
            );
        }
        other => panic!("{other:?}"),
    }
    // chirps that do not fit the frame: the field is `tx`, the line frameCfg's
    let (msg, line) = refuse(&with(10, "frameCfg 0 1 255 0 10 1 0"));
    assert_eq!(line, Some(10));
    assert!(
        msg.contains("`tx`") && msg.contains("do not fit a frame"),
        "{msg}"
    );
}

#[test]
fn io_and_encoding_errors_name_the_file() {
    let e = load_cfg(&data("nope.cfg"), &CfgOptions::default()).unwrap_err();
    assert!(e.to_string().contains("nope.cfg"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bin.cfg");
    std::fs::write(&p, b"channelCfg 15 7 0\n\xff\xfe").unwrap();
    let e = load_cfg(&p, &CfgOptions::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("not UTF-8 text (first bad byte at offset 18)"),
        "{e}"
    );
}
