//! `egoradar launch FILE`: load the launch file, prepare the run directory and the iceoryx2
//! domain, and let the launcher library start and supervise the processes.

use crate::services::KNOWN_SERVICES;
use anyhow::{anyhow, Context, Result};
use egoradar_launcher::{Hooks, RunOptions};
use egoradar_node::{Domain, Pacing, TopicSubscriber, Wakeup, ENV_PACING};
use egoradar_types::msg::{name32, Name32};
use egoradar_types::topics::Health;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the launcher asks of the run's domain: cleaning the resources of crashed processes out
/// of it, and when each process last reported its health.
struct DomainHooks {
    domain: Domain,
    health: HealthWatch,
}

impl Hooks for DomainHooks {
    fn cleanup_stale_resources(&self) {
        let n = self.domain.cleanup_dead_nodes();
        if n > 0 {
            tracing::info!(
                "removed the iceoryx2 resources of {n} dead node(s) in {}",
                self.domain.prefix
            );
        }
    }

    fn last_heartbeat(&self, process: &str, pid: u32) -> Option<Instant> {
        self.health.last_report(process, pid)
    }
}

/// A report older than this is from a process long gone; forgotten.
const FORGET_AFTER: Duration = Duration::from_secs(600);
/// How often the watch looks for a stop request when no report arrives.
const WATCH_WAKE: Duration = Duration::from_millis(200);
/// Pause before the watch subscribes again after losing the topic.
const WATCH_RETRY: Duration = Duration::from_millis(500);

#[derive(Default)]
struct Reports {
    /// Per pid: the process name and when its latest report arrived. Keyed by pid so that a
    /// late report of a killed instance is not taken for its restart's.
    latest: HashMap<u32, (Name32, Instant)>,
    /// The watch cannot receive at the moment (it is subscribing again).
    outage: bool,
}

/// A thread subscribed to `egoradar/<sensor>/health` that notes when each process's latest
/// report arrived.
///
/// While the watch itself cannot receive (it lost the topic and is subscribing again, or its
/// thread ended), a process it has heard from counts as reporting now: a fault of the watch must
/// not get the whole pipeline killed as hung.
struct HealthWatch {
    reports: Arc<Mutex<Reports>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl HealthWatch {
    /// Subscribes before returning, so no process's first report is missed.
    fn start(domain: &Domain, sensor: &str) -> Result<Self> {
        let reports = Arc::new(Mutex::new(Reports::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let (domain, sensor) = (domain.clone(), sensor.to_owned());
        let (shared, flag) = (Arc::clone(&reports), Arc::clone(&stop));
        // iceoryx2 installs its own handlers for SIGINT, SIGTERM, SIGTSTP... the first time a
        // WaitSet waits (the watch does once before it says it is ready); the launcher keeps
        // its own, and the default disposition of the rest.
        let thread = egoradar_launcher::keep_signal_dispositions(|| -> Result<JoinHandle<()>> {
            let thread = std::thread::Builder::new()
                .name("health-watch".into())
                .spawn(move || watch(&domain, &sensor, &shared, &flag, ready_tx))
                .context("starting the health watch")?;
            match ready_rx.recv() {
                Ok(Ok(())) => Ok(thread),
                Ok(Err(e)) => Err(e),
                Err(_) => Err(anyhow!("the health watch ended before it subscribed")),
            }
        })
        .context("watching the health topic for hung processes")?;
        Ok(Self {
            reports,
            stop,
            thread: Some(thread),
        })
    }

    fn last_report(&self, process: &str, pid: u32) -> Option<Instant> {
        let reports = self.reports.lock().unwrap_or_else(|e| e.into_inner());
        let at = reports
            .latest
            .get(&pid)
            .filter(|(name, _)| *name == name32(process))
            .map(|&(_, at)| at)?;
        let blind = reports.outage || self.thread.as_ref().is_none_or(|t| t.is_finished());
        Some(if blind { Instant::now() } else { at })
    }
}

impl Drop for HealthWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The watch thread: subscribes (telling `ready` how that went the first time), receives until
/// `stop`, and subscribes again whenever receiving fails.
fn watch(
    domain: &Domain,
    sensor: &str,
    reports: &Mutex<Reports>,
    stop: &AtomicBool,
    ready: mpsc::Sender<Result<()>>,
) {
    let mut ready = Some(ready);
    while !stop.load(Ordering::SeqCst) {
        let Err(e) = receive(domain, sensor, reports, stop, &mut ready) else {
            return;
        };
        if let Some(ready) = ready.take() {
            let _ = ready.send(Err(e));
            return;
        }
        let mut r = reports.lock().unwrap_or_else(|e| e.into_inner());
        if !r.outage {
            r.outage = true;
            tracing::warn!(
                "health watch: {e:#}; subscribing again (meanwhile no process is taken for hung)"
            );
        }
        drop(r);
        std::thread::sleep(WATCH_RETRY);
    }
}

fn receive(
    domain: &Domain,
    sensor: &str,
    reports: &Mutex<Reports>,
    stop: &AtomicBool,
    ready: &mut Option<mpsc::Sender<Result<()>>>,
) -> Result<()> {
    let node = domain.node("launcher")?;
    // Health is lossy whatever the pipeline's pacing: every participant opens it alike.
    let sub = TopicSubscriber::<Health>::new(&node, sensor, Pacing::Live)?;
    let wakeup = Wakeup::new()?;
    let _guards = wakeup.attach(&[sub.listener()])?;
    wakeup.wait(Duration::ZERO)?;
    if let Some(ready) = ready.take() {
        let _ = ready.send(Ok(()));
    }
    {
        let mut r = reports.lock().unwrap_or_else(|e| e.into_inner());
        if r.outage {
            r.outage = false;
            tracing::info!("health watch: receiving again");
        }
    }
    while !stop.load(Ordering::SeqCst) {
        // Termination signals are the launcher's business, not this thread's.
        wakeup.wait(WATCH_WAKE)?;
        let now = Instant::now();
        let mut r = reports.lock().unwrap_or_else(|e| e.into_inner());
        // Draining also answers a new publisher's hello, which it waits for.
        sub.drain(|h, _| {
            r.latest.insert(h.pid, (h.process, now));
            Ok(())
        })?;
        r.latest
            .retain(|_, (_, at)| now.duration_since(*at) < FORGET_AFTER);
    }
    Ok(())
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
    let domain_handle = Domain::new(&domain)?;
    // Whatever a crashed run left in this domain must not stand in the watch's way.
    domain_handle.cleanup_dead_nodes();
    let health = HealthWatch::start(&domain_handle, &launch.sensor)?;
    let hooks = DomainHooks {
        domain: domain_handle,
        health,
    };
    tracing::info!(
        "launch {} in {} (domain {domain})",
        launch.name,
        run_dir.display()
    );
    let mut options = RunOptions::new(&run_dir, program, domain);
    // The first start of a release build's simulator may take a while on two cores.
    options.ready_timeout = Duration::from_secs(60);
    let outcome = egoradar_launcher::run(&launch, options, &hooks)?;
    // Unsubscribed and its node gone before a failing run exits without unwinding.
    drop(hooks);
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
