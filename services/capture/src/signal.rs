//! The TDM-MIMO FMCW signal model: raw ADC samples of one frame from a scene and a moving
//! platform.
//!
//! # Geometry
//!
//! `base_link` follows REP 103 (x forward, y left, z up). The radar sits at
//! `(mount.x_m, mount.y_m, mount.height_m)` of `base_link`, rotated by `mount.yaw_rad`; the
//! platform's `base_link` runs on the floor plane `z = 0` of the world (`odom`), so the array
//! centre is `mount.height_m` above the floor. The array faces +x of the radar frame;
//! antenna `e` sits at `(0, e.y_m, e.z_m)` of the radar frame. Azimuth `θ` is measured from
//! boresight, positive to the LEFT (+y); elevation `φ` positive up. The unit vector towards a
//! point at (θ, φ) is `u = (cos θ cos φ, sin θ cos φ, sin φ)`.
//!
//! # Signal
//!
//! Chirp `c = loop * n_tx + slot` of frame `k` starts at `t_c = k / frame_rate + c *
//! chirp_period_s` and is transmitted by `TX = tdm_order()[slot]`; ADC sample `n` is taken at
//! `t_c + n / fs`, when the transmitted frequency is `f0 + S n / fs` (`f0 =
//! start_frequency_hz`, `S = slope_hz_per_s()`). The mixer output is `tx · conj(rx)`, so a
//! path of delay `τ` beats at the POSITIVE frequency `S τ`:
//!
//! ```text
//! x[c, rx, n] = Σ_paths A · exp(j 2π (f0 τ − S τ²/2 + (S τ + f0 dτ/dt) n / fs))
//! τ = (L(t_c) − u_dep · e_tx − u_arr · e_rx) / c0
//! ```
//!
//! `L(t_c)` is the exact path length from the array centre at the chirp's start pose (the
//! platform pose is evaluated at every chirp), `u_dep` / `u_arr` the unit vectors of the first
//! and last legs in the radar frame, `e_tx`, `e_rx` the element positions (far-field
//! projection). `dτ/dt` comes from the path length at the end of the ADC window, so the
//! Doppler phase progression over chirps, the phase advance between TDM slots and the small
//! Doppler shift of the beat frequency all come out of the geometry. A path's amplitude is
//! the radar equation `P_r = P_t G_t G_r λ² σ Γ^(2m) / ((4π)³ R_dep² R_arr²)` (bistatic
//! form for ghosts, `m` bounces), as a complex envelope with `|A|² = P_r · 50 Ω`, times the
//! receiver voltage gain, in ADC counts (full scale `adc_full_scale_v` ↦ `2^(adc_bits−1)`).
//! Thermal noise is complex white Gaussian with `E|n|² = k T fs NF · 50 Ω` at the receiver
//! input, through the same gain; samples are rounded and clipped to `adc_bits`. A Real ADC
//! delivers `√2 · Re(x)` (the real IF tone carries the full `P_r`) plus real noise of
//! `k T (fs/2) NF` (the real IF band is fs/2 wide), with `im = 0`.
//!
//! # What the DSP must expect (forward FFTs `X[m] = Σ x[i] exp(−j 2π m i / M)`)
//!
//! For a static point at range `R` (from the array centre), range rate `v_r` (approaching
//! is negative), azimuth `θ`, elevation `φ`:
//!
//! * Range FFT over the `N` samples of one chirp: peak at bin
//!   `k_R = N/fs · (2 R S / c0 + 2 v_r f0 / c0) ≈ R / range_bin_m()` (positive bins; the
//!   Doppler term is a few hundredths of a bin). See [`expected_range_bin`].
//! * Doppler FFT over the `L = chirp_loops` chirps of one TX slot: peak at the SIGNED bin
//!   `m_D = v_r / velocity_resolution_mps() = 2 v_r L T_loop / λ` (λ = `wavelength_m()`);
//!   approaching targets land at negative bins, i.e. at `L + m_D` of an unshifted FFT. See
//!   [`expected_doppler_bin`].
//! * TDM: the element of slot `s` lags slot 0 of the same loop by the motion phase
//!   `2π · 2 v_r s T_c / λ = 2π m_D s / (L n_tx)`; multiply slot `s` by
//!   `exp(−j 2π m_D s / (L n_tx))` before angle processing. See [`tdm_phase_per_slot`].
//! * Angle: virtual element `i` (cube channel order, `virtual_array()`) carries
//!   `exp(−j 2π (y_i sin θ cos φ + z_i sin φ) / λ)`, `y_i, z_i` its `position`. Beamformers
//!   (Bartlett, Capon) must use this steering vector. For a uniform azimuth row of pitch `d`
//!   ordered by increasing y (both presets: `azimuth_elements()` in order), a plain FFT of
//!   size `Q` over the row peaks at the signed bin `q = −Q d sin θ cos φ / λ`: a target on the
//!   LEFT (θ > 0) lands at NEGATIVE spatial frequency (TI's demos, whose x points right,
//!   read positive spatial frequency as positive x; check the RX order of a real capture
//!   before relying on that). Invert with `sin θ = −q λ / (Q d)` (with `cos φ ≈ 1`). See
//!   [`expected_azimuth_frequency`].
//! * Ranges and angles are those of the radar, not of `base_link`: the mount's lever arm
//!   (`mount.x_m` = 5 cm on the IWR1443 preset) is the DSP's / matcher's to apply.
//!
//! # Antenna gain, culling, speed, determinism
//!
//! Every TX and RX element has the power pattern `G0 cos^qa(az) cos^qe(el)` (zero behind the
//! array), `q` chosen so the pattern is -3 dB at half of `element_beamwidth_*_deg`; the TX
//! gain is taken towards the departure direction, the RX gain from the arrival direction,
//! evaluated at the first and last chirp of the frame and interpolated linearly between
//! (they change by hundredths of a dB within a frame), while the spreading loss and all
//! phases are exact per chirp. Paths are dropped when their length beats above the IF band,
//! when they arrive from behind the array or are blocked by an opaque wall, and when even a
//! matched filter over the whole cube would see them below -10 dB SNR. Along the samples a
//! path costs one complex multiply (f32, three vectors of eight paths side by side,
//! magnitude renormalised every 64 samples); [`Simulator::render_frame_reference`]
//! evaluates the same sum with f64 sin/cos per sample and agrees to a count. Chirps are
//! rendered in parallel; noise comes from ChaCha8 keyed by (seed, frame) with one stream
//! per chirp, and all sums run in a fixed order, so the bytes depend only on the seed and
//! the frame, not on the order, the thread count or the SIMD width.
//!
//! [`Simulator::render_frame_reference`]: crate::Simulator::render_frame_reference
//!
//! Not modelled: the echo's first `τ` of each chirp (the ADC window is assumed to start
//! after it), the quadratic `S · dτ/dt · t²` phase (below 0.01 cycles), near-field
//! curvature across the array, antenna coupling, phase noise, IF filter roll-off (paths
//! beating above the IF band are dropped, as an ideal anti-alias filter would).

