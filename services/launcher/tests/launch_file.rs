//! Launch-file parsing, overrides, validation errors and start order.

use egoradar_launcher::{parse_launch, LaunchError, Origin, RestartMode, Scheduling};
use std::time::Duration;

const KNOWN: &[&str] = &[
    "recorder",
    "capture",
    "dsp",
    "tracker",
    "matcher",
    "optimiser",
];

const FULL: &str = r#"# the example from the design
[launch]
name = "wheelchair-1kmh"
description = "Seed 000 at 1 km/h"
sensor = "radar0"
[launch.restart]
policy = "on-failure"
max_restarts = 3
backoff_initial_s = 0.2
backoff_max_s = 5.0
stop_timeout_s = 5.0

[process.recorder]
service = "recorder"
after = []
restart = { policy = "on-failure", max_restarts = 5 }
topics = ["cube", "config", "ground_truth"]

[process.capture]
after = ["recorder"]
source = "simulator"   # keep this comment
radar = "wheelchair-79g"
scene = "pillars"
speed_kmh = 1.0
[process.capture.trajectory]
kind = "straight"
"#;

fn parse(text: &str, overrides: &[&str]) -> Result<egoradar_launcher::LaunchFile, LaunchError> {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    parse_launch(text, "test.toml", &overrides, KNOWN)
}

fn line_of(e: &LaunchError) -> Option<usize> {
    e.location().and_then(|l| l.line())
}

#[test]
fn parses_the_full_example() {
    let l = parse(FULL, &[]).unwrap();
    assert_eq!(l.name, "wheelchair-1kmh");
    assert_eq!(l.description, "Seed 000 at 1 km/h");
    assert_eq!(l.sensor, "radar0");
    assert_eq!(l.source_text, FULL);
    let names: Vec<_> = l.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["recorder", "capture"]);

    let rec = &l.processes[0];
    assert_eq!(rec.service, "recorder");
    assert!(rec.after.is_empty());
    assert_eq!(rec.restart.policy, RestartMode::OnFailure);
    assert_eq!(rec.restart.max_restarts, 5);
    // Unset fields of the override come from [launch.restart].
    assert_eq!(rec.restart.backoff_initial, Duration::from_millis(200));
    assert_eq!(rec.config.len(), 1);
    assert_eq!(rec.config["topics"].as_array().unwrap().len(), 3);

    let cap = &l.processes[1];
    assert_eq!(cap.service, "capture", "service defaults to the key");
    assert_eq!(cap.after, ["recorder"]);
    assert_eq!(cap.restart.max_restarts, 3);
    assert_eq!(cap.restart.stop_timeout, Duration::from_secs(5));
    assert_eq!(cap.config["speed_kmh"].as_float(), Some(1.0));
    assert_eq!(cap.config["trajectory"]["kind"].as_str(), Some("straight"));
    for k in ["service", "after", "restart"] {
        assert!(!cap.config.contains_key(k));
    }
}

#[test]
fn minimal_file_uses_defaults() {
    let l = parse("[launch]\nname = \"m\"\n[process.dsp]\n", &[]).unwrap();
    assert_eq!(l.sensor, "radar0");
    assert_eq!(l.description, "");
    let p = &l.processes[0];
    assert_eq!(p.restart.policy, RestartMode::OnFailure);
    assert_eq!(p.restart.max_restarts, 3);
    assert_eq!(p.restart.backoff_max, Duration::from_secs(5));
    assert!(p.config.is_empty());
}

#[test]
fn restart_string_shorthand_and_backoff() {
    let l = parse(
        "[launch]\nname = \"m\"\n[launch.restart]\nbackoff_initial_s = 0.5\nbackoff_max_s = 3\n[process.dsp]\nrestart = \"always\"\n",
        &[],
    )
    .unwrap();
    let r = &l.processes[0].restart;
    assert_eq!(r.policy, RestartMode::Always);
    assert_eq!(r.backoff(1), Duration::from_millis(500));
    assert_eq!(r.backoff(2), Duration::from_secs(1));
    assert_eq!(r.backoff(3), Duration::from_secs(2));
    assert_eq!(r.backoff(4), Duration::from_secs(3));
    assert_eq!(r.backoff(1000), Duration::from_secs(3));
}

