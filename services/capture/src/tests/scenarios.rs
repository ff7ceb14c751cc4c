//! Multipath ghosts, the seed scenarios' trajectories and frame counts, ground truth, and the
//! refusal of bad configurations.

use egoradar_types::config::RadarConfig;
use egoradar_types::frames::{wrap_angle, Se2};

use super::{render, Cube};
use crate::scenes::{self, FLIGHT_CORNER_RADIUS_M};
use crate::signal::expected_range_bin;
use crate::{
    RenderOptions, Scatterer, Scene, SimError, SimulationConfig, Simulator, Stationary, Trajectory,
    Wall,
};

fn refused_field(radar: &str, cfg: &SimulationConfig) -> &'static str {
    match Simulator::new(RadarConfig::preset(radar).unwrap(), cfg) {
        Err(SimError::Invalid { field, .. }) => field,
        Err(other) => panic!("expected a refusal by field, got {other}"),
        Ok(_) => panic!("expected a refusal of {cfg:?}"),
    }
}

/// A point 4 m ahead and a wall 1 m to the left: its image is at (4, 2), so the mixed paths
/// beat at (4 + √20)/2 m and the double bounce at √20 m.
#[test]
fn a_wall_makes_ghosts_at_the_image_ranges_only_when_ghosts_are_on() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let h = radar.mount.height_m;
    let scene = || {
        Scene::new(
            vec![Scatterer::new([4.0, 0.0, h], 2.0)],
            vec![Wall {
                a: [0.0, 1.0],
                b: [10.0, 1.0],
                z_min: 0.0,
                z_max: 3.0,
                reflection: -0.5,
                opaque: true,
            }],
        )
        .unwrap()
    };
    let profile = |ghosts: bool| {
        let options = RenderOptions {
            ghosts,
            noise: true,
            seed: 9,
        };
        let sim = Simulator::from_parts(
            radar.clone(),
            scene(),
            Box::new(Stationary::new(Se2::IDENTITY)),
            1,
            options,
        )
        .unwrap();
        let (raw, stats) = render(&sim, 0);
        (
            Cube::new(&radar, &raw).range_profile_windowed(1, true),
            stats.paths,
        )
    };
    let (with, paths_with) = profile(true);
    let (without, paths_without) = profile(false);
    assert_eq!((paths_with, paths_without), (4, 1));
    let image = (16.0f64 + 4.0).sqrt();
    let bin = |r: f64| expected_range_bin(&radar, r, 0.0).round() as usize;
    let noise_floor = {
        let mut v = without[150..250].to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let db = |p: f64| 10.0 * (p / noise_floor).log10();
    let (direct, mixed, double) = (bin(4.0), bin(0.5 * (4.0 + image)), bin(image));
    eprintln!(
        "direct {:.1} dB, mixed {:.1} dB (off: {:.1}), double {:.1} dB (off: {:.1}) over the noise",
        db(with[direct]),
        db(with[mixed]),
        db(without[mixed]),
        db(with[double]),
        db(without[double])
    );
    assert!(db(with[direct]) > 40.0);
    assert!(db(with[mixed]) > 25.0, "mixed-path ghost missing");
    assert!(db(with[double]) > 15.0, "double-bounce ghost missing");
    assert!(db(without[mixed]) < 10.0 && db(without[double]) < 10.0);
    // Mixed ghosts are weaker than the direct echo by about |Γ| times the spreading ratio.
    assert!(with[mixed] < with[direct]);
}

#[test]
fn pillars_at_1_kmh_for_10_m_is_360_frames_at_10_hz() {
    let radar = RadarConfig::preset("wheelchair-79g").unwrap();
    let slow = Simulator::new(radar.clone(), &SimulationConfig::pillars(1.0)).unwrap();
    assert_eq!(slow.frame_count(), 360);
    let fast = Simulator::new(radar, &SimulationConfig::pillars(6.0)).unwrap();
    assert_eq!(fast.frame_count(), 60);
    let g0 = slow.ground_truth(0);
    assert_eq!(
        (g0.stamp_ns, g0.x_m, g0.y_m, g0.yaw_rad),
        (0, 0.0, 0.0, 0.0)
    );
    assert_eq!(
        g0.z_m, 0.0,
        "base_link in odom (REP 105), not the radar height"
    );
    let last = slow.ground_truth(359);
    assert_eq!(last.stamp_ns, 35_900_000_000);
    assert!((last.x_m - 35.9 / 3.6).abs() < 1e-9 && last.y_m == 0.0);
    assert!((last.vx_mps - 1.0 / 3.6).abs() < 1e-12);
    // Pillars at the radar's height, rows either side of the path.
    assert!(slow
        .scatterers()
        .iter()
        .filter(|s| s.position[1].abs() < 2.0)
        .all(|s| (s.position[2] - 0.7).abs() < 1e-12));
}

