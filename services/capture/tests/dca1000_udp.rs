//! The DCA1000 UDP receiver against a sender on 127.0.0.1 that replays a simulator capture
//! in the DCA1000 layout with injected loss, duplication, reordering (within and beyond the
//! window) and truncated packets.

use std::collections::HashMap;
use std::net::UdpSocket;
use std::time::Duration;

use egoradar_capture::dca1000::BinLayout;
use egoradar_capture::dca1000_udp::{
    packetize, Dca1000UdpReceiver, PacketError, Reassembler, ReassemblerConfig, UdpReceiverConfig,
    MAX_PAYLOAD,
};
use egoradar_capture::ti_cfg::Device;
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::{ComplexI16, FLAG_LOST_SAMPLES};

const FRAMES: usize = 6;

fn capture() -> (BinLayout, Vec<Vec<ComplexI16>>, Vec<u8>) {
    let mut radar = RadarConfig::preset("iwr1443").unwrap();
    radar.chirp_loops = 4;
    radar.validate().unwrap();
    let sim = Simulator::new(radar.clone(), &SimulationConfig::warehouse(1)).unwrap();
    let layout = BinLayout::for_device(Device::Xwr14xx, &radar).unwrap();
    let mut stream = Vec::new();
    let mut cubes = Vec::new();
    let mut buf = Vec::new();
    for k in 0..FRAMES {
        let mut c = vec![ComplexI16::default(); radar.samples_per_frame()];
        sim.render_frame(k, &mut c).unwrap();
        layout.encode(&c, &mut buf).unwrap();
        stream.extend_from_slice(&buf);
        cubes.push(c);
    }
    (layout, cubes, stream)
}

/// What the sender does, packet index (0-based, seq = index + 1) by packet index.
struct Plan {
    datagrams: Vec<Vec<u8>>,
    /// Byte ranges of the stream that never arrive (or arrive too late).
    lost: Vec<std::ops::Range<usize>>,
    malformed: u64,
    duplicates: u64,
    packets_lost: u64,
    late: u64,
}

fn plan(stream: &[u8]) -> Plan {
    let packets = packetize(stream, MAX_PAYLOAD);
    let n = packets.len();
    assert!(n > 190, "{n}");
    let range = |i: usize| i * MAX_PAYLOAD..((i + 1) * MAX_PAYLOAD).min(stream.len());
    let dropped = [5usize, 40, 41, 150];
    let truncated = 80usize; // payload cut to 100 bytes
    let late = 120usize; // sent after everything: its frame is long gone
    let mut order: Vec<usize> = (0..n).collect();
    order.swap(20, 23); // reordered within a frame
    order.swap(33, 36); // packet 33 spans frames 0 and 1
                        // packet 3 (frame 0) arrives after packet 50 (frame 1): still inside the window
    order.retain(|&i| i != 3);
    let at = order.iter().position(|&i| i == 50).unwrap();
    order.insert(at + 1, 3);
    let mut datagrams = Vec::new();
    for &i in &order {
        if dropped.contains(&i) || i == late {
            continue;
        }
        if i == truncated {
            datagrams.push(packets[i][..10 + 100].to_vec());
            continue;
        }
        datagrams.push(packets[i].clone());
        if i == 10 || i == 100 {
            datagrams.push(packets[i].clone()); // duplicates
        }
        if i == 60 {
            datagrams.push(packets[i][..6].to_vec()); // header cut short
            datagrams.push(packets[i][..10].to_vec()); // no payload
        }
    }
    datagrams.push(packets[late].clone());
    let mut lost: Vec<_> = dropped.iter().map(|&i| range(i)).collect();
    lost.push(range(truncated).start + 100..range(truncated).end);
    lost.push(range(late));
    lost.sort_by_key(|r| r.start);
    Plan {
        datagrams,
        lost,
        malformed: 2,
        duplicates: 2,
        packets_lost: dropped.len() as u64,
        late: 1,
    }
}