use egoradar_types::config::{AdcFormat, RadarConfig, SPEED_OF_LIGHT};
use egoradar_types::frames::Se2;
use egoradar_types::msg::ComplexI16;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::phasor::CisTable;
use crate::scene::{PathSpec, Scene};
use crate::trajectory::Trajectory;
use crate::SimError;

/// Load impedance of the receiver chain, Ohm.
pub const LOAD_OHM: f64 = 50.0;

/// Paths are not rendered when even a matched filter over the whole cube would see them
/// below this SNR (power ratio): -10 dB.
const CULL_CUBE_SNR: f64 = 0.1;

/// Paths rendered side by side by the per-sample phasor recurrence (three vectors of `W`).
const LANES: usize = 3 * W;
/// Samples between renormalisations of the f32 recurrence.
const RENORM_EVERY: usize = 64;

/// Expected (fractional) range-FFT bin of a point at `range_m` with range rate `v_r_mps`.
pub fn expected_range_bin(radar: &RadarConfig, range_m: f64, v_r_mps: f64) -> f64 {
    let beat = 2.0 * range_m * radar.slope_hz_per_s() / SPEED_OF_LIGHT
        + 2.0 * v_r_mps * radar.start_frequency_hz / SPEED_OF_LIGHT;
    beat * radar.adc_samples as f64 / radar.adc_sample_rate_hz
}

/// Expected signed Doppler bin (over the loops of one TX slot) of range rate `v_r_mps`.
pub fn expected_doppler_bin(radar: &RadarConfig, v_r_mps: f64) -> f64 {
    v_r_mps / radar.velocity_resolution_mps()
}

/// Motion phase advance (rad) of TDM slot `s + 1` over slot `s` of the same loop.
pub fn tdm_phase_per_slot(radar: &RadarConfig, v_r_mps: f64) -> f64 {
    std::f64::consts::TAU * 2.0 * v_r_mps * radar.chirp_period_s / radar.wavelength_m()
}

/// Pitch (m) of the azimuth row, if it is uniform and ordered by increasing y.
pub fn azimuth_pitch_m(radar: &RadarConfig) -> Option<f64> {
    let va = radar.virtual_array();
    let row: Vec<f64> = radar
        .azimuth_elements()
        .iter()
        .map(|&i| va[i].position.y_m)
        .collect();
    if row.len() < 2 {
        return None;
    }
    let d = row[1] - row[0];
    let uniform = row
        .windows(2)
        .all(|w| ((w[1] - w[0]) - d).abs() < 1e-3 * d.abs());
    (d > 0.0 && uniform).then_some(d)
}

