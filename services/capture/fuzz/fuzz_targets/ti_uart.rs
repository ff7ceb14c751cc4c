//! The TI demo's UART TLV stream decoder on arbitrary bytes in arbitrary chunking. Half the
//! inputs are raw bytes; the other half build valid packets with the library's encoder from
//! the input and then damage them as the input says (flipped bytes, cut ranges, inserted
//! junk), so the fuzzer reaches the deep checks of well-formed headers without a corpus.
#![no_main]

use egoradar_capture::ti_uart::{
    encode_frame, to_detection, Bins, Decoder, DecoderConfig, EncodeHeader, Poll, TiFrame, TiPoint,
    SDK_VERSION_3_5,
};
use egoradar_types::config::Mount;
use libfuzzer_sys::fuzz_target;

const NO_MOUNT: Mount = Mount {
    x_m: 0.0,
    y_m: 0.0,
    height_m: 0.0,
    yaw_rad: 0.0,
};

fn f32_from(b: &[u8]) -> f32 {
    let mut a = [0u8; 4];
    a[..b.len().min(4)].copy_from_slice(&b[..b.len().min(4)]);
    f32::from_le_bytes(a)
}

/// Valid packets made from `data`, then damaged by it.
fn built(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut rest = data;
    let mut frame_number = 1u32;
    while let Some((&n, tail)) = rest.split_first() {
        let n = (n % 12) as usize;
        let take = (n * 4).min(tail.len());
        let (pts, tail) = tail.split_at(take);
        let points: Vec<TiPoint> = (0..n)
            .map(|i| {
                let b = pts.get(i * 4..).unwrap_or(&[]);
                TiPoint {
                    x: f32_from(b),
                    y: 1.0 + i as f32,
                    z: 0.0,
                    velocity: -0.5,
                    snr_db: 12.3,
                    noise_db: 45.6,
                }
            })
            .collect();
        let extra = [(2u32, tail.get(..(n * 3).min(tail.len())).unwrap_or(&[]))];
        encode_frame(
            &EncodeHeader {
                version: SDK_VERSION_3_5,
                frame_number,
                ..Default::default()
            },
            &points,
            n % 3 != 0,
            if n % 2 == 0 { &extra[..] } else { &[] },
            &mut out,
        );
        frame_number += 1;
        rest = tail;
        // Damage: a byte flipped at a position the input picks, or a range cut out.
        if let Some((&op, t)) = rest.split_first() {
            let at = (usize::from(op) * 7) % out.len().max(1);
            match op % 4 {
                0 => out[at] ^= 1 << (op % 8),
                1 => {
                    let end = (at + usize::from(op % 24)).min(out.len());
                    out.drain(at..end);
                }
                2 => out.splice(at..at, t.iter().take(9).copied()).for_each(drop),
                _ => {}
            }
            rest = t;
        }
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, data)) = data.split_first() else {
        return;
    };
    let stream = if mode & 1 == 0 {
        data.to_vec()
    } else {
        built(data)
    };
    let max = 1024 + usize::from(mode >> 1) * 97;
    let mut d = Decoder::new(DecoderConfig {
        max_packet_bytes: max,
        ..DecoderConfig::default()
    });
    let mut f = TiFrame::default();
    let bins = Bins {
        range_bin_m: 0.04,
        velocity_bin_mps: 0.1,
    };
    let (mut frames, mut refused) = (0u64, 0u64);
    let mut rest = &stream[..];
    let mut i = 0usize;
    while !rest.is_empty() {
        let chunk = 1 + (usize::from(mode) * 31 + i * 17) % 300;
        i += 1;
        let n = d.push(&rest[..chunk.min(rest.len())]);
        rest = &rest[n..];
        assert!(d.buffered() <= max);
        loop {
            match d.poll(&mut f) {
                Poll::Frame => {
                    frames += 1;
                    assert!(f.points.len() as u64 <= u64::from(f.header.num_detected_obj));
                    assert!(f.header.total_packet_len as usize <= max);
                    for p in &f.points {
                        let det = to_detection(p, &NO_MOUNT, &bins);
                        // Finite points: a range (infinite only past f32's range), an angle.
                        assert!(det.range_m >= 0.0, "{det:?}");
                        assert!(det.azimuth_rad.abs() <= std::f32::consts::FRAC_PI_2 + 1e-6);
                        assert!(det.elevation_rad.abs() <= std::f32::consts::FRAC_PI_2 + 1e-6);
                    }
                }
                Poll::Rejected(_) => refused += 1,
                Poll::NeedMore => break,
            }
        }
    }
    refused += u64::from(d.finish().is_some());
    let s = d.stats();
    assert_eq!(s.frames, frames);
    assert_eq!(s.corrupt + s.unsupported + s.truncated, refused);
    assert_eq!(s.bytes, stream.len() as u64);
});
