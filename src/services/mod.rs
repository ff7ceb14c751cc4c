//! Service entry points: each wires one library to its topics and runs as its own process
//! (`egoradar service <name> --config FILE`, started by the launcher).

mod bridge;
pub mod capture;
mod dsp;
mod evaluator;
mod matcher;
mod optimiser;
mod recorder;
pub mod replay;
mod tracker;

use anyhow::{bail, Context, Result};
use egoradar_node::{Checkpoint, Counters, Input, ProcessContext, TopicSubscriber};
use egoradar_types::topics::RadarConfigTopic;
use egoradar_types::RadarConfig;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::cell::RefCell;
use std::path::Path;

/// Services this executable can run; launch files may name only these.
pub const KNOWN_SERVICES: &[&str] = &[
    "capture",
    "dsp",
    "tracker",
    "matcher",
    "optimiser",
    "evaluator",
    "recorder",
    "bridge",
];

pub fn run(name: &str, config: &Path) -> Result<()> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("reading service configuration {}", config.display()))?;
    let table: toml::Table = toml::from_str(&text)
        .with_context(|| format!("parsing service configuration {}", config.display()))?;
    match name {
        "capture" => capture::run(capture::parse(table)?),
        "dsp" => dsp::run(dsp::parse(table)?),
        "tracker" => tracker::run(tracker::parse(table)?),
        "matcher" => matcher::run(matcher::parse(table)?),
        "evaluator" => evaluator::run(evaluator::parse(table)?),
        "optimiser" => optimiser::run(optimiser::parse(table)?),
        "recorder" => recorder::run(recorder::parse(table)?),
        "bridge" => bridge::run(bridge::parse(table)?),
        other => bail!(
            "unknown service `{other}` (known: {})",
            KNOWN_SERVICES.join(", ")
        ),
    }
}

/// Parse and validate a service's section without running it, so that a launch refuses a
/// bad configuration before it starts anything.
pub fn validate(name: &str, section: &toml::Table) -> Result<()> {
    match name {
        "capture" => capture::parse(section.clone()).map(drop),
        "dsp" => dsp::parse(section.clone()).map(drop),
        "tracker" => tracker::parse(section.clone()).map(drop),
        "matcher" => matcher::parse(section.clone()).map(drop),
        "evaluator" => evaluator::parse(section.clone()).map(drop),
        "optimiser" => optimiser::parse(section.clone()).map(drop),
        "recorder" => recorder::parse(section.clone()).map(drop),
        "bridge" => bridge::parse(section.clone()).map(drop),
        other => bail!(
            "unknown service `{other}` (known: {})",
            KNOWN_SERVICES.join(", ")
        ),
    }
}

/// `base` with the keys of `overrides` laid over it (tables merge key by key), e.g. defaults
/// derived from the radar under a launch file's section.
pub fn overlay<T: serde::Serialize + serde::de::DeserializeOwned>(
    base: &T,
    overrides: &toml::Table,
) -> Result<T> {
    let mut table = toml::Table::try_from(base).context("serialising defaults")?;
    egoradar_types::config::merge_toml(&mut table, overrides);
    Ok(table.try_into()?)
}

/// Take an optional string key out of a configuration table.
fn take_string(table: &mut toml::Table, key: &str) -> Result<Option<String>> {
    match table.remove(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(other) => bail!("`{key}` must be a string, found {}", other.type_str()),
    }
}

/// Follows the latched radar configuration topic: yields a configuration when a new one
/// (a different id) arrives. A configuration that fails to parse is logged and counted.
///
/// The last one yielded is kept in the process's checkpoint (`state/<process>.radar.json`), and
/// a restarted process is handed it first: in lossless pacing the capture cannot refresh the
/// latched configuration for a new subscriber while it waits for that restarted consumer to
/// make room, so without it the inputs of the restart's gap would find no configuration.
pub struct RadarConfigWatch {
    sub: TopicSubscriber<RadarConfigTopic>,
    current: RefCell<Option<u64>>,
    checkpoint: Checkpoint,
    /// From the checkpoint, until the first poll hands it over.
    resumed: RefCell<Option<RadarConfig>>,
}

/// A configuration as the checkpoint keeps it, with its id (one that no longer hashes to it is
/// not used).
#[derive(serde::Serialize, serde::Deserialize)]
struct RadarCheckpoint {
    radar: RadarConfig,
    id: u64,
}

impl RadarConfigWatch {
    pub fn new(node: &Node<ipc::Service>, ctx: &ProcessContext) -> Result<Self> {
        let checkpoint = Checkpoint::new(&ctx.run_dir, &format!("{}.radar", ctx.process));
        let resumed = match checkpoint.load::<RadarCheckpoint>() {
            Ok(Some(cp)) if cp.radar.id() == cp.id => {
                tracing::info!(
                    "resuming with the radar configuration {} ({:016x}) of the checkpoint",
                    cp.radar.name,
                    cp.id
                );
                Some(cp.radar)
            }
            Ok(Some(_)) => {
                tracing::warn!(
                    "the checkpoint's radar configuration does not match its id: not used"
                );
                None
            }
            Ok(None) => None,
            Err(e) => {
                tracing::warn!("{e:#}: waiting for the radar configuration instead");
                None
            }
        };
        Ok(Self {
            // Latched topics always overflow safely, whatever the pipeline's pacing.
            sub: TopicSubscriber::new(node, &ctx.sensor, egoradar_node::Pacing::Live)?,
            current: RefCell::new(None),
            checkpoint,
            resumed: RefCell::new(resumed),
        })
    }

    /// The newest configuration, if it differs from the last one returned.
    pub fn poll(&self) -> Result<Option<RadarConfig>> {
        let mut newest = self.resumed.borrow_mut().take();
        if let Some(r) = &newest {
            *self.current.borrow_mut() = Some(r.id());
        }
        self.sub.drain(|h, bytes| {
            if Some(h.config_id) == *self.current.borrow() {
                return Ok(());
            }
            match std::str::from_utf8(bytes)
                .map_err(anyhow::Error::from)
                .and_then(|t| Ok(RadarConfig::from_toml(t)?))
            {
                Ok(cfg) => {
                    *self.current.borrow_mut() = Some(h.config_id);
                    let id = cfg.id();
                    self.checkpoint.save(&RadarCheckpoint {
                        radar: cfg.clone(),
                        id,
                    })?;
                    newest = Some(cfg);
                }
                Err(e) => {
                    tracing::error!("ignoring a radar configuration that does not parse: {e:#}")
                }
            }
            Ok(())
        })?;
        Ok(newest)
    }
}

impl Counters for RadarConfigWatch {
    fn counters(&self, out: &mut Vec<(String, u64)>) {
        self.sub.counters(out);
    }
}

impl Input for RadarConfigWatch {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    /// The configuration is latched, it never ends.
    fn finished(&self) -> bool {
        false
    }
    fn name(&self) -> &str {
        self.sub.service_name()
    }
}
