//! The transport contract, over real iceoryx2 shared memory: lossless delivery in order,
//! counted misses under live overflow, a stopped subscriber never blocking the producer,
//! and the latched configuration reaching a late joiner.

use egoradar_node::{depth_of, Domain, Pacing, TopicPublisher, TopicSubscriber};
use egoradar_types::msg::{ComplexI16, CubeHeader};
use egoradar_types::topics::{Cube, Detections, RadarConfigTopic};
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
    assert_eq!(n, depth_of("cube").buffer, "the newest a buffer holds");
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
    // Its buffer holds some; the other deliveries were dropped after the deadline.
    assert_eq!(publisher.dropped(), 12 - depth_of("cube").buffer as u64);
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

#[test]
fn a_stalled_subscriber_costs_one_deadline_then_catches_up_and_is_delivered_to_again() {
    let d = domain("stall");
    let deadline = Duration::from_millis(300);
    let pacing = Pacing::Lossless { deadline };
    let node = d.node("both").unwrap();
    let mut publisher = TopicPublisher::<Cube>::new(&node, "r0", pacing, N).unwrap();
    let sub = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    let publish = |p: &mut TopicPublisher<Cube>, k: u64| {
        p.publish_with(k, N, |_, out| {
            fill(k, out);
            Ok(())
        })
        .unwrap()
    };
    // The subscriber stops reading: its buffer fills, the next message waits one deadline,
    // and the rest are dropped at once rather than waiting a deadline each.
    let held = depth_of("cube").buffer as u64;
    let start = Instant::now();
    for k in 0..20u64 {
        publish(&mut publisher, k);
    }
    let stalled_for = start.elapsed();
    assert!(stalled_for >= deadline, "{stalled_for:?}");
    assert!(
        stalled_for < deadline * 3,
        "{stalled_for:?}: waited more than once"
    );
    assert_eq!(publisher.dropped(), 20 - held);
    // It comes back: it reads what it holds and is delivered to again, losslessly.
    let mut got = Vec::new();
    sub.drain(|h, _| {
        got.push(h.stream.seq);
        Ok(())
    })
    .unwrap();
    assert_eq!(got, (0..held).collect::<Vec<_>>());
    for k in 20..23u64 {
        publish(&mut publisher, k);
    }
    got.clear();
    sub.drain(|h, _| {
        got.push(h.stream.seq);
        Ok(())
    })
    .unwrap();
    assert_eq!(got, vec![20, 21, 22]);
    assert_eq!(sub.missed(), 20 - held, "the gap is counted");
    // Full again: it gets a whole deadline again, as a new stall.
    for k in 23..23 + held {
        publish(&mut publisher, k);
    }
    let start = Instant::now();
    publish(&mut publisher, 23 + held);
    assert!(start.elapsed() >= deadline);
}

/// A publisher in a thread of its own (ports stay on the thread that made them): publishes
/// frames `frames`, then ends the stream if asked, else goes once `go` says so (its samples
/// go with its port); returns how long the end took.
fn publisher_thread(
    d: &Domain,
    name: &'static str,
    pacing: Pacing,
    frames: std::ops::Range<u64>,
    end: bool,
    go: Option<std::sync::mpsc::Receiver<()>>,
) -> std::thread::JoinHandle<Duration> {
    let d = d.clone();
    std::thread::spawn(move || {
        let node = d.node(name).unwrap();
        let mut p = TopicPublisher::<Cube>::new(&node, "r0", pacing, N).unwrap();
        for k in frames.clone() {
            p.publish_with(k, N, |_, out| {
                fill(k, out);
                Ok(())
            })
            .unwrap();
        }
        let start = Instant::now();
        if end {
            p.end_of_stream(frames.end).unwrap();
        }
        if let Some(go) = go {
            let _ = go.recv_timeout(Duration::from_secs(10));
        }
        start.elapsed()
    })
}

