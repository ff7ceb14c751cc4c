//! The transport contract, over real iceoryx2 shared memory: lossless delivery in order,
//! counted misses under live overflow, a stopped subscriber never blocking the producer,
//! and the latched configuration reaching a late joiner.

use egoradar_node::{Domain, Pacing, TopicPublisher, TopicSubscriber};
use egoradar_types::msg::{ComplexI16, CubeHeader};
use egoradar_types::topics::{Cube, RadarConfigTopic};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

fn domain(tag: &str) -> Domain {
    Domain::new(&format!("egt{}_{tag}_", std::process::id())).unwrap()
}

const N: usize = 4096;

fn fill(k: u64, out: &mut [ComplexI16]) {
    for (i, s) in out.iter_mut().enumerate() {
        *s = ComplexI16::new((i as i64 + k as i64) as i16, -(k as i16));
    }
}

#[test]
fn lossless_delivers_every_cube_in_order_through_a_waitset() {
    let d = domain("lossless");
    let pacing = Pacing::Lossless {
        deadline: Duration::from_secs(5),
    };
    let node = d.node("sub").unwrap();
    let sub = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    let d2 = d.clone();
    let producer = std::thread::spawn(move || {
        let node = d2.node("pub").unwrap();
        let mut publisher = TopicPublisher::<Cube>::new(&node, "r0", pacing, N).unwrap();
        for k in 0..200u64 {
            publisher
                .publish_with(k * 100, N, |h: &mut CubeHeader, out| {
                    h.n_samples = N as u32;
                    fill(k, out);
                    Ok(())
                })
                .unwrap();
        }
        publisher.end_of_stream(200 * 100).unwrap();
        publisher.dropped()
    });
    let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
    let _guard = waitset.attach_notification(sub.listener()).unwrap();
    let mut seen = Vec::new();
    let start = Instant::now();
    while !sub.finished() && start.elapsed() < Duration::from_secs(30) {
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(500),
            )
            .unwrap();
        sub.drain(|h, elems| {
            if !h.stream.is_end_of_stream() {
                let k = h.stream.seq;
                let mut expect = vec![ComplexI16::default(); N];
                fill(k, &mut expect);
                assert_eq!(elems, &expect[..], "cube {k} arrived intact");
                seen.push(k);
            }
            Ok(())
        })
        .unwrap();
    }
    assert_eq!(producer.join().unwrap(), 0, "nothing dropped");
    assert_eq!(seen, (0..200).collect::<Vec<_>>());
    assert_eq!(sub.missed(), 0);
}

#[test]
fn live_overflow_never_waits_and_the_subscriber_counts_what_it_missed() {
    let d = domain("live");
    let node = d.node("both").unwrap();
    let sub = TopicSubscriber::<Cube>::new(&node, "r0", Pacing::Live).unwrap();
    let mut publisher = TopicPublisher::<Cube>::new(&node, "r0", Pacing::Live, N).unwrap();
    let start = Instant::now();
    for k in 0..50u64 {
        publisher
            .publish_with(k, N, |_, out| {
                fill(k, out);
                Ok(())
            })
            .unwrap();
    }
    assert!(
        start.elapsed() < Duration::from_secs(2),
        "the producer never waited"
    );
    let mut got = Vec::new();
    sub.drain(|h, _| {
        got.push(h.stream.seq);
        Ok(())
    })
    .unwrap();
    // The newest samples survive; the first one read sets the baseline.
    assert_eq!(*got.last().unwrap(), 49);
    publisher
        .publish_with(50, N, |_, out| {
            fill(50, out);
            Ok(())
        })
        .unwrap();
    // Skip ahead: now subscriber sees 50 directly after 49, nothing missed since.
    sub.drain(|_, _| Ok(())).unwrap();
    assert_eq!(sub.missed(), 0);
    // Overflow again, with a baseline established: the gap is counted exactly.
    for k in 51..71u64 {
        publisher
            .publish_with(k, N, |_, out| {
                fill(k, out);
                Ok(())
            })
            .unwrap();
    }
    let mut last = 0;
    let n = sub
        .drain(|h, _| {
            last = h.stream.seq;
            Ok(())
        })
        .unwrap();
    assert_eq!(last, 70);
    assert_eq!(sub.missed(), 20 - n as u64);
    assert_eq!(publisher.dropped(), 0);
}

#[test]
fn a_stopped_subscriber_does_not_block_a_lossless_producer_and_drops_are_counted() {
    let d = domain("stopped");
    let pacing = Pacing::Lossless {
        deadline: Duration::from_millis(30),
    };
    let node = d.node("both").unwrap();
    let mut publisher = TopicPublisher::<Cube>::new(&node, "r0", pacing, N).unwrap();
    let _stopped = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    let start = Instant::now();
    for k in 0..12u64 {
        publisher
            .publish_with(k, N, |_, out| {
                fill(k, out);
                Ok(())
            })
            .unwrap();
    }
    assert!(start.elapsed() < Duration::from_secs(5));
    // Its buffer holds 4; the other 8 deliveries were dropped after the deadline.
    assert_eq!(publisher.dropped(), 8);
}

#[test]
fn the_latched_configuration_reaches_a_late_joiner() {
    let d = domain("latched");
    let node = d.node("both").unwrap();
    let mut publisher =
        TopicPublisher::<RadarConfigTopic>::new(&node, "r0", Pacing::Live, 64).unwrap();
    let text = b"name = \"late\"";
    publisher
        .publish_with(1, text.len(), |h, out| {
            h.config_id = 7;
            out.copy_from_slice(text);
            Ok(())
        })
        .unwrap();
    let late = TopicSubscriber::<RadarConfigTopic>::new(&node, "r0", Pacing::Live).unwrap();
    publisher.update_connections();
    let mut got = None;
    late.drain(|h, bytes| {
        got = Some((h.config_id, bytes.to_vec()));
        Ok(())
    })
    .unwrap();
    assert_eq!(got, Some((7, text.to_vec())));
}
