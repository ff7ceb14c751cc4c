//! The decoder against TI's documented layout. The test generator writes packets the way the
//! demo's firmware does: `repr(C)` copies of the SDK's structs (`MmwDemo_output_message_header`,
//! `MmwDemo_output_message_tl`, `DPIF_PointCloudCartesian`, `DPIF_PointCloudSideInfo`) sent
//! byte for byte (the R4F and C674x are little-endian, as is this machine), then padding to
//! `MMWDEMO_OUTPUT_MSG_SEGMENT_LEN`. It shares no code with the library's encoder, which is
//! checked against it.

use super::*;
use proptest::prelude::*;

/// The radar at the origin of `base_link`, looking forward.
const NO_MOUNT: Mount = Mount {
    x_m: 0.0,
    y_m: 0.0,
    height_m: 0.0,
    yaw_rad: 0.0,
};

/// `MmwDemo_output_message_header` (mmw demo, SDK 3.x `mmw_output.h`).
#[repr(C)]
#[derive(Clone, Copy)]
struct MmwDemoOutputMessageHeader {
    magic_word: [u16; 4],
    version: u32,
    total_packet_len: u32,
    platform: u32,
    frame_number: u32,
    time_cpu_cycles: u32,
    num_detected_obj: u32,
    num_tlvs: u32,
    sub_frame_number: u32,
}

/// `MmwDemo_output_message_tl`.
#[repr(C)]
#[derive(Clone, Copy)]
struct MmwDemoOutputMessageTl {
    tlv_type: u32,
    length: u32,
}

/// `DPIF_PointCloudCartesian` (`dpif_pointcloud.h`).
#[repr(C)]
#[derive(Clone, Copy)]
struct DpifPointCloudCartesian {
    x: f32,
    y: f32,
    z: f32,
    velocity: f32,
}

/// `DPIF_PointCloudSideInfo`: snr and noise in 0.1 dB.
#[repr(C)]
#[derive(Clone, Copy)]
struct DpifPointCloudSideInfo {
    snr: i16,
    noise: i16,
}

/// The bytes of a `repr(C)` value as `UART_writePolling` sends them.
fn raw<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: the structs above are `repr(C)`, `Copy`, made of integers and floats with no
    // padding (their sizes are checked below), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// One TLV of the test generator: a type and its payload bytes.
struct Tlv(u32, Vec<u8>);

fn points_tlv(points: &[DpifPointCloudCartesian]) -> Tlv {
    Tlv(1, points.iter().flat_map(|p| raw(p).to_vec()).collect())
}

fn side_tlv(side: &[DpifPointCloudSideInfo]) -> Tlv {
    Tlv(7, side.iter().flat_map(|p| raw(p).to_vec()).collect())
}

/// A packet as the demo's `MmwDemo_transmitProcessedOutput` sends it.
fn packet(frame_number: u32, num_detected_obj: u32, tlvs: &[Tlv]) -> Vec<u8> {
    let body: usize = tlvs.iter().map(|t| 8 + t.1.len()).sum();
    let mut total = std::mem::size_of::<MmwDemoOutputMessageHeader>() + body;
    if !total.is_multiple_of(32) {
        total += 32 - total % 32;
    }
    let header = MmwDemoOutputMessageHeader {
        magic_word: [0x0102, 0x0304, 0x0506, 0x0708],
        version: 0x0305_0004,
        total_packet_len: total as u32,
        platform: 0xA1843,
        frame_number,
        time_cpu_cycles: frame_number.wrapping_mul(20_000_000),
        num_detected_obj,
        num_tlvs: tlvs.len() as u32,
        sub_frame_number: 0,
    };
    let mut out = raw(&header).to_vec();
    for t in tlvs {
        let tl = MmwDemoOutputMessageTl {
            tlv_type: t.0,
            length: t.1.len() as u32,
        };
        out.extend_from_slice(raw(&tl));
        out.extend_from_slice(&t.1);
    }
    out.resize(total, 0);
    out
}