/// Expected spatial frequency (cycles per element, signed) of a point at azimuth
/// `azimuth_rad` and elevation `elevation_rad` over the azimuth row; the plain FFT of size Q
/// peaks at bin `Q` times this. None when the row is not uniform.
pub fn expected_azimuth_frequency(
    radar: &RadarConfig,
    azimuth_rad: f64,
    elevation_rad: f64,
) -> Option<f64> {
    let d = azimuth_pitch_m(radar)?;
    Some(-d * azimuth_rad.sin() * elevation_rad.cos() / radar.wavelength_m())
}

/// Statistics of one rendered frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Complex samples with a rail at ADC full scale.
    pub saturated_samples: u32,
    /// Propagation paths rendered (after culling).
    pub paths: u32,
}

/// Rendering switches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    pub ghosts: bool,
    pub noise: bool,
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            ghosts: true,
            noise: true,
            seed: 0,
        }
    }
}

/// A path of the current frame, with what does not change from chirp to chirp.
#[derive(Debug, Clone, Copy)]
struct FramePath {
    departure: [f64; 3],
    arrival: [f64; 3],
    /// Counts at 1 m · 1 m of spreading and unit pattern gain (signed by the reflections).
    amplitude: f64,
    /// sqrt(pattern_tx · pattern_rx) at the first and the last chirp of the frame.
    gain_first: f64,
    gain_last: f64,
}

/// Per-chirp geometry of one path.
#[derive(Debug, Clone, Copy, Default)]
struct ChirpPath {
    /// Path length at chirp start minus the TX element projection, m.
    length_tx: f64,
    /// Path length change over the ADC window, m.
    d_length: f64,
    /// Arrival direction in the radar frame (y, z), for the RX element projection.
    arr_y: f64,
    arr_z: f64,
    amplitude: f64,
}

/// The radar reduced to the constants of the signal model.
#[derive(Debug, Clone)]
pub(crate) struct SignalModel {
    f0: f64,
    slope: f64,
    fs: f64,
    n_samples: usize,
    chirp_period: f64,
    frame_period: f64,
    n_tx: usize,
    n_rx: usize,
    chirps: usize,
    tdm: Vec<usize>,
    tx: Vec<[f64; 2]>,
    rx: Vec<[f64; 2]>,
    mount: Se2,
    height: f64,
    q_az: f64,
    q_el: f64,
    /// Counts of a unit-σ path at 1 m · 1 m on boresight.
    k_counts: f64,
    /// Noise standard deviation per rail, counts.
    noise_rail: f64,
    real: bool,
    adc_min: f32,
    adc_max: f32,
    max_path_length: f64,
    cull_counts: f64,
    /// Constant step between consecutive RX elements, if the RX row is uniform.
    rx_step: Option<[f64; 2]>,
    /// Beat phase per sample per metre of path, S / (c fs), cycles.
    beat_cycles_per_metre: f64,
    /// Carrier phase per sample per metre of path change over the window, f0 / (c N), cycles.
    doppler_cycles_per_metre: f64,
    cis: CisTable,
}

/// Exponent `q` of a `cos^q` power pattern that is -3 dB at half the beamwidth.
fn pattern_exponent(field: &'static str, beamwidth_deg: f64) -> Result<f64, SimError> {
    if !(beamwidth_deg > 0.0 && beamwidth_deg < 180.0) {
        return Err(SimError::invalid(
            field,
            format!("the cos^q element model needs a beamwidth in (0, 180) degrees, got {beamwidth_deg}"),
        ));
    }
    let half = (0.5 * beamwidth_deg).to_radians();
    Ok(0.5f64.ln() / half.cos().ln())
}

/// `exp(j 2π x)` for the tiny per-RX beat-frequency step (|x| ~ 1e-4 cycles): the series
/// to the fifth order is exact to rounding there; larger arguments go through the table.
#[inline]
fn small_cis(x: f64, cis: &CisTable) -> (f64, f64) {
    let a = std::f64::consts::TAU * x;
    if a.abs() < 1e-2 {
        let a2 = a * a;
        (
            1.0 - a2 * (0.5 - a2 / 24.0),
            a * (1.0 - a2 * (1.0 / 6.0 - a2 / 120.0)),
        )
    } else {
        cis.cis_cycles(x)
    }
}

