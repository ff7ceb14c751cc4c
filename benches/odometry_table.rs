//! The odometry table (issue 12): every scenario of the suite × odometry method × seed, each
//! through the real pipeline (`launch/scenario.toml`, the release executable), read back from
//! the run's `metrics.json` and printed as a markdown matrix: mean ATE as a percentage of the
//! distance travelled, ATE_yaw (RMSE), RPE per metre, the share of invalid steps, and PASS or
//! FAIL against the issue's targets (≤ 0.5 % ATE, ≤ 1.0° ATE_yaw, ≤ 1 % invalid steps, on every
//! seed). Run directories are deleted once read unless `--keep DIR`.
//!
//! ```text
//! cargo build --release
//! cargo bench --bench odometry_table -- --seeds 4,5,6 --methods fused,icp,grid
//! cargo bench --bench odometry_table -- --quick --seeds 1 --methods icp     # a subset
//! cargo bench --bench odometry_table -- --list
//! ```
//!
//! The executable is `EGORADAR_BIN`, else `--bin`, else `target/release/egoradar` (build it
//! first: the bench does not). A method the matcher does not have (yet) shows as an error cell.

use anyhow::{bail, Context, Result};
use clap::Parser;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The issue's targets.
const MAX_ATE_PCT: f64 = 0.5;
const MAX_YAW_DEG: f64 = 1.0;
const MAX_INVALID_PCT: f64 = 1.0;

/// One named scenario: what `--set capture.…` gets.
#[derive(Debug, Clone, Copy)]
struct Scenario {
    name: &'static str,
    radar: &'static str,
    /// The radar's height instead of the preset's.
    mount_m: Option<f64>,
    layout: &'static str,
    path: &'static str,
    speed_kmh: f64,
    distance_m: f64,
    corner_radius_m: Option<f64>,
}

impl Scenario {
    fn max_turn_dps(&self) -> f64 {
        self.corner_radius_m
            .map_or(0.0, |r| (self.speed_kmh / 3.6 / r).to_degrees())
    }
    fn mount(&self) -> f64 {
        self.mount_m
            .unwrap_or(if self.radar == "iwr1443" { 1.5 } else { 0.7 })
    }
    fn overrides(&self) -> Vec<String> {
        let mut v = vec![
            format!("capture.radar={}", self.radar),
            "capture.scene=scenario".into(),
            format!("capture.layout={}", self.layout),
            format!("capture.path={}", self.path),
            format!("capture.speed_kmh={}", self.speed_kmh),
            format!("capture.distance_m={}", self.distance_m),
        ];
        if let Some(r) = self.corner_radius_m {
            v.push(format!("capture.corner_radius_m={r}"));
        }
        if let Some(h) = self.mount_m {
            v.push(format!("capture.mount_height_m={h}"));
        }
        v
    }
}

/// A table row of [`SCENARIOS`], positional to keep the list readable.
#[allow(clippy::too_many_arguments)]
const fn sc(
    name: &'static str,
    radar: &'static str,
    mount_m: Option<f64>,
    layout: &'static str,
    path: &'static str,
    speed_kmh: f64,
    distance_m: f64,
    corner_radius_m: Option<f64>,
) -> Scenario {
    Scenario {
        name,
        radar,
        mount_m,
        layout,
        path,
        speed_kmh,
        distance_m,
        corner_radius_m,
    }
}

const WC: &str = "wheelchair-79g";
const IWR: &str = "iwr1443";

