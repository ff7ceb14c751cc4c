//! bridge: selected topics to Zenoh (`services/bridge`), so that poses leave the machine. Each
//! message is put byte for byte on `egoradar/<sensor>/<topic>`, its layout named in the encoding
//! and the attachment. Off unless a launch file turns it on; then it listens on loopback unless
//! told otherwise.
//!
//! It never holds the pipeline up: Zenoh drops what a slow network peer cannot take (counted
//! per topic on health), and draining a topic is a copy into a put. It ends when the streams it
//! bridges have ended (a topic no process of this pipeline publishes, such as loop closures
//! without an optimiser, is not waited for). Its first start takes the topics' history, so a
//! bridge started late still forwards the recent past; a restarted bridge takes only what is new,
//! so remote peers see a gap in the sequence numbers, never a message twice.

use anyhow::{anyhow, Context, Result};
use egoradar_bridge::{Bridge, BridgeConfig, Layout, OutletId};
use egoradar_node::{
    run_service, Checkpoint, Counters, Ending, Input, Inputs, ProcessContext, Service,
    TopicSubscriber,
};
use egoradar_recorder::{element_bytes, header_bytes};
use egoradar_types::topics::{visit_topic, Delivery, Health, Topic, TopicVisitor, ALL_TOPICS};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

pub struct Settings {
    config: BridgeConfig,
}

pub fn parse(section: toml::Table) -> Result<Settings> {
    let config = BridgeConfig::from_table(section).context("bridge configuration")?;
    Ok(Settings { config })
}

/// One bridged topic, type-erased so the bridge can hold any set of them.
trait Bridged: Input {
    /// Put every pending message on Zenoh.
    fn forward(&self, bridge: &mut Bridge) -> Result<()>;
    /// Whether the bridge runs until this topic ends.
    fn awaits_end(&self) -> bool;
}

struct BridgedTopic<T: Topic> {
    sub: TopicSubscriber<T>,
    outlet: OutletId,
    /// Messages Zenoh refused or failed, logged for the first few.
    failures: Cell<u64>,
}

impl<T: Topic> Counters for BridgedTopic<T> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.sub.counters(out);
    }
}

impl<T: Topic> Input for BridgedTopic<T> {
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

impl<T: Topic> Bridged for BridgedTopic<T> {
    fn forward(&self, bridge: &mut Bridge) -> Result<()> {
        self.sub.drain(|h, elems| {
            let header = header_bytes::<T>(h)?;
            let elements = element_bytes::<T>(elems)?;
            if let Err(e) = bridge.publish(self.outlet, header, elements, elems.len()) {
                // Counted by the bridge (zenoh_errors, zenoh_refused); the pipeline goes on.
                let n = self.failures.get() + 1;
                self.failures.set(n);
                if n <= 5 || n.is_power_of_two() {
                    tracing::warn!("{}: message not bridged ({n} so far): {e}", T::NAME);
                }
            }
            Ok(())
        })?;
        Ok(())
    }
    fn awaits_end(&self) -> bool {
        // Latched topics and health have no end: every process publishes health.
        T::DELIVERY == Delivery::Stream && T::NAME != Health::NAME
    }
}

struct Subscribe<'a> {
    node: &'a Node<ipc::Service>,
    ctx: &'a ProcessContext,
    bridge: &'a mut Bridge,
    restarted: bool,
}

impl TopicVisitor for Subscribe<'_> {
    type Output = Result<Box<dyn Bridged>>;
    fn visit<T: Topic>(self) -> Self::Output {
        let sub = if self.restarted {
            // What the first instance forwarded must not go out twice.
            TopicSubscriber::<T>::from_now_on(self.node, &self.ctx.sensor, self.ctx.pacing)?
        } else {
            TopicSubscriber::<T>::new(self.node, &self.ctx.sensor, self.ctx.pacing)?
        };
        let outlet = self.bridge.add(&self.ctx.sensor, Layout::of::<T>())?;
        Ok(Box::new(BridgedTopic {
            sub,
            outlet,
            failures: Cell::new(0),
        }))
    }
}