/// The cube each frame should decode to, computed from the stream with the lost bytes
/// zeroed, and the number of samples touched, counted with a marker stream (every sample
/// non-zero) pushed through the same zeroing: independent of `BinLayout::lost_samples`.
fn expected(
    layout: &BinLayout,
    stream: &[u8],
    lost: &[std::ops::Range<usize>],
) -> Vec<(Vec<ComplexI16>, u32)> {
    let mut zeroed = stream.to_vec();
    let mut marker_frame = Vec::new();
    layout
        .encode(
            &vec![ComplexI16::new(1, 1); layout.cube_len()],
            &mut marker_frame,
        )
        .unwrap();
    let mut marker: Vec<u8> = marker_frame.repeat(FRAMES);
    for r in lost {
        zeroed[r.clone()].fill(0);
        marker[r.clone()].fill(0);
    }
    let fb = layout.frame_bytes();
    (0..FRAMES)
        .map(|k| {
            let mut cube = vec![ComplexI16::default(); layout.cube_len()];
            layout
                .decode(&zeroed[k * fb..(k + 1) * fb], &mut cube)
                .unwrap();
            let mut m = vec![ComplexI16::default(); layout.cube_len()];
            layout
                .decode(&marker[k * fb..(k + 1) * fb], &mut m)
                .unwrap();
            let lost = m.iter().filter(|v| v.re == 0 || v.im == 0).count() as u32;
            (cube, lost)
        })
        .collect()
}

#[test]
fn loopback_replay_with_loss_duplicates_reordering_and_truncation() {
    let (layout, cubes, stream) = capture();
    let plan = plan(&stream);
    let want = expected(&layout, &stream, &plan.lost);

    let mut cfg = UdpReceiverConfig::new(layout.frame_bytes());
    cfg.idle_timeout = Duration::from_millis(400);
    let mut rx = Dca1000UdpReceiver::bind("127.0.0.1:0", cfg).unwrap();
    let addr = rx.local_addr().unwrap();
    let datagrams = plan.datagrams.clone();
    let sender = std::thread::spawn(move || {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        for (i, d) in datagrams.iter().enumerate() {
            s.send_to(d, addr).unwrap();
            if i % 16 == 15 {
                std::thread::sleep(Duration::from_micros(500)); // stay inside the socket buffer
            }
        }
    });

    let mut got = HashMap::new();
    while let Some(frame) = rx.next_frame().unwrap() {
        let mut cube = vec![ComplexI16::default(); layout.cube_len()];
        let lost = frame.decode(&layout, &mut cube).unwrap();
        got.insert(frame.index, (cube, lost, frame.flags()));
        rx.recycle(frame);
    }
    sender.join().unwrap();

    assert_eq!(
        got.len(),
        FRAMES,
        "frames {:?}",
        got.keys().collect::<Vec<_>>()
    );
    let mut lossy = 0;
    for k in 0..FRAMES {
        let (cube, lost, flags) = &got[&(k as u64)];
        let (want_cube, want_lost) = &want[k];
        assert_eq!(lost, want_lost, "frame {k} lost samples");
        assert_eq!(cube, want_cube, "frame {k} content");
        if *want_lost == 0 {
            assert_eq!(cube, &cubes[k], "complete frame {k} is the original");
            assert_eq!(*flags, 0);
        } else {
            assert_eq!(*flags, FLAG_LOST_SAMPLES);
            lossy += 1;
        }
    }
    assert!(lossy >= 3, "the plan loses bytes in several frames");
    assert!(
        want.iter().any(|w| w.1 == 0),
        "and leaves some frames whole"
    );

    let st = rx.stats();
    assert_eq!(st.malformed, plan.malformed, "{st:?}");
    assert_eq!(st.duplicates, plan.duplicates, "{st:?}");
    assert_eq!(st.packets_lost, plan.packets_lost, "{st:?}");
    assert_eq!(st.late, plan.late, "{st:?}");
    assert_eq!(
        st.bytes_lost,
        plan.lost.iter().map(|r| r.len() as u64).sum::<u64>(),
        "{st:?}"
    );
    assert_eq!(st.frames_missing, 0);
    assert!(st.reordered >= 3, "{st:?}");
    // With the stream over, the receiver idles.
    assert!(rx.next_frame().unwrap().is_none());
}

