//! TI mmWave SDK `.cfg` files (the CLI command scripts the mmWave Demo Visualizer and the
//! SDK demos use) into a [`RadarConfig`].
//!
//! # Commands
//!
//! Lines are `command arg arg ...`, blank lines and `%` comments are skipped (text after a
//! `%` on a command line too). The commands that shape the raw ADC cube are parsed with
//! TI's argument order (mmWave SDK user guide, "Configuration (.cfg) File Format"):
//!
//! | command | arguments |
//! | --- | --- |
//! | `channelCfg` | rxChannelEn (mask) txChannelEn (mask) cascading |
//! | `adcCfg` | numADCBits (0/1/2 = 12/14/16 bit) adcOutputFmt (0 real, 1 complex 1x, 2 complex 2x) |
//! | `adcbufCfg` | \[subFrameIdx] adcOutputFmt (0 complex, 1 real) SampleSwap ChanInterleave (0 interleaved, 1 not) ChirpThreshold — 4 arguments (SDK 1.x) or 5 (SDK 2.x and later) |
//! | `profileCfg` | profileId startFreq (GHz) idleTime (us) adcStartTime (us) rampEndTime (us) txOutPower txPhaseShifter freqSlopeConst (MHz/us) txStartTime (us) numAdcSamples digOutSampleRate (ksps) hpfCornerFreq1 hpfCornerFreq2 rxGain (dB) |
//! | `chirpCfg` | startIdx endIdx profileId startFreqVar (MHz) freqSlopeVar (MHz/us) idleTimeVar (us) adcStartTimeVar (us) txEnable (mask) |
//! | `frameCfg` | chirpStartIdx chirpEndIdx numLoops numFrames framePeriodicity (ms) triggerSelect frameTriggerDelay (ms) |
//!
//! The demo's processing and monitoring commands ([`IGNORED_COMMANDS`]) are accepted and
//! recorded in [`TiCfg::ignored`] with a note: they configure on-chip processing, not the
//! ADC data. Any other command is an error that lists the known ones (a typo such as
//! `profilecfg` would otherwise silently drop the waveform). `advFrameCfg`/`subFrameCfg`
//! (advanced frames) and chirp variations are refused: one cube shape per file.
//!
//! # Mapping to [`RadarConfig`]
//!
//! * `start_frequency_hz` = startFreq + slope · adcStartTime (the frequency when the ADC
//!   starts sampling), `bandwidth_hz` = slope · numAdcSamples / digOutSampleRate (the part
//!   of the ramp that is sampled), `chirp_period_s` = idleTime + rampEndTime.
//! * `adc_format`: adcOutputFmt 0 is [`AdcFormat::Real`]; complex 1x and 2x are both
//!   [`AdcFormat::Complex`] (2x keeps the image band: same cube, same IF band of fs).
//! * RX antennas: the bits of channelCfg's rx mask, in physical order. TX antennas: those the
//!   frame's chirps fire, in physical order; `tx_order` is the TDM order of the frame's
//!   chirps (chirpStartIdx..=chirpEndIdx, one TX bit each). `chirp_loops` = numLoops,
//!   `frame_rate_hz` = 1000 / framePeriodicity.
//! * Geometry: the BOOST boards' layouts ([`Device`]), RX at λ/2 = 1.95 mm pitch along +y;
//!   xWR14xx/18xx TX1 and TX3 2λ apart in azimuth with TX2 between them raised λ/2 (the
//!   convention of `shared-types/presets/iwr1443.toml`); xWR16xx TX1 and TX2 2λ apart.
//!   The device is the `device` argument, else a `% Platform:xWR16xx` comment of TI's
//!   visualizer, else inferred: a TX3 bit in channelCfg means xWR14xx/18xx, otherwise xWR16xx.
//! * `tx_power_dbm` = 12 dBm − txOutPower (backoff code, dB); `rx_gain_db` = rxGain's low 6
//!   bits (bits 6–7 select the RF gain target on newer SDKs). RF values the `.cfg` does not
//!   carry (antenna gains, beamwidths, noise figure, mount, `max_range_m`) come from
//!   [`CfgOptions`]; `max_range_m` defaults to 90 % of the ADC's unambiguous range.
//!
//! Errors name the file, the line and the command ([`CfgError`]); a [`RadarConfig`] that
//! [`RadarConfig::validate`] refuses is reported with the field and the line of the command
//! that set it.

use std::fmt::Write as _;
use std::path::Path;

use egoradar_types::config::{
    AdcFormat, AntennaPosition, ConfigError, Mount, RadarConfig, SPEED_OF_LIGHT,
};

/// Antenna pitch of the BOOST boards: λ/2 at their 77 GHz design frequency, m.
pub const HALF_WAVELENGTH_M: f64 = 1.95e-3;

/// Multiples 0..=4 of [`HALF_WAVELENGTH_M`], written as the presets write them.
const PITCHES_M: [f64; 5] = [0.0, 1.95e-3, 3.9e-3, 5.85e-3, 7.8e-3];

/// Maximum TX power of the xWR14xx/16xx/18xx at backoff 0, dBm.
pub const MAX_TX_POWER_DBM: f64 = 12.0;

/// A TI single-chip radar family, which fixes the antenna layout of its BOOST board and the
/// DCA1000 data layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    /// IWR1443 / AWR1443: 3 TX, 4 RX; 4 LVDS lanes, one per RX.
    Xwr14xx,
    /// IWR1642 / AWR1642: 2 TX, 4 RX; 2 LVDS lanes.
    Xwr16xx,
    /// IWR1843 / AWR1843: 3 TX, 4 RX (the 14xx layout); 2 or 4 LVDS lanes.
    Xwr18xx,
}

impl Device {
    pub const ALL: [Device; 3] = [Device::Xwr14xx, Device::Xwr16xx, Device::Xwr18xx];

    /// Accepts `xwr14xx`, `xWR16xx`, `iwr1443`, `awr1843`, `1642`, ... (case-insensitive).
    pub fn parse(name: &str) -> Option<Self> {
        let s = name.trim().to_ascii_lowercase();
        let digits: String = s.chars().filter(|c| c.is_ascii_digit()).collect();
        match digits.get(..2) {
            Some("14") => Some(Device::Xwr14xx),
            Some("16") => Some(Device::Xwr16xx),
            Some("18") => Some(Device::Xwr18xx),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Device::Xwr14xx => "xwr14xx",
            Device::Xwr16xx => "xwr16xx",
            Device::Xwr18xx => "xwr18xx",
        }
    }

    pub fn tx_count(self) -> usize {
        match self {
            Device::Xwr16xx => 2,
            _ => 3,
        }
    }