fn cart(x: f32, y: f32, z: f32, velocity: f32) -> DpifPointCloudCartesian {
    DpifPointCloudCartesian { x, y, z, velocity }
}

/// Frame `k` of a test stream: `k % 5 + 1` points, with side info.
fn test_frame(k: u32) -> Vec<u8> {
    let n = k % 5 + 1;
    let pts: Vec<_> = (0..n)
        .map(|i| cart(i as f32 - 1.0, 2.0 + k as f32, 0.1 * i as f32, -0.25))
        .collect();
    let side: Vec<_> = (0..n)
        .map(|i| DpifPointCloudSideInfo {
            snr: 150 + i as i16,
            noise: 600 - k as i16,
        })
        .collect();
    packet(k + 1, n, &[points_tlv(&pts), side_tlv(&side)])
}

/// Everything the decoder makes of `stream` fed in `chunks` (cycled), with a final flush.
fn decode(stream: &[u8], chunks: &[usize]) -> (Vec<TiFrame>, Vec<DecodeError>, DecoderStats) {
    let mut d = Decoder::new(DecoderConfig::default());
    let (mut frames, mut errors) = (Vec::new(), Vec::new());
    let mut f = TiFrame::default();
    let mut rest = stream;
    let mut i = 0;
    let mut drain = |d: &mut Decoder, frames: &mut Vec<TiFrame>, errors: &mut Vec<_>| loop {
        match d.poll(&mut f) {
            Poll::Frame => frames.push(f.clone()),
            Poll::Rejected(e) => errors.push(e),
            Poll::NeedMore => break,
        }
    };
    while !rest.is_empty() {
        let n = chunks[i % chunks.len()].clamp(1, rest.len());
        i += 1;
        let mut chunk = &rest[..n];
        while !chunk.is_empty() {
            let took = d.push(chunk);
            assert!(d.buffered() <= d.config().max_packet_bytes);
            chunk = &chunk[took..];
            drain(&mut d, &mut frames, &mut errors);
        }
        rest = &rest[n..];
    }
    drain(&mut d, &mut frames, &mut errors);
    errors.extend(d.finish());
    (frames, errors, *d.stats())
}

#[test]
fn the_generator_follows_the_documented_struct_sizes() {
    use std::mem::size_of;
    assert_eq!(size_of::<MmwDemoOutputMessageHeader>(), HEADER_BYTES);
    assert_eq!(size_of::<MmwDemoOutputMessageTl>(), TLV_HEADER_BYTES);
    assert_eq!(size_of::<DpifPointCloudCartesian>(), POINT_BYTES);
    assert_eq!(size_of::<DpifPointCloudSideInfo>(), SIDE_INFO_BYTES);
    let p = test_frame(3);
    assert_eq!(&p[..8], &MAGIC);
    assert_eq!(p.len() % SEGMENT_BYTES, 0);
    // 40 + (8 + 4·16) + (8 + 4·4) = 136, padded to 160.
    assert_eq!(p.len(), 160);
    assert_eq!(u32::from_le_bytes(p[12..16].try_into().unwrap()), 160);
}

#[test]
fn one_frame_gives_its_header_points_and_side_info() {
    let (frames, errors, stats) = decode(&test_frame(3), &[4096]);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(frames.len(), 1);
    let f = &frames[0];
    assert_eq!(f.header.frame_number, 4);
    assert_eq!(f.header.version, 0x0305_0004);
    assert_eq!(f.header.platform, 0xA1843);
    assert_eq!(f.header.num_detected_obj, 4);
    assert_eq!(f.header.num_tlvs, 2);
    assert_eq!(f.header.total_packet_len, 160);
    assert_eq!(f.header.time_cpu_cycles, 80_000_000);
    assert!(f.side_info && !f.gap_before);
    assert_eq!(f.points.len(), 4);
    let p = f.points[2];
    assert_eq!((p.x, p.y, p.z, p.velocity), (1.0, 5.0, 0.2, -0.25));
    assert!((p.snr_db - 15.2).abs() < 1e-5, "{}", p.snr_db);
    assert!((p.noise_db - 59.7).abs() < 1e-4, "{}", p.noise_db);
    assert_eq!((stats.frames, stats.points, stats.resyncs), (1, 4, 0));
    assert_eq!(stats.bytes, 160);
}

