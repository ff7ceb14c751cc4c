//! Supervisor behaviour with a fake `egoradar` (see `common`).

mod common;

use std::time::{Duration, Instant};

use common::*;
use egoradar_launcher::{domain_registry, run, FailureReason, FinalState, NoHooks, RunResult};

#[test]
fn finite_run_succeeds_and_writes_the_run_directory() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let text = r#"
[launch]
name = "finite"
sensor = "radar7"
[launch.restart]
policy = "never"

[process.a]
service = "recorder"
scheduling = "idle"
mode = "exit0"
ready_delay_s = 0.3
run_s = 0.3

[process.b]
service = "dsp"
after = ["a"]
nice = 10
mode = "exit0"
expect_ready = "a"
run_s = 0.1
alpha = { x = 2 }   # sorts before the plain values
points = [{ r = 1.0 }, { r = 2.0 }]
[process.b.nested]
x = 1
"#;
    let l = launch(text);
    let opts = options(dir.path());
    let domain = opts.domain.clone();
    let run_dir = opts.run_dir.clone();
    let hooks = CountingHooks::default();
    let out = run(&l, opts, &hooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    assert_eq!(out.exit_code(), 0);
    assert_eq!(hooks.count(), 1, "called once at start, no crash");

    let run_dir = std::fs::canonicalize(run_dir).unwrap();
    assert_eq!(out.run_dir, run_dir);
    assert_eq!(
        std::fs::read_to_string(run_dir.join("launch.toml")).unwrap(),
        text
    );
    let cfg = std::fs::read_to_string(run_dir.join("config/b.toml")).unwrap();
    let cfg: toml::Table = cfg.parse().unwrap();
    assert_eq!(cfg["mode"].as_str(), Some("exit0"));
    assert_eq!(cfg["nested"]["x"].as_integer(), Some(1));
    assert_eq!(cfg["alpha"]["x"].as_integer(), Some(2));
    assert_eq!(cfg["points"][1]["r"].as_float(), Some(2.0));
    assert_eq!(&cfg, &l.process("b").unwrap().config);
    assert!(!cfg.contains_key("after") && !cfg.contains_key("nice"));

    let log = std::fs::read_to_string(run_dir.join("logs/b.log")).unwrap();
    let ready = run_dir.join("run/b.ready");
    assert!(
        log.contains(&format!(
            "start process=b service=dsp sensor=radar7 domain={domain} ready={}",
            ready.display()
        )),
        "{log}"
    );
    assert!(log.contains("done"), "stdout goes to the log: {log}");
    // `nice = 10`: ten steps below the launcher (a), at most 19.
    let niceness = |log: &str| -> i32 {
        let line = log.lines().find_map(|l| l.strip_prefix("niceness="));
        line.and_then(|n| n.trim().parse().ok())
            .unwrap_or_else(|| panic!("{log}"))
    };
    let log_a = std::fs::read_to_string(run_dir.join("logs/a.log")).unwrap();
    assert_eq!(niceness(&log), (niceness(&log_a) + 10).min(19), "{log}");
    // `scheduling = "idle"`: a runs under SCHED_IDLE (5), b under SCHED_OTHER (0).
    let policy = |log: &str| {
        log.lines()
            .find_map(|l| l.strip_prefix("policy="))
            .map(str::trim)
            .map(str::to_owned)
    };
    assert_eq!(policy(&log_a).as_deref(), Some("5"), "{log_a}");
    assert_eq!(policy(&log).as_deref(), Some("0"), "{log}");
    assert!(log.contains("exited with exit code 0"), "{log}");
    assert_eq!(lines(&run_dir.join("starts.txt")), ["a", "b"]);

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["result"], "success");
    assert_eq!(summary["launch"], "finite");
    assert_eq!(summary["exit_code"], 0);
    let procs = summary["processes"].as_array().unwrap();
    assert_eq!(procs[0]["name"], "a");
    assert_eq!(procs[0]["service"], "recorder");
    assert_eq!(procs[1]["starts"], 1);
    assert_eq!(procs[1]["restarts"], 0);
    assert_eq!(procs[1]["exits"][0]["code"], 0);
    assert_eq!(procs[1]["final_state"], "finished");

    // Unregistered at the end.
    assert!(domain_registry::list_live_domains_in(&dir.path().join("registry")).is_empty());
}

