//! recorder: subscribes to the configured topics and writes them, byte for byte, to MCAP, with
//! Foxglove-viewable channels beside them (`foxglove = true`, the default). Compression and
//! the Foxglove conversion run on the recorder library's writer thread, so receiving never
//! waits on them.

use super::take_string;
use anyhow::{anyhow, bail, Context, Result};
use egoradar_node::{
    now_ns, Counters, HealthReporter, Pacing, ProcessContext, TopicSubscriber, Wakeup,
};
use egoradar_recorder::{
    element_bytes, header_bytes, ChannelId, ChannelSpec, RecorderConfig, RecorderThread,
};
use egoradar_types::msg::HasStream;
use egoradar_types::topics::{visit_topic, Delivery, Health, Topic, TopicVisitor, ALL_TOPICS};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::time::Duration;

/// One recorded topic, type-erased so the recorder can hold any set of them.
trait Recorded {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// Move every pending message into the MCAP writer.
    fn drain_into(&self, out: &RecorderThread, lossless: bool) -> Result<usize>;
    /// Whether the recorder waits for this topic's end of stream before it exits.
    fn awaits_end(&self) -> bool;
    fn finished(&self) -> bool;
    fn counters(&self) -> &dyn Counters;
}

struct RecordedTopic<T: Topic> {
    sub: TopicSubscriber<T>,
    channel: ChannelId,
    /// Largest message seen; the writer's buffers are sized to it once.
    largest: std::cell::Cell<usize>,
}

impl<T: Topic> Recorded for RecordedTopic<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn drain_into(&self, out: &RecorderThread, lossless: bool) -> Result<usize> {
        self.sub.drain(|h, elems| {
            // End-of-stream markers are control, not data: replay makes its own.
            if h.stream().is_end_of_stream() {
                return Ok(());
            }
            let (header, elements) = (header_bytes::<T>(h)?, element_bytes::<T>(elems)?);
            let size = header.len() + elements.len();
            if size > self.largest.get() {
                self.largest.set(size);
                out.reserve_buffers(size);
            }
            let s = h.stream();
            let result = if lossless {
                out.write_blocking(self.channel, s.seq, s.stamp_ns, now_ns(), header, elements)
            } else {
                out.write(self.channel, s.seq, s.stamp_ns, now_ns(), header, elements)
            };
            match result {
                // Counted by the writer's stats and reported on health.
                Err(egoradar_recorder::RecorderError::QueueFull { .. }) => Ok(()),
                other => other.map_err(Into::into),
            }
        })
    }
    fn awaits_end(&self) -> bool {
        // Latched topics and health have no end: every process publishes health.
        T::DELIVERY == Delivery::Stream && T::NAME != Health::NAME
    }
    fn finished(&self) -> bool {
        self.sub.finished()
    }
    fn counters(&self) -> &dyn Counters {
        &self.sub
    }
}

struct Subscribe<'a> {
    node: &'a Node<ipc::Service>,
    ctx: &'a ProcessContext,
    out: &'a mut RecorderThread,
}

impl TopicVisitor for Subscribe<'_> {
    type Output = Result<Box<dyn Recorded>>;
    fn visit<T: Topic>(self) -> Self::Output {
        let sub = TopicSubscriber::<T>::new(self.node, &self.ctx.sensor, self.ctx.pacing)?;
        let channel = self
            .out
            .add_channel(&ChannelSpec::for_topic::<T>(&self.ctx.sensor))?;
        Ok(Box::new(RecordedTopic {
            sub,
            channel,
            largest: std::cell::Cell::new(0),
        }))
    }
}

/// A parsed, validated recorder section.
pub struct Settings {
    topics: Vec<String>,
    output_dir: Option<std::path::PathBuf>,
    config: RecorderConfig,
}