    pub fn rx_count(self) -> usize {
        4
    }

    /// Position of physical TX `k` (0-based: TX1 is 0) on the BOOST board.
    pub fn tx_position(self, k: usize) -> Option<AntennaPosition> {
        let p = |y: usize, z: usize| {
            Some(AntennaPosition {
                y_m: PITCHES_M[y],
                z_m: PITCHES_M[z],
            })
        };
        match (self, k) {
            (_, 0) => p(0, 0),
            (Device::Xwr16xx, 1) => p(4, 0),
            (Device::Xwr14xx | Device::Xwr18xx, 1) => p(2, 1),
            (Device::Xwr14xx | Device::Xwr18xx, 2) => p(4, 0),
            _ => None,
        }
    }

    /// Position of physical RX `k` (0-based).
    pub fn rx_position(self, k: usize) -> Option<AntennaPosition> {
        (k < self.rx_count()).then_some(AntennaPosition {
            y_m: PITCHES_M[k],
            z_m: 0.0,
        })
    }
}

impl std::fmt::Display for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A `.cfg` refused: file, line and command where it applies.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CfgError {
    #[error("cannot read `{file}`: {reason}")]
    Io { file: String, reason: String },
    #[error("{file}:{line}: `{command}`: {reason}")]
    Line {
        file: String,
        line: usize,
        command: String,
        reason: String,
    },
    #[error("{file}: missing required command `{command}` ({reason})")]
    Missing {
        file: String,
        command: &'static str,
        reason: String,
    },
    #[error("{file}:{line}: `{command}` gives a radar configuration that is refused: {source}")]
    Radar {
        file: String,
        line: usize,
        command: String,
        source: ConfigError,
    },
    #[error("{file}: option `{option}`: {reason}")]
    Option {
        file: String,
        option: &'static str,
        reason: String,
    },
}

impl CfgError {
    /// The 1-based line the error points at, if any.
    pub fn line(&self) -> Option<usize> {
        match self {
            CfgError::Line { line, .. } | CfgError::Radar { line, .. } => Some(*line),
            _ => None,
        }
    }
}

/// Commands accepted and ignored (on-chip processing, monitoring, sensor control).
pub const IGNORED_COMMANDS: &[(&str, &str)] = &[
    ("sensorStop", "sensor control"),
    ("sensorStart", "sensor control"),
    ("flushCfg", "sensor control"),
    (
        "dfeDataOutputMode",
        "frame mode 1 (legacy frames) is assumed; advanced frames are refused",
    ),
    ("lowPower", "ADC power mode, no effect on the data layout"),
    ("guiMonitor", "on-chip demo output"),
    ("cfarCfg", "on-chip CFAR; egoradar runs its own"),
    ("cfarFovCfg", "on-chip CFAR"),
    ("aoaFovCfg", "on-chip angle estimation"),
    ("peakGrouping", "on-chip CFAR"),
    ("multiObjBeamForming", "on-chip angle estimation"),
    ("clutterRemoval", "on-chip processing"),
    ("calibDcRangeSig", "on-chip processing"),
    ("extendedMaxVelocity", "on-chip processing"),
    ("nearFieldCfg", "on-chip processing"),
    (
        "bpmCfg",
        "BPM-MIMO must be disabled: chirps with several TX bits are refused",
    ),
    (
        "lvdsStreamCfg",
        "LVDS streaming of the SDK demo; the DCA1000 layout is chosen by the reader",
    ),
    ("compRangeBiasAndRxChanPhase", "on-chip calibration"),
    ("measureRangeBiasAndRxChanPhase", "on-chip calibration"),
    ("CQRxSatMonitor", "monitoring"),
    ("CQSigImgMonitor", "monitoring"),
    ("analogMonitor", "monitoring"),
    ("calibData", "boot-time calibration storage"),
];

/// Commands parsed into the configuration.
pub const PARSED_COMMANDS: &[&str] = &[
    "channelCfg",
    "adcCfg",
    "adcbufCfg",
    "profileCfg",
    "chirpCfg",
    "frameCfg",
];

/// Every command the parser accepts, for error messages.
pub fn known_commands() -> String {
    let mut s = PARSED_COMMANDS.join(", ");
    for (c, _) in IGNORED_COMMANDS {
        s.push_str(", ");
        s.push_str(c);
    }
    s
}

/// `channelCfg`.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelCfg {
    pub rx_mask: u32,
    pub tx_mask: u32,
    pub cascading: u32,
    pub line: usize,
}

/// adcCfg's adcOutputFmt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdcOutputFmt {
    Real,
    Complex1x,
    Complex2x,
}

/// `adcCfg`.
#[derive(Debug, Clone, PartialEq)]
pub struct AdcCfg {
    /// 12, 14 or 16.
    pub bits: u32,
    pub output_fmt: AdcOutputFmt,
    pub line: usize,
}

/// `adcbufCfg`.
#[derive(Debug, Clone, PartialEq)]
pub struct AdcBufCfg {
    /// Only in the 5-argument (SDK 2.x+) form; -1 means all subframes.
    pub sub_frame_idx: Option<i64>,
    /// adcbufCfg's own format bit: 0 complex, 1 real.
    pub complex: bool,
    /// SampleSwap: 0 I in LSB / Q in MSB, 1 Q in LSB / I in MSB.
    pub sample_swap: bool,
    /// ChanInterleave 0: RX interleaved sample by sample; 1: each RX's samples in a block.
    pub interleaved: bool,
    pub chirp_threshold: u32,
    pub line: usize,
}

/// `profileCfg`, in TI's units.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileCfg {
    pub profile_id: u32,
    pub start_freq_ghz: f64,
    pub idle_time_us: f64,
    pub adc_start_time_us: f64,
    pub ramp_end_time_us: f64,
    pub tx_out_power: f64,
    pub tx_phase_shifter: f64,
    pub freq_slope_mhz_per_us: f64,
    pub tx_start_time_us: f64,
    pub num_adc_samples: u32,
    pub dig_out_sample_rate_ksps: f64,
    pub hpf_corner_freq1: u32,
    pub hpf_corner_freq2: u32,
    pub rx_gain: u32,
    pub line: usize,
}

/// `chirpCfg`, in TI's units.
#[derive(Debug, Clone, PartialEq)]
pub struct ChirpCfg {
    pub start_idx: u32,
    pub end_idx: u32,
    pub profile_id: u32,
    pub start_freq_var_mhz: f64,
    pub freq_slope_var_mhz_per_us: f64,
    pub idle_time_var_us: f64,
    pub adc_start_time_var_us: f64,
    pub tx_mask: u32,
    pub line: usize,
}

