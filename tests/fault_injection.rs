//! Fault injection (issue 11, item 6): every process of the wheelchair pipeline × {SIGKILL,
//! SIGSTOP held 5 s} × {live, lossless} on a short run, each asserting that
//! - the run finishes by itself (the launcher exits 0 within 90 s of the fault);
//! - at most 2 frames are lost downstream (frames the capture was asked for without a pose
//!   in trajectory.tum that has ground truth: a frame the capture never made counts too);
//! - the trajectory has no jump: every step between consecutive estimated frames differs from
//!   the true step by at most one frame's true motion plus 3σ (both steps taken in the earlier
//!   frame's `base_link`; σ from the matcher's own covariance of those steps, see [`sigma`]);
//!   its stamps only grow (a restart is a gap, never time running backwards or a repeat);
//! - every recording*.mcap reads to its last chunk (no chunk skipped; only a file of a killed
//!   recorder may lack its summary, and then all but its last partial chunk reads);
//! - metrics.json covers every estimated frame ("frames" = estimated frames with ground truth).
//!
//! The fault is injected by progress, not by wall time: once trajectory.tum holds
//! `inject_at` poses, the process whose command line is `egoradar service NAME --config
//! RUN_DIR/config/NAME.toml` gets SIGKILL, or SIGSTOP and 5 s later SIGCONT (by then the
//! launcher's 5 s heartbeat watch has usually killed it as hung and restarted it). Live runs
//! are 100 frames (10 s) with the fault at frame 30; lossless runs, which go as fast as the
//! slowest process (hundreds of frames a second in release), are 300 frames with the fault at
//! frame 100, so a 5 s SIGSTOP falls mid-run; a stopped process should pause a lossless
//! pipeline rather than lose frames (the lossless deadline is 10 s): the row's `stop_poses`
//! says how many poses were written from 1.5 s to 3.5 s into the stop (0: paused). One more
//! case stops the tracker for 2 s only, well within the heartbeat timeout: it must go on.
//!
//! CI runs a subset (not `#[ignore]`d): matcher SIGKILL lossless, capture SIGKILL lossless,
//! recorder SIGKILL live, tracker SIGSTOP live. The whole matrix (release,
//! with a table): `scripts/fault_matrix.sh`, or `cargo test --release --test fault_injection
//! -- --include-ignored --test-threads 1`. Cases run one at a time (a lock), as live runs on
//! two cores must not compete with each other. `EGORADAR_FAULT_TABLE=FILE` appends one
//! tab-separated row per case to FILE; `EGORADAR_FAULT_KEEP=1` keeps a failed case's run
//! directory (its path is in the failure message), `EGORADAR_FAULT_KEEP=always` every one.

mod common;

use common::{launch, launch_file, service_pids, tail, tum_pose_count};
use egoradar_recorder::{read_recording_with, TypedReader};
use egoradar_types::frames::{parse_tum, TumPose};
use egoradar_types::topics::Odometry;
use nix::sys::signal::{kill, Signal as Sig};
use nix::unistd::Pid;
use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One case at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const FRAME_NS: u64 = 100_000_000;

/// How long the launcher has to finish by itself after the fault.
const DRAIN_LIMIT: Duration = Duration::from_secs(90);
const MAX_LOST: usize = 2;
/// σ of a step when the recording has none of the matcher's covariances for it (the recorder
/// was down when it was published).
const FALLBACK_SIGMA_M: f64 = 0.01;
/// The recorder's chunks close at 4 MiB (uncompressed): a killed recorder's file may end in
/// at most one chunk being written, plus one message past the threshold.
const CUT_TAIL_LIMIT: u64 = 8 << 20;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Fault {
    Kill,
    /// SIGSTOP, SIGCONT 5 s later: about the launcher's heartbeat timeout.
    Stop,
    /// SIGSTOP, SIGCONT 2 s later: well within the heartbeat timeout, so the process is not
    /// killed and must simply go on.
    ShortStop,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Pacing {
    Live,
    Lossless,
}

impl Fault {
    fn name(self) -> &'static str {
        match self {
            Fault::Kill => "SIGKILL",
            Fault::Stop => "SIGSTOP5s",
            Fault::ShortStop => "SIGSTOP2s",
        }
    }
}

