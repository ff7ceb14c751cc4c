//! Radar configuration: data, not code. TOML presets for the two seed radars, derived
//! physical quantities, and validation that refuses configurations that break physics,
//! naming the offending field.

use serde::{Deserialize, Serialize};

/// Speed of light in vacuum, m/s.
pub const SPEED_OF_LIGHT: f64 = 299_792_458.0;
/// Boltzmann constant, J/K.
pub const BOLTZMANN: f64 = 1.380_649e-23;

/// How the ADC delivers samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdcFormat {
    /// Complex (I/Q) baseband: the IF band spans the full sample rate.
    Complex,
    /// Real-only: the IF band spans half the sample rate.
    Real,
}

/// Antenna position in `base_link` axes relative to the array's reference point:
/// `y` to the left, `z` up (metres). The array faces +x.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AntennaPosition {
    pub y_m: f64,
    pub z_m: f64,
}

/// Where the radar sits on the platform (`base_link`), REP 103.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    #[serde(default)]
    pub x_m: f64,
    #[serde(default)]
    pub y_m: f64,
    #[serde(default)]
    pub height_m: f64,
    #[serde(default)]
    pub yaw_rad: f64,
}

/// A TDM-MIMO FMCW radar: waveform, array, RF front end and ADC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RadarConfig {
    /// Preset or sensor name.
    pub name: String,
    /// Frequency at the start of the sampled part of the ramp, Hz.
    pub start_frequency_hz: f64,
    /// Frequency swept while the ADC samples, Hz.
    pub bandwidth_hz: f64,
    /// ADC samples per chirp.
    pub adc_samples: usize,
    /// ADC sample rate, samples per second.
    pub adc_sample_rate_hz: f64,
    pub adc_format: AdcFormat,
    /// ADC word size in bits (samples are stored as int16).
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
    /// Peak voltage at ADC full scale (per I or Q rail), V.
    #[serde(default = "default_adc_full_scale")]
    pub adc_full_scale_v: f64,
    /// Chirp repetition interval of one TX slot (idle + ramp), s.
    pub chirp_period_s: f64,
    /// Chirps per TX antenna per frame (Doppler dimension).
    pub chirp_loops: usize,
    /// Frames per second.
    pub frame_rate_hz: f64,
    /// Transmit antennas, in their physical order.
    pub tx: Vec<AntennaPosition>,
    /// Receive antennas, in their physical order.
    pub rx: Vec<AntennaPosition>,
    /// TDM order: which TX fires in slot 0, 1, ... of each loop (indices into `tx`).
    /// Empty means `0, 1, .., n_tx - 1`.
    #[serde(default)]
    pub tx_order: Vec<usize>,
    /// Conducted transmit power per TX, dBm.
    pub tx_power_dbm: f64,
    /// Boresight gain of one TX element, dBi.
    pub tx_antenna_gain_dbi: f64,
    /// Boresight gain of one RX element, dBi.
    pub rx_antenna_gain_dbi: f64,
    /// Half-power beamwidth of an element in azimuth, degrees.
    pub element_beamwidth_az_deg: f64,
    /// Half-power beamwidth of an element in elevation, degrees.
    pub element_beamwidth_el_deg: f64,
    /// Receiver noise figure, dB.
    pub noise_figure_db: f64,
    /// Voltage gain from the antenna port (50 Ohm) to the ADC input, dB.
    pub rx_gain_db: f64,
    /// Physical temperature of the receiver, K (kTB reference).
    #[serde(default = "default_temperature")]
    pub noise_temperature_k: f64,
    /// The longest range the deployment needs; its beat frequency must fit the ADC band.
    pub max_range_m: f64,
    pub mount: Mount,
}

fn default_adc_bits() -> u32 {
    16
}
fn default_adc_full_scale() -> f64 {
    1.0
}
fn default_temperature() -> f64 {
    290.0
}

/// A configuration refused: the field and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("radar configuration field `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("radar configuration TOML: {0}")]
    Toml(String),
    #[error("unknown radar preset `{0}` (known: {known})", known = PRESET_NAMES.join(", "))]
    UnknownPreset(String),
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        reason: reason.into(),
    }
}

