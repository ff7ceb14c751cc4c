//! Latency per stage (issue 14, part 2): both radars live at 10 Hz, the age of every message
//! as it arrives at a subscriber (now minus its radar frame's capture time), per topic and per
//! stage, and each process's CPU use; on an idle machine and with one core kept busy.
//!
//! `cargo bench --bench latency` (release). Options: `--seconds S` measured per run (default
//! 20, after a 3 s warm-up), `--radar wheelchair|iwr1443` (default both), `--load idle|busy`
//! (default both), `--set process.key=value` (repeatable: passed to every launch, e.g.
//! `--set recorder.nice=0` to compare with the recorder at the pose path's priority).
//!
//! The runs, each with `capture.pacing=live` and otherwise as the launch file has it (recorder
//! with Foxglove channels, evaluator):
//! - `launch/wheelchair-1kmh.toml`: the 79 GHz radar (FFT beamformer), simulated live.
//! - `launch/dca1000-file.toml` on a DCA1000 capture of warehouse flight 1 with its IWR1443 at
//!   10 Hz instead of 5 (`egoradar export-dca1000`, made once and kept in
//!   `target/latency-bench/`): Capon beamformer, the fused odometry whose grid search runs on
//!   every frame, the optimiser. A file source, as a real radar's capture would be: simulating
//!   an IWR1443 cube takes more than a frame period of CPU, which would starve the pipeline
//!   it feeds on two cores.
//!
//! This process
//! subscribes to each topic like any consumer and takes the age of the first copy of each
//! frame. A stage's latency is its output's age minus its input's, frame by frame: dsp from
//! the cube, tracker from the detections, matcher from the tracks, optimiser from the
//! odometry. "cube → pose" is the age of the matcher's `odom` trajectory. CPU is
//! utime + stime from /proc/PID/stat over the measured window, in % of one core. The busy
//! core is a thread of this process spinning for the whole run.
//!
//! The wheelchair's capture is the simulator: its CPU use is the cost of making the cube, which
//! a real radar's capture does not have.

use anyhow::{bail, Context, Result};
use egoradar_node::latency::nearest_rank;
use egoradar_node::{now_ns, Domain, TopicSubscriber, Wakeup};
use egoradar_types::msg::{HasStream, FRAME_MAP};
use egoradar_types::topics::{visit_topic, Topic, TopicVisitor, Trajectory};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const WARM_UP: Duration = Duration::from_secs(3);

/// One radar's run: its launch file, what changes in it, and its target.
struct Case {
    name: &'static str,
    launch: &'static str,
    /// Captured from a DCA1000 export of this launch file instead of simulated live.
    exported_from: Option<&'static str>,
    /// Target for cube → pose p99, ms.
    target_ms: f64,
    /// Stages in pipeline order: (process, output topic, input topic).
    stages: &'static [(&'static str, &'static str, &'static str)],
}

const WHEELCHAIR: Case = Case {
    name: "wheelchair-79g (FFT beamformer, fused odometry)",
    launch: "launch/wheelchair-1kmh.toml",
    exported_from: None,
    target_ms: 15.0,
    stages: &[
        ("capture", "cube", ""),
        ("dsp", "detections", "cube"),
        ("dsp", "range_azimuth", "cube"),
        ("tracker", "tracks", "detections"),
        ("matcher", "odometry", "tracks"),
        ("matcher", "pose", "odometry"),
    ],
};

const IWR1443: Case = Case {
    name: "iwr1443 at 10 Hz (Capon, fused odometry with the grid search, optimiser)",
    launch: "launch/dca1000-file.toml",
    exported_from: Some("launch/uav-warehouse-1.toml"),
    target_ms: 25.0,
    stages: &[
        ("capture", "cube", ""),
        ("dsp", "detections", "cube"),
        ("dsp", "range_azimuth", "cube"),
        ("dsp", "keypoints", "cube"),
        ("tracker", "tracks", "detections"),
        ("matcher", "odometry", "tracks"),
        ("matcher", "pose", "odometry"),
        ("optimiser", "pose_map", "odometry"),
    ],
};

/// The topics this process subscribes to; `pose` and `pose_map` are the trajectory's `odom`
/// and `map` publishers.
const PROBED: &[&str] = &[
    "cube",
    "detections",
    "range_azimuth",
    "keypoints",
    "tracks",
    "odometry",
];

/// Ages of the first copy of each frame, by series name then stamp, in ns.
type Ages = HashMap<&'static str, BTreeMap<u64, u64>>;

trait Probe {
    fn listener(&self) -> &Listener<ipc::Service>;
    fn drain(&self, ages: &mut Ages) -> Result<()>;
}

