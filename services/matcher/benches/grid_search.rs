//! Grid search per frame: 64 keypoints, 5×5 ROIs, seed 001's coarse (21³) + fine (9³) grids
//! on an IWR1443-size map (256 range × 181 azimuth bins), for a uniform-angle and a sine
//! grid (budget: 20 ms on 2 cores). Prints p50/p99 with rayon's default pool and with a
//! one-thread pool on the same frames, and their ratio; and the per-frame scan load.
//!
//! `cargo bench -p egoradar-matcher --bench grid_search`

use egoradar_matcher::grid_search::synthetic::{Blob, Psf, Scene};
use egoradar_matcher::grid_search::AzimuthGrid;
use egoradar_matcher::{GridMatcher, GridSearchConfig, GridStatus, Scan, ScanGeometry};
use egoradar_types::msg::Detection;
use egoradar_types::Se2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const FRAMES: usize = 12;
const WARMUP: usize = 3;
const REPEATS: usize = 8;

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

/// Per-frame wall times (ms) of the whole search, and how many steps came out valid.
fn run(m: &mut GridMatcher, frames: &[Frame]) -> (Vec<f64>, usize, usize) {
    for f in frames.iter().take(WARMUP) {
        m.match_scans(&f.prev, &f.keypoints, &f.curr, Se2::IDENTITY);
    }
    let mut times = Vec::new();
    let (mut valid, mut keypoints) = (0, 0);
    for _ in 0..REPEATS {
        for f in frames {
            let t = Instant::now();
            let r = m.match_scans(&f.prev, &f.keypoints, &f.curr, Se2::IDENTITY);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            valid += (r.status == GridStatus::Ok) as usize;
            keypoints = keypoints.max(r.keypoints_used as usize);
        }
    }
    times.sort_by(f64::total_cmp);
    (times, valid, keypoints)
}

fn main() {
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
        let (par, valid, kp) = run(&mut m, &fr);
        let (one, _, _) = single.install(|| run(&mut m, &fr));
        let (p50, p99) = (percentile(&par, 0.5), percentile(&par, 0.99));
        let (s50, s99) = (percentile(&one, 0.5), percentile(&one, 0.99));
        println!(
            "{name:>13}: {threads} threads p50 {p50:.2} ms p99 {p99:.2} ms | 1 thread p50 {s50:.2} ms p99 {s99:.2} ms | speed-up ×{:.2} | budget 20 ms: {} | {valid}/{} valid, {kp} keypoints",
            s50 / p50,
            if p99 <= 20.0 { "met" } else { "MISSED" },
            par.len()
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