/// `frameCfg`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameCfg {
    pub chirp_start_idx: u32,
    pub chirp_end_idx: u32,
    pub num_loops: u32,
    /// 0 means until sensorStop.
    pub num_frames: u32,
    pub frame_periodicity_ms: f64,
    /// 1 software, 2 hardware trigger.
    pub trigger_select: u32,
    pub frame_trigger_delay_ms: f64,
    pub line: usize,
}

/// A command accepted and ignored.
#[derive(Debug, Clone, PartialEq)]
pub struct IgnoredCommand {
    pub line: usize,
    pub command: String,
    pub note: &'static str,
}

/// A parsed `.cfg` file, before it is turned into a [`RadarConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct TiCfg {
    /// The file name used in errors.
    pub file: String,
    /// `% Platform:xWR18xx` of TI's visualizer header, if present.
    pub platform: Option<Device>,
    pub channel: ChannelCfg,
    pub adc: AdcCfg,
    pub adcbuf: Option<AdcBufCfg>,
    pub profiles: Vec<ProfileCfg>,
    pub chirps: Vec<ChirpCfg>,
    pub frame: FrameCfg,
    pub ignored: Vec<IgnoredCommand>,
}

/// What the `.cfg` does not say.
#[derive(Debug, Clone, PartialEq)]
pub struct CfgOptions {
    /// The device (board layout); `None` infers it (see the module docs).
    pub device: Option<Device>,
    /// `RadarConfig::name`; default `ti-<device>`.
    pub name: Option<String>,
    /// Default: 90 % of the unambiguous range of the ADC band.
    pub max_range_m: Option<f64>,
    pub mount: Mount,
    pub tx_antenna_gain_dbi: f64,
    pub rx_antenna_gain_dbi: f64,
    pub element_beamwidth_az_deg: f64,
    pub element_beamwidth_el_deg: f64,
    pub noise_figure_db: f64,
}

impl Default for CfgOptions {
    fn default() -> Self {
        Self {
            device: None,
            name: None,
            max_range_m: None,
            mount: Mount {
                x_m: 0.0,
                y_m: 0.0,
                height_m: 0.0,
                yaw_rad: 0.0,
            },
            tx_antenna_gain_dbi: 9.0,
            rx_antenna_gain_dbi: 9.0,
            element_beamwidth_az_deg: 120.0,
            element_beamwidth_el_deg: 40.0,
            noise_figure_db: 15.0,
        }
    }
}

impl CfgOptions {
    /// The values `radar` gives what a `.cfg` does not carry (name, maximum range, mount, RF
    /// front end): with them, the `.cfg` that [`write_cfg`] makes of `radar` reads back as
    /// `radar` itself ([`radar_differences`] is empty).
    pub fn from_radar(radar: &RadarConfig) -> Self {
        Self {
            device: None,
            name: Some(radar.name.clone()),
            max_range_m: Some(radar.max_range_m),
            mount: radar.mount,
            tx_antenna_gain_dbi: radar.tx_antenna_gain_dbi,
            rx_antenna_gain_dbi: radar.rx_antenna_gain_dbi,
            element_beamwidth_az_deg: radar.element_beamwidth_az_deg,
            element_beamwidth_el_deg: radar.element_beamwidth_el_deg,
            noise_figure_db: radar.noise_figure_db,
        }
    }
}

/// The fields in which two radar configurations differ, as `field: a vs b` (empty when they
/// are the same radar, bit for bit).
pub fn radar_differences(a: &RadarConfig, b: &RadarConfig) -> Vec<String> {
    let (ta, tb) = (a.to_toml(), b.to_toml());
    if ta == tb {
        return Vec::new();
    }
    let (va, vb): (Vec<&str>, Vec<&str>) = (ta.lines().collect(), tb.lines().collect());
    let mut out = Vec::new();
    // Array-of-table entries ([[tx]], [[rx]]) repeat keys; name them by their position.
    let mut section = String::new();
    let mut counts = std::collections::HashMap::<String, usize>::new();
    for i in 0..va.len().max(vb.len()) {
        let la = va.get(i).copied().unwrap_or("");
        let lb = vb.get(i).copied().unwrap_or("");
        let head = la.trim();
        if head.starts_with('[') {
            let name = head.trim_matches(|c| c == '[' || c == ']').to_string();
            let n = counts.entry(name.clone()).or_insert(0);
            section = if head.starts_with("[[") {
                format!("{name}[{n}].")
            } else {
                format!("{name}.")
            };
            *n += 1;
        }
        if la != lb {
            out.push(format!("{section}{la} vs {lb}"));
        }
    }
    if va.len() != vb.len() {
        out.push(format!(
            "{} vs {} lines of configuration",
            va.len(),
            vb.len()
        ));
    }
    out
}

/// The first board of `candidates` whose antennas hold `radar`'s (every TX and RX at a
/// board position), with, for each board that does not, why.
pub fn fit_device(radar: &RadarConfig, candidates: &[Device]) -> Result<Device, CfgError> {
    let mut why = Vec::new();
    for &d in candidates {
        match write_cfg(radar, d) {
            Ok(_) => return Ok(d),
            Err(CfgError::Option { reason, .. }) => why.push(format!("{d}: {reason}")),
            Err(e) => why.push(format!("{d}: {e}")),
        }
    }
    Err(CfgError::Option {
        file: "<generated>".into(),
        option: "radar",
        reason: format!(
            "radar `{}` cannot be expressed as a TI mmWave SDK .cfg on any of the boards tried ({})",
            radar.name,
            why.join("; ")
        ),
    })
}

struct Ctx<'a> {
    file: &'a str,
    line: usize,
    command: &'a str,
}

impl Ctx<'_> {
    fn err(&self, reason: impl Into<String>) -> CfgError {
        CfgError::Line {
            file: self.file.to_string(),
            line: self.line,
            command: self.command.to_string(),
            reason: reason.into(),
        }
    }

    fn expect_args(&self, args: &[&str], names: &[&str]) -> Result<(), CfgError> {
        if args.len() != names.len() {
            return Err(self.err(format!(
                "expects {} arguments ({}), got {}",
                names.len(),
                names.join(" "),
                args.len()
            )));
        }
        Ok(())
    }

    fn float(&self, args: &[&str], i: usize, name: &str) -> Result<f64, CfgError> {
        let tok = args.get(i).copied().unwrap_or("");
        match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.err(format!(
                "argument {} (`{name}`) is not a finite number: `{tok}`",
                i + 1
            ))),
        }
    }

    fn int(&self, args: &[&str], i: usize, name: &str) -> Result<i64, CfgError> {
        let tok = args.get(i).copied().unwrap_or("");
        tok.parse::<i64>().map_err(|_| {
            self.err(format!(
                "argument {} (`{name}`) is not an integer: `{tok}`",
                i + 1
            ))
        })
    }

    fn uint(&self, args: &[&str], i: usize, name: &str, max: u32) -> Result<u32, CfgError> {
        let v = self.int(args, i, name)?;
        if v < 0 || v > max as i64 {
            return Err(self.err(format!(
                "argument {} (`{name}`) = {v} is outside 0..={max}",
                i + 1
            )));
        }
        Ok(v as u32)
    }
}

