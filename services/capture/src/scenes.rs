//! The two seed scenes and their trajectories, in `odom`: the platform starts at the
//! origin with yaw 0.
//!
//! * `pillars` (seed 000): a 6 m wide corridor with two rows of pillars 1.5 m either side of
//!   the wheelchair's straight path, every 2 m, continuing 12 m past the end of the drive,
//!   three more pillars on the centre line beyond the stopping point, and small fittings on
//!   the corridor walls, which reflect (ghosts).
//! * `warehouse` (seed 001): five rows of shelving racks (uprights, shelf beams and stored
//!   goods as point scatterers; the rack faces reflect and hide what is behind them) making
//!   four aisles, cross aisles at both ends, outer walls, a few pallet stacks. Three flights
//!   of loops through the aisles in different orders, at the radar's height, with rounded
//!   corners and the yaw along the path.
//!
//! The random variations (RCS, stored goods) use a fixed seed: the world is the same in every
//! run and only the noise follows the run's seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal};

use crate::scene::{Scatterer, Scene, Wall};
use crate::trajectory::WaypointPath;
use crate::SimError;

const SCENE_SEED: u64 = 0x5eed_0000_0000_0001;

/// Lateral offset of the pillar rows from the path, m.
pub const PILLAR_ROW_OFFSET_M: f64 = 1.5;
/// Spacing of the pillars along a row, m.
pub const PILLAR_SPACING_M: f64 = 2.0;
/// Corridor half-width (walls at ±this), m.
pub const CORRIDOR_HALF_WIDTH_M: f64 = 3.0;

fn lognormal(median: f64, sigma_ln: f64) -> LogNormal<f64> {
    // Parameters are constants of this module: finite and positive.
    LogNormal::new(median.ln(), sigma_ln).unwrap_or_else(|_| unreachable!())
}

fn wall(a: [f64; 2], b: [f64; 2], z_max: f64, reflection: f64) -> Wall {
    Wall {
        a,
        b,
        z_min: 0.0,
        z_max,
        reflection,
        opaque: true,
    }
}

/// The pillar corridor for a straight drive of `distance_m` along +x, pillars at the radar
/// height `radar_height_m`.
pub fn pillars_scene(distance_m: f64, radar_height_m: f64) -> Result<Scene, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(SCENE_SEED);
    let pillar_rcs = lognormal(3.0, 0.35);
    let fitting_rcs = lognormal(0.4, 0.5);
    let mut scatterers = Vec::new();
    let x_last = distance_m + 12.0;
    let mut x = PILLAR_SPACING_M;
    while x <= x_last + 1e-9 {
        for side in [1.0, -1.0] {
            let rcs = pillar_rcs.sample(&mut rng).clamp(1.0, 8.0);
            scatterers.push(Scatterer::new(
                [x, side * PILLAR_ROW_OFFSET_M, radar_height_m],
                rcs,
            ));
        }
        x += PILLAR_SPACING_M;
    }
    // Further ahead, on the centre line past the point where the wheelchair stops.
    for dx in [3.0, 5.0, 7.0] {
        let rcs = pillar_rcs.sample(&mut rng).clamp(1.0, 8.0);
        scatterers.push(Scatterer::new([distance_m + dx, 0.0, radar_height_m], rcs));
    }
    let x0 = -3.0;
    let x1 = distance_m + 16.0;
    // Door frames, extinguishers, signs: weak scatterers just in front of the walls.
    let mut x = 1.0;
    while x < x1 {
        for side in [1.0, -1.0] {
            let z = radar_height_m + rng.gen_range(-0.3..0.3);
            scatterers.push(Scatterer::new(
                [
                    x + rng.gen_range(-0.5..0.5),
                    side * (CORRIDOR_HALF_WIDTH_M - 0.02),
                    z.max(0.05),
                ],
                fitting_rcs.sample(&mut rng).clamp(0.05, 2.0),
            ));
        }
        x += 4.0;
    }
    let h = CORRIDOR_HALF_WIDTH_M;
    let walls = vec![
        wall([x0, h], [x1, h], 3.0, -0.5),
        wall([x0, -h], [x1, -h], 3.0, -0.5),
        wall([x1, -h], [x1, h], 3.0, -0.5),
        wall([x0, -h], [x0, h], 3.0, -0.5),
    ];
    Scene::new(scatterers, walls)
}

