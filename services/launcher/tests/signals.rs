//! SIGTERM/SIGINT to the launcher itself. In its own test binary, as the signals
//! go to the whole test process.

mod common;

use std::time::{Duration, Instant};

use common::*;
use egoradar_launcher::{run, NoHooks, RunResult};
use nix::sys::signal::{kill, Signal};
use nix::unistd::getpid;

#[test]
fn signals_stop_the_run() {
    fake_program();

    // One SIGTERM: clean stop in reverse order, recorded as a signal stop.
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"sig\"\n[process.a]\nmode = \"serve\"\n[process.b]\nafter = [\"a\"]\nmode = \"serve\"\n",
    );
    let mut opts = options(dir.path());
    opts.handle_signals = true;
    let run_dir = opts.run_dir.clone();
    std::thread::spawn(move || {
        wait_ready(&run_dir, &["a", "b"]);
        kill(getpid(), Signal::SIGTERM).unwrap();
    });
    let out = run(&l, opts, &NoHooks).unwrap();
    assert_eq!(out.result, RunResult::Stopped { signal: Some(15) });
    assert_eq!(out.exit_code(), 128 + 15);
    assert_eq!(lines(&out.run_dir.join("stopped.txt")), ["b", "a"]);
    let summary = std::fs::read_to_string(out.run_dir.join("run_summary.json")).unwrap();
    assert!(summary.contains("\"signal\": 15"), "{summary}");

    // Two SIGINTs (Ctrl-C twice): the stubborn process is killed at once.
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"sig2\"\n[launch.restart]\nstop_timeout_s = 60\n[process.a]\nmode = \"stubborn\"\n",
    );
    let mut opts = options(dir.path());
    opts.handle_signals = true;
    let run_dir = opts.run_dir.clone();
    std::thread::spawn(move || {
        wait_ready(&run_dir, &["a"]);
        kill(getpid(), Signal::SIGINT).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        kill(getpid(), Signal::SIGINT).unwrap();
    });
    let t0 = Instant::now();
    let out = run(&l, opts, &NoHooks).unwrap();
    assert!(t0.elapsed() < Duration::from_secs(10));
    assert_eq!(out.result, RunResult::Stopped { signal: Some(2) });
    assert_eq!(out.process("a").unwrap().exits[0].signal, Some(9));
}
