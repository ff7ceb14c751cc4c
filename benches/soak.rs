//! Soak under faults (issue 11, item 7): a long live wheelchair run with a random fault every
//! N seconds, printing per fault kind the frames lost and the recovery time, and per process
//! the resident memory and its growth.
//!
//! `cargo bench --bench soak -- --minutes 30 --fault-every 60 --seed 1` (release). Options:
//! `--minutes M` (sensor time, default 30), `--fault-every S` (default 60), `--seed N`
//! (default 1), `--stop-s S` (SIGSTOP length, default 5), `--run-dir DIR` (default a temporary
//! directory, deleted at the end), `--keep` (keep the run directory), `--full-recording`
//! (record every topic; 30 min of it is about 20 GB: by default the cubes and the two maps are
//! left out of the recording, which keeps 30 min to a few hundred MB). `EGORADAR_BIN=PATH`
//! runs another `egoradar` executable than the one cargo built (e.g. a copy, so that a rebuild
//! during the soak does not change what the launcher restarts).
//!
//! The run: `launch/wheelchair-1kmh.toml` with `capture.pacing=live`, `capture.max_frames =
//! minutes * 600` (10 Hz), `capture.distance_m` long enough for that at 1 km/h (the corridor
//! of pillars is built that long; at most 1000 m, so beyond 60 min the speed is lowered), and
//! `launch.restart.max_restarts` raised (a daemon under a fault a minute must restart each
//! process more than the launch file's 3 times). Every `--fault-every` seconds one process of
//! capture, dsp, tracker, matcher, evaluator, recorder is picked at random and gets SIGKILL or
//! a SIGSTOP held for `--stop-s` seconds and then SIGCONT (which the launcher's 5 s heartbeat
//! watch usually turns into a hung kill and a restart first).
//!
//! Definitions (what the tables print):
//! - frames lost: ground-truth frames (groundtruth.tum) without a pose in trajectory.tum. A
//!   missing frame is charged to the fault whose window holds it: from 2 s of sensor time
//!   before the sensor time at the fault (the frames in flight) to 2 s before the next fault's;
//!   those before the first fault's window are printed as "before any fault".
//! - pose recovery: from the fault (the signal sent) until trajectory.tum gets a pose stamped
//!   after the sensor time at the fault (the last ground-truth stamp written when the signal
//!   was sent), watched every 20 ms. For faults of the evaluator and the recorder, which are
//!   not on the pose path, this is just the pipeline's latency.
//! - health recovery: from the fault until the faulted process (any instance) publishes its
//!   next health report (the reports' own stamps, read back from the recording's `health`
//!   channel).
//! - memory: RssAnon (private anonymous resident memory, where a leak shows) from
//!   /proc/PID/status every second, per instance (a restart is a new instance, tracked by the
//!   process's command line `service NAME --config RUN_DIR/config/NAME.toml`). An instance's
//!   start value is its first sample at least 10 s after it appeared (buffers sized), its end
//!   value its last sample; growth per hour is (end - start) / lifetime, printed for instances
//!   that lived at least 120 s.

use egoradar_recorder::read_recording_with;
use egoradar_types::msg::{name32_str, HealthHeader};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const PROCESSES: [&str; 6] = [
    "capture",
    "dsp",
    "tracker",
    "matcher",
    "evaluator",
    "recorder",
];
const WARM_UP: Duration = Duration::from_secs(10);

struct Args {
    minutes: f64,
    fault_every: f64,
    seed: u64,
    stop_s: f64,
    run_dir: Option<PathBuf>,
    keep: bool,
    full_recording: bool,
}

