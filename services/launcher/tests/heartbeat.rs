//! Hung processes: health reports (heartbeats) that stop get the process killed
//! and restarted like a crash. The fake program reports by touching a file (see
//! `common::FileHeartbeats`).

mod common;

use std::time::Duration;

use common::*;
use egoradar_launcher::{run, FailureReason, FinalState, RunResult};

fn summary(out: &egoradar_launcher::RunOutcome) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.run_dir.join("run_summary.json")).unwrap())
        .unwrap()
}

#[test]
fn a_process_whose_heartbeat_stops_is_killed_and_restarted() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "hang-once"
[launch.restart]
backoff_initial_s = 0.1
heartbeat_timeout_s = 3
[process.a]
mode = "hang_once"
run_s = 0.6
"#,
    );
    let opts = options(dir.path());
    let hooks = FileHeartbeats::new(&opts);
    let out = run(&l, opts, &hooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    let a = out.process("a").unwrap();
    assert_eq!((a.starts, a.restarts, a.hung_kills), (2, 1, 1), "{a:#?}");
    let hung = &a.exits[0];
    assert!(hung.hung, "{hung:?}");
    assert_eq!(hung.signal, Some(9), "SIGKILL, even though it was stopped");
    assert!(!hung.stopped_by_launcher);
    let silence = hung.heartbeat_silence_ms.unwrap();
    assert!((3000..4500).contains(&silence), "{silence} ms");
    // Three reports over 0.6 s, then 3 s of silence.
    assert!((3400..6000).contains(&hung.runtime_ms), "{hung:?}");
    assert!(!a.exits[1].hung);
    assert_eq!(a.exits[1].code, Some(0));
    assert_eq!(a.exits[1].heartbeat_silence_ms, None);
    assert_eq!(a.backoff_s, [0.1], "the crash backoff");
    assert_eq!(a.final_state, FinalState::Finished);
    assert_eq!(
        hooks.cleanups(),
        2,
        "at start and after the kill, as after a crash"
    );

    let log = std::fs::read_to_string(out.run_dir.join("logs/a.log")).unwrap();
    assert!(log.contains("hanging"), "{log}");
    assert!(
        log.contains("hung: no health report for 3.") && log.contains("(limit 3.0 s)"),
        "{log}"
    );
    assert!(log.contains("SIGKILL to its process group"), "{log}");
    assert!(
        log.contains("killed as hung after 3.") && log.contains("restart 1/3 in 100 ms"),
        "{log}"
    );

    let s = summary(&out);
    assert_eq!(s["result"], "success");
    let a = &s["processes"][0];
    assert_eq!(a["hung_kills"], 1);
    assert_eq!(a["restarts"], 1);
    assert_eq!(a["exits"][0]["hung"], true);
    assert_eq!(a["exits"][0]["signal"], 9);
    assert!(a["exits"][0]["heartbeat_silence_ms"].as_u64().unwrap() >= 3000);
    assert_eq!(a["exits"][1]["hung"], false);
    assert!(a["exits"][1].get("heartbeat_silence_ms").is_none());
}

#[test]
fn a_live_heartbeat_and_a_process_that_never_reports_are_left_alone() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    // Both run longer than the timeout: one reports every 0.2 s, the other never
    // does (a service without health reports is not watched).
    let l = launch(
        r#"
[launch]
name = "alive"
[launch.restart]
heartbeat_timeout_s = 3
[process.reporting]
mode = "beat"
run_s = 4.5
[process.silent]
mode = "exit0"
run_s = 4.5
"#,
    );
    let opts = options(dir.path());
    let hooks = FileHeartbeats::new(&opts);
    let out = run(&l, opts, &hooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    for p in &out.processes {
        assert_eq!((p.starts, p.restarts, p.hung_kills), (1, 0, 0), "{p:#?}");
        assert!(!p.exits[0].hung);
        assert!(p.exits[0].runtime_ms >= 4000, "{p:#?}");
    }
    let log = std::fs::read_to_string(out.run_dir.join("logs/reporting.log")).unwrap();
    assert!(log.contains("first health report after"), "{log}");
    assert!(!log.contains("hung"), "{log}");
    assert_eq!(hooks.cleanups(), 1);
}

