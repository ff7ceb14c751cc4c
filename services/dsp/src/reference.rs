//! A plain, single-threaded implementation of the same chain, written for clarity rather
//! than speed: f64 throughout, a direct DFT (or a freshly planned FFT), explicit
//! forward-backward and smoothing matrices, a Gauss-Jordan inverse, `a^H M a` with explicit
//! steering vectors, and CFAR by sorting every window. It is the oracle of the tests and
//! the baseline of the benchmark; never used by the daemon.

use egoradar_types::config::{AdcFormat, RadarConfig};
use num_complex::Complex64;
use rustfft::FftPlanner;

use crate::angle::{AzimuthAxis, AzimuthRow};
use crate::cfar::{ca_scale, os_rank, os_scale, Cfar2dParams, CfarKind, Edge};
use crate::config::{AngleMethod, DspConfig};
use crate::processor::AdcSample;

/// How the reference computes its transforms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transform {
    /// `X[k] = Σ x[n] exp(−j 2π k n / N)`, term by term.
    DirectDft,
    /// rustfft, planned on every call.
    Fft,
}

/// The reference's products.
#[derive(Debug, Clone)]
pub struct ReferenceOutput {
    pub n_range: usize,
    pub n_azimuth: usize,
    /// `[range][doppler]`, unshifted.
    pub range_doppler: Vec<f64>,
    /// `[range][azimuth]`.
    pub range_azimuth: Vec<f64>,
    pub rd_detections: Vec<bool>,
    pub ra_detections: Vec<bool>,
    /// (range bin, azimuth bin) of the local maxima of P(R, θ) above its CFAR threshold.
    pub ra_peaks: Vec<(usize, usize)>,
}

fn dft(x: &[Complex64], size: usize, how: Transform) -> Vec<Complex64> {
    let mut buf = vec![Complex64::new(0.0, 0.0); size];
    buf[..x.len()].copy_from_slice(x);
    match how {
        Transform::DirectDft => (0..size)
            .map(|k| {
                buf.iter()
                    .enumerate()
                    .map(|(n, v)| {
                        let ph = -std::f64::consts::TAU * ((k * n) % size) as f64 / size as f64;
                        v * Complex64::new(ph.cos(), ph.sin())
                    })
                    .sum()
            })
            .collect(),
        Transform::Fft => {
            FftPlanner::<f64>::new()
                .plan_fft_forward(size)
                .process(&mut buf);
            buf
        }
    }
}

fn signed(d: usize, len: usize) -> f64 {
    if d >= len / 2 + len % 2 {
        d as f64 - len as f64
    } else {
        d as f64
    }
}

type Mat = Vec<Vec<Complex64>>;

/// Gauss-Jordan inverse with partial pivoting.
pub fn gauss_jordan_inverse(a: &Mat) -> Option<Mat> {
    let n = a.len();
    let mut m: Mat = a.clone();
    let mut inv: Mat = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| Complex64::new((i == j) as u8 as f64, 0.0))
                .collect()
        })
        .collect();
    for col in 0..n {
        let piv = (col..n).max_by(|&x, &y| m[x][col].norm().total_cmp(&m[y][col].norm()))?;
        if m[piv][col].norm() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        inv.swap(col, piv);
        let p = m[col][col];
        for j in 0..n {
            m[col][j] /= p;
            inv[col][j] /= p;
        }
        for i in 0..n {
            if i != col {
                let f = m[i][col];
                for j in 0..n {
                    let (mc, ic) = (m[col][j], inv[col][j]);
                    m[i][j] -= f * mc;
                    inv[i][j] -= f * ic;
                }
            }
        }
    }
    Some(inv)
}

fn cfar_plain(map: &[f64], rows: usize, cols: usize, p: &Cfar2dParams) -> Vec<bool> {
    let mut out = vec![false; rows * cols];
    let w = [p.guard[0] + p.train[0], p.guard[1] + p.train[1]];
    let dims = [rows, cols];
    for r in 0..rows {
        for c in 0..cols {
            let cut = [r, c];
            if (0..2)
                .any(|a| p.edge[a] == Edge::Skip && (cut[a] < w[a] || cut[a] + w[a] >= dims[a]))
            {
                continue;
            }
            let mut cells = Vec::new();
            for dr in -(w[0] as isize)..=w[0] as isize {
                for dc in -(w[1] as isize)..=w[1] as isize {
                    if dr.unsigned_abs() <= p.guard[0] && dc.unsigned_abs() <= p.guard[1] {
                        continue;
                    }
                    let idx = [r as isize + dr, c as isize + dc];
                    let mut ok = [0usize; 2];
                    let mut inside = true;
                    for a in 0..2 {
                        let d = dims[a] as isize;
                        if p.edge[a] == Edge::Wrap {
                            ok[a] = idx[a].rem_euclid(d) as usize;
                        } else if idx[a] < 0 || idx[a] >= d {
                            inside = false;
                        } else {
                            ok[a] = idx[a] as usize;
                        }
                    }
                    if inside {
                        cells.push(map[ok[0] * cols + ok[1]]);
                    }
                }
            }
            let n = cells.len();
            if n == 0 {
                continue;
            }
            let threshold = match p.kind {
                CfarKind::Ca => ca_scale(n, p.pfa) * cells.iter().sum::<f64>() / n as f64,
                CfarKind::Os => {
                    cells.sort_by(|a, b| a.total_cmp(b));
                    let k = os_rank(n, p.os_rank);
                    os_scale(n, k, p.pfa) * cells[k - 1]
                }
            };
            out[r * cols + c] = map[r * cols + c] > threshold;
        }
    }
    out
}