#[test]
fn overrides_numbers_strings_paths_and_nested() {
    let l = parse(
        FULL,
        &[
            "capture.speed_kmh=6",
            "capture.scene=aisles",
            "capture.file=/tmp/x.bin",
            "capture.gain=6.5",
            "capture.count=4",
            "capture.noise=true",
            "capture.label=\"quoted\"",
            "recorder.topics=[\"cube\"]",
            "recorder.foo.bar=1",
            "capture.trajectory.kind=circle",
            "launch.sensor=radar1",
            "process.capture.radar=iwr1443",
        ],
    )
    .unwrap();
    assert_eq!(l.sensor, "radar1");
    let cap = l.process("capture").unwrap();
    assert_eq!(
        cap.config["speed_kmh"].as_float(),
        Some(6.0),
        "a float stays a float"
    );
    assert_eq!(cap.config["scene"].as_str(), Some("aisles"));
    assert_eq!(cap.config["file"].as_str(), Some("/tmp/x.bin"));
    assert_eq!(cap.config["gain"].as_float(), Some(6.5));
    assert_eq!(cap.config["count"].as_integer(), Some(4));
    assert_eq!(cap.config["noise"].as_bool(), Some(true));
    assert_eq!(cap.config["label"].as_str(), Some("quoted"));
    assert_eq!(cap.config["radar"].as_str(), Some("iwr1443"));
    assert_eq!(cap.config["trajectory"]["kind"].as_str(), Some("circle"));
    let rec = l.process("recorder").unwrap();
    assert_eq!(rec.config["topics"].as_array().unwrap().len(), 1);
    assert_eq!(rec.config["foo"]["bar"].as_integer(), Some(1));

    // The effective text keeps the file's comments and parses to the same thing.
    assert!(
        l.source_text.contains("# keep this comment"),
        "{}",
        l.source_text
    );
    assert!(l.source_text.contains("# the example from the design"));
    let again = parse(&l.source_text, &[]).unwrap();
    assert_eq!(again.processes, l.processes);
    assert_eq!(again.sensor, "radar1");
}

#[test]
fn override_restart_and_after() {
    let l = parse(
        FULL,
        &[
            "capture.restart.policy=never",
            "recorder.restart.max_restarts=0",
        ],
    )
    .unwrap();
    assert_eq!(
        l.process("capture").unwrap().restart.policy,
        RestartMode::Never
    );
    assert_eq!(l.process("recorder").unwrap().restart.max_restarts, 0);
}

#[test]
fn override_of_unknown_process_is_an_error_naming_it() {
    let e = parse(FULL, &["tracker.gate_m=1"]).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(&e, LaunchError::OverrideUnknownProcess { process, .. } if process == "tracker"),
        "{msg}"
    );
    assert!(
        msg.contains("tracker") && msg.contains("recorder, capture"),
        "{msg}"
    );
}

#[test]
fn malformed_overrides() {
    for bad in [
        "capture.speed_kmh",
        "=6",
        "capture=6",
        "launch=1",
        "capture..x=1",
    ] {
        let e = parse(FULL, &[bad]).unwrap_err();
        assert!(matches!(e, LaunchError::BadOverride { .. }), "{bad}: {e}");
        assert!(e.to_string().contains(bad), "{e}");
    }
    // Through a scalar: not a table.
    let e = parse(FULL, &["capture.speed_kmh.x=1"]).unwrap_err();
    assert!(
        e.to_string().contains("capture.speed_kmh` is not a table"),
        "{e}"
    );
}

