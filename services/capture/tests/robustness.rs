//! Bad input never panics: arbitrary and mutated `.cfg` text, arbitrary datagrams and byte
//! streams. (The same properties as the `cargo fuzz` targets in `fuzz/`, run by `cargo test`.)

use egoradar_capture::dca1000::{BinLayout, ChannelOrder, Dca1000Reader, IqOrder, TailPolicy};
use egoradar_capture::dca1000_udp::{
    encode_packet, parse_packet, Reassembler, ReassemblerConfig, MAX_PAYLOAD,
};
use egoradar_capture::ti_cfg::{parse_cfg, CfgOptions, Device};
use egoradar_types::config::{AdcFormat, RadarConfig};
use egoradar_types::msg::ComplexI16;
use proptest::prelude::*;

const BASE: &str = include_str!("data/xwr18xx_profile_3d.cfg");

fn cfg_never_panics(text: &str) {
    if let Ok(cfg) = parse_cfg(text, "p.cfg") {
        for device in [None, Some(Device::Xwr16xx)] {
            let o = CfgOptions {
                device,
                ..Default::default()
            };
            if let Ok(r) = cfg.to_radar_config(&o) {
                r.validate().expect("what to_radar_config returns is valid");
                let _ = BinLayout::from_cfg(&cfg, cfg.device(device), &r);
            }
        }
    }
}

fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        Just("1e308".to_string()),
        Just("-0".to_string()),
        Just("4294967296".to_string()),
        Just("%".to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        "[a-zA-Z0-9.]{0,6}",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text(text in ".{0,400}") {
        cfg_never_panics(&text);
    }

    #[test]
    fn arbitrary_bytes_as_text(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        cfg_never_panics(&String::from_utf8_lossy(&bytes));
    }

    /// TI's file with one token replaced, a line dropped or duplicated.
    #[test]
    fn mutated_ti_file(line in 0usize..60, tok in 0usize..20, new in token(), op in 0u8..3) {
        let mut lines: Vec<String> = BASE.lines().map(str::to_string).collect();
        let l = line % lines.len();
        match op {
            0 => {
                let mut toks: Vec<String> = lines[l].split_whitespace().map(str::to_string).collect();
                if !toks.is_empty() {
                    let t = tok % toks.len();
                    toks[t] = new;
                }
                lines[l] = toks.join(" ");
            }
            1 => { lines.remove(l); }
            _ => { let d = lines[l].clone(); lines.insert(l, d); }
        }
        cfg_never_panics(&lines.join("\n"));
    }

    #[test]
    fn arbitrary_datagrams(
        frame_bytes in 0usize..5000,
        window in 0usize..4,
        fixed in any::<bool>(),
        datagrams in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..64), 0..40),
        headers in proptest::collection::vec((any::<u32>(), 0u64..20_000, 1usize..MAX_PAYLOAD + 20), 0..40),
    ) {
        let mut cfg = ReassemblerConfig::new(frame_bytes);
        cfg.window_frames = window;
        if fixed { cfg.packet_payload = Some(100); }
        let mut r = Reassembler::new(cfg);
        let fb = r.config().frame_bytes;
        let check = |r: &mut Reassembler| {
            while let Some(f) = r.pop() {
                assert_eq!(f.data.len(), fb);
                assert!(f.lost.iter().all(|g| g.start < g.end && g.end <= fb));
                assert!(f.lost.windows(2).all(|w| w[0].end < w[1].start));
                r.recycle(f);
            }
        };
        for d in &datagrams {
            let _ = parse_packet(d, MAX_PAYLOAD);
            let _ = r.push(d);
            check(&mut r);
        }
        // well-formed headers with arbitrary seq / byte count / length
        let mut buf = Vec::new();
        for &(seq, bc, len) in &headers {
            buf.clear();
            encode_packet(seq, bc, &vec![0xA5; len], &mut buf);
            let _ = r.push(&buf);
            check(&mut r);
        }
        r.finish();
        check(&mut r);
    }

    #[test]
    fn arbitrary_bin_bytes(sel in any::<u8>(), bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
        let mut radar = RadarConfig::preset("iwr1443").unwrap();
        radar.chirp_loops = 1;
        radar.adc_samples = 4 + (sel as usize % 3) * 2;
        radar.adc_format = if sel & 8 != 0 { AdcFormat::Real } else { AdcFormat::Complex };
        radar.adc_bits = [12, 14, 16][(sel as usize >> 4) % 3];
        let device = Device::ALL[(sel as usize >> 6) % 3];
        let mut layout = BinLayout::for_device(device, &radar).unwrap();
        if sel & 1 != 0 {
            layout = layout.with_channel_order(ChannelOrder::Interleaved).with_iq_order(IqOrder::QFirst);
        }
        let fb = layout.frame_bytes();
        let policy = if sel & 2 != 0 { TailPolicy::ZeroFill } else { TailPolicy::Error };
        let n = layout.cube_len();
        let mut reader = Dca1000Reader::from_reader(&bytes[..], "p.bin", layout, policy, Some(bytes.len() as u64));
        let mut cube = vec![ComplexI16::default(); n];
        let mut frames = 0;
        loop {
            match reader.read_frame(&mut cube) {
                Ok(Some(_)) => frames += 1,
                Ok(None) => break,
                Err(e) => {
                    assert!(e.to_string().contains("p.bin"), "{e}");
                    break;
                }
            }
        }
        let whole = bytes.len() / fb;
        let tail = usize::from(bytes.len() % fb != 0 && policy == TailPolicy::ZeroFill);
        prop_assert_eq!(frames, whole + tail);
        // a wrong-size cube buffer is an error, not a panic
        prop_assert!(reader.read_frame(&mut cube[..n - 1]).is_err());
    }
}