fn args() -> Args {
    let mut a = Args {
        minutes: 30.0,
        fault_every: 60.0,
        seed: 1,
        stop_s: 5.0,
        run_dir: None,
        keep: false,
        full_recording: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().unwrap_or_else(|| panic!("{name} needs a value"));
        match arg.as_str() {
            "--minutes" => a.minutes = value("--minutes").parse().expect("--minutes"),
            "--fault-every" => a.fault_every = value("--fault-every").parse().expect("--fault-every"),
            "--seed" => a.seed = value("--seed").parse().expect("--seed"),
            "--stop-s" => a.stop_s = value("--stop-s").parse().expect("--stop-s"),
            "--run-dir" => a.run_dir = Some(value("--run-dir").into()),
            "--keep" => a.keep = true,
            "--full-recording" => a.full_recording = true,
            // cargo bench passes --bench to harness = false binaries.
            "--bench" => {}
            other => panic!("unknown argument {other} (--minutes, --fault-every, --seed, --stop-s, --run-dir, --keep, --full-recording)"),
        }
    }
    assert!(a.minutes > 0.0 && a.fault_every > 0.0 && a.stop_s >= 0.0);
    a
}

/// splitmix64: the faults are reproducible from the seed without another dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The running processes of this run: (name, pid) of each `egoradar service NAME --config
/// RUN_DIR/config/NAME.toml`.
fn find_all(run_dir: &Path) -> Vec<(&'static str, u32)> {
    let configs: Vec<(&'static str, String)> = PROCESSES
        .iter()
        .map(|p| {
            let c = run_dir.join("config").join(format!("{p}.toml"));
            (*p, c.to_string_lossy().into_owned())
        })
        .collect();
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in entries.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        for (name, config) in &configs {
            let matches = args.windows(4).any(|w| {
                w[0] == b"service"
                    && w[1] == name.as_bytes()
                    && w[2] == b"--config"
                    && w[3] == config.as_bytes()
            });
            if matches {
                found.push((*name, pid));
            }
        }
    }
    found
}

fn find_pids(run_dir: &Path, process: &str) -> Vec<u32> {
    find_all(run_dir)
        .into_iter()
        .filter(|(n, _)| *n == process)
        .map(|(_, p)| p)
        .collect()
}

fn rss_anon_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("RssAnon:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
}

fn signal(pid: u32, sig: nix::sys::signal::Signal) -> bool {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).is_ok()
}

/// Lines appended to a text file since the last call (whole lines only).
struct Tail {
    path: PathBuf,
    offset: u64,
    partial: String,
}

impl Tail {
    fn new(path: PathBuf) -> Self {
        Self {
            path,
            offset: 0,
            partial: String::new(),
        }
    }
    fn stamps(&mut self) -> Vec<u64> {
        let mut out = Vec::new();
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return out;
        };
        if f.seek(SeekFrom::Start(self.offset)).is_err() {
            return out;
        }
        let mut buf = String::new();
        if let Ok(n) = f.read_to_string(&mut buf) {
            self.offset += n as u64;
        }
        self.partial.push_str(&buf);
        while let Some(i) = self.partial.find('\n') {
            let line: String = self.partial.drain(..=i).collect();
            if let Some(s) = tum_stamp_ns(&line) {
                out.push(s);
            }
        }
        out
    }
}

/// The stamp of a TUM line, to the millisecond (the frames are 100 ms apart).
fn tum_stamp_ns(line: &str) -> Option<u64> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return None;
    }
    let t: f64 = line.split_whitespace().next()?.parse().ok()?;
    Some((t * 1e3).round() as u64 * 1_000_000)
}

/// Poses (x, y, yaw) by stamp to the millisecond (ns).
fn tum_poses(path: &Path) -> BTreeMap<u64, (f64, f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    egoradar_types::frames::parse_tum(&text)
        .unwrap_or_default()
        .into_iter()
        .map(|p| {
            (
                (p.stamp_ns + 500_000) / 1_000_000 * 1_000_000,
                (p.x, p.y, p.yaw),
            )
        })
        .collect()
}

