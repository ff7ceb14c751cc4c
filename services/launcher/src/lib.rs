//! egoradar launcher: a pipeline described as data (a TOML launch file), started
//! in dependency order, supervised, restarted with backoff and stopped cleanly.
//!
//! # Launch file
//!
//! ```toml
//! [launch]
//! name = "wheelchair-1kmh"          # required; names the run directory
//! description = "Seed 000 at 1 km/h" # optional
//! sensor = "radar0"                 # optional (default radar0): egoradar/<sensor>/<topic>
//! [launch.restart]                  # optional default restart policy for every process
//! policy = "on-failure"             # "never" | "on-failure" | "always"
//! max_restarts = 3                  # over the whole run
//! backoff_initial_s = 0.2           # doubles per consecutive restart...
//! backoff_max_s = 5.0               # ...up to this
//! stop_timeout_s = 5.0              # SIGTERM, then SIGKILL after this
//! heartbeat_timeout_s = 5.0         # no health report for this long: hung (0: not watched)
//! finish_timeout_s = 60.0           # the same once end of stream is flowing (0: no limit)
//! drain_timeout_s = 120.0           # still running this long after draining began: stopped,
//!                                   # and the run fails (0: no limit)
//!
//! [process.recorder]                # one table per process; the key is its name
//! service = "recorder"              # optional, defaults to the key
//! after = []                        # optional: start only once these are ready
//! restart = { max_restarts = 5 }    # optional, merged over [launch.restart];
//!                                   # `restart = "always"` sets only the policy
//! enabled = true                    # optional: `false` leaves the process out (and out
//!                                   # of every `after`); `--set recorder.enabled=true`
//! topics = ["cube", "config"]       # everything else is the service's own configuration
//! ```
//!
//! `--set` overrides ([`parse_launch`]): `capture.speed_kmh=6` sets
//! `process.capture.speed_kmh`, `launch.sensor=radar1` sets `[launch]`, deeper
//! dotted keys create inline tables as needed. Values are TOML values, or plain
//! strings when they do not parse as one.
//!
//! # Running
//!
//! [`run`] creates the run directory (`launch.toml`, `config/<name>.toml`,
//! `logs/<name>.log`, `run/<name>.ready`, `run_summary.json`), registers the
//! domain ([`domain_registry`]) and starts each process as
//! `<program> service <service> --config <run_dir>/config/<name>.toml` with
//! `EGORADAR_PROCESS`, `EGORADAR_SENSOR`, `EGORADAR_DOMAIN`, `EGORADAR_RUN_DIR`
//! and `EGORADAR_READY_FILE` set, in its own process group. A process starts
//! once everything before it in the start order has been started and every
//! process in its `after` list is ready (ready file exists) or has exited 0.
//!
//! Rules:
//! - exit 0 is final ("finished"); the run succeeds once every process has
//!   finished.
//! - non-zero exit or death by a signal: `on-failure` and `always` restart after
//!   the backoff (ready file removed, [`Hooks::cleanup_stale_resources`] called,
//!   dependencies ready again); `never`, or `max_restarts` used up, fails the
//!   run: everything else is stopped in reverse start order.
//! - `always` also restarts after exit 0, until the pipeline is *draining*: that
//!   starts when any process not under `always` exits 0 (end of stream has
//!   reached it), and from then on exit 0 is final for every process. These
//!   restarts count against `max_restarts`; once it is used up, exit 0 is final.
//! - hung: every process reports its health about once a second
//!   ([`Hooks::last_heartbeat`] tells when it last did). A running process
//!   silent for longer than its `heartbeat_timeout_s` (at least
//!   [`MIN_HEARTBEAT_TIMEOUT`]; default 5 s, above the 3 s a lossless publisher
//!   may block on a stalled subscriber) is hung: a line in its log, SIGKILL to
//!   its process group, and then what a crash gets (stale resources cleaned,
//!   restart after the backoff, or the run fails when no restart is left).
//!   `run_summary.json` counts these in `hung_kills` and marks the exit
//!   `hung: true` with its `heartbeat_silence_ms`. Only an instance that has
//!   reported is watched, or a restart of a process that has reported before,
//!   from the moment it is ready: a service that never reports is never hung.
//!   Once the pipeline is draining, processes finish without reporting (end of
//!   stream acknowledgements, recordings, metrics, plots): the limit is then
//!   `finish_timeout_s` (never less than `heartbeat_timeout_s`). A process that
//!   has exited, or is being stopped, is not watched.
//! - stuck at the end: a process still running `drain_timeout_s` after the
//!   pipeline began draining (it reports, but waits for an end of stream that
//!   will not come) fails the run: everything left is stopped in reverse start
//!   order, so recordings are closed as on Ctrl-C.
//! - readiness: a process others wait on, and any restart of a process that has
//!   been ready before, must create its ready file within
//!   [`RunOptions::ready_timeout`], or the run fails naming it.
//! - SIGINT/SIGTERM (with [`RunOptions::handle_signals`]) or
//!   [`StopHandle::request_stop`]: stop in reverse start order, SIGTERM to each
//!   process group, SIGKILL after its `stop_timeout_s`; a second request kills
//!   everything at once.
//! - on Linux each child gets SIGTERM if the launcher itself dies
//!   (`PR_SET_PDEATHSIG`), so a pipeline never runs on unsupervised.

pub mod domain_registry;
mod error;
mod launch;
mod supervisor;
mod utc;

pub use error::{LaunchError, Location, Origin};
pub use launch::{
    load_launch, parse_launch, LaunchFile, ProcessSpec, RestartMode, RestartPolicy, Scheduling,
    DEFAULT_SENSOR, MIN_HEARTBEAT_TIMEOUT, PROCESS_RESERVED_KEYS,
};
pub use supervisor::{
    default_run_dir, keep_signal_dispositions, run, ExitRecord, FailureReason, FinalState, Hooks,
    NoHooks, ProcessReport, RunOptions, RunOutcome, RunResult, StopHandle, POLL, STABLE_RUN,
};