/// Read and parse a `.cfg` file.
pub fn read_cfg(path: &Path) -> Result<TiCfg, CfgError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| CfgError::Io {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    let text = String::from_utf8(bytes).map_err(|e| CfgError::Io {
        file: file.clone(),
        reason: format!(
            "not UTF-8 text (first bad byte at offset {})",
            e.utf8_error().valid_up_to()
        ),
    })?;
    parse_cfg(&text, &file)
}

/// Read a `.cfg` file and make its [`RadarConfig`].
pub fn load_cfg(path: &Path, options: &CfgOptions) -> Result<(TiCfg, RadarConfig), CfgError> {
    let cfg = read_cfg(path)?;
    let radar = cfg.to_radar_config(options)?;
    Ok((cfg, radar))
}

/// Parse `.cfg` text; `file` names it in errors.
pub fn parse_cfg(text: &str, file: &str) -> Result<TiCfg, CfgError> {
    let mut platform = None;
    let mut channel: Option<ChannelCfg> = None;
    let mut adc: Option<AdcCfg> = None;
    let mut adcbuf: Option<AdcBufCfg> = None;
    let mut profiles: Vec<ProfileCfg> = Vec::new();
    let mut chirps: Vec<ChirpCfg> = Vec::new();
    let mut frame: Option<FrameCfg> = None;
    let mut ignored = Vec::new();

    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let raw = raw.trim_start_matches('\u{feff}');
        let (code, comment) = match raw.find('%') {
            Some(p) => (&raw[..p], &raw[p + 1..]),
            None => (raw, ""),
        };
        if let Some(rest) = comment.trim().strip_prefix("Platform:") {
            if platform.is_none() {
                platform = Device::parse(rest);
            }
        }
        let mut toks = code.split_whitespace();
        let Some(command) = toks.next() else {
            continue;
        };
        let args: Vec<&str> = toks.collect();
        let ctx = Ctx {
            file,
            line,
            command,
        };
        let once = |prev: Option<usize>| match prev {
            Some(l) => Err(ctx.err(format!("given twice (first on line {l})"))),
            None => Ok(()),
        };
        match command {
            "channelCfg" => {
                once(channel.as_ref().map(|c| c.line))?;
                ctx.expect_args(&args, &["rxChannelEn", "txChannelEn", "cascading"])?;
                let rx_mask = ctx.uint(&args, 0, "rxChannelEn", 0xF)?;
                let tx_mask = ctx.uint(&args, 1, "txChannelEn", 0x7)?;
                let cascading = ctx.uint(&args, 2, "cascading", 2)?;
                if rx_mask == 0 {
                    return Err(ctx.err("rxChannelEn enables no receiver"));
                }
                if tx_mask == 0 {
                    return Err(ctx.err("txChannelEn enables no transmitter"));
                }
                if cascading != 0 {
                    return Err(ctx.err(format!(
                        "cascading = {cascading}: only single-chip operation (0) is supported"
                    )));
                }
                channel = Some(ChannelCfg {
                    rx_mask,
                    tx_mask,
                    cascading,
                    line,
                });
            }
            "adcCfg" => {
                once(adc.as_ref().map(|c| c.line))?;
                ctx.expect_args(&args, &["numADCBits", "adcOutputFmt"])?;
                let bits = match ctx.uint(&args, 0, "numADCBits", 2)? {
                    0 => 12,
                    1 => 14,
                    _ => 16,
                };
                let output_fmt = match ctx.uint(&args, 1, "adcOutputFmt", 2)? {
                    0 => AdcOutputFmt::Real,
                    1 => AdcOutputFmt::Complex1x,
                    _ => AdcOutputFmt::Complex2x,
                };
                adc = Some(AdcCfg {
                    bits,
                    output_fmt,
                    line,
                });
            }
            "adcbufCfg" => {
                once(adcbuf.as_ref().map(|c| c.line))?;
                let (sub, rest) = match args.len() {
                    4 => (None, &args[..]),
                    5 => (Some(ctx.int(&args, 0, "subFrameIdx")?), &args[1..]),
                    n => {
                        return Err(ctx.err(format!(
                            "expects 4 arguments (adcOutputFmt SampleSwap ChanInterleave ChirpThreshold) \
                             or 5 with subFrameIdx first, got {n}"
                        )))
                    }
                };
                let off = usize::from(sub.is_some());
                let c = Ctx {
                    file,
                    line,
                    command,
                };
                let uint = |j: usize, name: &str, max: u32| -> Result<u32, CfgError> {
                    let v = c.int(rest, j, name).map_err(|_| {
                        c.err(format!(
                            "argument {} (`{name}`) is not an integer: `{}`",
                            j + 1 + off,
                            rest[j]
                        ))
                    })?;
                    if v < 0 || v > max as i64 {
                        return Err(c.err(format!(
                            "argument {} (`{name}`) = {v} is outside 0..={max}",
                            j + 1 + off
                        )));
                    }
                    Ok(v as u32)
                };
                if let Some(s) = sub {
                    if s != -1 && s != 0 {
                        return Err(ctx.err(format!(
                            "subFrameIdx = {s}: advanced subframes are not supported (use -1 or 0)"
                        )));
                    }
                }
                let fmt = uint(0, "adcOutputFmt", 1)?;
                let swap = uint(1, "SampleSwap", 1)?;
                let inter = uint(2, "ChanInterleave", 1)?;
                let thr = uint(3, "ChirpThreshold", 8)?;
                adcbuf = Some(AdcBufCfg {
                    sub_frame_idx: sub,
                    complex: fmt == 0,
                    sample_swap: swap == 1,
                    interleaved: inter == 0,
                    chirp_threshold: thr,
                    line,
                });
            }
            "profileCfg" => {
                ctx.expect_args(
                    &args,
                    &[
                        "profileId",
                        "startFreq",
                        "idleTime",
                        "adcStartTime",
                        "rampEndTime",
                        "txOutPower",
                        "txPhaseShifter",
                        "freqSlopeConst",
                        "txStartTime",
                        "numAdcSamples",
                        "digOutSampleRate",
                        "hpfCornerFreq1",
                        "hpfCornerFreq2",
                        "rxGain",
                    ],
                )?;
                let p = ProfileCfg {
                    profile_id: ctx.uint(&args, 0, "profileId", 3)?,
                    start_freq_ghz: ctx.float(&args, 1, "startFreq")?,
                    idle_time_us: ctx.float(&args, 2, "idleTime")?,
                    adc_start_time_us: ctx.float(&args, 3, "adcStartTime")?,
                    ramp_end_time_us: ctx.float(&args, 4, "rampEndTime")?,
                    tx_out_power: ctx.float(&args, 5, "txOutPower")?,
                    tx_phase_shifter: ctx.float(&args, 6, "txPhaseShifter")?,
                    freq_slope_mhz_per_us: ctx.float(&args, 7, "freqSlopeConst")?,
                    tx_start_time_us: ctx.float(&args, 8, "txStartTime")?,
                    num_adc_samples: ctx.uint(&args, 9, "numAdcSamples", 65535)?,
                    dig_out_sample_rate_ksps: ctx.float(&args, 10, "digOutSampleRate")?,
                    hpf_corner_freq1: ctx.uint(&args, 11, "hpfCornerFreq1", 3)?,
                    hpf_corner_freq2: ctx.uint(&args, 12, "hpfCornerFreq2", 3)?,
                    rx_gain: ctx.uint(&args, 13, "rxGain", 255)?,
                    line,
                };
                if let Some(prev) = profiles.iter().find(|q| q.profile_id == p.profile_id) {
                    return Err(ctx.err(format!(
                        "profile {} is defined twice (first on line {})",
                        p.profile_id, prev.line
                    )));
                }
                check_profile(&ctx, &p)?;
                profiles.push(p);
            }
            "chirpCfg" => {
                ctx.expect_args(
                    &args,
                    &[
                        "startIdx",
                        "endIdx",
                        "profileId",
                        "startFreqVar",
                        "freqSlopeVar",
                        "idleTimeVar",
                        "adcStartTimeVar",
                        "txEnable",
                    ],
                )?;
                let c = ChirpCfg {
                    start_idx: ctx.uint(&args, 0, "startIdx", 511)?,
                    end_idx: ctx.uint(&args, 1, "endIdx", 511)?,
                    profile_id: ctx.uint(&args, 2, "profileId", 3)?,
                    start_freq_var_mhz: ctx.float(&args, 3, "startFreqVar")?,
                    freq_slope_var_mhz_per_us: ctx.float(&args, 4, "freqSlopeVar")?,
                    idle_time_var_us: ctx.float(&args, 5, "idleTimeVar")?,
                    adc_start_time_var_us: ctx.float(&args, 6, "adcStartTimeVar")?,
                    tx_mask: ctx.uint(&args, 7, "txEnable", 0x7)?,
                    line,
                };
                if c.end_idx < c.start_idx {
                    return Err(ctx.err(format!(
                        "endIdx {} is before startIdx {}",
                        c.end_idx, c.start_idx
                    )));
                }
                if let Some(prev) = chirps
                    .iter()
                    .find(|o| o.start_idx <= c.end_idx && c.start_idx <= o.end_idx)
                {
                    return Err(ctx.err(format!(
                        "chirps {}..={} overlap chirps {}..={} defined on line {}",
                        c.start_idx, c.end_idx, prev.start_idx, prev.end_idx, prev.line
                    )));
                }
                chirps.push(c);
            }
            "frameCfg" => {
                once(frame.as_ref().map(|c| c.line))?;
                ctx.expect_args(
                    &args,
                    &[
                        "chirpStartIdx",
                        "chirpEndIdx",
                        "numLoops",
                        "numFrames",
                        "framePeriodicity",
                        "triggerSelect",
                        "frameTriggerDelay",
                    ],
                )?;
                let f = FrameCfg {
                    chirp_start_idx: ctx.uint(&args, 0, "chirpStartIdx", 511)?,
                    chirp_end_idx: ctx.uint(&args, 1, "chirpEndIdx", 511)?,
                    num_loops: ctx.uint(&args, 2, "numLoops", 255)?,
                    num_frames: ctx.uint(&args, 3, "numFrames", 65535)?,
                    frame_periodicity_ms: ctx.float(&args, 4, "framePeriodicity")?,
                    trigger_select: ctx.uint(&args, 5, "triggerSelect", 2)?,
                    frame_trigger_delay_ms: ctx.float(&args, 6, "frameTriggerDelay")?,
                    line,
                };
                if f.chirp_end_idx < f.chirp_start_idx {
                    return Err(ctx.err(format!(
                        "chirpEndIdx {} is before chirpStartIdx {}",
                        f.chirp_end_idx, f.chirp_start_idx
                    )));
                }
                if f.num_loops == 0 {
                    return Err(ctx.err("numLoops must be at least 1"));
                }
                if f.frame_periodicity_ms <= 0.0 {
                    return Err(ctx.err(format!(
                        "framePeriodicity must be positive, got {} ms",
                        f.frame_periodicity_ms
                    )));
                }
                if f.trigger_select == 0 {
                    return Err(ctx.err("triggerSelect must be 1 (software) or 2 (hardware)"));
                }
                frame = Some(f);
            }
            "advFrameCfg" | "subFrameCfg" => {
                return Err(ctx.err(
                    "advanced frames (dfeDataOutputMode 3) are not supported: one cube shape per capture",
                ));
            }
            other => {
                if let Some((_, note)) = IGNORED_COMMANDS.iter().find(|(c, _)| *c == other) {
                    if other == "dfeDataOutputMode" && args.first().is_some_and(|a| *a != "1") {
                        return Err(ctx.err(format!(
                            "mode {} is not supported: only 1 (frame based chirps) is",
                            args[0]
                        )));
                    }
                    if other == "bpmCfg" && args.get(1).is_some_and(|a| *a != "0") {
                        return Err(ctx.err("BPM-MIMO (isEnabled = 1) is not supported: TDM only"));
                    }
                    tracing::debug!(file, line, command = other, note, "ignored .cfg command");
                    ignored.push(IgnoredCommand {
                        line,
                        command: other.to_string(),
                        note,
                    });
                } else {
                    let hint = [
                        PARSED_COMMANDS,
                        &IGNORED_COMMANDS.iter().map(|c| c.0).collect::<Vec<_>>(),
                    ]
                    .concat()
                    .into_iter()
                    .find(|k| k.eq_ignore_ascii_case(other))
                    .map(|k| format!(" (did you mean `{k}`?)"))
                    .unwrap_or_default();
                    return Err(ctx.err(format!(
                        "unknown command{hint}; known commands: {}",
                        known_commands()
                    )));
                }
            }
        }
    }

    let missing = |command: &'static str, reason: &str| CfgError::Missing {
        file: file.to_string(),
        command,
        reason: reason.to_string(),
    };
    let channel = channel.ok_or_else(|| missing("channelCfg", "the enabled RX and TX antennas"))?;
    let adc = adc.ok_or_else(|| missing("adcCfg", "the ADC bits and output format"))?;
    if profiles.is_empty() {
        return Err(missing("profileCfg", "the chirp waveform"));
    }
    if chirps.is_empty() {
        return Err(missing("chirpCfg", "which TX each chirp fires"));
    }
    let frame =
        frame.ok_or_else(|| missing("frameCfg", "the chirps, loops and period of a frame"))?;

    let cfg = TiCfg {
        file: file.to_string(),
        platform,
        channel,
        adc,
        adcbuf,
        profiles,
        chirps,
        frame,
        ignored,
    };
    cfg.check_cross_references()?;
    Ok(cfg)
}

