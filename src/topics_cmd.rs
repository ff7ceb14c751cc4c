//! `egoradar topics list | hz | delay | echo`: like `ros2 topic`, against any running pipeline.

use anyhow::{bail, Context, Result};
use egoradar_node::{Domain, TopicSubscriber, Wakeup};
use egoradar_types::msg::{flag_names, HasStream, StreamHeader};
use egoradar_types::topics::{parse_service_name, visit_topic, Topic, TopicVisitor, ALL_TOPICS};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// The domains to look in: the one asked for, else every live pipeline the launcher registered,
/// else the default domain.
pub fn domains(explicit: Option<&str>) -> Result<Vec<Domain>> {
    if let Some(d) = explicit {
        return Ok(vec![Domain::new(d)?]);
    }
    let live = egoradar_launcher::domain_registry::list_live_domains();
    if live.is_empty() {
        return Ok(vec![Domain::new(egoradar_node::DEFAULT_DOMAIN)?]);
    }
    live.iter().map(|e| Domain::new(&e.domain)).collect()
}

pub fn list(domain: Option<&str>) -> Result<()> {
    for d in domains(domain)? {
        let topics = d.list_topics()?;
        println!("domain {} ({} topics)", d.prefix, topics.len());
        for t in topics {
            println!(
                "  {:<36} {:<34} {:<26} nodes={}",
                t.service, t.header_type, t.element_type, t.nodes
            );
        }
    }
    Ok(())
}

/// `cube` or `egoradar/radar0/cube` to (sensor, topic).
fn resolve(spec: &str, sensor: &str) -> Result<(String, String)> {
    let (sensor, topic) = match parse_service_name(spec) {
        Some((s, t)) => (s.to_string(), t.to_string()),
        None => (sensor.to_string(), spec.trim_start_matches('/').to_string()),
    };
    if !ALL_TOPICS.contains(&topic.as_str()) {
        bail!("unknown topic `{topic}` (known: {})", ALL_TOPICS.join(", "));
    }
    Ok((sensor, topic))
}

