//! Angle estimation over the azimuth row of the virtual array: the azimuth grid, the FFT
//! beamformer, Bartlett and Capon (MVDR) spectra from a spatial covariance, forward-backward
//! averaging, spatial smoothing, and elevation from the elevation elements.
//!
//! Steering vector (simulator convention): element `i` at `y_i` (left of the reference)
//! sees a plane wave from azimuth θ as `a_i(θ) = exp(−j 2π y_i sin θ / λ)`.
//!
//! Capon and Bartlett need the quadratic form `a^H M a` for one Hermitian `M` (`R^-1` or
//! `R`) at every grid angle. Grouping the terms by the baseline `β = y_i − y_j` (the
//! difference co-array) turns it into `c_0 + 2 Re Σ_{β>0} c_β exp(j 2π β sin θ / λ)` with
//! `c_β = Σ_{y_i−y_j=β} M_ij`: `M − 1` terms per angle for a uniform row instead of `M²`,
//! for any geometry.

use std::sync::Arc;

use egoradar_types::config::RadarConfig;
use egoradar_types::msg::{AZIMUTH_GRID_UNIFORM_ANGLE, AZIMUTH_GRID_UNIFORM_SINE};
use num_complex::{Complex32, Complex64};
use rustfft::{Fft, FftPlanner};

use crate::config::{AzimuthGridConfig, GridKind};
use crate::window::Window;
use crate::DspError;

/// Baselines closer than this (relative to λ) are the same co-array lag.
const BASELINE_TOLERANCE: f64 = 1e-6;

/// The azimuth axis of a range-azimuth map: uniform in angle or in sine.
#[derive(Debug, Clone, PartialEq)]
pub struct AzimuthAxis {
    kind: GridKind,
    /// First value (rad for `Angle`, sine for `Sine`) and step.
    first: f64,
    step: f64,
    len: usize,
}

impl AzimuthAxis {
    pub fn new(kind: GridKind, first: f64, step: f64, len: usize) -> Self {
        Self {
            kind,
            first,
            step,
            len,
        }
    }

    pub fn from_config(cfg: &AzimuthGridConfig) -> Result<Self, DspError> {
        if cfg.bins < 2 {
            return Err(DspError::config("angle.grid.bins", "need at least 2 bins"));
        }
        if !(cfg.min_deg.is_finite()
            && cfg.max_deg.is_finite()
            && cfg.min_deg >= -90.0
            && cfg.max_deg <= 90.0
            && cfg.min_deg < cfg.max_deg)
        {
            return Err(DspError::config(
                "angle.grid",
                format!(
                    "need -90 <= min_deg < max_deg <= 90, got {}..{}",
                    cfg.min_deg, cfg.max_deg
                ),
            ));
        }
        let (lo, hi) = (cfg.min_deg.to_radians(), cfg.max_deg.to_radians());
        let (first, last) = match cfg.kind {
            GridKind::Angle => (lo, hi),
            GridKind::Sine => (lo.sin(), hi.sin()),
        };
        Ok(Self::new(
            cfg.kind,
            first,
            (last - first) / (cfg.bins - 1) as f64,
            cfg.bins,
        ))
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn kind(&self) -> GridKind {
        self.kind
    }
    /// `AZIMUTH_GRID_*` code, first value and step, for `RangeAzimuthHeader`.
    pub fn header(&self) -> (u32, f32, f32) {
        let code = match self.kind {
            GridKind::Angle => AZIMUTH_GRID_UNIFORM_ANGLE,
            GridKind::Sine => AZIMUTH_GRID_UNIFORM_SINE,
        };
        (code, self.first as f32, self.step as f32)
    }
    /// Azimuth (rad) at a fractional bin: linear in the grid's own variable.
    pub fn angle_at(&self, bin: f64) -> f64 {
        let v = self.first + bin * self.step;
        match self.kind {
            GridKind::Angle => v,
            GridKind::Sine => v.clamp(-1.0, 1.0).asin(),
        }
    }
    /// sin(azimuth) at bin `i`.
    pub fn sine(&self, i: usize) -> f64 {
        match self.kind {
            GridKind::Angle => (self.first + i as f64 * self.step).sin(),
            GridKind::Sine => (self.first + i as f64 * self.step).clamp(-1.0, 1.0),
        }
    }
    /// The fractional bin of an azimuth (rad), for tests and plots.
    pub fn bin_of(&self, azimuth_rad: f64) -> f64 {
        let v = match self.kind {
            GridKind::Angle => azimuth_rad,
            GridKind::Sine => azimuth_rad.sin(),
        };
        (v - self.first) / self.step
    }
}

/// The azimuth row of the virtual array, sorted by `y`.
#[derive(Debug, Clone)]
pub struct AzimuthRow {
    /// Virtual channels (cube order) of the row, by increasing `y`.
    pub channels: Vec<usize>,
    /// Their `y` relative to the first, m.
    pub y: Vec<f64>,
    /// Pitch of a uniform row (`y_i = i · pitch`), if it is one.
    pub pitch: Option<f64>,
    pub wavelength_m: f64,
}

impl AzimuthRow {
    pub fn from_radar(radar: &RadarConfig) -> Result<Self, DspError> {
        let va = radar.virtual_array();
        let mut channels = radar.azimuth_elements();
        if channels.is_empty() {
            return Err(DspError::config(
                "rx",
                "the virtual array has no azimuth row",
            ));
        }
        channels.sort_by(|&a, &b| va[a].position.y_m.total_cmp(&va[b].position.y_m));
        let y0 = va[channels[0]].position.y_m;
        let y: Vec<f64> = channels.iter().map(|&c| va[c].position.y_m - y0).collect();
        let pitch = if y.len() >= 2 {
            let d = y[1];
            let uniform = d > 0.0
                && y.iter()
                    .enumerate()
                    .all(|(i, &yi)| (yi - i as f64 * d).abs() < 1e-3 * d);
            uniform.then_some(d)
        } else {
            None
        };
        Ok(Self {
            channels,
            y,
            pitch,
            wavelength_m: radar.wavelength_m(),
        })
    }