#[test]
fn fixed_packet_size_rejects_truncated_payloads() {
    let stream: Vec<u8> = (0..4000u32).map(|i| (i * 7) as u8).collect();
    let mut cfg = ReassemblerConfig::new(2000);
    cfg.packet_payload = Some(500);
    let mut r = Reassembler::new(cfg);
    let mut d = packetize(&stream, 500);
    d[2].truncate(10 + 499);
    for (i, p) in d.iter().enumerate() {
        let res = r.push(p);
        if i == 2 {
            assert!(matches!(
                res,
                Err(PacketError::WrongSize {
                    len: 499,
                    expected: 500,
                    ..
                })
            ));
        } else {
            res.unwrap();
        }
    }
    r.finish();
    let f0 = r.pop().unwrap();
    assert_eq!(f0.lost, vec![1000..1500]);
    assert!(r.pop().unwrap().is_complete());
    assert_eq!(r.stats().malformed, 1);
    assert_eq!(r.stats().packets_lost, 1);
}

#[test]
fn wholly_missing_frames_are_counted_not_emitted_and_jumps_are_refused() {
    let stream = vec![7u8; 10_000];
    let mut r = Reassembler::new(ReassemblerConfig::new(1000));
    let d = packetize(&stream, 250);
    // frames 0, 1 and then 5: frames 2..=4 never arrive
    for p in d[..8].iter().chain(&d[20..24]) {
        r.push(p).unwrap();
    }
    // a corrupt byte count far ahead
    let mut bad = d[24].clone();
    bad[4..10].copy_from_slice(&(1u64 << 40).to_le_bytes()[..6]);
    assert!(matches!(r.push(&bad), Err(PacketError::Jump { .. })));
    r.finish();
    let idx: Vec<u64> = std::iter::from_fn(|| r.pop()).map(|f| f.index).collect();
    assert_eq!(idx, vec![0, 1, 5]);
    let st = r.stats();
    assert_eq!(
        (st.frames_complete, st.frames_missing, st.malformed),
        (3, 3, 1)
    );
    assert_eq!(st.packets_lost, 12);
}

/// The board is the first sender: datagrams from anyone else on the port are dropped and
/// counted. A board re-armed mid-run (byte count back at 0) sends only late packets: they keep
/// nothing alive, and the stream ends on the idle timeout instead of waiting for ever.
#[test]
fn a_second_sender_is_ignored_and_a_restarted_stream_ends_on_the_idle_timeout() {
    let frame_bytes = 4096;
    let mut cfg = UdpReceiverConfig::new(frame_bytes);
    cfg.idle_timeout = Duration::from_millis(300);
    let mut rx = Dca1000UdpReceiver::bind("127.0.0.1:0", cfg).unwrap();
    let addr = rx.local_addr().unwrap();
    let stream: Vec<u8> = (0..3 * frame_bytes).map(|i| (i % 251) as u8).collect();
    let board = UdpSocket::bind("127.0.0.1:0").unwrap();
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    for d in packetize(&stream, 1024) {
        board.send_to(&d, addr).unwrap();
    }
    // The stranger's data would overwrite frame 1 if it were taken.
    for d in packetize(&vec![0xEE; frame_bytes], 1024) {
        stranger.send_to(&d, addr).unwrap();
    }
    let mut frames = Vec::new();
    let sender = std::thread::spawn(move || {
        // Re-armed: frame 0's bytes again, for ten times the idle timeout.
        let replay = packetize(&stream[..frame_bytes], 1024);
        let until = std::time::Instant::now() + Duration::from_secs(3);
        while std::time::Instant::now() < until {
            for d in &replay {
                let _ = board.send_to(d, addr);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    });
    let started = std::time::Instant::now();
    while let Some(f) = rx.next_frame().unwrap() {
        assert!(
            !f.data.iter().all(|&b| b == 0xEE),
            "a stranger's datagrams were taken"
        );
        frames.push(f.index);
    }
    // Ended on the idle timeout, while the re-armed board was still sending.
    assert!(
        started.elapsed() < Duration::from_millis(2000),
        "{:?}",
        started.elapsed()
    );
    let stats = rx.stats();
    sender.join().unwrap();
    assert_eq!(frames, vec![0, 1, 2]);
    assert_eq!(rx.foreign_datagrams(), 4);
    // Its packets repeat old sequence numbers and byte counts: duplicates or late, never new.
    assert!(stats.late + stats.duplicates > 0);
}