#[test]
fn a_crash_is_restarted_after_the_backoff() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "crash-once"
[launch.restart]
backoff_initial_s = 0.1
[process.up]
mode = "exit0"
run_s = 0.6
[process.a]
after = ["up"]
mode = "crash_once"
run_s = 0.1
"#,
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let hooks = CountingHooks::default();
    let out = run(&l, opts, &hooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    let a = out.process("a").unwrap();
    assert_eq!((a.starts, a.restarts), (2, 1));
    assert_eq!(a.exits[0].code, Some(3));
    assert_eq!(a.exits[1].code, Some(0));
    assert_eq!(a.backoff_s, [0.1]);
    assert_eq!(a.final_state, FinalState::Finished);
    assert_eq!(out.process("up").unwrap().starts, 1);
    assert_eq!(hooks.count(), 2, "at start and after the crash");

    let log = std::fs::read_to_string(run_dir.join("logs/a.log")).unwrap();
    assert_eq!(
        log.matches("start process=a").count(),
        2,
        "appended across restarts: {log}"
    );
    assert!(log.contains("crashing"), "stderr goes to the log: {log}");
    assert!(log.contains("restart 1/3 in 100 ms"), "{log}");
}

#[test]
fn backoff_doubles_and_the_run_fails_after_max_restarts() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "crash-loop"
[process.server]
mode = "serve"
[process.bad]
after = ["server"]
mode = "crash"
restart = { max_restarts = 3, backoff_initial_s = 0.05, backoff_max_s = 0.15 }
"#,
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let hooks = CountingHooks::default();
    let t0 = Instant::now();
    let out = run(&l, opts, &hooks).unwrap();
    assert!(
        t0.elapsed() >= Duration::from_millis(300),
        "backoffs 50+100+150 ms"
    );
    let RunResult::Failed { process, reason } = &out.result else {
        panic!("{out:#?}");
    };
    assert_eq!(process, "bad");
    assert!(
        matches!(reason, FailureReason::Exited { restarts: 3, .. }),
        "{reason}"
    );
    assert_eq!(out.exit_code(), 1);

    let bad = out.process("bad").unwrap();
    assert_eq!((bad.starts, bad.restarts), (4, 3));
    assert!(bad.exits.iter().all(|e| e.code == Some(7)));
    assert_eq!(bad.backoff_s, [0.05, 0.1, 0.15]);
    assert_eq!(bad.final_state, FinalState::Failed);
    assert_eq!(
        hooks.count(),
        1 + 4,
        "at start and after each of the 4 crashes"
    );

    let server = out.process("server").unwrap();
    assert_eq!(server.final_state, FinalState::Stopped);
    assert!(server.exits[0].stopped_by_launcher);
    assert_eq!(lines(&run_dir.join("stopped.txt")), ["server"]);

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run_summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["result"], "failed");
    assert_eq!(summary["failed_process"], "bad");
    assert_eq!(summary["exit_code"], 1);
    assert!(summary["reason"].as_str().unwrap().contains("exit code 7"));
    assert_eq!(summary["processes"][1]["restarts"], 3);
    assert_eq!(
        summary["processes"][1]["exits"].as_array().unwrap().len(),
        4
    );
}

#[test]
fn policy_never_fails_at_the_first_death_by_signal() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l =
        launch("[launch]\nname = \"never\"\n[process.a]\nmode = \"killed\"\nrestart = \"never\"\n");
    let out = run(&l, options(dir.path()), &NoHooks).unwrap();
    assert!(
        matches!(&out.result, RunResult::Failed { process, .. } if process == "a"),
        "{out:#?}"
    );
    let a = out.process("a").unwrap();
    assert_eq!(a.starts, 1);
    assert_eq!(a.exits[0].signal, Some(9));
    assert_eq!(a.exits[0].code, None);
    let summary = std::fs::read_to_string(out.run_dir.join("run_summary.json")).unwrap();
    assert!(summary.contains("\"signal\": 9"), "{summary}");
}

#[test]
fn stop_request_stops_in_reverse_start_order() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "live"
[process.c]
after = ["b"]
mode = "serve"
[process.a]
mode = "serve"
[process.b]
after = ["a"]
mode = "serve"
"#,
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let stop = opts.stop.clone();
    let registry = dir.path().join("registry");
    let domain = opts.domain.clone();
    let watcher = std::thread::spawn(move || {
        wait_ready(&run_dir, &["a", "b", "c"]);
        let live = domain_registry::list_live_domains_in(&registry);
        stop.request_stop();
        live
    });
    let out = run(&l, opts, &NoHooks).unwrap();
    let live = watcher.join().unwrap();
    assert_eq!(live.len(), 1);
    assert_eq!(live[0].domain, domain);
    assert_eq!(live[0].pid, std::process::id());
    assert_eq!(live[0].launch, "live");

    assert_eq!(out.result, RunResult::Stopped { signal: None });
    assert_eq!(lines(&out.run_dir.join("starts.txt")), ["a", "b", "c"]);
    assert_eq!(lines(&out.run_dir.join("stopped.txt")), ["c", "b", "a"]);
    for p in &out.processes {
        assert_eq!(p.final_state, FinalState::Stopped);
        assert_eq!(p.exits.len(), 1);
        assert!(p.exits[0].stopped_by_launcher);
        assert_eq!(p.exits[0].code, Some(0), "the trap exits 0");
    }
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.run_dir.join("run_summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(summary["result"], "stopped");
}

