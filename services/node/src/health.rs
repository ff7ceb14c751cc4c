//! Periodic health reports: every process publishes its counters (what it received, sent,
//! missed, dropped, flagged) and its private resident memory on the `health` topic.

use crate::{
    now_ns, private_resident_bytes, Pacing, ProcessContext, TopicPublisher, TopicSubscriber,
};
use anyhow::Result;
use egoradar_types::msg::{name32, HealthCounter};
use egoradar_types::topics::{Health, Topic};
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// Anything that contributes named counters to a health report.
pub trait Counters {
    fn counters(&self, out: &mut Vec<(String, u64)>);
}

impl<T: Topic> Counters for TopicPublisher<T> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        out.push((format!("{}.sent", T::NAME), self.sent()));
        out.push((format!("{}.dropped", T::NAME), self.dropped()));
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
