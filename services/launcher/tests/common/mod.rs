//! A fake `egoradar` for supervisor tests: a shell script whose behaviour is
//! chosen by the `mode` key of the process's configuration file.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime};

use egoradar_launcher::{parse_launch, Hooks, LaunchFile, RunOptions};

const SCRIPT: &str = r#"#!/bin/sh
# Stand-in for `egoradar service <service> --config <file>`.
[ "$1" = service ] && [ "$3" = --config ] || { echo "bad arguments: $*" >&2; exit 64; }
cfg=$4
get() { sed -n "s/^$1 = //p" "$cfg" | tr -d '"'; }
mode=$(get mode)
delay=$(get ready_delay_s)
run_s=$(get run_s)
echo "start process=$EGORADAR_PROCESS service=$2 sensor=$EGORADAR_SENSOR domain=$EGORADAR_DOMAIN ready=$EGORADAR_READY_FILE"
echo "niceness=$(nice)"
awk '/^policy/ {print "policy=" $3}' /proc/$$/sched
echo "$EGORADAR_PROCESS" >> "$EGORADAR_RUN_DIR/starts.txt"
for dep in $(get expect_ready); do
  [ -e "$EGORADAR_RUN_DIR/run/$dep.ready" ] || { echo "dependency $dep is not ready" >&2; exit 9; }
done
ready() { if [ -n "$delay" ]; then sleep "$delay"; fi; touch "$EGORADAR_READY_FILE"; }
# A health report: the file's modification time (see `FileHeartbeats`).
beat() { mkdir -p "$EGORADAR_RUN_DIR/beats"; touch "$EGORADAR_RUN_DIR/beats/$EGORADAR_PROCESS.$$"; }
# Reports every 0.2 s for about $1 seconds.
beat_for() { n=$(awk "BEGIN { print int($1 / 0.2 + 0.5) }"); i=0; while [ "$i" -lt "$n" ]; do beat; sleep 0.2; i=$((i + 1)); done; }
# Three reports, then stopped like `kill -STOP` from outside: alive, silent.
hang() { beat_for 0.6; echo "hanging" >&2; kill -STOP $$; }
first_time() { m="$EGORADAR_RUN_DIR/$EGORADAR_PROCESS.$1"; [ ! -e "$m" ] && touch "$m"; }
case "$mode" in
  exit0) ready; sleep "${run_s:-0}"; echo "done"; exit 0 ;;
  crash_once)
    marker="$EGORADAR_RUN_DIR/$EGORADAR_PROCESS.crashed"
    if [ ! -e "$marker" ]; then touch "$marker"; ready; echo "crashing" >&2; exit 3; fi
    ready; sleep "${run_s:-0}"; exit 0 ;;
  crash) ready; exit 7 ;;
  killed) ready; kill -KILL $$ ;;
  serve)
    trap 'echo "$EGORADAR_PROCESS" >> "$EGORADAR_RUN_DIR/stopped.txt"; exit 0' TERM
    ready; while :; do sleep 0.05; done ;;
  stubborn) trap '' TERM; ready; while :; do sleep 0.05; done ;;
  parent)
    sleep 30 &
    echo $! > "$EGORADAR_RUN_DIR/$EGORADAR_PROCESS.grandchild"
    ready; while :; do sleep 0.05; done ;;
  never_ready) sleep 30 ;;
  beat) ready; beat_for "${run_s:-1}"; exit 0 ;;
  hang_once)
    ready
    if first_time hung; then hang; fi
    beat_for "${run_s:-1}"; exit 0 ;;
  hang_then_mute)
    # Hangs; its restarts are ready but never report.
    ready
    if first_time hung; then hang; fi
    while :; do sleep 0.05; done ;;
  finish)
    # Reports while running, then finishes silently for finish_s (metrics, plots...).
    ready; beat_for "${run_s:-1}"; sleep "$(get finish_s)"; echo "finished"; exit 0 ;;
  *) echo "unknown mode '$mode'" >&2; exit 65 ;;
esac
"#;

/// Written once, before any test forks, so no child inherits a write handle to
/// it (which would make exec fail with ETXTBSY).
pub fn fake_program() -> &'static Path {
    static PROGRAM: OnceLock<PathBuf> = OnceLock::new();
    PROGRAM.get_or_init(|| {
        use std::os::unix::fs::PermissionsExt;
        let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("fake-egoradar-{}.sh", std::process::id()));
        std::fs::write(&path, SCRIPT).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        path
    })
}

pub fn launch(text: &str) -> LaunchFile {
    parse_launch(text, "test.toml", &[], &[]).unwrap()
}

pub fn options(dir: &Path) -> RunOptions {
    static N: AtomicUsize = AtomicUsize::new(0);
    let domain = format!(
        "launcher-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    );
    let mut o = RunOptions::new(dir.join("run"), fake_program(), domain);
    o.handle_signals = false;
    o.registry_dir = Some(dir.join("registry"));
    o.ready_timeout = Duration::from_secs(5);
    o
}

#[derive(Default)]
pub struct CountingHooks(pub AtomicUsize);

impl Hooks for CountingHooks {
    fn cleanup_stale_resources(&self) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }
}

impl CountingHooks {
    pub fn count(&self) -> usize {
        self.0.load(Ordering::SeqCst)
    }
}

/// Heartbeats from the fake program's `beat`: the modification time of
/// `<run_dir>/beats/<process>.<pid>`. Counts cleanups like [`CountingHooks`].
pub struct FileHeartbeats {
    pub run_dir: PathBuf,
    pub cleanups: AtomicUsize,
}

impl FileHeartbeats {
    pub fn new(opts: &RunOptions) -> Self {
        FileHeartbeats {
            run_dir: opts.run_dir.clone(),
            cleanups: AtomicUsize::new(0),
        }
    }

    pub fn cleanups(&self) -> usize {
        self.cleanups.load(Ordering::SeqCst)
    }
}

impl Hooks for FileHeartbeats {
    fn cleanup_stale_resources(&self) {
        self.cleanups.fetch_add(1, Ordering::SeqCst);
    }

    fn last_heartbeat(&self, process: &str, pid: u32) -> Option<Instant> {
        let path = self.run_dir.join("beats").join(format!("{process}.{pid}"));
        let modified = std::fs::metadata(path).ok()?.modified().ok()?;
        let age = SystemTime::now()
            .duration_since(modified)
            .unwrap_or_default();
        Instant::now().checked_sub(age)
    }
}

pub fn lines(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(str::to_owned)
        .collect()
}

/// Waits (up to 10 s) until all these ready files exist.
pub fn wait_ready(run_dir: &Path, names: &[&str]) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !names
        .iter()
        .all(|n| run_dir.join("run").join(format!("{n}.ready")).exists())
    {
        assert!(
            Instant::now() < deadline,
            "processes {names:?} never became ready"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Alive and not a zombie (an orphan may wait for a slow init to reap it).
pub fn pid_running(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit(')')
            .next()
            .and_then(|rest| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}
