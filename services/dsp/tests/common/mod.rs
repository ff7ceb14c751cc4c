//! Scenes for the DSP tests, rendered by the capture crate's simulator.
#![allow(dead_code)]

use egoradar_capture::{RenderOptions, Scatterer, Scene, Simulator, Stationary, StraightLine};
use egoradar_types::config::RadarConfig;
use egoradar_types::frames::Se2;
use egoradar_types::msg::ComplexI16;

/// A point at (range, azimuth, elevation) from the radar at t = 0.
pub fn point(radar: &RadarConfig, range_m: f64, az: f64, el: f64, rcs: f64) -> Scatterer {
    let u = [az.cos() * el.cos(), az.sin() * el.cos(), el.sin()];
    let m = radar.mount;
    assert_eq!(m.yaw_rad, 0.0, "the helpers assume a forward-looking mount");
    Scatterer::new(
        [
            m.x_m + range_m * u[0],
            m.y_m + range_m * u[1],
            m.height_m + range_m * u[2],
        ],
        rcs,
    )
}

/// One scatterer whose range rate is `v_r` (approaching negative) and whose angles stay put:
/// the platform moves along the line of sight.
pub fn one_target(
    radar: &RadarConfig,
    range_m: f64,
    v_r: f64,
    az_deg: f64,
    seed: u64,
) -> Simulator {
    let az = az_deg.to_radians();
    let scene = Scene::new(vec![point(radar, range_m, az, 0.0, 1.0)], vec![]).unwrap();
    let line = StraightLine::new(Se2::IDENTITY, -v_r * az.cos(), -v_r * az.sin(), 10.0).unwrap();
    let options = RenderOptions {
        ghosts: false,
        noise: true,
        seed,
    };
    Simulator::from_parts(radar.clone(), scene, Box::new(line), 1, options).unwrap()
}

/// Several scatterers, the platform moving forward at `vx`.
pub fn scene(radar: &RadarConfig, points: Vec<Scatterer>, vx: f64, seed: u64) -> Simulator {
    let scene = Scene::new(points, vec![]).unwrap();
    let options = RenderOptions {
        ghosts: false,
        noise: true,
        seed,
    };
    if vx == 0.0 {
        Simulator::from_parts(
            radar.clone(),
            scene,
            Box::new(Stationary::new(Se2::IDENTITY)),
            1,
            options,
        )
        .unwrap()
    } else {
        let line = StraightLine::new(Se2::IDENTITY, vx, 0.0, 10.0).unwrap();
        Simulator::from_parts(radar.clone(), scene, Box::new(line), 1, options).unwrap()
    }
}

pub fn render(sim: &Simulator) -> Vec<ComplexI16> {
    let mut out = vec![ComplexI16::default(); sim.radar().samples_per_frame()];
    sim.render_frame(0, &mut out).unwrap();
    out
}

/// Time from the frame start to the middle of its chirps, s.
pub fn mid_frame_s(radar: &RadarConfig) -> f64 {
    0.5 * (radar.chirps_per_frame() - 1) as f64 * radar.chirp_period_s
}
