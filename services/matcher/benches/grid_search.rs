//! Grid search per frame: 64 keypoints, 5×5 ROIs, seed 001's coarse (21³) + fine (9³) grids
//! on an IWR1443-size map (256 range × 181 azimuth bins), for a uniform-angle and a sine
//! grid (budget: 20 ms on 2 cores).
//!
//! Prints, per grid, the wall time per frame (p50, p99) and the CPU time per frame (all the
//! process's threads, from the kernel's scheduler statistics: on a shared machine the wall
//! time also holds the time spent waiting for a core, which is printed too) of:
//!
//! - the search with the fast scorer on rayon's default pool (what the matcher runs),
//! - the same on a one-thread pool,
//! - the portable scorer (the same algorithm without the SIMD path) on one thread,
//! - the reference scorer (one candidate at a time, `f64`, `std` trigonometry, two-pass
//!   Pearson) on one thread, on fewer frames,
//!
//! and the ratios against the first, measured in the same run; and whether the fast search
//! returned the same steps as the reference one. `GRID_PROFILE=N` instead runs the fast
//! search on N × 4 frames on one thread and exits (for callgrind / perf).
//!
//! `cargo bench -p egoradar-matcher --bench grid_search`

use egoradar_matcher::grid_search::synthetic::{Blob, Psf, Scene};
use egoradar_matcher::grid_search::{AzimuthGrid, Scorer};
use egoradar_matcher::{GridMatcher, GridResult, GridSearchConfig, GridStatus, Scan, ScanGeometry};
use egoradar_types::frames::wrap_angle;
use egoradar_types::msg::Detection;
use egoradar_types::Se2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const FRAMES: usize = 12;
const WARMUP: usize = 3;
const REPEATS: usize = 8;
/// Frames the reference scorer runs on (about a second each).
const REFERENCE_FRAMES: usize = 3;

struct Frame {
    prev: Scan,
    curr: Scan,
    keypoints: Vec<Detection>,
}

fn geometry(sine: bool) -> ScanGeometry {
    let azimuth = if sine {
        AzimuthGrid::UniformSine {
            first: -1.0,
            step: 2.0 / 180.0,
        }
    } else {
        AzimuthGrid::UniformAngle {
            first_rad: -90f64.to_radians(),
            step_rad: 1f64.to_radians(),
        }
    };
    ScanGeometry::new(256, 181, 0.078, azimuth).unwrap()
}

fn frames(g: &ScanGeometry, cfg: &GridSearchConfig) -> Vec<Frame> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (0..FRAMES)
        .map(|k| {
            let scene = Scene {
                blobs: (0..80)
                    .map(|_| Blob {
                        x_m: rng.gen_range(1.5..18.0),
                        y_m: rng.gen_range(-12.0..12.0),
                        z_m: 0.0,
                        power: 10f64.powf(rng.gen_range(4.0..6.5)),
                    })
                    .collect(),
                psf: Psf {
                    range_sigma_m: 0.09,
                    azimuth_sigma_rad: 2.5f64.to_radians(),
                },
                noise_power: 1.0,
            };
            let step = Se2::new(
                rng.gen_range(-0.5..0.5),
                rng.gen_range(-0.5..0.5),
                rng.gen_range(-0.1..0.1),
            );
            let mut p = Vec::new();
            scene.render(g, Se2::IDENTITY, Se2::IDENTITY, 2 * k as u64, &mut p);
            let prev = Scan::from_power(*g, 0, &p, Se2::IDENTITY, cfg).unwrap();
            scene.render(g, Se2::IDENTITY, step, 2 * k as u64 + 1, &mut p);
            let curr = Scan::from_power(*g, 1, &p, Se2::IDENTITY, cfg).unwrap();
            let mut keypoints = scene.keypoints(g, Se2::IDENTITY, Se2::IDENTITY);
            keypoints.truncate(64);
            Frame {
                prev,
                curr,
                keypoints,
            }
        })
        .collect()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// CPU time on a core and time waiting for one, ns, summed over the process's threads
/// (`/proc/self/task/*/schedstat`); zeros where that is not available.
fn sched_ns() -> (u64, u64) {
    let (mut run, mut wait) = (0, 0);
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for t in dir.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                let mut f = s.split_whitespace().map(|v| v.parse::<u64>().unwrap_or(0));
                run += f.next().unwrap_or(0);
                wait += f.next().unwrap_or(0);
            }
        }
    }
    (run, wait)
}

struct Timing {
    /// Sorted wall times per frame, ms.
    wall: Vec<f64>,
    /// CPU time per frame (all threads), ms.
    cpu: f64,
    /// Time per frame the threads waited for a core, ms.
    wait: f64,
    valid: usize,
    keypoints: usize,
    results: Vec<GridResult>,
}

impl Timing {
    fn p50(&self) -> f64 {
        percentile(&self.wall, 0.5)
    }
    fn p99(&self) -> f64 {
        percentile(&self.wall, 0.99)
    }
}

