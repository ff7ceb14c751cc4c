//! The supervisor: starts the processes of a launch file in order, waits for
//! their ready files, restarts the ones that fail or hang, and stops everything
//! in reverse order.
//!
//! It is a single-threaded loop that polls `waitpid` (through
//! `Child::try_wait`), the ready files and the heartbeats
//! ([`Hooks::last_heartbeat`]) every [`POLL`]: cheap, no busy loop, and no
//! signal-safety concerns beyond the flag set by the signal handler.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use nix::sys::signal::{self, killpg, SaFlags, SigAction, SigHandler, SigSet, Signal};
use nix::unistd::Pid;
use serde::Serialize;

use crate::domain_registry::{self, DomainEntry, RegisterError, Registration};
use crate::error::LaunchError;
use crate::launch::{LaunchFile, ProcessSpec, RestartMode};
use crate::utc;

/// Supervision tick: how often children are reaped and ready files checked.
pub const POLL: Duration = Duration::from_millis(20);
/// A process that ran at least this long before failing starts a new series of
/// restarts: its next backoff is `backoff_initial` again.
pub const STABLE_RUN: Duration = Duration::from_secs(10);

/// Calls from the supervisor into its caller.
pub trait Hooks {
    /// Removes iceoryx2 resources of dead nodes in the run's domain. Called once
    /// before anything starts and after every crash (before the restart).
    fn cleanup_stale_resources(&self);

    /// When the latest health report (heartbeat) of process `process` running as
    /// `pid` arrived, if one has. Asked every [`POLL`] for each running process,
    /// so it should be cheap. `None` for every process (the default) turns hung
    /// detection off: a process is only watched once it has been heard from (see
    /// the crate documentation).
    fn last_heartbeat(&self, process: &str, pid: u32) -> Option<Instant> {
        let _ = (process, pid);
        None
    }
}

/// [`Hooks`] that do nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoHooks;

impl Hooks for NoHooks {
    fn cleanup_stale_resources(&self) {}
}

/// Requests a stop from another thread, like SIGINT does: the first request
/// stops cleanly (SIGTERM, then SIGKILL after `stop_timeout_s`), the second
/// kills at once.
#[derive(Debug, Clone, Default)]
pub struct StopHandle(Arc<AtomicUsize>);

impl StopHandle {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn request_stop(&self) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }

    /// Number of stop requests so far.
    pub fn requests(&self) -> usize {
        self.0.load(Ordering::SeqCst)
    }
}

/// How to run a launch file.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Created if missing; see [`default_run_dir`].
    pub run_dir: PathBuf,
    /// The `egoradar` executable; children run `<program> service <service> --config <file>`.
    pub program: PathBuf,
    /// iceoryx2 prefix of this run (`EGORADAR_DOMAIN`).
    pub domain: String,
    /// How long a process that is waited on may take to create its ready file.
    pub ready_timeout: Duration,
    /// Programmatic stop (tests, embedding).
    pub stop: StopHandle,
    /// Install SIGINT/SIGTERM handlers for the duration of the run (the CLI
    /// wants this; tests and embedders use [`RunOptions::stop`] instead).
    pub handle_signals: bool,
    /// Domain registry directory; `None` means [`domain_registry::registry_dir`].
    pub registry_dir: Option<PathBuf>,
}

impl RunOptions {
    /// Options with a 30 s ready timeout, signal handling on, the default registry.
    pub fn new(
        run_dir: impl Into<PathBuf>,
        program: impl Into<PathBuf>,
        domain: impl Into<String>,
    ) -> Self {
        RunOptions {
            run_dir: run_dir.into(),
            program: program.into(),
            domain: domain.into(),
            ready_timeout: Duration::from_secs(30),
            stop: StopHandle::new(),
            handle_signals: true,
            registry_dir: None,
        }
    }
}

/// `<repo_or_cwd>/recordings/<name>-<UTC YYYYmmddTHHMMSSZ>`, with `-2`, `-3`...
/// appended if a run of the same name started in the same second.
pub fn default_run_dir(repo_or_cwd: &Path, name: &str) -> PathBuf {
    let base = repo_or_cwd
        .join("recordings")
        .join(format!("{name}-{}", utc::compact(SystemTime::now())));
    if !base.exists() {
        return base;
    }
    let mut n = 2u32;
    loop {
        let candidate = PathBuf::from(format!("{}-{n}", base.display()));
        if !candidate.exists() || n == u32::MAX {
            return candidate;
        }
        n += 1;
    }
}

/// How one process instance ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ExitRecord {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub code: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signal: Option<i32>,
    /// It ended because the launcher was stopping the run.
    pub stopped_by_launcher: bool,
    /// How long this instance ran.
    pub runtime_ms: u64,
    /// The launcher killed it (SIGKILL) as hung: its health reports had stopped.
    pub hung: bool,
    /// For a hung instance: how long it had been without a health report.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heartbeat_silence_ms: Option<u64>,
}

impl ExitRecord {
    fn describe(&self) -> String {
        let status = match (self.code, self.signal) {
            (Some(c), _) => format!("exit code {c}"),
            (None, Some(s)) => format!("signal {s} ({})", signal_name(s)),
            (None, None) => "unknown status".to_owned(),
        };
        match self.heartbeat_silence_ms {
            Some(ms) if self.hung => format!(
                "{status}, killed as hung after {:.1} s without a health report",
                ms as f64 / 1000.0
            ),
            _ => status,
        }
    }