    pub fn len(&self) -> usize {
        self.channels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }
    /// The Rayleigh resolution of the whole row in sine, `λ / (M d)`, if uniform.
    pub fn rayleigh_sine(&self) -> Option<f64> {
        self.pitch
            .map(|d| self.wavelength_m / (self.len() as f64 * d))
    }
}

/// Steering vectors of a set of element positions over a grid, `[angle][element]`, for
/// single-snapshot scans (keypoints, detections).
#[derive(Debug, Clone)]
pub struct SteeringTable {
    m: usize,
    values: Vec<Complex32>,
}

impl SteeringTable {
    pub fn new(y: &[f64], wavelength_m: f64, axis: &AzimuthAxis) -> Self {
        let mut values = Vec::with_capacity(axis.len() * y.len());
        for a in 0..axis.len() {
            let s = axis.sine(a);
            for &yi in y {
                let phase = -std::f64::consts::TAU * yi * s / wavelength_m;
                values.push(Complex32::new(phase.cos() as f32, phase.sin() as f32));
            }
        }
        Self { m: y.len(), values }
    }

    pub fn vector(&self, angle: usize) -> &[Complex32] {
        &self.values[angle * self.m..(angle + 1) * self.m]
    }

    /// `|a^H x|² / M²` at every grid angle.
    pub fn scan(&self, x: &[Complex32], out: &mut [f32]) {
        let norm = 1.0 / (self.m * self.m) as f32;
        for (o, a) in out.iter_mut().zip(self.values.chunks_exact(self.m)) {
            let s: Complex32 = a.iter().zip(x).map(|(a, x)| a.conj() * x).sum();
            *o = s.norm_sqr() * norm;
        }
    }
}

/// Quadratic forms `a(θ)^H M a(θ)` over a grid through the difference co-array.
#[derive(Debug, Clone)]
pub struct CoarraySpectrum {
    m: usize,
    /// Positive baselines, and for each a list of (i, j) with `y_i − y_j = β`.
    pairs: Vec<(u16, u16, u16)>,
    n_baselines: usize,
    /// `[angle][baseline]`: `exp(j 2π β sin θ / λ)`.
    table: Vec<Complex64>,
    n_angles: usize,
}

impl CoarraySpectrum {
    pub fn new(y: &[f64], wavelength_m: f64, axis: &AzimuthAxis) -> Self {
        let m = y.len();
        let tol = BASELINE_TOLERANCE * wavelength_m;
        let mut baselines: Vec<f64> = Vec::new();
        let mut pairs = Vec::new();
        for i in 0..m {
            for j in 0..m {
                let beta = y[i] - y[j];
                if beta <= tol {
                    continue;
                }
                let b = match baselines.iter().position(|&v| (v - beta).abs() < tol) {
                    Some(b) => b,
                    None => {
                        baselines.push(beta);
                        baselines.len() - 1
                    }
                };
                pairs.push((i as u16, j as u16, b as u16));
            }
        }
        let mut table = Vec::with_capacity(axis.len() * baselines.len());
        for a in 0..axis.len() {
            let s = axis.sine(a);
            for &beta in &baselines {
                let phase = std::f64::consts::TAU * beta * s / wavelength_m;
                table.push(Complex64::new(phase.cos(), phase.sin()));
            }
        }
        Self {
            m,
            pairs,
            n_baselines: baselines.len(),
            table,
            n_angles: axis.len(),
        }
    }