/// Per-frame wall and CPU times of the whole search on `frames`, `repeats` times.
fn run(m: &mut GridMatcher, frames: &[Frame], repeats: usize) -> Timing {
    for f in frames.iter().take(WARMUP.min(frames.len())) {
        m.match_scans(&f.prev, &f.keypoints, &f.curr, Se2::IDENTITY);
    }
    let mut wall = Vec::new();
    let (mut valid, mut keypoints) = (0, 0);
    let mut results = Vec::new();
    let (run0, wait0) = sched_ns();
    for rep in 0..repeats {
        for f in frames {
            let t = Instant::now();
            let r = m.match_scans(&f.prev, &f.keypoints, &f.curr, Se2::IDENTITY);
            wall.push(t.elapsed().as_secs_f64() * 1e3);
            valid += (r.status == GridStatus::Ok) as usize;
            keypoints = keypoints.max(r.keypoints_used as usize);
            if rep == 0 {
                results.push(r);
            }
        }
    }
    let (run1, wait1) = sched_ns();
    let n = wall.len() as f64;
    wall.sort_by(f64::total_cmp);
    Timing {
        wall,
        cpu: run1.saturating_sub(run0) as f64 * 1e-6 / n,
        wait: wait1.saturating_sub(wait0) as f64 * 1e-6 / n,
        valid,
        keypoints,
        results,
    }
}

fn profile() {
    let reps: usize = std::env::var("GRID_PROFILE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let cfg = GridSearchConfig::default();
    let g = geometry(std::env::var_os("GRID_SINE").is_some());
    let fr = frames(&g, &cfg);
    let mut m = GridMatcher::new(cfg).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        for f in fr.iter().cycle().take(4 * reps) {
            m.match_scans(&f.prev, &f.keypoints, &f.curr, Se2::IDENTITY);
        }
    });
}

fn main() {
    if std::env::var_os("GRID_PROFILE").is_some() {
        profile();
        return;
    }
    let cfg = GridSearchConfig::default();
    let threads = rayon::current_num_threads();
    println!(
        "grid search: {} coarse + {} fine candidates, ROI {}×{}, up to {} keypoints, 256×181 map, {threads} rayon threads",
        cfg.coarse.candidates(),
        cfg.fine.candidates(),
        2 * cfg.roi_half_range_bins + 1,
        2 * cfg.roi_half_azimuth_bins + 1,
        cfg.max_keypoints
    );
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    for (name, sine) in [("uniform angle", false), ("uniform sine", true)] {
        let g = geometry(sine);
        let fr = frames(&g, &cfg);
        let mut m = GridMatcher::new(cfg.clone()).unwrap();
        let fast = run(&mut m, &fr, REPEATS);
        let one = single.install(|| run(&mut m, &fr, REPEATS));
        m.set_scorer(Scorer::Portable);
        let portable = single.install(|| run(&mut m, &fr, 2));
        m.set_scorer(Scorer::Reference);
        let reference = single.install(|| run(&mut m, &fr[..REFERENCE_FRAMES], 1));
        println!(
            "{name:>13}: fast, {threads} threads: p50 {:.2} ms p99 {:.2} ms wall, {:.2} ms CPU + {:.2} ms waiting for a core per frame | budget 20 ms (p50): {} | {}/{} valid, {} keypoints",
            fast.p50(),
            fast.p99(),
            fast.cpu,
            fast.wait,
            if fast.p50() <= 20.0 { "met" } else { "MISSED" },
            fast.valid,
            fast.wall.len(),
            fast.keypoints,
        );
        for (what, t) in [
            ("fast, 1 thread", &one),
            ("portable, 1 thread", &portable),
            ("reference, 1 thread", &reference),
        ] {
            println!(
                "{name:>13}: {what:>19}: p50 {:8.2} ms p99 {:8.2} ms wall, {:8.2} ms CPU per frame | ×{:.2} wall p50, ×{:.2} CPU of the fast search",
                t.p50(),
                t.p99(),
                t.cpu,
                t.p50() / fast.p50(),
                t.cpu / fast.cpu,
            );
        }
        // The fast search against the reference on the same frames.
        let (mut same_status, mut dmax, mut tmax, mut smax) = (0, 0.0f64, 0.0f64, 0.0f64);
        for (a, b) in fast.results.iter().zip(&reference.results) {
            same_status += (a.status == b.status) as usize;
            dmax = dmax.max((a.step.x - b.step.x).hypot(a.step.y - b.step.y));
            tmax = tmax.max(wrap_angle(a.step.yaw - b.step.yaw).abs().to_degrees());
            smax = smax.max((a.score - b.score).abs());
        }
        println!(
            "{name:>13}: fast vs reference on {} frames: same status {same_status}, max |Δstep| {dmax:.2e} m, {tmax:.2e}°, max |Δscore| {smax:.1e}",
            reference.results.len()
        );
        // Loading a frame's map (log, noise floor, padding) into a reused scan.
        let mut p = Vec::new();
        Scene {
            blobs: vec![],
            psf: Psf {
                range_sigma_m: 0.1,
                azimuth_sigma_rad: 0.05,
            },
            noise_power: 1.0,
        }
        .render(&g, Se2::IDENTITY, Se2::IDENTITY, 1, &mut p);
        let mut s = Scan::from_power(g, 0, &p, Se2::IDENTITY, &cfg).unwrap();
        let t = Instant::now();
        for k in 0..50 {
            s.load(g, k, &p, Se2::IDENTITY, &cfg).unwrap();
        }
        println!(
            "{name:>13}: scan load {:.3} ms per frame",
            t.elapsed().as_secs_f64() * 1e3 / 50.0
        );
    }
}
