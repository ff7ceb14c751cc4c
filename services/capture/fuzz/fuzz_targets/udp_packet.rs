//! Arbitrary datagrams into the DCA1000 packet parser and reassembler. The first bytes pick
//! the frame size and window; the rest is split into datagrams by length prefixes.
#![no_main]

use egoradar_capture::dca1000_udp::{parse_packet, Reassembler, ReassemblerConfig, MAX_PAYLOAD};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let frame_bytes = u16::from_le_bytes([data[0], data[1]]) as usize;
    let mut cfg = ReassemblerConfig::new(frame_bytes);
    cfg.window_frames = (data[2] % 5) as usize;
    cfg.max_jump_frames = (data[3] % 70) as u64;
    if data[3] & 0x80 != 0 {
        cfg.packet_payload = Some(frame_bytes.clamp(1, MAX_PAYLOAD));
    }
    let mut r = Reassembler::new(cfg);
    let mut rest = &data[4..];
    while let Some((&len, tail)) = rest.split_first() {
        let n = (len as usize * 8).min(tail.len());
        let (d, t) = tail.split_at(n);
        let _ = parse_packet(d, MAX_PAYLOAD);
        let _ = r.push(d);
        while let Some(f) = r.pop() {
            assert_eq!(f.data.len(), r.config().frame_bytes);
            assert!(f.lost.iter().all(|g| g.start < g.end && g.end <= f.data.len()));
            r.recycle(f);
        }
        rest = t;
    }
    r.finish();
    while r.pop().is_some() {}
});