    pub fn success(&self) -> bool {
        self.code == Some(0)
    }
}

/// Where a process ended up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FinalState {
    /// Never started (the run ended first).
    NotStarted,
    /// Exited 0 and stayed finished.
    Finished,
    /// Failed for good (the run's failure).
    Failed,
    /// Stopped by the launcher.
    Stopped,
}

/// Per-process part of the outcome and of `run_summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessReport {
    pub name: String,
    pub service: String,
    pub starts: u32,
    pub restarts: u32,
    pub exits: Vec<ExitRecord>,
    /// Instances killed as hung (health reports stopped); each is also in `exits`
    /// with `hung: true`.
    pub hung_kills: u32,
    /// Backoff delay applied before each restart, in seconds.
    pub backoff_s: Vec<f64>,
    pub final_state: FinalState,
}

/// Why a run failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FailureReason {
    /// Failed with restarts exhausted (or with policy `never`).
    Exited { status: String, restarts: u32 },
    /// Its health reports stopped (killed as hung) with restarts exhausted (or
    /// with policy `never`).
    Hung { silence: Duration, restarts: u32 },
    /// Did not create its ready file in time.
    ReadyTimeout { timeout: Duration },
    /// Still running its `drain_timeout` after the pipeline began draining.
    DrainTimeout { timeout: Duration },
    /// Could not be started at all.
    Spawn { message: String },
    /// The operating system failed us while supervising it.
    Supervision { message: String },
}

impl std::fmt::Display for FailureReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FailureReason::Exited { status, restarts } => {
                write!(
                    f,
                    "exited with {status} after {restarts} restart(s), no restart left"
                )
            }
            FailureReason::Hung { silence, restarts } => write!(
                f,
                "hung: no health report for {:.1} s, killed after {restarts} restart(s), no restart left",
                silence.as_secs_f64()
            ),
            FailureReason::ReadyTimeout { timeout } => write!(
                f,
                "not ready after {:.1} s (no ready file)",
                timeout.as_secs_f64()
            ),
            FailureReason::DrainTimeout { timeout } => write!(
                f,
                "still running {:.1} s after the pipeline began draining (an end of stream that never came?)",
                timeout.as_secs_f64()
            ),
            FailureReason::Spawn { message } => write!(f, "could not be started: {message}"),
            FailureReason::Supervision { message } => write!(f, "supervision failed: {message}"),
        }
    }
}

/// How the run as a whole ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunResult {
    /// Every process exited 0.
    Success,
    /// A process failed for good; everything else was stopped.
    Failed {
        process: String,
        reason: FailureReason,
    },
    /// Stopped on request: by SIGINT/SIGTERM (`signal`), or by a [`StopHandle`].
    Stopped { signal: Option<i32> },
}

/// What [`run`] returns once every child is gone.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    pub result: RunResult,
    /// In start order.
    pub processes: Vec<ProcessReport>,
    pub run_dir: PathBuf,
    pub duration: Duration,
}

impl RunOutcome {
    pub fn success(&self) -> bool {
        self.result == RunResult::Success
    }

    /// Exit code for the CLI: 0 success, 1 failure, 128+signal when stopped by a
    /// signal, 0 when stopped through a [`StopHandle`].
    pub fn exit_code(&self) -> i32 {
        match self.result {
            RunResult::Success => 0,
            RunResult::Failed { .. } => 1,
            RunResult::Stopped { signal: Some(s) } => 128 + s,
            RunResult::Stopped { signal: None } => 0,
        }
    }

    pub fn process(&self, name: &str) -> Option<&ProcessReport> {
        self.processes.iter().find(|p| p.name == name)
    }
}

// ------------------------------------------------------------------ signals

static SIGNALS: AtomicUsize = AtomicUsize::new(0);
static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: nix::libc::c_int) {
    // Async-signal-safe: two atomic stores, nothing else.
    LAST_SIGNAL.store(sig, Ordering::SeqCst);
    SIGNALS.fetch_add(1, Ordering::SeqCst);
}

/// Installed handlers, shared by concurrent runs: the first installs, the last
/// restores the previous dispositions.
struct SignalState {
    users: usize,
    previous: Vec<(Signal, SigAction)>,
}

static SIGNAL_STATE: Mutex<SignalState> = Mutex::new(SignalState {
    users: 0,
    previous: Vec::new(),
});

struct SignalGuard;

impl SignalGuard {
    fn install() -> Result<Self, LaunchError> {
        let mut state = SIGNAL_STATE.lock().unwrap_or_else(|e| e.into_inner());
        if state.users == 0 {
            let action = SigAction::new(
                SigHandler::Handler(on_signal),
                SaFlags::SA_RESTART,
                SigSet::empty(),
            );
            for sig in [Signal::SIGINT, Signal::SIGTERM] {
                // SAFETY: the handler only touches atomics.
                match unsafe { signal::sigaction(sig, &action) } {
                    Ok(old) => state.previous.push((sig, old)),
                    Err(e) => {
                        restore(&mut state);
                        return Err(LaunchError::io(
                            format!("cannot install a {sig} handler"),
                            std::io::Error::from(e),
                        ));
                    }
                }
            }
        }
        state.users += 1;
        Ok(SignalGuard)
    }
}