/// The constant step of a row of antennas, if every element is the previous one plus it.
fn uniform_step(elements: &[egoradar_types::config::AntennaPosition]) -> Option<[f64; 2]> {
    let first = elements.first()?;
    let step = elements
        .get(1)
        .map(|e| [e.y_m - first.y_m, e.z_m - first.z_m])
        .unwrap_or([0.0, 0.0]);
    let uniform = elements.iter().enumerate().all(|(r, e)| {
        (e.y_m - first.y_m - r as f64 * step[0]).abs() < 1e-12
            && (e.z_m - first.z_m - r as f64 * step[1]).abs() < 1e-12
    });
    uniform.then_some(step)
}

/// Split a 64-bit value into a well-mixed stream (SplitMix64).
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The ChaCha key of frame `k` of a run with `seed`: frames are independent, so they can be
/// rendered in any order; each chirp then uses its own ChaCha stream.
fn frame_key(seed: u64, k: u64) -> [u8; 32] {
    let mut state = seed ^ 0x6567_6f72_6164_6172; // "egoradar"
    let mut mix = splitmix64(&mut state) ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut key = [0u8; 32];
    for chunk in key.chunks_exact_mut(8) {
        chunk.copy_from_slice(&splitmix64(&mut mix).to_le_bytes());
    }
    key
}

/// Scratch buffers of one rendering thread, reused across chirps.
struct Scratch {
    geometry: Vec<ChirpPath>,
    /// Lanes per receiver (the path count rounded up to whole blocks); the lane arrays hold
    /// `n_rx` such rows.
    lanes: usize,
    zr: Vec<f32>,
    zi: Vec<f32>,
    wr: Vec<f32>,
    wi: Vec<f32>,
    inv_a2: Vec<f32>,
    acc_re: Vec<V>,
    acc_im: Vec<V>,
}

impl Scratch {
    fn new(paths: usize, n_rx: usize, n_samples: usize) -> Self {
        let lanes = paths.div_ceil(LANES).max(1) * LANES;
        // Padding lanes stay silent: zero amplitude, unit rotation.
        Self {
            geometry: Vec::with_capacity(paths),
            lanes,
            zr: vec![0.0; lanes * n_rx],
            zi: vec![0.0; lanes * n_rx],
            wr: vec![1.0; lanes * n_rx],
            wi: vec![0.0; lanes * n_rx],
            inv_a2: vec![0.0; lanes * n_rx],
            acc_re: vec![[0.0; W]; n_samples],
            acc_im: vec![[0.0; W]; n_samples],
        }
    }
}

/// One accumulator vector: eight f32 lanes (one AVX register, two SSE registers).
const W: usize = 8;
type V = [f32; W];

#[inline(always)]
fn vadd(a: V, b: V) -> V {
    std::array::from_fn(|j| a[j] + b[j])
}
#[inline(always)]
fn vmul(a: V, b: V) -> V {
    std::array::from_fn(|j| a[j] * b[j])
}
#[inline(always)]
fn vsub(a: V, b: V) -> V {
    std::array::from_fn(|j| a[j] - b[j])
}
#[inline(always)]
fn cmul(ar: V, ai: V, br: V, bi: V) -> (V, V) {
    (
        vsub(vmul(ar, br), vmul(ai, bi)),
        vadd(vmul(ar, bi), vmul(ai, br)),
    )
}
#[inline(always)]
fn load(s: &[f32], at: usize) -> V {
    s[at..at + W].try_into().unwrap_or([0.0; W])
}
/// One Newton step towards |z|² = A² (the factor is 1 ± O(1e-6)).
#[inline(always)]
fn renormalise(zr: V, zi: V, inv_a2: V) -> (V, V) {
    let f: V = std::array::from_fn(|j| 1.5 - 0.5 * (zr[j] * zr[j] + zi[j] * zi[j]) * inv_a2[j]);
    (vmul(zr, f), vmul(zi, f))
}