#[test]
fn the_library_encoder_writes_what_the_firmware_structs_write() {
    let pts = [cart(0.5, 3.0, -0.1, 0.75), cart(-2.0, 7.5, 0.0, -1.5)];
    let side = [
        DpifPointCloudSideInfo {
            snr: 123,
            noise: -45,
        },
        DpifPointCloudSideInfo {
            snr: 301,
            noise: 512,
        },
    ];
    let stats = vec![9u8; 24];
    let expected = packet(
        17,
        2,
        &[
            points_tlv(&pts),
            side_tlv(&side),
            Tlv(TLV_STATS, stats.clone()),
        ],
    );
    let points: Vec<TiPoint> = pts
        .iter()
        .zip(&side)
        .map(|(p, s)| TiPoint {
            x: p.x,
            y: p.y,
            z: p.z,
            velocity: p.velocity,
            snr_db: f32::from(s.snr) / 10.0,
            noise_db: f32::from(s.noise) / 10.0,
        })
        .collect();
    let mut out = Vec::new();
    encode_frame(
        &EncodeHeader {
            version: SDK_VERSION_3_5,
            platform: PLATFORM_XWR18XX,
            frame_number: 17,
            time_cpu_cycles: 17u32.wrapping_mul(20_000_000),
            sub_frame_number: 0,
        },
        &points,
        true,
        &[(TLV_STATS, &stats)],
        &mut out,
    );
    assert_eq!(out, expected);
    // And back.
    let (frames, errors, _) = decode(&out, &[7]);
    assert!(errors.is_empty());
    assert_eq!(frames[0].points.len(), 2);
    assert_eq!(frames[0].skipped_tlvs, 1);
    for (a, b) in frames[0].points.iter().zip(&points) {
        assert_eq!((a.x, a.y, a.z, a.velocity), (b.x, b.y, b.z, b.velocity));
        assert!((a.snr_db - b.snr_db).abs() < 1e-5 && (a.noise_db - b.noise_db).abs() < 1e-5);
    }
}

fn stream_of(frames: std::ops::Range<u32>) -> Vec<u8> {
    frames.flat_map(test_frame).collect()
}

#[test]
fn frames_split_across_reads_of_every_size_come_out_whole_and_in_order() {
    let stream = stream_of(0..6);
    let (reference, _, _) = decode(&stream, &[stream.len()]);
    assert_eq!(reference.len(), 6);
    for size in (1..=67).chain([159, 160, 161, 320, 999]) {
        let (frames, errors, stats) = decode(&stream, &[size]);
        assert!(errors.is_empty(), "chunks of {size}: {errors:?}");
        assert_eq!(frames, reference, "chunks of {size}");
        assert_eq!((stats.resyncs, stats.skipped_bytes), (0, 0), "{size}");
    }
    // Uneven chunkings: a header split inside the magic word, a TLV header, a float.
    let (frames, errors, _) = decode(&stream, &[3, 1, 38, 2, 9, 100, 5]);
    assert!(errors.is_empty());
    assert_eq!(frames, reference);
    let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
    assert_eq!(numbers, [1, 2, 3, 4, 5, 6]);
}