/// One virtual array element of the TDM-MIMO array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualElement {
    /// TDM slot (position of the TX within a loop).
    pub tx_slot: usize,
    /// Index into `RadarConfig::tx`.
    pub tx: usize,
    /// Index into `RadarConfig::rx`.
    pub rx: usize,
    /// Phase-centre position (TX + RX positions), metres, `base_link` axes.
    pub position: AntennaPosition,
}

pub const PRESET_NAMES: &[&str] = &["wheelchair-79g", "iwr1443"];

const WHEELCHAIR_79G: &str = include_str!("../presets/wheelchair-79g.toml");
const IWR1443: &str = include_str!("../presets/iwr1443.toml");

impl RadarConfig {
    /// A built-in preset by name, validated.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let text = match name {
            "wheelchair-79g" => WHEELCHAIR_79G,
            "iwr1443" => IWR1443,
            other => return Err(ConfigError::UnknownPreset(other.to_string())),
        };
        Self::from_toml(text)
    }

    /// Parse and validate a TOML configuration.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: RadarConfig =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("RadarConfig always serialises")
    }

    pub fn n_tx(&self) -> usize {
        self.tx.len()
    }
    pub fn n_rx(&self) -> usize {
        self.rx.len()
    }
    /// Chirps per frame over all TX slots.
    pub fn chirps_per_frame(&self) -> usize {
        self.chirp_loops * self.n_tx()
    }
    /// Complex samples per frame (the cube's size in elements).
    pub fn samples_per_frame(&self) -> usize {
        self.chirps_per_frame() * self.n_rx() * self.adc_samples
    }
    /// The TDM firing order, resolved.
    pub fn tdm_order(&self) -> Vec<usize> {
        if self.tx_order.is_empty() {
            (0..self.n_tx()).collect()
        } else {
            self.tx_order.clone()
        }
    }
    /// ADC sampling window per chirp, s.
    pub fn sampling_time_s(&self) -> f64 {
        self.adc_samples as f64 / self.adc_sample_rate_hz
    }
    /// Chirp slope, Hz/s.
    pub fn slope_hz_per_s(&self) -> f64 {
        self.bandwidth_hz / self.sampling_time_s()
    }
    /// Centre frequency of the sampled sweep, Hz.
    pub fn centre_frequency_hz(&self) -> f64 {
        self.start_frequency_hz + 0.5 * self.bandwidth_hz
    }
    /// Wavelength at the centre frequency, m.
    pub fn wavelength_m(&self) -> f64 {
        SPEED_OF_LIGHT / self.centre_frequency_hz()
    }
    /// Range resolution c / 2B, m.
    pub fn range_resolution_m(&self) -> f64 {
        SPEED_OF_LIGHT / (2.0 * self.bandwidth_hz)
    }
    /// Width of one range-FFT bin (equals the resolution for an N-point FFT of N samples), m.
    pub fn range_bin_m(&self) -> f64 {
        self.range_resolution_m()
    }
    /// Highest beat frequency the ADC represents without aliasing, Hz.
    pub fn if_bandwidth_hz(&self) -> f64 {
        match self.adc_format {
            AdcFormat::Complex => self.adc_sample_rate_hz,
            AdcFormat::Real => 0.5 * self.adc_sample_rate_hz,
        }
    }
    /// Beat frequency of a target at `range_m`, Hz.
    pub fn beat_frequency_hz(&self, range_m: f64) -> f64 {
        2.0 * range_m * self.slope_hz_per_s() / SPEED_OF_LIGHT
    }
    /// Maximum unambiguous range the ADC band allows, m.
    pub fn max_unambiguous_range_m(&self) -> f64 {
        self.if_bandwidth_hz() * SPEED_OF_LIGHT / (2.0 * self.slope_hz_per_s())
    }
    /// Time between two chirps of the same TX (one loop), s.
    pub fn loop_period_s(&self) -> f64 {
        self.chirp_period_s * self.n_tx() as f64
    }
    /// Maximum unambiguous radial speed ±λ / (4 T_loop), m/s.
    pub fn max_velocity_mps(&self) -> f64 {
        self.wavelength_m() / (4.0 * self.loop_period_s())
    }
    /// Velocity resolution λ / (2 N_loops T_loop), m/s.
    pub fn velocity_resolution_mps(&self) -> f64 {
        self.wavelength_m() / (2.0 * self.chirp_loops as f64 * self.loop_period_s())
    }
    /// Frame period, s.
    pub fn frame_period_s(&self) -> f64 {
        1.0 / self.frame_rate_hz
    }
    /// Active (chirping) time in a frame, s.
    pub fn frame_active_time_s(&self) -> f64 {
        self.chirps_per_frame() as f64 * self.chirp_period_s
    }
    /// Virtual array in cube order: TDM slot-major, then RX.
    pub fn virtual_array(&self) -> Vec<VirtualElement> {
        let mut out = Vec::with_capacity(self.n_tx() * self.n_rx());
        for (slot, &tx) in self.tdm_order().iter().enumerate() {
            for rx in 0..self.n_rx() {
                out.push(VirtualElement {
                    tx_slot: slot,
                    tx,
                    rx,
                    position: AntennaPosition {
                        y_m: self.tx[tx].y_m + self.rx[rx].y_m,
                        z_m: self.tx[tx].z_m + self.rx[rx].z_m,
                    },
                });
            }
        }
        out
    }
    /// Indices (cube virtual-channel order) of the elements in the azimuth row: those at the
    /// most common height. The rest are elevation elements.
    pub fn azimuth_elements(&self) -> Vec<usize> {
        let va = self.virtual_array();
        let z_ref = va
            .iter()
            .map(|e| e.position.z_m)
            .fold(None::<(f64, usize)>, |best, z| {
                let n = va
                    .iter()
                    .filter(|o| (o.position.z_m - z).abs() < 1e-6)
                    .count();
                match best {
                    Some((_, bn)) if bn >= n => best,
                    _ => Some((z, n)),
                }
            })
            .map(|(z, _)| z)
            .unwrap_or(0.0);
        (0..va.len())
            .filter(|&i| (va[i].position.z_m - z_ref).abs() < 1e-6)
            .collect()
    }
    /// Noise power kTB·NF at the receiver input over the ADC's noise bandwidth, W.
    pub fn thermal_noise_power_w(&self) -> f64 {
        BOLTZMANN
            * self.noise_temperature_k
            * self.adc_sample_rate_hz
            * 10f64.powf(self.noise_figure_db / 10.0)
    }
    /// Transmit power, W.
    pub fn tx_power_w(&self) -> f64 {
        1e-3 * 10f64.powf(self.tx_power_dbm / 10.0)
    }
    /// A stable 64-bit identity of this configuration (FNV-1a of its TOML).
    pub fn id(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in self.to_toml().bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        h
    }

    /// Refuse configurations that break physics or the radar's own limits.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let finite_pos = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be positive and finite, got {v}"),
                ))
            }
        };
        finite_pos("start_frequency_hz", self.start_frequency_hz)?;
        finite_pos("bandwidth_hz", self.bandwidth_hz)?;
        finite_pos("adc_sample_rate_hz", self.adc_sample_rate_hz)?;
        finite_pos("chirp_period_s", self.chirp_period_s)?;
        finite_pos("frame_rate_hz", self.frame_rate_hz)?;
        finite_pos("max_range_m", self.max_range_m)?;
        finite_pos("adc_full_scale_v", self.adc_full_scale_v)?;
        finite_pos("noise_temperature_k", self.noise_temperature_k)?;
        finite_pos("element_beamwidth_az_deg", self.element_beamwidth_az_deg)?;
        finite_pos("element_beamwidth_el_deg", self.element_beamwidth_el_deg)?;
        if self.bandwidth_hz >= self.start_frequency_hz {
            return Err(invalid(
                "bandwidth_hz",
                format!(
                    "sweep of {} Hz is not smaller than its start frequency {} Hz",
                    self.bandwidth_hz, self.start_frequency_hz
                ),
            ));
        }
        if self.adc_samples < 2 {
            return Err(invalid("adc_samples", "need at least 2 samples per chirp"));
        }
        if !(2..=16).contains(&self.adc_bits) {
            return Err(invalid("adc_bits", "int16 storage holds 2 to 16 bits"));
        }
        if self.chirp_loops < 1 {
            return Err(invalid("chirp_loops", "need at least one loop per frame"));
        }
        if self.tx.is_empty() {
            return Err(invalid("tx", "need at least one transmit antenna"));
        }
        if self.rx.is_empty() {
            return Err(invalid("rx", "need at least one receive antenna"));
        }
        for field_positions in [("tx", &self.tx), ("rx", &self.rx)] {
            if field_positions
                .1
                .iter()
                .any(|p| !p.y_m.is_finite() || !p.z_m.is_finite())
            {
                return Err(invalid(
                    field_positions.0,
                    "antenna positions must be finite",
                ));
            }
        }
        if !self.tx_order.is_empty() {
            let mut seen = vec![false; self.n_tx()];
            if self.tx_order.len() != self.n_tx() {
                return Err(invalid(
                    "tx_order",
                    format!(
                        "lists {} slots for {} transmitters",
                        self.tx_order.len(),
                        self.n_tx()
                    ),
                ));
            }
            for &t in &self.tx_order {
                if t >= self.n_tx() || seen[t] {
                    return Err(invalid(
                        "tx_order",
                        format!("index {t} is out of range or repeated"),
                    ));
                }
                seen[t] = true;
            }
        }
        if self.sampling_time_s() > self.chirp_period_s {
            return Err(invalid(
                "chirp_period_s",
                format!(
                    "the ADC window ({:.3} us = {} samples at {} Hz) is longer than the chirp period ({:.3} us)",
                    self.sampling_time_s() * 1e6,
                    self.adc_samples,
                    self.adc_sample_rate_hz,
                    self.chirp_period_s * 1e6
                ),
            ));
        }
        if self.frame_active_time_s() > self.frame_period_s() {
            return Err(invalid(
                "tx",
                format!(
                    "{} TX x {} loops x {:.1} us = {:.3} ms of chirps do not fit a frame of {:.3} ms",
                    self.n_tx(),
                    self.chirp_loops,
                    self.chirp_period_s * 1e6,
                    self.frame_active_time_s() * 1e3,
                    self.frame_period_s() * 1e3
                ),
            ));
        }
        let f_beat = self.beat_frequency_hz(self.max_range_m);
        if f_beat > self.if_bandwidth_hz() {
            return Err(invalid(
                "adc_sample_rate_hz",
                format!(
                    "too low: a target at max_range_m = {} m beats at {:.3} MHz, above the {:?} ADC band of {:.3} MHz",
                    self.max_range_m,
                    f_beat * 1e-6,
                    self.adc_format,
                    self.if_bandwidth_hz() * 1e-6
                ),
            ));
        }
        let lambda = self.wavelength_m();
        if !self.mount.height_m.is_finite() || self.mount.height_m < 0.0 {
            return Err(invalid("mount.height_m", "must be finite and not negative"));
        }
        if lambda <= 0.0 || !lambda.is_finite() {
            return Err(invalid("start_frequency_hz", "wavelength is not finite"));
        }
        Ok(())
    }
}