/// The suite (the same list is in the comment of `launch/scenario.toml`).
const SCENARIOS: &[Scenario] = &[
    sc(
        "wc-sparse-straight",
        WC,
        None,
        "sparse",
        "straight",
        3.0,
        12.0,
        None,
    ),
    sc(
        "wc-dense-scurve",
        WC,
        None,
        "dense",
        "s_curve",
        3.0,
        12.0,
        Some(1.0),
    ),
    sc(
        "wc-dense-loop",
        WC,
        None,
        "dense",
        "loop",
        4.0,
        30.0,
        Some(1.0),
    ),
    sc(
        "wc-dense-fast-loop",
        WC,
        None,
        "dense",
        "loop",
        8.0,
        40.0,
        Some(1.5),
    ),
    sc(
        "wc-dense-slow",
        WC,
        None,
        "dense",
        "straight",
        0.5,
        3.0,
        None,
    ),
    sc(
        "wc-sparse-eight",
        WC,
        None,
        "sparse",
        "figure_eight",
        5.0,
        20.0,
        Some(1.0),
    ),
    sc(
        "wc-ghosts-straight",
        WC,
        None,
        "ghosts",
        "straight",
        6.0,
        12.0,
        None,
    ),
    sc(
        "wc-corridor-straight",
        WC,
        None,
        "corridor",
        "straight",
        2.0,
        12.0,
        None,
    ),
    sc(
        "g-dense-loop",
        IWR,
        Some(0.5),
        "dense",
        "loop",
        4.0,
        30.0,
        Some(1.0),
    ),
    sc(
        "g-sparse-scurve",
        IWR,
        Some(0.3),
        "sparse",
        "s_curve",
        3.0,
        12.0,
        Some(1.0),
    ),
    sc(
        "g-ghosts-straight",
        IWR,
        Some(0.5),
        "ghosts",
        "straight",
        6.0,
        20.0,
        None,
    ),
    sc(
        "g-corridor-straight",
        IWR,
        Some(0.8),
        "corridor",
        "straight",
        3.0,
        15.0,
        None,
    ),
    sc(
        "d-dense-loop",
        IWR,
        None,
        "dense",
        "loop",
        5.0,
        40.0,
        Some(2.0),
    ),
    sc(
        "d-ghosts-eight",
        IWR,
        None,
        "ghosts",
        "figure_eight",
        4.0,
        24.0,
        Some(1.5),
    ),
];

/// `--quick`: one of each kind (fast turns, ghosts, corridor, both radars).
const QUICK: &[&str] = &[
    "wc-dense-loop",
    "wc-ghosts-straight",
    "wc-corridor-straight",
    "g-dense-loop",
    "d-dense-loop",
];