fn set_u32(p: &mut [u8], at: usize, v: u32) {
    p[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn a_corrupt_packet_length_is_refused_at_once_and_costs_only_its_frame() {
    for bad_total in [0u32, 39, 1 << 30, 160 + 4096, 161, 128] {
        let mut stream = test_frame(0);
        let mut second = test_frame(1);
        set_u32(&mut second, 12, bad_total);
        stream.extend_from_slice(&second);
        stream.extend_from_slice(&test_frame(2));
        // Fed in one go, and byte by byte: the refusal never waits for the claimed length.
        for chunks in [&[usize::MAX][..], &[1]] {
            let (frames, errors, stats) = decode(&stream, chunks);
            let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
            assert_eq!(numbers, [1, 3], "totalPacketLen {bad_total}: {errors:?}");
            assert_eq!(errors.len(), 1, "{bad_total}: {errors:?}");
            assert!(
                matches!(
                    errors[0],
                    DecodeError::PacketLength { frame: 2, .. }
                        | DecodeError::Padding { frame: 2, .. }
                        | DecodeError::TlvOverrun { frame: 2, .. }
                ),
                "{bad_total}: {:?}",
                errors[0]
            );
            assert_eq!(stats.corrupt, 1);
            assert_eq!(stats.resyncs, 1);
            assert_eq!(stats.skipped_bytes, second.len() as u64);
            assert!(!frames[0].gap_before && frames[1].gap_before);
        }
    }
}

#[test]
fn a_corrupt_tlv_length_or_point_count_is_refused() {
    // TLV 0's length past the packet; the point TLV's length not numDetectedObj · 16; the
    // side info's not numDetectedObj · 4; numDetectedObj with no points TLV; numTLVs too big.
    type Corrupt = fn(&mut Vec<u8>);
    let cases: [(&str, Corrupt); 5] = [
        ("tlv length", |p| set_u32(p, 44, 1 << 31)),
        ("points length", |p| {
            set_u32(p, 28, 3);
        }),
        ("side info length", |p| {
            let side_len_at = 40 + 8 + 4 * 16 + 4;
            set_u32(p, side_len_at, 12);
            // Keep the chain tiling the packet: the four bytes become padding.
        }),
        ("missing points", |p| {
            set_u32(p, 40, 99);
        }),
        ("tlv count", |p| set_u32(p, 32, 1000)),
    ];
    for (what, corrupt) in cases {
        let mut bad = test_frame(3);
        corrupt(&mut bad);
        let mut stream = test_frame(0);
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&test_frame(5));
        let (frames, errors, stats) = decode(&stream, &[13]);
        let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
        assert_eq!(numbers, [1, 6], "{what}: {errors:?}");
        assert_eq!(errors.len(), 1, "{what}: {errors:?}");
        assert_eq!(stats.corrupt, 1, "{what}");
        assert!(frames[1].gap_before, "{what}");
    }
}

#[test]
fn a_lost_magic_word_skips_to_the_next_one() {
    let frames_in: Vec<Vec<u8>> = (0..4).map(test_frame).collect();
    let mut stream = Vec::new();
    // Junk before the first frame (a board that was already streaming when the port opened).
    stream.extend_from_slice(&frames_in[3][57..]);
    stream.extend_from_slice(&frames_in[0]);
    let mut broken = frames_in[1].clone();
    broken[5] ^= 0x40; // the magic word of frame 2
    stream.extend_from_slice(&broken);
    stream.extend_from_slice(&frames_in[2]);
    let (frames, errors, stats) = decode(&stream, &[64]);
    assert!(errors.is_empty(), "{errors:?}");
    let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
    assert_eq!(numbers, [1, 3]);
    assert_eq!(stats.resyncs, 2);
    assert_eq!(
        stats.skipped_bytes,
        (frames_in[3].len() - 57 + broken.len()) as u64
    );
    assert!(frames[0].gap_before && frames[1].gap_before);
}

#[test]
fn bytes_lost_inside_a_packet_cost_that_frame_only() {
    // Frame 2 (four points, 136 bytes and 24 of padding) loses 20 bytes: of its padding (its
    // length then reaches 20 bytes into frame 3, whose magic word lies inside it), or of its
    // points (the side-info TLV header is then read from the wrong place).
    for (what, lost) in [("padding", 140..160), ("points", 60..80)] {
        let mut stream = test_frame(0);
        let mut second = test_frame(3);
        second.drain(lost);
        stream.extend_from_slice(&second);
        stream.extend_from_slice(&test_frame(6));
        stream.extend_from_slice(&test_frame(7));
        let (frames, errors, stats) = decode(&stream, &[1, 50]);
        let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
        assert_eq!(numbers, [1, 7, 8], "{what}: {errors:?}");
        assert_eq!(errors.len(), 1, "{what}: {errors:?}");
        if what == "padding" {
            assert!(
                matches!(errors[0], DecodeError::EmbeddedMagic { frame: 4, at: 140 }),
                "{errors:?}"
            );
        }
        assert_eq!(stats.corrupt, 1);
        assert_eq!(stats.skipped_bytes, second.len() as u64, "{what}");
        assert!(frames[1].gap_before && !frames[2].gap_before);
    }
}

#[test]
fn unknown_tlv_types_are_skipped_by_their_length() {
    let pts = [cart(1.0, 2.0, 0.0, 0.5), cart(-1.0, 4.0, 0.5, 0.0)];
    let side = [
        DpifPointCloudSideInfo { snr: 10, noise: 20 },
        DpifPointCloudSideInfo { snr: 30, noise: 40 },
    ];
    let range_profile: Vec<u8> = (0..512u32).map(|i| (i * 7) as u8).collect();
    let p = packet(
        9,
        2,
        &[
            Tlv(TLV_RANGE_PROFILE, range_profile),
            points_tlv(&pts),
            Tlv(1000, vec![0xAB; 13]),
            side_tlv(&side),
            Tlv(TLV_STATS, vec![1; 24]),
            Tlv(0, Vec::new()),
        ],
    );
    let (frames, errors, stats) = decode(&p, &[31]);
    assert!(errors.is_empty(), "{errors:?}");
    let f = &frames[0];
    assert_eq!(f.skipped_tlvs, 4);
    assert_eq!(stats.skipped_tlvs, 4);
    assert_eq!(f.points.len(), 2);
    assert_eq!(
        (f.points[1].x, f.points[1].y, f.points[1].z),
        (-1.0, 4.0, 0.5)
    );
    assert!((f.points[1].snr_db - 3.0).abs() < 1e-6 && (f.points[1].noise_db - 4.0).abs() < 1e-6);
}

#[test]
fn frames_without_side_info_or_points_and_with_non_finite_points() {
    let pts = [cart(1.0, 2.0, 0.0, 0.5), cart(f32::NAN, 4.0, 0.0, 0.0)];
    let mut stream = packet(1, 2, &[points_tlv(&pts)]);
    stream.extend(packet(2, 0, &[Tlv(TLV_STATS, vec![0; 24])]));
    stream.extend(packet(3, 0, &[]));
    let (frames, errors, stats) = decode(&stream, &[10]);
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(frames.len(), 3);
    assert!(!frames[0].side_info);
    assert_eq!(frames[0].points.len(), 1);
    assert_eq!(frames[0].non_finite_points, 1);
    assert!(frames[0].points[0].snr_db.is_nan());
    assert!(frames[1].points.is_empty() && frames[2].points.is_empty());
    assert_eq!(stats.non_finite_points, 1);
    let d = to_detection(&frames[0].points[0], &NO_MOUNT, &test_bins());
    assert!(d.snr_db.is_nan() && d.power_db.is_nan());
}

#[test]
fn an_older_sdk_is_refused_by_version_and_a_cut_stream_by_its_end() {
    let mut old = test_frame(0);
    set_u32(&mut old, 8, 0x0201_0004);
    let mut stream = old.clone();
    stream.extend(test_frame(1));
    stream.extend_from_slice(&test_frame(2)[..100]);
    let (frames, errors, stats) = decode(&stream, &[50]);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].header.frame_number, 2);
    assert!(frames[0].gap_before);
    assert!(
        matches!(
            errors[..],
            [
                DecodeError::UnsupportedVersion {
                    frame: 1,
                    version: 0x0201_0004
                },
                DecodeError::Truncated { bytes: 100 }
            ]
        ),
        "{errors:?}"
    );
    assert_eq!(
        (stats.unsupported, stats.truncated, stats.resyncs),
        (1, 1, 0)
    );
}