/// Per step between consecutive frames estimated with ground truth: (end stamp, |estimated
/// step - true step| in the earlier frame (m), yaw step error (rad)).
fn step_errors(
    gt: &BTreeMap<u64, (f64, f64, f64)>,
    est: &BTreeMap<u64, (f64, f64, f64)>,
) -> Vec<(u64, f64, f64)> {
    let both: Vec<u64> = est.keys().copied().filter(|k| gt.contains_key(k)).collect();
    let rel = |a: (f64, f64, f64), b: (f64, f64, f64)| {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (s, c) = a.2.sin_cos();
        let dyaw = (b.2 - a.2 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        (c * dx + s * dy, -s * dx + c * dy, dyaw)
    };
    both.windows(2)
        .map(|w| {
            let e = rel(est[&w[0]], est[&w[1]]);
            let g = rel(gt[&w[0]], gt[&w[1]]);
            let yaw = (e.2 - g.2 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            (w[1], (e.0 - g.0).hypot(e.1 - g.1), yaw)
        })
        .collect()
}

/// Stamps (ns) as runs of consecutive frames: "10.0-17.1 (72)".
fn stamp_ranges(stamps: &[u64]) -> String {
    let mut runs: Vec<(u64, u64, usize)> = Vec::new();
    for &s in stamps {
        match runs.last_mut() {
            Some((_, last, n)) if s - *last <= 101_000_000 => {
                *last = s;
                *n += 1;
            }
            _ => runs.push((s, s, 1)),
        }
    }
    runs.iter()
        .map(|&(a, b, n)| format!("{:.1}-{:.1} s ({n})", a as f64 * 1e-9, b as f64 * 1e-9))
        .collect::<Vec<_>>()
        .join(", ")
}

fn tum_stamps(path: &Path) -> BTreeSet<u64> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(tum_stamp_ns)
        .collect()
}

#[derive(Default)]
struct Instance {
    /// Wall ns.
    first_seen: u64,
    /// (wall ns, RssAnon KiB)
    samples: Vec<(u64, u64)>,
}

#[derive(Default)]
struct Monitor {
    /// (wall ns when seen, stamp) of every pose appended to trajectory.tum.
    poses: Vec<(u64, u64)>,
    /// process -> pid -> samples, in order of appearance.
    memory: BTreeMap<String, Vec<(u32, Instance)>>,
}

fn monitor(run_dir: PathBuf, state: Arc<Mutex<Monitor>>, stop: Arc<AtomicBool>) {
    let mut trajectory = Tail::new(run_dir.join("trajectory.tum"));
    let mut last_memory: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        let seen = now_ns();
        let poses = trajectory.stamps();
        let sample_memory = last_memory.is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        let mut readings = Vec::new();
        if sample_memory {
            last_memory = Some(Instant::now());
            for (p, pid) in find_all(&run_dir) {
                readings.push((p, pid, rss_anon_kib(pid)));
            }
        }
        {
            let mut m = state.lock().unwrap();
            m.poses.extend(poses.into_iter().map(|s| (seen, s)));
            let at = now_ns();
            for (p, pid, rss) in readings {
                let list = m.memory.entry(p.to_string()).or_default();
                let i = match list.iter().position(|(q, _)| *q == pid) {
                    Some(i) => i,
                    None => {
                        list.push((
                            pid,
                            Instance {
                                first_seen: at,
                                samples: Vec::new(),
                            },
                        ));
                        list.len() - 1
                    }
                };
                if let Some(kib) = rss {
                    list[i].1.samples.push((at, kib));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

struct Fault {
    process: &'static str,
    kind: &'static str,
    pid: Option<u32>,
    at_ns: u64,
    /// Sensor time at the fault: the last ground-truth stamp written.
    sensor_ns: u64,
    lost: usize,
    /// The missing frames charged to it (stamps, ms).
    missing: Vec<u64>,
    pose_recovery_s: Option<f64>,
    health_recovery_s: Option<f64>,
    /// Over the steps ending in its window's first 12 s: the largest |estimated step - true
    /// step| (m), the largest |yaw step error| and the sum of the yaw step errors (the heading
    /// error the fault left behind), degrees.
    step_err_m: f64,
    yaw_err_deg: f64,
    net_yaw_deg: f64,
}

fn main() {
    let a = args();
    let frames = (a.minutes * 600.0).round() as u64;
    let mut speed_kmh = 1.0;
    let mut distance = a.minutes * 60.0 * speed_kmh / 3.6 + 1.0;
    if distance > 1000.0 {
        // The corridor is at most 1000 m: go slower instead.
        distance = 1000.0;
        speed_kmh = 0.999 * distance * 3.6 / (a.minutes * 60.0);
    }
    let tmp = tempfile::Builder::new()
        .prefix("egoradar-soak")
        .tempdir()
        .unwrap();
    let run_dir = a.run_dir.clone().unwrap_or_else(|| tmp.path().join("run"));
    std::fs::create_dir_all(&run_dir).unwrap();
    let run_dir = run_dir.canonicalize().unwrap();
    let launch = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/wheelchair-1kmh.toml");
    // EGORADAR_BIN: run a copy of the executable, so a rebuild during a long soak does not
    // change what the launcher restarts.
    let bin = std::env::var_os("EGORADAR_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_egoradar")));
    let mut cmd = Command::new(&bin);
    cmd.arg("launch")
        .arg(&launch)
        .arg("--run-dir")
        .arg(&run_dir);
    let mut set = |kv: String| {
        cmd.arg("--set").arg(kv);
    };
    set("capture.pacing=live".into());
    set(format!("capture.max_frames={frames}"));
    set(format!("capture.distance_m={distance}"));
    set(format!("capture.speed_kmh={speed_kmh}"));
    set("launch.restart.max_restarts=100000".into());
    if !a.full_recording {
        set(r#"recorder.topics=["config", "ground_truth", "detections", "keypoints", "descriptor", "tracks", "odometry", "trajectory", "health"]"#.into());
    }
    let out = std::fs::File::create(run_dir.join("launch.out")).unwrap();
    let mut child = cmd
        .env("RUST_LOG", "info")
        .env(
            "EGORADAR_REGISTRY_DIR",
            std::env::temp_dir().join("egoradar-soak-registry"),
        )
        .stdout(Stdio::from(out.try_clone().unwrap()))
        .stderr(Stdio::from(out))
        .spawn()
        .unwrap();
    println!(
        "soak: {} min live ({frames} frames at {speed_kmh:.3} km/h over {distance:.0} m), a fault every {} s (seed {}), SIGSTOP held {} s, run dir {}",
        a.minutes,
        a.fault_every,
        a.seed,
        a.stop_s,
        run_dir.display()
    );

    let state = Arc::new(Mutex::new(Monitor::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (dir, state, stop) = (run_dir.clone(), Arc::clone(&state), Arc::clone(&stop));
        std::thread::spawn(move || monitor(dir, state, stop))
    };

    let started = Instant::now();
    let mut rng = Rng(a.seed);
    let mut faults: Vec<Fault> = Vec::new();
    let run_s = a.minutes * 60.0;
    let mut k = 1u32;
    let exited = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        let due = f64::from(k) * a.fault_every;
        // No fault in the last 20 s of sensor time: the last one must have room to recover.
        if due + 20.0 > run_s {
            break None;
        }
        if started.elapsed().as_secs_f64() < due {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        k += 1;
        let process = PROCESSES[rng.below(PROCESSES.len())];
        let kind = ["SIGKILL", "SIGSTOP"][rng.below(2)];
        let mut pid = None;
        let look = Instant::now();
        while pid.is_none() && look.elapsed() < Duration::from_secs(5) {
            pid = find_pids(&run_dir, process).first().copied();
            if pid.is_none() {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        // The sensor time at the fault: the last ground-truth stamp written, read now (the
        // monitor's may be 20 ms old).
        let sensor_ns = tum_stamps(&run_dir.join("groundtruth.tum"))
            .last()
            .copied()
            .unwrap_or(0);
        let at_ns = now_ns();
        use nix::sys::signal::Signal;
        if let Some(pid) = pid {
            if kind == "SIGKILL" {
                signal(pid, Signal::SIGKILL);
            } else {
                signal(pid, Signal::SIGSTOP);
            }
        }
        println!(
            "[{:>7.1} s] fault {}: {kind} {process} (pid {}) at sensor time {:.1} s",
            started.elapsed().as_secs_f64(),
            faults.len() + 1,
            pid.map_or("none found".into(), |p| p.to_string()),
            sensor_ns as f64 * 1e-9
        );
        faults.push(Fault {
            process,
            kind,
            pid,
            at_ns,
            sensor_ns,
            lost: 0,
            missing: Vec::new(),
            pose_recovery_s: None,
            health_recovery_s: None,
            step_err_m: 0.0,
            yaw_err_deg: 0.0,
            net_yaw_deg: 0.0,
        });
        if kind == "SIGSTOP" {
            std::thread::sleep(Duration::from_secs_f64(a.stop_s));
            if let Some(pid) = pid {
                // The launcher may have killed it as hung meanwhile.
                signal(pid, Signal::SIGCONT);
            }
        }
    };
    // The run ends by itself once the capture's frames have drained; allow for the time
    // restarts added (a restarted capture resumes at its next frame, later in wall time).
    let deadline = Duration::from_secs_f64(run_s + 300.0 + faults.len() as f64 * (a.stop_s + 2.0));
    let status = exited.or_else(|| loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if started.elapsed() > deadline {
            break None;
        }
        std::thread::sleep(Duration::from_millis(200));
    });
    let drained = status.is_some();
    if !drained {
        println!(
            "the run did not end by itself within {:.0} s: SIGTERM",
            deadline.as_secs_f64()
        );
        signal(child.id(), nix::sys::signal::Signal::SIGTERM);
    }
    let status = status.unwrap_or_else(|| child.wait().unwrap());
    let wall = started.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    watcher.join().unwrap();
    let m = std::mem::take(&mut *state.lock().unwrap());
    report(
        &a,
        &run_dir,
        frames,
        wall,
        drained,
        status.success(),
        faults,
        &m,
    );

    if a.run_dir.is_some() {
        println!("run directory kept: {}", run_dir.display());
    } else if a.keep {
        println!("run directory kept: {}", run_dir.display());
        let _ = tmp.keep();
    }
}

#[allow(clippy::too_many_arguments)]
fn report(
    a: &Args,
    run_dir: &Path,
    frames: u64,
    wall: f64,
    drained: bool,
    success: bool,
    mut faults: Vec<Fault>,
    m: &Monitor,
) {
    let gt = tum_stamps(&run_dir.join("groundtruth.tum"));
    let est = tum_stamps(&run_dir.join("trajectory.tum"));
    let missing: Vec<u64> = gt.difference(&est).copied().collect();
    let lag = 2_000_000_000u64;
    let mut unattributed = 0usize;
    for &s in &missing {
        match faults.iter().rposition(|f| s + lag >= f.sensor_ns) {
            Some(i) => {
                faults[i].lost += 1;
                faults[i].missing.push(s);
            }
            None => unattributed += 1,
        }
    }

    // Step errors per fault window (its first 12 s), and outside every window.
    let steps = step_errors(
        &tum_poses(&run_dir.join("groundtruth.tum")),
        &tum_poses(&run_dir.join("trajectory.tum")),
    );
    let mut quiet: Vec<(f64, f64)> = Vec::new();
    for &(stamp, err, yaw) in &steps {
        let i = faults.iter().rposition(|f| stamp + lag >= f.sensor_ns);
        match i {
            Some(i) if stamp < faults[i].sensor_ns + 10_000_000_000 => {
                let f = &mut faults[i];
                f.step_err_m = f.step_err_m.max(err);
                f.yaw_err_deg = f.yaw_err_deg.max(yaw.abs().to_degrees());
                f.net_yaw_deg += yaw.to_degrees();
            }
            _ => quiet.push((err, yaw.abs().to_degrees())),
        }
    }

    // Pose recovery: the first pose seen after the fault stamped after the sensor time at it.
    for f in faults.iter_mut() {
        f.pose_recovery_s = m
            .poses
            .iter()
            .find(|(seen, stamp)| *seen >= f.at_ns && *stamp > f.sensor_ns)
            .map(|(seen, _)| (seen - f.at_ns) as f64 * 1e-9);
    }

    // Health recovery, from the recording's health channel.
    let mut health: HashMap<String, Vec<u64>> = HashMap::new();
    let mut rss_reports: HashMap<String, Vec<(u64, u64)>> = HashMap::new();
    let mut recordings: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    recordings.retain(|p| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("recording") && n.ends_with(".mcap"))
    });
    recordings.sort();
    let mut recording_bytes = 0u64;
    let mut incomplete = Vec::new();
    for path in &recordings {
        recording_bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        match read_recording_with(path, |msg| {
            if msg.topic.ends_with("/health") && msg.data.len() >= size_of::<HealthHeader>() {
                // SAFETY: a raw health message starts with the exact bytes of a HealthHeader;
                // read_unaligned copies them out of the unaligned Vec.
                let h: HealthHeader = unsafe { std::ptr::read_unaligned(msg.data.as_ptr().cast()) };
                let name = name32_str(&h.process).to_string();
                health
                    .entry(name.clone())
                    .or_default()
                    .push(h.stream.stamp_ns);
                rss_reports
                    .entry(name)
                    .or_default()
                    .push((h.stream.stamp_ns, h.rss_private_bytes));
            }
        }) {
            Ok(r) if !r.complete => incomplete.push(format!(
                "{} (stops at {:?}, {} skipped chunks)",
                path.file_name().unwrap().to_string_lossy(),
                r.stopped_at.map(|s| s.0),
                r.skipped_chunks.len()
            )),
            Ok(_) => {}
            Err(e) => incomplete.push(format!("{}: {e}", path.display())),
        }
    }
    for v in health.values_mut() {
        v.sort_unstable();
    }
    for f in faults.iter_mut() {
        f.health_recovery_s = health.get(f.process).and_then(|v| {
            let i = v.partition_point(|&t| t <= f.at_ns);
            v.get(i).map(|&t| (t - f.at_ns) as f64 * 1e-9)
        });
    }

    let summary: serde_json::Value = std::fs::read_to_string(run_dir.join("run_summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let metrics: serde_json::Value = std::fs::read_to_string(run_dir.join("metrics.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();

    println!();
    println!(
        "soak result: {} in {wall:.0} s wall ({:.1} min of sensor time asked, a fault every {} s, seed {}): drained by itself {}, exit success {}",
        run_dir.display(),
        a.minutes,
        a.fault_every,
        a.seed,
        drained,
        success
    );
    println!(
        "frames: {frames} asked, {} ground truth, {} estimated, {} lost ({} before any fault); metrics.json frames {}, ate_rmse_m {}, ate_max_m {}",
        gt.len(),
        est.intersection(&gt).count(),
        missing.len(),
        unattributed,
        metrics["frames"],
        metrics["ate_rmse_m"],
        metrics["ate_max_m"],
    );
    println!(
        "recordings: {} file(s), {:.1} MB{}",
        recordings.len(),
        recording_bytes as f64 / 1e6,
        if incomplete.is_empty() {
            ", every one complete".to_string()
        } else {
            format!(", not complete: {}", incomplete.join("; "))
        }
    );

    let pct = |mut v: Vec<f64>, q: f64| -> f64 {
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    println!(
        "steps outside the fault windows ({}): step error p50 {:.4} m, p99 {:.4} m, max {:.4} m; |yaw step error| p50 {:.4} deg, p99 {:.4} deg, max {:.4} deg",
        quiet.len(),
        pct(quiet.iter().map(|q| q.0).collect(), 0.5),
        pct(quiet.iter().map(|q| q.0).collect(), 0.99),
        pct(quiet.iter().map(|q| q.0).collect(), 1.0),
        pct(quiet.iter().map(|q| q.1).collect(), 0.5),
        pct(quiet.iter().map(|q| q.1).collect(), 0.99),
        pct(quiet.iter().map(|q| q.1).collect(), 1.0),
    );

    println!();
    println!("faults, one by one (step and yaw errors over the steps of the fault's first 12 s of sensor time, from 2 s before it)");
    println!(
        "{:>3} {:<10} {:<8} {:>8} {:>10} {:>6} {:>12} {:>14} {:>10} {:>9} {:>9}  missing frames",
        "#",
        "process",
        "fault",
        "pid",
        "sensor_s",
        "lost",
        "pose_rec_s",
        "health_rec_s",
        "step_err_m",
        "yaw_deg",
        "net_yaw",
    );
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    for (i, f) in faults.iter().enumerate() {
        println!(
            "{:>3} {:<10} {:<8} {:>8} {:>10.1} {:>6} {:>12} {:>14} {:>10.4} {:>9.4} {:>+9.4}  {}",
            i + 1,
            f.process,
            f.kind,
            f.pid.map_or("-".into(), |p| p.to_string()),
            f.sensor_ns as f64 * 1e-9,
            f.lost,
            opt(f.pose_recovery_s),
            opt(f.health_recovery_s),
            f.step_err_m,
            f.yaw_err_deg,
            f.net_yaw_deg,
            stamp_ranges(&f.missing)
        );
    }

    println!();
    println!("per fault kind (recovery: median / max over the faults of that kind)");
    println!(
        "{:<10} {:<8} {:>6} {:>10} {:>9} {:>18} {:>18} {:>12} {:>14}",
        "process",
        "fault",
        "faults",
        "lost_total",
        "lost_max",
        "pose_recovery_s",
        "health_recovery_s",
        "step_err_max",
        "|net_yaw| max"
    );
    let median_max = |mut v: Vec<f64>| -> String {
        if v.is_empty() {
            return "-".into();
        }
        v.sort_by(f64::total_cmp);
        format!("{:.2} / {:.2}", v[v.len() / 2], v[v.len() - 1])
    };
    let mut kinds: Vec<(&str, &str)> = Vec::new();
    for p in PROCESSES {
        for k in ["SIGKILL", "SIGSTOP"] {
            kinds.push((p, k));
        }
    }
    kinds.push(("any", "SIGKILL"));
    kinds.push(("any", "SIGSTOP"));
    kinds.push(("any", "any"));
    for (p, k) in kinds {
        let of: Vec<&Fault> = faults
            .iter()
            .filter(|f| (p == "any" || f.process == p) && (k == "any" || f.kind == k))
            .collect();
        if of.is_empty() {
            continue;
        }
        println!(
            "{:<10} {:<8} {:>6} {:>10} {:>9} {:>18} {:>18} {:>12} {:>14}",
            p,
            k,
            of.len(),
            of.iter().map(|f| f.lost).sum::<usize>(),
            of.iter().map(|f| f.lost).max().unwrap_or(0),
            median_max(of.iter().filter_map(|f| f.pose_recovery_s).collect()),
            median_max(of.iter().filter_map(|f| f.health_recovery_s).collect()),
            format!(
                "{:.4} m",
                of.iter().map(|f| f.step_err_m).fold(0.0, f64::max)
            ),
            format!(
                "{:.4} deg",
                of.iter().map(|f| f.net_yaw_deg.abs()).fold(0.0, f64::max)
            ),
        );
    }

    println!();
    // The stream's end: the last pose. After it the processes finish (the evaluator computes
    // the metrics and draws the plots, the recorder writes its summary): memory then is not
    // the steady state, and is printed apart.
    let eos_ns = m.poses.last().map_or(u64::MAX, |p| p.0);
    let mut samples_tsv = String::from("process\tpid\twall_ns\trss_anon_kib\n");
    for (p, list) in &m.memory {
        for (pid, inst) in list {
            for (t, kib) in &inst.samples {
                samples_tsv += &format!("{p}\t{pid}\t{t}\t{kib}\n");
            }
        }
    }
    let _ = std::fs::write(run_dir.join("soak_memory.tsv"), samples_tsv);
    println!("resident memory per process (RssAnon from /proc every second, MiB, until the last pose; growth per hour of instances that lived >= 120 s; samples in RUN_DIR/soak_memory.tsv)");
    println!(
        "{:<10} {:>5} {:>5} {:>6} | {:>27} | {:>27} | {:>9} | {:>14}",
        "process",
        "inst",
        "rest.",
        "hung",
        "first instance start>end (life)",
        "last instance start>end (life)",
        "max MiB/h",
        "after end, peak"
    );
    let procs = summary["processes"].as_array().cloned().unwrap_or_default();
    for p in PROCESSES {
        let restarts = procs
            .iter()
            .find(|q| q["name"] == p)
            .map(|q| (q["restarts"].to_string(), q["hung_kills"].to_string()))
            .unwrap_or_else(|| ("-".into(), "-".into()));
        let Some(list) = m.memory.get(p) else {
            println!("{p:<10} never seen");
            continue;
        };
        let warm_up = WARM_UP.as_nanos() as u64;
        let describe = |inst: &Instance| -> (String, Option<f64>) {
            let first = inst.first_seen;
            let start = inst
                .samples
                .iter()
                .find(|(t, _)| *t >= first + warm_up && *t <= eos_ns);
            let end = inst.samples.iter().rev().find(|(t, _)| *t <= eos_ns);
            match (start, end) {
                (Some(&(t0, s)), Some(&(t1, e))) => {
                    let life = (t1 - first) as f64 * 1e-9;
                    let span = (t1 - t0) as f64 * 1e-9;
                    let rate = (life >= 120.0 && span > 0.0)
                        .then(|| (e as f64 - s as f64) / 1024.0 / span * 3600.0);
                    (
                        format!(
                            "{:.1}>{:.1} ({:.0} s)",
                            s as f64 / 1024.0,
                            e as f64 / 1024.0,
                            life
                        ),
                        rate,
                    )
                }
                _ => (
                    format!(
                        "{} sample(s), lived < {} s",
                        inst.samples.len(),
                        WARM_UP.as_secs()
                    ),
                    None,
                ),
            }
        };
        let (first, r0) = describe(&list[0].1);
        let (last, r1) = describe(&list[list.len() - 1].1);
        let max_rate = list
            .iter()
            .filter_map(|(_, i)| describe(i).1)
            .fold(None::<f64>, |acc, r| Some(acc.map_or(r, |a| a.max(r))));
        let _ = (r0, r1);
        let after = list
            .iter()
            .flat_map(|(_, i)| i.samples.iter())
            .filter(|(t, _)| *t > eos_ns)
            .map(|x| x.1)
            .max();
        println!(
            "{:<10} {:>5} {:>5} {:>6} | {:>27} | {:>27} | {:>9} | {:>14}",
            p,
            list.len(),
            restarts.0,
            restarts.1,
            first,
            last,
            max_rate.map_or("-".into(), |r| format!("{r:+.2}")),
            after.map_or("-".into(), |k| format!("{:.1}", k as f64 / 1024.0))
        );
    }
    // The same from the processes' own health reports (RssAnon + RssFile), as a cross-check.
    println!();
    println!("private resident memory from the health reports (RssAnon + RssFile, MiB): first report after 10 s, last report, of the whole run");
    for p in PROCESSES {
        if let Some(v) = rss_reports.get_mut(p) {
            v.sort_unstable();
            let t0 = v[0].0;
            let first = v
                .iter()
                .find(|(t, _)| *t >= t0 + 10_000_000_000)
                .unwrap_or(&v[0]);
            let last = v[v.len() - 1];
            let peak = v.iter().map(|x| x.1).max().unwrap_or(0);
            println!(
                "{:<10} {:>6} reports  {:>7.1} > {:>7.1}  peak {:>7.1}",
                p,
                v.len(),
                first.1 as f64 / 1048576.0,
                last.1 as f64 / 1048576.0,
                peak as f64 / 1048576.0
            );
        }
    }
}