#[derive(Parser, Debug)]
#[command(about = "Every scenario x odometry method x seed through launch/scenario.toml")]
struct Args {
    /// Seeds (each a different room, path and noise); 1-3 are for tuning.
    #[arg(long, value_delimiter = ',', default_value = "4,5,6")]
    seeds: Vec<u64>,
    /// Odometry methods (`matcher.method`).
    #[arg(long, value_delimiter = ',', default_value = "fused,icp,grid")]
    methods: Vec<String>,
    /// Scenarios by name (default: all; see --list).
    #[arg(long, value_delimiter = ',')]
    scenarios: Vec<String>,
    /// Only the quick subset (one scenario of each kind).
    #[arg(long)]
    quick: bool,
    /// List the scenarios and exit.
    #[arg(long)]
    list: bool,
    /// Runs at once (each run is a whole pipeline; two cores are busy with one).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// The egoradar executable (else EGORADAR_BIN, else target/release/egoradar).
    #[arg(long)]
    bin: Option<PathBuf>,
    /// Keep each run directory under this directory instead of deleting it.
    #[arg(long)]
    keep: Option<PathBuf>,
    /// Also write the table (markdown) to this file, and each run as it ends to FILE.runs.tsv
    /// (so a table cut short keeps what it measured).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Extra overrides for every run, e.g. `--set matcher.keyframe.enabled=false`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Stop a run that takes longer than this, s.
    #[arg(long, default_value_t = 900)]
    timeout_s: u64,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

/// What one run measured.
#[derive(Debug, Clone, Default)]
struct RunResult {
    ate_pct: f64,
    yaw_deg: f64,
    rpe_pct_per_m: Option<f64>,
    invalid_pct: Option<f64>,
    distance_m: f64,
    frames: u64,
    wall_s: f64,
}

type Outcome = std::result::Result<RunResult, String>;
/// Per (scenario, method, seed).
type Results = BTreeMap<(String, String, u64), Outcome>;

fn main() -> Result<()> {
    let args = Args::parse();
    if args.list {
        println!("{}", list_table());
        return Ok(());
    }
    let chosen: Vec<Scenario> = if args.quick {
        SCENARIOS
            .iter()
            .filter(|s| QUICK.contains(&s.name))
            .copied()
            .collect()
    } else if args.scenarios.is_empty() {
        SCENARIOS.to_vec()
    } else {
        let mut v = Vec::new();
        for name in &args.scenarios {
            match SCENARIOS.iter().find(|s| s.name == name) {
                Some(s) => v.push(*s),
                None => bail!("unknown scenario `{name}` (see --list)"),
            }
        }
        v
    };
    if args.seeds.is_empty() || args.methods.is_empty() {
        bail!("--seeds and --methods need at least one value each");
    }
    let bin = match std::env::var_os("EGORADAR_BIN") {
        Some(b) => PathBuf::from(b),
        None => args.bin.clone().unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/egoradar")
        }),
    };
    if !bin.is_file() {
        bail!(
            "{} is not there: build it first (cargo build --release) or set EGORADAR_BIN",
            bin.display()
        );
    }
    let launch = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/scenario.toml");
    let root = match &args.keep {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("odometry_table-{}", std::process::id())),
    };
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;

    let mut jobs = VecDeque::new();
    for s in &chosen {
        for m in &args.methods {
            for &seed in &args.seeds {
                jobs.push_back((*s, m.clone(), seed));
            }
        }
    }
    let total = jobs.len();
    eprintln!(
        "{total} runs ({} scenarios x {} methods x {} seeds) with {}, {} at a time",
        chosen.len(),
        args.methods.len(),
        args.seeds.len(),
        bin.display(),
        args.jobs.max(1)
    );
    let queue = Arc::new(Mutex::new(jobs));
    let results: Arc<Mutex<Results>> = Arc::default();
    let started = Instant::now();
    let done = Arc::new(Mutex::new(0usize));
    std::thread::scope(|scope| {
        for _ in 0..args.jobs.max(1) {
            let (queue, results, done) = (queue.clone(), results.clone(), done.clone());
            let (bin, launch, root, args) = (&bin, &launch, &root, &args);
            scope.spawn(move || loop {
                let Some((s, method, seed)) = queue.lock().unwrap().pop_front() else {
                    break;
                };
                let dir = root.join(format!("{}-{method}-{seed}", s.name));
                let outcome = run_one(bin, launch, &dir, &s, &method, seed, args);
                if args.keep.is_none() {
                    let _ = std::fs::remove_dir_all(&dir);
                }
                let n = {
                    let mut d = done.lock().unwrap();
                    *d += 1;
                    *d
                };
                match &outcome {
                    Ok(r) => eprintln!(
                        "[{n}/{total}] {} {method} seed {seed}: ATE {:.2} % of {:.1} m, yaw {:.2} deg, invalid {} ({:.0} s)",
                        s.name,
                        r.ate_pct,
                        r.distance_m,
                        r.yaw_deg,
                        r.invalid_pct.map_or("n/a".into(), |v| format!("{v:.1} %")),
                        r.wall_s
                    ),
                    Err(e) => eprintln!("[{n}/{total}] {} {method} seed {seed}: {e}", s.name),
                }
                if let Some(out) = &args.out {
                    append_run(out, &s, &method, seed, &outcome);
                }
                results
                    .lock()
                    .unwrap()
                    .insert((s.name.to_string(), method.clone(), seed), outcome);
            });
        }
    });
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&root);
    }
    let results = results.lock().unwrap();
    let table = render_table(&chosen, &args.methods, &args.seeds, &results);
    let elapsed = started.elapsed();
    let runs_ok: Vec<f64> = results
        .values()
        .filter_map(|r| r.as_ref().ok().map(|r| r.wall_s))
        .collect();
    let mean_run = runs_ok.iter().sum::<f64>() / runs_ok.len().max(1) as f64;
    let text = format!(
        "{table}\n{total} runs in {:.1} min ({:.0} s per run on average, {} at a time); seeds {}.\n",
        elapsed.as_secs_f64() / 60.0,
        mean_run,
        args.jobs.max(1),
        args.seeds
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("{text}");
    if let Some(out) = &args.out {
        std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

/// One line per run in `<out>.runs.tsv`: scenario, method, seed, then the figures or the error.
fn append_run(out: &Path, s: &Scenario, method: &str, seed: u64, outcome: &Outcome) {
    use std::io::Write;
    let mut name = out.as_os_str().to_owned();
    name.push(".runs.tsv");
    let line = match outcome {
        Ok(r) => format!(
            "{}\t{method}\t{seed}\t{:.4}\t{:.4}\t{}\t{}\t{:.3}\t{}\t{:.1}\n",
            s.name,
            r.ate_pct,
            r.yaw_deg,
            r.rpe_pct_per_m.map_or("nan".into(), |v| format!("{v:.4}")),
            r.invalid_pct.map_or("nan".into(), |v| format!("{v:.2}")),
            r.distance_m,
            r.frames,
            r.wall_s
        ),
        Err(e) => format!(
            "{}\t{method}\t{seed}\terror\t{}\n",
            s.name,
            e.replace(['\t', '\n'], " ")
        ),
    };
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&name);
    if let Err(e) = file.and_then(|mut f| f.write_all(line.as_bytes())) {
        eprintln!("cannot append to {}: {e}", PathBuf::from(name).display());
    }
}

fn list_table() -> String {
    let mut s = String::from(
        "| scenario | radar | mount m | layout | path | km/h | distance m | corner m | max turn deg/s |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for x in SCENARIOS {
        s += &format!(
            "| {} | {} | {:.1} | {} | {} | {} | {} | {} | {:.0} |\n",
            x.name,
            x.radar,
            x.mount(),
            x.layout,
            x.path,
            x.speed_kmh,
            x.distance_m,
            x.corner_radius_m.map_or("-".into(), |r| r.to_string()),
            x.max_turn_dps()
        );
    }
    s
}

fn run_one(
    bin: &Path,
    launch: &Path,
    dir: &Path,
    s: &Scenario,
    method: &str,
    seed: u64,
    args: &Args,
) -> Outcome {
    let _ = std::fs::remove_dir_all(dir);
    let mut cmd = Command::new(bin);
    cmd.arg("launch").arg(launch).arg("--run-dir").arg(dir);
    let mut sets = s.overrides();
    sets.push(format!("capture.seed={seed}"));
    sets.push(format!("matcher.method={method}"));
    // Only what the evaluator and a look at a failure need: no cubes, no maps.
    sets.push(r#"recorder.topics=["ground_truth", "trajectory", "odometry", "health"]"#.into());
    sets.push("recorder.foxglove=false".into());
    sets.extend(args.set.iter().cloned());
    for o in &sets {
        cmd.arg("--set").arg(o);
    }
    cmd.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    let t0 = Instant::now();
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
    let stderr = child.stderr.take();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut e) = stderr {
            use std::io::Read;
            let _ = e.read_to_string(&mut text);
        }
        text
    });
    let timeout = Duration::from_secs(args.timeout_s);
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break st,
            Ok(None) if t0.elapsed() > timeout => {
                // SIGTERM: the launcher stops its processes.
                let _ = Command::new("kill")
                    .arg("-TERM")
                    .arg(child.id().to_string())
                    .status();
                std::thread::sleep(Duration::from_secs(10));
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("timed out after {} s", args.timeout_s));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(200)),
            Err(e) => return Err(format!("waiting for the run: {e}")),
        }
    };
    let wall_s = t0.elapsed().as_secs_f64();
    let stderr = reader.join().unwrap_or_default();
    if !status.success() {
        return Err(format!(
            "run failed ({status}): {}",
            failure_reason(&stderr, dir)
        ));
    }
    let path = dir.join("metrics.json");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("no metrics.json ({e}): {}", failure_reason(&stderr, dir)))?;
    let m: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("metrics.json: {e}"))?;
    parse_metrics(&m, wall_s)
}

