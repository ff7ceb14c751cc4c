//! Arbitrary text into the TI `.cfg` parser and the RadarConfig it gives: errors, never panics.
#![no_main]

use egoradar_capture::ti_cfg::{parse_cfg, CfgOptions, Device};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(cfg) = parse_cfg(&text, "fuzz.cfg") {
        for device in [None, Some(Device::Xwr14xx), Some(Device::Xwr16xx)] {
            let options = CfgOptions {
                device,
                ..Default::default()
            };
            if let Ok(radar) = cfg.to_radar_config(&options) {
                let _ = egoradar_capture::dca1000::BinLayout::from_cfg(&cfg, cfg.device(device), &radar);
            }
        }
    }
});