/// Sum of the recurrences `z_p(n) = z_p(0) w_p^n` over all paths, lane-wise into
/// `s.acc_*` (reduced by the caller): one complex multiply per sample per path, three
/// vectors of paths in flight to hide the multiply latency, the magnitude pulled back every
/// `RENORM_EVERY` samples so f32 rounding cannot grow. The state stays in registers as
/// plain values; the fixed order of the sums makes the bytes independent of the SIMD width.
#[inline(always)]
fn recurrence_body(s: &mut Scratch, rx: usize) {
    for a in s.acc_re.iter_mut().chain(s.acc_im.iter_mut()) {
        *a = [0.0; W];
    }
    let used = s.geometry.len().div_ceil(LANES) * LANES;
    for base in (rx * s.lanes..rx * s.lanes + used).step_by(LANES) {
        let (mut r0, mut r1, mut r2) = (
            load(&s.zr, base),
            load(&s.zr, base + W),
            load(&s.zr, base + 2 * W),
        );
        let (mut i0, mut i1, mut i2) = (
            load(&s.zi, base),
            load(&s.zi, base + W),
            load(&s.zi, base + 2 * W),
        );
        let (wr0, wr1, wr2) = (
            load(&s.wr, base),
            load(&s.wr, base + W),
            load(&s.wr, base + 2 * W),
        );
        let (wi0, wi1, wi2) = (
            load(&s.wi, base),
            load(&s.wi, base + W),
            load(&s.wi, base + 2 * W),
        );
        for (acc_re, acc_im) in s
            .acc_re
            .chunks_mut(RENORM_EVERY)
            .zip(s.acc_im.chunks_mut(RENORM_EVERY))
        {
            for (ar, ai) in acc_re.iter_mut().zip(acc_im.iter_mut()) {
                *ar = vadd(*ar, vadd(vadd(r0, r1), r2));
                *ai = vadd(*ai, vadd(vadd(i0, i1), i2));
                (r0, i0) = cmul(r0, i0, wr0, wi0);
                (r1, i1) = cmul(r1, i1, wr1, wi1);
                (r2, i2) = cmul(r2, i2, wr2, wi2);
            }
            (r0, i0) = renormalise(r0, i0, load(&s.inv_a2, base));
            (r1, i1) = renormalise(r1, i1, load(&s.inv_a2, base + W));
            (r2, i2) = renormalise(r2, i2, load(&s.inv_a2, base + 2 * W));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn recurrence_avx2(s: &mut Scratch, rx: usize) {
    // Same IEEE operations in the same order, only wider: the bytes do not depend on the path.
    recurrence_body(s, rx)
}

fn recurrence(s: &mut Scratch, rx: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { recurrence_avx2(s, rx) };
            return;
        }
    }
    recurrence_body(s, rx)
}

impl SignalModel {
    pub(crate) fn new(radar: &RadarConfig) -> Result<Self, SimError> {
        radar.validate()?;
        let q_az = pattern_exponent("element_beamwidth_az_deg", radar.element_beamwidth_az_deg)?;
        let q_el = pattern_exponent("element_beamwidth_el_deg", radar.element_beamwidth_el_deg)?;
        for (field, v) in [
            ("tx_power_dbm", radar.tx_power_dbm),
            ("tx_antenna_gain_dbi", radar.tx_antenna_gain_dbi),
            ("rx_antenna_gain_dbi", radar.rx_antenna_gain_dbi),
            ("rx_gain_db", radar.rx_gain_db),
            ("noise_figure_db", radar.noise_figure_db),
            ("mount.x_m", radar.mount.x_m),
            ("mount.y_m", radar.mount.y_m),
            ("mount.yaw_rad", radar.mount.yaw_rad),
        ] {
            if !v.is_finite() {
                return Err(SimError::invalid(field, format!("must be finite, got {v}")));
            }
        }
        if radar.noise_figure_db < 0.0 {
            return Err(SimError::invalid(
                "noise_figure_db",
                format!(
                    "a passive receiver cannot have a noise figure below 0 dB, got {}",
                    radar.noise_figure_db
                ),
            ));
        }
        let lambda = radar.wavelength_m();
        let db = |x: f64| 10f64.powf(x / 10.0);
        let full_scale_counts = (1u32 << (radar.adc_bits - 1)) as f64;
        let volts_to_counts =
            10f64.powf(radar.rx_gain_db / 20.0) * full_scale_counts / radar.adc_full_scale_v;
        let four_pi_cubed = (4.0 * std::f64::consts::PI).powi(3);
        let k_counts = (radar.tx_power_w()
            * db(radar.tx_antenna_gain_dbi)
            * db(radar.rx_antenna_gain_dbi)
            * lambda
            * lambda
            / four_pi_cubed
            * LOAD_OHM)
            .sqrt()
            * volts_to_counts;
        // E|n|² = kTB·NF·R over both rails; each rail (and a real ADC's only rail, whose band
        // is fs/2) carries half.
        let noise_rail = (radar.thermal_noise_power_w() * LOAD_OHM / 2.0).sqrt() * volts_to_counts;
        // Whole-cube coherent SNR of amplitude A: M A² / (2 σ_rail²), M samples; without
        // thermal noise the quantisation noise (1/12 LSB² per rail) is the reference.
        let reference_rail = noise_rail.max(12f64.sqrt().recip());
        let cull_counts =
            reference_rail * (2.0 * CULL_CUBE_SNR / radar.samples_per_frame() as f64).sqrt();
        let mount = Se2::new(radar.mount.x_m, radar.mount.y_m, radar.mount.yaw_rad);
        Ok(Self {
            f0: radar.start_frequency_hz,
            slope: radar.slope_hz_per_s(),
            fs: radar.adc_sample_rate_hz,
            n_samples: radar.adc_samples,
            chirp_period: radar.chirp_period_s,
            frame_period: radar.frame_period_s(),
            n_tx: radar.n_tx(),
            n_rx: radar.n_rx(),
            chirps: radar.chirps_per_frame(),
            tdm: radar.tdm_order(),
            tx: radar.tx.iter().map(|e| [e.y_m, e.z_m]).collect(),
            rx: radar.rx.iter().map(|e| [e.y_m, e.z_m]).collect(),
            mount,
            height: radar.mount.height_m,
            q_az,
            q_el,
            k_counts,
            noise_rail,
            real: radar.adc_format == AdcFormat::Real,
            adc_min: -(full_scale_counts as f32),
            adc_max: (full_scale_counts - 1.0) as f32,
            max_path_length: 2.0 * radar.max_unambiguous_range_m(),
            cull_counts,
            rx_step: uniform_step(&radar.rx),
            beat_cycles_per_metre: radar.slope_hz_per_s()
                / (SPEED_OF_LIGHT * radar.adc_sample_rate_hz),
            doppler_cycles_per_metre: radar.start_frequency_hz
                / (SPEED_OF_LIGHT * radar.adc_samples as f64),
            cis: CisTable::new(),
        })
    }

    /// Noise standard deviation per rail, ADC counts.
    pub(crate) fn noise_rail_counts(&self) -> f64 {
        self.noise_rail
    }

    /// Radar array centre (world) and radar yaw at time `t`.
    pub(crate) fn radar_pose(&self, trajectory: &dyn Trajectory, t: f64) -> ([f64; 3], f64) {
        let p = trajectory.pose(t).compose(&self.mount);
        ([p.x, p.y, self.height], p.yaw)
    }

    /// Start time of chirp `c` of frame `k`, s.
    pub(crate) fn chirp_time(&self, k: usize, c: usize) -> f64 {
        k as f64 * self.frame_period + c as f64 * self.chirp_period
    }

    /// Square root of the product of the TX pattern towards `dep` and the RX pattern from
    /// `arr` (relative to boresight), for a radar at `r` with yaw `yaw`; 0 behind the array.
    fn pattern(&self, r: [f64; 3], yaw: f64, dep: [f64; 3], arr: [f64; 3]) -> f64 {
        let (s, c) = yaw.sin_cos();
        let log_cos = |p: [f64; 3]| -> Option<(f64, f64)> {
            let v = [p[0] - r[0], p[1] - r[1], p[2] - r[2]];
            let x = c * v[0] + s * v[1];
            let y = -s * v[0] + c * v[1];
            if x <= 0.0 {
                return None;
            }
            let horiz = x.hypot(y);
            let norm = horiz.hypot(v[2]);
            // cos(az) = x / horiz, cos(el) = horiz / |v|
            Some(((x / horiz).ln(), (horiz / norm).ln()))
        };
        match (log_cos(dep), log_cos(arr)) {
            (Some((az_d, el_d)), Some((az_a, el_a))) => {
                (0.5 * (self.q_az * (az_d + az_a) + self.q_el * (el_d + el_a))).exp()
            }
            _ => 0.0,
        }
    }

    /// The paths of frame `k`, culled by length (IF band), field of view and amplitude.
    fn frame_paths(
        &self,
        scene: &Scene,
        trajectory: &dyn Trajectory,
        k: usize,
        ghosts: bool,
    ) -> Vec<FramePath> {
        let last = self.chirps.saturating_sub(1);
        let (r_first, yaw_first) = self.radar_pose(trajectory, self.chirp_time(k, 0));
        let (r_last, yaw_last) = self.radar_pose(trajectory, self.chirp_time(k, last));
        let (r_mid, _) = self.radar_pose(
            trajectory,
            0.5 * (self.chirp_time(k, 0) + self.chirp_time(k, last)),
        );
        scene.paths(r_mid, ghosts, self.max_path_length, |spec: &PathSpec| {
            let gain_first = self.pattern(r_first, yaw_first, spec.departure, spec.arrival);
            let gain_last = self.pattern(r_last, yaw_last, spec.departure, spec.arrival);
            let spreading = crate::scene::dist3(spec.departure, r_mid)
                * crate::scene::dist3(spec.arrival, r_mid);
            let amplitude = self.k_counts * spec.amplitude;
            let strongest = amplitude.abs() * gain_first.max(gain_last) / spreading.max(1e-12);
            (strongest >= self.cull_counts).then_some(FramePath {
                departure: spec.departure,
                arrival: spec.arrival,
                amplitude,
                gain_first,
                gain_last,
            })
        })
    }

    /// Number of direct paths the radar would render in frame `k` (a scene-fit check).
    pub(crate) fn frame_path_count(
        &self,
        scene: &Scene,
        trajectory: &dyn Trajectory,
        k: usize,
    ) -> usize {
        self.frame_paths(scene, trajectory, k, false).len()
    }

    /// Render frame `k` into `out` (`[chirp][rx][sample]`).
    pub(crate) fn render(
        &self,
        scene: &Scene,
        trajectory: &dyn Trajectory,
        k: usize,
        options: &RenderOptions,
        reference: bool,
        out: &mut [ComplexI16],
    ) -> FrameStats {
        let paths = self.frame_paths(scene, trajectory, k, options.ghosts);
        let key = frame_key(options.seed, k as u64);
        let chirp_len = self.n_rx * self.n_samples;
        let saturated: u64 = out
            .par_chunks_mut(chirp_len)
            .enumerate()
            .map_init(
                || Scratch::new(paths.len(), self.n_rx, self.n_samples),
                |scratch, (c, chunk)| {
                    self.render_chirp(
                        trajectory,
                        &paths,
                        k,
                        c,
                        key,
                        options.noise,
                        reference,
                        scratch,
                        chunk,
                    )
                },
            )
            .sum();
        FrameStats {
            saturated_samples: saturated.min(u32::MAX as u64) as u32,
            paths: paths.len().min(u32::MAX as usize) as u32,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn render_chirp(
        &self,
        trajectory: &dyn Trajectory,
        paths: &[FramePath],
        k: usize,
        c: usize,
        key: [u8; 32],
        noise: bool,
        reference: bool,
        s: &mut Scratch,
        out: &mut [ComplexI16],
    ) -> u64 {
        let slot = c % self.n_tx;
        let tx = self.tx[self.tdm[slot]];
        let t0 = self.chirp_time(k, c);
        let window = self.n_samples as f64 / self.fs;
        let (r0, yaw) = self.radar_pose(trajectory, t0);
        let (r1, _) = self.radar_pose(trajectory, t0 + window);
        let (sy, cy) = yaw.sin_cos();
        let frac = if self.chirps > 1 {
            c as f64 / (self.chirps - 1) as f64
        } else {
            0.0
        };
        let to_radar = |v: [f64; 3], norm: f64| {
            let inv = 1.0 / norm;
            [
                (cy * v[0] + sy * v[1]) * inv,
                (-sy * v[0] + cy * v[1]) * inv,
                v[2] * inv,
            ]
        };
        s.geometry.clear();
        for p in paths {
            let vd = [
                p.departure[0] - r0[0],
                p.departure[1] - r0[1],
                p.departure[2] - r0[2],
            ];
            let va = [
                p.arrival[0] - r0[0],
                p.arrival[1] - r0[1],
                p.arrival[2] - r0[2],
            ];
            let rd = (vd[0] * vd[0] + vd[1] * vd[1] + vd[2] * vd[2]).sqrt();
            let ra = (va[0] * va[0] + va[1] * va[1] + va[2] * va[2]).sqrt();
            let l0 = rd + ra;
            let l1 = crate::scene::dist3(p.departure, r1) + crate::scene::dist3(p.arrival, r1);
            let ud = to_radar(vd, rd);
            let ua = to_radar(va, ra);
            let gain = p.gain_first + frac * (p.gain_last - p.gain_first);
            s.geometry.push(ChirpPath {
                length_tx: l0 - (ud[1] * tx[0] + ud[2] * tx[1]),
                d_length: l1 - l0,
                arr_y: ua[1],
                arr_z: ua[2],
                amplitude: p.amplitude * gain / (rd * ra),
            });
        }
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(c as u64);
        let noise_sigma = if noise { self.noise_rail as f32 } else { 0.0 };
        let real_scale = if self.real {
            std::f32::consts::SQRT_2
        } else {
            1.0
        };
        let mut saturated = 0u64;
        if !reference {
            self.prepare_phasors(s);
        }
        for (rx, samples) in out.chunks_exact_mut(self.n_samples).enumerate() {
            if reference {
                self.reference_sum(rx, s);
            } else if s.geometry.is_empty() {
                for a in s.acc_re.iter_mut().chain(s.acc_im.iter_mut()) {
                    *a = [0.0; W];
                }
            } else {
                recurrence(s, rx);
            }
            for (n, out) in samples.iter_mut().enumerate() {
                // Fixed summation order over lanes: the bytes do not depend on scheduling.
                let re: f32 = s.acc_re[n].iter().sum();
                let im: f32 = s.acc_im[n].iter().sum();
                let (mut vr, mut vi) = (re * real_scale, 0.0f32);
                if noise {
                    vr += noise_sigma * rng.sample::<f32, _>(StandardNormal);
                }
                if !self.real {
                    vi = im;
                    if noise {
                        vi += noise_sigma * rng.sample::<f32, _>(StandardNormal);
                    }
                }
                let (qr, sat_r) = self.quantise(vr);
                let (qi, sat_i) = self.quantise(vi);
                saturated += u64::from(sat_r || sat_i);
                *out = ComplexI16 { re: qr, im: qi };
            }
        }
        saturated
    }

    /// Delay (s), start phase (cycles) and phase step per sample (cycles) of path `g` at
    /// receiver `rx`.
    #[inline]
    fn phasor(&self, g: &ChirpPath, rx: usize) -> (f64, f64, f64) {
        let e = self.rx[rx];
        let length = g.length_tx - (g.arr_y * e[0] + g.arr_z * e[1]);
        let tau = length * (1.0 / SPEED_OF_LIGHT);
        let cycles0 = tau * (self.f0 - 0.5 * self.slope * tau);
        let d_cycles =
            length * self.beat_cycles_per_metre + g.d_length * self.doppler_cycles_per_metre;
        (tau, cycles0, d_cycles)
    }

    /// Start phasors and per-sample rotations of every path at every receiver, into the
    /// lane rows of `s`. For a uniform RX row (both presets) the receivers follow from rx 0
    /// by a geometric progression (the per-RX delay step is constant; the neglected
    /// `S Δτ² / 2` term is below 1e-8 cycles), otherwise each is computed directly.
    fn prepare_phasors(&self, s: &mut Scratch) {
        let lanes = s.lanes;
        for (j, g) in s.geometry.iter().enumerate() {
            let a = g.amplitude;
            let inv_a2 = if a != 0.0 {
                (1.0 / (a * a)) as f32
            } else {
                0.0
            };
            let mut put = |rx: usize, z: (f64, f64), w: (f64, f64)| {
                let i = rx * lanes + j;
                s.zr[i] = (a * z.0) as f32;
                s.zi[i] = (a * z.1) as f32;
                s.wr[i] = w.0 as f32;
                s.wi[i] = w.1 as f32;
                s.inv_a2[i] = inv_a2;
            };
            match self.rx_step {
                Some(step) => {
                    let (tau0, cycles0, d_cycles) = self.phasor(g, 0);
                    let d_length = -(g.arr_y * step[0] + g.arr_z * step[1]);
                    let d_tau = d_length * (1.0 / SPEED_OF_LIGHT);
                    let q = self.cis.cis_cycles(d_tau * (self.f0 - self.slope * tau0));
                    let qw = small_cis(d_length * self.beat_cycles_per_metre, &self.cis);
                    let mut z = self.cis.cis_cycles(cycles0);
                    let mut w = self.cis.cis_cycles(d_cycles);
                    for rx in 0..self.n_rx {
                        put(rx, z, w);
                        z = (z.0 * q.0 - z.1 * q.1, z.0 * q.1 + z.1 * q.0);
                        w = (w.0 * qw.0 - w.1 * qw.1, w.0 * qw.1 + w.1 * qw.0);
                    }
                }
                None => {
                    for rx in 0..self.n_rx {
                        let (_, cycles0, d_cycles) = self.phasor(g, rx);
                        put(
                            rx,
                            self.cis.cis_cycles(cycles0),
                            self.cis.cis_cycles(d_cycles),
                        );
                    }
                }
            }
        }
    }

    /// The same sum evaluated directly: libm sin/cos of the exact f64 phase of every sample
    /// (the oracle of the fast path, and its speed baseline).
    fn reference_sum(&self, rx: usize, s: &mut Scratch) {
        for n in 0..self.n_samples {
            let (mut re, mut im) = (0.0f64, 0.0f64);
            for g in &s.geometry {
                let (_, cycles0, d_cycles) = self.phasor(g, rx);
                let a = g.amplitude;
                let phase = std::f64::consts::TAU * (cycles0 + d_cycles * n as f64);
                let (sn, cs) = phase.sin_cos();
                re += a * cs;
                im += a * sn;
            }
            s.acc_re[n] = [0.0; W];
            s.acc_im[n] = [0.0; W];
            s.acc_re[n][0] = re as f32;
            s.acc_im[n][0] = im as f32;
        }
    }

    /// Round to the ADC grid and clip; true when the rail is at full scale.
    #[inline]
    fn quantise(&self, v: f32) -> (i16, bool) {
        let q = v.round();
        if q >= self.adc_max {
            (self.adc_max as i16, true)
        } else if q <= self.adc_min {
            (self.adc_min as i16, true)
        } else if q.is_nan() {
            (0, false)
        } else {
            (q as i16, false)
        }
    }
}
