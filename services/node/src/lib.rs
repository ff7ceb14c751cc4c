//! The node kit: iceoryx2 plumbing shared by every egoradar process.
//!
//! A topic is a publish-subscribe service `egoradar/<sensor>/<topic>` carrying a user header and
//! a slice of elements, paired with an event service of the same name: the publisher
//! `notify()`s after `send()`, subscribers sleep in a WaitSet on the event's listener.
//! Every pipeline runs in its own domain (iceoryx2 `global.prefix`).

mod health;
pub mod latency;
mod pubsub;
mod runner;
mod state;
mod wakeup;

pub use health::{mark_progress, Counters, HealthReporter};
pub use pubsub::{depth_of, Depth, TopicPublisher, TopicSubscriber};
pub use runner::{run_service, Ending, Input, Inputs, Service, TICK};
pub use state::{Checkpoint, STATE_DIR};
pub use wakeup::Wakeup;

use anyhow::{Context, Result};
use egoradar_types::topics::parse_service_name;
use iceoryx2::prelude::*;
// The prelude's `Service` trait, under another name: `Service` here is the runner's.
use iceoryx2::service::Service as _;
use std::time::Duration;

/// Environment variables the launcher sets for every child.
pub const ENV_DOMAIN: &str = "EGORADAR_DOMAIN";
pub const ENV_SENSOR: &str = "EGORADAR_SENSOR";
pub const ENV_PROCESS: &str = "EGORADAR_PROCESS";
pub const ENV_RUN_DIR: &str = "EGORADAR_RUN_DIR";
pub const ENV_READY_FILE: &str = "EGORADAR_READY_FILE";
pub const ENV_PACING: &str = "EGORADAR_PACING";
/// Set (`1`) for a process the launcher (re)starts once end of stream is flowing.
pub const ENV_DRAINING: &str = "EGORADAR_DRAINING";

/// The domain used when none is given: what tools see by default.
pub const DEFAULT_DOMAIN: &str = "egoradar_";

/// How stream topics deliver when a subscriber falls behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Live sensor: never wait; the oldest unread sample is overwritten (safe overflow) and
    /// the subscriber counts the gap.
    Live,
    /// Offline (simulation, replay): the publisher waits for the slowest subscriber, up to a
    /// deadline after which that subscriber's copy is dropped and counted, so a dead or
    /// stopped neighbour cannot hang the pipeline.
    Lossless { deadline: Duration },
}

impl Pacing {
    /// Long enough for a neighbour stopped for seconds (a debugger, SIGSTOP) to come back, or
    /// for the launcher to find it hung and restart it (a heartbeat timeout of 5 s): offline
    /// runs lose nothing to either. A dead neighbour is no wait at all: its port goes with it.
    pub const DEFAULT_LOSSLESS_DEADLINE: Duration = Duration::from_secs(10);

    pub fn parse(text: &str) -> Result<Self> {
        match text {
            "live" | "realtime" => Ok(Pacing::Live),
            "lossless" | "max" | "offline" => Ok(Pacing::Lossless {
                deadline: Self::DEFAULT_LOSSLESS_DEADLINE,
            }),
            other => anyhow::bail!("pacing `{other}`: expected `live` or `lossless`"),
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Pacing::Live => "live",
            Pacing::Lossless { .. } => "lossless",
        }
    }
    /// From `EGORADAR_PACING`, default lossless (every pipeline here is offline unless it
    /// reads a live sensor).
    pub fn from_env() -> Result<Self> {
        match std::env::var(ENV_PACING) {
            Ok(v) => Self::parse(&v),
            Err(_) => Ok(Pacing::Lossless {
                deadline: Self::DEFAULT_LOSSLESS_DEADLINE,
            }),
        }
    }
}

/// One pipeline's iceoryx2 domain.
#[derive(Debug, Clone)]
pub struct Domain {
    pub prefix: String,
    config: Config,
}

