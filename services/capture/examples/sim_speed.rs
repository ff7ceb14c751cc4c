//! Render time per frame of the seed scenarios, against the direct sin/cos evaluation of
//! the same model measured in the same run.
//!
//! `cargo run --release -p egoradar-capture --example sim_speed [-- --frames N] [-- --no-baseline]`

use std::time::Instant;

use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::ComplexI16;

/// CPU time of this process so far (user + system), s; Linux `/proc`, 0 elsewhere. Other
/// jobs on a shared machine inflate wall time much more than CPU time.
fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // USER_HZ is 100 on every Linux configuration in use.
    (ticks(11) + ticks(12)) / 100.0
}

struct Timing {
    cpu_ms: f64,
    median_ms: f64,
    mean_ms: f64,
    max_ms: f64,
    paths: f64,
    saturated: u64,
}

fn time_frames(sim: &Simulator, frames: &[usize], reference: bool) -> Timing {
    let mut out = vec![ComplexI16::default(); sim.radar().samples_per_frame()];
    let mut times = Vec::with_capacity(frames.len());
    let (mut paths, mut saturated) = (0u64, 0u64);
    let cpu0 = process_cpu_s();
    for &k in frames {
        let t = Instant::now();
        let stats = if reference {
            sim.render_frame_reference(k, &mut out)
        } else {
            sim.render_frame(k, &mut out)
        }
        .expect("frame renders");
        times.push(t.elapsed().as_secs_f64() * 1e3);
        paths += stats.paths as u64;
        saturated += stats.saturated_samples as u64;
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    Timing {
        cpu_ms: (process_cpu_s() - cpu0) * 1e3 / frames.len() as f64,
        median_ms: sorted[sorted.len() / 2],
        mean_ms: times.iter().sum::<f64>() / times.len() as f64,
        max_ms: sorted[sorted.len() - 1],
        paths: paths as f64 / frames.len() as f64,
        saturated,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n_frames = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(12)
        .max(1);
    let baseline = !args.iter().any(|a| a == "--no-baseline");
    let scenarios = [
        (
            "pillars 1 km/h",
            "wheelchair-79g",
            SimulationConfig::pillars(1.0),
        ),
        (
            "pillars 6 km/h",
            "wheelchair-79g",
            SimulationConfig::pillars(6.0),
        ),
        (
            "warehouse flight 1",
            "iwr1443",
            SimulationConfig::warehouse(1),
        ),
        (
            "warehouse flight 2",
            "iwr1443",
            SimulationConfig::warehouse(2),
        ),
        (
            "warehouse flight 3",
            "iwr1443",
            SimulationConfig::warehouse(3),
        ),
    ];
    println!(
        "rayon threads: {}; {n_frames} frames spread over each run (plus one warm-up); wall times per frame, CPU time per frame over all threads",
        rayon::current_num_threads()
    );
    println!(
        "{:<20} {:>9} {:>8} {:>10} {:>10} {:>10} {:>10} {:>12} {:>10}",
        "scenario",
        "samples",
        "paths",
        "median ms",
        "mean ms",
        "max ms",
        "CPU ms",
        "Mpath-smp/s",
        "saturated"
    );
    for (name, preset, cfg) in scenarios {
        let radar = RadarConfig::preset(preset).expect("preset");
        let sim = Simulator::new(radar, &cfg).expect("scenario");
        let count = sim.frame_count();
        let frames: Vec<usize> = (0..n_frames).map(|i| i * count / n_frames).collect();
        time_frames(&sim, &frames[..1], false);
        let t = time_frames(&sim, &frames, false);
        let samples = sim.radar().samples_per_frame();
        println!(
            "{:<20} {:>9} {:>8.0} {:>10.2} {:>10.2} {:>10.2} {:>10.1} {:>12.0} {:>10}",
            name,
            samples,
            t.paths,
            t.median_ms,
            t.mean_ms,
            t.max_ms,
            t.cpu_ms,
            t.paths * samples as f64 / (t.mean_ms * 1e-3) / 1e6,
            t.saturated
        );
        if baseline && (name.ends_with("1 km/h") || name.ends_with("flight 1")) {
            // CPU time, so that other jobs on the machine do not skew the ratio.
            let r = time_frames(&sim, &frames[..1], true);
            println!(
                "{:<20} baseline (direct f64 sin/cos per sample, frame {}): {:.0} ms CPU, {:.0}x the recurrence's {:.1} ms CPU",
                "",
                frames[0],
                r.cpu_ms,
                r.cpu_ms / t.cpu_ms.max(1e-3),
                t.cpu_ms
            );
        }
    }
}