struct TopicProbe<T: Topic>(TopicSubscriber<T>, &'static str);

impl<T: Topic> Probe for TopicProbe<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, ages: &mut Ages) -> Result<()> {
        self.0.drain(|h, _| {
            note(ages, self.1, h.stream());
            Ok(())
        })?;
        Ok(())
    }
}

/// The trajectory, split by frame: the matcher's `odom` poses and the optimiser's `map` ones.
struct TrajectoryProbe(TopicSubscriber<Trajectory>);

impl Probe for TrajectoryProbe {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.0.listener()
    }
    fn drain(&self, ages: &mut Ages) -> Result<()> {
        self.0.drain(|h, _| {
            let series = if h.frame == FRAME_MAP {
                "pose_map"
            } else {
                "pose"
            };
            note(ages, series, &h.stream);
            Ok(())
        })?;
        Ok(())
    }
}

fn note(ages: &mut Ages, series: &'static str, s: &egoradar_types::msg::StreamHeader) {
    if s.is_end_of_stream() || s.capture_ns == 0 {
        return;
    }
    let age = now_ns().saturating_sub(s.capture_ns);
    ages.entry(series)
        .or_default()
        .entry(s.stamp_ns)
        .or_insert(age);
}

struct Subscribe<'a> {
    node: &'a Node<ipc::Service>,
    series: &'static str,
}

impl TopicVisitor for Subscribe<'_> {
    type Output = Result<Box<dyn Probe>>;
    fn visit<T: Topic>(self) -> Self::Output {
        let sub = TopicSubscriber::<T>::open_existing(self.node, "radar0")?;
        Ok(Box::new(TopicProbe(sub, self.series)))
    }
}

struct Args {
    seconds: f64,
    sets: Vec<String>,
    radars: Vec<&'static Case>,
    loads: Vec<bool>,
}

fn args() -> Result<Args> {
    let mut a = Args {
        seconds: 20.0,
        sets: Vec::new(),
        radars: vec![&WHEELCHAIR, &IWR1443],
        loads: vec![false, true],
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().with_context(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--seconds" => a.seconds = value()?.parse().context("--seconds")?,
            "--set" => a.sets.push(value()?),
            "--radar" => {
                a.radars = match value()?.as_str() {
                    "wheelchair" => vec![&WHEELCHAIR],
                    "iwr1443" => vec![&IWR1443],
                    other => bail!("--radar {other}: wheelchair or iwr1443"),
                }
            }
            "--load" => {
                a.loads = match value()?.as_str() {
                    "idle" => vec![false],
                    "busy" => vec![true],
                    other => bail!("--load {other}: idle or busy"),
                }
            }
            // cargo bench passes --bench.
            "--bench" => {}
            other => bail!("unknown option {other}"),
        }
    }
    Ok(a)
}