#[test]
fn warehouse_flights_match_seed_001_frames_and_distance() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let mut total = 0.0;
    for (flight, frames) in [(1, 800), (2, 705), (3, 1000)] {
        let sim = Simulator::new(radar.clone(), &SimulationConfig::warehouse(flight)).unwrap();
        assert_eq!(sim.frame_count(), frames);
        let path = scenes::warehouse_flight(flight).unwrap();
        total += path.length_m();
        let speed = path.speed_mps();
        assert!((0.5..0.9).contains(&speed), "flight {flight}: {speed} m/s");
        // It ends where it started: back at the entrance of aisle 0, heading +x.
        let end = sim.ground_truth(frames - 1);
        assert!(end.x_m.hypot(end.y_m) < 1e-6 && end.yaw_rad.abs() < 1e-9);
        assert_eq!(
            sim.frame_stamp_ns(frames - 1),
            (frames as u64 - 1) * 200_000_000
        );
    }
    eprintln!("three flights: {total:.1} m");
    assert!((total - 350.0).abs() < 35.0, "{total} m");
}

#[test]
fn flights_are_continuous_with_bounded_yaw_rate_and_clear_of_the_racks() {
    let scene = scenes::warehouse_scene().unwrap();
    for flight in 1..=3 {
        let path = scenes::warehouse_flight(flight).unwrap();
        let v = path.speed_mps();
        let w_max = v / FLIGHT_CORNER_RADIUS_M;
        assert!(
            w_max < 10f64.to_radians() * 5.0,
            "more than 10 degrees per frame"
        );
        let dt = 0.01;
        // Short of the end, where the platform stops (and 140.8 s / 0.01 s rounds to the end).
        let steps = ((path.duration() - 1e-6) / dt) as usize;
        let mut prev = path.pose(0.0);
        let mut yaw_changed = 0.0;
        for i in 1..=steps {
            let t = i as f64 * dt;
            let p = path.pose(t);
            let step = (p.x - prev.x).hypot(p.y - prev.y);
            assert!(
                step <= v * dt * (1.0 + 1e-9) + 1e-12,
                "flight {flight} jumps at {t}"
            );
            let dyaw = wrap_angle(p.yaw - prev.yaw);
            assert!(
                dyaw.abs() <= w_max * dt * (1.0 + 1e-9) + 1e-12,
                "yaw jumps at {t}"
            );
            yaw_changed += dyaw.abs();
            let vel = path.velocity(t);
            assert!(vel.yaw_rate_rps.abs() <= w_max + 1e-12);
            assert!(
                (vel.vx_mps - v).abs() < 1e-12 && vel.vy_mps == 0.0,
                "flight {flight} t {t} {vel:?} v {v}"
            );
            // Velocity agrees with the pose: the finite difference in the body frame.
            let body = prev.between(&p);
            assert!((body.x / dt - v).abs() < 0.01 * v);
            // At least 0.6 m from every rack face and wall.
            for w in scene.walls() {
                let d = point_segment_distance([p.x, p.y], w.a, w.b);
                assert!(
                    d > 0.6,
                    "flight {flight} passes {d:.2} m from a wall at t = {t}"
                );
            }
            prev = p;
        }
        // Loops: the turns add up to whole turns of 360 degrees or more.
        assert!(yaw_changed > std::f64::consts::TAU - 0.01, "{yaw_changed}");
    }
}

fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let ap = [p[0] - a[0], p[1] - a[1]];
    let t = ((ap[0] * ab[0] + ap[1] * ab[1]) / (ab[0] * ab[0] + ab[1] * ab[1])).clamp(0.0, 1.0);
    (p[0] - a[0] - t * ab[0]).hypot(p[1] - a[1] - t * ab[1])
}

#[test]
fn ground_truth_velocity_is_the_derivative_of_the_pose() {
    let radar = RadarConfig::preset("iwr1443").unwrap();
    let sim = Simulator::new(radar, &SimulationConfig::warehouse(2)).unwrap();
    let traj = sim.trajectory();
    for k in (0..sim.frame_count()).step_by(7) {
        let g = sim.ground_truth(k);
        let t = sim.frame_time_s(k);
        let h = 1e-4;
        let (a, b) = (traj.pose(t), traj.pose(t + h));
        let d = a.between(&b);
        assert!((d.x / h - g.vx_mps).abs() < 1e-3, "frame {k}");
        assert!((d.y / h - g.vy_mps).abs() < 1e-3, "frame {k}");
        assert!((d.yaw / h - g.yaw_rate_rps).abs() < 1e-2, "frame {k}");
        assert!((g.x_m - a.x).abs() < 1e-12 && (g.yaw_rad - a.yaw).abs() < 1e-12);
    }
}