fn restore(state: &mut SignalState) {
    for (sig, old) in state.previous.drain(..) {
        // SAFETY: reinstating the disposition that was there before.
        let _ = unsafe { signal::sigaction(sig, &old) };
    }
}

impl Drop for SignalGuard {
    fn drop(&mut self) {
        let mut state = SIGNAL_STATE.lock().unwrap_or_else(|e| e.into_inner());
        state.users = state.users.saturating_sub(1);
        if state.users == 0 {
            restore(&mut state);
        }
    }
}

/// Runs `f`, then puts every signal's disposition back as it was before.
///
/// For setting up a library that installs handlers of its own on first use:
/// iceoryx2 does (SIGINT, SIGTERM, SIGTSTP, SIGCONT, SIGUSR1 and more, the first
/// time a WaitSet waits or shared memory is zeroed), which would take Ctrl-C
/// away from the launcher's own handlers (or from the default). Call it before
/// [`run`], around the first use (e.g. the health watch's first wait), from the
/// thread that starts the run; the library's handlers are installed once only.
pub fn keep_signal_dispositions<R>(f: impl FnOnce() -> R) -> R {
    use nix::libc;
    let signals: Vec<libc::c_int> = (1..libc::SIGRTMIN())
        .filter(|&s| s != libc::SIGKILL && s != libc::SIGSTOP)
        .collect();
    let mut saved: Vec<(libc::c_int, libc::sigaction)> = Vec::with_capacity(signals.len());
    for &sig in &signals {
        // SAFETY: a query (null new action) into a zeroed struct of the right type.
        unsafe {
            let mut old: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(sig, std::ptr::null(), &mut old) == 0 {
                saved.push((sig, old));
            }
        }
    }
    let out = f();
    for (sig, old) in &saved {
        // SAFETY: reinstating a disposition the kernel gave us for this signal.
        unsafe {
            libc::sigaction(*sig, old, std::ptr::null_mut());
        }
    }
    out
}

fn signal_name(sig: i32) -> &'static str {
    Signal::try_from(sig).map(|s| s.as_str()).unwrap_or("?")
}

// --------------------------------------------------------------- supervisor

enum State {
    Pending,
    Running {
        child: Child,
        since: Instant,
        /// When its ready file was seen.
        ready_at: Option<Instant>,
        /// Its latest health report (see [`Hooks::last_heartbeat`]).
        last_beat: Option<Instant>,
    },
    Backoff {
        until: Instant,
    },
    Finished,
    Failed,
    Stopped,
}

struct Proc<'a> {
    spec: &'a ProcessSpec,
    state: State,
    starts: u32,
    restarts: u32,
    /// Restarts since the last stable run; drives the backoff doubling.
    consecutive: u32,
    ever_ready: bool,
    /// Some instance has sent a health report: the service reports, so a restart
    /// that stays silent once ready is hung too.
    ever_beat: bool,
    hung_kills: u32,
    exits: Vec<ExitRecord>,
    backoffs: Vec<Duration>,
    log: File,
    log_path: PathBuf,
    config_path: PathBuf,
    ready_path: PathBuf,
}

impl Proc<'_> {
    fn log_line(&mut self, msg: &str) {
        // Best effort: the log is for people, losing a line must not stop a run.
        let _ = writeln!(
            self.log,
            "--- egoradar-launcher {}: {msg}",
            utc::rfc3339_millis(SystemTime::now())
        );
    }

    fn satisfies_dependents(&self) -> bool {
        matches!(
            self.state,
            State::Running {
                ready_at: Some(_),
                ..
            } | State::Finished
        )
    }

    fn report(&self) -> ProcessReport {
        ProcessReport {
            name: self.spec.name.clone(),
            service: self.spec.service.clone(),
            starts: self.starts,
            restarts: self.restarts,
            exits: self.exits.clone(),
            hung_kills: self.hung_kills,
            backoff_s: self.backoffs.iter().map(Duration::as_secs_f64).collect(),
            final_state: match self.state {
                State::Finished => FinalState::Finished,
                State::Failed => FinalState::Failed,
                State::Pending => FinalState::NotStarted,
                // Running/Backoff only remain if the loop ended abnormally.
                State::Stopped | State::Running { .. } | State::Backoff { .. } => {
                    FinalState::Stopped
                }
            },
        }
    }
}

struct Fatal {
    process: String,
    reason: FailureReason,
}

struct Supervisor<'a> {
    launch: &'a LaunchFile,
    opts: &'a RunOptions,
    hooks: &'a dyn Hooks,
    run_dir: PathBuf,
    procs: Vec<Proc<'a>>,
    /// Index of the first process never started: starts are strictly in order.
    next_start: usize,
    /// Since when: set once a process not under `always` exits 0: end of stream is
    /// flowing, so exit 0 is final for everyone from then on.
    draining: Option<Instant>,
    signal_base: usize,
}