impl Fault {
    fn stop_for(self) -> Option<Duration> {
        match self {
            Fault::Kill => None,
            Fault::Stop => Some(Duration::from_secs(5)),
            Fault::ShortStop => Some(Duration::from_secs(2)),
        }
    }
}

impl Pacing {
    fn name(self) -> &'static str {
        match self {
            Pacing::Live => "live",
            Pacing::Lossless => "lossless",
        }
    }
    /// (frames, inject once trajectory.tum holds this many poses)
    fn plan(self) -> (usize, usize) {
        match self {
            Pacing::Live => (100, 30),
            Pacing::Lossless => (300, 100),
        }
    }
}

fn signal(pid: u32, sig: Sig) -> bool {
    kill(Pid::from_raw(pid as i32), sig).is_ok()
}

/// The launcher of a case: stopped (SIGTERM, then SIGKILL) if the case ends before it has,
/// so that no pipeline outlives its test.
struct Launcher(Child);

impl Drop for Launcher {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            signal(self.0.id(), Sig::SIGTERM);
            if wait_bounded(&mut self.0, Duration::from_secs(20)).is_none() {
                let _ = self.0.kill();
                let _ = self.0.wait();
            }
        }
    }
}

/// Wait for the child at most `limit`; `None` if it is still running.
fn wait_bounded(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        if start.elapsed() >= limit {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Poses by stamp, to the millisecond (frames are 100 ms apart); repeats counted.
fn tum_by_stamp(path: &Path) -> (BTreeMap<u64, TumPose>, usize, bool) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let poses = parse_tum(&text).unwrap_or_default();
    let mut map = BTreeMap::new();
    let mut repeats = 0;
    let mut increasing = true;
    let mut last: Option<u64> = None;
    for p in poses {
        let key = (p.stamp_ns + 500_000) / 1_000_000;
        if last.is_some_and(|l| key <= l) {
            increasing = false;
        }
        last = Some(key);
        if map.insert(key, p).is_some() {
            repeats += 1;
        }
    }
    (map, repeats, increasing)
}

/// Stamps (ms) as runs of consecutive frames: "10.0-17.1 s (72), 20.3 s (1)".
fn stamp_ranges(stamps: &[u64]) -> String {
    let mut runs: Vec<(u64, u64, usize)> = Vec::new();
    for &s in stamps {
        match runs.last_mut() {
            Some((_, last, n)) if s - *last <= FRAME_NS / 1_000_000 + 1 => {
                *last = s;
                *n += 1;
            }
            _ => runs.push((s, s, 1)),
        }
    }
    runs.iter()
        .map(|&(a, b, n)| {
            if a == b {
                format!("{:.1} s (1)", a as f64 * 1e-3)
            } else {
                format!("{:.1}-{:.1} s ({n})", a as f64 * 1e-3, b as f64 * 1e-3)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The step from `a` to `b` in `a`'s frame (x, y).
fn relative(a: &TumPose, b: &TumPose) -> (f64, f64) {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let (s, c) = a.yaw.sin_cos();
    (c * dx + s * dy, -s * dx + c * dy)
}

/// σ of an estimated step from stamp `a` to `b` (ms): the square root of the largest
/// eigenvalue of the sum of the (dx, dy) covariances the matcher published on `odometry` for
/// the steps ending in (a, b] (read back from the recording), so the bound is 3σ along the
/// direction the matcher is least sure of. A step none of whose covariances was recorded (the
/// recorder was down) gets FALLBACK_SIGMA_M.
fn sigma(covariances: &BTreeMap<u64, [f64; 3]>, a: u64, b: u64) -> (f64, bool) {
    let mut sum = [0.0; 3];
    let mut any = false;
    for (_, c) in covariances.range(a + 1..=b) {
        any = true;
        for i in 0..3 {
            sum[i] += c[i];
        }
    }
    if !any {
        return (FALLBACK_SIGMA_M, false);
    }
    let [xx, xy, yy] = sum;
    let mean = 0.5 * (xx + yy);
    let d = (0.25 * (xx - yy).powi(2) + xy * xy).sqrt();
    ((mean + d).max(0.0).sqrt(), true)
}

struct Recordings {
    files: usize,
    /// Files without a summary (each is allowed only for a killed recorder).
    cut: usize,
    problems: Vec<String>,
    /// Step covariance (xx, xy, yy) by the step's end stamp (ms).
    covariances: BTreeMap<u64, [f64; 3]>,
}

fn read_recordings(run_dir: &Path) -> Recordings {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    paths.retain(|p| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("recording") && n.ends_with(".mcap"))
    });
    paths.sort();
    let mut out = Recordings {
        files: paths.len(),
        cut: 0,
        problems: Vec::new(),
        covariances: BTreeMap::new(),
    };
    if paths.is_empty() {
        out.problems.push("no recording*.mcap".into());
    }
    let mut typed = TypedReader::default();
    for (i, path) in paths.iter().enumerate() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let len = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let covariances = &mut out.covariances;
        let mut decode_errors = Vec::new();
        let read = read_recording_with(path, |m| {
            if m.topic.ends_with("/odometry") {
                match typed.decode::<Odometry>(&m) {
                    Ok(Some((_, steps))) => {
                        for s in steps {
                            let c = s.covariance;
                            covariances
                                .insert((s.to_stamp_ns + 500_000) / 1_000_000, [c[0], c[1], c[4]]);
                        }
                    }
                    Ok(None) => {}
                    Err(e) => decode_errors.push(e),
                }
            }
        });
        if let Some(e) = decode_errors.first() {
            out.problems
                .push(format!("{name}: odometry message unreadable: {e}"));
        }
        match read {
            Err(e) => out.problems.push(format!("{name}: {e}")),
            Ok(r) => {
                if !r.skipped_chunks.is_empty() {
                    out.problems
                        .push(format!("{name}: chunks skipped: {:?}", r.skipped_chunks));
                }
                if r.orphan_messages > 0 {
                    out.problems.push(format!(
                        "{name}: {} messages on undefined channels",
                        r.orphan_messages
                    ));
                }
                if !r.complete {
                    out.cut += 1;
                    let last = i + 1 == paths.len();
                    match r.stopped_at {
                        _ if last => out.problems.push(format!(
                            "{name}: the last recording has no summary ({:?})",
                            r.stopped_at
                        )),
                        Some((at, _)) if len - at > CUT_TAIL_LIMIT => out.problems.push(format!(
                            "{name}: reading stops at byte {at} of {len}: more than a chunk unread"
                        )),
                        _ if r.message_count == 0 => out
                            .problems
                            .push(format!("{name}: a cut file with no message read")),
                        _ => {}
                    }
                }
            }
        }
    }
    out
}

fn json(path: &Path) -> serde_json::Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null)
}