pub fn parse(mut section: toml::Table) -> Result<Settings> {
    let topics = match section.remove("topics") {
        Some(toml::Value::Array(a)) => a
            .into_iter()
            .map(|v| {
                v.as_str()
                    .map(str::to_string)
                    .ok_or_else(|| anyhow!("recorder.topics must list strings"))
            })
            .collect::<Result<Vec<_>>>()?,
        Some(_) => bail!("recorder.topics must be an array of topic names"),
        None => ALL_TOPICS.iter().map(|s| s.to_string()).collect(),
    };
    if let Some(bad) = topics.iter().find(|t| !ALL_TOPICS.contains(&t.as_str())) {
        bail!(
            "recorder.topics: unknown topic `{bad}` (known: {})",
            ALL_TOPICS.join(", ")
        );
    }
    let output_dir = take_string(&mut section, "output_dir")?.map(Into::into);
    let config: RecorderConfig = section.try_into().context("recorder configuration")?;
    config.validate()?;
    Ok(Settings {
        topics,
        output_dir,
        config,
    })
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("recorder")?;
    let Settings {
        topics,
        output_dir,
        config,
    } = settings;
    let output_dir = output_dir.unwrap_or_else(|| ctx.run_dir.clone());
    let node = ctx.domain.node(&ctx.process)?;
    let metadata = BTreeMap::from([
        ("sensor".to_string(), ctx.sensor.clone()),
        ("process".to_string(), ctx.process.clone()),
        ("pacing".to_string(), ctx.pacing.name().to_string()),
        ("topics".to_string(), topics.join(",")),
    ]);
    // A few frames of slack between receiving and compressing: enough to ride out a slow write,
    // small enough that the buffer pool (one buffer per queued message) stays bounded.
    let mut out = RecorderThread::spawn(&output_dir, config, metadata, 8)?;
    let mut recorded = Vec::new();
    for topic in &topics {
        let r = visit_topic(
            topic,
            Subscribe {
                node: &node,
                ctx: &ctx,
                out: &mut out,
            },
        )
        .ok_or_else(|| anyhow!("unknown topic `{topic}` (known: {})", ALL_TOPICS.join(", ")))??;
        recorded.push(r);
    }
    let mut health = HealthReporter::new(&node, &ctx)?;
    let wakeup = Wakeup::new()?;
    let listeners: Vec<_> = recorded.iter().map(|r| r.listener()).collect();
    let _guards = wakeup.attach(&listeners)?;
    ctx.mark_ready()?;
    tracing::info!(
        "recording {} to {}",
        topics.join(", "),
        output_dir.display()
    );

    let lossless = matches!(ctx.pacing, Pacing::Lossless { .. });
    let awaited = recorded.iter().filter(|r| r.awaits_end()).count();
    loop {
        let running = wakeup.wait(Duration::from_secs(1))?;
        for r in &recorded {
            r.drain_into(&out, lossless)?;
        }
        let stats = out.stats();
        let sources: Vec<&dyn Counters> = recorded.iter().map(|r| r.counters()).collect();
        health.tick(
            &sources,
            &[
                ("mcap.messages", stats.messages),
                ("mcap.queue_full", stats.queue_full_drops),
                ("foxglove.messages", stats.foxglove_messages),
                ("foxglove.errors", stats.foxglove_errors),
                ("foxglove.shed", stats.foxglove_shed),
            ],
        )?;
        if !running {
            tracing::info!("stop requested: closing the recording");
            break;
        }
        if awaited > 0
            && recorded
                .iter()
                .filter(|r| r.awaits_end())
                .all(|r| r.finished())
        {
            tracing::info!("every recorded stream ended");
            break;
        }
    }
    let stats = out.stats();
    let files = out.finish()?;
    tracing::info!(
        "wrote {} messages ({} bytes) and {} Foxglove messages ({} not convertible, {} shed) to {}",
        stats.messages,
        stats.bytes,
        stats.foxglove_messages,
        stats.foxglove_errors,
        stats.foxglove_shed,
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