fn check_profile(ctx: &Ctx<'_>, p: &ProfileCfg) -> Result<(), CfgError> {
    if !(1.0..=1000.0).contains(&p.start_freq_ghz) {
        return Err(ctx.err(format!(
            "startFreq = {} GHz is not a radar carrier (expected GHz, e.g. 77)",
            p.start_freq_ghz
        )));
    }
    for (name, v) in [
        ("idleTime", p.idle_time_us),
        ("adcStartTime", p.adc_start_time_us),
        ("rampEndTime", p.ramp_end_time_us),
    ] {
        if v < 0.0 {
            return Err(ctx.err(format!("{name} must not be negative, got {v} us")));
        }
    }
    if p.num_adc_samples < 2 {
        return Err(ctx.err(format!(
            "numAdcSamples = {} (need at least 2)",
            p.num_adc_samples
        )));
    }
    if p.dig_out_sample_rate_ksps <= 0.0 {
        return Err(ctx.err(format!(
            "digOutSampleRate must be positive, got {} ksps",
            p.dig_out_sample_rate_ksps
        )));
    }
    if p.freq_slope_mhz_per_us <= 0.0 {
        return Err(ctx.err(format!(
            "freqSlopeConst = {} MHz/us: only up-chirps (positive slope) are supported",
            p.freq_slope_mhz_per_us
        )));
    }
    let window_end =
        p.adc_start_time_us + p.num_adc_samples as f64 / p.dig_out_sample_rate_ksps * 1e3;
    if window_end > p.ramp_end_time_us + 1e-9 {
        return Err(ctx.err(format!(
            "the ADC samples until adcStartTime + numAdcSamples / digOutSampleRate = {:.3} us, after \
             rampEndTime = {} us",
            window_end, p.ramp_end_time_us
        )));
    }
    if !(0.0..=30.0).contains(&p.tx_out_power) {
        return Err(ctx.err(format!(
            "txOutPower (backoff, dB) = {} is outside 0..=30",
            p.tx_out_power
        )));
    }
    Ok(())
}