/// Runs a launch file to the end (see the crate documentation for the rules).
///
/// Returns `Err` only when the run cannot be set up (run directory, files,
/// domain); whatever happens to the processes is in the [`RunOutcome`], which is
/// also written to `<run_dir>/run_summary.json`.
pub fn run(
    launch: &LaunchFile,
    opts: RunOptions,
    hooks: &dyn Hooks,
) -> Result<RunOutcome, LaunchError> {
    let started_wall = SystemTime::now();
    let started = Instant::now();
    if !domain_registry::valid_domain(&opts.domain) {
        return Err(LaunchError::InvalidDomain {
            domain: opts.domain.clone(),
            message: "use 1 to 100 letters, digits, '_', '-' and '.' (not first)".to_owned(),
        });
    }

    let run_dir = prepare_run_dir(launch, &opts.run_dir)?;

    let registry_dir = opts
        .registry_dir
        .clone()
        .unwrap_or_else(domain_registry::registry_dir);
    let _registration = register_domain(launch, &opts, &run_dir, &registry_dir, started_wall)?;
    // Read before installing: a signal arriving in between must count.
    let signal_base = SIGNALS.load(Ordering::SeqCst);
    let _signals = if opts.handle_signals {
        Some(SignalGuard::install()?)
    } else {
        None
    };

    let mut procs = Vec::with_capacity(launch.processes.len());
    for spec in &launch.processes {
        let log_path = run_dir.join("logs").join(format!("{}.log", spec.name));
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| LaunchError::io(format!("cannot open {}", log_path.display()), e))?;
        procs.push(Proc {
            spec,
            state: State::Pending,
            starts: 0,
            restarts: 0,
            consecutive: 0,
            ever_ready: false,
            ever_beat: false,
            hung_kills: 0,
            exits: Vec::new(),
            backoffs: Vec::new(),
            log,
            log_path,
            config_path: run_dir.join("config").join(format!("{}.toml", spec.name)),
            ready_path: run_dir.join("run").join(format!("{}.ready", spec.name)),
        });
    }

    let mut sup = Supervisor {
        launch,
        opts: &opts,
        hooks,
        run_dir: run_dir.clone(),
        procs,
        next_start: 0,
        draining: None,
        signal_base,
    };
    tracing::info!(
        launch = %launch.name,
        domain = %opts.domain,
        run_dir = %run_dir.display(),
        processes = launch.processes.len(),
        "starting run"
    );
    hooks.cleanup_stale_resources();
    let result = sup.supervise();
    // Nothing is running any more: no ready file may say otherwise.
    for p in &sup.procs {
        let _ = fs::remove_file(&p.ready_path);
    }

    let outcome = RunOutcome {
        result,
        processes: sup.procs.iter().map(Proc::report).collect(),
        run_dir: run_dir.clone(),
        duration: started.elapsed(),
    };
    write_summary(launch, &opts, &outcome, started_wall)?;
    match &outcome.result {
        RunResult::Success => {
            tracing::info!(launch = %launch.name, "run finished: every process exited 0")
        }
        RunResult::Failed { process, reason } => {
            tracing::error!(launch = %launch.name, process = %process, "run failed: {reason}")
        }
        RunResult::Stopped { signal } => {
            tracing::info!(launch = %launch.name, signal = ?signal, "run stopped")
        }
    }
    Ok(outcome)
}

fn prepare_run_dir(launch: &LaunchFile, dir: &Path) -> Result<PathBuf, LaunchError> {
    let mkdir = |d: &Path| {
        fs::create_dir_all(d)
            .map_err(|e| LaunchError::io(format!("cannot create {}", d.display()), e))
    };
    mkdir(dir)?;
    // Absolute, so children can use it whatever their working directory.
    let dir = fs::canonicalize(dir)
        .map_err(|e| LaunchError::io(format!("cannot resolve {}", dir.display()), e))?;
    // Checkpoints belong to one run: a new run in the same directory starts afresh, where a
    // restart within the run resumes from them.
    let state = dir.join("state");
    if state.exists() {
        fs::remove_dir_all(&state)
            .map_err(|e| LaunchError::io(format!("cannot clear {}", state.display()), e))?;
    }
    for sub in ["config", "logs", "run"] {
        mkdir(&dir.join(sub))?;
    }
    let write = |path: PathBuf, text: &str| {
        fs::write(&path, text)
            .map_err(|e| LaunchError::io(format!("cannot write {}", path.display()), e))
    };
    write(dir.join("launch.toml"), &launch.source_text)?;
    for p in &launch.processes {
        let text = toml::to_string(&p.config).map_err(|e| {
            LaunchError::io(
                format!("cannot serialise the configuration of process `{}`", p.name),
                std::io::Error::other(e),
            )
        })?;
        write(dir.join("config").join(format!("{}.toml", p.name)), &text)?;
        // A ready file from an earlier run in the same directory would lie.
        let ready = dir.join("run").join(format!("{}.ready", p.name));
        remove_if_exists(&ready)?;
    }
    Ok(dir)
}

fn remove_if_exists(path: &Path) -> Result<(), LaunchError> {
    match fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(LaunchError::io(
            format!("cannot remove {}", path.display()),
            e,
        )),
    }
}

fn register_domain(
    launch: &LaunchFile,
    opts: &RunOptions,
    run_dir: &Path,
    registry_dir: &Path,
    started: SystemTime,
) -> Result<Option<Registration>, LaunchError> {
    let entry = DomainEntry {
        domain: opts.domain.clone(),
        pid: std::process::id(),
        launch: launch.name.clone(),
        sensor: launch.sensor.clone(),
        run_dir: run_dir.to_owned(),
        started_at: utc::rfc3339(started),
    };
    match domain_registry::register(registry_dir, &entry) {
        Ok(r) => Ok(Some(r)),
        Err(RegisterError::InUse(other)) => Err(LaunchError::DomainInUse {
            domain: other.domain,
            pid: other.pid,
            run_dir: other.run_dir,
        }),
        // Tools will not find this run, but the run itself is fine.
        Err(RegisterError::Io(e)) => {
            tracing::warn!(dir = %registry_dir.display(), "cannot register the domain: {e}");
            Ok(None)
        }
    }
}