/// The one domain that has the topic.
fn domain_with(domain: Option<&str>, service: &str) -> Result<Domain> {
    let mut found = Vec::new();
    for d in domains(domain)? {
        if d.list_topics()?.iter().any(|t| t.service == service) {
            found.push(d);
        }
    }
    match found.len() {
        0 => bail!("no running pipeline publishes {service} (try `egoradar topics list`)"),
        1 => Ok(found.remove(0)),
        _ => bail!(
            "{service} exists in several domains ({}); pick one with --domain",
            found
                .iter()
                .map(|d| d.prefix.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// What to do with each message of a topic subscribed at run time.
#[derive(Clone, Copy)]
pub enum Mode {
    Echo {
        count: Option<u64>,
        elements: usize,
    },
    Hz {
        window: usize,
        duration: Option<Duration>,
    },
    Delay {
        window: usize,
        count: Option<u64>,
        duration: Option<Duration>,
        quiet: bool,
    },
}

struct Watch {
    domain: Domain,
    sensor: String,
    mode: Mode,
}

impl TopicVisitor for Watch {
    type Output = Result<()>;
    fn visit<T: Topic>(self) -> Result<()> {
        let node = self.domain.node("topics_tool")?;
        let sub = TopicSubscriber::<T>::open_existing(&node, &self.sensor)?;
        let wakeup = Wakeup::new()?;
        let _guards = wakeup.attach(&[sub.listener()])?;
        let start = Instant::now();
        let mut stamps: Vec<Instant> = Vec::new();
        let mut ages = AgeSummary::new();
        let mut last_print = Instant::now();
        let mut seen = 0u64;
        loop {
            let running = wakeup.wait(Duration::from_millis(500))?;
            if !running {
                break;
            }
            let mut done = false;
            sub.drain(|h, elems| {
                seen += 1;
                match self.mode {
                    Mode::Echo { count, elements } => {
                        print_message::<T>(sub.service_name(), h, elems, elements);
                        done = count.is_some_and(|c| seen >= c);
                    }
                    Mode::Hz { window, .. } => {
                        stamps.push(Instant::now());
                        if stamps.len() > window + 1 {
                            stamps.remove(0);
                        }
                    }
                    Mode::Delay {
                        window,
                        count,
                        quiet,
                        ..
                    } => {
                        let s = h.stream();
                        if !s.is_end_of_stream() {
                            let age = message_age(s.capture_ns, egoradar_node::now_ns());
                            if !quiet {
                                print_age(sub.service_name(), s, age);
                            }
                            ages.push(age, window);
                        }
                        done = count.is_some_and(|c| seen >= c);
                    }
                }
                Ok(())
            })?;
            let (Mode::Hz { duration, .. } | Mode::Delay { duration, .. }) = self.mode else {
                if done || sub.finished() {
                    break;
                }
                continue;
            };
            if last_print.elapsed() >= Duration::from_secs(1) {
                last_print = Instant::now();
                self.summarise(&stamps, &ages, sub.missed());
            }
            done |= duration.is_some_and(|d| start.elapsed() >= d);
            if done || sub.finished() {
                break;
            }
        }
        self.summarise(&stamps, &ages, sub.missed());
        Ok(())
    }
}

impl Watch {
    fn summarise(&self, stamps: &[Instant], ages: &AgeSummary, missed: u64) {
        match self.mode {
            Mode::Hz { .. } => print_rate(stamps, missed),
            Mode::Delay { .. } => println!("{}", ages.summary(missed)),
            Mode::Echo { .. } => {}
        }
    }
}

/// How old a message captured at `capture_ns` (wall clock) is at `now_ns`; `None` when its
/// publisher did not know (a recording made before messages carried their capture time).
fn message_age(capture_ns: u64, now_ns: u64) -> Option<Duration> {
    (capture_ns != 0).then(|| Duration::from_nanos(now_ns.saturating_sub(capture_ns)))
}

fn print_age(service: &str, s: &StreamHeader, age: Option<Duration>) {
    let age = match age {
        Some(a) => format!("{:.3} ms", a.as_secs_f64() * 1e3),
        None => "unknown (no capture time)".into(),
    };
    println!(
        "{service} seq={} stamp={}.{:09} age={age}",
        s.seq,
        s.stamp_ns / 1_000_000_000,
        s.stamp_ns % 1_000_000_000,
    );
}

/// The ages of the last `window` messages, for the summary `topics delay` prints each second.
#[derive(Debug, Default)]
struct AgeSummary {
    ages: VecDeque<Duration>,
    unknown: u64,
}

impl AgeSummary {
    fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, age: Option<Duration>, window: usize) {
        let Some(age) = age else {
            self.unknown += 1;
            return;
        };
        self.ages.push_back(age);
        while self.ages.len() > window.max(1) {
            self.ages.pop_front();
        }
    }

    fn summary(&self, missed: u64) -> String {
        if self.ages.is_empty() {
            return format!(
                "no messages with a capture time (unknown: {})",
                self.unknown
            );
        }
        let mut sorted: Vec<f64> = self.ages.iter().map(Duration::as_secs_f64).collect();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let mean = sorted.iter().sum::<f64>() / n as f64;
        let var = sorted.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64;
        let q = |q: f64| sorted[egoradar_node::latency::nearest_rank(q, n)];
        format!(
            "average delay: {:.4}s\n\tmin: {:.4}s max: {:.4}s std dev: {:.5}s p50: {:.4}s p99: {:.4}s window: {n} missed: {missed}",
            mean,
            sorted[0],
            sorted[n - 1],
            var.sqrt(),
            q(0.5),
            q(0.99),
        )
    }
}

fn print_message<T: Topic>(service: &str, h: &T::Header, elems: &[T::Element], show: usize) {
    let s = h.stream();
    println!(
        "--- {service} seq={} stamp={}.{:09} count={} flags=[{}]",
        s.seq,
        s.stamp_ns / 1_000_000_000,
        s.stamp_ns % 1_000_000_000,
        s.count,
        flag_names(s.flags).join(",")
    );
    println!("header: {h:?}");
    for (i, e) in elems.iter().take(show).enumerate() {
        println!("  [{i}] {e:?}");
    }
    if elems.len() > show {
        println!("  ... {} more", elems.len() - show);
    }
}

fn print_rate(stamps: &[Instant], missed: u64) {
    if stamps.len() < 2 {
        println!("no new messages");
        return;
    }
    let dts: Vec<f64> = stamps
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    let mean = dts.iter().sum::<f64>() / dts.len() as f64;
    let var = dts.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / dts.len() as f64;
    let min = dts.iter().cloned().fold(f64::INFINITY, f64::min);
    let max = dts.iter().cloned().fold(0.0, f64::max);
    println!(
        "average rate: {:.3} Hz\n\tmin: {:.4}s max: {:.4}s std dev: {:.5}s window: {} missed: {missed}",
        1.0 / mean,
        min,
        max,
        var.sqrt(),
        dts.len()
    );
}

pub fn watch(spec: &str, domain: Option<&str>, sensor: &str, mode: Mode) -> Result<()> {
    let (sensor, topic) = resolve(spec, sensor)?;
    let service = egoradar_types::topics::service_name(&sensor, &topic);
    let domain = domain_with(domain, &service)?;
    visit_topic(
        &topic,
        Watch {
            domain,
            sensor,
            mode,
        },
    )
    .context("unknown topic")?
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_captured_three_milliseconds_ago_is_three_milliseconds_old() {
        let now = 1_700_000_000_000_000_000;
        assert_eq!(
            message_age(now - 3_000_000, now),
            Some(Duration::from_millis(3))
        );
        assert_eq!(message_age(0, now), None, "no capture time: unknown");
        assert_eq!(
            message_age(now + 5, now),
            Some(Duration::ZERO),
            "clock skew"
        );
    }

    #[test]
    fn the_summary_reports_the_window_and_its_quantiles() {
        let mut s = AgeSummary::new();
        for ms in 1..=120 {
            s.push(Some(Duration::from_millis(ms)), 100);
        }
        s.push(None, 100);
        let text = s.summary(2);
        // Messages 21..=120 ms: mean 70.5 ms, p50 70 ms, p99 119 ms.
        assert!(text.starts_with("average delay: 0.0705s"), "{text}");
        assert!(text.contains("min: 0.0210s max: 0.1200s"), "{text}");
        assert!(
            text.contains("p50: 0.0700s p99: 0.1190s window: 100 missed: 2"),
            "{text}"
        );
    }
}