#[test]
fn endless_junk_is_held_in_bounded_memory() {
    let mut d = Decoder::new(DecoderConfig {
        max_packet_bytes: 4096,
        ..DecoderConfig::default()
    });
    let junk: Vec<u8> = (0..100_000u32).map(|i| (i * 31 % 251) as u8).collect();
    let mut f = TiFrame::default();
    for _ in 0..50 {
        let mut rest = &junk[..];
        while !rest.is_empty() {
            let n = d.push(rest);
            rest = &rest[n..];
            assert!(d.buffered() <= 4096);
            while d.poll(&mut f) != Poll::NeedMore {}
        }
    }
    assert_eq!(d.stats().frames, 0);
    assert_eq!(d.stats().resyncs, 1);
    assert!(d.stats().skipped_bytes >= 5_000_000 - 8);
    // A magic word followed by a header claiming a huge packet in a small decoder.
    let mut big = test_frame(0);
    set_u32(&mut big, 12, 1 << 20);
    d.push(&big);
    assert!(matches!(
        d.poll(&mut f),
        Poll::Rejected(DecodeError::PacketLength { .. })
    ));
}

#[test]
fn a_full_buffer_always_resolves() {
    // A packet exactly as long as the buffer whose second TLV header would start 4 bytes
    // before its end: refused, not waited for.
    let max = 1024;
    let mut d = Decoder::new(DecoderConfig {
        max_packet_bytes: max,
        max_padding_bytes: max,
    });
    let mut p = packet(1, 0, &[Tlv(TLV_RANGE_PROFILE, vec![0; max - 40 - 8 - 4])]);
    set_u32(&mut p, 32, 2);
    assert_eq!(p.len(), max);
    assert_eq!(d.push(&p), max);
    let mut f = TiFrame::default();
    assert!(matches!(
        d.poll(&mut f),
        Poll::Rejected(DecodeError::TlvOverrun { index: 1, .. })
    ));
    // And a valid packet filling the buffer exactly decodes.
    let mut d = Decoder::new(DecoderConfig {
        max_packet_bytes: max,
        ..DecoderConfig::default()
    });
    let p = packet(2, 0, &[Tlv(TLV_RANGE_PROFILE, vec![0; max - 48])]);
    assert_eq!(d.push(&p), max);
    assert_eq!(d.poll(&mut f), Poll::Frame);
    assert_eq!(d.push(&p), max);
    assert_eq!(d.poll(&mut f), Poll::Frame);
}