#[derive(Serialize)]
struct Summary<'a> {
    launch: &'a str,
    description: &'a str,
    sensor: &'a str,
    domain: &'a str,
    run_dir: &'a Path,
    launcher_pid: u32,
    started_at: String,
    ended_at: String,
    duration_s: f64,
    /// `success`, `failed` or `stopped`.
    result: &'static str,
    exit_code: i32,
    #[serde(skip_serializing_if = "Option::is_none")]
    failed_process: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    signal: Option<i32>,
    processes: &'a [ProcessReport],
}

fn write_summary(
    launch: &LaunchFile,
    opts: &RunOptions,
    outcome: &RunOutcome,
    started: SystemTime,
) -> Result<(), LaunchError> {
    let (result, failed_process, reason, signal) = match &outcome.result {
        RunResult::Success => ("success", None, None, None),
        RunResult::Failed { process, reason } => (
            "failed",
            Some(process.as_str()),
            Some(reason.to_string()),
            None,
        ),
        RunResult::Stopped { signal } => ("stopped", None, None, *signal),
    };
    let summary = Summary {
        launch: &launch.name,
        description: &launch.description,
        sensor: &launch.sensor,
        domain: &opts.domain,
        run_dir: &outcome.run_dir,
        launcher_pid: std::process::id(),
        started_at: utc::rfc3339(started),
        ended_at: utc::rfc3339(SystemTime::now()),
        duration_s: outcome.duration.as_secs_f64(),
        result,
        exit_code: outcome.exit_code(),
        failed_process,
        reason,
        signal,
        processes: &outcome.processes,
    };
    let path = outcome.run_dir.join("run_summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|e| {
        LaunchError::io("cannot serialise the run summary", std::io::Error::other(e))
    })?;
    fs::write(&path, json + "\n")
        .map_err(|e| LaunchError::io(format!("cannot write {}", path.display()), e))
}

fn stop_level(opts: &RunOptions, signal_base: usize) -> (usize, Option<i32>) {
    let handle = opts.stop.requests();
    let signals = if opts.handle_signals {
        SIGNALS.load(Ordering::SeqCst).saturating_sub(signal_base)
    } else {
        0
    };
    let sig = (signals > 0).then(|| LAST_SIGNAL.load(Ordering::SeqCst));
    (handle.max(signals), sig)
}