/// Drain `sub` until it has finished or `timeout` passed; the frames seen.
fn drain_until_finished(sub: &TopicSubscriber<Cube>, timeout: Duration) -> Vec<u64> {
    let mut seen = Vec::new();
    let start = Instant::now();
    while !sub.finished() && start.elapsed() < timeout {
        sub.drain(|h, _| {
            if !h.stream.is_end_of_stream() {
                seen.push(h.stream.stamp_ns);
            }
            Ok(())
        })
        .unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    seen
}

#[test]
fn a_stream_ends_when_its_restarted_publisher_ends_though_the_crashed_one_never_did() {
    let d = domain("restart");
    let pacing = Pacing::Lossless {
        deadline: Duration::from_secs(1),
    };
    let node = d.node("sub").unwrap();
    let sub = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    // The first instance publishes two frames and goes without an end of stream (its port is
    // gone, as after the launcher removed a crashed process's resources).
    let (go, gone) = std::sync::mpsc::channel();
    let first = publisher_thread(&d, "first", pacing, 0..2, false, Some(gone));
    let mut seen = Vec::new();
    let start = Instant::now();
    while seen.len() < 2 && start.elapsed() < Duration::from_secs(10) {
        seen.extend(drain_until_finished(&sub, Duration::from_millis(20)));
    }
    go.send(()).unwrap();
    first.join().unwrap();
    assert!(
        !sub.finished(),
        "a publisher that went without its end ends nothing"
    );
    // Its restart publishes the rest and ends the stream.
    let second = publisher_thread(&d, "second", pacing, 2..5, true, None);
    seen.extend(drain_until_finished(&sub, Duration::from_secs(10)));
    assert!(
        sub.finished(),
        "the stream ended with the live publisher's end"
    );
    assert_eq!(seen, (0..5).collect::<Vec<_>>());
    assert!(second.join().unwrap() < Duration::from_secs(2));
}

#[test]
fn the_end_of_stream_does_not_wait_for_a_subscriber_that_has_left() {
    let d = domain("left");
    let pacing = Pacing::Lossless {
        deadline: Duration::from_secs(1),
    };
    let node = d.node("subs").unwrap();
    let staying = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    // Subscribed when the end goes out, but never reads it: it leaves instead (an evaluator
    // that exits once the streams it needs have ended).
    let leaving = TopicSubscriber::<Cube>::new(&node, "r0", pacing).unwrap();
    let publisher = publisher_thread(&d, "pub", pacing, 0..3, true, None);
    let seen = drain_until_finished(&staying, Duration::from_secs(10));
    assert_eq!(seen, vec![0, 1, 2]);
    drop(leaving);
    let took = publisher.join().unwrap();
    assert!(
        took < Duration::from_secs(2),
        "{took:?}: the end waited for the subscriber that left"
    );
}

#[test]
fn a_restarted_consumer_takes_back_from_the_history_what_it_missed_while_it_was_down() {
    let d = domain("history");
    let node = d.node("both").unwrap();
    let mut publisher = TopicPublisher::<Detections>::new(&node, "r0", Pacing::Live, 8).unwrap();
    let first = TopicSubscriber::<Detections>::new(&node, "r0", Pacing::Live).unwrap();
    let publish = |p: &mut TopicPublisher<Detections>, k: u64| {
        p.publish_with(k * 100, 0, |_, _| Ok(())).unwrap();
    };
    let stamps = |s: &TopicSubscriber<Detections>| {
        let mut seen = Vec::new();
        s.drain(|h, _| {
            seen.push(h.stream.stamp_ns / 100);
            Ok(())
        })
        .unwrap();
        seen
    };
    for k in 0..10 {
        publish(&mut publisher, k);
    }
    assert_eq!(stamps(&first), (0..10).collect::<Vec<_>>());
    // The consumer dies; frames 10..15 go by; its restart takes the history and, having no
    // memory of its own, all of it: the last `history` frames, 10..15 among them.
    drop(first);
    for k in 10..15 {
        publish(&mut publisher, k);
    }
    let restarted = TopicSubscriber::<Detections>::new(&node, "r0", Pacing::Live).unwrap();
    publisher.update_connections();
    let history = depth_of("detections").history as u64;
    assert_eq!(
        stamps(&restarted),
        (15u64.saturating_sub(history)..15).collect::<Vec<_>>()
    );
    // A repeat of what it has (a restarted producer catching up) is skipped and counted.
    publish(&mut publisher, 14);
    publish(&mut publisher, 15);
    assert_eq!(stamps(&restarted), vec![15]);
    assert_eq!(restarted.stale(), 1);
    // The recorder's kind of consumer takes only what comes from now on.
    let recorder = TopicSubscriber::<Detections>::from_now_on(&node, "r0", Pacing::Live).unwrap();
    publisher.update_connections();
    assert!(stamps(&recorder).is_empty());
}

#[test]
fn a_frame_keeps_its_capture_time_through_a_stage_and_its_age_is_reported() {
    use egoradar_node::{now_ns, Counters};
    use egoradar_types::topics::Tracks;
    let d = domain("age");
    let node = d.node("stage").unwrap();
    // A stage: takes detections in, publishes tracks under the same stamp.
    let detections_in = TopicSubscriber::<Detections>::new(&node, "r0", Pacing::Live).unwrap();
    let tracks_out = TopicSubscriber::<Tracks>::new(&node, "r0", Pacing::Live).unwrap();
    let mut dsp = TopicPublisher::<Detections>::new(&node, "r0", Pacing::Live, 4).unwrap();
    let mut tracker = TopicPublisher::<Tracks>::new(&node, "r0", Pacing::Live, 4).unwrap();
    // A frame captured 5 ms ago, stamp 7 s.
    let captured = now_ns() - 5_000_000;
    dsp.publish_with(7_000_000_000, 0, |h, _| {
        h.stream.capture_ns = captured;
        Ok(())
    })
    .unwrap();
    let [age] = dsp
        .age_quantiles([0.5])
        .expect("one message in the last second");
    assert!(
        (5_000_000..1_000_000_000).contains(&age),
        "published 5 ms after capture: {age} ns"
    );
    let mut stamp = 0;
    detections_in
        .drain(|h, _| {
            stamp = h.stream.stamp_ns;
            Ok(())
        })
        .unwrap();
    // The tracker does not touch capture_ns: the kit finds it by the stamp.
    tracker.publish_with(stamp, 0, |_, _| Ok(())).unwrap();
    let mut seen = Vec::new();
    tracks_out
        .drain(|h, _| {
            seen.push((h.stream.stamp_ns, h.stream.capture_ns));
            Ok(())
        })
        .unwrap();
    assert_eq!(seen, vec![(7_000_000_000, captured)]);
    // A frame that began here (a capture source): captured when published.
    let before = now_ns();
    tracker
        .publish_with(9_000_000_000, 0, |_, _| Ok(()))
        .unwrap();
    tracks_out
        .drain(|h, _| {
            assert!(h.stream.capture_ns >= before && h.stream.capture_ns <= now_ns());
            Ok(())
        })
        .unwrap();
    // Health carries the ages.
    let mut counters = Vec::new();
    tracker.counters(&mut counters);
    let names: Vec<&str> = counters.iter().map(|(n, _)| n.as_str()).collect();
    assert!(names.contains(&"tracks.age_p50_us"), "{names:?}");
    let p99 = counters
        .iter()
        .find(|(n, _)| n == "tracks.age_p99_us")
        .unwrap()
        .1;
    assert!(
        p99 >= 5_000,
        "the older of the two frames is at least 5 ms old: {p99} us"
    );
}