fn test_bins() -> Bins {
    Bins {
        range_bin_m: 0.05,
        velocity_bin_mps: 0.1,
    }
}

#[test]
fn a_point_at_5_m_and_20_degrees_right_is_at_minus_20_degrees_in_the_radar_frame() {
    // TI's demo: azimuth positive to the right, x = R sin(az), y = R cos(az).
    let (r, az) = (5.0f32, 20f32.to_radians());
    let pts = [cart(r * az.sin(), r * az.cos(), 0.0, -0.3)];
    let side = [DpifPointCloudSideInfo {
        snr: 200,
        noise: 450,
    }];
    let (frames, _, _) = decode(&packet(1, 1, &[points_tlv(&pts), side_tlv(&side)]), &[64]);
    let p = frames[0].points[0];
    assert!((p.x - 5.0 * 20f32.to_radians().sin()).abs() < 1e-6);
    assert!((p.y - 5.0 * 20f32.to_radians().cos()).abs() < 1e-6);
    // REP 103 radar frame: x along boresight, y left: the point is right, so y < 0.
    let d = to_detection(&p, &NO_MOUNT, &test_bins());
    assert!((d.range_m - 5.0).abs() < 1e-5);
    assert!(
        (d.azimuth_rad + 20f32.to_radians()).abs() < 1e-6,
        "{}",
        d.azimuth_rad
    );
    assert!((d.x_m - 5.0 * 20f32.to_radians().cos()).abs() < 1e-5);
    assert!((d.y_m + 5.0 * 20f32.to_radians().sin()).abs() < 1e-5);
    assert_eq!(d.z_m, 0.0);
    assert_eq!(d.radial_velocity_mps, -0.3);
    assert!((d.snr_db - 20.0).abs() < 1e-5 && (d.power_db - 65.0).abs() < 1e-4);
    assert!((d.range_bin - 100.0).abs() < 1e-3 && (d.doppler_bin + 3.0).abs() < 1e-4);
    // Mounted 0.3 m forward, 0.1 m left, 0.7 m up, turned 90° left: boresight is +y of
    // base_link, and "right of boresight" is +x.
    let mount = Mount {
        x_m: 0.3,
        y_m: 0.1,
        height_m: 0.7,
        yaw_rad: std::f64::consts::FRAC_PI_2,
    };
    let m = to_detection(&p, &mount, &test_bins());
    assert!(
        (m.x_m - (0.3 + 5.0 * 20f32.to_radians().sin())).abs() < 1e-5,
        "{}",
        m.x_m
    );
    assert!(
        (m.y_m - (0.1 + 5.0 * 20f32.to_radians().cos())).abs() < 1e-5,
        "{}",
        m.y_m
    );
    assert!((m.z_m - 0.7).abs() < 1e-6);
    assert_eq!(
        m.azimuth_rad, d.azimuth_rad,
        "azimuth stays in the radar frame"
    );
    // And back to TI's point.
    let back = from_detection(&m, &mount);
    assert!((back.x - p.x).abs() < 1e-5 && (back.y - p.y).abs() < 1e-5);
    assert!(back.z.abs() < 1e-6 && back.velocity == p.velocity);
    assert!((back.snr_db - 20.0).abs() < 1e-4 && (back.noise_db - 45.0).abs() < 1e-3);
}