#[test]
fn a_hung_process_with_no_restart_left_fails_the_run() {
    fake_program();
    let dir = tempfile::tempdir().unwrap();
    // The first instance hangs after reporting; the restart becomes ready and never
    // reports, which for a process known to report is hung too.
    let l = launch(
        r#"
[launch]
name = "hung-for-good"
[process.server]
mode = "serve"
[process.a]
mode = "hang_then_mute"
restart = { max_restarts = 1, backoff_initial_s = 0.1, heartbeat_timeout_s = 3 }
"#,
    );
    let opts = options(dir.path());
    let hooks = FileHeartbeats::new(&opts);
    let out = run(&l, opts, &hooks).unwrap();
    let RunResult::Failed { process, reason } = &out.result else {
        panic!("{out:#?}");
    };
    assert_eq!(process, "a");
    let FailureReason::Hung { silence, restarts } = reason else {
        panic!("{reason:?}");
    };
    assert_eq!(*restarts, 1);
    assert!(*silence >= Duration::from_secs(3), "{silence:?}");
    assert_eq!(out.exit_code(), 1);

    let a = out.process("a").unwrap();
    assert_eq!((a.starts, a.restarts, a.hung_kills), (2, 1, 2), "{a:#?}");
    assert!(a.exits.iter().all(|e| e.hung && e.signal == Some(9)));
    assert_eq!(a.final_state, FinalState::Failed);
    let server = out.process("server").unwrap();
    assert_eq!(server.final_state, FinalState::Stopped);
    assert_eq!(server.hung_kills, 0);
    assert_eq!(hooks.cleanups(), 3);

    let log = std::fs::read_to_string(out.run_dir.join("logs/a.log")).unwrap();
    assert!(log.contains("hung: no health report for"), "{log}");
    assert!(
        log.contains("hung: no health report since it became ready for"),
        "{log}"
    );
    assert!(log.contains("no restart left: the run fails"), "{log}");

    let s = summary(&out);
    assert_eq!(s["result"], "failed");
    assert_eq!(s["failed_process"], "a");
    let reason = s["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("hung: no health report for 3.")
            && reason.ends_with("killed after 1 restart(s), no restart left"),
        "{reason}"
    );
    assert_eq!(s["processes"][1]["hung_kills"], 2);
}

#[test]
fn finishing_processes_get_the_finish_timeout() {
    fake_program();
    // Once a process has exited 0 the pipeline drains: the others finish without
    // reporting, for longer than the heartbeat timeout but within the finish timeout.
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "finishing"
[launch.restart]
heartbeat_timeout_s = 3
finish_timeout_s = 10
[process.source]
mode = "exit0"
run_s = 0.4
[process.sink]
mode = "finish"
run_s = 0.4
finish_s = 4
"#,
    );
    let opts = options(dir.path());
    let hooks = FileHeartbeats::new(&opts);
    let out = run(&l, opts, &hooks).unwrap();
    assert_eq!(out.result, RunResult::Success, "{out:#?}");
    let sink = out.process("sink").unwrap();
    assert_eq!((sink.starts, sink.hung_kills), (1, 0), "{sink:#?}");
    assert!(sink.exits[0].runtime_ms >= 4000);

    // ...but not forever.
    let dir = tempfile::tempdir().unwrap();
    let l = launch(
        r#"
[launch]
name = "stuck-finishing"
[launch.restart]
policy = "never"
heartbeat_timeout_s = 3
finish_timeout_s = 3
[process.source]
mode = "exit0"
run_s = 0.4
[process.sink]
mode = "finish"
run_s = 0.4
finish_s = 30
"#,
    );
    let opts = options(dir.path());
    let hooks = FileHeartbeats::new(&opts);
    let out = run(&l, opts, &hooks).unwrap();
    assert!(
        matches!(&out.result, RunResult::Failed { process, reason: FailureReason::Hung { restarts: 0, .. } } if process == "sink"),
        "{out:#?}"
    );
    let log = std::fs::read_to_string(out.run_dir.join("logs/sink.log")).unwrap();
    assert!(log.contains("(limit 3.0 s, draining)"), "{log}");
    assert_eq!(out.process("sink").unwrap().hung_kills, 1);
}
