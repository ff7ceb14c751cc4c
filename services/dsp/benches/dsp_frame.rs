//! Per-frame time of the whole DSP chain: range FFT, Doppler FFT, TDM compensation, Capon
//! over 181 azimuths for every range bin, 2-D OS-CFAR keypoints, CFAR peaks and the
//! descriptor. IWR1443-size cube (256 samples x 128 loops x 12 virtual channels, complex
//! int16) from the simulator's warehouse scene; a 4-chip cascade-size cube for scaling.
//! Prints p50/p99, heap allocations per frame (counted), estimated FLOPs and GFLOP/s, and
//! ratios against the plain single-threaded reference and a one-thread run of the fast
//! chain, all measured in the same run.
//!
//! `cargo bench -p egoradar-dsp --bench dsp_frame`

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_dsp::reference::{reference_frame, Transform};
use egoradar_dsp::{AngleMethod, CfarKind, DspConfig, Processor};
use egoradar_types::config::{AntennaPosition, RadarConfig};
use egoradar_types::msg::ComplexI16;

#[path = "../tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::ALLOCATIONS;

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Floating-point operations of one frame, counted per stage (complex FFT 5 N log2 N,
/// complex multiply-add 8, compare 1).
fn flops(radar: &RadarConfig, p: &Processor, cfg: &DspConfig) -> (f64, Vec<(&'static str, f64)>) {
    let n = radar.adc_samples as f64;
    let l = radar.chirp_loops as f64;
    let v = (radar.n_tx() * radar.n_rx()) as f64;
    let chirps_rx = (radar.chirps_per_frame() * radar.n_rx()) as f64;
    let nr = p.n_range() as f64;
    let na = p.n_azimuth() as f64;
    let m = p.azimuth_row().len() as f64;
    let ms = m + 1.0 - cfg.angle.smoothing_subarrays as f64;
    let lg = |x: f64| x.log2();
    let mut stages = vec![
        ("range FFT", chirps_rx * (5.0 * n * lg(n) + 10.0 * n)),
        ("Doppler FFT", nr * v * (5.0 * l * lg(l) + 6.0 * l)),
        ("RD power + TDM", nr * v * l * 10.0),
    ];
    match cfg.angle.method {
        AngleMethod::Fft => {
            let q = cfg.angle.fft_size as f64;
            stages.push(("FFT beamformer", nr * l * (5.0 * q * lg(q) + 4.0 * na)));
        }
        _ => {
            stages.push(("covariance", nr * l * m * (m + 1.0) / 2.0 * 8.0));
            // Cholesky, triangular inverse and L^-H L^-1: about 3 × n³/3 complex MACs
            stages.push((
                "FB/smoothing + inverse",
                nr * (ms * ms * 8.0 + 8.0 * ms * ms * ms),
            ));
            // co-array quadratic forms: (M_s − 1) baselines of 4 flops per angle
            stages.push((
                "Capon spectrum",
                nr * (na * (ms - 1.0) * 4.0 + ms * ms * 2.0),
            ));
        }
    }
    let train = |c: &egoradar_dsp::Cfar2dParams| {
        ((2 * (c.guard[0] + c.train[0]) + 1) * (2 * (c.guard[1] + c.train[1]) + 1)
            - (2 * c.guard[0] + 1) * (2 * c.guard[1] + 1)) as f64
    };
    stages.push((
        "CFAR (RD + RA)",
        nr * l * train(&cfg.keypoints.cfar) + nr * na * train(&cfg.peaks.cfar),
    ));
    let total = stages.iter().map(|s| s.1).sum();
    (total, stages)
}

struct Timing {
    /// Median per stage: range FFT, Doppler + angle, keypoints, peaks, descriptor.
    stage_ms: [f64; 5],
    p50: Duration,
    p99: Duration,
    allocs_per_frame: f64,
    keypoints: usize,
    detections: usize,
}

fn time_fast(p: &mut Processor, cube: &[ComplexI16], frames: usize) -> Timing {
    time_paced(p, cube, frames, Duration::ZERO)
}

/// Frames `period` apart (a live radar's 100 ms): caches and the thread pool go cold between
/// frames, as they do in the pipeline.
fn time_paced(p: &mut Processor, cube: &[ComplexI16], frames: usize, period: Duration) -> Timing {
    for _ in 0..5 {
        p.process_samples(cube);
    }
    let mut times = Vec::with_capacity(frames);
    let mut stages = [
        Vec::with_capacity(frames),
        Vec::with_capacity(frames),
        Vec::with_capacity(frames),
        Vec::with_capacity(frames),
        Vec::with_capacity(frames),
    ];
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..frames {
        std::thread::sleep(period);
        let t = Instant::now();
        let out = p.process_samples(cube);
        std::hint::black_box(out.detections.len());
        times.push(t.elapsed());
        let s = p.stage_times();
        for (v, ns) in stages.iter_mut().zip([
            s.range_fft,
            s.doppler_angle,
            s.keypoints,
            s.peaks,
            s.descriptor,
        ]) {
            v.push(ns);
        }
    }
    let allocs = ALLOCATIONS.load(Ordering::Relaxed) - before;
    let med = |v: &mut Vec<u64>| {
        v.sort_unstable();
        v[v.len() / 2] as f64 * 1e-6
    };
    let [a, b, c, d, e] = &mut stages;
    let stage_ms = [med(a), med(b), med(c), med(d), med(e)];
    times.sort();
    let out = p.output();
    Timing {
        stage_ms,
        p50: percentile(&times, 0.5),
        p99: percentile(&times, 0.99),
        allocs_per_frame: allocs as f64 / frames as f64,
        keypoints: out.keypoints.len(),
        detections: out.detections.len(),
    }
}

fn render(radar: &RadarConfig) -> Vec<ComplexI16> {
    let sim =
        Simulator::new(radar.clone(), &SimulationConfig::warehouse(1)).expect("warehouse scene");
    let mut cube = vec![ComplexI16::default(); radar.samples_per_frame()];
    sim.render_frame(sim.frame_count() / 3, &mut cube)
        .expect("frame renders");
    cube
}

/// A 4-chip cascade (TI MMWCAS-like size): 12 TX and 16 RX, the RX at λ/2, the TX 8λ apart
/// so that the 192 virtual elements form one uniform azimuth row. 256 samples, 64 loops.
fn cascade() -> RadarConfig {
    let mut r = RadarConfig::preset("iwr1443").unwrap();
    let half = 0.5 * r.wavelength_m();
    r.name = "cascade-12x16".into();
    r.chirp_loops = 64;
    r.rx = (0..16)
        .map(|i| AntennaPosition {
            y_m: i as f64 * half,
            z_m: 0.0,
        })
        .collect();
    r.tx = (0..12)
        .map(|i| AntennaPosition {
            y_m: i as f64 * 16.0 * half,
            z_m: 0.0,
        })
        .collect();
    r.tx_order = (0..12).collect();
    r.validate().expect("cascade configuration");
    r
}

fn report(
    label: &str,
    radar: &RadarConfig,
    cfg: &DspConfig,
    cube: &[ComplexI16],
    frames: usize,
) -> Duration {
    let mut p = Processor::new(radar, cfg).expect("processor");
    let t = time_fast(&mut p, cube, frames);
    let (total, stages) = flops(radar, &p, cfg);
    println!(
        "{label}: {} samples x {} loops x {} virtual channels ({:.2} MiB), {} range x {} azimuth bins",
        radar.adc_samples,
        radar.chirp_loops,
        radar.n_tx() * radar.n_rx(),
        (radar.samples_per_frame() * 4) as f64 / (1 << 20) as f64,
        p.n_range(),
        p.n_azimuth()
    );
    println!(
        "  p50 {:.3} ms, p99 {:.3} ms over {frames} frames; heap allocations per frame {:.2}; {} keypoints, {} detections",
        ms(t.p50),
        ms(t.p99),
        t.allocs_per_frame,
        t.keypoints,
        t.detections
    );
    println!(
        "  stages (median ms): range FFT {:.3}, Doppler + TDM + angle {:.3}, RD CFAR keypoints {:.3}, RA CFAR peaks {:.3}, descriptor {:.3}",
        t.stage_ms[0], t.stage_ms[1], t.stage_ms[2], t.stage_ms[3], t.stage_ms[4]
    );
    println!(
        "  estimated {:.1} MFLOP per frame, {:.2} GFLOP/s at p50",
        total * 1e-6,
        total / t.p50.as_secs_f64() * 1e-9
    );
    for (name, f) in stages {
        println!("    {name:<24} {:>8.2} MFLOP", f * 1e-6);
    }
    t.p50
}

fn main() {
    let threads = rayon::current_num_threads();
    println!(
        "dsp_frame: {threads} rayon threads, {} CPUs",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    );
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let cube = render(&radar);
    let cfg = DspConfig::default();
    assert_eq!(cfg.keypoints.cfar.kind, CfarKind::Os);
    println!(
        "chain: {:?} window range and Doppler FFT, TDM compensation, {:?} over {} azimuths (FB {}, {} sub-arrays, loading {}), 2-D {:?}-CFAR keypoints, {:?}-CFAR peaks, descriptor",
        cfg.range.window,
        cfg.angle.method,
        cfg.angle.grid.bins,
        cfg.angle.forward_backward,
        cfg.angle.smoothing_subarrays,
        cfg.angle.diagonal_loading,
        cfg.keypoints.cfar.kind,
        cfg.peaks.cfar.kind
    );
    let fast = report("IWR1443 Capon", &radar, &cfg, &cube, 300);

    // The same fast chain on one thread.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let one = pool.install(|| {
        let mut p = Processor::new(&radar, &cfg).unwrap();
        time_fast(&mut p, &cube, 100).p50
    });

    // Live pacing: one frame every 100 ms, the caches and the pool cold at each.
    let paced = time_paced(
        &mut Processor::new(&radar, &cfg).unwrap(),
        &cube,
        30,
        Duration::from_millis(100),
    );
    println!(
        "  paced at 10 Hz: p50 {:.3} ms, p99 {:.3} ms ({:.2}x back to back); stages (median ms) {:.3?}",
        ms(paced.p50),
        ms(paced.p99),
        paced.p50.as_secs_f64() / fast.as_secs_f64(),
        paced.stage_ms
    );

    // The plain reference: single-threaded, f64, planned-per-call FFTs, Gauss-Jordan,
    // explicit steering, sorted CFAR windows.
    let axis = Processor::new(&radar, &cfg).unwrap().azimuth_axis().clone();
    let mut plain = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        let out = reference_frame(&radar, &cfg, &axis, &cube, Transform::Fft);
        std::hint::black_box(out.ra_peaks.len());
        plain.push(t.elapsed());
    }
    plain.sort();
    let plain = plain[1];
    println!(
        "  baselines: fast chain on 1 thread p50 {:.3} ms ({:.2}x the {threads}-thread time); plain reference {:.1} ms ({:.0}x slower than the fast chain)",
        ms(one),
        one.as_secs_f64() / fast.as_secs_f64(),
        ms(plain),
        plain.as_secs_f64() / fast.as_secs_f64()
    );

    let mut fft_cfg = cfg.clone();
    fft_cfg.angle.method = AngleMethod::Fft;
    report("IWR1443 FFT beamformer (64)", &radar, &fft_cfg, &cube, 300);

    // Scaling: the cascade cube is 8x the samples; Capon grows with M³ per range bin.
    let big = cascade();
    let big_cube = render(&big);
    let mut big_fft = fft_cfg.clone();
    big_fft.angle.fft_size = 256;
    let t_fft = report(
        "cascade FFT beamformer (256)",
        &big,
        &big_fft,
        &big_cube,
        30,
    );
    let t_capon = report("cascade Capon (192 elements)", &big, &cfg, &big_cube, 5);
    let size_ratio = big.samples_per_frame() as f64 / radar.samples_per_frame() as f64;
    println!(
        "scaling: cube {size_ratio:.1}x larger; time {:.1}x (FFT beamformer) and {:.1}x (Capon, M = 192 vs 8) the IWR1443 Capon frame",
        t_fft.as_secs_f64() / fast.as_secs_f64(),
        t_capon.as_secs_f64() / fast.as_secs_f64()
    );
}