#[test]
fn a_process_ignoring_sigterm_is_killed_after_the_stop_timeout() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"stubborn\"\n[launch.restart]\nstop_timeout_s = 0.4\n[process.a]\nmode = \"stubborn\"\n",
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let stop = opts.stop.clone();
    let watcher = std::thread::spawn(move || {
        wait_ready(&run_dir, &["a"]);
        stop.request_stop();
        Instant::now()
    });
    let out = run(&l, opts, &NoHooks).unwrap();
    let stop_requested = watcher.join().unwrap();
    let stop_took = stop_requested.elapsed();
    assert!(stop_took >= Duration::from_millis(400), "{stop_took:?}");
    assert!(stop_took < Duration::from_secs(5), "{stop_took:?}");
    let a = out.process("a").unwrap();
    assert_eq!(a.exits[0].signal, Some(9));
    assert!(a.exits[0].stopped_by_launcher);
}

#[test]
fn a_second_stop_request_kills_at_once() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"impatient\"\n[launch.restart]\nstop_timeout_s = 60\n[process.a]\nmode = \"stubborn\"\n[process.b]\nmode = \"stubborn\"\n",
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let stop = opts.stop.clone();
    std::thread::spawn(move || {
        wait_ready(&run_dir, &["a", "b"]);
        stop.request_stop();
        std::thread::sleep(Duration::from_millis(200));
        stop.request_stop();
    });
    let t0 = Instant::now();
    let out = run(&l, opts, &NoHooks).unwrap();
    assert!(t0.elapsed() < Duration::from_secs(10));
    assert_eq!(out.result, RunResult::Stopped { signal: None });
    for p in &out.processes {
        assert_eq!(p.exits[0].signal, Some(9), "{p:?}");
    }
}

#[test]
fn a_dependency_that_never_becomes_ready_fails_the_run() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"stuck\"\n[process.a]\nmode = \"never_ready\"\n[process.b]\nafter = [\"a\"]\nmode = \"exit0\"\n",
    );
    let mut opts = options(dir.path());
    opts.ready_timeout = Duration::from_millis(300);
    let out = run(&l, opts, &NoHooks).unwrap();
    let RunResult::Failed { process, reason } = &out.result else {
        panic!("{out:#?}");
    };
    assert_eq!(process, "a");
    assert_eq!(
        reason,
        &FailureReason::ReadyTimeout {
            timeout: Duration::from_millis(300)
        }
    );
    assert_eq!(
        out.process("b").unwrap().final_state,
        FinalState::NotStarted
    );
    assert_eq!(out.process("b").unwrap().starts, 0);
    assert_eq!(out.process("a").unwrap().final_state, FinalState::Stopped);
}

#[test]
fn always_restarts_exit_zero_until_the_pipeline_drains() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    // Alone, an `always` process is restarted after exit 0 until its restarts run out.
    let l = launch(
        "[launch]\nname = \"always\"\n[process.a]\nmode = \"exit0\"\nrun_s = 0.05\nrestart = { policy = \"always\", max_restarts = 2, backoff_initial_s = 0.01 }\n",
    );
    let out = run(&l, options(dir.path()), &NoHooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    let a = out.process("a").unwrap();
    assert_eq!((a.starts, a.restarts), (3, 2));

    // Once an ordinary process has finished, exit 0 is final for `always` too.
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        "[launch]\nname = \"drain\"\n[process.source]\nmode = \"exit0\"\nrun_s = 0.05\n[process.a]\nmode = \"exit0\"\nrun_s = 0.5\nrestart = { policy = \"always\", backoff_initial_s = 0.01 }\n",
    );
    let out = run(&l, options(dir.path()), &NoHooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    assert_eq!(out.process("a").unwrap().starts, 1);
}

#[test]
fn a_process_still_running_long_after_the_pipeline_drained_fails_the_run_and_is_stopped() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    // `sink` waits for an end of stream that never comes; `source` has finished.
    let l = launch(
        "[launch]\nname = \"stuck\"\n[process.source]\nmode = \"exit0\"\nrun_s = 0.05\n[process.sink]\nmode = \"serve\"\nrestart = { drain_timeout_s = 0.5 }\n",
    );
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let start = Instant::now();
    let out = run(&l, opts, &NoHooks).unwrap();
    assert!(start.elapsed() < Duration::from_secs(10), "{out:#?}");
    match &out.result {
        RunResult::Failed {
            process,
            reason: FailureReason::DrainTimeout { timeout },
        } => {
            assert_eq!(process, "sink");
            assert_eq!(*timeout, Duration::from_millis(500));
        }
        other => panic!("expected a drain timeout of sink, got {other:?}"),
    }
    // Stopped with SIGTERM, so it could close its outputs.
    let stopped = std::fs::read_to_string(run_dir.join("stopped.txt")).unwrap();
    assert_eq!(stopped.trim(), "sink");
}