#[test]
fn an_elevated_point_gets_the_dsp_s_direction_cosine_angles() {
    let p = TiPoint {
        x: 0.0,
        y: 3.0,
        z: 4.0,
        ..TiPoint::default()
    };
    let d = to_detection(&p, &NO_MOUNT, &test_bins());
    assert!((d.range_m - 5.0).abs() < 1e-6);
    assert!((d.elevation_rad - (0.8f32).asin()).abs() < 1e-6);
    assert_eq!(d.azimuth_rad, 0.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any bytes, any chunking: no panic, bounded buffer, and every error counted.
    #[test]
    fn arbitrary_bytes_never_panic(
        data in proptest::collection::vec(any::<u8>(), 0..3000),
        chunks in proptest::collection::vec(1usize..300, 1..8),
        with_magic in any::<bool>(),
    ) {
        let mut data = data;
        if with_magic {
            // Magic words make the decoder read the headers that follow them.
            for at in (0..data.len().saturating_sub(48)).step_by(97) {
                data[at..at + 8].copy_from_slice(&MAGIC);
            }
        }
        let (frames, errors, stats) = decode(&data, &chunks);
        prop_assert_eq!(stats.frames, frames.len() as u64);
        prop_assert_eq!(
            errors.len() as u64,
            stats.corrupt + stats.unsupported + stats.truncated
        );
    }

    /// Valid frames between runs of junk that hold no magic word: every frame comes out.
    #[test]
    fn frames_between_junk_all_come_out(
        junk in proptest::collection::vec(
            proptest::collection::vec(0u8..0x02, 0..80), 1..6),
        chunks in proptest::collection::vec(1usize..200, 1..5),
    ) {
        let mut stream = Vec::new();
        let mut expected = Vec::new();
        for (k, j) in junk.iter().enumerate() {
            stream.extend_from_slice(j);
            stream.extend(test_frame(k as u32));
            expected.push(k as u32 + 1);
        }
        let (frames, errors, stats) = decode(&stream, &chunks);
        prop_assert!(errors.is_empty(), "{:?}", errors);
        let numbers: Vec<u32> = frames.iter().map(|f| f.header.frame_number).collect();
        prop_assert_eq!(numbers, expected);
        let junk_bytes: usize = junk.iter().map(Vec::len).sum();
        prop_assert_eq!(stats.skipped_bytes, junk_bytes as u64);
    }
}