/// Lay the values of `from` over `into`: nested tables merge key by key, any other value
/// replaces (a launch section's overrides over a service's defaults).
pub fn merge_toml(into: &mut toml::Table, from: &toml::Table) {
    for (k, v) in from {
        match (into.get_mut(k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge_toml(a, b),
            _ => {
                into.insert(k.clone(), v.clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_merge_into_nested_tables_and_replace_the_rest() {
        let mut base: toml::Table = "a = 1\n[t]\nx = 1\ny = 2\n[u]\nz = 3".parse().unwrap();
        let over: toml::Table = "a = 5\nu = 7\n[t]\ny = 9".parse().unwrap();
        merge_toml(&mut base, &over);
        let want: toml::Table = "a = 5\nu = 7\n[t]\nx = 1\ny = 9".parse().unwrap();
        assert_eq!(base, want);
    }

    #[test]
    fn wheelchair_preset_matches_seed_000_table_1() {
        let c = RadarConfig::preset("wheelchair-79g").unwrap();
        assert_eq!(c.n_tx(), 3);
        assert_eq!(c.n_rx(), 4);
        assert!((c.start_frequency_hz - 77.4e9).abs() < 1.0);
        assert!((c.start_frequency_hz + c.bandwidth_hz - 80.8e9).abs() < 1.0);
        assert!((c.chirp_period_s - 112e-6).abs() < 1e-12);
        assert!((c.frame_rate_hz - 10.0).abs() < 1e-12);
        assert!((c.mount.height_m - 0.7).abs() < 1e-12);
        // 1.9 mm RX spacing
        assert!((c.rx[1].y_m - c.rx[0].y_m).abs() - 1.9e-3 < 1e-9);
        // c / 2B with B = 3.4 GHz
        assert!((c.range_resolution_m() - 0.044086).abs() < 1e-5);
        assert_eq!(c.virtual_array().len(), 12);
        assert_eq!(c.azimuth_elements().len(), 12);
    }

    #[test]
    fn iwr1443_preset_matches_seed_001_table_1() {
        let c = RadarConfig::preset("iwr1443").unwrap();
        assert_eq!((c.n_tx(), c.n_rx(), c.adc_samples), (3, 4, 256));
        assert!((c.range_resolution_m() - 0.078).abs() < 0.001);
        assert!((c.tx_power_dbm - 12.0).abs() < 1e-12);
        assert!((c.frame_rate_hz - 5.0).abs() < 1e-12);
        assert!(c.start_frequency_hz >= 76e9 && c.start_frequency_hz + c.bandwidth_hz <= 81e9);
        assert!(c.max_unambiguous_range_m() > 19.9);
        // 8 azimuth + 4 elevation virtual elements
        assert_eq!(c.azimuth_elements().len(), 8);
        // the cube of the DSP budget: 256 x 128 x 12 complex int16 = 1.5 MiB
        assert_eq!(c.samples_per_frame() * 4, 1536 * 1024);
    }

    #[test]
    fn derived_quantities_follow_the_textbook_formulas() {
        let c = RadarConfig::preset("iwr1443").unwrap();
        let lambda = SPEED_OF_LIGHT / c.centre_frequency_hz();
        assert!((c.wavelength_m() - lambda).abs() < 1e-15);
        let tl = c.chirp_period_s * 3.0;
        assert!((c.max_velocity_mps() - lambda / (4.0 * tl)).abs() < 1e-12);
        assert!((c.velocity_resolution_mps() - lambda / (2.0 * 128.0 * tl)).abs() < 1e-12);
        let fb = c.beat_frequency_hz(c.max_unambiguous_range_m());
        assert!((fb - c.if_bandwidth_hz()).abs() / fb < 1e-12);
    }

    fn refused_field(mutate: impl FnOnce(&mut RadarConfig)) -> &'static str {
        let mut c = RadarConfig::preset("iwr1443").unwrap();
        mutate(&mut c);
        match c.validate() {
            Err(ConfigError::Invalid { field, .. }) => field,
            other => panic!("expected refusal, got {other:?}"),
        }
    }

    #[test]
    fn configurations_that_break_physics_are_refused_by_field() {
        assert_eq!(refused_field(|c| c.bandwidth_hz = 0.0), "bandwidth_hz");
        assert_eq!(refused_field(|c| c.bandwidth_hz = -1e9), "bandwidth_hz");
        assert_eq!(
            refused_field(|c| c.adc_sample_rate_hz = 1e6),
            "chirp_period_s"
        );
        assert_eq!(
            refused_field(|c| c.max_range_m = 200.0),
            "adc_sample_rate_hz"
        );
        assert_eq!(
            refused_field(|c| c.chirp_period_s = 40e-6),
            "chirp_period_s"
        );
        assert_eq!(refused_field(|c| c.chirp_loops = 2000), "tx");
        assert_eq!(refused_field(|c| c.tx_order = vec![0, 0, 1]), "tx_order");
        assert_eq!(
            refused_field(|c| c.frame_rate_hz = f64::NAN),
            "frame_rate_hz"
        );
        assert_eq!(refused_field(|c| c.rx.clear()), "rx");
    }

    #[test]
    fn toml_round_trip_and_unknown_fields() {
        let c = RadarConfig::preset("wheelchair-79g").unwrap();
        let back = RadarConfig::from_toml(&c.to_toml()).unwrap();
        assert_eq!(c, back);
        assert_eq!(c.id(), back.id());
        let bad = format!("bandwdth_hz = 3\n{}", c.to_toml());
        let err = RadarConfig::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("bandwdth_hz"), "{err}");
        assert!(matches!(
            RadarConfig::preset("nope"),
            Err(ConfigError::UnknownPreset(_))
        ));
    }
}