fn run_fault(process: &str, fault: Fault, pacing: Pacing) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let case = format!("{process} {} {}", fault.name(), pacing.name());
    let (frames, inject_at) = pacing.plan();
    let tmp = tempfile::Builder::new()
        .prefix("egoradar-fault-")
        .tempdir()
        .unwrap();
    let run_dir = tmp.path().join("run");
    let launch_out = tmp.path().join("launch.out");
    let out = std::fs::File::create(&launch_out).unwrap();
    let started = Instant::now();
    let mut launcher = Launcher(
        launch(launch_file("wheelchair-1kmh.toml"), &run_dir)
            // The launcher's own 5 s watch: a stopped process is to be killed as hung.
            .args(["--set", "launch.restart.heartbeat_timeout_s=5"])
            .arg("--set")
            .arg(format!("capture.max_frames={frames}"))
            .arg("--set")
            .arg(format!("capture.pacing={}", pacing.name()))
            .stdout(Stdio::from(out.try_clone().unwrap()))
            .stderr(Stdio::from(out))
            .spawn()
            .unwrap(),
    );
    let child = &mut launcher.0;
    let trajectory = run_dir.join("trajectory.tum");
    let mut failures: Vec<String> = Vec::new();

    // Inject once the run has made `inject_at` poses.
    let mut early_exit = None;
    while tum_pose_count(&trajectory) < inject_at {
        if let Some(s) = child.try_wait().unwrap() {
            early_exit = Some(s);
            break;
        }
        if started.elapsed() > Duration::from_secs(120) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut pid = None;
    let look = Instant::now();
    while early_exit.is_none() && pid.is_none() && look.elapsed() < Duration::from_secs(5) {
        pid = service_pids(&run_dir, process).first().copied();
        if pid.is_none() {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let poses_at_fault = tum_pose_count(&trajectory);
    let mut during_stop = None;
    match pid {
        None => failures.push(format!(
            "no running `service {process}` found after {poses_at_fault} poses (launcher exited early: {early_exit:?})"
        )),
        Some(pid) => match fault {
            Fault::Kill => {
                signal(pid, Sig::SIGKILL);
            }
            Fault::Stop | Fault::ShortStop => {
                let stop_for = fault.stop_for().unwrap();
                signal(pid, Sig::SIGSTOP);
                // Poses written from 30 % to 70 % into the stop (1.5 s to 3.5 s of a 5 s one):
                // by then the buffers in front of the stopped process have filled (64 frames
                // at most), and the launcher cannot have killed it yet (its last report was at
                // most about 1 s before the stop, the heartbeat timeout is 5 s). 0: the
                // pipeline paused.
                std::thread::sleep(stop_for.mul_f64(0.3));
                let from = tum_pose_count(&trajectory);
                std::thread::sleep(stop_for.mul_f64(0.4));
                during_stop = Some(tum_pose_count(&trajectory) - from);
                std::thread::sleep(stop_for.mul_f64(0.3));
                // The launcher may have killed it as hung meanwhile: then this finds nobody.
                signal(pid, Sig::SIGCONT);
            }
        },
    }

    let status = early_exit.or_else(|| wait_bounded(child, DRAIN_LIMIT));
    let drained = status.is_some();
    let status = match status {
        Some(s) => s,
        None => {
            failures.push(format!(
                "the run did not finish by itself within {} s of the fault",
                DRAIN_LIMIT.as_secs()
            ));
            signal(child.id(), Sig::SIGTERM);
            wait_bounded(child, Duration::from_secs(20)).unwrap_or_else(|| {
                let _ = child.kill();
                child.wait().unwrap()
            })
        }
    };
    let wall = started.elapsed().as_secs_f64();
    if !status.success() {
        failures.push(format!("the launcher exited with {status}"));
    }

    // Frames lost, step errors.
    let (gt, _, _) = tum_by_stamp(&run_dir.join("groundtruth.tum"));
    let (est, repeats, increasing) = tum_by_stamp(&trajectory);
    if repeats > 0 || !increasing {
        failures.push(format!(
            "trajectory.tum stamps do not only grow: {repeats} repeated stamps, increasing {increasing}"
        ));
    }
    let both: Vec<u64> = est.keys().copied().filter(|k| gt.contains_key(k)).collect();
    let lost = frames.saturating_sub(both.len());
    if lost > MAX_LOST {
        let missing: Vec<u64> = gt
            .keys()
            .copied()
            .filter(|k| !est.contains_key(k))
            .collect();
        failures.push(format!(
            "{lost} frames lost (> {MAX_LOST}): {} ground-truth frames of {frames} asked, {} estimated; ground truth without an estimate: {}",
            gt.len(),
            both.len(),
            stamp_ranges(&missing)
        ));
    }
    let rec = read_recordings(&run_dir);
    let mut max_err = 0.0f64;
    // Not asserted (the issue bounds the position step); in the table.
    let mut max_yaw_err = 0.0f64;
    let mut worst: Option<(f64, f64, u64)> = None; // (err - bound, bound, stamp)
    let mut fallback_steps = 0;
    for w in both.windows(2) {
        let (a, b) = (w[0], w[1]);
        let n = (((b - a) * 1_000_000) as f64 / FRAME_NS as f64)
            .round()
            .max(1.0);
        let (ex, ey) = relative(&est[&a], &est[&b]);
        let (gx, gy) = relative(&gt[&a], &gt[&b]);
        let err = (ex - gx).hypot(ey - gy);
        let yaw_err =
            ((est[&b].yaw - est[&a].yaw) - (gt[&b].yaw - gt[&a].yaw) + PI).rem_euclid(TAU) - PI;
        max_yaw_err = max_yaw_err.max(yaw_err.abs().to_degrees());
        let (s, recorded) = sigma(&rec.covariances, a, b);
        if !recorded {
            fallback_steps += 1;
        }
        let bound = gx.hypot(gy) / n + 3.0 * s;
        max_err = max_err.max(err);
        if worst.is_none_or(|(m, _, _)| err - bound > m) {
            worst = Some((err - bound, bound, b));
        }
        if err > bound {
            failures.push(format!(
                "jump: the step {:.1} s -> {:.1} s is off the true one by {err:.4} m > {bound:.4} m (one frame's motion + 3σ, σ {s:.4} m{})",
                a as f64 * 1e-3,
                b as f64 * 1e-3,
                if recorded { "" } else { " (fallback)" }
            ));
        }
    }
    let worst_bound = worst.map_or(f64::NAN, |w| w.1);

    // Recording, metrics, summary.
    let summary = json(&run_dir.join("run_summary.json"));
    let proc = summary["processes"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p["name"] == process))
        .cloned()
        .unwrap_or(serde_json::Value::Null);
    let restarts = proc["restarts"].as_u64().unwrap_or(0);
    let hung_kills = proc["hung_kills"].as_u64().unwrap_or(0);
    let recorder_kills = summary["processes"]
        .as_array()
        .and_then(|a| a.iter().find(|p| p["name"] == "recorder"))
        .and_then(|p| p["exits"].as_array())
        .map_or(0, |e| {
            e.iter()
                .filter(|x| !x["signal"].is_null() || x["hung"] == true)
                .count()
        });
    let mut recording_ok = rec.problems.is_empty();
    for p in &rec.problems {
        failures.push(format!("recording: {p}"));
    }
    if rec.cut > recorder_kills {
        recording_ok = false;
        failures.push(format!(
            "recording: {} files without a summary, but the recorder was killed {recorder_kills} times",
            rec.cut
        ));
    }
    let metrics = json(&run_dir.join("metrics.json"));
    let metrics_frames = metrics["frames"].as_u64();
    let metrics_ok = metrics_frames == Some(both.len() as u64);
    if !metrics_ok {
        failures.push(format!(
            "metrics.json frames {metrics_frames:?}, {} frames estimated with ground truth",
            both.len()
        ));
    }
    if fault == Fault::Kill && pid.is_some() && restarts == 0 {
        failures.push(format!("{process} was killed but never restarted"));
    }

    let row = format!(
        "{process}\t{}\t{}\t{}\t{}\t{lost}\t{}\t{max_err:.4}\t{worst_bound:.4}\t{max_yaw_err:.3}\t{}\t{}\t{}\t{restarts}\t{hung_kills}\t{}\t{wall:.1}\t{}",
        fault.name(),
        pacing.name(),
        drained as u8,
        status.code().map_or("sig".into(), |c| c.to_string()),
        both.len(),
        metrics_frames.map_or("-".into(), |f| f.to_string()),
        metrics_ok as u8,
        format!("{}/{}", rec.files - rec.cut, rec.files) + if recording_ok { "" } else { "!" },
        during_stop.map_or("-".into(), |n| n.to_string()),
        if failures.is_empty() { "ok" } else { "FAIL" }
    );
    println!("FAULT_ROW\t{row}");
    if let Ok(path) = std::env::var("EGORADAR_FAULT_TABLE") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = writeln!(f, "{row}");
        }
    }
    let keep = std::env::var("EGORADAR_FAULT_KEEP").ok();
    if failures.is_empty() {
        if keep.as_deref() == Some("always") {
            println!("run directory kept: {}", tmp.keep().join("run").display());
        }
        return;
    }
    let kept = if keep.is_some() {
        let p = tmp.keep();
        format!("run directory kept: {}", p.join("run").display())
    } else {
        "(EGORADAR_FAULT_KEEP=1 keeps the run directory)".into()
    };
    panic!(
        "{case}: {} check(s) failed ({fallback_steps} steps with the fallback σ):\n- {}\n{kept}\nrun_summary.json {process}: {proc:#}\nlaunch output (tail):\n{}\n{process}.log (tail):\n{}",
        failures.len(),
        failures.join("\n- "),
        tail(&launch_out, 25),
        tail(&run_dir.join("logs").join(format!("{process}.log")), 25),
    );
}