impl TiCfg {
    fn line_err(&self, line: usize, command: &str, reason: impl Into<String>) -> CfgError {
        CfgError::Line {
            file: self.file.clone(),
            line,
            command: command.to_string(),
            reason: reason.into(),
        }
    }

    /// Chirps that use unknown profiles or TX not enabled by channelCfg, profile/adcCfg and
    /// adcbufCfg contradictions.
    fn check_cross_references(&self) -> Result<(), CfgError> {
        for c in &self.chirps {
            if !self.profiles.iter().any(|p| p.profile_id == c.profile_id) {
                let ids: Vec<String> = self
                    .profiles
                    .iter()
                    .map(|p| format!("{} (line {})", p.profile_id, p.line))
                    .collect();
                return Err(self.line_err(
                    c.line,
                    "chirpCfg",
                    format!(
                        "references profile {}, which no profileCfg defines (defined: {})",
                        c.profile_id,
                        ids.join(", ")
                    ),
                ));
            }
            if c.tx_mask & !self.channel.tx_mask != 0 {
                return Err(self.line_err(
                    c.line,
                    "chirpCfg",
                    format!(
                        "txEnable = {} fires {}, not enabled by channelCfg txChannelEn = {} (line {})",
                        c.tx_mask,
                        tx_names(c.tx_mask & !self.channel.tx_mask),
                        self.channel.tx_mask,
                        self.channel.line
                    ),
                ));
            }
        }
        if let Some(b) = &self.adcbuf {
            let adc_complex = self.adc.output_fmt != AdcOutputFmt::Real;
            if b.complex != adc_complex {
                return Err(self.line_err(
                    b.line,
                    "adcbufCfg",
                    format!(
                        "adcOutputFmt = {} ({}) contradicts adcCfg adcOutputFmt on line {} ({})",
                        u8::from(!b.complex),
                        if b.complex { "complex" } else { "real" },
                        self.adc.line,
                        if adc_complex { "complex" } else { "real" }
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The profile with this id.
    pub fn profile(&self, id: u32) -> Option<&ProfileCfg> {
        self.profiles.iter().find(|p| p.profile_id == id)
    }

    /// The chirpCfg defining chirp index `idx`.
    pub fn chirp(&self, idx: u32) -> Option<&ChirpCfg> {
        self.chirps
            .iter()
            .find(|c| c.start_idx <= idx && idx <= c.end_idx)
    }

    /// The device, resolved as the module docs describe.
    pub fn device(&self, requested: Option<Device>) -> Device {
        requested
            .or(self.platform)
            .unwrap_or(if self.channel.tx_mask & 0b100 != 0 {
                Device::Xwr14xx
            } else {
                Device::Xwr16xx
            })
    }

    /// Physical RX indices enabled by channelCfg, ascending.
    pub fn rx_indices(&self) -> Vec<usize> {
        (0..4)
            .filter(|k| self.channel.rx_mask & (1 << k) != 0)
            .collect()
    }

    /// For each chirp of one loop (chirpStartIdx..=chirpEndIdx), the physical TX it fires,
    /// and its profile. Checks each chirp is defined, fires exactly one TX, no TX twice, one
    /// profile and no variations.
    pub fn frame_chirps(&self) -> Result<(Vec<usize>, &ProfileCfg), CfgError> {
        let f = &self.frame;
        let mut txs = Vec::new();
        let mut profile: Option<&ProfileCfg> = None;
        for idx in f.chirp_start_idx..=f.chirp_end_idx {
            let Some(c) = self.chirp(idx) else {
                let defined: Vec<String> = self
                    .chirps
                    .iter()
                    .map(|c| format!("{}..={} (line {})", c.start_idx, c.end_idx, c.line))
                    .collect();
                return Err(self.line_err(
                    f.line,
                    "frameCfg",
                    format!(
                        "chirp {idx} of chirps {}..={} is not defined by any chirpCfg (defined: {})",
                        f.chirp_start_idx,
                        f.chirp_end_idx,
                        defined.join(", ")
                    ),
                ));
            };
            if c.tx_mask.count_ones() != 1 {
                return Err(self.line_err(
                    c.line,
                    "chirpCfg",
                    format!(
                        "txEnable = {} fires {} transmitters in chirp {idx}: TDM-MIMO needs exactly one per chirp",
                        c.tx_mask,
                        c.tx_mask.count_ones()
                    ),
                ));
            }
            if c.start_freq_var_mhz != 0.0
                || c.freq_slope_var_mhz_per_us != 0.0
                || c.idle_time_var_us != 0.0
                || c.adc_start_time_var_us != 0.0
            {
                return Err(self.line_err(
                    c.line,
                    "chirpCfg",
                    "per-chirp variations (startFreqVar, freqSlopeVar, idleTimeVar, adcStartTimeVar) \
                     must be 0: the cube assumes identical chirps",
                ));
            }
            let tx = c.tx_mask.trailing_zeros() as usize;
            if let Some(slot) = txs.iter().position(|&t| t == tx) {
                return Err(self.line_err(
                    c.line,
                    "chirpCfg",
                    format!(
                        "chirp {idx} fires TX{} again (already chirp {}): each TX once per loop",
                        tx + 1,
                        f.chirp_start_idx as usize + slot
                    ),
                ));
            }
            txs.push(tx);
            let p = self.profile(c.profile_id).ok_or_else(|| {
                self.line_err(
                    c.line,
                    "chirpCfg",
                    format!("references undefined profile {}", c.profile_id),
                )
            })?;
            match profile {
                Some(q) if q.profile_id != p.profile_id => {
                    return Err(self.line_err(
                        c.line,
                        "chirpCfg",
                        format!(
                            "chirp {idx} uses profile {} but earlier chirps of the frame use profile {}: one profile per frame",
                            p.profile_id, q.profile_id
                        ),
                    ))
                }
                _ => profile = Some(p),
            }
        }
        // The frame defines at least one chirp, so `profile` is set.
        let profile =
            profile.ok_or_else(|| self.line_err(f.line, "frameCfg", "frame has no chirps"))?;
        Ok((txs, profile))
    }

    /// The [`RadarConfig`] this file describes (see the module docs), validated.
    pub fn to_radar_config(&self, options: &CfgOptions) -> Result<RadarConfig, CfgError> {
        let device = self.device(options.device);
        let (chirp_txs, p) = self.frame_chirps()?;
        if let Some(bad) =
            (0..3).find(|&k| self.channel.tx_mask & (1 << k) != 0 && k >= device.tx_count())
        {
            return Err(self.line_err(
                self.channel.line,
                "channelCfg",
                format!(
                    "enables TX{} but the {device} has {} transmitters",
                    bad + 1,
                    device.tx_count()
                ),
            ));
        }
        let mut tx_phys: Vec<usize> = chirp_txs.clone();
        tx_phys.sort_unstable();
        let tx: Vec<AntennaPosition> = tx_phys
            .iter()
            .map(|&k| device.tx_position(k))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                self.line_err(
                    self.frame.line,
                    "frameCfg",
                    format!("a chirp fires a TX the {device} does not have"),
                )
            })?;
        let tx_order: Vec<usize> = chirp_txs
            .iter()
            .map(|t| tx_phys.iter().position(|u| u == t).unwrap_or(0))
            .collect();
        let rx: Vec<AntennaPosition> = self
            .rx_indices()
            .into_iter()
            .filter_map(|k| device.rx_position(k))
            .collect();

        let slope = p.freq_slope_mhz_per_us * 1e12; // Hz/s
        let fs = p.dig_out_sample_rate_ksps * 1e3;
        let n = p.num_adc_samples as usize;
        let adc_format = match self.adc.output_fmt {
            AdcOutputFmt::Real => AdcFormat::Real,
            _ => AdcFormat::Complex,
        };
        let if_band = match adc_format {
            AdcFormat::Complex => fs,
            AdcFormat::Real => 0.5 * fs,
        };
        let unambiguous = if_band * SPEED_OF_LIGHT / (2.0 * slope);
        let max_range_m = match options.max_range_m {
            Some(r) => r,
            None => 0.9 * unambiguous,
        };
        let radar = RadarConfig {
            name: options
                .name
                .clone()
                .unwrap_or_else(|| format!("ti-{}", device.name())),
            start_frequency_hz: p.start_freq_ghz * 1e9 + slope * p.adc_start_time_us * 1e-6,
            bandwidth_hz: slope * n as f64 / fs,
            adc_samples: n,
            adc_sample_rate_hz: fs,
            adc_format,
            adc_bits: self.adc.bits,
            adc_full_scale_v: 1.0,
            chirp_period_s: (p.idle_time_us + p.ramp_end_time_us) * 1e-6,
            chirp_loops: self.frame.num_loops as usize,
            frame_rate_hz: 1e3 / self.frame.frame_periodicity_ms,
            tx,
            rx,
            tx_order,
            tx_power_dbm: MAX_TX_POWER_DBM - p.tx_out_power,
            tx_antenna_gain_dbi: options.tx_antenna_gain_dbi,
            rx_antenna_gain_dbi: options.rx_antenna_gain_dbi,
            element_beamwidth_az_deg: options.element_beamwidth_az_deg,
            element_beamwidth_el_deg: options.element_beamwidth_el_deg,
            noise_figure_db: options.noise_figure_db,
            rx_gain_db: (p.rx_gain & 0x3F) as f64,
            noise_temperature_k: 290.0,
            max_range_m,
            mount: options.mount,
        };
        radar.validate().map_err(|e| self.radar_err(e, p))?;
        Ok(radar)
    }

    fn radar_err(&self, e: ConfigError, p: &ProfileCfg) -> CfgError {
        let field = match &e {
            ConfigError::Invalid { field, .. } => *field,
            _ => "",
        };
        let (line, command) = match field {
            "tx" | "frame_rate_hz" | "chirp_loops" | "tx_order" => (self.frame.line, "frameCfg"),
            "rx" => (self.channel.line, "channelCfg"),
            "adc_bits" => (self.adc.line, "adcCfg"),
            "max_range_m"
            | "mount.height_m"
            | "element_beamwidth_az_deg"
            | "element_beamwidth_el_deg" => {
                let option: &'static str = field;
                return CfgError::Option {
                    file: self.file.clone(),
                    option,
                    reason: e.to_string(),
                };
            }
            _ => (p.line, "profileCfg"),
        };
        CfgError::Radar {
            file: self.file.clone(),
            line,
            command: command.to_string(),
            source: e,
        }
    }
}

fn tx_names(mask: u32) -> String {
    (0..3)
        .filter(|k| mask & (1 << k) != 0)
        .map(|k| format!("TX{}", k + 1))
        .collect::<Vec<_>>()
        .join("+")
}

/// Write a `.cfg` (mmWave SDK 2.x+ syntax) that [`parse_cfg`] turns back into `radar`'s
/// waveform, ADC and TDM order on `device`'s board: for test captures made by the simulator.
/// `radar`'s antennas must be a subset of the board's (matched by position, 1 µm).
pub fn write_cfg(radar: &RadarConfig, device: Device) -> Result<String, CfgError> {
    let opt = |reason: String| CfgError::Option {
        file: "<generated>".into(),
        option: "radar",
        reason,
    };
    let find = |pos: &AntennaPosition, tx: bool| -> Option<usize> {
        (0..4).find(|&k| {
            let q = if tx {
                device.tx_position(k)
            } else {
                device.rx_position(k)
            };
            q.is_some_and(|q| (q.y_m - pos.y_m).abs() < 1e-6 && (q.z_m - pos.z_m).abs() < 1e-6)
        })
    };
    let mut rx_mask = 0u32;
    for (i, r) in radar.rx.iter().enumerate() {
        let k = find(r, false)
            .ok_or_else(|| opt(format!("rx[{i}] is not an RX of the {device} board")))?;
        rx_mask |= 1 << k;
    }
    let mut tx_phys = Vec::new();
    for (i, t) in radar.tx.iter().enumerate() {
        tx_phys.push(
            find(t, true)
                .ok_or_else(|| opt(format!("tx[{i}] is not a TX of the {device} board")))?,
        );
    }
    if rx_mask.count_ones() as usize != radar.rx.len() {
        return Err(opt("two RX at the same position".into()));
    }
    let mut tx_mask = 0u32;
    for &k in &tx_phys {
        tx_mask |= 1 << k;
    }
    let fs = radar.adc_sample_rate_hz;
    let slope_mhz_us = radar.slope_hz_per_s() * 1e-12;
    let adc_start_us = 6.0;
    let sampling_us = radar.sampling_time_s() * 1e6;
    let ramp_end_us = adc_start_us + sampling_us + 1.0;
    let idle_us = radar.chirp_period_s * 1e6 - ramp_end_us;
    if idle_us < 2.0 {
        return Err(opt(format!(
            "chirp period {:.3} us leaves {:.3} us idle after a {:.3} us ramp",
            radar.chirp_period_s * 1e6,
            idle_us,
            ramp_end_us
        )));
    }
    let start_ghz =
        (radar.start_frequency_hz - radar.slope_hz_per_s() * adc_start_us * 1e-6) * 1e-9;
    let bits_code = match radar.adc_bits {
        12 => 0,
        14 => 1,
        16 => 2,
        b => return Err(opt(format!("adc_bits = {b}: the device has 12, 14 or 16"))),
    };
    let (adc_fmt, buf_fmt) = match radar.adc_format {
        AdcFormat::Complex => (1, 0),
        AdcFormat::Real => (0, 1),
    };
    let interleave = if device == Device::Xwr14xx { 0 } else { 1 };
    let mut s = String::new();
    let _ = writeln!(s, "% egoradar test capture: {}", radar.name);
    let _ = writeln!(
        s,
        "% Platform:{}",
        match device {
            Device::Xwr14xx => "xWR14xx",
            Device::Xwr16xx => "xWR16xx",
            Device::Xwr18xx => "xWR18xx",
        }
    );
    s.push_str("sensorStop\nflushCfg\ndfeDataOutputMode 1\n");
    let _ = writeln!(s, "channelCfg {rx_mask} {tx_mask} 0");
    let _ = writeln!(s, "adcCfg {bits_code} {adc_fmt}");
    let _ = writeln!(s, "adcbufCfg -1 {buf_fmt} 1 {interleave} 1");
    let _ = writeln!(
        s,
        "profileCfg 0 {} {} {} {} {} 0 {} 1 {} {} 0 0 {}",
        fmt_num(start_ghz),
        fmt_num(idle_us),
        fmt_num(adc_start_us),
        fmt_num(ramp_end_us),
        fmt_num(MAX_TX_POWER_DBM - radar.tx_power_dbm),
        fmt_num(slope_mhz_us),
        radar.adc_samples,
        fmt_num(fs * 1e-3),
        radar.rx_gain_db.round().clamp(0.0, 63.0) as u32
    );
    let order = radar.tdm_order();
    for (slot, &t) in order.iter().enumerate() {
        let _ = writeln!(s, "chirpCfg {slot} {slot} 0 0 0 0 0 {}", 1u32 << tx_phys[t]);
    }
    let _ = writeln!(
        s,
        "frameCfg 0 {} {} 0 {} 1 0",
        order.len() - 1,
        radar.chirp_loops,
        fmt_num(1e3 / radar.frame_rate_hz)
    );
    s.push_str("lowPower 0 0\nlvdsStreamCfg -1 0 1 0\nsensorStart\n");
    Ok(s)
}

/// A decimal with at most 9 fractional digits, trailing zeros dropped (`8.8`, not
/// `8.800000000000004`).
fn fmt_num(v: f64) -> String {
    let s = format!("{v:.9}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names() {
        assert_eq!(Device::parse("iwr1443"), Some(Device::Xwr14xx));
        assert_eq!(Device::parse("xWR16xx"), Some(Device::Xwr16xx));
        assert_eq!(Device::parse("AWR1843BOOST"), Some(Device::Xwr18xx));
        assert_eq!(Device::parse("foo"), None);
    }

    #[test]
    fn layouts_match_the_iwr1443_preset() {
        let preset = RadarConfig::preset("iwr1443").unwrap();
        for k in 0..3 {
            assert_eq!(Device::Xwr14xx.tx_position(k).unwrap(), preset.tx[k]);
        }
        for k in 0..4 {
            assert_eq!(Device::Xwr14xx.rx_position(k).unwrap(), preset.rx[k]);
        }
    }
}
