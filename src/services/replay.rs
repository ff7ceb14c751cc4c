//! Replay: republish a recording's raw channels into iceoryx2, in file order, at the recorded
//! pace times a factor or as fast as the slowest subscriber allows (lossless). The capture
//! service uses it as its `mcap` source; `egoradar replay` runs it standalone.

use anyhow::{anyhow, bail, Context, Result};
use egoradar_node::{Pacing, ProcessContext, TopicPublisher};
use egoradar_recorder::{read_recording_with_progress, ChannelSpec, RecordedMessage};
use egoradar_types::msg::HasStream;
use egoradar_types::topics::{
    parse_service_name, visit_topic, Delivery, Health, Topic, TopicVisitor,
};
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub file: PathBuf,
    /// Topic names to replay (`cube`, `config`, ...); empty means every recorded topic but
    /// `health` (health describes the recorded run's processes, not this one's).
    pub topics: Vec<String>,
    /// `from=to` on topic names or whole service names.
    pub remap: Vec<(String, String)>,
    /// Recorded pace times this; `None`: as fast as subscribers allow.
    pub speed: Option<f64>,
    /// Draw a progress bar on the terminal (the `egoradar replay` command; hidden when stderr
    /// is not a terminal).
    pub progress: bool,
    /// Where the replay notes how far it got, so a restarted replay (the capture's `mcap`
    /// source under the launcher) goes on from there instead of starting again.
    pub checkpoint: Option<egoradar_node::Checkpoint>,
}

/// How far a replay got: stream messages published (latched ones are always published again).
#[derive(serde::Serialize, serde::Deserialize)]
struct ReplayCheckpoint {
    stream_messages: u64,
}

/// One replayed topic, type-erased.
trait Replayed {
    fn latched(&self) -> bool;
    fn publish(&mut self, data: &[u8], stamp_ns: u64) -> Result<()>;
    fn end(&mut self, stamp_ns: u64) -> Result<()>;
    /// Hand a latched topic's history to subscribers that joined since (the configuration
    /// must reach the DSP before the first cube it will need).
    fn refresh(&self);
}

struct ReplayedTopic<T: Topic> {
    publisher: TopicPublisher<T>,
}

impl<T: Topic> Replayed for ReplayedTopic<T> {
    fn latched(&self) -> bool {
        T::DELIVERY == Delivery::Latched
    }
    fn publish(&mut self, data: &[u8], stamp_ns: u64) -> Result<()> {
        let (h, e) = (size_of::<T::Header>(), size_of::<T::Element>().max(1));
        if data.len() < h || !(data.len() - h).is_multiple_of(e) {
            bail!(
                "{} bytes do not hold a {} header and whole elements",
                data.len(),
                T::header_type_name()
            );
        }
        // SAFETY: the channel's layout was checked against this build's (type names with their
        // layout versions, sizes) before the first message; the types are plain repr(C) data without
        // padding, and read_unaligned copies out of the unaligned buffer.
        let header: T::Header = unsafe { std::ptr::read_unaligned(data.as_ptr().cast()) };
        let count = (data.len() - h) / e;
        // End-of-stream markers are regenerated at the end, not replayed mid-stream.
        if header.stream().is_end_of_stream() {
            return Ok(());
        }
        self.publisher.publish_with(stamp_ns, count, |out_h, out| {
            *out_h = header;
            // The frame is captured anew now: its age counts from the replay, not the run.
            out_h.stream_mut().capture_ns = 0;
            // SAFETY: as above; `out` has exactly `count` elements of `e` bytes.
            unsafe {
                std::ptr::copy_nonoverlapping(
                    data.as_ptr().add(h),
                    out.as_mut_ptr().cast::<u8>(),
                    count * e,
                );
            }
            Ok(())
        })
    }
    fn end(&mut self, stamp_ns: u64) -> Result<()> {
        if T::DELIVERY == Delivery::Stream {
            self.publisher.end_of_stream(stamp_ns)?;
        }
        Ok(())
    }
    fn refresh(&self) {
        if T::DELIVERY == Delivery::Latched {
            self.publisher.update_connections();
        }
    }
}

struct MakePublisher<'a> {
    node: &'a Node<ipc::Service>,
    sensor: &'a str,
    pacing: Pacing,
}

impl TopicVisitor for MakePublisher<'_> {
    type Output = Result<Box<dyn Replayed>>;
    fn visit<T: Topic>(self) -> Self::Output {
        // Latched topics (the configuration) overflow safely whatever the pacing.
        let pacing = if T::DELIVERY == Delivery::Latched {
            Pacing::Live
        } else {
            self.pacing
        };
        Ok(Box::new(ReplayedTopic {
            publisher: TopicPublisher::<T>::new(self.node, self.sensor, pacing, 1024)?,
        }))
    }
}