    pub fn elements(&self) -> usize {
        self.m
    }
    pub fn baselines(&self) -> usize {
        self.n_baselines
    }

    /// `out[θ] = a^H M a` for a Hermitian `M` (row-major `m × m`); `lags` is scratch of
    /// `baselines()` values.
    pub fn quadratic_forms(&self, mat: &[Complex64], lags: &mut [Complex64], out: &mut [f64]) {
        let m = self.m;
        let c0: f64 = (0..m).map(|i| mat[i * m + i].re).sum();
        lags.iter_mut().for_each(|l| *l = Complex64::new(0.0, 0.0));
        for &(i, j, b) in &self.pairs {
            lags[b as usize] += mat[i as usize * m + j as usize];
        }
        for (o, e) in out
            .iter_mut()
            .zip(self.table.chunks_exact(self.n_baselines.max(1)))
            .take(self.n_angles)
        {
            let mut acc = 0.0;
            for (l, e) in lags.iter().zip(e) {
                acc += l.re * e.re - l.im * e.im;
            }
            *o = c0 + 2.0 * acc;
        }
    }
}

/// Spatial covariance preparation: forward-backward averaging, spatial smoothing and
/// diagonal loading of a full-row covariance `r` (`m × m`) into `out` (`ms × ms`,
/// `ms = m − subarrays + 1`). Returns the loaded trace; 0 means no signal at all.
pub fn prepare_covariance(
    r: &[Complex64],
    m: usize,
    forward_backward: bool,
    subarrays: usize,
    loading: f64,
    out: &mut [Complex64],
) -> f64 {
    let ms = m + 1 - subarrays;
    let at = |i: usize, j: usize| -> Complex64 {
        if forward_backward {
            // J R* J: the row read backwards, conjugated.
            0.5 * (r[i * m + j] + r[(m - 1 - i) * m + (m - 1 - j)].conj())
        } else {
            r[i * m + j]
        }
    };
    let inv_k = 1.0 / subarrays as f64;
    for i in 0..ms {
        for j in 0..ms {
            let mut s = Complex64::new(0.0, 0.0);
            for k in 0..subarrays {
                s += at(i + k, j + k);
            }
            out[i * ms + j] = s * inv_k;
        }
    }
    let trace: f64 = (0..ms).map(|i| out[i * ms + i].re).sum();
    let delta = loading * trace / ms as f64;
    for i in 0..ms {
        out[i * ms + i].re += delta;
    }
    trace + delta * ms as f64
}

/// In-place inverse of a Hermitian positive-definite `n × n` matrix by Cholesky
/// (`A = L L^H`, `A^-1 = L^-H L^-1`); `l` is scratch of `n²`. False (and `a` untouched
/// garbage) when `a` is not positive definite.
pub fn hermitian_inverse(a: &mut [Complex64], n: usize, l: &mut [Complex64]) -> bool {
    let zero = Complex64::new(0.0, 0.0);
    l.iter_mut().for_each(|v| *v = zero);
    for j in 0..n {
        let mut d = a[j * n + j].re;
        for k in 0..j {
            d -= l[j * n + k].norm_sqr();
        }
        if d.is_nan() || d <= 0.0 || d.is_infinite() {
            return false;
        }
        let d = d.sqrt();
        l[j * n + j] = Complex64::new(d, 0.0);
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k].conj();
            }
            l[i * n + j] = s / d;
        }
    }
    // Invert L in place, column by column: row i of column j needs L[i][j..i] (not yet
    // overwritten) and L^-1[j..i][j] (just computed).
    for j in 0..n {
        l[j * n + j] = Complex64::new(1.0 / l[j * n + j].re, 0.0);
        for i in j + 1..n {
            let mut s = zero;
            for k in j..i {
                s -= l[i * n + k] * l[k * n + j];
            }
            l[i * n + j] = s * l[i * n + i].re.recip();
        }
    }
    for i in 0..n {
        for j in 0..=i {
            let mut s = zero;
            for k in i..n {
                s += l[k * n + i].conj() * l[k * n + j];
            }
            a[i * n + j] = s;
            a[j * n + i] = s.conj();
        }
    }
    true
}