impl Domain {
    pub fn new(prefix: &str) -> Result<Self> {
        // iceoryx2 warns that no config file exists: the defaults are what we want.
        static QUIET: std::sync::Once = std::sync::Once::new();
        QUIET.call_once(|| set_log_level_from_env_or(LogLevel::Error));
        let mut config = Config::global_config().clone();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| {
            anyhow::anyhow!("domain `{prefix}` is not a valid file-name prefix: {e:?}")
        })?;
        Ok(Self {
            prefix: prefix.to_string(),
            config,
        })
    }

    /// The domain named by `EGORADAR_DOMAIN`, else the default.
    pub fn from_env() -> Result<Self> {
        Self::new(&std::env::var(ENV_DOMAIN).unwrap_or_else(|_| DEFAULT_DOMAIN.to_string()))
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node named after the process, in this domain. Termination signals are left to the
    /// WaitSet/node, which report them as results rather than killing the process.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>> {
        let node_name =
            NodeName::new(name).map_err(|e| anyhow::anyhow!("node name `{name}`: {e:?}"))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("cannot create iceoryx2 node `{name}`: {e:?}"))
    }

    /// Remove the resources of nodes whose process died; returns how many were cleaned.
    pub fn cleanup_dead_nodes(&self) -> usize {
        let mut cleaned = 0;
        let result = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                match view.try_remove_stale_resources() {
                    Ok(()) => cleaned += 1,
                    Err(e) => tracing::warn!("could not clean a dead node: {e:?}"),
                }
            }
            CallbackProgression::Continue
        });
        if let Err(e) = result {
            tracing::warn!("listing nodes of domain {} failed: {e:?}", self.prefix);
        }
        cleaned
    }

    /// Every egoradar publish-subscribe service of this domain.
    pub fn list_topics(&self) -> Result<Vec<TopicInfo>> {
        let mut out = Vec::new();
        ipc::Service::list(&self.config, |details| {
            let static_details = &details.static_details;
            if matches!(
                static_details.messaging_pattern(),
                iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(_)
            ) {
                let name = static_details.name().as_str().to_string();
                if let Some((sensor, topic)) = parse_service_name(&name) {
                    let ps = static_details.publish_subscribe();
                    let types = ps.message_type_details();
                    let nodes = details.dynamic_details.as_ref().map(|d| d.nodes.len()).unwrap_or(0);
                    out.push(TopicInfo {
                        service: name.clone(),
                        sensor: sensor.to_string(),
                        topic: topic.to_string(),
                        header_type: types.user_header.type_name().to_string(),
                        element_type: types.payload.type_name().to_string(),
                        nodes,
                    });
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| anyhow::anyhow!("cannot list services of domain {}: {e:?}", self.prefix))?;
        out.sort_by(|a, b| a.service.cmp(&b.service));
        Ok(out)
    }
}

/// A topic found in a domain.
#[derive(Debug, Clone)]
pub struct TopicInfo {
    pub service: String,
    pub sensor: String,
    pub topic: String,
    pub header_type: String,
    pub element_type: String,
    /// Nodes (processes) attached to the service.
    pub nodes: usize,
}

/// What every service process knows about where it runs, from the launcher's environment.
#[derive(Debug, Clone)]
pub struct ProcessContext {
    pub process: String,
    pub sensor: String,
    pub domain: Domain,
    pub pacing: Pacing,
    pub run_dir: std::path::PathBuf,
    /// Started once the pipeline was draining (a restart after end of stream began): an
    /// input nobody publishes any more will not end, so it is not waited for.
    pub started_draining: bool,
}

impl ProcessContext {
    pub fn from_env(default_process: &str) -> Result<Self> {
        Ok(Self {
            process: std::env::var(ENV_PROCESS).unwrap_or_else(|_| default_process.to_string()),
            sensor: std::env::var(ENV_SENSOR).unwrap_or_else(|_| "radar0".to_string()),
            domain: Domain::from_env()?,
            pacing: Pacing::from_env()?,
            run_dir: std::env::var(ENV_RUN_DIR)
                .map(Into::into)
                .unwrap_or_else(|_| std::path::PathBuf::from(".")),
            started_draining: std::env::var(ENV_DRAINING).is_ok_and(|v| v == "1"),
        })
    }

    /// Tell the launcher that this process's ports exist (touch the ready file).
    pub fn mark_ready(&self) -> Result<()> {
        if let Ok(path) = std::env::var(ENV_READY_FILE) {
            let path = std::path::PathBuf::from(path);
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            std::fs::write(&path, std::process::id().to_string())
                .with_context(|| format!("writing ready file {}", path.display()))?;
        }
        Ok(())
    }
}

/// Resident memory of this process that is not shared memory (`RssAnon` + `RssFile`), bytes.
pub fn private_resident_bytes() -> u64 {
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else {
        return 0;
    };
    status
        .lines()
        .filter(|l| l.starts_with("RssAnon:") || l.starts_with("RssFile:"))
        .filter_map(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        .sum::<u64>()
        * 1024
}

/// Nanoseconds since the Unix epoch (receive times, log times).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