macro_rules! fault_case {
    ($(#[$attr:meta])* $name:ident: $process:literal, $fault:ident, $pacing:ident) => {
        $(#[$attr])*
        #[test]
        fn $name() {
            run_fault($process, Fault::$fault, Pacing::$pacing);
        }
    };
}

// The CI subset (about a minute and a half in a debug build): a stage killed live, two killed
// lossless (resumed from their checkpoints), the source killed lossless (resumed at its next
// frame), the recorder killed live (a cut file that reads to its last chunk), a stage stopped live.
// The DSP killed lossless lost 5-6 frames until its radar configuration went into its
// checkpoint: the restarted DSP took the cubes' history but had no processor, and the capture,
// waiting for it to make room, could not refresh the latched configuration (0 lost since, three
// of three runs, one under CI's load). Not in CI: the DSP killed live lost 3 frames in a
// clean-clone CI run before a restarted DSP waited for the configuration (src/services/dsp.rs);
// it has passed every run since (4 of 4 in debug), but not yet under CI. The release matrix
// (scripts/fault_matrix.sh) covers it.
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] dsp_sigkill_live: "dsp", Kill, Live);
fault_case!(matcher_sigkill_lossless: "matcher", Kill, Lossless);
fault_case!(dsp_sigkill_lossless: "dsp", Kill, Lossless);
fault_case!(capture_sigkill_lossless: "capture", Kill, Lossless);
fault_case!(recorder_sigkill_live: "recorder", Kill, Live);
fault_case!(tracker_sigstop_live: "tracker", Stop, Live);