/// Zero-padded FFT beamformer over a uniform row (gaps of a sparse row are zeros).
#[derive(Clone)]
pub struct FftBeamformer {
    q: usize,
    fft: Arc<dyn Fft<f32>>,
    /// FFT input index of each row element.
    position: Vec<usize>,
    window: Vec<f32>,
    /// FFT output index of each output azimuth bin (increasing sine).
    visible: Vec<usize>,
    axis: AzimuthAxis,
    m: usize,
}

impl std::fmt::Debug for FftBeamformer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FftBeamformer")
            .field("q", &self.q)
            .field("position", &self.position)
            .field("visible", &self.visible.len())
            .finish()
    }
}

impl FftBeamformer {
    /// A Q-point FFT over the row; a target at sin θ = s peaks at the signed bin
    /// `q = −Q d s / λ` (left of boresight at negative bins). The output axis runs by
    /// increasing sine over the visible bins `|s| ≤ 1`.
    pub fn new(
        row: &AzimuthRow,
        q: usize,
        window: Window,
        planner: &mut FftPlanner<f32>,
    ) -> Result<Self, DspError> {
        let d = row.pitch.ok_or_else(|| {
            DspError::config(
                "angle.method",
                "the FFT beamformer needs a uniform azimuth row; use capon or bartlett",
            )
        })?;
        let position: Vec<usize> = row.y.iter().map(|&y| (y / d).round() as usize).collect();
        let span = position.last().copied().unwrap_or(0) + 1;
        if q < span {
            return Err(DspError::config(
                "angle.fft_size",
                format!("{q} is shorter than the row of {span} positions"),
            ));
        }
        let step = row.wavelength_m / (q as f64 * d);
        // signed q from Q/2 - 1 down to -Q/2: sine from -(Q/2 - 1) step up to (Q/2) step
        let half = (q / 2) as isize;
        let mut visible = Vec::new();
        let mut first = None;
        for j in 0..q as isize {
            let qs = half - 1 - j + (q % 2) as isize;
            let s = -(qs as f64) * step;
            if s.abs() <= 1.0 + 1e-12 {
                first.get_or_insert(s);
                visible.push(qs.rem_euclid(q as isize) as usize);
            }
        }
        let first = first.ok_or_else(|| DspError::config("angle.fft_size", "no visible bin"))?;
        let axis = AzimuthAxis::new(GridKind::Sine, first, step, visible.len());
        Ok(Self {
            q,
            fft: planner.plan_fft_forward(q),
            position,
            window: window.coefficients(row.len()),
            visible,
            axis,
            m: row.len(),
        })
    }

    pub fn axis(&self) -> &AzimuthAxis {
        &self.axis
    }
    pub fn size(&self) -> usize {
        self.q
    }
    pub fn scratch_len(&self) -> usize {
        self.fft.get_inplace_scratch_len()
    }

    /// Load one snapshot (row order) into a Q-sized FFT input.
    #[inline]
    pub fn load(&self, snapshot: impl Iterator<Item = Complex32>, buf: &mut [Complex32]) {
        buf.iter_mut().for_each(|b| *b = Complex32::new(0.0, 0.0));
        for ((x, &p), &w) in snapshot.zip(&self.position).zip(&self.window) {
            buf[p] = x * w;
        }
    }

    /// FFT every Q-sized snapshot in `bufs` and add `|X|² / M²` to `power` (output order).
    pub fn accumulate(&self, bufs: &mut [Complex32], scratch: &mut [Complex32], power: &mut [f32]) {
        self.fft.process_with_scratch(bufs, scratch);
        let norm = 1.0 / (self.m * self.m) as f32;
        for snap in bufs.chunks_exact(self.q) {
            for (p, &k) in power.iter_mut().zip(&self.visible) {
                *p += snap[k].norm_sqr() * norm;
            }
        }
    }
}

