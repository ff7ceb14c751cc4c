//! `egoradar launch FILE`: load the launch file, prepare the run directory and the iceoryx2
//! domain, and let the launcher library start and supervise the processes.

use crate::services::KNOWN_SERVICES;
use anyhow::{Context, Result};
use egoradar_launcher::{Hooks, RunOptions};
use egoradar_node::{Domain, ENV_PACING};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Cleans the resources of crashed processes out of the run's domain.
struct StaleCleanup(Domain);

impl Hooks for StaleCleanup {
    fn cleanup_stale_resources(&self) {
        let n = self.0.cleanup_dead_nodes();
        if n > 0 {
            tracing::info!(
                "removed the iceoryx2 resources of {n} dead node(s) in {}",
                self.0.prefix
            );
        }
    }
}

pub fn launch(
    file: &Path,
    run_dir: Option<PathBuf>,
    overrides: &[String],
    domain: Option<String>,
) -> Result<()> {
    let launch = egoradar_launcher::load_launch(file, overrides, KNOWN_SERVICES)?;
    for p in &launch.processes {
        crate::services::validate(&p.service, &p.config)
            .with_context(|| format!("{}: process `{}`", file.display(), p.name))?;
    }
    // Offline inputs (simulation, replay) pace losslessly unless the capture says otherwise;
    // every child inherits the choice so all open the services alike.
    let pacing = launch
        .processes
        .iter()
        .find(|p| p.service == "capture")
        .and_then(|p| p.config.get("pacing"))
        .and_then(|v| v.as_str())
        .unwrap_or("lossless");
    egoradar_node::Pacing::parse(pacing).context("capture.pacing")?;
    std::env::set_var(ENV_PACING, pacing);

    let domain = domain.unwrap_or_else(|| format!("egr{}_", std::process::id()));
    let run_dir = match run_dir {
        Some(d) => d,
        None => egoradar_launcher::default_run_dir(&std::env::current_dir()?, &launch.name),
    };
    let program = std::env::current_exe().context("locating the egoradar executable")?;
    let hooks = StaleCleanup(Domain::new(&domain)?);
    tracing::info!(
        "launch {} in {} (domain {domain})",
        launch.name,
        run_dir.display()
    );
    let mut options = RunOptions::new(&run_dir, program, domain);
    // The first start of a release build's simulator may take a while on two cores.
    options.ready_timeout = Duration::from_secs(60);
    let outcome = egoradar_launcher::run(&launch, options, &hooks)?;
    println!("{}", run_dir.display());
    match outcome.exit_code() {
        0 => Ok(()),
        code => {
            eprintln!(
                "egoradar: run {:?}; see {}/logs and run_summary.json",
                outcome.result,
                run_dir.display()
            );
            std::process::exit(code)
        }
    }
}