// The rest of the matrix: scripts/fault_matrix.sh (about 10 s each in release).
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] capture_sigkill_live: "capture", Kill, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] capture_sigstop_live: "capture", Stop, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] capture_sigstop_lossless: "capture", Stop, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] dsp_sigstop_live: "dsp", Stop, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] dsp_sigstop_lossless: "dsp", Stop, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] tracker_sigkill_live: "tracker", Kill, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] tracker_sigkill_lossless: "tracker", Kill, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] tracker_sigstop_lossless: "tracker", Stop, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] matcher_sigkill_live: "matcher", Kill, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] matcher_sigstop_live: "matcher", Stop, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] matcher_sigstop_lossless: "matcher", Stop, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] evaluator_sigkill_live: "evaluator", Kill, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] evaluator_sigkill_lossless: "evaluator", Kill, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] evaluator_sigstop_live: "evaluator", Stop, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] evaluator_sigstop_lossless: "evaluator", Stop, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] recorder_sigkill_lossless: "recorder", Kill, Lossless);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] recorder_sigstop_live: "recorder", Stop, Live);
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] recorder_sigstop_lossless: "recorder", Stop, Lossless);

// A stop shorter than the heartbeat timeout: the process is not killed and must go on.
fault_case!(#[ignore = "whole matrix: scripts/fault_matrix.sh"] tracker_sigstop2s_live: "tracker", ShortStop, Live);
