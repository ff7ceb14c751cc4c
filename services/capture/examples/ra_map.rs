//! Range-azimuth map of one simulated frame next to where the scene's scatterers are, as a
//! PGM image (range down, azimuth left to right from +90° to -90°, 35 dB of dynamic range).
//! The DSP here is the plainest possible (Hann windows, FFTs, TDM compensation per Doppler
//! bin, power summed over Doppler): a visual check of the signal conventions.
//!
//! `cargo run --release -p egoradar-capture --example ra_map -- <pillars|warehouse> <param> <frame> <out.pgm>`

use std::f64::consts::TAU;

use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::ComplexI16;
use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;

const Q: usize = 128;
/// Grey scale span below the strongest cell, dB.
const DYNAMIC_DB: f64 = 35.0;

fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 - 0.5 * (TAU * i as f64 / n as f64).cos())
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scene, param, frame, out] = args.as_slice() else {
        return Err(
            "usage: ra_map <pillars|warehouse> <speed_kmh|flight> <frame> <out.pgm>".into(),
        );
    };
    let (preset, cfg) = match scene.as_str() {
        "pillars" => ("wheelchair-79g", SimulationConfig::pillars(param.parse()?)),
        _ => ("iwr1443", SimulationConfig::warehouse(param.parse()?)),
    };
    let k: usize = frame.parse()?;
    let radar = RadarConfig::preset(preset)?;
    let sim = Simulator::new(radar.clone(), &cfg)?;
    let mut raw = vec![ComplexI16::default(); radar.samples_per_frame()];
    let stats = sim.render_frame(k, &mut raw)?;
    let (n, l, n_tx, n_rx) = (
        radar.adc_samples,
        radar.chirp_loops,
        radar.n_tx(),
        radar.n_rx(),
    );
    let mut planner = FftPlanner::new();
    let (fr, fd, fa) = (
        planner.plan_fft_forward(n),
        planner.plan_fft_forward(l),
        planner.plan_fft_forward(Q),
    );
    let (wr, wd) = (hann(n), hann(l));
    // range FFT: [chirp][rx][bin]
    let mut rng = vec![Complex64::new(0.0, 0.0); raw.len()];
    for (dst, src) in rng.chunks_mut(n).zip(raw.chunks(n)) {
        for ((d, s), w) in dst.iter_mut().zip(src).zip(&wr) {
            *d = Complex64::new(s.re as f64, s.im as f64) * w;
        }
        fr.process(dst);
    }
    let va = radar.virtual_array();
    let row = radar.azimuth_elements();
    let wa = hann(row.len() + 1);
    let bins = n / 2;
    let mut map = vec![0.0f64; bins * Q];
    let mut series = vec![Complex64::new(0.0, 0.0); l];
    // Doppler spectra of one range bin, [channel][Doppler bin].
    let mut dopp = vec![Complex64::new(0.0, 0.0); l * n_tx * n_rx];
    let mut angle = vec![Complex64::new(0.0, 0.0); Q];
    for b in 0..bins {
        for (ch, d) in dopp.chunks_mut(l).enumerate() {
            let (slot, rx) = (ch / n_rx, ch % n_rx);
            for (lp, s) in series.iter_mut().enumerate() {
                *s = rng[((lp * n_tx + slot) * n_rx + rx) * n + b] * wd[lp];
            }
            fd.process(&mut series);
            d.copy_from_slice(&series);
        }
        for m in 0..l {
            let md = if m >= l / 2 {
                m as f64 - l as f64
            } else {
                m as f64
            };
            angle.fill(Complex64::new(0.0, 0.0));
            for (i, &ch) in row.iter().enumerate() {
                let slot = va[ch].tx_slot as f64;
                let comp = Complex64::from_polar(1.0, -TAU * md * slot / (l as f64 * n_tx as f64));
                angle[i] = dopp[ch * l + m] * comp * wa[i + 1];
            }
            fa.process(&mut angle);
            for (q, v) in angle.iter().enumerate() {
                map[b * Q + q] += v.norm_sqr();
            }
        }
    }
    // Left (θ > 0) is negative spatial frequency: column Q/2 + q_signed puts it on the left.
    let peak = map.iter().cloned().fold(0.0, f64::max).max(1e-30);
    let mut img = vec![0u8; bins * 2 * Q];
    for b in 0..bins {
        for q in 0..Q {
            let signed = if q >= Q / 2 {
                q as i64 - Q as i64
            } else {
                q as i64
            };
            let col = (Q as i64 / 2 + signed) as usize; // negative (left) on the left
            let db = 10.0 * (map[b * Q + q] / peak).log10();
            img[b * 2 * Q + col] =
                ((db + DYNAMIC_DB).clamp(0.0, DYNAMIC_DB) * 255.0 / DYNAMIC_DB) as u8;
        }
    }
    // Truth: where the scatterers are, in the same grid (spatial frequency -d sin θ / λ).
    let d = radar.virtual_array()[row[1]].position.y_m - radar.virtual_array()[row[0]].position.y_m;
    let lambda = radar.wavelength_m();
    let t = sim.frame_time_s(k);
    let pose = sim.trajectory().pose(t).compose(&egoradar_types::Se2::new(
        radar.mount.x_m,
        radar.mount.y_m,
        radar.mount.yaw_rad,
    ));
    for s in sim.scatterers() {
        let v = [
            s.position[0] - pose.x,
            s.position[1] - pose.y,
            s.position[2] - radar.mount.height_m,
        ];
        let (sy, cy) = pose.yaw.sin_cos();
        let (x, y) = (cy * v[0] + sy * v[1], -sy * v[0] + cy * v[1]);
        let r = (x * x + y * y + v[2] * v[2]).sqrt();
        if x <= 0.0 {
            continue;
        }
        let rb = (r / radar.range_bin_m()).round() as usize;
        let nu = -d * (y / x.hypot(y)) / lambda;
        let col = (Q as f64 / 2.0 + nu * Q as f64).round() as usize;
        if rb < bins && col < Q {
            img[rb * 2 * Q + Q + col] = 255;
        }
    }
    let mut pgm = format!("P5\n{} {}\n255\n", 2 * Q, bins).into_bytes();
    pgm.extend_from_slice(&img);
    std::fs::write(out, pgm)?;
    println!("{stats:?}; wrote {out}");
    Ok(())
}