#[test]
fn seed_scenes_render_without_saturation() {
    let cases = [
        ("wheelchair-79g", SimulationConfig::pillars(6.0)),
        ("iwr1443", SimulationConfig::warehouse(1)),
    ];
    for (preset, mut cfg) in cases {
        cfg.max_frames = Some(1);
        let sim = Simulator::new(RadarConfig::preset(preset).unwrap(), &cfg).unwrap();
        let (_, stats) = render(&sim, 0);
        eprintln!("{preset}: {stats:?}");
        assert_eq!(stats.saturated_samples, 0);
        assert!(stats.paths > 10);
        assert!(matches!(
            sim.render_frame(1, &mut []),
            Err(SimError::FrameOutOfRange { .. })
        ));
        assert!(matches!(
            sim.render_frame(0, &mut []),
            Err(SimError::BufferSize { .. })
        ));
    }
}

#[test]
fn bad_configurations_are_refused_by_field() {
    let wc = "wheelchair-79g";
    // Seed 000's radar is unambiguous to about 10 km/h.
    assert_eq!(
        refused_field(wc, &SimulationConfig::pillars(12.0)),
        "speed_kmh"
    );
    assert_eq!(
        refused_field(wc, &SimulationConfig::pillars(f64::NAN)),
        "speed_kmh"
    );
    assert_eq!(
        refused_field(wc, &SimulationConfig::pillars(-1.0)),
        "speed_kmh"
    );
    let mut cfg = SimulationConfig::pillars(1.0);
    cfg.distance_m = Some(-1.0);
    assert_eq!(refused_field(wc, &cfg), "distance_m");
    cfg.distance_m = Some(f64::INFINITY);
    assert_eq!(refused_field(wc, &cfg), "distance_m");
    cfg.distance_m = None;
    cfg.flight = Some(1);
    assert_eq!(refused_field(wc, &cfg), "flight");
    cfg.flight = None;
    cfg.max_frames = Some(0);
    assert_eq!(refused_field(wc, &cfg), "max_frames");
    assert_eq!(
        refused_field("iwr1443", &SimulationConfig::warehouse(4)),
        "flight"
    );
    assert_eq!(
        refused_field("iwr1443", &SimulationConfig::warehouse(0)),
        "flight"
    );
    let mut w = SimulationConfig::warehouse(1);
    w.speed_kmh = Some(3.0);
    assert_eq!(refused_field("iwr1443", &w), "speed_kmh");

    // A radar that sees no further than 1.3 m does not fit the pillar corridor.
    let mut short = RadarConfig::preset(wc).unwrap();
    short.bandwidth_hz = 30e9;
    short.start_frequency_hz = 77.4e9;
    short.max_range_m = 1.0;
    short.validate().unwrap();
    match Simulator::new(short, &SimulationConfig::pillars(1.0)) {
        Err(SimError::Invalid { field, reason }) => {
            assert_eq!(field, "scene", "{reason}");
        }
        other => panic!("expected refusal, got {other:?}"),
    }
    // An element model that cannot be built.
    let mut wide = RadarConfig::preset(wc).unwrap();
    wide.element_beamwidth_az_deg = 200.0;
    assert_eq!(
        match Simulator::new(wide, &SimulationConfig::pillars(1.0)) {
            Err(SimError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        },
        "element_beamwidth_az_deg"
    );
}

#[test]
fn launch_file_sections_parse_with_defaults_and_refuse_unknown_keys() {
    let cfg: SimulationConfig = toml::from_str("scene = \"pillars\"\nspeed_kmh = 6\n").unwrap();
    assert_eq!(cfg.speed_kmh, Some(6.0));
    assert!(cfg.ghosts && cfg.noise && cfg.seed == 0 && cfg.max_frames.is_none());
    let w: SimulationConfig =
        toml::from_str("scene = \"warehouse\"\nflight = 3\nghosts = false\nseed = 5\n").unwrap();
    assert_eq!((w.flight, w.ghosts, w.seed), (Some(3), false, 5));
    let back: SimulationConfig = toml::from_str(&toml::to_string(&w).unwrap()).unwrap();
    assert_eq!(back, w);
    let err = toml::from_str::<SimulationConfig>("scene = \"pillars\"\nsped_kmh = 6\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("sped_kmh"), "{err}");
    assert!(toml::from_str::<SimulationConfig>("scene = \"moon\"\n").is_err());
    // The flight's trajectory is a Trajectory like any other.
    let t: &dyn Trajectory = &scenes::warehouse_flight(1).unwrap();
    assert!(t.duration() > 100.0);
}
