//! Validation of the simulator against the textbook FMCW relations, with plain FFTs written
//! here (rustfft), independent of the DSP crate.

mod noise_and_adc;
mod scenario_suite;
mod scenarios;
mod signal_model;

use egoradar_types::config::RadarConfig;
use egoradar_types::msg::ComplexI16;
use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;

use crate::{FrameStats, Simulator};

pub(super) const C0: f64 = egoradar_types::config::SPEED_OF_LIGHT;
/// Zero-padding factor of the range and Doppler FFTs used to locate peaks to 1/16 bin.
pub(super) const PAD: usize = 8;

pub(super) fn render(sim: &Simulator, k: usize) -> (Vec<ComplexI16>, FrameStats) {
    let mut out = vec![ComplexI16::default(); sim.radar().samples_per_frame()];
    let stats = sim.render_frame(k, &mut out).expect("frame renders");
    (out, stats)
}

/// Forward FFT of `x` zero-padded to `size`.
pub(super) fn fft_padded(x: &[Complex64], size: usize) -> Vec<Complex64> {
    let mut buf = vec![Complex64::new(0.0, 0.0); size];
    buf[..x.len()].copy_from_slice(x);
    FftPlanner::new().plan_fft_forward(size).process(&mut buf);
    buf
}

pub(super) fn argmax(v: &[f64]) -> usize {
    v.iter()
        .enumerate()
        .fold(
            (0, f64::MIN),
            |best, (i, &p)| {
                if p > best.1 {
                    (i, p)
                } else {
                    best
                }
            },
        )
        .0
}

/// Map an FFT index to the signed frequency in [-size/2, size/2).
pub(super) fn signed(idx: usize, size: usize) -> f64 {
    if idx >= size / 2 {
        idx as f64 - size as f64
    } else {
        idx as f64
    }
}

/// A frame as complex doubles, indexed `[chirp][rx][sample]`.
pub(super) struct Cube {
    pub n_samples: usize,
    pub n_rx: usize,
    pub n_tx: usize,
    pub n_loops: usize,
    pub data: Vec<Complex64>,
}

impl Cube {
    pub fn new(radar: &RadarConfig, raw: &[ComplexI16]) -> Self {
        Self {
            n_samples: radar.adc_samples,
            n_rx: radar.n_rx(),
            n_tx: radar.n_tx(),
            n_loops: radar.chirp_loops,
            data: raw
                .iter()
                .map(|s| Complex64::new(s.re as f64, s.im as f64))
                .collect(),
        }
    }

    pub fn chirp(&self, c: usize, rx: usize) -> &[Complex64] {
        let start = (c * self.n_rx + rx) * self.n_samples;
        &self.data[start..start + self.n_samples]
    }

    /// Range profile: power of the (zero-padded) range FFT summed over chirps and RX.
    pub fn range_profile(&self, pad: usize) -> Vec<f64> {
        self.range_profile_windowed(pad, false)
    }

    /// Range profile, optionally with a Hann window (sidelobes below -31 dB) to separate
    /// close echoes of different strength.
    pub fn range_profile_windowed(&self, pad: usize, hann: bool) -> Vec<f64> {
        let n = self.n_samples;
        let window: Vec<f64> = (0..n)
            .map(|i| {
                if hann {
                    0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos()
                } else {
                    1.0
                }
            })
            .collect();
        let size = self.n_samples * pad;
        let mut planner = FftPlanner::new();
        let fft = planner.plan_fft_forward(size);
        let mut profile = vec![0.0; size];
        let mut buf = vec![Complex64::new(0.0, 0.0); size];
        for c in 0..self.n_tx * self.n_loops {
            for rx in 0..self.n_rx {
                buf.fill(Complex64::new(0.0, 0.0));
                for ((b, x), w) in buf.iter_mut().zip(self.chirp(c, rx)).zip(&window) {
                    *b = x * w;
                }
                fft.process(&mut buf);
                for (p, v) in profile.iter_mut().zip(&buf) {
                    *p += v.norm_sqr();
                }
            }
        }
        profile
    }
}

/// Where a single point target lands.
pub(super) struct Peak {
    /// Fractional range bin (of the plain N-point FFT).
    pub range_bin: f64,
    /// Signed fractional Doppler bin (of the plain L-point FFT over the loops of one slot).
    pub doppler_bin: f64,
    /// The 2-D DFT of every virtual channel (cube order) at that range and Doppler.
    pub channels: Vec<Complex64>,
}

/// Range FFT, then Doppler FFT over the loops of each TX slot, both zero-padded `PAD` times,
/// then the exact 2-D DFT of each virtual channel at the peak. `max_range_bin` limits the
/// search (a real ADC's mirror half).
pub(super) fn find_peak(cube: &Cube, max_range_bin: usize) -> Peak {
    let n = cube.n_samples;
    let profile = cube.range_profile(PAD);
    let k_idx = argmax(&profile[..max_range_bin * PAD]);
    let range_bin = k_idx as f64 / PAD as f64;
    // Range DFT of every chirp and RX at the fractional peak.
    let at_range: Vec<Complex64> = (0..cube.n_tx * cube.n_loops * cube.n_rx)
        .map(|i| {
            let (c, rx) = (i / cube.n_rx, i % cube.n_rx);
            cube.chirp(c, rx)
                .iter()
                .enumerate()
                .map(|(s, x)| {
                    x * Complex64::from_polar(
                        1.0,
                        -std::f64::consts::TAU * range_bin * s as f64 / n as f64,
                    )
                })
                .sum()
        })
        .collect();
    let loops = cube.n_loops;
    let series = |slot: usize, rx: usize| -> Vec<Complex64> {
        (0..loops)
            .map(|l| at_range[(l * cube.n_tx + slot) * cube.n_rx + rx])
            .collect()
    };
    let size = loops * PAD;
    let mut doppler = vec![0.0; size];
    for slot in 0..cube.n_tx {
        for rx in 0..cube.n_rx {
            for (p, v) in doppler.iter_mut().zip(fft_padded(&series(slot, rx), size)) {
                *p += v.norm_sqr();
            }
        }
    }
    let doppler_bin = signed(argmax(&doppler), size) / PAD as f64;
    let mut channels = Vec::with_capacity(cube.n_tx * cube.n_rx);
    for slot in 0..cube.n_tx {
        for rx in 0..cube.n_rx {
            channels.push(
                series(slot, rx)
                    .iter()
                    .enumerate()
                    .map(|(l, x)| {
                        x * Complex64::from_polar(
                            1.0,
                            -std::f64::consts::TAU * doppler_bin * l as f64 / loops as f64,
                        )
                    })
                    .sum(),
            );
        }
    }
    Peak {
        range_bin,
        doppler_bin,
        channels,
    }
}
