//! The run directory's TUM files agree with `metrics.json` in the real evo (`evo_ape`, from
//! PyPI): both are `base_link` in `odom`, so evo's unaligned APE is the evaluator's ATE.

mod common;

use common::{assert_ok, launch, launch_file, logs};
use std::path::Path;
use std::process::Command;

/// One statistic (`mean`, `rmse`, `max`) of `evo_ape tum GT EST [ARGS]`'s printed table.
fn evo_stat(run_dir: &Path, args: &[&str], stat: &str) -> f64 {
    let out = Command::new("evo_ape")
        .current_dir(run_dir)
        .args(["tum", "groundtruth.tum", "trajectory.tum", "--no_warnings"])
        .args(args)
        .output()
        .expect("evo_ape runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "evo_ape failed: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    text.lines()
        .find_map(|l| {
            let mut it = l.split_whitespace();
            (it.next() == Some(stat)).then(|| it.next()?.parse().ok())?
        })
        .unwrap_or_else(|| panic!("no `{stat}` in evo_ape's output:\n{text}"))
}

fn evo_installed() -> bool {
    Command::new("evo_ape").arg("--help").output().is_ok()
}

#[test]
fn evo_ape_on_the_run_files_equals_metrics_json() {
    if !evo_installed() {
        // CI installs evo (.ci/run); there its absence is a failure, not a skip.
        assert!(
            std::env::var_os("CI").is_none(),
            "evo_ape is not installed (pip install evo)"
        );
        eprintln!("skipped: evo_ape is not installed (pip install evo)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let out = launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
        .args(["--set", "capture.max_frames=60"])
        .output()
        .unwrap();
    assert_ok(&out);
    let metrics: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("metrics.json"))
            .unwrap_or_else(|e| panic!("metrics.json: {e}\n{}", logs(&run_dir))),
    )
    .unwrap();
    let m = |key: &str| metrics[key].as_f64().unwrap_or_else(|| panic!("{key}"));
    assert_eq!(metrics["frames"].as_u64(), Some(60), "{metrics}");
    // evo prints 6 decimals; the files hold 6 decimals of a metre.
    for (stat, key) in [
        ("mean", "ate_mean_m"),
        ("rmse", "ate_rmse_m"),
        ("max", "ate_max_m"),
    ] {
        let evo = evo_stat(&run_dir, &[], stat);
        assert!(
            (evo - m(key)).abs() < 2e-6,
            "evo APE {stat} {evo} m, metrics.json {key} {} m",
            m(key)
        );
    }
    let evo_yaw = evo_stat(&run_dir, &["-r", "angle_deg"], "rmse");
    assert!(
        (evo_yaw - m("ate_yaw_rmse_deg")).abs() < 1e-4,
        "evo APE angle rmse {evo_yaw} deg, metrics.json ate_yaw_rmse_deg {}",
        m("ate_yaw_rmse_deg")
    );
}
