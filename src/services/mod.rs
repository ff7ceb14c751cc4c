//! Service entry points: each wires one library to its topics and runs as its own process
//! (`egoradar service <name> --config FILE`, started by the launcher).

mod capture;
mod recorder;

use anyhow::{bail, Context, Result};
use std::path::Path;

/// Services this executable can run; launch files may name only these.
pub const KNOWN_SERVICES: &[&str] = &["capture", "recorder"];

pub fn run(name: &str, config: &Path) -> Result<()> {
    let text = std::fs::read_to_string(config)
        .with_context(|| format!("reading service configuration {}", config.display()))?;
    let table: toml::Table = toml::from_str(&text)
        .with_context(|| format!("parsing service configuration {}", config.display()))?;
    match name {
        "capture" => capture::run(capture::parse(table)?),
        "recorder" => recorder::run(recorder::parse(table)?),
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
        "recorder" => recorder::parse(section.clone()).map(drop),
        other => bail!(
            "unknown service `{other}` (known: {})",
            KNOWN_SERVICES.join(", ")
        ),
    }
}

/// Take an optional string key out of a configuration table.
fn take_string(table: &mut toml::Table, key: &str) -> Result<Option<String>> {
    match table.remove(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(other) => bail!("`{key}` must be a string, found {}", other.type_str()),
    }
}
