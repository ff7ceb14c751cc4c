//! The scenario suite through [`Simulator::new`]: frame counts, ground truth, the mount height
//! override, refusals by field, and that the radar has something in view all along every path.

use egoradar_types::config::RadarConfig;
use egoradar_types::frames::wrap_angle;

use super::render;
use crate::{Layout, PathShape, SceneKind, SimError, SimulationConfig, Simulator};

fn sim(radar: &str, cfg: &SimulationConfig) -> Result<Simulator, SimError> {
    Simulator::new(RadarConfig::preset(radar).unwrap(), cfg)
}

fn refused(radar: &str, cfg: &SimulationConfig) -> &'static str {
    match sim(radar, cfg) {
        Err(SimError::Invalid { field, .. }) => field,
        Err(other) => panic!("expected a refusal by field, got {other}"),
        Ok(_) => panic!("expected a refusal of {cfg:?}"),
    }
}

#[test]
fn a_loop_at_4_kmh_is_271_frames_at_10_hz_and_ends_at_its_start() {
    let mut cfg = SimulationConfig::scenario(Layout::Dense, PathShape::Loop, 4);
    cfg.speed_kmh = Some(4.0);
    let s = sim("wheelchair-79g", &cfg).unwrap();
    // 30 m at 4 km/h: 27 s, a frame at each 0.1 s including both ends.
    assert_eq!(s.frame_count(), 271);
    let (first, last) = (s.ground_truth(0), s.ground_truth(270));
    assert_eq!((first.x_m, first.y_m, first.yaw_rad), (0.0, 0.0, 0.0));
    assert!(last.x_m.hypot(last.y_m) < 1e-6 && wrap_angle(last.yaw_rad).abs() < 1e-6);
    // In a corner the ground truth turns at v / r = 63.7 deg/s.
    let fastest = (0..271)
        .map(|k| s.ground_truth(k).yaw_rate_rps.abs())
        .fold(0.0, f64::max);
    assert!((fastest.to_degrees() - 63.66).abs() < 0.05, "{fastest}");
    // The same scenario on the IWR1443 (5 Hz): half the frames.
    assert_eq!(sim("iwr1443", &cfg).unwrap().frame_count(), 136);
}

#[test]
fn the_mount_height_override_moves_the_radar_and_the_room_with_it() {
    let mut cfg = SimulationConfig::scenario(Layout::Sparse, PathShape::Straight, 2);
    cfg.mount_height_m = Some(0.5);
    let ground = sim("iwr1443", &cfg).unwrap();
    // The radar config published downstream carries it.
    assert_eq!(ground.radar().mount.height_m, 0.5);
    // Pillars are placed about the radar's height: lower on the ground platform.
    let mean_z = |s: &Simulator| {
        s.scatterers().iter().map(|p| p.position[2]).sum::<f64>() / s.scatterers().len() as f64
    };
    cfg.mount_height_m = None;
    let drone = sim("iwr1443", &cfg).unwrap();
    assert_eq!(drone.radar().mount.height_m, 1.5);
    assert!(mean_z(&drone) - mean_z(&ground) > 0.8);
    // The override applies to the seed scenes too.
    let mut p = SimulationConfig::pillars(1.0);
    p.mount_height_m = Some(0.4);
    let s = sim("wheelchair-79g", &p).unwrap();
    assert_eq!(s.radar().mount.height_m, 0.4);
    assert!(s
        .scatterers()
        .iter()
        .any(|q| (q.position[2] - 0.4).abs() < 1e-12));
    p.mount_height_m = Some(f64::NAN);
    assert_eq!(refused("wheelchair-79g", &p), "mount_height_m");
    p.mount_height_m = Some(0.0);
    assert_eq!(refused("wheelchair-79g", &p), "mount_height_m");
}