/// What a replay did.
#[derive(Debug, Default)]
pub struct ReplayStats {
    pub messages: u64,
    pub per_topic: BTreeMap<String, u64>,
    pub complete: bool,
    pub stopped_at: Option<(u64, String)>,
}

fn remap(name: &str, sensor: &str, topic: &str, rules: &[(String, String)]) -> (String, String) {
    for (from, to) in rules {
        if from == name {
            if let Some((s, t)) = parse_service_name(to.trim_start_matches('/')) {
                return (s.to_string(), t.to_string());
            }
        }
        if from == topic {
            return (sensor.to_string(), to.clone());
        }
    }
    (sensor.to_string(), topic.to_string())
}

/// Replay `opts.file` into `ctx`'s domain. Publishers are created on the first message of
/// each channel. A truncated or corrupt file replays what it can and says where it stopped.
pub fn replay(
    ctx: &ProcessContext,
    node: &Node<ipc::Service>,
    opts: &ReplayOptions,
) -> Result<ReplayStats> {
    let mut publishers: BTreeMap<String, Box<dyn Replayed>> = BTreeMap::new();
    let mut skipped: BTreeMap<String, String> = BTreeMap::new();
    let mut unreplayable: std::collections::HashSet<String> = Default::default();
    // The recorder's Foxglove channels are views of the raw ones, for people: not replayed.
    let mut foxglove_views = 0u64;
    let mut stats = ReplayStats::default();
    let mut failure: Option<anyhow::Error> = None;
    let (mut first_log, start) = (None::<u64>, Instant::now());
    // A restarted replay skips the stream messages its earlier instance published.
    let mut resume_skip = match opts
        .checkpoint
        .as_ref()
        .map(|c| c.load::<ReplayCheckpoint>())
    {
        Some(Ok(Some(cp))) => {
            tracing::warn!(
                "resuming after a restart: {} stream messages already replayed",
                cp.stream_messages
            );
            cp.stream_messages
        }
        Some(Err(e)) => {
            tracing::error!("cannot resume, replaying from the start: {e:#}");
            0
        }
        _ => 0,
    };
    let mut stream_messages = resume_skip;
    let mut last_report = Instant::now();
    let mut last_bar = Instant::now();
    let mut last_stamp = 0u64;
    let bar = if opts.progress {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {bytes}/{total_bytes} {msg}",
            )
            .map_err(|e| anyhow!("progress bar template: {e}"))?,
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let on_progress = |read: u64, total: u64| {
        bar.set_length(total);
        bar.set_position(read);
    };
    let report = read_recording_with_progress(
        &opts.file,
        |m: RecordedMessage| {
            if failure.is_some() || node.wait(Duration::ZERO).is_err() {
                return;
            }
            if m.topic.starts_with("/foxglove/") {
                foxglove_views += 1;
                return;
            }
            let Some((rec_sensor, rec_topic)) = parse_service_name(m.topic.trim_start_matches('/'))
            else {
                skipped
                    .entry(m.topic.clone())
                    .or_insert_with(|| "not an egoradar topic".into());
                return;
            };
            let selected = if opts.topics.is_empty() {
                rec_topic != Health::NAME
            } else {
                opts.topics.iter().any(|t| t == rec_topic)
            };
            if !selected {
                return;
            }
            let (sensor, topic) = remap(
                m.topic.trim_start_matches('/'),
                rec_sensor,
                rec_topic,
                &opts.remap,
            );
            let key = format!("{sensor}/{topic}");
            if unreplayable.contains(&key) {
                return;
            }
            if !publishers.contains_key(&key) {
                let made = ChannelSpec::from_channel_metadata(&m.topic, &m.channel_metadata)
                    .map_err(|e| anyhow!("{}: {e}", m.topic))
                    .and_then(|spec| {
                        let ours = ChannelSpec::for_topic_name(&sensor, &topic)
                            .ok_or_else(|| anyhow!("unknown topic `{topic}`"))?;
                        if let Err(why) = spec.check_same_layout(&ours) {
                            return Ok(Err(why));
                        }
                        let make = MakePublisher {
                            node,
                            sensor: &sensor,
                            pacing: ctx.pacing,
                        };
                        visit_topic(&topic, make)
                            .ok_or_else(|| anyhow!("unknown topic `{topic}`"))?
                            .map(Ok)
                    });
                match made {
                    Ok(Ok(p)) => {
                        publishers.insert(key.clone(), p);
                    }
                    // Another layout (a recording from an older build): left out when every
                    // topic is replayed, refused when it was asked for.
                    Ok(Err(why)) if opts.topics.is_empty() => {
                        skipped.insert(m.topic.clone(), why);
                        unreplayable.insert(key);
                        return;
                    }
                    Ok(Err(why)) => {
                        failure = Some(anyhow!(why));
                        return;
                    }
                    Err(e) => {
                        failure = Some(e);
                        return;
                    }
                }
            }
            let latched = publishers.get(&key).is_some_and(|p| p.latched());
            if !latched && resume_skip > 0 {
                resume_skip -= 1;
                return;
            }
            if let Some(speed) = opts.speed {
                let t0 = *first_log.get_or_insert(m.log_time);
                let due =
                    Duration::from_secs_f64(m.log_time.saturating_sub(t0) as f64 * 1e-9 / speed);
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            for p in publishers.values() {
                p.refresh();
            }
            if let Some(p) = publishers.get_mut(&key) {
                if let Err(e) = p.publish(&m.data, m.publish_time) {
                    failure = Some(e.context(format!("{} message {}", m.topic, m.sequence)));
                    return;
                }
            }
            if !latched {
                stream_messages += 1;
                if let Some(cp) = &opts.checkpoint {
                    if let Err(e) = cp.save(&ReplayCheckpoint { stream_messages }) {
                        failure = Some(e);
                        return;
                    }
                }
            }
            last_stamp = last_stamp.max(m.publish_time);
            stats.messages += 1;
            *stats.per_topic.entry(key).or_default() += 1;
            if last_bar.elapsed() >= Duration::from_millis(200) {
                last_bar = Instant::now();
                bar.set_message(format!(
                    "{} messages, {:.1} s of sensor time",
                    stats.messages,
                    last_stamp as f64 * 1e-9
                ));
            }
            if last_report.elapsed() >= Duration::from_secs(2) {
                last_report = Instant::now();
                tracing::info!(
                    "replayed {} messages ({:.1} s of sensor time)",
                    stats.messages,
                    last_stamp as f64 * 1e-9
                );
            }
        },
        on_progress,
    )
    .with_context(|| format!("reading {}", opts.file.display()))?;
    bar.finish_and_clear();
    if let Some(e) = failure {
        return Err(e);
    }
    if foxglove_views > 0 {
        tracing::info!(
            "{foxglove_views} Foxglove view messages not replayed (the raw channels are)"
        );
    }
    for (topic, why) in &skipped {
        tracing::warn!("skipped {topic}: {why}");
    }
    if let Some((offset, why)) = &report.stopped_at {
        tracing::warn!(
            "{} is cut short: replayed up to byte {offset} ({why})",
            opts.file.display()
        );
    }
    for p in publishers.values_mut() {
        p.end(last_stamp)?;
    }
    stats.complete = report.complete;
    stats.stopped_at = report.stopped_at.clone();
    Ok(stats)
}

/// `egoradar replay FILE [--speed X | --max] [--topics ...] [--remap FROM=TO] [--domain D]`.
pub fn run_cli(
    file: PathBuf,
    speed: Option<f64>,
    max: bool,
    topics: Vec<String>,
    remap: &[String],
    domain: Option<String>,
) -> Result<()> {
    let remap = remap
        .iter()
        .map(|r| {
            r.split_once('=')
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .ok_or_else(|| anyhow!("--remap `{r}`: expected FROM=TO"))
        })
        .collect::<Result<Vec<_>>>()?;
    if speed.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        bail!("--speed must be a positive number");
    }
    let pacing = if max {
        Pacing::Lossless {
            deadline: Pacing::DEFAULT_LOSSLESS_DEADLINE,
        }
    } else {
        Pacing::Live
    };
    let ctx = ProcessContext {
        process: "replay".into(),
        sensor: "radar0".into(),
        domain: egoradar_node::Domain::new(
            domain.as_deref().unwrap_or(egoradar_node::DEFAULT_DOMAIN),
        )?,
        pacing,
        run_dir: std::env::current_dir()?,
        started_draining: false,
    };
    let node = ctx.domain.node("replay")?;
    let opts = ReplayOptions {
        file,
        topics,
        remap,
        speed: if max {
            None
        } else {
            Some(speed.unwrap_or(1.0))
        },
        checkpoint: None,
        progress: true,
    };
    let stats = replay(&ctx, &node, &opts)?;
    println!(
        "replayed {} messages: {:?}",
        stats.messages, stats.per_topic
    );
    if let Some((offset, why)) = stats.stopped_at {
        println!("the recording stops being readable at byte {offset}: {why}");
    }
    Ok(())
}