/// Elevation from pairs of virtual elements at the same `y` and different `z`.
#[derive(Debug, Clone, Default)]
pub struct ElevationPairs {
    /// (upper channel, lower twin, Δz).
    pairs: Vec<(usize, usize, f64)>,
    wavelength_m: f64,
}

impl ElevationPairs {
    pub fn from_radar(radar: &RadarConfig) -> Self {
        let va = radar.virtual_array();
        let az = radar.azimuth_elements();
        let mut pairs = Vec::new();
        for (e, el) in va.iter().enumerate() {
            if az.contains(&e) {
                continue;
            }
            if let Some(&twin) = az.iter().find(|&&a| {
                (va[a].position.y_m - el.position.y_m).abs() < 1e-9
                    && (va[a].position.z_m - el.position.z_m).abs() > 1e-9
            }) {
                pairs.push((e, twin, el.position.z_m - va[twin].position.z_m));
            }
        }
        Self {
            pairs,
            wavelength_m: radar.wavelength_m(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Elevation (rad) of the dominant return in a TDM-compensated snapshot of all
    /// virtual channels: element `z` above its twin lags by `2π Δz sin φ / λ`.
    pub fn estimate(&self, channels: &[Complex32]) -> Option<f64> {
        if self.pairs.is_empty() {
            return None;
        }
        let (mut num, mut den) = (0.0, 0.0);
        for &(up, low, dz) in &self.pairs {
            let p = channels[up] * channels[low].conj();
            let w = p.norm() as f64;
            let s = -(p.arg() as f64) * self.wavelength_m / (std::f64::consts::TAU * dz);
            num += w * s;
            den += w;
        }
        (den > 0.0).then(|| (num / den).clamp(-1.0, 1.0).asin())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    #[test]
    fn cholesky_inverse_inverts() {
        let n = 3;
        let a = vec![
            c(4.0, 0.0),
            c(1.0, 1.0),
            c(0.5, -0.2),
            c(1.0, -1.0),
            c(3.0, 0.0),
            c(0.0, 0.3),
            c(0.5, 0.2),
            c(0.0, -0.3),
            c(2.0, 0.0),
        ];
        let mut inv = a.clone();
        let mut l = vec![c(0.0, 0.0); n * n];
        assert!(hermitian_inverse(&mut inv, n, &mut l));
        for i in 0..n {
            for j in 0..n {
                let s: Complex64 = (0..n).map(|k| a[i * n + k] * inv[k * n + j]).sum();
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((s - c(e, 0.0)).norm() < 1e-12, "{i},{j}: {s}");
            }
        }
        let mut bad = vec![c(1.0, 0.0), c(2.0, 0.0), c(2.0, 0.0), c(1.0, 0.0)];
        assert!(!hermitian_inverse(&mut bad, 2, &mut l));
    }

    #[test]
    fn coarray_forms_equal_the_explicit_quadratic_form() {
        let y = [0.0, 0.002, 0.004, 0.0075, 0.008];
        let lambda = 0.0039;
        let axis = AzimuthAxis::new(GridKind::Angle, -1.2, 0.1, 25);
        let spec = CoarraySpectrum::new(&y, lambda, &axis);
        let m = y.len();
        // a Hermitian matrix
        let mut mat = vec![c(0.0, 0.0); m * m];
        for i in 0..m {
            for j in 0..=i {
                let v = c(
                    (i + 2 * j) as f64 * 0.3,
                    if i == j {
                        0.0
                    } else {
                        (i as f64 - j as f64) * 0.7
                    },
                );
                mat[i * m + j] = v;
                mat[j * m + i] = v.conj();
            }
        }
        let mut lags = vec![c(0.0, 0.0); spec.baselines()];
        let mut out = vec![0.0; axis.len()];
        spec.quadratic_forms(&mat, &mut lags, &mut out);
        for (a, &o) in out.iter().enumerate() {
            let s = axis.sine(a);
            let steer: Vec<Complex64> = y
                .iter()
                .map(|&yi| Complex64::from_polar(1.0, -std::f64::consts::TAU * yi * s / lambda))
                .collect();
            let mut q = c(0.0, 0.0);
            for i in 0..m {
                for j in 0..m {
                    q += steer[i].conj() * mat[i * m + j] * steer[j];
                }
            }
            assert!(
                (q.re - o).abs() < 1e-9 * q.norm().max(1.0),
                "{a}: {} vs {o}",
                q.re
            );
        }
    }
}
