//! recorder: subscribes to the configured topics and writes them, byte for byte, to MCAP, with
//! Foxglove-viewable channels beside them (`foxglove = true`, the default). Compression and
//! the Foxglove conversion run on the recorder library's writer thread, so receiving never
//! waits on them.

use super::take_string;
use anyhow::{anyhow, bail, Context, Result};
use egoradar_node::{
    now_ns, run_service, Counters, Ending, Input, Inputs, Pacing, ProcessContext, Service,
    TopicSubscriber,
};
use egoradar_recorder::{
    element_bytes, header_bytes, ChannelId, ChannelSpec, RecorderConfig, RecorderThread,
};
use egoradar_types::msg::HasStream;
use egoradar_types::topics::{
    visit_topic, Delivery, Health, Topic, TopicVisitor, Trajectory, ALL_TOPICS,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;

/// One recorded topic, type-erased so the recorder can hold any set of them.
trait Recorded: Input {
    /// Move every pending message into the MCAP writer.
    fn drain_into(&self, out: &RecorderThread, lossless: bool) -> Result<usize>;
    /// Whether the recorder waits for this topic's end of stream before it exits.
    fn awaits_end(&self) -> bool;
}

impl<T: Topic> Counters for RecordedTopic<T> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.sub.counters(out);
    }
}

impl<T: Topic> Input for RecordedTopic<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn name(&self) -> &str {
        self.sub.service_name()
    }
    fn finished(&self) -> bool {
        self.sub.finished()
    }
    fn unpublished(&self) -> bool {
        Input::unpublished(&self.sub)
    }
}

struct RecordedTopic<T: Topic> {
    sub: TopicSubscriber<T>,
    channel: ChannelId,
    /// Largest message seen; the writer's buffers are sized to it once.
    largest: std::cell::Cell<usize>,
}

impl<T: Topic> Recorded for RecordedTopic<T> {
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
            if T::NAME == Trajectory::NAME {
                out.pose_recorded(s.stamp_ns);
            }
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
}

struct Subscribe<'a> {
    node: &'a Node<ipc::Service>,
    ctx: &'a ProcessContext,
    out: &'a mut RecorderThread,
}

impl TopicVisitor for Subscribe<'_> {
    type Output = Result<Box<dyn Recorded>>;
    fn visit<T: Topic>(self) -> Self::Output {
        // Not the history: a restarted recorder must not write it into its new file again.
        let sub = TopicSubscriber::<T>::from_now_on(self.node, &self.ctx.sensor, self.ctx.pacing)?;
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
    // Slack between receiving and compressing: a frame's dozen messages, held until its pose is
    // recorded (`hold_for_pose_ms`), and a slow write; small enough that the buffer pool (one
    // buffer per queued message) stays bounded.
    let mut out = RecorderThread::spawn(&output_dir, config, metadata, 16)?;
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
    tracing::info!(
        "recording {} to {}",
        topics.join(", "),
        output_dir.display()
    );
    let inputs = recorded.iter().fold(Inputs::new(), |inputs, r| {
        if r.awaits_end() {
            inputs.stream(r.as_ref())
        } else {
            inputs.optional(r.as_ref())
        }
    });
    let mut recording = Recording {
        recorded: &recorded,
        out: Some(out),
        closed: None,
        lossless: matches!(ctx.pacing, Pacing::Lossless { .. }),
    };
    run_service(&ctx, &node, inputs, &mut recording)?;
    Ok(())
}

struct Recording<'a> {
    recorded: &'a [Box<dyn Recorded>],
    /// Until the recording is closed.
    out: Option<RecorderThread>,
    /// The writer's counters when it closed, for the last health report.
    closed: Option<egoradar_recorder::RecorderStats>,
    lossless: bool,
}

impl Service for Recording<'_> {
    fn on_wake(&mut self) -> Result<()> {
        if let Some(out) = &self.out {
            for r in self.recorded {
                r.drain_into(out, self.lossless)?;
            }
        }
        Ok(())
    }

    fn finish(&mut self, why: Ending) -> Result<()> {
        let Some(out) = self.out.take() else {
            return Ok(());
        };
        match why {
            Ending::EndOfStream => tracing::info!("every recorded stream ended"),
            Ending::Stopped => tracing::info!("stop requested: closing the recording"),
        }
        let stats = out.stats();
        self.closed = Some(stats);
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
}

impl Counters for Recording<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        if let Some(stats) = self.out.as_ref().map(|o| o.stats()).or(self.closed) {
            out.extend([
                ("mcap.messages".to_string(), stats.messages),
                ("mcap.queue_full".to_string(), stats.queue_full_drops),
                ("foxglove.messages".to_string(), stats.foxglove_messages),
                ("foxglove.errors".to_string(), stats.foxglove_errors),
                ("foxglove.shed".to_string(), stats.foxglove_shed),
            ]);
        }
    }
}