/// The checkpoint only tells a restart from the first start.
#[derive(serde::Serialize, serde::Deserialize)]
struct Starts {
    starts: u64,
}

pub fn run(settings: Settings) -> Result<()> {
    let ctx = ProcessContext::from_env("bridge")?;
    let config = settings.config;
    let checkpoint = Checkpoint::new(&ctx.run_dir, &ctx.process);
    let starts = checkpoint.load::<Starts>()?.map_or(0, |s| s.starts);
    checkpoint.save(&Starts { starts: starts + 1 })?;
    let restarted = starts > 0;
    if config.bridges_cubes() {
        tracing::warn!("bridging the raw cubes: megabytes per frame over the network");
    }
    let exposed = config.non_loopback_listen();
    if !exposed.is_empty() {
        tracing::warn!(
            "listening beyond loopback ({}): other machines can reach the bridge",
            exposed.join(", ")
        );
    }
    let mut bridge = Bridge::open(&config)?;
    let node = ctx.domain.node(&ctx.process)?;
    let mut bridged = Vec::new();
    for topic in &config.topics {
        let b = visit_topic(
            topic,
            Subscribe {
                node: &node,
                ctx: &ctx,
                bridge: &mut bridge,
                restarted,
            },
        )
        .ok_or_else(|| anyhow!("unknown topic `{topic}` (known: {})", ALL_TOPICS.join(", ")))??;
        bridged.push(b);
    }
    tracing::info!(
        "bridging {} of {} to Zenoh ({}){}",
        config.topics.join(", "),
        ctx.sensor,
        config.summary(),
        if restarted {
            ", restarted: from now on"
        } else {
            ""
        }
    );
    if config.wait_for_subscribers_s > 0.0 && !restarted {
        let wait = Duration::from_secs_f64(config.wait_for_subscribers_s);
        // The first topic listed: the one a consumer must not miss the start of.
        let first = &config.topics[0];
        if bridge.wait_for_subscribers(0, wait) {
            tracing::info!("a Zenoh subscriber to {first} is there");
        } else {
            tracing::warn!("no Zenoh subscriber to {first} within {wait:?}: going on without one");
        }
    }
    let inputs = bridged.iter().fold(Inputs::new(), |inputs, b| {
        if b.awaits_end() {
            inputs.stream(b.as_ref())
        } else {
            inputs.optional(b.as_ref())
        }
    });
    let mut forwarding = Forwarding {
        bridged: &bridged,
        bridge: Some(bridge),
        final_counters: Vec::new(),
    };
    run_service(&ctx, &node, inputs, &mut forwarding)?;
    Ok(())
}

struct Forwarding<'a> {
    bridged: &'a [Box<dyn Bridged>],
    /// Until the session is closed.
    bridge: Option<Bridge>,
    /// The bridge's counters when it closed, for the last health report.
    final_counters: Vec<(String, u64)>,
}

impl Service for Forwarding<'_> {
    fn on_wake(&mut self) -> Result<()> {
        let Some(bridge) = self.bridge.as_mut() else {
            return Ok(());
        };
        for b in self.bridged {
            b.forward(bridge)?;
        }
        Ok(())
    }

    fn finish(&mut self, why: Ending) -> Result<()> {
        let Some(bridge) = self.bridge.take() else {
            return Ok(());
        };
        bridge.counters(&mut self.final_counters);
        let sent: u64 = self
            .final_counters
            .iter()
            .filter(|(k, _)| k.ends_with(".zenoh_sent"))
            .map(|(_, v)| v)
            .sum();
        tracing::info!("{why:?}: {sent} messages bridged; closing the Zenoh session");
        bridge.close()?;
        Ok(())
    }
}

impl Counters for Forwarding<'_> {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        match &self.bridge {
            Some(b) => b.counters(out),
            None => out.extend(self.final_counters.iter().cloned()),
        }
    }
}