#[test]
fn errors_from_overrides_name_the_override() {
    let e = parse(FULL, &["capture.restart.policy=sometimes"]).unwrap_err();
    let at = e.location().unwrap();
    assert_eq!(
        at.origin,
        Origin::Override("capture.restart.policy=sometimes".into())
    );
    assert!(
        e.to_string()
            .contains("--set capture.restart.policy=sometimes"),
        "{e}"
    );

    let e = parse(FULL, &["launch.colour=red"]).unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownKey { ref key, .. } if key == "colour"),
        "{e}"
    );
    assert!(e.to_string().contains("--set launch.colour=red"), "{e}");
}

#[test]
fn syntax_error_names_line_and_column() {
    let text = "[launch]\nname = \"x\"\n\n[process.dsp]\nwindow = = 3\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(matches!(e, LaunchError::Syntax { .. }), "{e}");
    assert_eq!(line_of(&e), Some(5), "{e}");
    assert!(e.to_string().starts_with("test.toml:5:"), "{e}");
}

#[test]
fn duplicate_keys_are_syntax_errors() {
    let text = "[launch]\nname = \"x\"\n[process.dsp]\na = 1\na = 2\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(matches!(e, LaunchError::Syntax { .. }), "{e}");
    assert_eq!(line_of(&e), Some(5), "{e}");
}

#[test]
fn missing_launch_table_and_name() {
    let e = parse("[process.dsp]\n", &[]).unwrap_err();
    assert!(matches!(e, LaunchError::MissingLaunchTable { .. }), "{e}");
    assert!(e.to_string().contains("[launch]"));

    let e = parse("# header\n[launch]\nsensor = \"r\"\n[process.dsp]\n", &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::MissingField { ref field, .. } if field == "launch.name"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(2), "{e}");

    // A name can be given on the command line.
    let l = parse("[launch]\n[process.dsp]\n", &["launch.name=cli"]).unwrap();
    assert_eq!(l.name, "cli");
}

#[test]
fn unknown_keys_in_launch_and_restart() {
    let e = parse(
        "[launch]\nname = \"x\"\nsensr = \"r\"\n[process.dsp]\n",
        &[],
    )
    .unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownKey { ref key, .. } if key == "sensr"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(3), "{e}");
    assert!(
        e.to_string().contains("name, description, sensor, restart"),
        "{e}"
    );

    let text = "[launch]\nname = \"x\"\n[launch.restart]\npolicy = \"always\"\nmax_restart = 2\n[process.dsp]\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownKey { ref key, .. } if key == "max_restart"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(5), "{e}");

    let text = "[launch]\nname = \"x\"\n[process.dsp]\nrestart = { polcy = \"always\" }\n";
    let e = parse(text, &[]).unwrap_err();
    assert_eq!(line_of(&e), Some(4), "{e}");

    let e = parse("[launch]\nname = \"x\"\n[procs.dsp]\n", &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownKey { ref key, .. } if key == "procs"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(3), "{e}");
}

#[test]
fn bad_restart_values() {
    let text = "[launch]\nname = \"x\"\n[launch.restart]\npolicy = \"sometimes\"\n[process.dsp]\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::InvalidValue { ref field, .. } if field == "launch.restart.policy"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(4), "{e}");
    assert!(
        e.to_string().contains("sometimes") && e.to_string().contains("on-failure"),
        "{e}"
    );

    let text = "[launch]\nname = \"x\"\n[process.dsp]\n\nrestart.max_restarts = -1\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        e.to_string().contains("process.dsp.restart.max_restarts"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(5), "{e}");

    let text = "[launch]\nname = \"x\"\n[launch.restart]\nbackoff_initial_s = 2\nbackoff_max_s = 1\n[process.dsp]\n";
    let e = parse(text, &[]).unwrap_err();
    assert_eq!(line_of(&e), Some(5), "{e}");

    let text = "[launch]\nname = \"x\"\n[launch.restart]\nstop_timeout_s = \"5\"\n[process.dsp]\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        e.to_string().contains("expected a number of seconds"),
        "{e}"
    );

    let text = "[launch]\nname = \"x\"\n[launch.restart]\nstop_timeout_s = nan\n[process.dsp]\n";
    assert!(parse(text, &[]).is_err());
}