/// Run the whole chain the plain way. `axis` is the map's azimuth axis (for the FFT
/// beamformer, its sin-uniform grid; else from the configuration).
pub fn reference_frame<S: AdcSample>(
    radar: &RadarConfig,
    cfg: &DspConfig,
    axis: &AzimuthAxis,
    samples: &[S],
    how: Transform,
) -> ReferenceOutput {
    let n = radar.adc_samples;
    let n_fft = cfg.range.fft_size.unwrap_or(n);
    let n_range = match radar.adc_format {
        AdcFormat::Complex => n_fft,
        AdcFormat::Real => n_fft / 2,
    };
    let (l, n_tx, n_rx) = (radar.chirp_loops, radar.n_tx(), radar.n_rx());
    let chirps = l * n_tx;
    let rw: Vec<f64> = cfg
        .range
        .window
        .coefficients(n)
        .iter()
        .map(|&v| v as f64)
        .collect();
    let dw: Vec<f64> = cfg
        .doppler
        .window
        .coefficients(l)
        .iter()
        .map(|&v| v as f64)
        .collect();
    // Range FFT: range[chirp][rx][bin]
    let mut range = vec![Complex64::new(0.0, 0.0); chirps * n_rx * n_range];
    for c in 0..chirps {
        for rx in 0..n_rx {
            let start = (c * n_rx + rx) * n;
            let mut x: Vec<Complex64> = samples[start..start + n]
                .iter()
                .map(|s| {
                    let (re, im) = s.parts();
                    if re.is_finite() && im.is_finite() {
                        Complex64::new(re as f64, im as f64)
                    } else {
                        Complex64::new(0.0, 0.0)
                    }
                })
                .collect();
            if cfg.range.remove_chirp_mean {
                let mean = x.iter().sum::<Complex64>() / n as f64;
                x.iter_mut().for_each(|v| *v -= mean);
            }
            for (v, w) in x.iter_mut().zip(&rw) {
                *v *= w;
            }
            let spec = dft(&x, n_fft, how);
            range[(c * n_rx + rx) * n_range..(c * n_rx + rx + 1) * n_range]
                .copy_from_slice(&spec[..n_range]);
        }
    }
    // Doppler FFT per range bin and virtual channel: dop[r][v][d]
    let va = radar.virtual_array();
    let nv = n_tx * n_rx;
    let mut dop = vec![Complex64::new(0.0, 0.0); n_range * nv * l];
    let mut rd = vec![0.0; n_range * l];
    for r in 0..n_range {
        for (v, e) in va.iter().enumerate() {
            let mut x: Vec<Complex64> = (0..l)
                .map(|lp| range[((lp * n_tx + e.tx_slot) * n_rx + e.rx) * n_range + r])
                .collect();
            if cfg.range.static_clutter_removal {
                let mean = x.iter().sum::<Complex64>() / l as f64;
                x.iter_mut().for_each(|v| *v -= mean);
            }
            for (v, w) in x.iter_mut().zip(&dw) {
                *v *= w;
            }
            let spec = dft(&x, l, how);
            for d in 0..l {
                rd[r * l + d] += spec[d].norm_sqr();
                let comp = if cfg.tdm.compensate {
                    let ph = -std::f64::consts::TAU * signed(d, l) * e.tx_slot as f64
                        / (l * n_tx) as f64;
                    Complex64::new(ph.cos(), ph.sin())
                } else {
                    Complex64::new(1.0, 0.0)
                };
                dop[(r * nv + v) * l + d] = spec[d] * comp;
            }
        }
    }
    // Angle
    let row = AzimuthRow::from_radar(radar).expect("the radar has an azimuth row");
    let m = row.len();
    let lambda = row.wavelength_m;
    let na = axis.len();
    let mut ra = vec![0.0; n_range * na];
    let a = &cfg.angle;
    let steer = |y: &[f64], s: f64| -> Vec<Complex64> {
        y.iter()
            .map(|&yi| Complex64::from_polar(1.0, -std::f64::consts::TAU * yi * s / lambda))
            .collect()
    };
    let quad = |mat: &Mat, v: &[Complex64]| -> f64 {
        let mut q = Complex64::new(0.0, 0.0);
        for i in 0..v.len() {
            for j in 0..v.len() {
                q += v[i].conj() * mat[i][j] * v[j];
            }
        }
        q.re
    };
    for r in 0..n_range {
        let snap = |d: usize| -> Vec<Complex64> {
            row.channels
                .iter()
                .map(|&ch| dop[(r * nv + ch) * l + d])
                .collect()
        };
        match a.method {
            AngleMethod::Fft => {
                let d_pitch = row.pitch.expect("uniform row");
                let q_size = a.fft_size as f64;
                let aw: Vec<f64> = a
                    .fft_window
                    .coefficients(m)
                    .iter()
                    .map(|&v| v as f64)
                    .collect();
                for j in 0..na {
                    let s = axis.sine(j);
                    let q = (-s * q_size * d_pitch / lambda).round();
                    let mut p = 0.0;
                    for d in 0..l {
                        let x = snap(d);
                        let mut acc = Complex64::new(0.0, 0.0);
                        for i in 0..m {
                            let pos = (row.y[i] / d_pitch).round();
                            let ph = -std::f64::consts::TAU * q * pos / q_size;
                            acc += x[i] * aw[i] * Complex64::new(ph.cos(), ph.sin());
                        }
                        p += acc.norm_sqr();
                    }
                    ra[r * na + j] = p / (m * m * l) as f64;
                }
            }
            AngleMethod::Capon | AngleMethod::Bartlett => {
                let mut cov: Mat = vec![vec![Complex64::new(0.0, 0.0); m]; m];
                for d in 0..l {
                    let x = snap(d);
                    for i in 0..m {
                        for j in 0..m {
                            cov[i][j] += x[i] * x[j].conj() / l as f64;
                        }
                    }
                }
                if a.forward_backward {
                    // (R + J R* J) / 2
                    let mut fb = cov.clone();
                    for i in 0..m {
                        for j in 0..m {
                            fb[i][j] = 0.5 * (cov[i][j] + cov[m - 1 - i][m - 1 - j].conj());
                        }
                    }
                    cov = fb;
                }
                let k = a.smoothing_subarrays;
                let ms = m + 1 - k;
                let mut sm: Mat = vec![vec![Complex64::new(0.0, 0.0); ms]; ms];
                for off in 0..k {
                    for i in 0..ms {
                        for j in 0..ms {
                            sm[i][j] += cov[i + off][j + off] / k as f64;
                        }
                    }
                }
                let capon = a.method == AngleMethod::Capon;
                if capon {
                    let tr: f64 = (0..ms).map(|i| sm[i][i].re).sum();
                    for (i, row) in sm.iter_mut().enumerate() {
                        row[i] += a.diagonal_loading * tr / ms as f64;
                    }
                }
                let inv = if capon {
                    gauss_jordan_inverse(&sm)
                } else {
                    None
                };
                for j in 0..na {
                    let v = steer(&row.y[..ms], axis.sine(j));
                    ra[r * na + j] = match (&inv, capon) {
                        (Some(inv), true) => 1.0 / quad(inv, &v),
                        _ => quad(&sm, &v) / (ms * ms) as f64,
                    };
                }
            }
        }
    }
    let rd_detections = cfar_plain(&rd, n_range, l, &cfg.keypoints.cfar);
    let ra_detections = cfar_plain(&ra, n_range, na, &cfg.peaks.cfar);
    let mut ra_peaks = Vec::new();
    for r in 0..n_range {
        for j in 0..na {
            if !ra_detections[r * na + j] {
                continue;
            }
            let v = ra[r * na + j];
            let mut is_max = true;
            for dr in -1isize..=1 {
                for dj in -1isize..=1 {
                    let (rr, jj) = (r as isize + dr, j as isize + dj);
                    if (dr, dj) == (0, 0)
                        || rr < 0
                        || jj < 0
                        || rr >= n_range as isize
                        || jj >= na as isize
                    {
                        continue;
                    }
                    if ra[rr as usize * na + jj as usize] > v {
                        is_max = false;
                    }
                }
            }
            if is_max {
                ra_peaks.push((r, j));
            }
        }
    }
    ReferenceOutput {
        n_range,
        n_azimuth: na,
        range_doppler: rd,
        range_azimuth: ra,
        rd_detections,
        ra_detections,
        ra_peaks,
    }
}
