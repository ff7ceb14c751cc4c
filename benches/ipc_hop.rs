//! One hop publish -> receive, through iceoryx2 (loaned in place, WaitSet wake-up) and through
//! a copy-based baseline (the same bytes over a Unix domain socket), for 4 KiB, 1.5 MiB (an
//! IWR1443 cube) and 16 MiB. Prints p50/p99 and the ratios the budget is stated in.
//!
//! `cargo bench --bench ipc_hop` (release). Publisher and subscriber are separate threads with
//! separate iceoryx2 nodes; the data path is the same shared memory two processes would use.

use egoradar_node::{Domain, Pacing, TopicPublisher, TopicSubscriber};
use egoradar_types::topics::Cube;
use iceoryx2::prelude::*;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::mpsc;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

static EPOCH: OnceLock<Instant> = OnceLock::new();
fn now_ns() -> u64 {
    EPOCH.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    let idx = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[idx] as f64 / 1000.0
}

struct Stats {
    p50_us: f64,
    p99_us: f64,
}

fn stats(mut v: Vec<u64>) -> Stats {
    v.sort_unstable();
    Stats {
        p50_us: percentile(&v, 0.5),
        p99_us: percentile(&v, 0.99),
    }
}

fn iceoryx2_hop(bytes: usize, iterations: usize) -> Stats {
    let elements = bytes / 4;
    let domain = Domain::new(&format!("egbench{}_{}_", std::process::id(), bytes)).unwrap();
    let pacing = Pacing::Lossless {
        deadline: Duration::from_secs(5),
    };
    let (ack_tx, ack_rx) = mpsc::channel::<()>();
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let d2 = domain.clone();
    let receiver = std::thread::spawn(move || {
        let node = d2.node("bench_sub").unwrap();
        let sub = TopicSubscriber::<Cube>::new(&node, "bench", pacing).unwrap();
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let _g = waitset.attach_notification(sub.listener()).unwrap();
        ready_tx.send(()).unwrap();
        let mut latencies = Vec::with_capacity(iterations);
        while latencies.len() < iterations {
            waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_secs(5),
                )
                .unwrap();
            sub.drain(|h, elems| {
                let t1 = now_ns();
                // Touch the payload where it lies: first and last element.
                std::hint::black_box((elems[0], elems[elems.len() - 1]));
                latencies.push(t1 - h.stream.stamp_ns);
                ack_tx.send(()).unwrap();
                Ok(())
            })
            .unwrap();
        }
        latencies
    });
    ready_rx.recv().unwrap();
    let node = domain.node("bench_pub").unwrap();
    let mut publisher = TopicPublisher::<Cube>::new(&node, "bench", pacing, elements).unwrap();
    for k in 0..iterations {
        // The producer writes its cube in place; the hop is timed from the send on.
        publisher
            .publish_with(0, elements, |h, out| {
                out[0].re = k as i16;
                h.stream.stamp_ns = now_ns();
                Ok(())
            })
            .unwrap();
        ack_rx.recv().unwrap();
    }
    drop(publisher);
    stats(warm(receiver.join().unwrap()))
}

/// Drop the first tenth: page faults of fresh shared memory and cold caches, not the hop.
fn warm(mut latencies: Vec<u64>) -> Vec<u64> {
    latencies.drain(..latencies.len() / 10);
    latencies
}

fn socket_hop(bytes: usize, iterations: usize) -> Stats {
    let (mut a, mut b) = UnixStream::pair().unwrap();
    let payload = vec![0x5au8; bytes];
    let receiver = std::thread::spawn(move || {
        let mut buf = vec![0u8; bytes + 8];
        let mut latencies = Vec::with_capacity(iterations);
        for _ in 0..iterations {
            b.read_exact(&mut buf).unwrap();
            let t1 = now_ns();
            let t0 = u64::from_le_bytes(buf[..8].try_into().unwrap());
            latencies.push(t1 - t0);
            b.write_all(&[1]).unwrap();
        }
        latencies
    });
    let mut message = vec![0u8; bytes + 8];
    message[8..].copy_from_slice(&payload);
    let mut ack = [0u8; 1];
    for _ in 0..iterations {
        let t0 = now_ns();
        message[..8].copy_from_slice(&t0.to_le_bytes());
        a.write_all(&message).unwrap();
        a.read_exact(&mut ack).unwrap();
    }
    stats(warm(receiver.join().unwrap()))
}

fn main() {
    // cargo bench passes --bench; nothing to parse.
    let sizes = [
        (4 * 1024, "4 KiB", 2000),
        (1536 * 1024, "1.5 MiB", 500),
        (16 * 1024 * 1024, "16 MiB", 100),
    ];
    println!("one hop publish -> receive (p50 / p99, microseconds)");
    println!(
        "{:<9} {:>12} {:>12} {:>14} {:>14} {:>10}",
        "payload", "iox2 p50", "iox2 p99", "socket p50", "socket p99", "sock/iox2"
    );
    let mut iox = Vec::new();
    for (bytes, label, n) in sizes {
        let i = iceoryx2_hop(bytes, n);
        let s = socket_hop(bytes, n);
        println!(
            "{:<9} {:>12.1} {:>12.1} {:>14.1} {:>14.1} {:>9.0}x",
            label,
            i.p50_us,
            i.p99_us,
            s.p50_us,
            s.p99_us,
            s.p50_us / i.p50_us
        );
        iox.push(i.p50_us);
    }
    println!(
        "iceoryx2 p50 at 16 MiB / at 4 KiB: {:.2} (target <= 2)",
        iox[2] / iox[0]
    );
}