#[test]
fn unknown_service_lists_known_ones() {
    let text = "[launch]\nname = \"x\"\n[process.cam]\nservice = \"camera\"\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownService { ref service, .. } if service == "camera"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(4), "{e}");
    assert!(e.to_string().contains("recorder, capture, dsp"), "{e}");

    // Without `service`, the key is the service and the header is blamed.
    let text = "[launch]\nname = \"x\"\n\n[process.viewer]\n";
    let e = parse(text, &[]).unwrap_err();
    assert_eq!(line_of(&e), Some(4), "{e}");

    // An empty known list skips the check.
    assert!(parse_launch(text, "t", &[], &[]).is_ok());
}

#[test]
fn unknown_dependency_names_line() {
    let text = "[launch]\nname = \"x\"\n[process.dsp]\nafter = [\n  \"capture\",\n  \"recordr\",\n]\n[process.capture]\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::UnknownDependency { ref dependency, ref process, .. } if dependency == "recordr" && process == "dsp"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(6), "{e}");
}

#[test]
fn cycle_names_the_processes_on_it() {
    let text = "[launch]\nname = \"x\"\n[process.recorder]\n[process.capture]\nafter = [\"tracker\"]\n[process.dsp]\nafter = [\"capture\", \"recorder\"]\n[process.tracker]\nafter = [\"dsp\"]\n";
    let e = parse(text, &[]).unwrap_err();
    let LaunchError::DependencyCycle { cycle, .. } = &e else {
        panic!("{e}");
    };
    assert_eq!(cycle, &["capture", "tracker", "dsp", "capture"]);
    assert_eq!(line_of(&e), Some(5), "{e}");
    assert!(
        e.to_string()
            .contains("capture -> tracker -> dsp -> capture"),
        "{e}"
    );

    let e = parse(
        "[launch]\nname = \"x\"\n[process.dsp]\nafter = [\"dsp\"]\n",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().contains("dsp -> dsp"), "{e}");
}

#[test]
fn start_order_is_topological_with_file_order_ties() {
    let text = r#"
[launch]
name = "order"
[process.optimiser]
after = ["matcher"]
[process.matcher]
after = ["tracker"]
[process.recorder]
[process.tracker]
after = ["dsp"]
[process.dsp]
after = ["capture"]
[process.capture]
after = ["recorder"]
"#;
    let l = parse(text, &[]).unwrap();
    let names: Vec<_> = l.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "recorder",
            "capture",
            "dsp",
            "tracker",
            "matcher",
            "optimiser"
        ]
    );

    let text = "[launch]\nname = \"o\"\n[process.dsp]\nafter = [\"capture\"]\n[process.tracker]\n[process.capture]\n[process.recorder]\n";
    let l = parse(text, &[]).unwrap();
    let names: Vec<_> = l.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["tracker", "capture", "dsp", "recorder"]);
}

#[test]
fn bad_names_and_types() {
    let e = parse("[launch]\nname = \"a/b\"\n[process.dsp]\n", &[]).unwrap_err();
    assert!(e.to_string().contains("launch.name"), "{e}");
    assert_eq!(line_of(&e), Some(2), "{e}");

    let e = parse("[launch]\nname = \"x\"\n[process]\ndsp = 3\n", &[]).unwrap_err();
    assert!(e.to_string().contains("expected a table"), "{e}");
    assert_eq!(line_of(&e), Some(4), "{e}");

    let e = parse(
        "[launch]\nname = \"x\"\n[process.dsp]\nafter = \"capture\"\n",
        &[],
    )
    .unwrap_err();
    assert!(e.to_string().contains("array of process names"), "{e}");

    let e = parse("[launch]\nname = \"x\"\n[process.launch]\n", &[]).unwrap_err();
    assert!(e.to_string().contains("reserved"), "{e}");

    let e = parse("[launch]\nname = \"x\"\n", &[]).unwrap_err();
    assert!(matches!(e, LaunchError::NoProcesses { .. }), "{e}");
}