/// Distance between aisle centre lines (and between rack rows), m.
pub const AISLE_PITCH_M: f64 = 3.5;
/// Number of aisles.
pub const AISLES: usize = 4;
/// Rack rows run along x between these.
pub const RACK_X: [f64; 2] = [0.0, 14.0];
/// Depth of a rack row, m.
pub const RACK_DEPTH_M: f64 = 1.1;
pub const RACK_HEIGHT_M: f64 = 4.0;
/// Centre lines of the cross aisles, m.
pub const CROSS_AISLE_X: [f64; 2] = [-2.5, 16.5];
/// Outer walls: x_min, x_max, y_min, y_max.
pub const WAREHOUSE_WALLS: [f64; 4] = [-5.0, 19.0, -3.5, 14.0];
/// Corner radius of the flights, m (yaw rate at most speed / radius).
pub const FLIGHT_CORNER_RADIUS_M: f64 = 1.2;
/// Frames of the three flights at the seed's 5 Hz (seed 001, Table 2).
pub const FLIGHT_FRAMES: [usize; 3] = [800, 705, 1000];
/// The seed's frame rate, Hz.
pub const FLIGHT_FRAME_RATE_HZ: f64 = 5.0;
/// Aisles visited by each flight, alternately towards +x and -x, ending back at the start.
/// Like seed 001's flights, each revisits aisles that look like their neighbours: flight 1
/// flies aisle 0 twice towards +x; flight 2 flies aisle 0 back towards −x and closes on its
/// start through a loop in the cross aisle; flight 3 flies aisles 0 and 2 twice in the same
/// direction and aisle 1 once each way. Every flight ends by re-entering aisle 0 at its start.
pub const FLIGHT_AISLES: [&[usize]; 3] = [&[0, 2, 0, 3], &[0, 1, 2, 0], &[0, 1, 0, 2, 1, 2]];

fn aisle_y(a: usize) -> f64 {
    a as f64 * AISLE_PITCH_M
}

fn rack_row_y(i: usize) -> f64 {
    (i as f64 - 0.5) * AISLE_PITCH_M
}

/// The warehouse (the same for every flight).
pub fn warehouse_scene() -> Result<Scene, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(SCENE_SEED ^ 0x0001);
    let upright_rcs = lognormal(0.8, 0.4);
    let beam_rcs = lognormal(0.1, 0.5);
    let goods_rcs = lognormal(1.0, 0.6);
    let wall_rcs = lognormal(1.5, 0.4);
    let mut scatterers = Vec::new();
    let mut walls = Vec::new();
    let [x0, x1] = RACK_X;
    let half = 0.5 * RACK_DEPTH_M;
    let uprights: Vec<f64> = (0..=5).map(|i| x0 + i as f64 * (x1 - x0) / 5.0).collect();
    let beam_levels = [0.15, 1.35, 2.55, 3.75];
    for row in 0..=AISLES {
        let yc = rack_row_y(row);
        for side in [1.0, -1.0] {
            // Scatterers sit just outside the face so that the face hides them only from the
            // other side.
            let y_face = yc + side * (half + 0.01);
            for &xu in &uprights {
                let x = if xu <= x0 {
                    xu - 0.01
                } else if xu >= x1 {
                    xu + 0.01
                } else {
                    xu
                };
                for level in 0..6 {
                    let z = 0.3 + 0.6 * level as f64;
                    let rcs = upright_rcs.sample(&mut rng).clamp(0.1, 5.0);
                    scatterers.push(Scatterer::new([x, y_face, z], rcs));
                }
            }
            for &z in &beam_levels {
                for i in 0..20 {
                    let x = x0 + 0.35 + 0.7 * i as f64;
                    let rcs = beam_rcs.sample(&mut rng).clamp(0.01, 1.0);
                    scatterers.push(Scatterer::new([x, y_face, z], rcs));
                }
            }
            for bay in 0..5 {
                for level in 0..3 {
                    if rng.gen_bool(0.3) {
                        continue; // an empty shelf
                    }
                    let boxes = rng.gen_range(1..=2);
                    for _ in 0..boxes {
                        let x = rng.gen_range(uprights[bay] + 0.2..uprights[bay + 1] - 0.2);
                        let z =
                            rng.gen_range(beam_levels[level] + 0.2..beam_levels[level + 1] - 0.1);
                        let y = yc + side * (half + rng.gen_range(0.02..0.12));
                        let rcs = goods_rcs.sample(&mut rng).clamp(0.05, 10.0);
                        scatterers.push(Scatterer::new([x, y, z], rcs));
                    }
                }
            }
        }
        // End frames facing the cross aisles.
        for (x, out) in [(x0, -0.01), (x1, 0.01)] {
            for level in 0..4 {
                let rcs = upright_rcs.sample(&mut rng).clamp(0.1, 5.0);
                scatterers.push(Scatterer::new([x + out, yc, 0.5 + level as f64], rcs));
            }
        }
        let (ya, yb) = (yc - half, yc + half);
        walls.push(wall([x0, yb], [x1, yb], RACK_HEIGHT_M, -0.3));
        walls.push(wall([x0, ya], [x1, ya], RACK_HEIGHT_M, -0.3));
        walls.push(wall([x0, ya], [x0, yb], RACK_HEIGHT_M, -0.3));
        walls.push(wall([x1, ya], [x1, yb], RACK_HEIGHT_M, -0.3));
    }
    let [wx0, wx1, wy0, wy1] = WAREHOUSE_WALLS;
    let corners = [[wx0, wy0], [wx1, wy0], [wx1, wy1], [wx0, wy1]];
    for i in 0..4 {
        let (a, b) = (corners[i], corners[(i + 1) % 4]);
        walls.push(wall(a, b, 6.0, -0.6));
        // Columns, doors, pipes: every 3 m, 2 cm inside the wall.
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let inward = [-dir[1], dir[0]]; // the corners run counter-clockwise
        let mut s = 1.5;
        while s < len - 0.5 {
            let z = rng.gen_range(0.8..2.5);
            let rcs = wall_rcs.sample(&mut rng).clamp(0.2, 10.0);
            scatterers.push(Scatterer::new(
                [
                    a[0] + dir[0] * s + inward[0] * 0.02,
                    a[1] + dir[1] * s + inward[1] * 0.02,
                    z,
                ],
                rcs,
            ));
            s += 3.0;
        }
    }
    // Pallet stacks in the cross aisles, clear of the flight lines: landmarks.
    for centre in [[-4.2, 5.25], [-4.2, 12.0], [18.2, 1.75], [18.2, 8.75]] {
        for (dx, dy) in [(-0.4, -0.5), (0.4, -0.5), (-0.4, 0.5), (0.4, 0.5)] {
            for z in [0.3, 1.1] {
                scatterers.push(Scatterer::new(
                    [centre[0] + dx, centre[1] + dy, z],
                    rng.gen_range(1.0..4.0),
                ));
            }
        }
    }
    Scene::new(scatterers, walls)
}