impl Supervisor<'_> {
    /// Stop requests so far (handle + signals) and the last signal, if any.
    fn stop_level(&self) -> (usize, Option<i32>) {
        stop_level(self.opts, self.signal_base)
    }

    fn supervise(&mut self) -> RunResult {
        loop {
            let (level, signal) = self.stop_level();
            if level > 0 {
                tracing::info!(signal = ?signal, "stop requested: stopping every process in reverse start order");
                self.stop_all();
                return RunResult::Stopped { signal };
            }
            if let Err(fatal) = self.tick() {
                tracing::error!(process = %fatal.process, "{}; stopping the run", fatal.reason);
                self.stop_all();
                return RunResult::Failed {
                    process: fatal.process,
                    reason: fatal.reason,
                };
            }
            if self
                .procs
                .iter()
                .all(|p| matches!(p.state, State::Finished))
            {
                return RunResult::Success;
            }
            std::thread::sleep(POLL);
        }
    }

    fn tick(&mut self) -> Result<(), Fatal> {
        // Reap exits and notice ready files.
        for i in 0..self.procs.len() {
            let polled = match &mut self.procs[i].state {
                State::Running { child, .. } => child.try_wait(),
                _ => continue,
            };
            match polled {
                Ok(Some(status)) => self.on_exit(i, status, None)?,
                Ok(None) => {
                    self.check_ready(i)?;
                    self.check_heartbeat(i)?;
                    self.check_drain(i)?;
                }
                Err(e) => {
                    return Err(Fatal {
                        process: self.procs[i].spec.name.clone(),
                        reason: FailureReason::Supervision {
                            message: format!("waitpid failed: {e}"),
                        },
                    })
                }
            }
        }

        // Restarts whose backoff is over, once their dependencies are ready.
        let now = Instant::now();
        for i in 0..self.procs.len() {
            if let State::Backoff { until } = self.procs[i].state {
                if now >= until && self.deps_satisfied(i) {
                    self.spawn(i)?;
                }
            }
        }

        // First starts, strictly in the resolved order.
        while self.next_start < self.procs.len() {
            let i = self.next_start;
            if !self.deps_satisfied(i) {
                break;
            }
            self.spawn(i)?;
            self.next_start += 1;
        }
        Ok(())
    }

    fn deps_satisfied(&self, i: usize) -> bool {
        self.procs[i].spec.after.iter().all(|dep| {
            self.procs
                .iter()
                .find(|p| &p.spec.name == dep)
                .is_some_and(Proc::satisfies_dependents)
        })
    }

    /// Is someone waiting for process `i` to become ready?
    fn awaited(&self, i: usize) -> bool {
        let name = &self.procs[i].spec.name;
        self.procs.iter().any(|p| {
            matches!(p.state, State::Pending | State::Backoff { .. }) && p.spec.after.contains(name)
        })
    }

    fn check_ready(&mut self, i: usize) -> Result<(), Fatal> {
        let timeout = self.opts.ready_timeout;
        // A restart of a process known to report readiness is held to the
        // timeout too; otherwise only processes others wait on are.
        let enforce = self.awaited(i) || self.procs[i].ever_ready;
        let p = &mut self.procs[i];
        let State::Running {
            since, ready_at, ..
        } = &mut p.state
        else {
            return Ok(());
        };
        if ready_at.is_some() {
            return Ok(());
        }
        if p.ready_path.exists() {
            *ready_at = Some(Instant::now());
            let after = since.elapsed();
            p.ever_ready = true;
            tracing::info!(process = %p.spec.name, after_ms = after.as_millis() as u64, "ready");
            p.log_line(&format!("ready after {} ms", after.as_millis()));
            return Ok(());
        }
        if enforce && since.elapsed() > timeout {
            p.log_line(&format!(
                "not ready after {:.1} s: giving up",
                timeout.as_secs_f64()
            ));
            return Err(Fatal {
                process: p.spec.name.clone(),
                reason: FailureReason::ReadyTimeout { timeout },
            });
        }
        Ok(())
    }

    fn spawn(&mut self, i: usize) -> Result<(), Fatal> {
        let launch = self.launch;
        let opts = self.opts;
        let run_dir = self.run_dir.clone();
        // A process started while end of stream flows need not wait for inputs already gone.
        let draining = self.draining.is_some();
        let p = &mut self.procs[i];
        let fatal = |p: &Proc, message: String| Fatal {
            process: p.spec.name.clone(),
            reason: FailureReason::Spawn { message },
        };
        let (out, err) = match (p.log.try_clone(), p.log.try_clone()) {
            (Ok(o), Ok(e)) => (o, e),
            (Err(e), _) | (_, Err(e)) => {
                return Err(fatal(
                    p,
                    format!("cannot share {}: {e}", p.log_path.display()),
                ))
            }
        };
        let mut cmd = Command::new(&opts.program);
        cmd.arg("service")
            .arg(&p.spec.service)
            .arg("--config")
            .arg(&p.config_path)
            .env("EGORADAR_PROCESS", &p.spec.name)
            .env("EGORADAR_SENSOR", &launch.sensor)
            .env("EGORADAR_DOMAIN", &opts.domain)
            .env("EGORADAR_RUN_DIR", &run_dir)
            .env("EGORADAR_READY_FILE", &p.ready_path)
            .env("EGORADAR_DRAINING", if draining { "1" } else { "0" })
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // Own process group: a stop reaches grandchildren, and the
            // terminal's Ctrl-C reaches only the launcher, which stops the
            // children in order.
            .process_group(0);
        #[cfg(target_os = "linux")]
        {
            let launcher = nix::unistd::getpid();
            let nice = p.spec.nice;
            let idle = p.spec.scheduling == crate::launch::Scheduling::Idle;
            // SAFETY: only async-signal-safe syscalls between fork and exec.
            // If the launcher dies (even by SIGKILL) its children get SIGTERM
            // instead of running on unsupervised. The signal follows the
            // forking thread, which is alive for the whole of `run`.
            unsafe {
                cmd.pre_exec(move || {
                    nix::sys::prctl::set_pdeathsig(Signal::SIGTERM)?;
                    if nix::unistd::getppid() != launcher {
                        // The launcher died before the line above took effect.
                        return Err(std::io::Error::other("the launcher is gone"));
                    }
                    // setpriority is async-signal-safe; who = 0 is this child.
                    if nice != 0 && libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    // sched_setscheduler is async-signal-safe; SCHED_IDLE needs no privilege.
                    let param = libc::sched_param { sched_priority: 0 };
                    if idle && libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }

        p.starts += 1;
        let start_no = p.starts;
        p.log_line(&format!(
            "start #{start_no}: {} service {} --config {}",
            opts.program.display(),
            p.spec.service,
            p.config_path.display()
        ));
        let mut attempt = 0;
        let child = loop {
            match cmd.spawn() {
                Ok(c) => break c,
                // ETXTBSY: the executable was just written and another thread
                // is forking; it clears within milliseconds.
                Err(e) if e.raw_os_error() == Some(nix::libc::ETXTBSY) && attempt < 50 => {
                    attempt += 1;
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => {
                    p.log_line(&format!("cannot start: {e}"));
                    p.state = State::Failed;
                    return Err(fatal(p, format!("{}: {e}", opts.program.display())));
                }
            }
        };
        tracing::info!(process = %p.spec.name, service = %p.spec.service, pid = child.id(), start = start_no, "started");
        p.state = State::Running {
            child,
            since: Instant::now(),
            ready_at: None,
            last_beat: None,
        };
        Ok(())
    }

    /// A process still running its `drain_timeout` after draining began is stuck at the
    /// end: the run fails naming it (and [`Supervisor::stop_all`] then stops it).
    fn check_drain(&mut self, i: usize) -> Result<(), Fatal> {
        let p = &mut self.procs[i];
        let (Some(since), Some(timeout)) = (self.draining, p.spec.restart.drain_timeout) else {
            return Ok(());
        };
        if since.elapsed() <= timeout {
            return Ok(());
        }
        p.log_line(&format!(
            "still running {:.1} s after the pipeline began draining: stopping the run",
            timeout.as_secs_f64()
        ));
        Err(Fatal {
            process: p.spec.name.clone(),
            reason: FailureReason::DrainTimeout { timeout },
        })
    }

    /// Kills a running process whose health reports have stopped for longer than
    /// its limit ([`RestartPolicy::heartbeat_limit`]), then handles it like a crash.
    /// Only an instance that has reported is watched, or, once an earlier instance
    /// has, one that is ready (measured from its ready time): a service that never
    /// reports is never taken for hung.
    ///
    /// [`RestartPolicy::heartbeat_limit`]: crate::RestartPolicy::heartbeat_limit
    fn check_heartbeat(&mut self, i: usize) -> Result<(), Fatal> {
        let draining = self.draining.is_some();
        let hooks = self.hooks;
        let p = &mut self.procs[i];
        let Some(limit) = p.spec.restart.heartbeat_limit(draining) else {
            return Ok(());
        };
        let State::Running {
            child,
            since,
            ready_at,
            last_beat,
        } = &mut p.state
        else {
            return Ok(());
        };
        let (pid, since, ready_at) = (child.id(), *since, *ready_at);
        let mut first_after = None;
        // A report older than this instance came from an earlier process that had the pid.
        if let Some(t) = hooks
            .last_heartbeat(&p.spec.name, pid)
            .filter(|t| *t >= since)
        {
            if last_beat.is_none_or(|l| t > l) {
                if last_beat.is_none() {
                    first_after = Some(t - since);
                }
                *last_beat = Some(t);
            }
        }
        let last_beat = *last_beat;
        if let Some(after) = first_after {
            p.ever_beat = true;
            p.log_line(&format!(
                "first health report after {} ms",
                after.as_millis()
            ));
        }
        let reference = match (last_beat, ready_at) {
            (Some(beat), _) => beat,
            (None, Some(ready)) if p.ever_beat => ready,
            _ => return Ok(()),
        };
        let silence = reference.elapsed();
        if silence <= limit {
            return Ok(());
        }
        let what = if last_beat.is_some() {
            "no health report"
        } else {
            "no health report since it became ready"
        };
        let phase = if draining { ", draining" } else { "" };
        tracing::warn!(
            process = %p.spec.name,
            pid,
            silence_ms = silence.as_millis() as u64,
            limit_s = limit.as_secs_f64(),
            "hung: {what} for {:.1} s; killing it",
            silence.as_secs_f64()
        );
        p.log_line(&format!(
            "hung: {what} for {:.1} s (limit {:.1} s{phase}): SIGKILL to its process group",
            silence.as_secs_f64(),
            limit.as_secs_f64()
        ));
        let State::Running { child, .. } = &mut p.state else {
            return Ok(());
        };
        kill_group(child, Signal::SIGKILL);
        let status = match child.wait() {
            Ok(status) => status,
            Err(e) => {
                return Err(Fatal {
                    process: p.spec.name.clone(),
                    reason: FailureReason::Supervision {
                        message: format!("waitpid after killing a hung process failed: {e}"),
                    },
                })
            }
        };
        self.on_exit(i, status, Some(silence))
    }

    /// `hung`: the launcher killed it as hung after this long without a health
    /// report (see [`Supervisor::check_heartbeat`]); handled like a crash.
    fn on_exit(
        &mut self,
        i: usize,
        status: ExitStatus,
        hung: Option<Duration>,
    ) -> Result<(), Fatal> {
        let draining = self.draining.is_some();
        let p = &mut self.procs[i];
        let State::Running { child, since, .. } = std::mem::replace(&mut p.state, State::Pending)
        else {
            return Ok(());
        };
        let runtime = since.elapsed();
        // Leftover grandchildren of a finished instance must not outlive it.
        kill_group(&child, Signal::SIGKILL);
        let mut record = exit_record(status, false, runtime);
        if let Some(silence) = hung {
            record.hung = true;
            record.heartbeat_silence_ms = Some(millis(silence));
            p.hung_kills += 1;
        }
        // Killed as hung is a failure whatever status the kill left.
        let ok = record.success() && hung.is_none();
        p.log_line(&format!("exited with {}", record.describe()));
        p.exits.push(record.clone());
        let policy = p.spec.restart.policy;
        let max = p.spec.restart.max_restarts;

        if ok {
            let restart = policy == RestartMode::Always && !draining && p.restarts < max;
            if !restart {
                tracing::info!(process = %p.spec.name, "finished (exit 0)");
                p.state = State::Finished;
                if policy != RestartMode::Always {
                    self.draining.get_or_insert_with(Instant::now);
                }
                return Ok(());
            }
        } else {
            tracing::warn!(process = %p.spec.name, status = %record.describe(), "process failed");
            let give_up = policy == RestartMode::Never || p.restarts >= max;
            // A dead process is not ready, whatever its file says.
            let removed = remove_if_exists(&p.ready_path);
            // The dead node's iceoryx2 resources go now, so the live ones are
            // not left waiting on it, restart or not.
            self.hooks.cleanup_stale_resources();
            let p = &mut self.procs[i];
            if let Err(e) = removed {
                return Err(Fatal {
                    process: p.spec.name.clone(),
                    reason: FailureReason::Supervision {
                        message: e.to_string(),
                    },
                });
            }
            if give_up {
                p.state = State::Failed;
                p.log_line("no restart left: the run fails");
                let reason = match hung {
                    Some(silence) => FailureReason::Hung {
                        silence,
                        restarts: p.restarts,
                    },
                    None => FailureReason::Exited {
                        status: record.describe(),
                        restarts: p.restarts,
                    },
                };
                return Err(Fatal {
                    process: p.spec.name.clone(),
                    reason,
                });
            }
        }

        let p = &mut self.procs[i];
        if runtime >= STABLE_RUN {
            p.consecutive = 0;
        }
        p.consecutive += 1;
        p.restarts += 1;
        let delay = p.spec.restart.backoff(p.consecutive);
        p.backoffs.push(delay);
        if let Err(e) = remove_if_exists(&p.ready_path) {
            return Err(Fatal {
                process: p.spec.name.clone(),
                reason: FailureReason::Supervision {
                    message: e.to_string(),
                },
            });
        }
        tracing::warn!(
            process = %p.spec.name,
            restart = p.restarts,
            max_restarts = max,
            backoff_ms = delay.as_millis() as u64,
            "restarting"
        );
        p.log_line(&format!(
            "restart {}/{} in {} ms",
            p.restarts,
            max,
            delay.as_millis()
        ));
        p.state = State::Backoff {
            until: Instant::now() + delay,
        };
        Ok(())
    }

    /// Stops every live process in reverse start order: SIGTERM to its group,
    /// up to `stop_timeout`, then SIGKILL. A further stop request (second
    /// Ctrl-C) kills everything left at once.
    fn stop_all(&mut self) {
        let base = self.stop_level().0;
        let (opts, signal_base) = (self.opts, self.signal_base);
        let escalated = move || {
            let level = stop_level(opts, signal_base).0;
            level > base || level >= 2
        };
        for i in (0..self.procs.len()).rev() {
            match self.procs[i].state {
                State::Running { .. } => {}
                State::Backoff { .. } => {
                    self.procs[i].state = State::Stopped;
                    continue;
                }
                _ => continue,
            }
            if escalated() {
                self.kill_all_now();
                return;
            }
            let name = self.procs[i].spec.name.clone();
            let timeout = self.procs[i].spec.restart.stop_timeout;
            let State::Running { child, since, .. } = &mut self.procs[i].state else {
                continue;
            };
            let since = *since;
            // It may have exited by itself (e.g. when its upstream went away).
            let status = match child.try_wait() {
                Ok(Some(status)) => Some((status, false)),
                _ => None,
            };
            let status = match status {
                Some(s) => Some(s),
                None => {
                    tracing::info!(process = %name, "stopping (SIGTERM)");
                    kill_group(child, Signal::SIGTERM);
                    let deadline = Instant::now() + timeout;
                    loop {
                        match child.try_wait() {
                            Ok(Some(status)) => break Some((status, true)),
                            Ok(None) => {}
                            Err(_) => break None,
                        }
                        if Instant::now() >= deadline {
                            tracing::warn!(process = %name, timeout_s = timeout.as_secs_f64(), "did not stop in time: SIGKILL");
                            kill_group(child, Signal::SIGKILL);
                            break child.wait().ok().map(|s| (s, true));
                        }
                        if escalated() {
                            break None;
                        }
                        std::thread::sleep(POLL);
                    }
                }
            };
            match status {
                Some((status, by_us)) => self.finish_stopped(i, status, by_us, since),
                None => {
                    // Escalated mid-wait (or waitpid failed): kill what is left.
                    self.kill_all_now();
                    return;
                }
            }
        }
    }

    /// SIGKILL to every live process group, then reap them.
    fn kill_all_now(&mut self) {
        tracing::warn!("second stop request: killing every process now");
        for p in &mut self.procs {
            if let State::Running { child, .. } = &mut p.state {
                kill_group(child, Signal::SIGKILL);
            }
        }
        for i in (0..self.procs.len()).rev() {
            match &mut self.procs[i].state {
                State::Running { child, since, .. } => {
                    let since = *since;
                    match child.wait() {
                        Ok(status) => self.finish_stopped(i, status, true, since),
                        Err(_) => self.procs[i].state = State::Stopped,
                    }
                }
                State::Backoff { .. } => self.procs[i].state = State::Stopped,
                _ => {}
            }
        }
    }

    fn finish_stopped(&mut self, i: usize, status: ExitStatus, by_us: bool, since: Instant) {
        let p = &mut self.procs[i];
        if let State::Running { child, .. } = &p.state {
            kill_group(child, Signal::SIGKILL);
        }
        let record = exit_record(status, by_us, since.elapsed());
        p.log_line(&format!("stopped: {}", record.describe()));
        tracing::info!(process = %p.spec.name, status = %record.describe(), "stopped");
        p.exits.push(record);
        p.state = State::Stopped;
    }
}

fn exit_record(status: ExitStatus, stopped_by_launcher: bool, runtime: Duration) -> ExitRecord {
    ExitRecord {
        code: status.code(),
        signal: status.signal(),
        stopped_by_launcher,
        runtime_ms: millis(runtime),
        hung: false,
        heartbeat_silence_ms: None,
    }
}

fn millis(d: Duration) -> u64 {
    d.as_millis().min(u128::from(u64::MAX)) as u64
}

/// Signals the child's process group (its pgid is its pid); errors (the group
/// is already gone) are expected and ignored.
fn kill_group(child: &Child, sig: Signal) {
    if let Ok(pid) = i32::try_from(child.id()) {
        if pid > 0 {
            let _ = killpg(Pid::from_raw(pid), sig);
        }
    }
}