#[test]
fn a_missing_program_fails_the_run_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let l = launch("[launch]\nname = \"noprog\"\n[process.a]\nmode = \"exit0\"\n");
    let mut opts = options(dir.path());
    opts.program = dir.path().join("does-not-exist");
    let out = run(&l, opts, &NoHooks).unwrap();
    assert!(
        matches!(&out.result, RunResult::Failed { process, reason: FailureReason::Spawn { .. } } if process == "a"),
        "{out:#?}"
    );
    assert!(out.run_dir.join("run_summary.json").exists());
}

#[test]
fn invalid_or_busy_domains_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let l = launch("[launch]\nname = \"d\"\n[process.a]\n");
    let mut opts = options(dir.path());
    opts.domain = "a/b".into();
    assert!(matches!(
        run(&l, opts, &NoHooks),
        Err(egoradar_launcher::LaunchError::InvalidDomain { .. })
    ));

    // Another live launcher (here: a live `sleep`) holds the domain.
    let opts = options(dir.path());
    let registry = dir.path().join("registry");
    std::fs::create_dir_all(&registry).unwrap();
    let mut holder = std::process::Command::new("sleep")
        .arg("5")
        .spawn()
        .unwrap();
    let entry = domain_registry::DomainEntry {
        domain: opts.domain.clone(),
        pid: holder.id(),
        launch: "other".into(),
        sensor: "radar0".into(),
        run_dir: "/tmp/other".into(),
        started_at: "2024-01-01T00:00:00Z".into(),
    };
    std::fs::write(
        registry.join(format!("{}.json", opts.domain)),
        serde_json::to_string(&entry).unwrap(),
    )
    .unwrap();
    let r = run(&l, opts, &NoHooks);
    holder.kill().unwrap();
    holder.wait().unwrap();
    assert!(
        matches!(r, Err(egoradar_launcher::LaunchError::DomainInUse { pid, .. }) if pid == holder.id())
    );
}

#[test]
fn default_run_dir_is_under_recordings_with_a_utc_stamp() {
    let dir = tempfile::tempdir().unwrap();
    let p = egoradar_launcher::default_run_dir(dir.path(), "wheelchair-1kmh");
    assert_eq!(p.parent().unwrap(), dir.path().join("recordings"));
    let name = p.file_name().unwrap().to_str().unwrap();
    let stamp = name.strip_prefix("wheelchair-1kmh-").unwrap();
    assert_eq!(stamp.len(), 16, "{stamp}");
    assert_eq!(&stamp[8..9], "T");
    assert!(stamp.ends_with('Z'));
    // A second run in the same second gets its own directory.
    std::fs::create_dir_all(&p).unwrap();
    let q = egoradar_launcher::default_run_dir(dir.path(), "wheelchair-1kmh");
    assert_ne!(p, q);
}

#[test]
fn stopping_reaches_grandchildren() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch("[launch]\nname = \"tree\"\n[process.a]\nmode = \"parent\"\n");
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let stop = opts.stop.clone();
    let watcher = std::thread::spawn(move || {
        wait_ready(&run_dir, &["a"]);
        let pid: i32 = std::fs::read_to_string(run_dir.join("a.grandchild"))
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(pid_running(pid));
        stop.request_stop();
        pid
    });
    let out = run(&l, opts, &NoHooks).unwrap();
    let grandchild = watcher.join().unwrap();
    assert_eq!(out.result, RunResult::Stopped { signal: None });
    let deadline = Instant::now() + Duration::from_secs(2);
    while pid_running(grandchild) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(!pid_running(grandchild), "the grandchild survived the stop");
}

#[test]
fn a_new_run_in_an_old_run_directory_does_not_resume_the_old_runs_checkpoints() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let text = r#"
[launch]
name = "again"
[launch.restart]
policy = "never"
[process.a]
service = "recorder"
mode = "exit0"
run_s = 0.1
"#;
    let opts = options(dir.path());
    let run_dir = opts.run_dir.clone();
    let state = run_dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    std::fs::write(state.join("capture.json"), "{\"next_frame\": 120}").unwrap();
    let out = run(&launch(text), opts, &NoHooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    assert!(
        !state.join("capture.json").exists(),
        "stale checkpoint kept"
    );
}
