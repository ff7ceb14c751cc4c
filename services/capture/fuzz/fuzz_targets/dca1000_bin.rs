//! Arbitrary bytes as a DCA1000 `.bin` capture of a small radar, every layout variant.
#![no_main]

use egoradar_capture::dca1000::{BinLayout, ChannelOrder, Dca1000Reader, IqOrder, TailPolicy};
use egoradar_capture::ti_cfg::Device;
use egoradar_types::config::{AdcFormat, RadarConfig};
use egoradar_types::msg::ComplexI16;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, bytes)) = data.split_first() else { return };
    let mut radar = RadarConfig::preset("iwr1443").expect("preset");
    radar.chirp_loops = 1;
    radar.adc_samples = 4 + (sel as usize % 3) * 2;
    radar.adc_format = if sel & 8 != 0 { AdcFormat::Real } else { AdcFormat::Complex };
    radar.adc_bits = [12, 14, 16][(sel as usize >> 4) % 3];
    let device = Device::ALL[(sel as usize >> 6) % 3];
    let Ok(mut layout) = BinLayout::for_device(device, &radar) else { return };
    if sel & 1 != 0 {
        layout = layout.with_channel_order(ChannelOrder::Interleaved).with_iq_order(IqOrder::QFirst);
    }
    let policy = if sel & 2 != 0 { TailPolicy::ZeroFill } else { TailPolicy::Error };
    let n = layout.cube_len();
    let mut reader = Dca1000Reader::from_reader(bytes, "fuzz.bin", layout, policy, Some(bytes.len() as u64));
    let mut cube = vec![ComplexI16::default(); n];
    while let Ok(Some(_)) = reader.read_frame(&mut cube) {}
});