#[test]
fn load_launch_reads_files_and_names_them() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(
        &path,
        "[launch]\nname = \"x\"\n[process.dsp]\nservice = 3\n",
    )
    .unwrap();
    let e = egoradar_launcher::load_launch(&path, &[], KNOWN).unwrap_err();
    assert!(
        e.to_string()
            .starts_with(&format!("{}:4:1", path.display())),
        "{e}"
    );

    let e =
        egoradar_launcher::load_launch(&dir.path().join("missing.toml"), &[], KNOWN).unwrap_err();
    assert!(matches!(e, LaunchError::Read { .. }), "{e}");
}

#[test]
fn heartbeat_timeouts_default_merge_override_and_are_checked() {
    // Defaults: 5 s while running (above the 3 s a lossless publisher may block), 60 s draining.
    let l = parse("[launch]\nname = \"x\"\n[process.dsp]\n", &[]).unwrap();
    let r = &l.process("dsp").unwrap().restart;
    assert_eq!(r.heartbeat_timeout, Some(Duration::from_secs(5)));
    assert_eq!(r.finish_timeout, Some(Duration::from_secs(60)));
    assert_eq!(r.heartbeat_limit(false), Some(Duration::from_secs(5)));
    assert_eq!(r.heartbeat_limit(true), Some(Duration::from_secs(60)));

    // [launch.restart] for everyone, a process's own table over it, `--set` over both;
    // 0 turns the watch off (or the draining limit).
    let text = "[launch]\nname = \"x\"\n[launch.restart]\nheartbeat_timeout_s = 8\nfinish_timeout_s = 0\n[process.dsp]\n[process.tracker]\nrestart = { heartbeat_timeout_s = 0 }\n[process.capture]\nrestart = { finish_timeout_s = 4 }\n";
    let l = parse(text, &["dsp.restart.heartbeat_timeout_s=3.5"]).unwrap();
    let dsp = &l.process("dsp").unwrap().restart;
    assert_eq!(dsp.heartbeat_timeout, Some(Duration::from_secs_f64(3.5)));
    assert_eq!(dsp.heartbeat_limit(true), None, "no limit while draining");
    let tracker = &l.process("tracker").unwrap().restart;
    assert_eq!(tracker.heartbeat_timeout, None);
    assert_eq!(tracker.heartbeat_limit(false), None);
    assert_eq!(tracker.heartbeat_limit(true), None);
    // The draining limit is never shorter than the running one.
    let capture = &l.process("capture").unwrap().restart;
    assert_eq!(capture.heartbeat_limit(false), Some(Duration::from_secs(8)));
    assert_eq!(capture.heartbeat_limit(true), Some(Duration::from_secs(8)));

    // Too short to tell a hung process from a quiet one.
    let text = "[launch]\nname = \"x\"\n[process.dsp]\nrestart = { heartbeat_timeout_s = 1.5 }\n";
    let e = parse(text, &[]).unwrap_err();
    assert!(
        matches!(e, LaunchError::InvalidValue { ref field, .. } if field == "process.dsp.restart.heartbeat_timeout_s"),
        "{e}"
    );
    assert_eq!(line_of(&e), Some(4), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("1.5 s is too short") && msg.contains("at least 3 s") && msg.contains("0"),
        "{msg}"
    );
    let e = parse(
        "[launch]\nname = \"x\"\n[process.dsp]\n",
        &["dsp.restart.heartbeat_timeout_s=2"],
    )
    .unwrap_err();
    assert!(
        matches!(e.location().map(|l| &l.origin), Some(Origin::Override(_))),
        "{e}"
    );
    for bad in ["\"5\"", "-1", "true"] {
        let text = format!(
            "[launch]\nname = \"x\"\n[launch.restart]\nheartbeat_timeout_s = {bad}\n[process.dsp]\n"
        );
        let e = parse(&text, &[]).unwrap_err();
        assert!(
            matches!(e, LaunchError::InvalidValue { ref field, .. } if field == "launch.restart.heartbeat_timeout_s"),
            "{bad}: {e}"
        );
    }
    let e = parse(
        "[launch]\nname = \"x\"\n[launch.restart]\nfinish_timeout_s = -2\n[process.dsp]\n",
        &[],
    )
    .unwrap_err();
    assert!(
        matches!(e, LaunchError::InvalidValue { ref field, .. } if field == "launch.restart.finish_timeout_s"),
        "{e}"
    );
    // Listed among the keys a restart table takes.
    let e = parse(
        "[launch]\nname = \"x\"\n[process.dsp]\nrestart = { heartbeat_s = 5 }\n",
        &[],
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("heartbeat_timeout_s, finish_timeout_s"),
        "{e}"
    );
}

