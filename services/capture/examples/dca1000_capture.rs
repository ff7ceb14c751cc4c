//! Write a simulated DCA1000 capture in TI's layout, with the mmWave SDK `.cfg` that
//! describes it, for `source = "dca1000"` and `launch/dca1000-file.toml`:
//!
//! ```text
//! cargo run --release -p egoradar-capture --example dca1000_capture -- \
//!     OUT_DIR [--device xwr14xx|xwr16xx|xwr18xx] [--frames N] [--flight 1|2|3] [--lanes 2|4]
//! ```
//!
//! Writes `OUT_DIR/adc_data.bin`, `OUT_DIR/profile.cfg` and `OUT_DIR/ground_truth.tum`. The
//! radar is the `iwr1443` preset (on the xWR16xx: its first two TX, 2 λ apart), the scene
//! the warehouse flight.

use std::path::PathBuf;

use egoradar_capture::dca1000::{BinLayout, Dca1000Writer};
use egoradar_capture::ti_cfg::{parse_cfg, write_cfg, CfgOptions, Device};
use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::msg::ComplexI16;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut out: Option<PathBuf> = None;
    let mut device = Device::Xwr14xx;
    let mut frames: Option<usize> = None;
    let mut flight = 1u32;
    let mut lanes: Option<usize> = None;
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--device" => {
                let v = value("--device")?;
                device = Device::parse(&v).ok_or(format!("unknown device `{v}`"))?;
            }
            "--frames" => frames = Some(value("--frames")?.parse()?),
            "--flight" => flight = value("--flight")?.parse()?,
            "--lanes" => lanes = Some(value("--lanes")?.parse()?),
            "-h" | "--help" => {
                println!(
                    "dca1000_capture OUT_DIR [--device D] [--frames N] [--flight F] [--lanes L]"
                );
                return Ok(());
            }
            other if out.is_none() && !other.starts_with('-') => out = Some(other.into()),
            other => return Err(format!("unexpected argument `{other}`").into()),
        }
    }
    let out = out.ok_or("missing OUT_DIR")?;
    std::fs::create_dir_all(&out)?;

    let mut radar = RadarConfig::preset("iwr1443")?;
    if device == Device::Xwr16xx {
        radar.tx = vec![
            device.tx_position(0).expect("TX1"),
            device.tx_position(1).expect("TX2"),
        ];
        radar.tx_order = vec![];
    }
    let text = write_cfg(&radar, device)?;
    let cfg = parse_cfg(&text, "profile.cfg")?;
    // The radar as the reader will see it, with the preset's mount and range.
    let radar = cfg.to_radar_config(&CfgOptions {
        device: Some(device),
        max_range_m: Some(radar.max_range_m),
        mount: radar.mount,
        ..Default::default()
    })?;
    let mut sim_cfg = SimulationConfig::warehouse(flight);
    sim_cfg.max_frames = frames;
    let sim = Simulator::new(radar.clone(), &sim_cfg)?;
    let mut layout = BinLayout::from_cfg(&cfg, device, &radar)?;
    if let Some(l) = lanes {
        layout = layout.with_lanes(l)?;
    }
    std::fs::write(out.join("profile.cfg"), &text)?;
    let mut w = Dca1000Writer::create(&out.join("adc_data.bin"), layout)?;
    let mut cube = vec![ComplexI16::default(); radar.samples_per_frame()];
    for k in 0..sim.frame_count() {
        sim.render_frame(k, &mut cube)?;
        w.write_frame(&cube)?;
        if k % 50 == 0 {
            eprintln!("frame {k}/{}", sim.frame_count());
        }
    }
    w.finish()?;
    std::fs::write(
        out.join("ground_truth.tum"),
        egoradar_types::frames::format_tum("odom", &sim.ground_truth_tum()),
    )?;
    println!(
        "{} frames of {} ({}) in {}",
        sim.frame_count(),
        device,
        radar.name,
        out.display()
    );
    Ok(())
}
