//! A simulated run written as a TI capture: the DCA1000 `adc_data.bin` (the simulator's
//! int16 cubes in the device's LVDS layout, [`crate::dca1000`]), the mmWave SDK `.cfg`
//! that describes its waveform, ADC and TDM order ([`crate::ti_cfg::write_cfg`]), the radar
//! configuration for what a `.cfg` does not carry (`radar.toml`: RF front end, mount,
//! maximum range) and the ground truth (`groundtruth.tum`).
//!
//! The export refuses a radar that a TI board cannot be: antennas off the board's positions
//! ([`crate::ti_cfg::fit_device`]), or a waveform the `.cfg` does not read back exactly
//! (with `radar.toml`'s values, the `.cfg` must give the simulated radar bit for bit, so a
//! run on the capture processes the same configuration as the simulated run). The ground
//! truth is written with the shortest decimals that read back as the same `f64`s.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use egoradar_types::config::RadarConfig;
use egoradar_types::frames::TumPose;
use egoradar_types::msg::ComplexI16;

use crate::dca1000::{BinError, BinLayout, Dca1000Writer};
use crate::ti_cfg::{
    fit_device, parse_cfg, radar_differences, write_cfg, CfgError, CfgOptions, Device,
};
use crate::{SimError, Simulator};

/// The capture file.
pub const BIN_FILE: &str = "adc_data.bin";
/// The mmWave SDK configuration.
pub const CFG_FILE: &str = "profile.cfg";
/// The radar configuration (TOML) for the values the `.cfg` does not carry.
pub const RADAR_FILE: &str = "radar.toml";
/// The ground truth, TUM.
pub const GROUND_TRUTH_FILE: &str = "groundtruth.tum";

/// Boards tried, in order, when no device is asked for.
pub const DEVICE_ORDER: [Device; 3] = [Device::Xwr14xx, Device::Xwr18xx, Device::Xwr16xx];

/// How to export.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExportOptions {
    /// The board; `None` takes the first of [`DEVICE_ORDER`] that holds the radar.
    pub device: Option<Device>,
    /// LVDS lanes, if not the device's default.
    pub lanes: Option<usize>,
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    pub device: Device,
    pub frames: usize,
    pub frame_bytes: usize,
    /// Frames in which the simulator clipped samples at the int16 full scale.
    pub saturated_frames: usize,
    pub bin: PathBuf,
    pub cfg: PathBuf,
    pub radar: PathBuf,
    pub ground_truth: PathBuf,
}