#[test]
fn nice_lowers_a_process_and_a_bad_value_is_refused_naming_the_field() {
    let l = parse(
        "[launch]\nname = \"m\"\n[process.recorder]\nnice = 10\n[process.dsp]\n",
        &[],
    )
    .unwrap();
    assert_eq!(l.process("recorder").unwrap().nice, 10);
    assert!(!l.process("recorder").unwrap().config.contains_key("nice"));
    assert_eq!(
        l.process("dsp").unwrap().nice,
        0,
        "the launcher's by default"
    );
    for bad in ["25", "-21", "\"low\"", "1.5"] {
        let e = parse(
            &format!("[launch]\nname = \"m\"\n[process.recorder]\nnice = {bad}\n"),
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("process.recorder.nice"), "{e}");
        assert_eq!(line_of(&e), Some(4), "{e}");
    }
}

#[test]
fn an_idle_scheduled_process_is_parsed_and_a_bad_policy_is_refused_naming_the_field() {
    let l = parse(
        "[launch]\nname = \"m\"\n[process.recorder]\nscheduling = \"idle\"\n[process.dsp]\n",
        &[],
    )
    .unwrap();
    let recorder = l.process("recorder").unwrap();
    assert_eq!(recorder.scheduling, Scheduling::Idle);
    assert!(!recorder.config.contains_key("scheduling"));
    assert_eq!(l.process("dsp").unwrap().scheduling, Scheduling::Normal);
    for bad in ["\"fifo\"", "1", "true"] {
        let e = parse(
            &format!("[launch]\nname = \"m\"\n[process.recorder]\nscheduling = {bad}\n"),
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("process.recorder.scheduling"), "{e}");
        assert_eq!(line_of(&e), Some(4), "{e}");
    }
}

#[test]
fn a_process_that_is_off_is_left_out_and_not_waited_for() {
    let text = r#"
[launch]
name = "optional"
[process.recorder]
[process.bridge]
service = "recorder"
enabled = false
after = ["recorder"]
[process.capture]
after = ["recorder", "bridge"]
"#;
    let off = parse(text, &[]).unwrap();
    let names: Vec<_> = off.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["recorder", "capture"]);
    assert_eq!(off.processes[1].after, ["recorder"]);

    let on = parse(text, &["bridge.enabled=true"]).unwrap();
    let names: Vec<_> = on.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["recorder", "bridge", "capture"]);
    assert_eq!(on.processes[2].after, ["recorder", "bridge"]);
    // `enabled` is the launcher's, not the service's.
    assert!(!on.processes[1].config.contains_key("enabled"));

    let e = parse(text, &["bridge.enabled=\"yes\""]).unwrap_err();
    assert!(e.to_string().contains("process.bridge.enabled"), "{e}");
}