#[test]
fn scenario_settings_are_refused_by_field() {
    let wc = "wheelchair-79g";
    // Options of the scenario on a seed scene, and the other way round.
    let mut p = SimulationConfig::pillars(1.0);
    p.layout = Some(Layout::Sparse);
    assert_eq!(refused(wc, &p), "layout");
    let mut w = SimulationConfig::warehouse(1);
    w.corner_radius_m = Some(1.0);
    assert_eq!(refused("iwr1443", &w), "corner_radius_m");
    let mut s = SimulationConfig::scenario(Layout::Dense, PathShape::Loop, 1);
    s.flight = Some(2);
    assert_eq!(refused(wc, &s), "flight");
    // Faster than the wheelchair radar's unambiguous ±10.4 km/h.
    let mut fast = SimulationConfig::scenario(Layout::Dense, PathShape::Straight, 1);
    fast.speed_kmh = Some(12.0);
    assert_eq!(refused(wc, &fast), "speed_kmh");
    fast.speed_kmh = Some(0.0);
    assert_eq!(refused(wc, &fast), "speed_kmh");
    // A straight path has no corner; 8 km/h round 0.5 m corners is 127 deg/s.
    let mut st = SimulationConfig::scenario(Layout::Dense, PathShape::Straight, 1);
    st.corner_radius_m = Some(1.0);
    assert_eq!(refused(wc, &st), "corner_radius_m");
    let mut tight = SimulationConfig::scenario(Layout::Dense, PathShape::Loop, 1);
    tight.speed_kmh = Some(8.0);
    tight.corner_radius_m = Some(0.5);
    assert_eq!(refused(wc, &tight), "corner_radius_m");
    tight.speed_kmh = Some(4.0);
    tight.corner_radius_m = Some(1.0);
    tight.distance_m = Some(3.0);
    assert_eq!(refused(wc, &tight), "distance_m");
    // From a launch file's text: names checked, unknown keys refused.
    let cfg: SimulationConfig = toml::from_str(
        "scene = \"scenario\"\nlayout = \"corridor\"\npath = \"s_curve\"\ncorner_radius_m = 1.5\nmount_height_m = 0.5\n",
    )
    .unwrap();
    assert_eq!(cfg.scene, SceneKind::Scenario);
    assert_eq!(
        (cfg.layout, cfg.path),
        (Some(Layout::Corridor), Some(PathShape::SCurve))
    );
    let bad = toml::from_str::<SimulationConfig>("scene = \"scenario\"\nlayout = \"jungle\"\n");
    assert!(bad.unwrap_err().to_string().contains("jungle"));
    let typo = toml::from_str::<SimulationConfig>("scene = \"scenario\"\ncorner_radius = 1\n");
    assert!(typo.unwrap_err().to_string().contains("corner_radius"));
}

/// Every layout and path on both radars (the IWR1443 also at 0.3 m on a ground platform), six
/// seeds: at least a few scatterers in view in every second of the run, not only at the start.
#[test]
fn the_radar_has_something_in_view_all_along_every_scenario() {
    let mut worst = usize::MAX;
    for (radar, mount) in [
        ("wheelchair-79g", None),
        ("iwr1443", Some(0.3)),
        ("iwr1443", None),
    ] {
        for layout in Layout::ALL {
            for path in PathShape::ALL {
                if (layout, path) == (Layout::Corridor, PathShape::FigureEight) {
                    continue;
                }
                for seed in 1..=6 {
                    let mut cfg = SimulationConfig::scenario(layout, path, seed);
                    cfg.mount_height_m = mount;
                    let s = sim(radar, &cfg)
                        .unwrap_or_else(|e| panic!("{radar} {layout:?} {path:?} {seed}: {e}"));
                    let step = s.radar().frame_rate_hz as usize;
                    for k in (0..s.frame_count()).step_by(step) {
                        let n = s.model.frame_path_count(&s.scene, s.trajectory.as_ref(), k);
                        assert!(
                            n >= 3,
                            "{radar} {mount:?} {layout:?} {path:?} seed {seed}: {n} in view at frame {k}"
                        );
                        worst = worst.min(n);
                    }
                }
            }
        }
    }
    eprintln!("fewest scatterers in view in any sampled frame: {worst}");
}

/// A scenario renders like the seed scenes: no ADC saturation, the noise floor where it should be.
#[test]
fn scenarios_render_without_saturation() {
    for (radar, layout, path) in [
        ("wheelchair-79g", Layout::Ghosts, PathShape::Straight),
        ("iwr1443", Layout::Dense, PathShape::Loop),
        ("wheelchair-79g", Layout::Corridor, PathShape::Straight),
    ] {
        let s = sim(radar, &SimulationConfig::scenario(layout, path, 3)).unwrap();
        let (raw, stats) = render(&s, 5);
        assert!(stats.paths > 3, "{layout:?}: {} paths", stats.paths);
        assert_eq!(stats.saturated_samples, 0, "{layout:?} saturates");
        // Not silent either: well above the int16 quantisation.
        let rms = (raw
            .iter()
            .map(|c| f64::from(c.re).powi(2) + f64::from(c.im).powi(2))
            .sum::<f64>()
            / raw.len() as f64)
            .sqrt();
        assert!(
            rms > 4.0 * s.noise_rms_counts().max(1.0) / 2.0,
            "{layout:?}: rms {rms}"
        );
    }
}
