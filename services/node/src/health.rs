//! Periodic health reports: every process publishes its counters (what it received, sent,
//! missed, dropped, flagged) and its private resident memory on the `health` topic.
//!
//! The reports are the process's heartbeat, which the launcher watches. A process blocked in
//! a lossless publish, waiting for a stalled neighbour, is not hung: a small heartbeat thread
//! reports for it while it shows progress ([`mark_progress`]: the main loop's reports, the
//! publisher's retries). A stopped process runs no thread, and one stuck in its own work shows
//! no progress, so both go silent.

use crate::{
    now_ns, private_resident_bytes, Pacing, ProcessContext, TopicPublisher, TopicSubscriber,
};
use anyhow::Result;
use egoradar_types::msg::{name32, HealthCounter};
use egoradar_types::topics::{Health, Topic};
use iceoryx2::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Once;
use std::time::{Duration, Instant};

/// When this process last made progress (ns since the epoch).
static PROGRESS_NS: AtomicU64 = AtomicU64::new(0);
/// When its main loop last reported.
static REPORTED_NS: AtomicU64 = AtomicU64::new(0);

/// The process is doing its work (or waiting on a neighbour, which is its work too).
pub fn mark_progress() {
    PROGRESS_NS.store(now_ns(), Ordering::Relaxed);
}

/// Reports for the main loop while it is blocked but making progress; started once.
fn start_heartbeat(ctx: &ProcessContext, interval: Duration) {
    static STARTED: Once = Once::new();
    STARTED.call_once(|| {
        let ctx = ctx.clone();
        let spawned = std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || {
                if let Err(e) = heartbeat(&ctx, interval) {
                    tracing::warn!("heartbeat thread stopped: {e:#}");
                }
            });
        if let Err(e) = spawned {
            tracing::warn!("no heartbeat thread: {e}");
        }
    });
}

fn heartbeat(ctx: &ProcessContext, interval: Duration) -> Result<()> {
    // Ports stay on the thread that made them: a node of its own.
    let node = ctx.domain.node(&format!("{}-heartbeat", ctx.process))?;
    let mut publisher = TopicPublisher::<Health>::new(&node, &ctx.sensor, Pacing::Live, 1)?;
    let process = name32(&ctx.process);
    let stale = interval.as_nanos() as u64;
    loop {
        std::thread::sleep(interval);
        let now = now_ns();
        let quiet = now.saturating_sub(REPORTED_NS.load(Ordering::Relaxed)) > stale;
        let busy = now.saturating_sub(PROGRESS_NS.load(Ordering::Relaxed)) <= 2 * stale;
        if quiet && busy {
            let rss = private_resident_bytes();
            publisher.publish_with(now, 1, |h, out| {
                h.process = process;
                h.pid = std::process::id();
                h.rss_private_bytes = rss;
                out[0] = HealthCounter {
                    name: name32("heartbeat.blocked"),
                    value: 1,
                };
                Ok(())
            })?;
        }
    }
}

/// Anything that contributes named counters to a health report.
pub trait Counters {
    fn counters(&self, out: &mut Vec<(String, u64)>);
}

impl<T: Topic> Counters for TopicPublisher<T> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        out.push((format!("{}.sent", T::NAME), self.sent()));
        out.push((format!("{}.dropped", T::NAME), self.dropped()));
        if let Some([p50, p99]) = self.age_quantiles([0.5, 0.99]) {
            out.push((format!("{}.age_p50_us", T::NAME), p50 / 1000));
            out.push((format!("{}.age_p99_us", T::NAME), p99 / 1000));
        }
    }
}

impl<T: Topic> Counters for TopicSubscriber<T> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        out.push((format!("{}.received", T::NAME), self.received()));
        out.push((format!("{}.missed", T::NAME), self.missed()));
    }
}

/// Publishes a health report at most once per interval (and on demand, e.g. at exit).
pub struct HealthReporter {
    publisher: TopicPublisher<Health>,
    process: String,
    interval: Duration,
    last: Option<Instant>,
    scratch: Vec<(String, u64)>,
}

impl HealthReporter {
    pub const DEFAULT_INTERVAL: Duration = Duration::from_secs(1);

    pub fn new(node: &Node<ipc::Service>, ctx: &ProcessContext) -> Result<Self> {
        mark_progress();
        start_heartbeat(ctx, Self::DEFAULT_INTERVAL);
        Ok(Self {
            // Health never applies backpressure, whatever the pipeline's pacing.
            publisher: TopicPublisher::new(node, &ctx.sensor, Pacing::Live, 32)?,
            process: ctx.process.clone(),
            interval: Self::DEFAULT_INTERVAL,
            last: None,
            scratch: Vec::new(),
        })
    }

    /// Report if the interval has passed since the last report.
    pub fn tick(&mut self, sources: &[&dyn Counters], extra: &[(&str, u64)]) -> Result<()> {
        if self.last.is_some_and(|t| t.elapsed() < self.interval) {
            return Ok(());
        }
        self.report(sources, extra)
    }

    /// Report now.
    pub fn report(&mut self, sources: &[&dyn Counters], extra: &[(&str, u64)]) -> Result<()> {
        self.last = Some(Instant::now());
        mark_progress();
        REPORTED_NS.store(now_ns(), Ordering::Relaxed);
        self.scratch.clear();
        for s in sources {
            s.counters(&mut self.scratch);
        }
        self.scratch
            .extend(extra.iter().map(|(k, v)| (k.to_string(), *v)));
        let counters = &self.scratch;
        let process = name32(&self.process);
        let rss = private_resident_bytes();
        self.publisher
            .publish_with(now_ns(), counters.len(), |h, out| {
                h.process = process;
                h.pid = std::process::id();
                h.rss_private_bytes = rss;
                for (slot, (name, value)) in out.iter_mut().zip(counters) {
                    *slot = HealthCounter {
                        name: name32(name),
                        value: *value,
                    };
                }
                Ok(())
            })
    }
}
