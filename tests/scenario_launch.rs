//! `launch/scenario.toml`: one launch file for every scenario and both odometry methods. A short
//! cut of a scenario runs end to end with ICP (tracks) and with the grid search (maps and
//! keypoints), and its metrics say the share of the distance and of invalid steps.

mod common;

use common::{assert_ok, launch, launch_file, logs};

fn run(method: &str, extra: &[&str]) -> serde_json::Value {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let mut cmd = launch(launch_file("scenario.toml"), &run_dir);
    for s in [
        "capture.max_frames=25",
        "recorder.foxglove=false",
        r#"recorder.topics=["ground_truth", "trajectory"]"#,
    ]
    .iter()
    .chain(extra)
    {
        cmd.args(["--set", s]);
    }
    let out = cmd
        .args(["--set", &format!("matcher.method={method}")])
        .output()
        .unwrap();
    assert_ok(&out);
    let text = std::fs::read_to_string(run_dir.join("metrics.json"))
        .unwrap_or_else(|e| panic!("{e}\n{}", logs(&run_dir)));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn one_launch_file_runs_a_scenario_with_each_odometry_method() {
    for method in ["fused", "icp", "grid"] {
        let m = run(
            method,
            &[
                "capture.layout=dense",
                "capture.path=loop",
                "capture.seed=5",
            ],
        );
        assert_eq!(m["frames"], 25, "{method}: {m}");
        assert_eq!(m["odometry_steps"], 24, "{method}");
        let invalid = m["odometry_invalid_steps"].as_u64().unwrap();
        assert!(invalid <= 24);
        let pct = m["ate_mean_pct_of_distance"].as_f64().unwrap();
        let expected =
            100.0 * m["ate_mean_m"].as_f64().unwrap() / m["path_length_m"].as_f64().unwrap();
        assert!(
            (pct - expected).abs() < 1e-9,
            "{method}: {pct} vs {expected}"
        );
        // 2.4 s at 4 km/h: 2.67 m.
        assert!((m["path_length_m"].as_f64().unwrap() - 2.4 / 3.6 * 4.0).abs() < 0.01);
    }
}

#[test]
fn the_iwr1443_on_a_ground_platform_runs_the_same_file() {
    let m = run(
        "icp",
        &[
            "capture.radar=iwr1443",
            "capture.mount_height_m=0.5",
            "capture.layout=sparse",
            "capture.path=straight",
        ],
    );
    assert_eq!(m["frames"], 25);
}

#[test]
fn a_bad_scenario_value_is_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let out = launch(launch_file("scenario.toml"), tmp.path().join("r"))
        .args(["--set", "capture.corner_radius_m=0.2"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("corner_radius_m"), "{err}");
}