fn parse_metrics(m: &serde_json::Value, wall_s: f64) -> Outcome {
    let f = |k: &str| m.get(k).and_then(serde_json::Value::as_f64);
    let distance_m = f("path_length_m").ok_or("metrics.json has no path_length_m")?;
    let ate_mean_m = f("ate_mean_m").ok_or("metrics.json has no ate_mean_m")?;
    let ate_pct = f("ate_mean_pct_of_distance").unwrap_or(if distance_m > 0.0 {
        100.0 * ate_mean_m / distance_m
    } else {
        f64::NAN
    });
    Ok(RunResult {
        ate_pct,
        yaw_deg: f("ate_yaw_rmse_deg").ok_or("metrics.json has no ate_yaw_rmse_deg")?,
        rpe_pct_per_m: f("rpe_trans_per_m_pct"),
        invalid_pct: f("odometry_invalid_pct"),
        distance_m,
        frames: m.get("frames").and_then(|v| v.as_u64()).unwrap_or(0),
        wall_s,
    })
}

/// The last error line of the run's output or of its process logs.
fn failure_reason(stderr: &str, dir: &Path) -> String {
    let pick = |text: &str| {
        text.lines()
            .rev()
            .find(|l| l.contains("ERROR") || l.contains("rror:") || l.contains("expected"))
            .map(|l| l.trim().chars().take(240).collect::<String>())
    };
    if let Some(l) = pick(stderr) {
        return l;
    }
    if let Ok(entries) = std::fs::read_dir(dir.join("logs")) {
        for e in entries.flatten() {
            if let Ok(t) = std::fs::read_to_string(e.path()) {
                if let Some(l) = pick(&t) {
                    return format!("{}: {l}", e.file_name().to_string_lossy());
                }
            }
        }
    }
    stderr
        .lines()
        .last()
        .unwrap_or("no output")
        .chars()
        .take(240)
        .collect()
}