/// An export refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Cfg(#[from] CfgError),
    #[error(transparent)]
    Bin(#[from] BinError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(
        "the .cfg written for radar `{radar}` on the {device} reads back as a different radar \
         ({}): a run on the capture would not process the simulated configuration",
        differences.join("; ")
    )]
    NotExact {
        radar: String,
        device: Device,
        differences: Vec<String>,
    },
    #[error("{file}: {reason}")]
    Io { file: String, reason: String },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ExportError + '_ {
    move |e| ExportError::Io {
        file: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// The `.cfg` text for `sim`'s radar on `device` (or the first board that holds it), after
/// checking it reads back as the radar exactly; with the parsed `.cfg`'s layout.
pub fn cfg_for(
    sim: &Simulator,
    options: &ExportOptions,
) -> Result<(Device, String, BinLayout), ExportError> {
    let radar = sim.radar();
    let device = match options.device {
        Some(d) => d,
        None => fit_device(radar, &DEVICE_ORDER)?,
    };
    let text = write_cfg(radar, device)?;
    let parsed = parse_cfg(&text, CFG_FILE)?;
    let back = parsed.to_radar_config(&CfgOptions {
        device: Some(device),
        ..CfgOptions::from_radar(radar)
    })?;
    let differences = radar_differences(&back, radar);
    if !differences.is_empty() {
        return Err(ExportError::NotExact {
            radar: radar.name.clone(),
            device,
            differences,
        });
    }
    let mut layout = BinLayout::from_cfg(&parsed, device, &back)?;
    if let Some(l) = options.lanes {
        layout = layout.with_lanes(l)?;
    }
    Ok((device, text, layout))
}

/// `radar` re-expressed on `device`'s BOOST board, the closest TI radar to one no board
/// holds: the board's RX (physical RX1.., as many as `radar` has) and TX (TX1.., as many as
/// `radar` has; the azimuth TX first in the TDM order, as the `iwr1443` preset), waveform, RF
/// front end and mount unchanged, named `<name>-on-<device>`. A different array: on the
/// xWR14xx/18xx 3 TX give 8 azimuth and 4 elevated virtual elements at 1.95 mm, not the
/// 12-element row of `wheelchair-79g`.
pub fn on_board(radar: &RadarConfig, device: Device) -> Result<RadarConfig, ExportError> {
    let refuse = |reason: String| {
        ExportError::Cfg(CfgError::Option {
            file: "<generated>".into(),
            option: "radar",
            reason,
        })
    };
    if radar.n_tx() > device.tx_count() || radar.n_rx() > device.rx_count() {
        return Err(refuse(format!(
            "radar `{}` has {} TX and {} RX; the {device} board has {} and {}",
            radar.name,
            radar.n_tx(),
            radar.n_rx(),
            device.tx_count(),
            device.rx_count()
        )));
    }
    let mut r = radar.clone();
    r.tx = (0..radar.n_tx())
        .filter_map(|k| device.tx_position(k))
        .collect();
    r.rx = (0..radar.n_rx())
        .filter_map(|k| device.rx_position(k))
        .collect();
    // Azimuth TX (z = 0) first, then the raised ones, each group in physical order.
    let mut order: Vec<usize> = (0..r.tx.len()).collect();
    order.sort_by_key(|&k| (r.tx[k].z_m != 0.0, k));
    r.tx_order = order;
    r.name = format!("{}-on-{}", radar.name, device.name());
    r.validate().map_err(|e| refuse(e.to_string()))?;
    Ok(r)
}

/// One TUM line whose numbers read back as the same `f64`s (Rust's shortest round-trip
/// decimals, never in exponent form).
pub fn exact_tum_line(p: &TumPose) -> String {
    let (qz, qw) = ((0.5 * p.yaw).sin(), (0.5 * p.yaw).cos());
    format!(
        "{}.{:09} {} {} {} 0 0 {} {}\n",
        p.stamp_ns / 1_000_000_000,
        p.stamp_ns % 1_000_000_000,
        p.x,
        p.y,
        p.z,
        qz,
        qw
    )
}

/// Write `sim`'s whole run into `dir` ([`BIN_FILE`], [`CFG_FILE`], [`RADAR_FILE`],
/// [`GROUND_TRUTH_FILE`]); `progress(done, total)` after each frame. Frames are rendered in
/// order, one cube buffer, the file written as they come.
pub fn export_simulation(
    sim: &Simulator,
    dir: &Path,
    options: &ExportOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ExportReport, ExportError> {
    let (device, text, layout) = cfg_for(sim, options)?;
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let cfg = dir.join(CFG_FILE);
    std::fs::write(&cfg, &text).map_err(io_err(&cfg))?;
    let radar = dir.join(RADAR_FILE);
    std::fs::write(&radar, sim.radar().to_toml()).map_err(io_err(&radar))?;

    let ground_truth = dir.join(GROUND_TRUTH_FILE);
    let mut gt = BufWriter::new(File::create(&ground_truth).map_err(io_err(&ground_truth))?);
    gt.write_all(egoradar_types::frames::tum_header("odom").as_bytes())
        .map_err(io_err(&ground_truth))?;
    for p in sim.ground_truth_tum() {
        gt.write_all(exact_tum_line(&p).as_bytes())
            .map_err(io_err(&ground_truth))?;
    }
    gt.flush().map_err(io_err(&ground_truth))?;

    let bin = dir.join(BIN_FILE);
    let frame_bytes = layout.frame_bytes();
    let mut w = Dca1000Writer::create(&bin, layout)?;
    let mut cube = vec![ComplexI16::default(); sim.radar().samples_per_frame()];
    let frames = sim.frame_count();
    let mut saturated_frames = 0;
    for k in 0..frames {
        let stats = sim.render_frame(k, &mut cube)?;
        if stats.saturated_samples > 0 {
            saturated_frames += 1;
        }
        w.write_frame(&cube).map_err(|e| match e {
            BinError::Io { offset, reason, .. } => ExportError::Io {
                file: format!("{} at byte offset {offset}", bin.display()),
                reason,
            },
            e => e.into(),
        })?;
        progress(k + 1, frames);
    }
    w.finish().map_err(|e| match e {
        BinError::Io { reason, .. } => ExportError::Io {
            file: bin.display().to_string(),
            reason,
        },
        e => e.into(),
    })?;
    Ok(ExportReport {
        device,
        frames,
        frame_bytes,
        saturated_frames,
        bin,
        cfg,
        radar,
        ground_truth,
    })
}
