//! `egoradar topics list | hz | echo`: like `ros2 topic`, against any running pipeline.

use anyhow::{bail, Context, Result};
use egoradar_node::{Domain, TopicSubscriber, Wakeup};
use egoradar_types::msg::{flag_names, HasStream};
use egoradar_types::topics::{parse_service_name, visit_topic, Topic, TopicVisitor, ALL_TOPICS};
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
                }
                Ok(())
            })?;
            if let Mode::Hz { duration, .. } = self.mode {
                if last_print.elapsed() >= Duration::from_secs(1) {
                    last_print = Instant::now();
                    print_rate(&stamps, sub.missed());
                }
                done |= duration.is_some_and(|d| start.elapsed() >= d);
            }
            if done || sub.finished() {
                break;
            }
        }
        if let Mode::Hz { .. } = self.mode {
            print_rate(&stamps, sub.missed());
        }
        Ok(())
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
