//! Write a seed scenario's world and ground truth for plotting: `scatterers.csv`
//! (x, y, z, rcs), `walls.csv` (x0, y0, x1, y1, z_min, z_max, reflection, opaque) and
//! `ground_truth.tum`.
//!
//! `cargo run -p egoradar-capture --example scene_dump -- <pillars|warehouse> [speed_kmh|flight] <out_dir>`
//! `cargo run -p egoradar-capture --example scene_dump -- scenario <layout> <path> <seed> <out_dir> [radar]`

use std::fmt::Write as _;
use std::path::PathBuf;

use egoradar_capture::{SimulationConfig, Simulator};
use egoradar_types::config::RadarConfig;
use egoradar_types::frames::format_tum;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: scene_dump <pillars|warehouse> [speed_kmh|flight] <out_dir>\n       \
                 scene_dump scenario <layout> <path> <seed> <out_dir> [radar]";
    if args.first().map(String::as_str) == Some("scenario") {
        let [_, layout, path, seed, out, rest @ ..] = args.as_slice() else {
            return Err(usage.into());
        };
        let text = format!(
            "scene = \"scenario\"\nlayout = \"{layout}\"\npath = \"{path}\"\nseed = {seed}\n"
        );
        let cfg: SimulationConfig = toml::from_str(&text)?;
        let preset = rest.first().map_or("wheelchair-79g", String::as_str);
        let sim = Simulator::new(RadarConfig::preset(preset)?, &cfg)?;
        return dump(&sim, &PathBuf::from(out));
    }
    let (scene, param, out) = match args.as_slice() {
        [scene, out] => (scene.as_str(), None, out),
        [scene, param, out] => (scene.as_str(), Some(param.parse::<f64>()?), out),
        _ => return Err(usage.into()),
    };
    let (preset, cfg) = match scene {
        "pillars" => (
            "wheelchair-79g",
            SimulationConfig::pillars(param.unwrap_or(1.0)),
        ),
        "warehouse" => (
            "iwr1443",
            SimulationConfig::warehouse(param.unwrap_or(1.0) as u32),
        ),
        _ => return Err(usage.into()),
    };
    let sim = Simulator::new(RadarConfig::preset(preset)?, &cfg)?;
    dump(&sim, &PathBuf::from(out))
}

fn dump(sim: &Simulator, dir: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(dir)?;
    let mut csv = String::from("x,y,z,rcs_m2\n");
    for s in sim.scatterers() {
        let [x, y, z] = s.position;
        writeln!(csv, "{x:.4},{y:.4},{z:.4},{:.4}", s.rcs_m2)?;
    }
    std::fs::write(dir.join("scatterers.csv"), csv)?;
    let mut csv = String::from("x0,y0,x1,y1,z_min,z_max,reflection,opaque\n");
    for w in sim.scene().walls() {
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{}",
            w.a[0], w.a[1], w.b[0], w.b[1], w.z_min, w.z_max, w.reflection, w.opaque
        )?;
    }
    std::fs::write(dir.join("walls.csv"), csv)?;
    std::fs::write(
        dir.join("ground_truth.tum"),
        format_tum("odom", &sim.ground_truth_tum()),
    )?;
    println!(
        "{} scatterers, {} walls, {} frames written to {}",
        sim.scatterers().len(),
        sim.scene().walls().len(),
        sim.frame_count(),
        dir.display()
    );
    Ok(())
}