/// Waypoints of a flight through the aisles `aisles` (starting in aisle 0 at the rack
/// entrance heading +x, alternating direction, back to the start at the end). A flight whose
/// last aisle is aisle 0 (flown towards −x) turns back into it through a loop in the cross
/// aisle (1.2 m from the outer wall, 1.3 m from the rack ends), since the path cannot U-turn.
pub fn flight_waypoints(aisles: &[usize]) -> Result<Vec<[f64; 2]>, SimError> {
    if aisles.first() != Some(&0)
        || !aisles.len().is_multiple_of(2)
        || aisles.iter().any(|&a| a >= AISLES)
        || aisles.windows(2).any(|w| w[0] == w[1])
    {
        return Err(SimError::invalid(
            "flight",
            "a flight starts in aisle 0 and visits an even number of existing aisles, never the same one twice in a row",
        ));
    }
    let [xa, xb] = CROSS_AISLE_X;
    let mut w = vec![[RACK_X[0], aisle_y(0)]];
    for (i, &a) in aisles.iter().enumerate() {
        let (from, to) = if i % 2 == 0 { (xa, xb) } else { (xb, xa) };
        if i > 0 {
            w.push([from, aisle_y(a)]);
        }
        w.push([to, aisle_y(a)]);
    }
    if aisles.last() == Some(&0) {
        // Replace the end in the cross aisle by a loop: on past it, up to the next aisle's
        // line, back towards the racks and down into aisle 0 heading +x.
        w.pop();
        let (x_out, x_in) = (WAREHOUSE_WALLS[0] + 1.2, RACK_X[0] - 1.3);
        w.push([x_out, aisle_y(0)]);
        w.push([x_out, aisle_y(1)]);
        w.push([x_in, aisle_y(1)]);
        w.push([x_in, aisle_y(0)]);
    } else {
        w.push([xa, aisle_y(0)]);
    }
    w.push([RACK_X[0], aisle_y(0)]);
    Ok(w)
}

/// Flight `flight` (1..=3): the waypoint path flown at the constant speed that ends it at the
/// seed's last frame, `(FLIGHT_FRAMES - 1) / 5 Hz` after the start.
pub fn warehouse_flight(flight: u32) -> Result<WaypointPath, SimError> {
    let idx = match flight {
        1..=3 => (flight - 1) as usize,
        other => {
            return Err(SimError::invalid(
                "flight",
                format!("the warehouse has flights 1, 2 and 3, not {other}"),
            ))
        }
    };
    let waypoints = flight_waypoints(FLIGHT_AISLES[idx])?;
    let path = WaypointPath::new(&waypoints, FLIGHT_CORNER_RADIUS_M, 1.0)?;
    let duration = (FLIGHT_FRAMES[idx] - 1) as f64 / FLIGHT_FRAME_RATE_HZ;
    let speed = path.length_m() / duration;
    path.with_speed(speed)
}