fn main() -> Result<()> {
    let args = args()?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir()?;
    let mut verdicts = Vec::new();
    for case in &args.radars {
        for &busy in &args.loads {
            let load = if busy { "one core busy" } else { "idle" };
            println!("\n## {} — {load}, {} s measured\n", case.name, args.seconds);
            let run = tmp.path().join(format!(
                "{}-{}",
                verdicts.len(),
                if busy { "busy" } else { "idle" }
            ));
            let (ages, cpu) = measure(root, case, &run, args.seconds, busy, &args.sets)?;
            let p99 = print_table(case, &ages, &cpu);
            verdicts.push((case.name, load, p99, case.target_ms));
        }
    }
    println!("\n## cube → pose p99 against the targets\n");
    println!("| radar | load | p99 | target | p99 / target |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, load, p99, target) in verdicts {
        let p99 = p99.map_or(f64::NAN, |ns| ns as f64 * 1e-6);
        println!(
            "| {name} | {load} | {p99:.2} ms | {target:.0} ms | {:.2}{} |",
            p99 / target,
            if load == "idle" && p99 <= target {
                " (met)"
            } else if load == "idle" {
                " (MISSED)"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Run one case live and collect the ages and each process's CPU use.
fn measure(
    root: &Path,
    case: &Case,
    run_dir: &Path,
    seconds: f64,
    busy: bool,
    extra_sets: &[String],
) -> Result<(Ages, BTreeMap<String, f64>)> {
    let domain = format!("eglat{}_{}_", std::process::id(), run_dir_tag(run_dir));
    let mut sets = vec!["capture.pacing=live".to_string()];
    if case.exported_from.is_none() {
        sets.push(format!("capture.max_frames={}", frames(seconds)));
    }
    if let Some(simulated) = case.exported_from {
        let dir = export_capture(root, simulated, frames(seconds))?;
        let file = |name: &str| dir.join(name).display().to_string();
        sets.push(format!("capture.file={}", file("adc_data.bin")));
        sets.push(format!("capture.cfg={}", file("profile.cfg")));
        sets.push(format!("capture.rf={}", file("radar.toml")));
        sets.push(format!("capture.ground_truth={}", file("groundtruth.tum")));
    }
    sets.extend(extra_sets.iter().cloned());
    let stop = Arc::new(AtomicBool::new(false));
    let spinner = busy.then(|| {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        })
    });
    let mut child = launch(root, case, run_dir, &domain, &sets)?;
    let result = probe(run_dir, &domain, seconds);
    stop.store(true, Ordering::Relaxed);
    if let Some(s) = spinner {
        let _ = s.join();
    }
    let _ = nix_kill(&child);
    let _ = child.wait();
    result
}

/// Enough frames for the start, the warm-up, the window and the tail, at 10 Hz.
fn frames(seconds: f64) -> u64 {
    ((seconds + 10.0) * 10.0) as u64
}

/// A DCA1000 capture of `launch`'s simulated run with the IWR1443 at 10 Hz: made once per
/// length, then reused.
fn export_capture(root: &Path, launch: &str, frames: u64) -> Result<PathBuf> {
    let dir = root.join(format!("target/latency-bench/iwr1443-10hz-{frames}"));
    // Written once the export has succeeded: an interrupted one is made again.
    let done = dir.join("export.done");
    if done.exists() {
        return Ok(dir);
    }
    std::fs::create_dir_all(&dir)?;
    let preset = root.join("shared-types/presets/iwr1443.toml");
    let text = std::fs::read_to_string(&preset)?;
    if !text.contains("frame_rate_hz = 5.0") {
        bail!(
            "{}: no `frame_rate_hz = 5.0` to raise to 10 Hz",
            preset.display()
        );
    }
    let radar = dir.join("iwr1443-10hz.toml");
    std::fs::write(
        &radar,
        text.replace("frame_rate_hz = 5.0", "frame_rate_hz = 10.0"),
    )?;
    println!(
        "exporting {frames} frames of {launch} at 10 Hz to {} (once)",
        dir.display()
    );
    let status = Command::new(egoradar_exe(root))
        .current_dir(root)
        .arg("export-dca1000")
        .arg(launch)
        .arg("--out")
        .arg(&dir)
        .arg("--set")
        .arg(format!("capture.radar={}", radar.display()))
        .arg("--set")
        .arg(format!("capture.max_frames={frames}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    if !status.success() {
        bail!("egoradar export-dca1000 {launch} failed ({status})");
    }
    std::fs::write(&done, b"")?;
    Ok(dir)
}

fn egoradar_exe(root: &Path) -> PathBuf {
    std::env::var("EGORADAR_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("target/release/egoradar"))
}

fn run_dir_tag(run_dir: &Path) -> String {
    run_dir
        .file_name()
        .map(|n| n.to_string_lossy().replace('-', ""))
        .unwrap_or_default()
}

fn launch(
    root: &Path,
    case: &Case,
    run_dir: &Path,
    domain: &str,
    sets: &[String],
) -> Result<Child> {
    let exe = egoradar_exe(root);
    let mut cmd = Command::new(&exe);
    cmd.current_dir(root)
        .arg("launch")
        .arg(case.launch)
        .arg("--run-dir")
        .arg(run_dir)
        .arg("--domain")
        .arg(domain);
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    std::fs::create_dir_all(run_dir)?;
    let log = std::fs::File::create(run_dir.join("launch.log"))?;
    cmd.stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {} (cargo build --release first)", exe.display()))
}

/// SIGINT to the launcher: it stops its processes cleanly.
fn nix_kill(child: &Child) -> Result<()> {
    let status = Command::new("kill")
        .arg("-INT")
        .arg(child.id().to_string())
        .status()?;
    if !status.success() {
        bail!("kill -INT {} failed", child.id());
    }
    Ok(())
}

fn probe(run_dir: &Path, domain: &str, seconds: f64) -> Result<(Ages, BTreeMap<String, f64>)> {
    let ready = run_dir.join("run").join("capture.ready");
    let start = Instant::now();
    while !ready.exists() {
        if start.elapsed() > Duration::from_secs(60) {
            bail!(
                "the pipeline did not start within 60 s ({})",
                run_dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let domain = Domain::new(domain)?;
    let node = domain.node("latency_bench")?;
    let mut probes: Vec<Box<dyn Probe>> = Vec::new();
    let present: Vec<String> = domain
        .list_topics()?
        .into_iter()
        .map(|t| t.service)
        .collect();
    for &topic in PROBED {
        if present.iter().any(|s| s.ends_with(&format!("/{topic}"))) {
            let probe = visit_topic(
                topic,
                Subscribe {
                    node: &node,
                    series: topic,
                },
            )
            .context("unknown topic")??;
            probes.push(probe);
        }
    }
    probes.push(Box::new(TrajectoryProbe(TopicSubscriber::open_existing(
        &node, "radar0",
    )?)));
    let wakeup = Wakeup::new()?;
    let listeners: Vec<&Listener<ipc::Service>> = probes.iter().map(|p| p.listener()).collect();
    let _guards = wakeup.attach(&listeners)?;
    let mut ages = Ages::new();
    let mut warm = Ages::new();
    let warm_until = Instant::now() + WARM_UP;
    while Instant::now() < warm_until {
        wakeup.wait(Duration::from_millis(100))?;
        for p in &probes {
            p.drain(&mut warm)?;
        }
    }
    let cpu_start = cpu_times(run_dir);
    let t0 = Instant::now();
    let window = Duration::from_secs_f64(seconds);
    while t0.elapsed() < window {
        wakeup.wait(Duration::from_millis(100))?;
        for p in &probes {
            p.drain(&mut ages)?;
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu_end = cpu_times(run_dir);
    let tick = clock_ticks_per_second();
    let cpu = cpu_end
        .iter()
        .filter_map(|(name, &end)| {
            let begin = *cpu_start.get(name)?;
            Some((
                name.clone(),
                100.0 * end.saturating_sub(begin) as f64 / tick / wall,
            ))
        })
        .collect();
    // Frames whose first copy arrived during the warm-up are not in the window's statistics.
    for (series, stamps) in &mut ages {
        if let Some(w) = warm.get(series) {
            stamps.retain(|s, _| !w.contains_key(s));
        }
    }
    Ok((ages, cpu))
}

/// utime + stime (clock ticks) of the pipeline's processes, by service name: the children the
/// launcher started for this run (`egoradar service NAME --config RUN_DIR/...`).
fn cpu_times(run_dir: &Path) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    let run = run_dir.to_string_lossy().to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in entries.flatten() {
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).to_string())
            .collect();
        let Some(i) = args.iter().position(|a| a == "service") else {
            continue;
        };
        if !args.iter().any(|a| a.contains(&run)) {
            continue;
        }
        let Some(name) = args.get(i + 1) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        // Fields after the command name's closing parenthesis: utime and stime are the 14th
        // and 15th of the whole line.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = f.get(11).and_then(|u| u.parse::<u64>().ok()).unwrap_or(0)
            + f.get(12).and_then(|s| s.parse::<u64>().ok()).unwrap_or(0);
        *out.entry(name.clone()).or_insert(0) += ticks;
    }
    out
}

fn clock_ticks_per_second() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
        .unwrap_or(100.0)
}

fn quantiles(mut v: Vec<u64>) -> Option<(u64, u64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_unstable();
    let n = v.len();
    Some((v[nearest_rank(0.5, n)], v[nearest_rank(0.99, n)]))
}

fn ms(ns: u64) -> String {
    format!("{:.2} ms", ns as f64 * 1e-6)
}

/// Prints the per-stage table; returns cube → pose p99.
fn print_table(case: &Case, ages: &Ages, cpu: &BTreeMap<String, f64>) -> Option<u64> {
    println!("| stage | output | frames | age p50 | age p99 | stage p50 | stage p99 |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let empty = BTreeMap::new();
    let mut pose_p99 = None;
    for &(process, output, input) in case.stages {
        let out = ages.get(output).unwrap_or(&empty);
        let age = quantiles(out.values().copied().collect());
        let stage = if input.is_empty() {
            age
        } else {
            let inp = ages.get(input).unwrap_or(&empty);
            quantiles(
                out.iter()
                    .filter_map(|(s, a)| Some(a.saturating_sub(*inp.get(s)?)))
                    .collect(),
            )
        };
        let cell = |q: Option<(u64, u64)>, pick: fn((u64, u64)) -> u64| {
            q.map_or("—".to_string(), |q| ms(pick(q)))
        };
        println!(
            "| {process} | {output} | {} | {} | {} | {} | {} |",
            out.len(),
            cell(age, |q| q.0),
            cell(age, |q| q.1),
            cell(stage, |q| q.0),
            cell(stage, |q| q.1),
        );
        if output == "pose" {
            pose_p99 = age.map(|q| q.1);
        }
    }
    let cpu_line: Vec<String> = cpu
        .iter()
        .map(|(name, pct)| format!("{name} {pct:.1}%"))
        .collect();
    println!(
        "\nCPU, % of one core: {} (total {:.1}%)",
        cpu_line.join(", "),
        cpu.values().sum::<f64>()
    );
    pose_p99
}