fn fmt_mean_worst(v: &[f64], digits: usize) -> String {
    if v.is_empty() {
        return "n/a".into();
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let worst = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if v.len() == 1 {
        format!("{mean:.digits$}")
    } else {
        format!("{mean:.digits$} ({worst:.digits$})")
    }
}

fn render_table(
    scenarios: &[Scenario],
    methods: &[String],
    seeds: &[u64],
    results: &Results,
) -> String {
    let mut t = String::from(
        "| scenario | radar, mount | layout, path | km/h | max turn °/s | distance m, frames | method | ATE % of distance, mean (worst) | ATE_yaw ° | RPE %/m | invalid steps % | targets | s/run |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let mut pass_count: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for s in scenarios {
        for m in methods {
            let outs: Vec<&Outcome> = seeds
                .iter()
                .filter_map(|&seed| results.get(&(s.name.to_string(), m.clone(), seed)))
                .collect();
            let ok: Vec<&RunResult> = outs.iter().filter_map(|o| o.as_ref().ok()).collect();
            let errors: Vec<&String> = outs.iter().filter_map(|o| o.as_ref().err()).collect();
            let col = |g: &dyn Fn(&RunResult) -> Option<f64>| -> Vec<f64> {
                ok.iter().filter_map(|r| g(r)).collect()
            };
            let ate = col(&|r| Some(r.ate_pct));
            let yaw = col(&|r| Some(r.yaw_deg));
            let rpe = col(&|r| r.rpe_pct_per_m);
            let inv = col(&|r| r.invalid_pct);
            let dist = col(&|r| Some(r.distance_m));
            let frames = col(&|r| Some(r.frames as f64));
            let wall = col(&|r| Some(r.wall_s));
            let verdict = if !errors.is_empty() {
                // The end of the message says why (the start is the command's context).
                let e: Vec<char> = errors[0].replace('|', "/").chars().collect();
                let tail: String = e[e.len().saturating_sub(110)..].iter().collect();
                format!("ERROR ({} of {}): …{tail}", errors.len(), outs.len())
            } else if ok.is_empty() {
                "n/a".into()
            } else {
                let pass = ok.iter().all(|r| {
                    r.ate_pct <= MAX_ATE_PCT
                        && r.yaw_deg <= MAX_YAW_DEG
                        && r.invalid_pct.is_some_and(|v| v <= MAX_INVALID_PCT)
                });
                let e = pass_count.entry(m.as_str()).or_default();
                e.1 += 1;
                if pass {
                    e.0 += 1;
                    "PASS".into()
                } else {
                    let mut why = Vec::new();
                    if ok.iter().any(|r| r.ate_pct > MAX_ATE_PCT) {
                        why.push("ATE");
                    }
                    if ok.iter().any(|r| r.yaw_deg > MAX_YAW_DEG) {
                        why.push("yaw");
                    }
                    if ok
                        .iter()
                        .any(|r| r.invalid_pct.is_none_or(|v| v > MAX_INVALID_PCT))
                    {
                        why.push("invalid");
                    }
                    format!("FAIL ({})", why.join(", "))
                }
            };
            t += &format!(
                "| {} | {} {:.1} m | {}, {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                s.name,
                s.radar,
                s.mount(),
                s.layout,
                s.path,
                s.speed_kmh,
                s.max_turn_dps(),
                if dist.is_empty() {
                    "n/a".into()
                } else {
                    format!(
                        "{:.1}, {:.0}",
                        dist.iter().sum::<f64>() / dist.len() as f64,
                        frames.iter().sum::<f64>() / frames.len() as f64
                    )
                },
                m,
                fmt_mean_worst(&ate, 2),
                fmt_mean_worst(&yaw, 2),
                fmt_mean_worst(&rpe, 2),
                fmt_mean_worst(&inv, 1),
                verdict,
                if wall.is_empty() {
                    "-".into()
                } else {
                    format!("{:.0}", wall.iter().sum::<f64>() / wall.len() as f64)
                },
            );
        }
    }
    t += "\nTargets (issue 12), on every seed: mean ATE ≤ 0.5 % of the distance, ATE_yaw (RMSE) ≤ 1.0°, ≤ 1 % invalid steps. Worst seed in parentheses.\n";
    for (m, (pass, n)) in pass_count {
        t += &format!("{m}: {pass} of {n} scenarios pass.\n");
    }
    t
}
